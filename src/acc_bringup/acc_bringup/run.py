"""``acc-run``: start the ACC graph, drive a scenario, summarise (and keep) the run.

By default every node runs in its own process, as a launch file would start them; with
``--in-process`` all four share one executor in this process.  The run monitor always runs in
this process.  Ctrl-C or SIGTERM is forwarded to every node, which shuts down cleanly; the exit
code is non-zero if the drive failed or any node died.

Output directory (``--out DIR``, default ``runs/<scenario>-<date>-<time>``): the recording of
the run as a rosbag2 bag directory (``metadata.yaml`` and ``DIR_0.mcap``, unless
``--no-record``), ``metrics.json`` (summary, published and recorded messages per topic),
``trajectory.csv`` (the lesson's columns, row for row), ``params.yaml`` (the wiring given to the
nodes), ``logs/`` (one log per node process) and ``reports/`` (each node's publication counts).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

import yaml

from acc_common.config import ConfigError
from acc_common.runtime import EXECUTORS, ensure_loopback
from vehicle_sim import ending

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: vehicle_sim's exit code when the drive ended in a collision.
EXIT_COLLISION = ending.EXIT_COLLISION
#: Fault actions after which a node publishes nothing more.
SILENCING = ('hang', 'kill', 'died')
#: The controllers on the supervised command path: the supervisor answers for them if they die.
CONTROLLERS = ('acc_outer', 'adaptive_inner')


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='acc-run', description='Drive a scenario with the ACC node graph and summarise it.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--scenario', default='reference',
                        help='shipped scenario name or path of a scenario YAML file')
    parser.add_argument('--params', action='append', default=[], metavar='FILE',
                        help='ROS parameters YAML (node_name: ros__parameters: ...), or the '
                             'name of a shipped one (supervised); repeatable')
    parser.add_argument('--duration', type=seconds, default=0.0, metavar='S',
                        help='drive length in sim seconds; 0 = the scenario\'s')
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help='output and recording directory; default runs/<scenario>-<time>')
    parser.add_argument('--no-record', action='store_true',
                        help='do not record the run to MCAP')
    parser.add_argument('--in-process', action='store_true',
                        help='all nodes on one executor in this process')
    parser.add_argument('--executor', choices=EXECUTORS, default='events',
                        help='rclpy executor of every node')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='time mode of the simulator')
    parser.add_argument('--max-stall', type=seconds, default=1.0, metavar='S',
                        help='real time: fail the drive when the vehicle went longer than this '
                             '(wall time) without a fresh command (held commands in a row)')
    parser.add_argument('--max-late-share', type=float, default=0.5, metavar='F',
                        help='real time: fail the drive when more than this share of samples '
                             'got no command of their own')
    parser.add_argument('--command-timeout', type=seconds, default=5.0, metavar='S',
                        help='lockstep: wall time to wait for a command before failing')
    parser.add_argument('--startup-timeout', type=seconds, default=60.0, metavar='S',
                        help='wall time to wait for the graph to connect')
    parser.add_argument('--startup-retries', type=int, default=1, metavar='N',
                        help='when the graph does not connect (before t_0), start it again '
                             'with fresh processes up to N times')
    parser.add_argument('--supervisor', action='store_true',
                        help='put the safety supervisor on the command path (inner loop -> '
                             'supervisor -> vehicle)')
    parser.add_argument('--no-sim-time', action='store_true',
                        help='controllers do not subscribe to /clock (use_sim_time false)')
    parser.add_argument('--quiet', action='store_true', help='print only the summary')
    return parser


def seconds(text: str) -> float:
    """A finite, non-negative number of seconds (argparse refuses anything else in a line)."""
    import math
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number of seconds') from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f'{text!r}: give a finite number of seconds >= 0')
    return value


def die_with_parent() -> None:
    """In a node's process, before it runs: SIGTERM when acc-run dies, however it dies (Linux
    ``PR_SET_PDEATHSIG``), so that no node outlives a killed acc-run and drives on."""
    import ctypes
    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def shipped_params(name_or_path: str) -> str:
    """A parameters file by path, or by the name of one shipped in acc_bringup/config."""
    from importlib import resources
    if Path(name_or_path).is_file():
        return name_or_path
    shipped = resources.files('acc_bringup') / 'config' / f'{name_or_path}.yaml'
    if '/' not in name_or_path and shipped.is_file():
        return str(shipped)
    names = sorted(p.name[:-5] for p in (resources.files('acc_bringup') / 'config').iterdir()
                   if p.name.endswith('.yaml'))
    raise ConfigError(f'--params {name_or_path}: no such file, nor a shipped parameters file '
                      f'({names})')


class Run:
    """One drive: the graph, the monitor, and the bookkeeping of how it ended."""

    def __init__(self, args: argparse.Namespace) -> None:
        from vehicle_sim.scenario import load_scenario
        self.args = args
        self.scenario = load_scenario(args.scenario)
        if args.duration > 0:
            self.scenario = type(self.scenario)(**{**self.scenario.__dict__,
                                                   'duration_s': args.duration})
        args.params = [shipped_params(p) for p in args.params]
        self.n_messages = self.scenario.sample_count + 1
        self.record = not args.no_record
        if args.out is None:
            stamp = time.strftime('%Y%m%d-%H%M%S')
            args.out = Path('runs') / f'{self.scenario.name}-{stamp}'
        self.out = Path(args.out)
        from acc_bringup.bag import check_writable
        # before anything starts: fail now, naming the path (logs, reports and the summary go
        # there even without a recording)
        check_writable(self.out, min_free_bytes=64 * 2**20 if self.record else 2**20)
        from acc_bringup.graph import RECORDER, SUPERVISED_WIRING, graph_nodes, merged_parameters
        self.graph = graph_nodes(args.supervisor)
        self.specs = self.graph + ((RECORDER,) if self.record else ())
        self.wiring = SUPERVISED_WIRING if args.supervisor else {}
        self.node_params = merged_parameters(args.params, self.wiring)
        # every node acc-run can start (a file may serve the supervised graph and the other)
        known = [spec.name for spec in graph_nodes(True)] + [RECORDER.name, 'run_monitor', '**']
        for name in self.node_params:
            if name not in known:
                import difflib
                near = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
                raise ConfigError(f'--params: no node {name!r} in the graph'
                                  + (f' (did you mean {near[0]!r}?)' if near else '')
                                  + f'; nodes: {", ".join(known[:-1])}')
        names = [spec.name for spec in self.graph]
        for fault in self.scenario.faults:
            if fault.node not in names or fault.node == 'vehicle_sim':
                raise ConfigError(f'scenario {self.scenario.name!r}: fault on {fault.node!r}: '
                                  f'not a node that can {fault.action} (one of '
                                  f'{[n for n in names if n != "vehicle_sim"]})')
        self.pending_faults = list(self.scenario.faults)
        self.injected: list[dict[str, Any]] = []
        self.published_by: dict[str, dict[str, int]] = {}  # node -> topic -> count
        self.faults: dict[str, dict[str, int]] = {}
        self.recorded: dict[str, int] | None = None
        self.recorder_error: str | None = None
        self.errors: list[str] = []
        self.warnings: list[str] = []
        self.node_exit: dict[str, int | None] = {}
        self.killed: list[str] = []  # hung nodes killed at the end (they wrote no report)
        #: controllers that died during a supervised lockstep drive, which went on without them
        self.dead: dict[str, dict[str, Any]] = {}
        self.interrupted = False
        self.wall_time_s: float | None = None
        #: How the simulator says the drive ended (vehicle_sim.ending), once it has.
        self.sim_ended: str | None = None
        self.sim_collision: dict | None = None  # the simulator's report of a contact
        self.sim_stats: dict[str, Any] = {}  # the simulator's counts (its report)

    # -- parameters ---------------------------------------------------------------------------
    def wiring_params(self, monitor_topics: Sequence[str]) -> dict[str, Any]:
        from acc_bringup.graph import start_condition
        args = self.args
        recorder = self._recorder_params() if self.record else {}
        sim = {'scenario': self.scenario.source, 'mode': args.mode,
               'duration_s': float(args.duration), 'command_timeout_s': args.command_timeout,
               'start_timeout_s': args.startup_timeout,
               **start_condition(extra_subscriptions=monitor_topics, nodes=self.graph,
                                 record=self.record,
                                 params={**self.node_params, 'recorder': recorder})}
        if monitor_topics:  # the live monitor is out of the loop too: keep it in step
            from acc_bringup.monitor import MONITOR_PROGRESS
            sim['sync_topics'] += f',{MONITOR_PROGRESS}'
            sim['start_ready_topics'] = ','.join(
                filter(None, [sim['start_ready_topics'], MONITOR_PROGRESS]))
        sim_time = not args.no_sim_time
        reports = (self.out / 'reports').resolve()
        params: dict[str, Any] = {}
        for spec in self.specs:
            own = {'use_sim_time': sim_time, 'report_path': str(reports / f'{spec.name}.json')}
            params[spec.name] = {'ros__parameters': own}
        for name, wiring in self.wiring.items():
            if name in params:  # the recorder's only when recording
                params[name]['ros__parameters'].update(wiring)
        if args.supervisor and args.mode == 'lockstep':  # the sim waits too: no need to hurry
            params['safety_supervisor']['ros__parameters']['request_wait_s'] = min(
                2.0, args.command_timeout / 2)
        params['vehicle_sim']['ros__parameters'].update(sim, use_sim_time=False)
        if self.record:
            params['recorder']['ros__parameters'].update(
                output=str(self.out.resolve()), use_sim_time=False, sim_time_log=True,
                **recorder)
        params['run_monitor'] = {'ros__parameters': {'use_sim_time': sim_time}}
        return params

    def ros_args(self, wiring_file: Path) -> list[str]:
        out = ['--ros-args']
        for path in self.args.params:
            out += ['--params-file', str(path)]
        return out + ['--params-file', str(wiring_file)]

    # -- execution ----------------------------------------------------------------------------
    def execute(self) -> int:
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        from acc_common.runtime import clean_stale_shm
        ensure_loopback()
        stale = clean_stale_shm()
        if stale and not self.args.quiet:
            print(f'acc-run: removed {len(stale)} Fast DDS shared-memory files no process uses '
                  '(left by killed participants)', flush=True)
        os.environ['ACC_EXECUTOR'] = self.args.executor
        workdir = self.out
        workdir.mkdir(parents=True, exist_ok=True)
        for stale_report in (workdir / 'reports').glob('*.json'):  # of an earlier drive here
            stale_report.unlink()
        wiring = workdir / 'params.yaml'
        watched = () if self.record else self.expected_topics()
        wiring.write_text(yaml.safe_dump(self.wiring_params(watched), sort_keys=False))
        ros_args = self.ros_args(wiring)
        rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT,
                                                                   signal.SIGTERM)}
        try:
            if self.args.in_process:
                return self._in_process()
            return self._multi_process(ros_args, workdir)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            if rclpy.ok():
                rclpy.shutdown()

    def _recorder_params(self) -> dict[str, str]:
        """What the recorder records, and the topics its progress follows: all but those of
        nodes the scenario will hang (they stop, and the simulator must not wait for them)."""
        from acc_bringup.recorder import DEFAULT_TOPICS, PER_SAMPLE, SUPERVISED_TOPICS
        recorded = list(DEFAULT_TOPICS) + (list(SUPERVISED_TOPICS) if self.args.supervisor
                                           else [])
        silenced = self._outputs(self.planned_hangs)
        return {'topics': ','.join(recorded),
                'parameter_nodes': ','.join(s.name for s in self.graph),
                'progress_topics': ','.join(t for t in recorded
                                            if t in PER_SAMPLE and t not in silenced)}

    def _outputs(self, names: Sequence[str]) -> set[str]:
        out: set[str] = set()
        for spec in self.graph:
            if spec.name in names:
                out.update(spec.cls.io(self.node_params.get(spec.name, {}))[1])
        return out

    @property
    def planned_hangs(self) -> tuple[str, ...]:
        return tuple(f.node for f in self.scenario.faults if f.action == 'hang')

    def expected_topics(self, hung: Sequence[str] = ()) -> tuple[str, ...]:
        """Series topics this graph publishes at every sample (less those of ``hung`` nodes)."""
        from acc_bringup.monitor import SERIES_SPEC
        published = self._outputs([s.name for s in self.graph if s.name not in hung])
        return tuple(t for t in SERIES_SPEC if t in published)

    # -- fault injection ----------------------------------------------------------------------
    def _due_faults(self, sim_time_s: float) -> list:
        due = [f for f in self.pending_faults if f.at_s <= sim_time_s]
        for fault in due:
            self.pending_faults.remove(fault)
            self.injected.append({'node': fault.node, 'action': fault.action,
                                  'at_s': fault.at_s, 'injected_at_sim_s': sim_time_s})
            print(f'acc-run: fault injected at {sim_time_s:.2f} s sim: {fault.node} '
                  f'{fault.action}s', flush=True)
        return due

    @property
    def hung(self) -> tuple[str, ...]:
        """Nodes silent since a time of the drive: hung or killed by the scenario, or dead."""
        return tuple(dict.fromkeys(f['node'] for f in self.injected
                                   if f['action'] in SILENCING))

    @property
    def silenced(self) -> list[str]:
        """Nodes that wrote no report: hung ones killed at the end, and dead ones."""
        return [*self.killed, *(n for n in self.dead if n not in self.killed)]

    def _follow_clock(self, inject: Any) -> None:
        """With faults to inject, follow /clock in the monitor and ``inject(fault)`` each fault
        once the drive's sim time has reached it."""
        if not self.pending_faults:
            return
        from rosgraph_msgs.msg import Clock as ClockMsg

        from acc_common import topics
        from acc_common.conversions import stamp_ns

        def on_clock(msg: Any) -> None:
            if self.pending_faults:
                for fault in self._due_faults(stamp_ns(msg.clock) * 1e-9):
                    inject(fault)
        self._clock_sub = self.monitor.create_subscription(ClockMsg, '/clock', on_clock,
                                                           topics.CLOCK_QOS)

    @property
    def start_failed(self) -> bool:
        """The drive failed because the graph did not connect before ``t_0`` (the simulator
        says so by its exit code and its report, vehicle_sim.ending)."""
        return not self.interrupted and self.sim_ended == ending.START_FAILED

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.interrupted = True
        self.errors.append(f'interrupted by {signal.Signals(signum).name}')

    def _in_process(self) -> int:
        from acc_bringup.monitor import RunMonitor
        from acc_common.runtime import make_executor
        from rclpy.exceptions import ParameterException
        self.monitor = RunMonitor(watch_series=not self.record, watched=self.expected_topics(),
                                  progress_topics=self.expected_topics(self.planned_hangs))
        from acc_common.params import refuse_unknown_parameters
        nodes = []
        try:
            for spec in self.specs:
                nodes.append(spec.cls())
                refuse_unknown_parameters(nodes[-1])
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
        start = time.monotonic()
        by_name = {spec.name: node for spec, node in zip(self.specs, nodes)}

        def hang(fault: Any) -> None:  # the node is no longer executed: alive, but silent
            executor.remove_node(by_name[fault.node])
        self._follow_clock(hang)
        try:
            while not sim.done.done() and not self.interrupted:
                try:
                    executor.spin_until_future_complete(sim.done, timeout_sec=0.2)
                except Exception as err:  # noqa: BLE001 - a node's callback raised: report it
                    self.errors.append(f'a node raised {type(err).__name__}: {err}')
                    break
            self._note_sim_end(sim.collision, sim.stats)
            deadline = time.monotonic() + 10.0
            expected = self.expected_topics(self.hung)
            while (not self.interrupted and not self.monitor.has_all(self.n_messages, expected)
                   and time.monotonic() < deadline):
                executor.spin_once(timeout_sec=0.05)
            if self.record and not self.interrupted:
                published: Counter = Counter()
                for node in nodes:
                    published.update(node.published)
                recorder = nodes[-1]
                deadline = time.monotonic() + 10.0
                while time.monotonic() < deadline and any(
                        recorder.received.get(t, 0) < n for t, n in published.items()
                        if t in recorder.received):
                    executor.spin_once(timeout_sec=0.05)
        finally:
            self.wall_time_s = sim.wall_time_s or (time.monotonic() - start)
            self.sim_ended = sim.ended
            if sim.error:
                self.errors.append(f'vehicle_sim: {sim.error}')
            for spec in self.specs:
                self.node_exit[spec.name] = 0
            self.node_exit['vehicle_sim'] = sim.exit_code
            self.sim_stats = dict(sim.stats)
            executor.shutdown()
            for spec, node in zip(self.specs, nodes):
                if spec.name == 'recorder':
                    self._annotate(node)
                node.destroy_node()  # the recorder finalizes its file here
                self._count_published(spec.name, node.published)
                self._note_faults(spec.name, node.report_extra().get('faults', {}))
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
                                  progress_topics=self.expected_topics(self.planned_hangs))
        executor = make_executor(self.args.executor)
        executor.add_node(self.monitor)
        recorder = None
        if self.record:
            recorder = self.specs[-1].cls()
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
            self._follow_clock(lambda fault: os.kill(procs[fault.node].pid, signal.SIGSTOP
                                                     if fault.action == 'hang'
                                                     else signal.SIGKILL))
            while not self.interrupted:
                spin(0.05)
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
                deadline = time.monotonic() + 10.0
                while time.monotonic() < deadline and any(
                        recorder.received.get(t, 0) < n for t, n in published.items()
                        if t in recorder.received):
                    spin(0.05)
        finally:
            self._stop(procs)
            for handle in handles:
                handle.close()
            if recorder is not None:
                self._annotate(recorder)
                recorder.destroy_node()  # finalizes the recording, writes its report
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
                tail = (logs / f'{name}.log').read_text(errors='replace').splitlines()[-5:]
                text = (f'{name} exited with code {proc.returncode}; last lines:\n    '
                        + '\n    '.join(tail))
                if name in self.hung:  # hung on purpose: how it ends is not the drive's result
                    self.warnings.append(f'(hung by the scenario) {text}')
                else:
                    self.errors.append(text)
        if recorder is not None:
            self.node_exit['recorder'] = 0
        self.sim_stats = {}
        self._read_reports(workdir / 'reports')
        return self._conclude()

    def _judge_real_time(self, stats: dict, metrics: dict) -> None:
        """In real time a sample without its own command gets the last one again (zero-order
        hold): a few are the price of real time, a stall is a failure."""
        applied = max(1, stats.get('commands_applied', 0))
        late, stall = stats.get('late_commands', 0), stats.get('longest_stall_s', 0.0)
        wall = stats.get('longest_stall_wall_s', stall)
        metrics['real_time'] = {'late_commands': late, 'late_share': late / applied,
                                'longest_stall_s': stall, 'longest_stall_wall_s': wall}
        if wall > self.args.max_stall:
            self.errors.append(f'real time: the vehicle went {wall:.2f} s ({stall:.2f} s of sim '
                               f'time) without a fresh command (--max-stall {self.args.max_stall} '
                               's of wall time)')
        if late / applied > self.args.max_late_share:
            self.errors.append(f'real time: {late} of {applied} samples got no command of their '
                               f'own ({late / applied:.1%} > --max-late-share '
                               f'{self.args.max_late_share:.0%})')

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

    def _note_sim_end(self, collision: dict | None, stats: dict) -> None:
        """The simulator's word on how the drive ended: a collision ends it early, so fewer
        samples are expected than the scenario has."""
        if collision is not None:
            self.sim_collision = dict(collision)
            published = stats.get('samples_published')
            if published:
                self.n_messages = int(published)

    def _note_faults(self, node: str, faults: dict[str, int]) -> None:
        bad = {k: v for k, v in faults.items() if v}
        if bad:
            self.faults[node] = bad

    def _annotate(self, recorder: Any) -> None:
        """Store the scenario in the recording, so a closed-loop what-if can drive it again."""
        try:
            recorder.writer.add_metadata('acc_stack/scenario', {
                'name': self.scenario.name,
                'yaml': Path(self.scenario.source).read_text(encoding='utf-8'),
                'duration_s': str(self.args.duration or self.scenario.duration_s)})
        except (OSError, ConfigError) as err:
            self.errors.append(f'could not store the scenario in the recording: {err}')

    def _reports(self, folder: Path, exclude: str = ''):
        """``(node name, report)`` of every node that wrote its report at shutdown."""
        for spec in self.specs:
            path = folder / f'{spec.name}.json'
            if spec.name != exclude and path.is_file():
                yield spec.name, json.loads(path.read_text())

    def _published_counts(self, folder: Path, exclude: str) -> Counter:
        counts: Counter = Counter()
        for _, report in self._reports(folder, exclude):
            counts.update(report['published'])
        return counts

    def _read_reports(self, folder: Path) -> None:
        """Publication counts each node wrote at shutdown (and the recorder's counts)."""
        reports = dict(self._reports(folder))
        for spec in self.specs:
            if spec.name not in reports and spec.name not in self.silenced:
                text = f'{spec.name} wrote no report ({folder / spec.name}.json)'
                (self.warnings if spec.name in self.hung else self.errors).append(text)
        sim = reports.get('vehicle_sim')
        code = self.node_exit.get('vehicle_sim')
        self.sim_ended = ending.ENDED_BY_CODE.get(code) if code is not None else None
        if sim is not None:
            self.sim_ended = sim.get('ended') or self.sim_ended
            if sim.get('wall_time_s'):  # first to last sample, measured by the simulator
                self.wall_time_s = float(sim['wall_time_s'])
            self._note_sim_end(sim.get('collision'), sim.get('stats', {}))
            self.sim_stats = dict(sim.get('stats', {}))
        for name, report in reports.items():
            self._note_faults(name, report.get('faults', {}))
            self._count_published(name, report['published'])
            if name == 'recorder':
                self.recorded = report['recorded']
                self.recorder_error = report.get('error')

    def _count_published(self, node: str, counts: dict[str, int]) -> None:
        self.published_by[node] = dict(counts)

    @property
    def published(self) -> Counter:
        """Messages published per topic, summed over the nodes that reported."""
        total: Counter = Counter()
        for counts in self.published_by.values():
            total.update(counts)
        return total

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
            for proc in alive:
                proc.send_signal(sig)
            deadline = time.monotonic() + grace
            for proc in alive:
                try:
                    proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass

    # -- summary ------------------------------------------------------------------------------
    def _series(self) -> tuple[dict, dict[str, int]]:
        import numpy as np

        from acc_bringup.monitor import SERIES_SPEC
        """The drive's series and message counts per topic: from the recording if any."""
        from acc_bringup.analyze import load_series
        from acc_bringup.recording import RecordingReadError
        if not self.record:
            return self.monitor.series(), {t: self.monitor.counts[t] for t in self.monitor.topics}
        try:  # the same reading as acc-analyze: the two agree by construction
            series = load_series(self.out)
        except RecordingReadError as err:
            self.errors.append(f'recording unreadable: {err}')
            return self.monitor.series(), {}
        counts = {t: int(np.count_nonzero(np.isfinite(series[next(iter(fields))])))
                  for t, fields in SERIES_SPEC.items()}
        return series, counts

    def _conclude(self) -> int:
        from acc_bringup.closed_loop import collision_of
        from acc_bringup.monitor import safety_metrics, summary_metrics, write_trajectory
        from acc_common.node_tools import ALARMS
        from vehicle_sim.preventability import collision_line, judge
        series, counts = self._series()
        expected = self.expected_topics(self.hung)
        counts = {t: c for t, c in counts.items() if t in expected}
        short = {t: self.n_messages - c for t, c in counts.items() if c < self.n_messages}
        if short and not self.errors and not self.interrupted:
            self.errors.append(f'messages missing: {short}')
        sim_time = (self.n_messages - 1) * self.scenario.dt_s  # shorter after a collision
        recording = self._recording_summary()
        metrics: dict[str, Any] = {
            'scenario': self.scenario.name,
            'mode': 'in-process' if self.args.in_process else 'multi-process',
            'time_mode': self.args.mode,
            'executor': self.args.executor,
            'samples': len(series['t']),
            'sim_time_s': sim_time,
            'wall_time_s': self.wall_time_s,
            'real_time_factor': sim_time / self.wall_time_s if self.wall_time_s else None,
            'messages_per_topic': counts,
            'recording': recording,
            'node_exit_codes': self.node_exit,
            'input_faults': self.faults,
            'supervised': self.args.supervisor,
            'injected_faults': self.injected,
            'errors': self.errors,
            'warnings': self.warnings,
            'ok': not self.errors,
        }
        if len(series['t']) >= 2:
            metrics.update(summary_metrics(series))
            metrics['safety'] = safety_metrics(series)
        if self.args.mode == 'realtime' and self.sim_stats:
            self._judge_real_time(self.sim_stats, metrics)
        monitor = getattr(self, 'monitor', None)
        if monitor is not None:  # acc-run's own subscriptions (the series without a recording)
            self._note_faults('run_monitor', {'foreign_writer': sum(monitor.untrusted.values()),
                                              'malformed': sum(monitor.malformed.values())})
        alarms = {node: {k: v for k, v in faults.items() if k in ALARMS}
                  for node, faults in self.faults.items()}
        alarms = {node: kinds for node, kinds in alarms.items() if kinds}
        if alarms:  # an attack or a broken graph: the drive is not the one asked for
            self.errors.append(f'ATTACK or broken graph: untrusted, conflicting, future or '
                               f'malformed input dropped: {alarms}')
        collision = (collision_of(series) if len(series['t']) else None) or self.sim_collision
        figures = judge(self.scenario)
        metrics['collision'] = collision
        metrics.update(figures)
        if collision is not None:
            self.errors.append(collision_line(collision, figures))
        metrics['errors'] = self.errors
        metrics['ok'] = not self.errors
        self.metrics, self.series_data = metrics, series
        out = self.out
        try:
            out.mkdir(parents=True, exist_ok=True)
            (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
            if len(series['t']) >= 2:
                write_trajectory(series, out / 'trajectory.csv')
        except OSError as err:  # a full disk or a vanished directory: say so, never a traceback
            self.errors.append(f'could not write the summary to {out}: {err.strerror or err}')
            metrics['ok'] = False
        self._print_summary(metrics)
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_OK if not self.errors else EXIT_FAILED

    def _recording_summary(self) -> dict[str, Any] | None:
        """Published against recorded, per recorded topic; lost messages are errors.

        A node killed at the end of the drive (hung by the scenario) wrote no counts, so its
        topics are checked another way: a per-sample topic must hold every sample from the
        start up to the hang with no gap (see :meth:`_gaps_before_hang`), and /diagnostics is
        compared node by node (each node's statuses carry its name) for the nodes that did
        report.
        """
        from acc_common.topics import DIAGNOSTICS
        if not self.record:
            return None
        if self.recorder_error:
            self.errors.append(f'recorder: {self.recorder_error}')
        recorded = self.recorded or {}
        path = self.out / f'{self.out.name}_0.mcap'
        # counts at the source unknown for these (every node publishes /diagnostics)
        unknown = self._outputs(self.silenced) | ({DIAGNOSTICS} if self.silenced else set())
        # /parameter_events is published by rclpy itself: recorded, but not counted at the source.
        topics_ = {t: {'published': self.published.get(t), 'recorded': recorded.get(t, 0)}
                   for t in sorted(set(recorded) | {t for t in self.published
                                                    if t != '/recorder/progress'})}
        lost: dict[str, int] = {}
        per_sample = sorted(unknown & set(topics_) - {DIAGNOSTICS})
        gaps = self._gaps_before_hang(path, per_sample) if path.is_file() and per_sample else {}
        for topic, entry in topics_.items():
            if topic in unknown and topic == DIAGNOSTICS and path.is_file():
                entry.update(self._diagnostics_by_node(path))
            elif topic in unknown:
                entry['published'] = None
                if topic in gaps:
                    entry['gaps_before_hang'] = gaps[topic]
                    if gaps[topic]:
                        lost[topic] = gaps[topic]
            sent, kept = entry['published'], entry['recorded']
            if sent is not None and kept is not None and sent != kept:
                lost[topic] = sent - kept
        if lost and not self.interrupted:
            self.errors.append(f'recording lost messages: {lost}')
        return {'path': str(path), 'topics': topics_,
                'published': sum(c['published'] or 0 for c in topics_.values()),
                'recorded': sum(c['recorded'] for c in topics_.values()
                                if c['published'] is not None),
                'lost': sum(lost.values())}

    def _diagnostics_by_node(self, path: Path) -> dict[str, Any]:
        """/diagnostics of the nodes that reported, published against recorded, node by node
        (the recorded statuses of killed nodes are listed, but cannot be checked)."""
        from acc_bringup.recording import diagnostics_by_node
        from acc_common.topics import DIAGNOSTICS
        found = diagnostics_by_node(path)
        reporting = {n: c[DIAGNOSTICS] for n, c in self.published_by.items() if DIAGNOSTICS in c}
        return {'published': sum(reporting.values()),
                'recorded': sum(found.get(n, 0) for n in reporting),
                'recorded_from_killed': {n: found.get(n, 0) for n in self.silenced}}

    def _gaps_before_hang(self, path: Path, topics_: Sequence[str]) -> dict[str, int]:
        """Samples missing from each of ``topics_`` (of a node killed after its hang): every
        sample before the hang must be there, and none after the first that is not.  The
        recording keeps each message's own stamp as its publish time, so these are compared
        with the stamps of /clock (the recording is read once for all of them)."""
        import numpy as np

        from acc_bringup.recording import read_recording
        from acc_common.topics import CLOCK
        none = np.zeros(0, np.int64)
        channels = read_recording(path, {*topics_, CLOCK}, columns=dict.fromkeys(
            (*topics_, CLOCK), ()))
        samples = channels[CLOCK].publish_ns if CLOCK in channels else none
        hang_s = min(f['injected_at_sim_s'] for f in self.injected
                     if f['action'] in SILENCING)
        before = samples < round(hang_s * 1e9)
        gaps = {}
        for topic in topics_:
            stamps = channels[topic].publish_ns if topic in channels else none
            present = np.isin(samples, stamps)
            gaps[topic] = int(np.count_nonzero(before & ~present))
            late = int(np.count_nonzero(present & (np.cumsum(~present) > 0)))
            stray = int(np.count_nonzero(~np.isin(stamps, samples)))
            if late or stray:
                self.errors.append(f'{topic}: {late} samples recorded after one that is '
                                   f'missing, {stray} at no sample, although its node hung at '
                                   f'{hang_s:.2f} s')
        return gaps

    def _print_summary(self, m: dict[str, Any]) -> None:
        lines = [f'acc-run: scenario {m["scenario"]!r}, {m["mode"]}, {m["time_mode"]}, '
                 f'executor {m["executor"]}']
        if 'min_gap_m' in m:
            lines += [f'  minimum gap             {m["min_gap_m"]:.3f} m',
                      f'  max tracking error      {m["max_tracking_error_mps"]:.3f} m/s',
                      f'  final b_hat             {m["final_b_hat"]:.6e}']
        if m['wall_time_s']:
            lines.append(f'  wall time               {m["wall_time_s"]:.3f} s for '
                         f'{m["sim_time_s"]:.2f} s sim ({m["real_time_factor"]:.1f}x real time)')
        lines.append(f'  samples                 {m["samples"]} (expected {self.n_messages})')
        safety = m.get('safety')
        if safety:
            lines.append(f'  min TTC                 {safety["min_ttc_s"]:.2f} s; peak jerk '
                         f'{safety["peak_jerk_mps3"]:.2f} m/s^3 outside emergency braking')
            if m['supervised']:
                lines.append(f'  supervisor              override {safety["override_s"]:.2f} s, '
                             f'fallback {safety["fallback_s"]:.2f} s, fault '
                             f'{safety["fault_s"]:.2f} s, {safety["transitions"]} transitions')
        if m.get('preventable') is not None:
            margin = m['reference_margin_m']
            lines.append('  preventable             ' + (
                f'yes: the reference (AEB model) stops with {margin:.2f} m to spare'
                if m['preventable'] else 'no: the reference (AEB model) collides too'))
        rt = m.get('real_time')
        if rt:
            lines.append(f'  real time               {rt["late_commands"]} samples held the last '
                         f'command ({rt["late_share"]:.1%}), longest stall '
                         f'{rt["longest_stall_wall_s"]:.2f} s wall ({rt["longest_stall_s"]:.2f} s '
                         'sim)')
        for fault in m['injected_faults']:
            lines.append(f'  fault injected          {fault["node"]} {fault["action"]} at '
                         f'{fault["injected_at_sim_s"]:.2f} s sim')
        rec = m.get('recording')
        if rec:
            lines.append(f'  recorded                {rec["recorded"]} of {rec["published"]} '
                         f'messages published ({rec["lost"]} lost) in {rec["path"]}')
        lines.append(f'  output                  {self.out}')
        for node, faults in m['input_faults'].items():
            lines.append(f'  WARNING: {node} counted input faults {faults} (safe outputs were '
                         'sent: the drive is not the nominal one)')
        for warning in m['warnings']:
            lines.append(f'  WARNING: {warning}')
        for err in m['errors']:
            lines.append(f'  ERROR: {err}')
        lines.append('  result                  ' + ('ok' if m['ok'] else 'FAILED'))
        print('\n'.join(lines), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        run = Run(args)
    except ConfigError as err:  # includes RecordingError: an output path that cannot be written
        print(f'acc-run: {err}', file=sys.stderr)
        return EXIT_USAGE
    code = run.execute()
    if code == EXIT_FAILED and run.start_failed and args.startup_retries > 0:
        return retry_start(run, argv, args.startup_retries)
    return code


def retry_start(run: Run, argv: list[str], retries: int) -> int:
    """Start the drive again in a fresh process after the graph did not connect.

    Nothing of the drive happened (the failure is before ``t_0``); the failed attempt's output
    (logs, metrics) is kept beside the new one as ``<out>.failed-start``.
    """
    import shutil
    kept = run.out.with_name(run.out.name + '.failed-start')
    shutil.rmtree(kept, ignore_errors=True)
    run.out.rename(kept)
    print(f'acc-run: the graph did not connect; starting it again with fresh processes '
          f'({retries} retr{"y" if retries == 1 else "ies"} left; the failed start is in '
          f'{kept})', flush=True)
    child = subprocess.Popen([sys.executable, '-m', 'acc_bringup.run', *argv,
                              '--out', str(run.out), '--startup-retries', str(retries - 1)],
                             start_new_session=True)  # signals reach it through us, once

    def forward(signum: int, frame: Any) -> None:  # Ctrl-C or a kill of acc-run's own pid
        child.send_signal(signum)
    previous = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return child.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == '__main__':
    sys.exit(main())
