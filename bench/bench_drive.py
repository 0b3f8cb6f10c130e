#!/usr/bin/env python3
"""Wall time of the lockstep reference drive, as ratios against a baseline in this process.

Baseline: the offline closed loop (the same cores, no ROS) run in this process.  Measured:
the node graph in one process with each executor, and (optionally) acc-run with a process per
node, without recording (bench/bench_recording.py measures what the recorder adds).  For the
graph, the drive time is the simulator's own measurement from publishing t_0 to
the last sample (start-up and discovery excluded; reported separately).

Usage: bench/bench_drive.py [--repeat N] [--duration S] [--no-processes]
Prints a table; nothing here is asserted (speed is never a test).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

from acc_bringup.closed_loop import simulate  # noqa: E402
from acc_bringup.run import Run, build_parser  # noqa: E402
from vehicle_sim.scenario import load_scenario  # noqa: E402


def graph_in_process(executor: str, duration: float) -> tuple[float, float]:
    out = tempfile.mkdtemp(prefix='acc-bench-')
    args = build_parser().parse_args(['--in-process', '--executor', executor, '--quiet',
                                      '--duration', str(duration), '--no-record', '--out', out])
    run = Run(args)
    start = time.perf_counter()
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        code = run.execute()
    total = time.perf_counter() - start
    if code != 0:
        raise RuntimeError(f'in-process drive failed: {run.errors}')
    return run.wall_time_s, total


def graph_processes(executor: str, duration: float) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--executor', executor,
                               '--duration', str(duration), '--out', out, '--no-record'],
                              capture_output=True, text=True)
        total = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(proc.stdout + proc.stderr)
        return json.loads(Path(out, 'metrics.json').read_text())['wall_time_s'], total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--duration', type=float, default=0.0, help='0 = the scenario\'s')
    parser.add_argument('--no-processes', action='store_true')
    opts = parser.parse_args()
    scenario = load_scenario('reference')
    if opts.duration > 0:
        scenario = type(scenario)(**{**scenario.__dict__, 'duration_s': opts.duration})
    steps = scenario.sample_count + 1
    sim_s = scenario.sample_count * scenario.dt_s
    cases = [('offline closed loop (baseline)', lambda: (None, None))]
    timings: dict[str, list[tuple[float, float]]] = {}

    def baseline():
        start = time.perf_counter()
        simulate(scenario)
        took = time.perf_counter() - start
        return took, took

    cases = [('offline closed loop, no ROS (baseline)', baseline),
             ('graph in one process, EventsExecutor', lambda: graph_in_process(
                 'events', opts.duration)),
             ('graph in one process, SingleThreadedExecutor', lambda: graph_in_process(
                 'single', opts.duration))]
    if not opts.no_processes:
        cases += [('graph, one process per node, EventsExecutor', lambda: graph_processes(
            'events', opts.duration))]
    for name, fn in cases:
        timings[name] = [fn() for _ in range(opts.repeat)]
        print(f'  measured {name}', file=sys.stderr, flush=True)
    base = statistics.median(t for t, _ in timings[cases[0][0]])
    res = time.get_clock_info('perf_counter').resolution
    print(f'reference drive: {steps} samples, {sim_s:.2f} s sim; {opts.repeat} runs each; '
          f'timer resolution {res:.0e} s; python {sys.version.split()[0]}')
    print(f'{"case":48s} {"drive s (min/median)":>22s} {"x real time":>11s} '
          f'{"us/step":>8s} {"/ baseline":>10s} {"process s":>9s}')
    for name, _ in cases:
        drives = [t for t, _ in timings[name]]
        med = statistics.median(drives)
        total = statistics.median(t for _, t in timings[name])
        print(f'{name:48s} {min(drives):10.3f} /{med:9.3f} {sim_s / med:11.1f} '
              f'{med / steps * 1e6:8.0f} {med / base:10.2f} {total:9.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
