"""Validated, frozen configurations for the pure cores (no ROS import).

Every tunable of a core is a dataclass field declared with :func:`param`, which records its
description, unit-bearing name and admissible range.  The same metadata serves two readers:

* the core itself, whose ``__post_init__`` calls :func:`check_ranges` so that a bad value raises
  :class:`ConfigError` naming the field, the value and the range;
* the node layer (:mod:`acc_common.params`), which turns each field into a declared ROS parameter
  with a ``ParameterDescriptor`` carrying the same description and range.

So a limit is written once, and ``ros2 param describe`` shows exactly what the core enforces.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence


class ConfigError(ValueError):
    """A configuration value is out of range or inconsistent with another one."""


def param(default: Any, description: str, lo: float | None = None, hi: float | None = None,
          size: int | None = None) -> Any:
    """Declare a configuration field with its description and closed range [lo, hi].

    Parameters
    ----------
    default
        Default value (a float, int, bool, str, or a tuple of floats for vector parameters).
    description
        One line for ``ros2 param describe``; include the unit in brackets.
    lo, hi
        Closed range; for vector fields it applies to every element.
    size
        For vector fields, the required number of elements.
    """
    meta = {'description': description, 'lo': lo, 'hi': hi, 'size': size}
    if isinstance(default, (list, tuple)):
        default = tuple(default)
    return dataclasses.field(default=default, metadata=meta)


def field_specs(cls_or_obj: Any) -> list[dataclasses.Field]:
    """The declared fields of a config class (those created with :func:`param`)."""
    return [f for f in dataclasses.fields(cls_or_obj) if 'description' in f.metadata]


def _check_scalar(name: str, value: Any, lo: float | None, hi: float | None) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if not math.isfinite(value):
        raise ConfigError(f'{name}={value!r} is not finite')
    if lo is not None and value < lo:
        raise ConfigError(f'{name}={value!r} is below its minimum {lo}')
    if hi is not None and value > hi:
        raise ConfigError(f'{name}={value!r} is above its maximum {hi}')


def _check_members(name: str, value: Any, lo: float | None, hi: float | None) -> None:
    """Per-member values of a batch (an array): every one numeric, finite and in range."""
    import numpy as np
    array = np.asarray(value)
    if array.dtype.kind not in 'iuf':
        raise ConfigError(f'{name} must be numbers, got {array.dtype} values')
    flat = array.reshape(-1)
    for i in np.flatnonzero(~np.isfinite(flat) | ((flat < lo) if lo is not None else False)
                            | ((flat > hi) if hi is not None else False))[:1]:
        where = np.unravel_index(i, array.shape)
        _check_scalar(f'{name}{list(map(int, where))}', float(flat[i]), lo, hi)


def check_ranges(obj: Any) -> None:
    """Raise :class:`ConfigError` if any declared field of ``obj`` is outside its range.

    A field may hold one value per member of a batch (a list or an array, of shape ``(n,)``
    for a number, ``(n, size)`` for a vector): each is checked, the error names the member.
    """
    import numpy as np
    for f in field_specs(obj):
        value = getattr(obj, f.name)
        lo, hi, size = f.metadata['lo'], f.metadata['hi'], f.metadata['size']
        if isinstance(value, np.ndarray) or (size is None and isinstance(value, (tuple, list))):
            if size is not None and np.shape(value)[-1:] != (size,):
                raise ConfigError(f'{f.name} needs {size} elements per member, got shape '
                                  f'{np.shape(value)}')
            _check_members(f.name, value, lo, hi)
        elif isinstance(value, (tuple, list)):
            if size is not None and len(value) != size:
                raise ConfigError(f'{f.name} needs {size} elements, got {len(value)}')
            for i, v in enumerate(value):
                _check_scalar(f'{f.name}[{i}]', v, lo, hi)
        else:
            _check_scalar(f.name, value, lo, hi)


def require(condition: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``condition`` holds."""
    import numpy as np
    if not np.all(condition):  # per-member values: every member must satisfy it
        raise ConfigError(message)


def check_ordered(lower_name: str, lower: Sequence[float], upper_name: str,
                  upper: Sequence[float]) -> None:
    """Require ``lower[i] <= upper[i]`` element-wise, naming the first violation."""
    import numpy as np
    for i, (lo, hi) in enumerate(zip(lower, upper)):
        if np.any(np.asarray(lo) > hi):
            raise ConfigError(f'{lower_name}[{i}]={lo} is above {upper_name}[{i}]={hi}')


def replace(obj: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that converts list values to tuples (the frozen field type)."""
    changes = {k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()}
    return dataclasses.replace(obj, **changes)


def as_dict(obj: Any) -> dict[str, Any]:
    """Declared fields and values, vectors as lists (for YAML/JSON output)."""
    return {f.name: (list(getattr(obj, f.name)) if isinstance(getattr(obj, f.name), tuple)
                     else getattr(obj, f.name)) for f in field_specs(obj)}


#: Largest scenario or parameters file read [bytes]: a real one is a few kB; a huge one is an
#: accident (or an attack) that would otherwise parse for minutes.
YAML_SIZE_MAX = 1_000_000


def read_yaml(path: Any, what: str) -> Any:
    """A YAML file's content, or :class:`ConfigError` in one line: missing, unreadable, larger
    than :data:`YAML_SIZE_MAX` (refused before parsing), or not YAML."""
    import os

    import yaml
    try:
        size = os.path.getsize(path)
        if size > YAML_SIZE_MAX:
            raise ConfigError(f'{what} {path}: {size} bytes, more than {YAML_SIZE_MAX} '
                              '(refused before parsing)')
        with open(path, encoding='utf-8') as handle:
            return yaml.safe_load(handle)
    except OSError as err:
        raise ConfigError(f'{what} {path}: {err.strerror or err}') from err
    except UnicodeDecodeError as err:
        raise ConfigError(f'{what} {path}: not text ({err.reason})') from err
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f'{what} {path}: not valid YAML: {first}') from err
