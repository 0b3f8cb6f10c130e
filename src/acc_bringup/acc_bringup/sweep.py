"""``acc-sweep SPEC.yaml --out DIR``: where does the stack fail?  Monte Carlo sweeps and
falsification over a scenario family, at batch speed.

A sweep spec names a family (:mod:`vehicle_sim.families`), a base scenario, the stack's
parameters (as ``acc-run --params``), the parameters to vary and how to sample them.  Every
drive is run through the whole stack with :func:`acc_bringup.batch.simulate_batch`, a chunk of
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

Spec (YAML)::

    name: lead_braking_truck          # default: the file's name
    family: lead_braking
    base: truck_brake_laden_flat      # shipped scenario name or file
    duration_s: 30.0                  # default: the base's
    stack: {params: [supervised], supervisor: true}
    parameters:                       # family parameters or dotted scenario paths
      speed_mps: {range: [10.0, 30.0]}
      decel_mps2: {range: [2.0, 8.0]}
      sensors.lead_position.noise_std: {values: [0.0, 0.2]}
      road.grade_rad: {normal: [0.0, 0.02], clip: [-0.06, 0.06]}
    fixed: {brake_at_s: 5.0}
    sampling: {method: sobol, drives: 2048, seed: 1}   # grid (points: k) | random | lhs | sobol
    chunk: 512
    pass: {min_gap_m: 2.0}
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acc_common.config import ConfigError, read_yaml

METHODS = ('grid', 'random', 'lhs', 'sobol')
_SPEC_KEYS = {'name', 'family', 'base', 'duration_s', 'stack', 'parameters', 'fixed',
              'sampling', 'chunk', 'pass', 'description', 'plot'}


@dataclass(frozen=True)
class Dimension:
    """One swept parameter and how a unit number in [0, 1) maps onto it."""

    name: str
    kind: str              #: 'range', 'values', 'normal' or 'integers'
    lo: float = math.nan
    hi: float = math.nan
    values: tuple = ()
    mean: float = math.nan
    std: float = math.nan
    points: int = 0        #: grid points (range, normal, integers)

    def grid(self, points: int) -> np.ndarray:
        """The unit numbers of the grid's points (the values of a list, evenly spaced
        otherwise, ends included)."""
        if self.kind == 'values':
            count = len(self.values)
            return (np.arange(count) + 0.5) / count
        k = self.points or points
        return np.linspace(0.0, 1.0, k) if k > 1 else np.array([0.5])

    def value(self, unit: Any) -> np.ndarray:
        u = np.clip(np.asarray(unit, dtype=float), 0.0, 1.0)
        if self.kind == 'range':
            return self.lo + u * (self.hi - self.lo)
        if self.kind == 'integers':
            return np.minimum(np.floor(self.lo + u * (self.hi - self.lo + 1)), self.hi)
        if self.kind == 'values':
            index = np.minimum((u * len(self.values)).astype(int), len(self.values) - 1)
            return np.asarray(self.values, dtype=float)[index]
        from scipy.stats import norm
        eps = 1e-12
        x = norm.ppf(np.clip(u, eps, 1 - eps), self.mean, self.std)
        return np.clip(x, self.lo, self.hi) if math.isfinite(self.lo) else x


@dataclass(frozen=True)
class SweepSpec:
    name: str
    family: str
    base: dict
    base_name: str
    duration_s: float | None
    params: tuple
    supervisor: bool
    dimensions: tuple
    fixed: dict
    method: str
    drives: int
    seed: int
    points: int
    chunk: int
    min_gap_m: float
    plot: tuple = ()
    raw: dict = field(default_factory=dict, compare=False)

    @property
    def digest(self) -> str:
        """What identifies the sweep: its spec, the base scenario it resolved to and the
        stack's parameters it resolved to (a resume must use the same ones: a parameter file
        or a base scenario edited since would otherwise mix two stacks in one table)."""
        text = json.dumps([self.raw, self.base], sort_keys=True, default=str)
        text += repr(stack_configs(self))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _number(section: dict, key: str, where: str, default: Any = None, lo: float = -math.inf,
            hi: float = math.inf) -> float:
    if key not in section:
        if default is None:
            raise ConfigError(f'{where}: missing "{key}"')
        return default
    value = section[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value) or not lo <= value <= hi:
        raise ConfigError(f'{where}: "{key}" must be a number in [{lo}, {hi}], got {value!r}')
    return float(value)


def _dimension(name: str, spec: Any, where: str) -> Dimension:
    at = f'{where}: parameters.{name}'
    if not isinstance(spec, dict) or len(set(spec) & {'range', 'values', 'normal',
                                                       'integers'}) != 1:
        raise ConfigError(f'{at}: expected one of {{range: [lo, hi]}}, {{values: [...]}}, '
                          f'{{normal: [mean, std], clip: [lo, hi]}}, {{integers: [lo, hi]}}; '
                          f'got {spec!r}')
    unknown = set(spec) - {'range', 'values', 'normal', 'integers', 'clip', 'points'}
    if unknown:
        raise ConfigError(f'{at}: unknown keys {sorted(unknown)}')
    points = int(_number(spec, 'points', at, 0, 0, 10_000))

    def pair(key: str) -> tuple[float, float]:
        value = spec[key]
        if (not isinstance(value, (list, tuple)) or len(value) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           and math.isfinite(v) for v in value)):
            raise ConfigError(f'{at}: "{key}" must be two numbers, got {value!r}')
        return float(value[0]), float(value[1])
    if 'range' in spec or 'integers' in spec:
        kind = 'range' if 'range' in spec else 'integers'
        lo, hi = pair(kind)
        if not lo <= hi:
            raise ConfigError(f'{at}: {kind} [{lo}, {hi}] is empty')
        return Dimension(name, kind, lo, hi, points=points)
    if 'values' in spec:
        values = spec['values']
        if (not isinstance(values, (list, tuple)) or not values
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           and math.isfinite(v) for v in values)):
            raise ConfigError(f'{at}: "values" must be a non-empty list of numbers')
        return Dimension(name, 'values', values=tuple(float(v) for v in values))
    mean, std = pair('normal')
    if std <= 0:
        raise ConfigError(f'{at}: normal std must be positive, got {std}')
    lo, hi = pair('clip') if 'clip' in spec else (-math.inf, math.inf)
    return Dimension(name, 'normal', lo, hi, mean=mean, std=std, points=points)


def load_spec(path: str) -> SweepSpec:
    """Read and validate a sweep spec; errors are one line naming the key."""
    from vehicle_sim.families import FAMILIES
    from vehicle_sim.scenario import scenario_path
    data = read_yaml(path, 'sweep spec')
    if not isinstance(data, dict):
        raise ConfigError(f'sweep spec {path}: expected a mapping')
    unknown = set(data) - _SPEC_KEYS
    if unknown:
        raise ConfigError(f'sweep spec {path}: unknown keys {sorted(unknown)} (allowed: '
                          f'{sorted(_SPEC_KEYS)})')
    family = data.get('family')
    if family not in FAMILIES:
        raise ConfigError(f'sweep spec {path}: family {family!r} is not one of '
                          f'{sorted(FAMILIES)}')
    base_name = str(data.get('base', 'truck_brake_laden_flat'))
    base_file = base_name
    if not Path(base_name).is_absolute() and not Path(base_name).exists() and (
            Path(path).parent / base_name).exists():
        base_file = str(Path(path).parent / base_name)
    base = read_yaml(scenario_path(base_file), 'base scenario')
    stack = data.get('stack', {}) or {}
    if not isinstance(stack, dict) or set(stack) - {'params', 'supervisor'}:
        raise ConfigError(f'sweep spec {path}: "stack" takes params (a list) and supervisor')
    params = stack.get('params', [])
    params = [params] if isinstance(params, str) else list(params)
    parameters = data.get('parameters', {}) or {}
    if not isinstance(parameters, dict) or not parameters:
        raise ConfigError(f'sweep spec {path}: "parameters" must map at least one parameter '
                          'to its range')
    dims = tuple(_dimension(str(k), v, f'sweep spec {path}') for k, v in parameters.items())
    fixed = data.get('fixed', {}) or {}
    if not isinstance(fixed, dict):
        raise ConfigError(f'sweep spec {path}: "fixed" must be a mapping')
    sampling = data.get('sampling', {}) or {}
    if not isinstance(sampling, dict) or set(sampling) - {'method', 'drives', 'seed',
                                                           'points'}:
        raise ConfigError(f'sweep spec {path}: "sampling" takes method, drives, seed, points')
    method = sampling.get('method', 'sobol')
    if method not in METHODS:
        raise ConfigError(f'sweep spec {path}: sampling method {method!r} is not one of '
                          f'{METHODS}')
    where = f'sweep spec {path}: sampling'
    passing = data.get('pass', {}) or {}
    from acc_bringup.batch import FIGURES
    plot = data.get('plot', [d.name for d in dims[:2]] + (['min_gap_m'] if len(dims) < 2
                                                           else []))
    if not isinstance(plot, list) or len(plot) != 2 or not set(plot) <= {
            d.name for d in dims} | set(FIGURES):
        raise ConfigError(f'sweep spec {path}: "plot" must name two swept parameters (or '
                          f'figures of the table), got {plot!r}')
    spec = SweepSpec(
        name=str(data.get('name', Path(path).stem)), family=str(family), base=base,
        base_name=base_name,
        duration_s=_number(data, 'duration_s', f'sweep spec {path}', 0.0, 0.0, 1e5) or None,
        params=tuple(params), supervisor=bool(stack.get('supervisor', False)),
        dimensions=dims, fixed=dict(fixed), method=method,
        drives=int(_number(sampling, 'drives', where, 0 if method == 'grid' else None, 0,
                           1e9)),
        seed=int(_number(sampling, 'seed', where, 0, 0, 2**31 - 1)),
        points=int(_number(sampling, 'points', where, 3, 1, 10_000)),
        chunk=int(_number(data, 'chunk', f'sweep spec {path}', 512, 1, 1e6)),
        min_gap_m=_number(passing, 'min_gap_m', f'sweep spec {path}: pass', 2.0, 0.0, 1e3),
        plot=tuple(plot), raw=data)
    if method != 'grid' and spec.drives < 1:
        raise ConfigError(f'{where}: "drives" must be at least 1')
    # the family must accept the names (checked once, on the defaults)
    from vehicle_sim.families import family_dict
    family_dict(family, base, {**{d.name: d.value(0.5) for d in dims}, **fixed},
                spec.duration_s)
    return spec


def unit_samples(spec: SweepSpec) -> np.ndarray:
    """The sample in the unit cube, shape ``(drives, dims)`` (seeded, scipy.stats.qmc)."""
    from scipy.stats import qmc
    d = len(spec.dimensions)
    if spec.method == 'grid':
        axes = [dim.grid(spec.points) for dim in spec.dimensions]
        mesh = np.meshgrid(*axes, indexing='ij')
        grid = np.stack([m.reshape(-1) for m in mesh], axis=-1)
        return grid[:spec.drives] if spec.drives else grid
    if spec.method == 'random':
        return np.random.default_rng(spec.seed).random((spec.drives, d))
    if spec.method == 'lhs':
        return qmc.LatinHypercube(d=d, seed=spec.seed).random(spec.drives)
    import warnings
    with warnings.catch_warnings():  # balance wants a power of two; any count is still valid
        warnings.simplefilter('ignore', UserWarning)
        return qmc.Sobol(d=d, scramble=True, seed=spec.seed).random(spec.drives)


def drive_seed(spec: SweepSpec, index: np.ndarray) -> np.ndarray:
    """The noise seed of each drive: from the sweep's seed and the drive's index, so a drive is
    reproducible alone (acc-run of its scenario file) and wherever it ran."""
    index = np.asarray(index, dtype=np.int64)
    with np.errstate(over='ignore'):  # a hash: multiplication modulo 2^64 on purpose
        mixed = (np.uint64(spec.seed) * np.uint64(0x9E3779B97F4A7C15)
                 + index.astype(np.uint64) * np.uint64(0xBF58476D1CE4E5B9))
        mixed ^= mixed >> np.uint64(31)
        mixed *= np.uint64(0x94D049BB133111EB)
    return ((mixed >> np.uint64(33)) % np.uint64(2**31 - 1)).astype(np.int64)


def values_of(spec: SweepSpec, unit: np.ndarray, index: np.ndarray) -> dict[str, Any]:
    """The family values of the drives of ``unit`` rows (arrays, one per drive)."""
    values: dict[str, Any] = {k: v for k, v in spec.fixed.items()}
    for j, dim in enumerate(spec.dimensions):
        values[dim.name] = dim.value(unit[:, j])
    if 'sensors.seed' not in values:
        values['sensors.seed'] = drive_seed(spec, index)
    return values


def row_values(spec: SweepSpec, columns: dict, i: int) -> dict[str, Any]:
    """The family values of row ``i`` of a sweep's table (numbers): the fixed ones, the swept
    ones and the drive's noise seed, so the drive can be run again alone."""
    values: dict[str, Any] = dict(spec.fixed)
    values.update({d.name: float(columns[d.name][i]) for d in spec.dimensions})
    values.setdefault('sensors.seed', int(columns['seed'][i]))
    return values


def stack_configs(spec: SweepSpec):
    from acc_bringup.closed_loop import loop_configs
    from acc_bringup.graph import merged_parameters
    from acc_bringup.run import shipped_params
    return loop_configs(merged_parameters([shipped_params(p) for p in spec.params]),
                        supervised=spec.supervisor)


def verdicts(figures: dict, min_gap_m: float) -> np.ndarray:
    """'fail': the reference avoids the collision and the stack does not keep ``min_gap_m``,
    or the vehicle stood for nothing (``stuck``: at rest for more than 3 s while the lead drove
    away and the ACC asked to go); 'unavoidable': a collision the reference does not avoid
    either; 'pass' otherwise."""
    preventable = np.asarray(figures['preventable'], dtype=float) == 1.0
    collided = np.asarray(figures['collision'], dtype=bool)
    short = np.asarray(figures['min_gap_m']) < min_gap_m
    stuck = np.asarray(figures.get('stuck', np.zeros(np.shape(collided))), dtype=bool)
    return np.where((preventable & (collided | short)) | (stuck & ~collided), 'fail',
                    np.where(collided, 'unavoidable', 'pass'))


def run_chunk(spec: SweepSpec, unit: np.ndarray, index: np.ndarray, progress=None) -> dict:
    """Drive the rows of ``unit`` (drives ``index``) as one batch; the table's columns."""
    from acc_bringup.batch import FIGURES, simulate_batch
    from vehicle_sim.families import batch_scenario
    values = values_of(spec, unit, index)
    # a batch of one is one world: arrays of one keep it a batch all the same
    scenario = batch_scenario(spec.family, spec.base, values, spec.duration_s,
                              source=f'sweep {spec.name}')
    figures = simulate_batch(scenario, stack_configs(spec), progress=progress)
    n = len(index)
    table: dict[str, Any] = {'drive': np.asarray(index, dtype=np.int64),
                             'seed': np.broadcast_to(values['sensors.seed'], (n,)).astype(
                                 np.int64)}
    for dim in spec.dimensions:
        table[dim.name] = np.broadcast_to(values[dim.name], (n,)).astype(float)
    for name in FIGURES:
        array = np.broadcast_to(np.asarray(figures[name]), (n,))
        table[name] = array.astype(bool) if name == 'collision' else array.astype(float)
    table['verdict'] = verdicts(table, spec.min_gap_m)
    return table


def _write_table(table: dict, path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    tmp = path.with_suffix('.tmp')
    pq.write_table(pa.table({k: np.asarray(v) for k, v in table.items()}), tmp)
    os.replace(tmp, path)  # whole or not at all: a killed sweep never leaves half a chunk


def _chunk_task(spec_path: str, unit: np.ndarray, index: np.ndarray) -> dict:
    """A chunk in a worker (a process or a Dask task): the spec is read again there."""
    return run_chunk(load_spec(spec_path), unit, index)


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
        """Run every chunk not yet done; returns counts."""
        spec = self.spec
        self.prepare()
        unit = unit_samples(spec)
        n = len(unit)
        bounds = [(a, min(a + spec.chunk, n)) for a in range(0, n, spec.chunk)]
        todo = [k for k in range(len(bounds)) if not self.done(k)]
        before = n - sum(bounds[k][1] - bounds[k][0] for k in todo)
        bar = _progress(n, before, f'{spec.name}', progress)
        started = time.perf_counter()
        samples = (spec.duration_s or self.spec.base.get('duration_s', 0.0)) / spec.base.get(
            'dt_s', 0.01) + 1
        try:
            if scheduler:
                self._run_dask(scheduler, unit, bounds, todo, bar)
            elif workers > 1:
                self._run_processes(workers, unit, bounds, todo, bar)
            else:
                for k in todo:
                    a, b = bounds[k]
                    start, done = bar.n, [0]

                    def tick(count, start=start, size=b - a, done=done):
                        done[0] += count
                        bar.n = start + min(size, int(size * done[0] / samples))
                        bar.refresh()
                    table = run_chunk(spec, unit[a:b], np.arange(a, b), progress=tick)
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
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from acc_bringup.run_common import die_with_parent
        context = multiprocessing.get_context('spawn')  # no forked DDS or thread state
        # a worker ends with the sweep, however the sweep ends (a SIGKILLed sweep once left
        # its workers running)
        with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                 initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(_chunk_task, self.spec_path, unit[bounds[k][0]:bounds[k][1]],
                                   np.arange(*bounds[k])): k for k in todo}
            for future in as_completed(futures):
                k = futures[future]
                _write_table(future.result(), self.chunk_path(k))
                bar.update(bounds[k][1] - bounds[k][0])

    def _run_dask(self, address: str, unit, bounds, todo, bar) -> None:
        from distributed import Client, as_completed
        with Client(address, timeout='20s') as client:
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
    return tqdm(total=total, initial=initial, desc=name, unit='drive', disable=not enabled,
                dynamic_ncols=True, file=sys.stderr,
                bar_format='{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total} drives '
                           '[{elapsed}<{remaining}, {rate_fmt}]')


def replay_command(spec: SweepSpec, path: Path | str) -> str:
    """The acc-run line that drives a failing drive's scenario file as the sweep drove it
    (its parameter files and supervisor too: without them the hint drove another stack)."""
    return (f'acc-run --scenario {path} ' + ' '.join(f'--params {p}' for p in spec.params)
            + (' --supervisor' if spec.supervisor else '')).strip()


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
                           spec.duration_s, name)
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
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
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
        from acc_bringup.sweep_report import write_report
        table = sweep.table()
        failures = write_failures(sweep.spec, table, args.out)
        report = write_report(sweep.spec, table, args.out, counts, failures,
                              plots=not args.no_plots)
    except ConfigError as err:
        print(f'acc-sweep: {err}', file=sys.stderr)
        return 2
    except OSError as err:
        print(f'acc-sweep: {err.filename or ""}: {err.strerror or err}', file=sys.stderr)
        return 2
    summary = report['summary']
    print(f'acc-sweep: {summary["drives"]} drives ({counts["run"]} run, {counts["resumed"]} '
          f'resumed) in {counts["wall_s"]:.1f} s: {summary["preventable"]} preventable, '
          f'{summary["fail"]} failures, {summary["unavoidable"]} unavoidable collisions; '
          f'worst min gap {summary["worst_min_gap_m"]:.2f} m (drive {summary["worst_drive"]})')
    print(f'acc-sweep: table {results}, report {args.out / "report.md"}')
    if summary['fail']:
        print(f'acc-sweep: FAILED: {summary["fail"]} preventable drives without the margin; '
              f'the worst: {replay_command(sweep.spec, failures[0])}', file=sys.stderr)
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
