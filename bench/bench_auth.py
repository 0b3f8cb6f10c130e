#!/usr/bin/env python3
"""What message authentication costs a drive: authenticated against ``--unauthenticated``.

The reference drive, recorded, in one process and with a process per node, the four cases
interleaved round by round (the machine is shared and noisy).  For each pair it prints the
medians of the drive time (the simulator's own, t_0 to the last sample) and of the CPU
seconds of the whole case (every process of it), their ratios, and a 90 % bootstrap interval
of each ratio of medians (resampling the rounds of each case), so a ratio is read with its
noise.  CPU is the steadier figure where the processes wait on each other: the drive time of
a process per node spreads by 1.1-2.3x from run to run by itself.

Usage: bench/bench_auth.py [--repeat N] [--duration S] [--no-processes]
Nothing here is asserted (speed is never a test).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_drive import Drive, cpu_s, graph_in_process, graph_processes  # noqa: E402

from vehicle_sim.scenario import load_scenario  # noqa: E402


def ratio_interval(signed: list[float], unsigned: list[float], draws: int = 4000,
                   seed: int = 1) -> tuple[float, float, float]:
    """The ratio of the medians and its 5th and 95th bootstrap percentiles."""
    rng = np.random.default_rng(seed)
    a, b = np.asarray(signed), np.asarray(unsigned)
    ratios = (np.median(rng.choice(a, (draws, a.size)), axis=1)
              / np.median(rng.choice(b, (draws, b.size)), axis=1))
    return float(np.median(a) / np.median(b)), *map(float, np.percentile(ratios, [5, 95]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=6)
    parser.add_argument('--duration', type=float, default=0.0, help='0 = the scenario\'s')
    parser.add_argument('--no-processes', action='store_true')
    opts = parser.parse_args()
    duration = opts.duration if opts.duration > 0 else load_scenario('reference').duration_s
    cases: list[tuple[str, Callable[[], Drive]]] = [
        ('one process', lambda: graph_in_process(duration, [])),
        ('one process, unauthenticated',
         lambda: graph_in_process(duration, ['--unauthenticated'])),
    ]
    if not opts.no_processes:
        cases += [
            ('a process per node', lambda: graph_processes(duration, [])),
            ('a process per node, unauthenticated',
             lambda: graph_processes(duration, ['--unauthenticated'])),
        ]
    drive: dict[str, list[float]] = {name: [] for name, _ in cases}
    cpu: dict[str, list[float]] = {name: [] for name, _ in cases}
    node_cpu: dict[str, dict[str, list[float]]] = {name: {} for name, _ in cases}
    for k in range(opts.repeat):
        order = cases if k % 2 == 0 else cases[::-1]  # neither case always runs first
        for name, fn in order:
            before = cpu_s()
            run = fn()
            cpu[name].append(cpu_s() - before)
            drive[name].append(run.drive_s)
            for node, seconds in (run.node_cpu or {}).items():
                node_cpu[name].setdefault(node, []).append(seconds)
        print(f'  round {k + 1}/{opts.repeat} done', file=sys.stderr, flush=True)
    print(f'reference drive, {duration:.0f} s sim, recorded; {opts.repeat} interleaved rounds')
    print('| case | drive time, median (min-max) | CPU, median (min-max) |')
    print('|---|---|---|')
    for name, _ in cases:
        d, c = drive[name], cpu[name]
        print(f'| {name} | {statistics.median(d):.2f} s ({min(d):.2f}-{max(d):.2f}) | '
              f'{statistics.median(c):.2f} s ({min(c):.2f}-{max(c):.2f}) |')
    print('| pair | drive time: authenticated / not, 90 % interval | CPU: authenticated / not, '
          '90 % interval |')
    print('|---|---|---|')
    for signed in [name for name, _ in cases if not name.endswith('unauthenticated')]:
        unsigned = f'{signed}, unauthenticated'
        rd = ratio_interval(drive[signed], drive[unsigned])
        rc = ratio_interval(cpu[signed], cpu[unsigned])
        print(f'| {signed} | {rd[0]:.3f} ({rd[1]:.3f}-{rd[2]:.3f}) | '
              f'{rc[0]:.3f} ({rc[1]:.3f}-{rc[2]:.3f}) |')
    auth_cpu, plain_cpu = (node_cpu.get('a process per node', {}),
                           node_cpu.get('a process per node, unauthenticated', {}))
    if auth_cpu:  # where a process per node spends it (acc-run's own: 'recorder')
        print('| a process per node: process | CPU authenticated, median | not | ratio '
              '(90 % interval) |')
        print('|---|---|---|---|')
        for node in sorted(auth_cpu):
            a, b = auth_cpu[node], plain_cpu.get(node)
            if b:
                r = ratio_interval(a, b)
                print(f'| {node} | {statistics.median(a):.2f} s | {statistics.median(b):.2f} s '
                      f'| {r[0]:.3f} ({r[1]:.3f}-{r[2]:.3f}) |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
