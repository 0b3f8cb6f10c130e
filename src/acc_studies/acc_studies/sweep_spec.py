"""A sweep spec (``acc-sweep SPEC.yaml``): reading and checking it, sampling its box, each drive's
values and seed, the stack it runs, and the acc-run line that replays a drive of it.

Spec (YAML)::

    name: lead_braking_truck          # default: the file's name
    family: lead_braking
    base: truck_brake_laden_flat      # shipped scenario name or file
    duration_s: 30.0                  # default: the base's
    horizon_max_s: 60.0               # a drive mid-approach at duration_s goes on to this at most
                                      # (default: twice duration_s; acc_studies.batch)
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

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acc_common.config import ConfigError, read_yaml

METHODS = ('grid', 'random', 'lhs', 'sobol')
_SPEC_KEYS = {'name', 'family', 'base', 'duration_s', 'horizon_max_s', 'stack', 'parameters',
              'fixed', 'sampling', 'chunk', 'pass', 'description', 'plot'}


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
    horizon_max_s: float | None = None

    @property
    def horizon_s(self) -> float:
        """Where a drive may end: ``duration_s`` (or the base's)."""
        return float(self.duration_s or self.base.get('duration_s', 0.0))

    @property
    def longest_s(self) -> float:
        """The longest a drive may go on past the horizon while it is mid-approach
        (``horizon_max_s``, default twice the horizon)."""
        return float(self.horizon_max_s or 2.0 * self.horizon_s)

    def member_duration_s(self, end_t_s: float) -> float:
        """The duration of a member's scenario file that drives it to its end as the sweep
        did (``end_t_s`` its last sample; NaN or absent: the horizon)."""
        if end_t_s is None or not math.isfinite(end_t_s):
            return self.horizon_s
        dt = float(self.base.get('dt_s', 0.01))
        return max(self.horizon_s, round(end_t_s - dt, 9))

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
    from acc_studies.batch import FIGURES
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
        plot=tuple(plot), raw=data,
        horizon_max_s=_number(data, 'horizon_max_s', f'sweep spec {path}', 0.0, 0.0, 1e5)
        or None)
    if spec.longest_s < spec.horizon_s:
        raise ConfigError(f'sweep spec {path}: horizon_max_s ({spec.longest_s:g} s) is below '
                          f'the duration ({spec.horizon_s:g} s)')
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
    from acc_studies.closed_loop import loop_configs
    from acc_common.shipped import merged_parameters
    from acc_common.shipped import shipped_params
    return loop_configs(merged_parameters([shipped_params(p) for p in spec.params]),
                        supervised=spec.supervisor)


def replay_command(spec: SweepSpec, path: Path | str) -> str:
    """The acc-run line that drives a failing drive's scenario file as the sweep drove it
    (its parameter files and supervisor too: without them the hint drove another stack)."""
    return (f'acc-run --scenario {path} ' + ' '.join(f'--params {p}' for p in spec.params)
            + (' --supervisor' if spec.supervisor else '')).strip()
