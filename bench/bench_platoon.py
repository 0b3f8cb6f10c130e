#!/usr/bin/env python3
"""A platoon on the bus in one process against one vehicle, as ratios measured in this process.

Baseline: ``acc-run --in-process --no-record`` of the same scenario (one vehicle, the ordinary
graph).  Measured: ``acc_bringup.platoon_graph.drive_platoon`` with N followers (one simulator,
N namespaced stacks and a monitor per car, lockstep, not recorded).  Drive time is the
simulator's own, from t_0 to the last sample.  The cases are interleaved, medians reported.
The platoon's target (#12): at least the single vehicle's x-real-time divided by N.

With --record both cases record (acc-run's MCAP recorder; the platoon's records every car into
one file), which is the issue's case.

Usage: bench/bench_platoon.py [--vehicles N] [--repeat K] [--duration S] [--record]
Nothing here is asserted (speed is never a test).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import tempfile
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

from acc_bringup.platoon_graph import drive_platoon  # noqa: E402
from acc_bringup.run import Run, build_parser  # noqa: E402

SCENARIO = 'platoon_dip'


def single(duration: float, record: bool) -> float:
    with tempfile.TemporaryDirectory(prefix='acc-bench-') as out:
        args = build_parser().parse_args(['--in-process', '--scenario', SCENARIO, '--quiet',
                                          '--duration', str(duration), '--out', out]
                                         + ([] if record else ['--no-record']))
        run = Run(args)
        with contextlib.redirect_stdout(io.StringIO()):
            code = run.execute()
    if code != 0:
        raise RuntimeError(f'single drive failed: {run.errors}')
    return float(run.wall_time_s)


def platoon(vehicles: int, duration: float, record: bool) -> float:
    with tempfile.TemporaryDirectory(prefix='acc-bench-') as out:
        bag = Path(out) / 'bag' if record else None
        result = drive_platoon(vehicles, SCENARIO, duration, record=bag)
    if result['error'] or result['code'] != 0 or result.get('recorder_error'):
        raise RuntimeError(f'platoon failed: {result["error"]}')
    return float(result['wall_time_s'])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--vehicles', type=int, default=10)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--duration', type=float, default=60.0, help='sim seconds')
    parser.add_argument('--record', action='store_true', help='both cases recorded')
    args = parser.parse_args()
    times: dict[str, list[float]] = {'single': [], 'platoon': []}
    for k in range(args.repeat):  # interleaved
        times['single'].append(single(args.duration, args.record))
        times['platoon'].append(platoon(args.vehicles, args.duration, args.record))
        print(f'round {k + 1}: single {times["single"][-1]:.2f} s, platoon of '
              f'{args.vehicles} {times["platoon"][-1]:.2f} s', flush=True)
    one = statistics.median(times['single'])
    many = statistics.median(times['platoon'])
    sim = args.duration
    print(f'\n| case | drive time (median of {args.repeat}) | x real time | per sample '
          '| / single |')
    print('|---|---|---|---|---|')
    samples = round(sim / 0.01)
    how = 'recorded' if args.record else 'not recorded'
    print(f'| one vehicle, acc-run --in-process, {how} (baseline) | {one:.2f} s | '
          f'{sim / one:.2f} | {one / samples * 1e3:.2f} ms | 1.00 |')
    print(f'| platoon of {args.vehicles}, one process, {how} | {many:.2f} s | '
          f'{sim / many:.2f} | {many / samples * 1e3:.2f} ms | {many / one:.2f} |')
    target = sim / one / args.vehicles
    print(f'\nTarget: >= single / {args.vehicles} = {target:.2f}x real time; measured '
          f'{sim / many:.2f}x ({"met" if sim / many >= target else "NOT met"}); per vehicle '
          f'{many / one / args.vehicles:.2f} of a single vehicle\'s time.')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
