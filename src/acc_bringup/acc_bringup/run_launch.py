"""How acc-run starts, watches and stops the graph: in one process or a process per node,
faults injected on the sim clock, controllers that die answered for, nodes stopped in order.

Part of :class:`acc_bringup.run.Run` (a mixin).
"""

from __future__ import annotations

import os
import signal
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


from acc_common import topics
from acc_common.config import ConfigError
from acc_common.runtime import TEARDOWN_LIMIT_S, TEARDOWN_MARK

from acc_bringup.run_common import CONTROLLERS, EXIT_COLLISION, RunParts
from acc_common.processes import die_with_parent

#: With a process per node in lockstep the simulator holds for this wall time at each fault's
#: time (vehicle_sim hold_at_s), once that sample is answered [s] ...
FAULT_HOLD_S = 0.5
#: ... and the fault is injected this long after /clock reached its time: inside the hold,
#: when the graph has answered the sample and DDS has repaired what it dropped (heartbeats
#: every 0.1 s), so the fault lands at its sample on a loaded machine too [s].
FAULT_SIGNAL_AFTER_S = 0.25


def log_tail(text: str, lines: int = 5, dump_lines: int = 40) -> list[str]:
    """The last ``lines`` of a node's log, or, when it holds the stack dump acc-run asked for
    before killing the node (``faulthandler``: "Thread 0x..."), the dump from its start."""
    rows = text.splitlines()
    starts = [i for i, row in enumerate(rows)
              if row.startswith(('Thread 0x', 'Current thread 0x', TEARDOWN_MARK))]
    if starts:
        return rows[starts[0]:starts[0] + dump_lines]
    return rows[-lines:]


def teardown_hung(code: int | None, log: str, report: Path) -> bool:
    """Whether a node ended by its own teardown limit (``acc_common.runtime.tear_down``)
    after writing its report: exit code 1, faulthandler's timeout line in its log."""
    return (code == 1 and report.is_file()
            and any(row.startswith(TEARDOWN_MARK) for row in log.splitlines()))


def teardown_warning(name: str, log: Path) -> str:
    """What the summary says of a node that :func:`teardown_hung`."""
    return (f'{name} hung in rclpy\'s teardown after writing its report and ended itself '
            f'after {TEARDOWN_LIMIT_S:.0f} s; its stacks are in {log}')


def drive_progress(args: Any, total_s: float) -> Any:
    """A bar of the drive in sim time, on a terminal only and never with ``--quiet``: a drive
    takes from seconds to minutes, and the summary comes at the end."""
    from acc_common.progress import seconds_bar
    return seconds_bar(total_s, 'acc-run: drive', args.quiet, 's sim')


class Launching(RunParts):
    """The launch part of a drive (see the module notes); ``Run`` holds the state."""

    def _follow_clock(self, inject: Any, own_thread: bool = False) -> None:
        """With faults to inject, follow /clock and ``inject(fault)`` each fault once the
        drive's sim time has reached it.

        In one process the monitor follows it, in the executor that runs the node to hang (the
        hang removes it there). With a process per node a small node of its own follows it, on
        a thread of its own (``own_thread``): in the monitor's executor /clock would wait behind
        the recorder's backlog (up to the sync window), and the SIGSTOP would land that many
        samples late (seen: 21 samples).  Even there, a thread woken by /clock waited for the
        CPU and the GIL while the graph ran on: up to 14 samples late on a loaded machine, and
        the last messages of a process stopped so soon after it sent them could miss a reader
        for good (dropped on the socket, never repaired). So in lockstep the simulator holds
        at each fault's time (``FAULT_HOLD_S``) and the fault lands ``FAULT_SIGNAL_AFTER_S``
        into the hold.
        """
        if not self.pending_faults:
            return
        import rclpy
        from rclpy.serialization import deserialize_message
        from rosgraph_msgs.msg import Clock as ClockMsg
        from std_msgs.msg import Float64MultiArray

        from acc_common import topics
        from acc_common.conversions import array_stamp_ns, stamp_ns

        def due(t_s: float) -> None:
            if self.pending_faults:
                for fault in self._due_faults(t_s):
                    inject(fault)
        key = getattr(self, 'message_key', None)
        # /clock carries no MAC: with a key the injector's time is the earlier of /clock and
        # the sample after the simulator's last signed state (a forged /clock of 30 s
        # injected a 15 s fault at once; the signed state alone lands a hang one sample late
        # in one process, after the node answered the fault's sample, since /clock comes
        # before the state of its sample).  A /clock ahead of the state waits for it.
        times = {'clock': -math.inf, 'state': -math.inf}
        step = self.scenario.dt_s * 1.5

        def now_s() -> float:
            if key is None:
                return times['clock']
            return min(times['clock'], times['state'] + step)

        def on_state(data: bytes) -> None:
            assert key is not None
            payload = key.verify(topics.VEHICLE_STATE, data)
            if payload is not None:  # a forgery is the consumers' and the recorder's to count
                times['state'] = array_stamp_ns(deserialize_message(payload,
                                                                    Float64MultiArray)) * 1e-9
                due(now_s())

        def on_clock(msg: Any) -> None:
            times['clock'] = stamp_ns(msg.clock) * 1e-9
            due(now_s())

        def subscribe(node: Any) -> Any:
            if key is not None:
                node.create_subscription(Float64MultiArray, topics.VEHICLE_STATE, on_state,
                                         topics.SAMPLE_QOS, raw=True)
            return node.create_subscription(ClockMsg, '/clock', on_clock, topics.CLOCK_QOS)
        if not own_thread:
            self._clock_sub = subscribe(self.monitor)
            return
        import threading

        from rclpy.executors import SingleThreadedExecutor
        node = rclpy.create_node('acc_run_faults')
        subscribe(node)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        stop = threading.Event()

        def follow() -> None:
            try:
                while self.pending_faults and not stop.is_set():
                    executor.spin_once(timeout_sec=0.05)
            except Exception as err:  # noqa: BLE001 - said, not lost with the thread
                self.errors.append(f'fault injection failed: {type(err).__name__}: {err}')

        thread = threading.Thread(target=follow, name='acc-run faults', daemon=True)
        thread.start()

        def close() -> None:
            stop.set()
            thread.join()
            executor.shutdown()
            node.destroy_node()
        self._close_fault_follower = close

    def _due_faults(self, sim_time_s: float) -> list:
        due = [f for f in self.pending_faults if f.at_s <= sim_time_s]
        for fault in due:
            self.pending_faults.remove(fault)
            self.injected.append({'node': fault.node, 'action': fault.action,
                                  'at_s': fault.at_s, 'injected_at_sim_s': sim_time_s})
            print(f'acc-run: fault injected at {sim_time_s:.2f} s sim: {fault.node} '
                  f'{fault.action}s', flush=True)
        return due

    def _start_live(self, executor: Any) -> Any:
        """The live view (``--live``) beside the monitor, on this process's executor: it
        verifies what it serves with the drive's key and trusts the writers the recorder
        does."""
        if self.args.live is None:
            return None
        from acc_bringup.live import LiveNode
        trusted = self.wiring.get('recorder', {}).get('trusted_writers', '')
        try:
            live = LiveNode(self.args.live, trusted=trusted, message_key=self.message_key)
        except (OSError, RuntimeError) as err:  # the port is taken: the drive goes on
            self.warnings.append(f'live view: not served ({err})')
            return None
        executor.add_node(live)
        if not self.args.quiet:
            print(f'acc-run: live view on ws://127.0.0.1:{live.port} (Foxglove: Open '
                  'connection; layout docs/foxglove/acc_layout.json)', flush=True)
        return live

    def _stop_live(self, live: Any) -> None:
        if live is None:
            return
        self.live_served = dict(live.served)
        untrusted = sum(live.untrusted.values())
        if untrusted:
            self._note_faults('live_view', {'foreign_writer': untrusted})
        live.close()
        live.destroy_node()

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.interrupted = True
        self.errors.append(f'interrupted by {signal.Signals(signum).name}')

    def _in_process(self) -> int:
        from acc_bringup.monitor import RunMonitor
        from acc_common.runtime import make_executor
        from rclpy.exceptions import ParameterException
        self.monitor = RunMonitor(watch_series=not self.record, watched=self.expected_topics(),
                                  progress_topics=self.expected_topics(self.planned_hangs),
                                  message_key=self.message_key)
        from acc_common.params import refuse_unknown_parameters
        nodes = []
        try:
            for spec in self.specs:
                nodes.append(spec.cls())
                refuse_unknown_parameters(nodes[-1])
            for node in nodes:  # all built: from now on no parameter changes from outside
                node.lock_parameters()
        except (ConfigError, ParameterException) as err:
            self.errors.append(f'refused configuration: {err}')
            self.node_exit = {spec.name: (2 if i == len(nodes) else None)
                              for i, spec in enumerate(self.specs)}
            self.wall_time_s = None
            for node in nodes:
                node.destroy_node()
            return self._conclude()
        sim = nodes[0]
        executor = make_executor(self.args.executor)
        for node in (self.monitor, *nodes):
            executor.add_node(node)
        live = self._start_live(executor)
        start = time.monotonic()
        by_name = {spec.name: node for spec, node in zip(self.specs, nodes)}

        def hang(fault: Any) -> None:  # the node is no longer executed: alive, but silent
            executor.remove_node(by_name[fault.node])
        self._follow_clock(hang)
        bar = drive_progress(self.args, self.scenario.duration_s)
        try:
            while not sim.done.done() and not self.interrupted:
                bar.update_to(float(sim.world.t))
                try:
                    executor.spin_until_future_complete(sim.done, timeout_sec=0.2)
                except Exception as err:  # noqa: BLE001 - a node's callback raised: report it
                    self.errors.append(f'a node raised {type(err).__name__}: {err}')
                    break
            bar.close()
            self._note_sim_end(sim.collision, sim.stats)
            deadline = time.monotonic() + 10.0
            expected = self.expected_topics(self.hung)
            while (not self.interrupted and not self.monitor.has_all(self.n_messages, expected)
                   and time.monotonic() < deadline):
                executor.spin_once(timeout_sec=0.05)
            if self.record and not self.interrupted:
                from acc_bringup.recorder import published_by
                recorder = nodes[-1]
                recorder.catch_up(lambda: published_by(n for n in nodes if n is not recorder),
                                  lambda: executor.spin_once(timeout_sec=0.05))
        finally:
            self.wall_time_s = sim.wall_time_s or (time.monotonic() - start)
            self.sim_ended = sim.ended
            if sim.error:
                self.errors.append(f'vehicle_sim: {sim.error}')
            for spec in self.specs:
                self.node_exit[spec.name] = 0
            self.node_exit['vehicle_sim'] = sim.exit_code
            self.sim_stats = dict(sim.stats)
            self._stop_live(live)
            executor.shutdown()
            for spec, node in zip(self.specs, nodes):
                if spec.name == 'recorder':
                    self._annotate(node)
                node.destroy_node()  # the recorder finalizes its file here
                self._count_published(spec.name, node.published)
                extra = node.report_extra()
                self._note_faults(spec.name, extra.get('faults', {}))
                if extra.get('latency'):
                    self.node_latency[spec.name] = extra['latency']
                if extra.get('parameters'):
                    self.parameter_changes[spec.name] = extra['parameters']
                if spec.name == 'recorder':
                    self.recorded = {t: r.count for t, r in node.writer.topics.items()}
                    self.recorder_error = node.error
        return self._conclude()

    def _multi_process(self, ros_args: list[str], workdir: Path) -> int:
        """A process per node; the monitor and the recorder run in this process.

        Keeping the recorder here saves a process on this 2-core machine; a standalone recorder
        (``ros2 run acc_bringup recorder``) works as well now that discovery reaches every local
        participant (acc_common.runtime.localhost_peers_profile).
        """
        from rclpy.task import Future

        from acc_bringup.monitor import RunMonitor
        from acc_common.runtime import make_executor
        self.monitor = RunMonitor(watch_series=not self.record, watched=self.expected_topics(),
                                  progress_topics=self.expected_topics(self.planned_hangs),
                                  message_key=self.message_key)
        executor = make_executor(self.args.executor)
        executor.add_node(self.monitor)
        live = self._start_live(executor)
        recorder = None
        if self.record:
            recorder = self.specs[-1].cls()
            recorder.lock_parameters()
            executor.add_node(recorder)
        never: Future = Future()

        def spin(seconds: float) -> None:
            executor.spin_until_future_complete(never, timeout_sec=seconds)

        logs = workdir / 'logs'
        logs.mkdir(exist_ok=True)
        procs: dict[str, subprocess.Popen] = {}
        handles = []
        start = time.monotonic()
        try:
            for spec in self.specs:
                if spec.name == 'recorder':
                    continue
                handle = open(logs / f'{spec.name}.log', 'w', encoding='utf-8')
                handles.append(handle)
                procs[spec.name] = subprocess.Popen(
                    [sys.executable, '-m', spec.module, *ros_args], stdout=handle,
                    stderr=subprocess.STDOUT,  # a crash's traceback, even a segfault's, logged
                    env={**os.environ, 'PYTHONFAULTHANDLER': '1'},
                    start_new_session=True,  # signals reach them only through us
                    preexec_fn=die_with_parent)  # ... and a SIGKILLed acc-run takes them along
            sim = procs['vehicle_sim']
            # hang: the process stays alive but is stopped, so it publishes nothing more
            def inject(fault: Any) -> None:
                if self.args.mode == 'lockstep':  # the simulator holds at the fault's time
                    time.sleep(FAULT_SIGNAL_AFTER_S)
                os.kill(procs[fault.node].pid,
                        signal.SIGSTOP if fault.action == 'hang' else signal.SIGKILL)
            self._follow_clock(inject, own_thread=True)
            bar = drive_progress(self.args, self.scenario.duration_s)
            dt = self.scenario.dt_s
            while not self.interrupted:
                spin(0.05)
                bar.update_to(recorder._sim_now * 1e-9 if recorder is not None
                           else self.monitor.counts.get(topics.VEHICLE_STATE, 0) * dt)
                if sim.poll() is not None:
                    break
                dead = [n for n, p in procs.items() if p.poll() is not None]
                if dead and self._survive(dead, procs, recorder):
                    continue  # the supervisor answers for the dead controller
                if dead:
                    self.errors += [f'{n} died (exit code {procs[n].returncode})' for n in dead]
                    break
                if recorder is not None and recorder.error:
                    break
            bar.close()
            deadline = time.monotonic() + 10.0
            expected = self.expected_topics(self.hung)
            while (sim.returncode == 0 and not self.interrupted
                   and not self.monitor.has_all(self.n_messages, expected)
                   and time.monotonic() < deadline):
                spin(0.05)
            self.wall_time_s = time.monotonic() - start  # the sim's own figure: its report
            # Stop the graph first, then let the recorder take in all that was published.
            self._stop(procs)
            if recorder is not None and not self.interrupted:
                published = self._published_counts(workdir / 'reports', exclude='recorder')
                recorder.catch_up(lambda: published, lambda: spin(0.05))
        finally:
            if self._close_fault_follower is not None:
                self._close_fault_follower()
            self._stop(procs)
            for handle in handles:
                handle.close()
            if recorder is not None:
                self._annotate(recorder)
                recorder.destroy_node()  # finalizes the recording, writes its report
            self._stop_live(live)
            executor.shutdown()
        for name, proc in procs.items():
            self.node_exit[name] = proc.returncode
            if name in self.dead:
                death = self.dead[name]
                text = (f'{name} died (exit code {proc.returncode}) at {death["at_sim_s"]:.2f} s '
                        'sim; the supervisor answered for it to the end of the drive')
                planned = any(f['node'] == name and f['action'] == 'kill'
                              for f in self.injected)
                (self.warnings if planned else self.errors).append(
                    ('(killed by the scenario) ' if planned else '') + text)
            elif name in self.killed:
                self.warnings.append(f'(hung by the scenario) {name} was killed at the end of '
                                     'the drive, never continued: it wrote no report; its '
                                     'topics were checked for gaps up to the hang instead')
            elif name == 'vehicle_sim' and proc.returncode == EXIT_COLLISION:
                pass  # the drive ended in a collision: the summary says so (from its report)
            elif proc.returncode not in (0, None):
                log = (logs / f'{name}.log').read_text(errors='replace')
                tail = log_tail(log)
                text = (f'{name} exited with code {proc.returncode}; last lines:\n    '
                        + '\n    '.join(tail))
                if teardown_hung(proc.returncode, log, workdir / 'reports' / f'{name}.json'):
                    # its work was done and reported: how rclpy let it go is not the drive's
                    self.warnings.append(teardown_warning(name, logs / f'{name}.log'))
                elif name in self.hung:  # hung on purpose: how it ends is not the drive's result
                    self.warnings.append(f'(hung by the scenario) {text}')
                else:
                    self.errors.append(text)
        if recorder is not None:
            self.node_exit['recorder'] = 0
        self.sim_stats = {}
        self._read_reports(workdir / 'reports')
        return self._conclude()

    def _survive(self, dead: list[str], procs: dict, recorder: Any) -> bool:
        """Whether the drive goes on without the ``dead`` nodes: in a supervised lockstep drive
        a dead controller is what the supervisor's watchdog is for (it falls back and brings the
        vehicle to a controlled stop), so the drive goes on, and its consumers stop waiting for
        the dead node's topics.  Anything else dead ends the drive."""
        if not (self.args.supervisor and self.args.mode == 'lockstep'
                and all(n in CONTROLLERS for n in dead)):
            return False
        for name in dead:
            if name in self.dead:
                continue
            progress = recorder.progress if recorder is not None else getattr(
                self.monitor, 'progress', None)
            at_s = max(progress.newest_ns, 0) * 1e-9 if progress is not None else float('nan')
            self.dead[name] = {'exit_code': procs[name].returncode, 'at_sim_s': at_s}
            self.injected.append({'node': name, 'action': 'died', 'at_s': at_s,
                                  'injected_at_sim_s': at_s})
            outputs = self._outputs([name])
            for follower in (recorder, self.monitor):
                if follower is not None and getattr(follower, 'progress', None) is not None:
                    follower.progress.unfollow(sorted(outputs))
            print(f'acc-run: {name} died (exit code {procs[name].returncode}) at {at_s:.2f} s '
                  'sim; the supervisor answers for it, the drive goes on', flush=True)
        return True

    def _stop(self, procs: dict[str, subprocess.Popen]) -> None:
        """Kill what the scenario hung, then SIGINT every node still running, then SIGTERM,
        then SIGKILL, with deadlines.

        A hung node is never continued: once running again it would work off the inputs that
        queued while it was stopped and publish outputs of the past after the drive (CI saw 917
        of them, stamped after the hang, which the recorder did not get), so the recording would
        no longer show the fault.  It is killed where it stands, like a process supervisor
        deals with a hung process, and its Fast DDS shared-memory files are removed with it.
        """
        from acc_common.runtime import clean_stale_shm, shm_files_of
        for name in self.hung:
            proc = procs.get(name)
            if proc is None or proc.poll() is not None:
                continue
            held = shm_files_of([proc.pid])
            proc.kill()
            proc.wait()
            self.killed.append(name)
            clean_stale_shm(min_age_s=0.0, only=held)
        for sig, grace in ((signal.SIGINT, 10.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            alive = [p for p in procs.values() if p.poll() is None]
            if not alive:
                return
            if sig == signal.SIGKILL:  # where it hung, into its log (runtime.run_node)
                for proc in alive:
                    proc.send_signal(signal.SIGUSR1)
                time.sleep(0.5)
            for proc in alive:
                proc.send_signal(sig)
            deadline = time.monotonic() + grace
            for proc in alive:
                try:
                    proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass

    def _annotate(self, recorder: Any) -> None:
        """Store the scenario in the recording, so a closed-loop what-if can drive it again."""
        try:
            recorder.store_scenario(self.scenario.source, self.scenario.name,
                                    self.args.duration or self.scenario.duration_s)
        except (OSError, ConfigError) as err:
            self.errors.append(f'could not store the scenario in the recording: {err}')
