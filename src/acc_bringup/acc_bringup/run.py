"""``acc-run``: start the ACC graph, drive a scenario, summarise (and keep) the run.

By default every node runs in its own process, as a launch file would start them; with
``--in-process`` all four share one executor in this process.  The run monitor always runs in
this process.  Ctrl-C or SIGTERM is forwarded to every node, which shuts down cleanly; the exit
code is non-zero if the drive failed or any node died.

Output directory (``--out DIR``): ``metrics.json`` (summary), ``trajectory.csv`` (the lesson's
columns, row for row), ``params.yaml`` (the wiring given to the nodes) and ``logs/`` (one log per
node process).  Recordings go beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import yaml

from acc_common.config import ConfigError
from acc_common.runtime import EXECUTORS, ensure_loopback

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='acc-run', description='Drive a scenario with the ACC node graph and summarise it.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--scenario', default='reference',
                        help='shipped scenario name or path of a scenario YAML file')
    parser.add_argument('--params', action='append', default=[], metavar='FILE',
                        help='ROS parameters YAML (node_name: ros__parameters: ...); repeatable')
    parser.add_argument('--duration', type=float, default=0.0, metavar='S',
                        help='drive length in sim seconds; 0 = the scenario\'s')
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help='write metrics.json, trajectory.csv and logs here')
    parser.add_argument('--in-process', action='store_true',
                        help='all nodes on one executor in this process')
    parser.add_argument('--executor', choices=EXECUTORS, default='events',
                        help='rclpy executor of every node')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                        help='time mode of the simulator')
    parser.add_argument('--command-timeout', type=float, default=5.0, metavar='S',
                        help='lockstep: wall time to wait for a command before failing')
    parser.add_argument('--startup-timeout', type=float, default=60.0, metavar='S',
                        help='wall time to wait for the graph to connect')
    parser.add_argument('--no-sim-time', action='store_true',
                        help='controllers do not subscribe to /clock (use_sim_time false)')
    parser.add_argument('--quiet', action='store_true', help='print only the summary')
    return parser


class Run:
    """One drive: the graph, the monitor, and the bookkeeping of how it ended."""

    def __init__(self, args: argparse.Namespace) -> None:
        from vehicle_sim.scenario import load_scenario
        self.args = args
        self.scenario = load_scenario(args.scenario)
        if args.duration > 0:
            self.scenario = type(self.scenario)(**{**self.scenario.__dict__,
                                                   'duration_s': args.duration})
        for path in args.params:
            if not Path(path).is_file():
                raise ConfigError(f'--params {path}: no such file')
        self.n_messages = self.scenario.sample_count + 1
        self.errors: list[str] = []
        self.node_exit: dict[str, int | None] = {}
        self.interrupted = False
        self.wall_time_s: float | None = None

    # -- parameters ---------------------------------------------------------------------------
    def wiring_params(self, monitor_topics: Sequence[str]) -> dict[str, Any]:
        from acc_bringup.graph import start_condition
        args = self.args
        sim = {'scenario': self.scenario.source, 'mode': args.mode,
               'duration_s': float(args.duration), 'command_timeout_s': args.command_timeout,
               'start_timeout_s': args.startup_timeout,
               **start_condition(extra_subscriptions=monitor_topics)}
        sim_time = not args.no_sim_time
        params = {'vehicle_sim': {'ros__parameters': {**sim, 'use_sim_time': False}}}
        for name in ('acc_outer', 'adaptive_inner', 'rls_monitor', 'run_monitor'):
            params[name] = {'ros__parameters': {'use_sim_time': sim_time}}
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

        from acc_bringup.monitor import WATCHED
        ensure_loopback()
        os.environ['ACC_EXECUTOR'] = self.args.executor
        out = self.args.out
        workdir = Path(out) if out else Path(tempfile.mkdtemp(prefix='acc-run-'))
        workdir.mkdir(parents=True, exist_ok=True)
        wiring = workdir / 'params.yaml'
        wiring.write_text(yaml.safe_dump(self.wiring_params(tuple(WATCHED)), sort_keys=False))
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

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.interrupted = True
        self.errors.append(f'interrupted by {signal.Signals(signum).name}')

    def _in_process(self) -> int:
        from acc_bringup.graph import NODES
        from acc_bringup.monitor import RunMonitor
        from acc_common.runtime import make_executor
        from rclpy.exceptions import ParameterException
        self.monitor = RunMonitor()
        nodes = []
        try:
            for spec in NODES:
                nodes.append(spec.cls())
        except (ConfigError, ParameterException) as err:
            self.errors.append(f'refused configuration: {err}')
            self.node_exit = {spec.name: (2 if i == len(nodes) else None)
                              for i, spec in enumerate(NODES)}
            self.wall_time_s = None
            for node in nodes:
                node.destroy_node()
            return self._conclude()
        sim = nodes[0]
        executor = make_executor(self.args.executor)
        for node in (self.monitor, *nodes):
            executor.add_node(node)
        start = time.monotonic()
        try:
            while not sim.done.done() and not self.interrupted:
                executor.spin_until_future_complete(sim.done, timeout_sec=0.2)
            deadline = time.monotonic() + 10.0
            while (not self.interrupted and not self.monitor.has_all(self.n_messages)
                   and time.monotonic() < deadline):
                executor.spin_once(timeout_sec=0.05)
        finally:
            self.wall_time_s = sim.wall_time_s or (time.monotonic() - start)
            if sim.error:
                self.errors.append(f'vehicle_sim: {sim.error}')
            for spec in NODES:
                self.node_exit[spec.name] = 0
            self.node_exit['vehicle_sim'] = sim.exit_code
            self.sim_stats = dict(sim.stats)
            executor.shutdown()
            for node in nodes:
                node.destroy_node()
        return self._conclude()

    def _multi_process(self, ros_args: list[str], workdir: Path) -> int:
        from acc_bringup.graph import NODES
        from acc_bringup.monitor import RunMonitor
        from acc_common.runtime import make_executor
        self.monitor = RunMonitor()
        executor = make_executor(self.args.executor)
        executor.add_node(self.monitor)
        logs = workdir / 'logs'
        logs.mkdir(exist_ok=True)
        procs: dict[str, subprocess.Popen] = {}
        handles = []
        start = time.monotonic()
        try:
            for spec in NODES:
                handle = open(logs / f'{spec.name}.log', 'w', encoding='utf-8')
                handles.append(handle)
                procs[spec.name] = subprocess.Popen(
                    [sys.executable, '-m', spec.module, *ros_args], stdout=handle,
                    stderr=subprocess.STDOUT, env=os.environ.copy(),
                    start_new_session=True)  # signals reach them only through us
            sim = procs['vehicle_sim']
            while not self.interrupted:
                executor.spin_once(timeout_sec=0.05)
                if sim.poll() is not None:
                    break
                dead = [n for n, p in procs.items() if p.poll() is not None]
                if dead:
                    self.errors += [f'{n} died (exit code {procs[n].returncode})' for n in dead]
                    break
            deadline = time.monotonic() + 10.0
            while (sim.returncode == 0 and not self.interrupted
                   and not self.monitor.has_all(self.n_messages) and time.monotonic() < deadline):
                executor.spin_once(timeout_sec=0.05)
            self.wall_time_s = self._sim_wall_time(logs / 'vehicle_sim.log') or (
                time.monotonic() - start)
        finally:
            self._stop(procs)
            for handle in handles:
                handle.close()
            executor.shutdown()
        for name, proc in procs.items():
            self.node_exit[name] = proc.returncode
            if proc.returncode not in (0, None):
                tail = (logs / f'{name}.log').read_text(errors='replace').splitlines()[-5:]
                self.errors.append(f'{name} exited with code {proc.returncode}; last lines:\n    '
                                   + '\n    '.join(tail))
        self.sim_stats = {}
        return self._conclude()

    @staticmethod
    def _sim_wall_time(log: Path) -> float | None:
        """The sim's own measurement of the drive (first to last sample), from its log."""
        for line in reversed(log.read_text(errors='replace').splitlines()):
            if ' s sim in ' in line:
                try:
                    return float(line.split(' s sim in ')[1].split(' s wall')[0])
                except (IndexError, ValueError):
                    return None
        return None

    @staticmethod
    def _stop(procs: dict[str, subprocess.Popen]) -> None:
        """SIGINT every node still running, then SIGTERM, then SIGKILL, with deadlines."""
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
    def _conclude(self) -> int:
        from acc_bringup.monitor import summary_metrics, write_trajectory
        series = self.monitor.series()
        counts = {t: self.monitor.counts[t] for t in self.monitor.topics}
        short = {t: self.n_messages - c for t, c in counts.items() if c < self.n_messages}
        if short and not self.errors:
            self.errors.append(f'messages missing at the monitor: {short}')
        sim_time = self.scenario.sample_count * self.scenario.dt_s
        metrics: dict[str, Any] = {
            'scenario': self.scenario.name,
            'mode': 'in-process' if self.args.in_process else 'multi-process',
            'time_mode': self.args.mode,
            'executor': self.args.executor,
            'samples': len(series['t']),
            'sim_time_s': sim_time,
            'wall_time_s': self.wall_time_s,
            'real_time_factor': sim_time / self.wall_time_s if self.wall_time_s else None,
            'messages_received': counts,
            'node_exit_codes': self.node_exit,
            'errors': self.errors,
            'ok': not self.errors,
        }
        if len(series['t']) >= 2:
            metrics.update(summary_metrics(series))
        self.metrics, self.series_data = metrics, series
        if self.args.out:
            out = Path(self.args.out)
            (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
            if len(series['t']) >= 2:
                write_trajectory(series, out / 'trajectory.csv')
        self._print_summary(metrics)
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_OK if not self.errors else EXIT_FAILED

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
        if self.args.out:
            lines.append(f'  output                  {self.args.out}')
        for err in m['errors']:
            lines.append(f'  ERROR: {err}')
        lines.append('  result                  ' + ('ok' if m['ok'] else 'FAILED'))
        print('\n'.join(lines), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        run = Run(args)
    except ConfigError as err:
        print(f'acc-run: {err}', file=sys.stderr)
        return EXIT_USAGE
    return run.execute()


if __name__ == '__main__':
    sys.exit(main())
