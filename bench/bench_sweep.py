#!/usr/bin/env python3
"""Batch speed of the verification campaign, as ratios against baselines run in this process.

Cases (interleaved over ``--repeat`` rounds, medians reported):

* the lesson's listing (section 9, read from the seed text: its scalar loop, one 80 s drive);
* the offline closed loop of the supervised stack, one vehicle (``simulate``, one 80 s drive
  of the lead-braking family);
* the batch: ``--drives`` different 80 s drives of the lead-braking family through the whole
  supervised stack (supervisor, per-gear banks, gearbox, section 6 switches, sensor noise and
  actuator lag), a chunk per local process (``--workers``), as ``acc-sweep`` runs them.

Then, with ``--stream N``, a sweep of N short drives streamed to Parquet, to show that memory
is bounded by the chunk, not by the sweep (peak RSS of this process and of the workers).

Usage: bench/bench_sweep.py [--drives 10000] [--workers 2] [--repeat 1] [--stream 1000000]
Prints a table; nothing here is asserted (speed is never a test).
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
import yaml

from acc_studies.closed_loop import simulate
from acc_studies.sweep import Sweep, load_spec, stack_configs, unit_samples, values_of
from vehicle_sim.families import member_dict
from vehicle_sim.scenario import scenario_from_dict

SPEC = Path(__file__).resolve().parents[1] / 'src/acc_studies/acc_studies/sweeps/' \
    'lead_braking_truck.yaml'


def lesson_listing() -> types.ModuleType | None:
    """The lesson's Python listing from the seed text beside the checkout (not committed)."""
    candidates = [os.environ.get('ACC_LESSON_SEED', '')] + sorted(
        str(p) for p in (Path(__file__).resolve().parents[2] / 'shared/seed').glob('*.txt'))
    for path in filter(None, candidates):
        try:
            text = Path(path).read_text(encoding='utf-8')
        except OSError:
            continue
        match = re.search(r'^from __future__ import annotations\n.*?^if __name__ == "__main__":'
                          r'\n    main\(\)\n', text, re.S | re.M)
        if match and 'def run_simulation' in match.group(0):
            module = types.ModuleType('lesson_listing')
            sys.modules['lesson_listing'] = module  # dataclasses look their module up
            exec(compile(match.group(0), path, 'exec'), module.__dict__)  # noqa: S102
            return module
    return None


def spec_for(duration_s: float, drives: int, chunk: int, folder: Path) -> Path:
    data = yaml.safe_load(SPEC.read_text(encoding='utf-8'))
    data.update(duration_s=duration_s, chunk=chunk, name=f'bench-{drives}')
    data['fixed'] = {'brake_at_s': min(5.0, duration_s / 4)}
    data['sampling'] = {'method': 'sobol', 'drives': drives, 'seed': 2026}
    path = folder / f'bench-{drives}-{duration_s:g}.yaml'
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return path


def batch_case(spec_path: Path, workers: int, folder: Path) -> dict:
    out = Path(tempfile.mkdtemp(prefix='sweep-', dir=folder))
    sweep = Sweep(str(spec_path), out)
    counts = sweep.run(workers=workers, progress=False)
    import pyarrow.parquet as pq
    collisions = sum(int(np.count_nonzero(pq.read_table(p, columns=['collision']).column(
        0).to_numpy())) for p in sorted(sweep.chunks.glob('chunk-*.parquet')))
    return {'wall_s': counts['wall_s'], 'drives': counts['drives'], 'collisions': collisions,
            'samples': sweep.spec.duration_s / 0.01 + 1}


def single_case(spec_path: Path) -> float:
    spec = load_spec(str(spec_path))
    unit = unit_samples(spec)[:1]
    values = values_of(spec, unit, np.arange(1))
    scenario = scenario_from_dict(member_dict(spec.family, spec.base, values, 0,
                                              spec.duration_s))
    configs = stack_configs(spec)
    start = time.perf_counter()
    simulate(scenario, configs)
    return time.perf_counter() - start


def member_memory(spec_path: Path, members: int = 2000) -> float:
    """Bytes of state per member of a batch: the peak traced allocation of a short batch."""
    import tracemalloc

    from acc_studies.batch import simulate_batch
    from vehicle_sim.families import batch_scenario
    spec = load_spec(str(spec_path))
    unit = np.random.default_rng(0).random((members, len(spec.dimensions)))
    scenario = batch_scenario(spec.family, spec.base, values_of(spec, unit, np.arange(members)),
                              6.0)
    tracemalloc.start()
    simulate_batch(scenario, stack_configs(spec), judge=False)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / members


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--drives', type=int, default=10_000)
    parser.add_argument('--duration', type=float, default=80.0)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--repeat', type=int, default=1)
    parser.add_argument('--stream', type=int, default=0, metavar='N',
                        help='also stream a sweep of N drives of 0.5 s (memory bound check)')
    opts = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix='acc-bench-sweep-') as folder:  # tables of each run
        return _bench(opts, Path(folder))


def _bench(opts: argparse.Namespace, folder: Path) -> int:
    chunk = -(-opts.drives // opts.workers)  # a chunk per worker
    spec_path = spec_for(opts.duration, opts.drives, chunk, folder)
    listing = lesson_listing()
    if listing is None:
        print('lesson listing not found (../shared/seed): its baseline is left out',
              file=sys.stderr)
    lesson, single, batch = [], [], []
    for round_ in range(opts.repeat):
        if listing is not None:
            start = time.perf_counter()
            listing.run_simulation(listing.SimulationConfig())
            lesson.append(time.perf_counter() - start)
        single.append(single_case(spec_path))
        batch.append(batch_case(spec_path, opts.workers, folder))
        if listing is not None:  # interleaved: the baseline before and after the batch
            start = time.perf_counter()
            listing.run_simulation(listing.SimulationConfig())
            lesson.append(time.perf_counter() - start)
        print(f'round {round_ + 1}: batch {batch[-1]["wall_s"]:.1f} s', file=sys.stderr)
    wall = statistics.median(b['wall_s'] for b in batch)
    drives = batch[0]['drives']
    per_drive = wall / drives
    drive_s = drives * opts.duration / wall
    print(f'{"case":58s} {"median s":>10s} {"per drive s":>12s} {"ratio":>8s}')
    if lesson:
        base = statistics.median(lesson)
        print(f'{"lesson listing, scalar loop, one 80 s drive (baseline)":58s} {base:10.3f} '
              f'{base:12.4f} {1.0:8.2f}')
    else:
        base = float('nan')
    one = statistics.median(single)
    print(f'{"supervised stack offline, one vehicle, one drive":58s} {one:10.3f} {one:12.4f} '
          f'{(base / one if lesson else float("nan")):8.2f}')
    label = f'batch: {drives} different drives, {opts.workers} processes'
    print(f'{label:58s} {wall:10.2f} {per_drive:12.5f} '
          f'{(base / per_drive if lesson else float("nan")):8.1f}')
    print(f'\n{drives} drives x {opts.duration:g} s in {wall:.1f} s: {drive_s:,.0f} drive-seconds '
          f'per wall second; {per_drive * 1e3:.2f} ms per drive; '
          f'{wall / (drives * batch[0]["samples"]) * 1e6 * opts.workers:.2f} us per '
          f'member-sample per core; {batch[0]["collisions"]} collisions')
    print(f'state per member of a batch: {member_memory(spec_path) / 1024:.1f} KiB '
          '(peak traced allocation of a 2000-member batch / 2000)')
    if opts.stream:
        stream_path = spec_for(0.5, opts.stream, 20_000, folder)
        start = time.perf_counter()
        result = batch_case(stream_path, opts.workers, folder)
        took = time.perf_counter() - start
        me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f'stream: {result["drives"]:,} drives of 0.5 s in {took:.0f} s, streamed to '
              f'Parquet in chunks of 20,000; peak RSS {me:.0f} MiB here, {workers:.0f} MiB in '
              'the largest worker')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
