#!/usr/bin/env python3
"""Wall time of the lockstep reference drive, as ratios against baselines in this process.

Baselines, run in this process: the lesson's listing (``run_simulation`` of section 9,
loaded from the seed text beside the checkout when it is there), the offline closed loop
(the same cores as the graph, no ROS), and a bare rclpy ring of the graph's message pattern
with none of the project's code (bench/ring.py: what the transport alone costs, in one process
and with a process per node; also its pattern before acc_outer's one message, when it also
published /acc/accel_ref for adaptive_inner). Measured:
the node graph in one process and with a process per node, recorded as ``acc-run`` records
by default (every message signed and verified, acc_common.trust), and the variants that show
what a choice costs: without message authentication (``--unauthenticated``), ``/clock`` every
sample
(``clock_period_samples: 1``, the graph before it went to every 10th), not recorded, and a
process per node over shared memory instead of UDP on loopback (the default). The cases are
interleaved round by round and medians reported (the machine is shared). For the graph, the
drive time is the simulator's own measurement from publishing t_0 to the last sample (start-up
and discovery excluded; the whole process time is the next to last column), and CPU the
core-seconds the whole case used, every process of it (start-up included; 2 cores here).

Usage: bench/bench_drive.py [--repeat N] [--duration S] [--no-processes]
Prints a table of each case's median, 90th percentile and maximum over the N rounds, and the
ratio to the listing timed in the same run (with the full reference drive); nothing here is
asserted (speed is never a test).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, NamedTuple

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sweep import lesson_listing  # noqa: E402
import ring  # noqa: E402

from acc_studies.closed_loop import simulate  # noqa: E402
from acc_bringup.run import Run, build_parser  # noqa: E402
from vehicle_sim.scenario import load_scenario  # noqa: E402

RING_PROCESSES = 'bare rclpy ring, the same messages, a process per node (baseline)'
UNAUTH_ONE = 'one process, recorded, unauthenticated (no MAC)'
UNAUTH_PROCESSES = 'process per node, recorded, unauthenticated (no MAC)'
CLOCK_EVERY_SAMPLE = 'vehicle_sim:\n  ros__parameters:\n    clock_period_samples: 1\n'


class Drive(NamedTuple):
    """One case's run: its drive time, the wall time of the whole, and for a graph drive what
    the machine's cores did (metrics.json's ``machine``) and each process's CPU seconds (its
    node's report, with a process per node; the recorder's is acc-run's own process)."""

    drive_s: float
    total_s: float
    machine: dict | None = None
    node_cpu: dict[str, float] | None = None


def cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its children waited for so far
    (acc-run waits for its nodes, so a drive's children count whole)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def spread(values: list[float]) -> tuple[float, float, float]:
    """Median, 90th percentile (inclusive, between the samples) and maximum: a drive's time
    is a spread, not one number (seven drives of one kind once took 13.9 to 32.0 s)."""
    med = statistics.median(values)
    p90 = statistics.quantiles(values, n=10, method='inclusive')[8] if len(values) > 1 \
        else values[0]
    return med, p90, max(values)


def ring_case(steps: int, pattern: str = 'graph', processes: bool = False) -> Drive:
    start = time.perf_counter()
    drive = (ring.drive_processes if processes else ring.drive)(steps, pattern=pattern)
    return Drive(drive, time.perf_counter() - start)


def graph_in_process(duration: float, extra: list[str]) -> Drive:
    with tempfile.TemporaryDirectory(prefix='acc-bench-') as out:  # a recording each: ~15 MB
        args = build_parser().parse_args(['--in-process', '--quiet', '--duration',
                                          str(duration), '--out', out, *extra])
        run = Run(args)
        start = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = run.execute()
        total = time.perf_counter() - start
    if code != 0:
        raise RuntimeError(f'in-process drive failed: {run.errors}')
    return Drive(run.wall_time_s or float('nan'), total, run.machine)


def graph_processes(duration: float, extra: list[str],
                    env: dict[str, str] | None = None) -> Drive:
    """A process-per-node drive, as acc-run runs it."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--duration',
                               str(duration), '--out', out, '--quiet', *extra],
                              capture_output=True, text=True, env={**os.environ, **(env or {})})
        total = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(proc.stdout + proc.stderr)
        node_cpu = {report.stem: json.loads(report.read_text()).get('process_cpu_s')
                    for report in Path(out, 'reports').glob('*.json')}
        metrics = json.loads(Path(out, 'metrics.json').read_text())
        return Drive(metrics['wall_time_s'], total, metrics.get('machine'),
                     {k: v for k, v in node_cpu.items() if v is not None})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--duration', type=float, default=0.0, help='0 = the scenario\'s')
    parser.add_argument('--no-processes', action='store_true')
    opts = parser.parse_args()
    scenario = load_scenario('reference')
    if opts.duration > 0:
        scenario = type(scenario)(**{**scenario.__dict__, 'duration_s': opts.duration})
    duration = scenario.duration_s
    steps = scenario.sample_count + 1
    sim_s = scenario.sample_count * scenario.dt_s
    params_dir = tempfile.TemporaryDirectory(prefix='acc-bench-')
    clock_params = Path(params_dir.name) / 'clock_every_sample.yaml'
    clock_params.write_text(CLOCK_EVERY_SAMPLE, encoding='utf-8')

    def timed(fn: Callable[[], object]) -> Drive:
        start = time.perf_counter()
        fn()
        took = time.perf_counter() - start
        return Drive(took, took)

    listing = lesson_listing()
    cases: list[tuple[str, Callable[[], Drive]]] = []
    if listing is not None and opts.duration <= 0:
        cases.append(('lesson listing (baseline)', lambda: timed(
            lambda: listing.run_simulation(listing.SimulationConfig()))))
    cases += [
        ('offline closed loop, no ROS (baseline)', lambda: timed(lambda: simulate(scenario))),
        ('bare rclpy ring, the same messages, one process (baseline)',
         lambda: ring_case(steps)),
        ("bare rclpy ring, the messages before acc_outer's one message",
         lambda: ring_case(steps, 'state')),
        ('one process, recorded', lambda: graph_in_process(duration, [])),
        ('one process, recorded, /clock every sample',
         lambda: graph_in_process(duration, ['--params', str(clock_params)])),
        ('one process, not recorded', lambda: graph_in_process(duration, ['--no-record'])),
        (UNAUTH_ONE, lambda: graph_in_process(duration, ['--unauthenticated'])),
    ]
    if not opts.no_processes:
        cases += [
            (RING_PROCESSES, lambda: ring_case(steps, processes=True)),
            ('process per node, recorded', lambda: graph_processes(duration, [])),
            ('process per node, recorded, shared memory',
             lambda: graph_processes(duration, [], {'ACC_DDS_TRANSPORT': 'shm'})),
            (UNAUTH_PROCESSES, lambda: graph_processes(duration, ['--unauthenticated'])),
        ]
    timings: dict[str, list[Drive]] = {name: [] for name, _ in cases}
    cpu: dict[str, list[float]] = {name: [] for name, _ in cases}
    for k in range(opts.repeat):  # interleaved: every case once per round
        for name, fn in cases:
            before = cpu_s()
            timings[name].append(fn())
            cpu[name].append(cpu_s() - before)
        print(f'  round {k + 1}/{opts.repeat} done', file=sys.stderr, flush=True)
    base_name = 'offline closed loop, no ROS (baseline)'
    base = statistics.median(r.drive_s for r in timings[base_name])
    res = time.get_clock_info('perf_counter').resolution
    print(f'reference drive: {steps} samples, {sim_s:.2f} s sim; {opts.repeat} interleaved '
          f'rounds, medians; timer resolution {res:.0e} s; python {sys.version.split()[0]}')
    ring_s = statistics.median(
        r.drive_s for r in timings['bare rclpy ring, the same messages, one process (baseline)'])
    listing_name = 'lesson listing (baseline)'
    listing_s = (statistics.median(r.drive_s for r in timings[listing_name])
                 if listing_name in timings else None)
    print('| case | drive time: median, p90, max | p90 / median, max / median | x real time '
          '| per sample | / listing | / offline | / ring | process | CPU |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for name, _ in cases:
        drives = [r.drive_s for r in timings[name]]
        med, p90, top = spread(drives)
        total = statistics.median(r.total_s for r in timings[name])
        per = med / steps * 1e6
        per_text = f'{per / 1000:.2f} ms' if per >= 1000 else f'{per:.0f} us'
        to_listing = f'{med / listing_s:.1f}' if listing_s else '-'
        print(f'| {name} | {med:.2f} s, {p90:.2f}, {top:.2f} | {p90 / med:.2f}, {top / med:.2f} '
              f'| {sim_s / med:.1f} | {per_text} | {to_listing} | {med / base:.2f} | '
              f'{med / ring_s:.2f} | {total:.1f} s | {statistics.median(cpu[name]):.1f} s |')
    print('| graph case | the machine during its drives: others + stolen, median (max) | '
          'during its slowest drive |')
    print('|---|---|---|')
    for name, runs in timings.items():  # a slow drive on a busy machine says so here
        seen = [(r.drive_s, r.machine) for r in runs if r.machine]
        if seen:
            share = [m['other_share'] + m['steal_share'] for _, m in seen]
            slowest_s, cores = max(seen, key=lambda item: item[0])
            print(f'| {name} | {statistics.median(share):.0%} ({max(share):.0%}) | '
                  f'{slowest_s:.2f} s: {cores["other_share"]:.0%} others, '
                  f'{cores["steal_share"]:.0%} stolen |')
    if RING_PROCESSES in timings:
        ring_pp = statistics.median(r.drive_s for r in timings[RING_PROCESSES])
        graph_pp = statistics.median(r.drive_s for r in timings['process per node, recorded'])
        print(f'process per node, recorded / the ring with a process per node: '
              f'{graph_pp / ring_pp:.2f}')
    for signed, unsigned in (('one process, recorded', UNAUTH_ONE),
                             ('process per node, recorded', UNAUTH_PROCESSES)):
        if unsigned in timings:
            ratio = (statistics.median(r.drive_s for r in timings[signed])
                     / statistics.median(r.drive_s for r in timings[unsigned]))
            print(f'{signed}, authenticated / unauthenticated: {ratio:.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
