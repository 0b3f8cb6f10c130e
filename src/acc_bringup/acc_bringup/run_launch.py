"""How acc-run starts, watches and stops the graph: in one process or a process per node,
faults injected on the sim clock, controllers that die answered for, nodes stopped in order.

Plain functions over one drive's state (:class:`acc_bringup.run_common.RunParts`); they use
run_wiring's and run_summary's.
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


from acc_common import machine, topics
from acc_common.config import ConfigError
from acc_common.runtime import TEARDOWN_LIMIT_S, TEARDOWN_MARK

from acc_bringup import run_summary, run_wiring
from acc_bringup.run_common import CONTROLLERS, EXIT_COLLISION, RunParts
from acc_common.processes import die_with_parent

#: The fault is injected this long after /clock reached its time (the simulator holding for
#: run_common.FAULT_HOLD_S there): inside the hold,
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


def _follow_clock(run: RunParts, inject: Any, own_thread: bool = False) -> None:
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
    if not run.pending_faults:
        return
    import rclpy
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock as ClockMsg
    from std_msgs.msg import Float64MultiArray

    from acc_common import topics
    from acc_common.conversions import array_stamp_ns, stamp_ns

    def due(t_s: float) -> None:
        if run.pending_faults:
            for fault in _due_faults(run, t_s):
                inject(fault)
    key = getattr(run, 'message_key', None)
    # /clock carries no MAC: with a key the injector's time is the earlier of /clock and
    # the sample after the simulator's last signed state (a forged /clock of 30 s
    # injected a 15 s fault at once; the signed state alone lands a hang one sample late
    # in one process, after the node answered the fault's sample, since /clock comes
    # before the state of its sample).  A /clock ahead of the state waits for it.
    times = {'clock': -math.inf, 'state': -math.inf}
    step = run.scenario.dt_s * 1.5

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
        run._clock_sub = subscribe(run.monitor)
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
            while run.pending_faults and not stop.is_set():
                executor.spin_once(timeout_sec=0.05)
        except Exception as err:  # noqa: BLE001 - said, not lost with the thread
            run.errors.append(f'fault injection failed: {type(err).__name__}: {err}')

    thread = threading.Thread(target=follow, name='acc-run faults', daemon=True)
    thread.start()

    def close() -> None:
        stop.set()
        thread.join()
        executor.shutdown()
        node.destroy_node()
    run._close_fault_follower = close


def _due_faults(run: RunParts, sim_time_s: float) -> list:
    due = [f for f in run.pending_faults if f.at_s <= sim_time_s]
    for fault in due:
        run.pending_faults.remove(fault)
        run.injected.append({'node': fault.node, 'action': fault.action,
                              'at_s': fault.at_s, 'injected_at_sim_s': sim_time_s})
        print(f'acc-run: fault injected at {sim_time_s:.2f} s sim: {fault.node} '
              f'{fault.action}s', flush=True)
    return due


def _start_live(run: RunParts, executor: Any) -> Any:
    """The live view (``--live``) beside the monitor, on this process's executor: it
    verifies what it serves with the drive's key and trusts the writers the recorder
    does."""
    if run.args.live is None:
        return None
    from acc_bringup.live import LiveNode
    trusted = run.wiring.get('recorder', {}).get('trusted_writers', '')
    try:
        live = LiveNode(run.args.live, trusted=trusted, message_key=run.message_key)
    except (OSError, RuntimeError) as err:  # the port is taken: the drive goes on
        run.warnings.append(f'live view: not served ({err})')
        return None
    executor.add_node(live)
    if not run.args.quiet:
        print(f'acc-run: live view on ws://127.0.0.1:{live.port} (Foxglove: Open '
              'connection; layout docs/foxglove/acc_layout.json)', flush=True)
    return live


def _stop_live(run: RunParts, live: Any) -> None:
    if live is None:
        return
    run.live_served = dict(live.served)
    untrusted = sum(live.untrusted.values())
    if untrusted:
        run_summary.note_faults(run, 'live_view', {'foreign_writer': untrusted})
    live.close()
    live.destroy_node()


def on_signal(run: RunParts, signum: int, frame: Any) -> None:
    run.interrupted = True
    run.errors.append(f'interrupted by {signal.Signals(signum).name}')


def in_process(run: RunParts) -> int:
    from acc_bringup.monitor import RunMonitor
    from acc_common.runtime import make_executor
    from rclpy.exceptions import ParameterException
    run.monitor = RunMonitor(
        watch_series=not run.record, watched=run_wiring.expected_topics(run),
        progress_topics=run_wiring.expected_topics(run, run_wiring.planned_hangs(run)),
        message_key=run.message_key)
    from acc_common.params import refuse_unknown_parameters
    nodes = []
    try:
        for spec in run.specs:
            nodes.append(spec.cls())
            refuse_unknown_parameters(nodes[-1])
        for node in nodes:  # all built: from now on no parameter changes from outside
            node.lock_parameters()
    except (ConfigError, ParameterException) as err:
        run.errors.append(f'refused configuration: {err}')
        run.node_exit = {spec.name: (2 if i == len(nodes) else None)
                          for i, spec in enumerate(run.specs)}
        run.wall_time_s = None
        for node in nodes:
            node.destroy_node()
        return run_summary.conclude(run)
    sim = nodes[0]
    executor = make_executor(run.args.executor)
    for node in (run.monitor, *nodes):
        executor.add_node(node)
    live = _start_live(run, executor)
    start = time.monotonic()
    by_name = {spec.name: node for spec, node in zip(run.specs, nodes)}

    def hang(fault: Any) -> None:  # the node is no longer executed: alive, but silent
        executor.remove_node(by_name[fault.node])
    _follow_clock(run, hang)
    bar = drive_progress(run.args, run.scenario.duration_s)
    # the machine from here (the graph built, its start handshake in-process is short) to
    # the drive's end (acc_common.machine); the executor may not return before the end
    before = machine.snapshot()
    try:
        while not sim.done.done() and not run.interrupted:
            bar.update_to(float(sim.world.t))
            try:
                executor.spin_until_future_complete(sim.done, timeout_sec=0.2)
            except Exception as err:  # noqa: BLE001 - a node's callback raised: report it
                run.errors.append(f'a node raised {type(err).__name__}: {err}')
                break
        bar.close()
        run.machine = machine.during(before, machine.snapshot())
        run_summary.note_sim_end(run, sim.collision, sim.stats)
        deadline = time.monotonic() + 10.0
        expected = run_wiring.expected_topics(run, run_wiring.hung_nodes(run))
        while (not run.interrupted and not run.monitor.has_all(run.n_messages, expected)
               and time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
        if run.record and not run.interrupted:
            from acc_bringup.recorder import published_by
            recorder = nodes[-1]
            recorder.catch_up(lambda: published_by(n for n in nodes if n is not recorder),
                              lambda: executor.spin_once(timeout_sec=0.05))
    finally:
        run.wall_time_s = sim.wall_time_s or (time.monotonic() - start)
        run.sim_ended = sim.ended
        if sim.error:
            run.errors.append(f'vehicle_sim: {sim.error}')
        for spec in run.specs:
            run.node_exit[spec.name] = 0
        run.node_exit['vehicle_sim'] = sim.exit_code
        run.sim_stats = dict(sim.stats)
        _stop_live(run, live)
        executor.shutdown()
        for spec, node in zip(run.specs, nodes):
            if spec.name == 'recorder':
                _annotate(run, node)
            node.destroy_node()  # the recorder finalizes its file here
            run_summary.count_published(run, spec.name, node.published)
            extra = node.report_extra()
            run_summary.note_faults(run, spec.name, extra.get('faults', {}))
            if extra.get('latency'):
                run.node_latency[spec.name] = extra['latency']
            if extra.get('parameters'):
                run.parameter_changes[spec.name] = extra['parameters']
            if spec.name == 'recorder':
                run.recorded = {t: r.count for t, r in node.writer.topics.items()}
                run.recorder_error = node.error
    return run_summary.conclude(run)


def multi_process(run: RunParts, ros_args: list[str], workdir: Path) -> int:
    """A process per node; the monitor and the recorder run in this process.

    Keeping the recorder here saves a process on this 2-core machine; a standalone recorder
    (``ros2 run acc_bringup recorder``) works as well now that discovery reaches every local
    participant (acc_common.runtime.localhost_peers_profile).
    """
    from rclpy.task import Future

    from acc_bringup.monitor import RunMonitor
    from acc_common.runtime import make_executor
    run.monitor = RunMonitor(
        watch_series=not run.record, watched=run_wiring.expected_topics(run),
        progress_topics=run_wiring.expected_topics(run, run_wiring.planned_hangs(run)),
        message_key=run.message_key)
    executor = make_executor(run.args.executor)
    executor.add_node(run.monitor)
    live = _start_live(run, executor)
    recorder = None
    if run.record:
        recorder = run.specs[-1].cls()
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
        for spec in run.specs:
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
            if run.args.mode == 'lockstep':  # the simulator holds at the fault's time
                time.sleep(FAULT_SIGNAL_AFTER_S)
            os.kill(procs[fault.node].pid,
                    signal.SIGSTOP if fault.action == 'hang' else signal.SIGKILL)
        _follow_clock(run, inject, own_thread=True)
        bar = drive_progress(run.args, run.scenario.duration_s)
        dt = run.scenario.dt_s
        before = None  # the machine at the drive's first sample (acc_common.machine)
        while not run.interrupted:
            spin(0.05)
            sim_s = (recorder._sim_now * 1e-9 if recorder is not None
                     else run.monitor.counts.get(topics.VEHICLE_STATE, 0) * dt)
            bar.update_to(sim_s)
            if before is None and sim_s > 0:
                before = machine.snapshot(p.pid for p in procs.values())
            if sim.poll() is not None:
                break
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead and _survive(run, dead, procs, recorder):
                continue  # the supervisor answers for the dead controller
            if dead:
                run.errors += [f'{n} died (exit code {procs[n].returncode})' for n in dead]
                break
            if recorder is not None and recorder.error:
                break
        bar.close()
        run.machine = machine.during(before, machine.snapshot(p.pid for p in procs.values()))
        deadline = time.monotonic() + 10.0
        expected = run_wiring.expected_topics(run, run_wiring.hung_nodes(run))
        while (sim.returncode == 0 and not run.interrupted
               and not run.monitor.has_all(run.n_messages, expected)
               and time.monotonic() < deadline):
            spin(0.05)
        run.wall_time_s = time.monotonic() - start  # the sim's own figure: its report
        # Stop the graph first, then let the recorder take in all that was published.
        _stop(run, procs)
        if recorder is not None and not run.interrupted:
            published = run_summary.published_counts(run, workdir / 'reports', exclude='recorder')
            recorder.catch_up(lambda: published, lambda: spin(0.05))
    finally:
        if run._close_fault_follower is not None:
            run._close_fault_follower()
        _stop(run, procs)
        for handle in handles:
            handle.close()
        if recorder is not None:
            _annotate(run, recorder)
            recorder.destroy_node()  # finalizes the recording, writes its report
        _stop_live(run, live)
        executor.shutdown()
    for name, proc in procs.items():
        run.node_exit[name] = proc.returncode
        if name in run.dead:
            death = run.dead[name]
            text = (f'{name} died (exit code {proc.returncode}) at {death["at_sim_s"]:.2f} s '
                    'sim; the supervisor answered for it to the end of the drive')
            planned = any(f['node'] == name and f['action'] == 'kill'
                          for f in run.injected)
            (run.warnings if planned else run.errors).append(
                ('(killed by the scenario) ' if planned else '') + text)
        elif name in run.killed:
            run.warnings.append(f'(hung by the scenario) {name} was killed at the end of '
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
                run.warnings.append(teardown_warning(name, logs / f'{name}.log'))
            elif name in run_wiring.hung_nodes(run):  # hung on purpose: how it ends is not the
                # drive's result
                run.warnings.append(f'(hung by the scenario) {text}')
            else:
                run.errors.append(text)
    if recorder is not None:
        run.node_exit['recorder'] = 0
    run.sim_stats = {}
    run_summary.read_reports(run, workdir / 'reports')
    return run_summary.conclude(run)


def _survive(run: RunParts, dead: list[str], procs: dict, recorder: Any) -> bool:
    """Whether the drive goes on without the ``dead`` nodes: in a supervised lockstep drive
    a dead controller is what the supervisor's watchdog is for (it falls back and brings the
    vehicle to a controlled stop), so the drive goes on, and its consumers stop waiting for
    the dead node's topics.  Anything else dead ends the drive."""
    if not (run.args.supervisor and run.args.mode == 'lockstep'
            and all(n in CONTROLLERS for n in dead)):
        return False
    for name in dead:
        if name in run.dead:
            continue
        progress = recorder.progress if recorder is not None else getattr(
            run.monitor, 'progress', None)
        at_s = max(progress.newest_ns, 0) * 1e-9 if progress is not None else float('nan')
        run.dead[name] = {'exit_code': procs[name].returncode, 'at_sim_s': at_s}
        run.injected.append({'node': name, 'action': 'died', 'at_s': at_s,
                              'injected_at_sim_s': at_s})
        outputs = run_wiring.outputs_of(run, [name])
        for follower in (recorder, run.monitor):
            if follower is not None and getattr(follower, 'progress', None) is not None:
                follower.progress.unfollow(sorted(outputs))
        print(f'acc-run: {name} died (exit code {procs[name].returncode}) at {at_s:.2f} s '
              'sim; the supervisor answers for it, the drive goes on', flush=True)
    return True


def _stop(run: RunParts, procs: dict[str, subprocess.Popen]) -> None:
    """Kill what the scenario hung, then SIGINT every node still running, then SIGTERM,
    then SIGKILL, with deadlines.

    A hung node is never continued: once running again it would work off the inputs that
    queued while it was stopped and publish outputs of the past after the drive (CI saw 917
    of them, stamped after the hang, which the recorder did not get), so the recording would
    no longer show the fault.  It is killed where it stands, like a process supervisor
    deals with a hung process, and its Fast DDS shared-memory files are removed with it.
    """
    from acc_common.runtime import clean_stale_shm, shm_files_of
    for name in run_wiring.hung_nodes(run):
        proc = procs.get(name)
        if proc is None or proc.poll() is not None:
            continue
        held = shm_files_of([proc.pid])
        proc.kill()
        proc.wait()
        run.killed.append(name)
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


def _annotate(run: RunParts, recorder: Any) -> None:
    """Store the scenario in the recording, so a closed-loop what-if can drive it again."""
    try:
        recorder.store_scenario(run.scenario.source, run.scenario.name,
                                run.args.duration or run.scenario.duration_s)
    except (OSError, ConfigError) as err:
        run.errors.append(f'could not store the scenario in the recording: {err}')
