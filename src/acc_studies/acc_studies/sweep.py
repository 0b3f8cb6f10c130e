"""``acc-sweep SPEC.yaml --out DIR``: where does the stack fail?  Monte Carlo sweeps and
falsification over a scenario family, at batch speed.

A sweep spec names a family (:mod:`vehicle_sim.families`), a base scenario, the stack's
parameters (as ``acc-run --params``), the parameters to vary and how to sample them.  Every
drive is run through the whole stack with :func:`acc_studies.batch.simulate_batch`, a chunk of
drives per batch; the figures of each drive are one row of ``DIR/results.parquet``.  A drive
*fails* when the reference driver of :mod:`vehicle_sim.preventability` avoids a collision and
the stack does not keep ``pass.min_gap_m`` (a collision there is the worst failure); a collision
the reference cannot avoid either is *unavoidable*.  For every failure ``DIR/failures/`` gets a
scenario file that ``acc-run`` replays through the graph, recorded.  ``DIR/report.md`` and its
plots say what was found.

Resumable: each chunk is written whole (a temporary file, then renamed) to ``DIR/chunks/``, so
a killed sweep started again with the same spec and ``--out`` runs only the chunks it lacks.
Memory is bounded by the chunk, not by the sweep (a million drives stream through).

``--falsify`` searches instead of sampling: CMA-ES (the ``cma`` package) over the parameter
box, each generation one batch, minimising the robustness (the smallest gap of a preventable
drive; a drive the reference cannot save counts as far from a counterexample), and reports the
worst case with the number of drives it took.

``--workers N`` runs chunks in N local processes; ``--scheduler ADDRESS`` on a Dask cluster
(``distributed``), chunks as tasks.  A drive's result does not depend on where it ran or with
which others in its batch (member i of a batch is its own drive bit for bit), so the table is
the same whichever way.

The spec and what is derived from it (sampling, seeds, the stack): :mod:`acc_studies.sweep_spec`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from acc_common.config import ConfigError

from acc_studies.sweep_spec import (SweepSpec, load_spec, replay_command,  # noqa: F401
                                    row_values, stack_configs, unit_samples, values_of)

def verdicts(figures: dict, min_gap_m: float) -> np.ndarray:
    """'fail': the reference avoids the collision and the stack does not keep ``min_gap_m``,
    or the vehicle stood for nothing (``stuck``: at rest for more than 3 s while the lead drove
    away and the ACC asked to go); 'unavoidable': a collision the reference does not avoid
    either; 'undecided': still mid-approach at the longest horizon, so its smallest gap is not
    known (never a pass); 'pass' otherwise."""
    preventable = np.asarray(figures['preventable'], dtype=float) == 1.0
    collided = np.asarray(figures['collision'], dtype=bool)
    short = np.asarray(figures['min_gap_m']) < min_gap_m
    none = np.zeros(np.shape(collided), dtype=bool)
    stuck = np.asarray(figures.get('stuck', none), dtype=bool)
    open_ = np.asarray(figures.get('approaching_at_end', none), dtype=bool)
    return np.where((preventable & (collided | short)) | (stuck & ~collided), 'fail',
                    np.where(collided, 'unavoidable', np.where(open_, 'undecided', 'pass')))


def _end_of(columns: dict, i: int) -> float:
    ends = columns.get('end_t_s')
    return float(ends[i]) if ends is not None else math.nan


def run_chunk(spec: SweepSpec, unit: np.ndarray, index: np.ndarray, progress=None) -> dict:
    """Drive the rows of ``unit`` (drives ``index``) as one batch; the table's columns."""
    from acc_studies.batch import FIGURES, simulate_batch
    from vehicle_sim.families import batch_scenario
    values = values_of(spec, unit, index)
    # a batch of one is one world: arrays of one keep it a batch all the same
    # each drive ends once past the horizon and not mid-approach, at the longest at longest_s
    scenario = batch_scenario(spec.family, spec.base, values, spec.longest_s,
                              source=f'sweep {spec.name}')
    figures = simulate_batch(scenario, stack_configs(spec), progress=progress,
                             horizon_s=spec.horizon_s)
    n = len(index)
    table: dict[str, Any] = {'drive': np.asarray(index, dtype=np.int64),
                             'seed': np.broadcast_to(values['sensors.seed'], (n,)).astype(
                                 np.int64)}
    for dim in spec.dimensions:
        table[dim.name] = np.broadcast_to(values[dim.name], (n,)).astype(float)
    for name in FIGURES:
        array = np.broadcast_to(np.asarray(figures[name]), (n,))
        table[name] = (array.astype(bool) if name in ('collision', 'approaching_at_end')
                       else array.astype(float))
    table['verdict'] = verdicts(table, spec.min_gap_m)
    return table


def _write_table(table: dict, path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    tmp = path.with_suffix('.tmp')
    pq.write_table(pa.table({k: np.asarray(v) for k, v in table.items()}), tmp)
    os.replace(tmp, path)  # whole or not at all: a killed sweep never leaves half a chunk


#: In a pool worker: the queue its chunks' progress goes to, ``(chunk, drives done)``.
_TICKS: Any = None


def _worker_start(parent_pid: int, ticks: Any) -> None:
    """A pool worker's start: it ends with the sweep, however the sweep ends (a SIGKILLed
    sweep once left its workers running), and reports progress on ``ticks``."""
    from acc_common.processes import die_with_parent
    global _TICKS
    _TICKS = ticks
    die_with_parent(parent_pid)


def _chunk_task(spec_path: str, unit: np.ndarray, index: np.ndarray, k: int = 0) -> dict:
    """A chunk in a worker process: the spec is read again there; its progress goes to the
    worker's queue (:func:`_worker_start`), if it has one."""
    spec = load_spec(spec_path)
    ticks = _TICKS
    progress = (_drive_ticks(spec, len(index), k, lambda k, now: ticks.put((k, now)))
                if ticks is not None else None)
    return run_chunk(spec, unit, index, progress=progress)


def _drive_ticks(spec: SweepSpec, size: int, k: int, say):
    """A batch's ``progress(samples)`` as drives of its chunk: ``say(k, drives)`` whenever
    the count grows, the samples to the horizon counting as all but the last drive (the
    chunk's end says the rest: drives mid-approach drive on past the horizon)."""
    samples = spec.horizon_s / float(spec.base.get('dt_s', 0.01)) + 1
    state = {'samples': 0, 'shown': 0}

    def progress(count: int) -> None:
        state['samples'] += count
        now = min(size - 1, int(size * state['samples'] / samples))
        if now > state['shown']:
            state['shown'] = now
            say(k, now)
    return progress


def _dask_client(address: str):
    """A client of the Dask scheduler at ``address``, or a ConfigError in one line (no bar
    is shown before the connection exists)."""
    from distributed import Client
    try:
        return Client(address, timeout='20s')
    except (OSError, TimeoutError, ValueError) as err:
        raise ConfigError(f'could not reach the Dask scheduler at {address}: '
                          f'{err or type(err).__name__}') from err


class Sweep:
    """One sweep's directory: the spec, the chunks done, the table, the report."""

    def __init__(self, spec_path: str, out: Path) -> None:
        self.spec_path = str(Path(spec_path).resolve())
        self.spec = load_spec(spec_path)
        self.out = out
        self.chunks = out / 'chunks'

    def prepare(self) -> None:
        self.chunks.mkdir(parents=True, exist_ok=True)
        stamp = self.out / 'sweep.json'
        mine = {'digest': self.spec.digest, 'spec': self.spec.raw}
        if stamp.exists():
            try:
                theirs = json.loads(stamp.read_text(encoding='utf-8'))
            except (OSError, ValueError) as err:
                raise ConfigError(f'{stamp}: unreadable ({err}); remove it or use another '
                                  '--out') from err
            if theirs.get('digest') != self.spec.digest:
                raise ConfigError(f'{self.out} holds another sweep (spec digest '
                                  f'{theirs.get("digest")}, this one {self.spec.digest}): use '
                                  'another --out')
        else:
            stamp.write_text(json.dumps(mine, indent=1, default=str), encoding='utf-8')

    def chunk_path(self, k: int) -> Path:
        return self.chunks / f'chunk-{k:06d}.parquet'

    def done(self, k: int) -> bool:
        path = self.chunk_path(k)
        if not path.exists():
            return False
        try:
            import pyarrow.parquet as pq
            pq.read_metadata(path)
            return True
        except Exception:  # noqa: BLE001 - a damaged chunk is simply run again
            path.unlink()
            return False

    def run(self, workers: int = 1, scheduler: str | None = None,
            progress: bool = True) -> dict:
        """Run every chunk not yet done; returns counts.  The bar moves per drive: within a
        chunk by the samples its batch has driven (in this process or, through a queue, in
        the pool's), per chunk on a Dask cluster, whose tasks report only when done."""
        spec = self.spec
        self.prepare()
        unit = unit_samples(spec)
        n = len(unit)
        bounds = [(a, min(a + spec.chunk, n)) for a in range(0, n, spec.chunk)]
        todo = [k for k in range(len(bounds)) if not self.done(k)]
        before = n - sum(bounds[k][1] - bounds[k][0] for k in todo)
        client = _dask_client(scheduler) if scheduler and todo else None  # before any bar
        bar = _progress(n, before, f'{spec.name}', progress)
        started = time.perf_counter()
        try:
            if client is not None:
                with client:
                    self._run_dask(client, unit, bounds, todo, bar)
            elif workers > 1:
                self._run_processes(workers, unit, bounds, todo, bar)
            else:
                for k in todo:
                    a, b = bounds[k]
                    start = bar.n

                    def tick(k: int, shown: int, start: int = start) -> None:
                        bar.n = start + shown
                        bar.refresh()
                    table = run_chunk(spec, unit[a:b], np.arange(a, b),
                                      progress=_drive_ticks(spec, b - a, k, tick))
                    _write_table(table, self.chunk_path(k))
                    bar.n = start + b - a
                    bar.refresh()
        finally:
            bar.close()
        wall = time.perf_counter() - started
        return {'drives': n, 'run': n - before, 'resumed': before, 'wall_s': wall,
                'chunks': len(bounds)}

    def _run_processes(self, workers: int, unit, bounds, todo, bar) -> None:
        import multiprocessing
        import queue as queue_
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        context = multiprocessing.get_context('spawn')  # no forked DDS or thread state
        shown = {k: 0 for k in todo}  # drives shown on the bar, per chunk
        # a pipe, no server process (a Manager's outlived a SIGKILLed sweep)
        ticks = context.Queue()
        with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                 initializer=_worker_start,
                                 initargs=(os.getpid(), ticks)) as pool:
            futures = {pool.submit(_chunk_task, self.spec_path,
                                   unit[bounds[k][0]:bounds[k][1]], np.arange(*bounds[k]),
                                   k): k for k in todo}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        k, now = ticks.get_nowait()
                    except queue_.Empty:
                        break
                    if now > shown[k]:
                        bar.update(now - shown[k])
                        shown[k] = now
                for future in done:
                    k = futures[future]
                    _write_table(future.result(), self.chunk_path(k))
                    size = bounds[k][1] - bounds[k][0]
                    bar.update(size - shown[k])
                    shown[k] = size
        ticks.close()

    def _run_dask(self, client, unit, bounds, todo, bar) -> None:
        from distributed import as_completed
        spec_future = client.scatter(self.spec, broadcast=True)
        futures = {client.submit(run_chunk, spec_future, unit[bounds[k][0]:bounds[k][1]],
                                 np.arange(*bounds[k]), pure=False): k for k in todo}
        for future in as_completed(futures):
            k = futures[future]
            _write_table(future.result(), self.chunk_path(k))
            bar.update(bounds[k][1] - bounds[k][0])

    def table(self):
        """All chunks as one pyarrow table, in drive order."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        paths = sorted(self.chunks.glob('chunk-*.parquet'))
        return pa.concat_tables([pq.read_table(p) for p in paths]) if paths else None

    def merge(self) -> Path:
        """``results.parquet``: the chunks streamed into one file (a row group per chunk)."""
        import pyarrow.parquet as pq
        paths = sorted(self.chunks.glob('chunk-*.parquet'))
        target = self.out / 'results.parquet'
        tmp = target.with_suffix('.tmp')
        writer = None
        try:
            for p in paths:
                part = pq.read_table(p)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, part.schema)
                writer.write_table(part)
        finally:
            if writer is not None:
                writer.close()
        os.replace(tmp, target)
        return target


def _progress(total: int, initial: int, name: str, enabled: bool):
    from tqdm import tqdm

    from acc_common.progress import shown
    return tqdm(total=total, initial=initial, desc=name, unit='drive',
                disable=not (enabled and shown()),
                dynamic_ncols=True, file=sys.stderr,
                bar_format='{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total} drives '
                           '[{elapsed}<{remaining}, {rate_fmt}]')


def severity(columns: dict, i: int) -> tuple:
    """Sort key, worst first: collisions by their speed (every one has a smallest gap of
    0, so the gap alone put a 1 m/s touch before a 10 m/s crash), then the smallest gap."""
    speed = columns.get('collision_speed_mps', [math.nan] * (i + 1))[i]
    if bool(columns['collision'][i]):
        return (0, -(speed if math.isfinite(speed) else math.inf))
    return (1, columns['min_gap_m'][i])


def write_failures(spec: SweepSpec, table, out: Path, limit: int = 1000) -> list[Path]:
    """A scenario file per failing drive (the worst first, at most ``limit``)."""
    from vehicle_sim.families import member_dict
    import yaml
    folder = out / 'failures'
    folder.mkdir(exist_ok=True)
    columns = table.to_pydict() if hasattr(table, 'to_pydict') else table
    rows = [i for i, v in enumerate(columns['verdict']) if v == 'fail']
    rows.sort(key=lambda i: severity(columns, i))
    written = []
    for i in rows[:limit]:
        index = int(columns['drive'][i])
        name = f'{spec.name}-drive-{index}'
        data = member_dict(spec.family, spec.base, row_values(spec, columns, i), 0,
                           spec.member_duration_s(_end_of(columns, i)), name)
        data['description'] = (f'{data["description"]}; drive {index} of sweep {spec.name}: '
                               f'min gap {columns["min_gap_m"][i]:.2f} m, collision '
                               f'{bool(columns["collision"][i])}')
        path = folder / f'drive-{index}.yaml'
        with open(path, 'w', encoding='utf-8') as handle:
            handle.write(f'# Replay through the graph, recorded:\n#   '
                         f'{replay_command(spec, path)}\n')
            yaml.safe_dump(data, handle, sort_keys=False)
        written.append(path)
    return written


def falsify(spec: SweepSpec, budget: int, population: int = 32, seed: int | None = None,
            progress: bool = True) -> dict:
    """CMA-ES over the unit box of the swept parameters, a generation per batch, minimising
    the robustness: the smallest gap of a preventable drive (0 at a collision, less the
    collision speed so that harder ones rank lower); a drive the reference cannot save scores
    ``100 + its gap`` (not a counterexample).  Returns the worst case and the history."""
    import cma
    d = len(spec.dimensions)
    seed = spec.seed if seed is None else seed
    options = {'bounds': [0.0, 1.0], 'popsize': population, 'seed': seed + 1,
               'verbose': -9, 'maxfevals': budget}
    es = cma.CMAEvolutionStrategy(np.full(d, 0.5), 0.3, options)
    history: dict[str, list] = {}
    evaluated = 0
    bar = _progress(budget, 0, f'{spec.name} falsify', progress)
    best = None
    try:
        while not es.stop() and evaluated < budget:
            candidates = es.ask()
            take = min(len(candidates), budget - evaluated)
            unit = np.clip(np.array(candidates[:take]), 0.0, 1.0)
            index = np.arange(evaluated, evaluated + take)
            table = run_chunk(spec, unit, index)
            score = robustness(table)
            if take == len(candidates):
                es.tell(candidates, list(score))
            for key, column in table.items():
                history.setdefault(key, []).extend(np.asarray(column).tolist())
            history.setdefault('robustness', []).extend(score.tolist())
            history.setdefault('generation', []).extend([es.countiter] * take)
            evaluated += take
            bar.update(take)
            k = int(np.argmin(score))
            if best is None or score[k] < best['robustness']:
                best = {'robustness': float(score[k]), 'drive': int(index[k]),
                        'found_after_drives': int(evaluated - take + k + 1),
                        **{dim.name: float(table[dim.name][k]) for dim in spec.dimensions},
                        'seed': int(table['seed'][k]),
                        'min_gap_m': float(table['min_gap_m'][k]),
                        'collision': bool(table['collision'][k]),
                        'preventable': float(table['preventable'][k]),
                        'verdict': str(table['verdict'][k])}
    finally:
        bar.close()
    return {'worst': best, 'drives': evaluated, 'history': history}


def robustness(table: dict) -> np.ndarray:
    """Smaller is worse: see :func:`falsify`."""
    gap = np.asarray(table['min_gap_m'], dtype=float)
    speed = np.nan_to_num(np.asarray(table['collision_speed_mps'], dtype=float))
    preventable = np.asarray(table['preventable'], dtype=float) == 1.0
    own = np.where(np.asarray(table['collision'], bool), -speed, gap)
    return np.where(preventable, own, 100.0 + gap)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='acc-sweep', description='Sweep a scenario family through the whole stack at batch '
        'speed, or search it for the worst case (--falsify); a Parquet table, plots, a report '
        'and a scenario file per failure in --out.')
    parser.add_argument('spec', help='sweep spec YAML (see docs/verification.md)')
    parser.add_argument('--out', type=Path, required=True, metavar='DIR',
                        help='output directory; an interrupted sweep resumes in it')
    parser.add_argument('--workers', type=int, default=1, metavar='N',
                        help='local processes running chunks (default 1)')
    parser.add_argument('--scheduler', default=None, metavar='ADDRESS',
                        help='run the chunks on this Dask scheduler (tcp://host:port)')
    parser.add_argument('--falsify', action='store_true',
                        help='search for the smallest robustness with CMA-ES instead of '
                             'sampling')
    parser.add_argument('--budget', type=int, default=512, metavar='DRIVES',
                        help='drives the falsification may spend (default 512)')
    parser.add_argument('--population', type=int, default=32, metavar='N',
                        help='CMA-ES population: drives per generation (default 32)')
    parser.add_argument('--no-progress', '--quiet', action='store_true', dest='no_progress',
                        help='no progress bar (none either where stderr is no terminal)')
    parser.add_argument('--no-plots', action='store_true', help='no plots in the report')
    args = parser.parse_args(argv)
    try:
        if args.workers < 1 or args.budget < 1 or args.population < 2:
            raise ConfigError('--workers and --budget must be at least 1, --population 2')
        args.out.mkdir(parents=True, exist_ok=True)
        if args.falsify:
            return _main_falsify(args)
        sweep = Sweep(args.spec, args.out)
        counts = sweep.run(args.workers, args.scheduler, not args.no_progress)
        results = sweep.merge()
        from acc_studies.sweep_report import write_report
        table = sweep.table()
        failures = write_failures(sweep.spec, table, args.out)
        report = write_report(sweep.spec, table, args.out, counts, failures,
                              plots=not args.no_plots)
    except ConfigError as err:
        print(f'acc-sweep: {err}', file=sys.stderr)
        return 2
    except OSError as err:
        where = f'{err.filename}: ' if err.filename else ''
        print(f'acc-sweep: {where}{err.strerror or err}', file=sys.stderr)
        return 2
    summary = report['summary']
    print(f'acc-sweep: {summary["drives"]} drives ({counts["run"]} run, {counts["resumed"]} '
          f'resumed) in {counts["wall_s"]:.1f} s: {summary["preventable"]} preventable, '
          f'{summary["fail"]} failures, {summary["unavoidable"]} unavoidable collisions, '
          f'{summary["undecided"]} undecided; worst min gap {summary["worst_min_gap_m"]:.2f} m '
          f'(drive {summary["worst_drive"]}); {summary["extended"]} drove past the '
          f'{sweep.spec.horizon_s:g} s horizon (mid-approach there)')
    print(f'acc-sweep: table {results}, report {args.out / "report.md"}')
    if summary['fail']:
        print(f'acc-sweep: FAILED: {summary["fail"]} preventable drives without the margin; '
              f'the worst: {replay_command(sweep.spec, failures[0])}', file=sys.stderr)
        return 1
    if summary['undecided']:
        print(f'acc-sweep: UNDECIDED: {summary["undecided"]} drives still mid-approach at '
              f'{sweep.spec.longest_s:g} s (horizon_max_s): their smallest gap is not known',
              file=sys.stderr)
        return 1
    return 0


def _main_falsify(args) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq
    spec = load_spec(args.spec)
    started = time.perf_counter()
    result = falsify(spec, args.budget, args.population, progress=not args.no_progress)
    wall = time.perf_counter() - started
    history = result['history']
    pq.write_table(pa.table({k: np.asarray(v) for k, v in history.items()}),
                   args.out / 'falsification.parquet')
    worst = result['worst']
    failures = write_failures(spec, history, args.out) if worst and \
        worst['verdict'] == 'fail' else []
    (args.out / 'falsification.json').write_text(json.dumps(
        {'worst': worst, 'drives': result['drives'], 'wall_s': wall}, indent=1),
        encoding='utf-8')
    print(f'acc-sweep: falsification of {spec.name}: {result["drives"]} drives in {wall:.1f} s;'
          f' worst robustness {worst["robustness"]:.3f} (min gap {worst["min_gap_m"]:.2f} m, '
          f'{worst["verdict"]}) found after {worst["found_after_drives"]} drives: '
          + ', '.join(f'{d.name}={worst[d.name]:.4g}' for d in spec.dimensions))
    if worst['verdict'] == 'fail':
        print(f'acc-sweep: FAILED: a preventable drive without the margin; the worst: '
              f'{replay_command(spec, failures[0])}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
