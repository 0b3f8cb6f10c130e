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
import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import yaml

from acc_common.config import ConfigError
from acc_common.bus import claim_domain, parse_domain
from acc_common.runtime import EXECUTORS, ensure_loopback
from vehicle_sim import ending

from acc_common.shipped import shipped_params
from acc_bringup.run_common import (CONTROLLERS, EXIT_COLLISION, EXIT_FAILED,  # noqa: F401
                                     EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, SILENCING)
from acc_bringup import run_launch, run_wiring
from acc_bringup.run_common import RunParts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='acc-run', description='Drive a scenario with the ACC node graph and summarise it.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--scenario', default=None,
                        help='shipped scenario name or path of a scenario YAML file (default: '
                             'reference; with --platoon, platoon_dip, a string\'s test drive)')
    parser.add_argument('--params', action='append', default=[], metavar='FILE',
                        help='ROS parameters YAML (node_name: ros__parameters: ...), or the '
                             'name of a shipped one (supervised); repeatable')
    parser.add_argument('--duration', type=seconds, default=0.0, metavar='S',
                        help='drive length in sim seconds; 0 = the scenario\'s')
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help='output and recording directory; default runs/<scenario>-<time>')
    parser.add_argument('--no-record', action='store_true',
                        help='do not record the run to MCAP')
    parser.add_argument('--platoon', type=int, default=0, metavar='N',
                        help='a lead and N followers, each car\'s stack under /car<i> '
                        '(acc_bringup.run_platoon); 0 = one vehicle')
    parser.add_argument('--in-process', action='store_true',
                        help='all nodes on one executor in this process')
    parser.add_argument('--executor', choices=EXECUTORS, default='events',
                        help='rclpy executor of every node')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='time mode of the simulator')
    parser.add_argument('--max-stall', type=seconds, default=1.0, metavar='S',
                        help='real time: fail the drive when the vehicle went longer than this '
                             '(wall time) without a fresh command (held commands in a row)')
    parser.add_argument('--max-latency', type=seconds, default=0.1, metavar='S',
                        help='real time: fail the drive when the 99th percentile of the '
                             'latency from a state sample to the command that answers it '
                             'exceeds this (default 0.1 s: ten samples)')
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
    parser.add_argument('--tunable', nargs='+', default=[], metavar='NODE',
                        help='let these nodes take parameter changes while the drive runs '
                             '(ros2 param set); each one is logged and named in the summary, '
                             'and the drive is not a plain ok. Without it every node refuses '
                             'them')
    parser.add_argument('--domain', type=parse_domain, default=None, metavar='N|auto',
                        help='the ROS domain of this drive: auto (default, unless ROS_DOMAIN_ID '
                             'is set) takes one no other graph on this machine uses; a number '
                             'is refused while another acc-run holds it')
    parser.add_argument('--live', type=port, nargs='?', const=8765, default=None,
                        metavar='PORT',
                        help='serve the drive live to Foxglove: every topic on a WebSocket '
                             'server on 127.0.0.1:PORT (default 8765; docs/running.md)')
    parser.add_argument('--unauthenticated', action='store_true',
                        help='no message key for this drive: nothing is signed or verified, '
                             'writers are judged by their node names alone (said in the '
                             'summary); by default every message carries a MAC under a fresh '
                             'key (docs/threat_model.md)')
    return parser


def port(text: str) -> int:
    """A TCP port, 1-65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a port number') from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f'{text!r}: give a port in 1..65535')
    return value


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


class Run(RunParts):
    """One drive: the graph, the monitor, and the bookkeeping of how it ended.

    Its state is :class:`~acc_bringup.run_common.RunParts`, set up here; its parts are plain
    functions over that state, by responsibility: :mod:`~acc_bringup.run_wiring` (what each
    node is given), :mod:`~acc_bringup.run_launch` (starting, watching, stopping the graph)
    and :mod:`~acc_bringup.run_summary` (reports, recording, verdict, summary); this class
    runs them (:meth:`execute`)."""

    def __init__(self, args: argparse.Namespace) -> None:
        from vehicle_sim.scenario import load_scenario
        self.args = args
        args.scenario = args.scenario or 'reference'
        self.scenario = load_scenario(args.scenario)
        if args.duration > 0:
            self.scenario = type(self.scenario)(**{**self.scenario.__dict__,
                                                   'duration_s': args.duration})
        args.params = [shipped_params(p) for p in args.params]
        self.n_messages = self.scenario.sample_count + 1
        self.record = not args.no_record
        made = args.out is None
        if made:
            args.out = unique_run_dir(Path('runs') / f'{self.scenario.name}-'
                                                     f'{time.strftime("%Y%m%d-%H%M%S")}')
        self.out = Path(args.out)
        from acc_recordings.bag import check_writable
        # before anything starts: fail now, naming the path (logs, reports and the summary go
        # there even without a recording)
        check_writable(self.out, min_free_bytes=64 * 2**20 if self.record else 2**20)
        from acc_bringup.graph import RECORDER, SUPERVISED_WIRING, graph_nodes
        from acc_common.shipped import merged_parameters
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
        from acc_bringup.graph import check_parameter_names
        for path in args.params:  # a typo in a file is one line before anything starts
            for node, values in merged_parameters([path]).items():
                check_parameter_names(node, values, f'--params {path}: ')
        names = [spec.name for spec in self.graph]
        tunable = set(names) | ({RECORDER.name} if self.record else set())
        for name in getattr(args, 'tunable', ()):
            if name not in tunable:
                raise ConfigError(f'--tunable: no node {name!r} in this graph; nodes: '
                                  f'{", ".join(sorted(tunable))}')
        for fault in self.scenario.faults:
            if fault.node not in names or fault.node == 'vehicle_sim':
                raise ConfigError(f'scenario {self.scenario.name!r}: fault on {fault.node!r}: '
                                  f'not a node that can {fault.action} (one of '
                                  f'{[n for n in names if n != "vehicle_sim"]})')
        self.pending_faults = list(self.scenario.faults)
        self.injected: list[dict[str, Any]] = []
        self._close_fault_follower: Any = None  # set while a thread follows /clock for faults
        self.published_by: dict[str, dict[str, int]] = {}  # node -> topic -> count
        self.faults: dict[str, dict[str, int]] = {}
        #: parameter changes from outside each node refused or (--tunable) took
        self.parameter_changes: dict[str, dict[str, list]] = {}
        self.recorded: dict[str, int] | None = None
        self.recorder_error: str | None = None
        self.live_served: dict[str, int] | None = None
        self.node_latency: dict[str, dict] = {}
        self.errors: list[str] = []
        self.warnings: list[str] = []
        self.node_exit: dict[str, int | None] = {}
        self.killed: list[str] = []  # hung nodes killed at the end (they wrote no report)
        #: controllers that died during a supervised lockstep drive, which went on without them
        self.dead: dict[str, dict[str, Any]] = {}
        self.interrupted = False
        self.wall_time_s: float | None = None
        self.machine: dict[str, Any] | None = None
        #: How the simulator says the drive ended (vehicle_sim.ending), once it has.
        self.sim_ended: str | None = None
        self.sim_collision: dict | None = None  # the simulator's report of a contact
        self.sim_stats: dict[str, Any] = {}  # the simulator's counts (its report)
        # last: a bus of the drive's own (acc_common.bus), held until execute() ends
        asked = args.domain if args.domain is not None else os.environ.get('ROS_DOMAIN_ID')
        try:
            self.lease = claim_domain(asked or 'auto', str(self.out))
        except ConfigError:
            if made:  # refused: leave no empty run directory behind
                self.out.rmdir()
            raise

    # -- parameters ---------------------------------------------------------------------------


    # -- execution ----------------------------------------------------------------------------
    def execute(self) -> int:
        """Drive on the domain leased for it, and let the lease go at the end."""
        os.environ['ROS_DOMAIN_ID'] = str(self.lease.domain)  # this process and its children
        if not self.args.quiet:
            print(f'acc-run: ROS domain {self.lease.domain} (join it: '
                  f'{self.lease.join_hint()})', flush=True)
        if self.lease.others:
            self.warnings.append(f'ROS domain {self.lease.domain} is crowded: '
                                 f'{self.lease.others} DDS participants of other graphs were on '
                                 'it at the start (their messages are judged by their MACs; '
                                 '--domain auto takes a domain of its own)')
            print(f'acc-run: {self.warnings[-1]}', flush=True)
        try:
            return self._execute()
        finally:
            self.lease.release()

    def _execute(self) -> int:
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
        # a fresh key for this drive, readable by this user only (acc_common.trust)
        from acc_common.trust import drive_key
        self.key_file: Path | None = None
        self.message_key: Any = None
        if self.args.unauthenticated:  # no earlier drive's key left beside this one
            (workdir / 'drive.key').unlink(missing_ok=True)
        else:
            self.key_file, self.message_key = drive_key(workdir)
        wiring = workdir / 'params.yaml'
        watched = () if self.record else run_wiring.expected_topics(self)
        wiring.write_text(yaml.safe_dump(run_wiring.wiring_params(self, watched), sort_keys=False))
        ros_args = run_wiring.ros_args(self, wiring)
        rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
        if self.args.quiet:  # the summary only: this process's nodes say warnings and errors
            from rclpy.logging import LoggingSeverity, set_logger_level
            set_logger_level('', LoggingSeverity.WARN)
        on_signal = functools.partial(run_launch.on_signal, self)
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if self.args.in_process:
                return run_launch.in_process(self)
            return run_launch.multi_process(self, ros_args, workdir)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            if rclpy.ok():
                rclpy.shutdown()





    # -- fault injection ----------------------------------------------------------------------




    @property
    def start_failed(self) -> bool:
        """The drive failed because the graph did not connect before ``t_0`` (the simulator
        says so by its exit code and its report, vehicle_sim.ending)."""
        return not self.interrupted and self.sim_ended == ending.START_FAILED















    # -- summary ------------------------------------------------------------------------------







def unique_run_dir(path: Path) -> Path:
    """``path``, or ``path-2``, ``path-3``, ... where it exists: two drives started in the same
    second get directories of their own (created here, atomically)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        candidate = path if n == 1 else path.with_name(f'{path.name}-{n}')
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            continue
    raise ConfigError(f'{path}: 999 run directories of this second exist already')


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.scenario is None:  # the reference drive; a platoon's: one whose lead dips (the
        # reference's lead drives off from 0 m/s behind no one: a ratio of 1107 to the car
        # ahead, printed as ok)
        args.scenario = 'platoon_dip' if args.platoon else 'reference'
    if not args.platoon:  # a scenario with a platoon section is a platoon's drive
        from vehicle_sim.platoon import section_vehicles
        args.platoon = section_vehicles(args.scenario)
    if args.platoon:
        if args.tunable:
            print('acc-run: --tunable is for a single car\'s graph, not a platoon',
                  file=sys.stderr)
            return EXIT_USAGE
        from acc_bringup.run_platoon import run_platoon
        return run_platoon(args)
    try:
        run = Run(args)
    except ConfigError as err:  # includes RecordingError: an output path that cannot be written
        print(f'acc-run: {err}', file=sys.stderr)
        return EXIT_USAGE
    code = run.execute()
    run.lease.release()  # the retry's process takes the domain anew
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
