"""Time profiles of a scenario (lead acceleration, grade, gain schedule), pure numpy.

A profile is a callable ``f(t) -> array`` that broadcasts over ``t``.  Profiles are built from
plain dictionaries (the YAML of a scenario file) by :func:`profile_from_spec`:

``{type: constant, value: V}``
    ``V`` for all t.
``{type: piecewise, default: D, segments: [[t0, t1, V], ...]}``
    ``V`` on each half-open window ``t0 <= t < t1``, ``D`` elsewhere (first match wins).
``{type: steps, initial: V0, steps: [[t, V], ...]}``
    ``V0`` before the first step, then the value of the last step whose time ``<= t``.
``{type: linear, points: [[t0, V0], [t1, V1], ...]}``
    Linear between the points (ramps), the first and last value beyond them.
``{type: sine, amplitude: A, omega_radps: W, phase_rad: P, offset: C}``
    ``A sin(W t + P) + C``.
``{type: sum, terms: [spec, ...]}``
    The sum of the terms.

Batches of scenarios (:mod:`vehicle_sim.families`): the numbers of a ``constant``, ``piecewise``,
``steps`` or ``sine`` profile may be arrays of shape ``(n,)``, one value per member; the profile
then gives one value per member at each time.  Member ``i`` of such a profile equals, bit for
bit, the profile built from the ``i``-th numbers (the evaluation selects values, it computes
nothing more from them).  ``linear`` takes scalars only.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from acc_common.elementwise import scalar
from acc_common.types import Real

from acc_common.config import ConfigError

#: f(t) -> value(s): a number, or one per member of a batch
Profile = Callable[[Any], Any]


@dataclass(frozen=True)
class Constant:
    value: float

    def __call__(self, t: Real) -> Real:
        if scalar(t, self.value):  # one vehicle at one time: the number itself
            return self.value
        return np.full(np.broadcast_shapes(np.shape(t), np.shape(self.value)), self.value)


@dataclass(frozen=True)
class Piecewise:
    default: float
    segments: tuple  # ((t0, t1, value), ...)
    #: every number a plain one (not one per member): set in __post_init__
    _numbers: bool = field(init=False, repr=False, compare=False, default=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, '_numbers', scalar(self.default)
                           and all(scalar(*row) for row in self.segments))

    def __call__(self, t: Real) -> Real:
        if self._numbers and scalar(t):
            for t0, t1, value in self.segments:  # one time, numbers: the first window holds
                if t0 <= t < t1:
                    return value
            return self.default
        t = np.asarray(t, dtype=float)
        conditions = [(t0 <= t) & (t < t1) for t0, t1, _ in self.segments]
        return np.select(conditions, [v for _, _, v in self.segments], self.default)


def _columns(obj: object, rows: tuple, leading: tuple = ()) -> None:
    """Store a profile's breakpoints as arrays once (profiles run every sample)."""
    object.__setattr__(obj, '_times', np.array([r[0] for r in rows], dtype=float))
    object.__setattr__(obj, '_values', np.array(list(leading) + [r[1] for r in rows],
                                                dtype=float))


@dataclass(frozen=True)
class Steps:
    initial: float
    steps: tuple  # ((t, value), ...), sorted by t
    # set in __post_init__ (profiles run every sample: the breakpoints as arrays, once)
    _batched: bool = field(init=False, repr=False, compare=False, default=False)
    _times: Any = field(init=False, repr=False, compare=False, default=None)
    _values: Any = field(init=False, repr=False, compare=False, default=None)
    _time_list: Any = field(init=False, repr=False, compare=False, default=None)
    _value_list: Any = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self) -> None:
        batched = any(np.ndim(x) for row in self.steps for x in row) or np.ndim(self.initial)
        object.__setattr__(self, '_batched', bool(batched))
        if not batched:
            _columns(self, self.steps, (self.initial,))
            object.__setattr__(self, '_time_list', self._times.tolist())
            object.__setattr__(self, '_value_list', self._values.tolist())

    def __call__(self, t: Real) -> Real:
        if not self._batched and scalar(t):  # one time: bisect, as searchsorted does
            return self._value_list[bisect.bisect_right(self._time_list, t)]
        t = np.asarray(t, dtype=float)
        if not self._batched:
            return self._values[np.searchsorted(self._times, t, side='right')]
        value = np.asarray(self.initial, dtype=float)
        for time, step in self.steps:  # the last step whose time <= t, per member
            value = np.where(t >= time, step, value)
        return value


@dataclass(frozen=True)
class Linear:
    points: tuple  # ((t, value), ...), sorted by t
    _times: Any = field(init=False, repr=False, compare=False, default=None)
    _values: Any = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self) -> None:
        _columns(self, self.points)

    def __call__(self, t: Real) -> Real:
        return np.interp(np.asarray(t, dtype=float), self._times, self._values)


@dataclass(frozen=True)
class Sine:
    amplitude: float
    omega_radps: float
    phase_rad: float = 0.0
    offset: float = 0.0

    def __call__(self, t: Real) -> Real:
        if not scalar(t):
            t = np.asarray(t, float)
        return self.amplitude * np.sin(self.omega_radps * t + self.phase_rad) + self.offset


@dataclass(frozen=True)
class Sum:
    terms: tuple

    def __call__(self, t: Real) -> Real:
        total = self.terms[0](t)
        for term in self.terms[1:]:
            total = total + term(t)
        return total


def _number(spec: Mapping, key: Any, where: str, default: Any = None) -> Any:
    if key not in spec:
        if default is None:
            raise ConfigError(f'{where}: missing "{key}"')
        return default
    value = spec[key]
    if isinstance(value, np.ndarray):  # one value per member of a batch
        if (value.ndim != 1 or value.dtype.kind not in 'iuf'
                or not np.all(np.isfinite(value))):
            raise ConfigError(f'{where}: "{key}" must be finite numbers, one per member')
        return value.astype(float)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ConfigError(f'{where}: "{key}" must be a finite number, got {value!r}')
    return float(value)


def _rows(spec: Mapping, key: str, width: int, where: str) -> tuple:
    rows = spec.get(key, [])
    if not isinstance(rows, Sequence) or isinstance(rows, str):
        raise ConfigError(f'{where}: "{key}" must be a list')
    out = []
    for i, row in enumerate(rows):
        if not isinstance(row, Sequence) or len(row) != width:
            raise ConfigError(f'{where}: {key}[{i}] must have {width} numbers, got {row!r}')
        out.append(tuple(_number(dict(enumerate(row)), j, f'{where}: {key}[{i}]')
                         for j in range(width)))
    return tuple(out)


def profile_from_spec(spec: Any, where: str = 'profile') -> Profile:
    """Build a profile from its dictionary form; a bare number is a constant."""
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return Constant(float(spec))
    if isinstance(spec, np.ndarray):  # a constant per member of a batch
        return Constant(_number({'value': spec}, 'value', where))
    if not isinstance(spec, Mapping) or 'type' not in spec:
        raise ConfigError(f'{where}: expected a number or a mapping with "type", got {spec!r}')
    kind = spec['type']
    if kind == 'constant':
        return Constant(_number(spec, 'value', where))
    if kind == 'piecewise':
        segments = _rows(spec, 'segments', 3, where)
        for i, (t0, t1, _) in enumerate(segments):
            if np.any(np.asarray(t1) <= t0):
                raise ConfigError(f'{where}: segments[{i}] ends at {t1} before it starts at {t0}')
        return Piecewise(_number(spec, 'default', where, 0.0), segments)
    if kind == 'steps':
        steps = _rows(spec, 'steps', 2, where)
        if any(np.any(np.asarray(b[0]) < a[0]) for a, b in zip(steps, steps[1:])):
            raise ConfigError(f'{where}: step times must be ascending')
        return Steps(_number(spec, 'initial', where), steps)
    if kind == 'linear':
        points = _rows(spec, 'points', 2, where)
        if any(np.ndim(x) for row in points for x in row):
            raise ConfigError(f'{where}: "linear" takes one value per point, not one per member')
        if not points:
            raise ConfigError(f'{where}: "linear" needs at least one point')
        if any(b[0] <= a[0] for a, b in zip(points, points[1:])):
            raise ConfigError(f'{where}: point times must increase')
        return Linear(points)
    if kind == 'sine':
        return Sine(_number(spec, 'amplitude', where), _number(spec, 'omega_radps', where),
                    _number(spec, 'phase_rad', where, 0.0), _number(spec, 'offset', where, 0.0))
    if kind == 'sum':
        terms = spec.get('terms') or []
        if not terms:
            raise ConfigError(f'{where}: "sum" needs at least one term')
        return Sum(tuple(profile_from_spec(s, f'{where}.terms[{i}]')
                         for i, s in enumerate(terms)))
    raise ConfigError(f'{where}: unknown profile type {kind!r} '
                      '(constant, piecewise, steps, linear, sine, sum)')
