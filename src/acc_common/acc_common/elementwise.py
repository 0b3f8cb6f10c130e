"""Element-wise selections that serve one vehicle and a batch with one text of a law.

A core written with ``+ - * /`` and these functions runs on plain floats for one vehicle (a
node: no numpy call per operation, which costs about a microsecond on a single value) and on
arrays for a batch (numpy's ufuncs), with the same results: IEEE arithmetic is the same on a
float and on an array element, and these functions select exactly what numpy selects, NaN
included (``minimum``/``maximum`` propagate it as numpy does, unlike Python's ``min``/``max``).
Transcendental functions are left to numpy in both cases (``np.sin`` of a float and of an
array element agree; ``math.sin`` need not).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_SCALARS = (float, int, bool, np.floating, np.integer, np.bool_)


def scalar(*values: Any) -> bool:
    """True when every value is a plain number (not an array)."""
    for v in values:  # a loop, not all(<generator>): this runs several times per sample
        if not isinstance(v, _SCALARS):
            return False
    return True


def where(condition: Any, a: Any, b: Any) -> Any:
    if scalar(condition, a, b):
        return a if condition else b
    return np.where(condition, a, b)


def minimum(a: Any, b: Any) -> Any:
    if scalar(a, b):
        if a != a or b != b:  # NaN wins, as in numpy
            return math.nan
        return b if b < a else a
    return np.minimum(a, b)


def maximum(a: Any, b: Any) -> Any:
    if scalar(a, b):
        if a != a or b != b:
            return math.nan
        return b if b > a else a
    return np.maximum(a, b)


def clip(x: Any, lo: Any, hi: Any) -> Any:
    """``minimum(maximum(x, lo), hi)``: numpy's clip, NaN kept."""
    return minimum(maximum(x, lo), hi)


def isfinite(x: Any) -> Any:
    if scalar(x):
        return math.isfinite(x)
    return np.isfinite(x)


def logical_and(*values: Any) -> Any:
    if scalar(*values):
        return all(bool(v) for v in values)
    out = np.asarray(values[0], dtype=bool)
    for v in values[1:]:
        out = out & np.asarray(v, dtype=bool)
    return out


def logical_or(*values: Any) -> Any:
    if scalar(*values):
        return any(bool(v) for v in values)
    out = np.asarray(values[0], dtype=bool)
    for v in values[1:]:
        out = out | np.asarray(v, dtype=bool)
    return out


def logical_not(x: Any) -> Any:
    if scalar(x):
        return not x
    return ~np.asarray(x, dtype=bool)


def any_of(x: Any) -> bool:
    """``bool(np.any(x))``, without a numpy call for a plain number."""
    return bool(x) if scalar(x) else bool(np.any(x))


def all_of(x: Any) -> bool:
    """``bool(np.all(x))``, without a numpy call for a plain number."""
    return bool(x) if scalar(x) else bool(np.all(x))


def select(conditions: list, choices: list, default: Any) -> Any:
    """The choice of the first condition that holds (``np.select``)."""
    out = default
    for condition, choice in zip(reversed(conditions), reversed(choices)):
        out = where(condition, choice, out)
    return out


def sin(x: Any) -> Any:
    """numpy's sine for a float and an array alike (a float back for a float)."""
    value = np.sin(x)
    return float(value) if scalar(x) else value


def cos(x: Any) -> Any:
    """numpy's cosine for a float and an array alike (a float back for a float)."""
    value = np.cos(x)
    return float(value) if scalar(x) else value
