"""Message conversion helpers: stamps, pitch quaternions and labelled arrays.

Labelled arrays are ``std_msgs/Float64MultiArray`` messages with a single dimension whose
``label`` is the comma-separated list of field names; the first field is always ``stamp_s``,
the sample's sim time in seconds (Float64MultiArray has no header).  ``stamp_ns`` recovers the
integer-nanosecond stamp exactly for any drive shorter than 104 days.
"""

from __future__ import annotations

import array
import functools
import math
from typing import Any, Iterable, Mapping, Sequence

from builtin_interfaces.msg import Time
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


def stamp_ns(stamp: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def header_ns(msg) -> int:
    """Integer-nanosecond stamp of a message with a ``std_msgs/Header``."""
    return stamp_ns(msg.header.stamp)


def to_time(ns: int) -> Time:
    """``builtin_interfaces/Time`` of an integer-nanosecond stamp."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def set_time(stamp: Time, ns: int) -> None:
    """Write an integer-nanosecond stamp into an existing Time (no allocation)."""
    stamp.sec = ns // 1_000_000_000
    stamp.nanosec = ns % 1_000_000_000


def pitch_quaternion(pitch_rad: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation by ``pitch_rad`` about +y (REP 103)."""
    half = 0.5 * pitch_rad
    return 0.0, math.sin(half), 0.0, math.cos(half)


def quaternion_pitch(x: float, y: float, z: float, w: float) -> float:
    """Pitch [rad] of a quaternion that rotates about y only (as the sim publishes)."""
    return 2.0 * math.atan2(y, w)


def labelled_array(fields: Sequence[str]) -> Float64MultiArray:
    """An empty labelled array for ``fields`` (``stamp_s`` is prepended)."""
    names = ('stamp_s', *fields)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=','.join(names), size=len(names),
                                          stride=len(names))]
    return msg


_FIELDS_OF_LABEL: dict[str, tuple[str, ...]] = {}


def fill(msg: Float64MultiArray, ns: int,
         values: Mapping[str, Any] | Iterable[Any]) -> Float64MultiArray:
    """Set the stamp and values of a labelled array in place; returns it.

    ``values`` maps each field of the array's label to its value (the order is the label's);
    a field missing or one the label does not have is a ValueError naming them, so a value can
    never land under another field's name.  A sequence of values (the fields in order) must
    have exactly as many values as the label has fields.
    """
    # an array.array of doubles: the message takes it as it is (a list has every value
    # type- and range-checked by the generated setter, 1-10 us a message)
    msg.data = labelled_numbers(msg.layout.dim[0].label, ns, values)
    return msg


def labelled_numbers(label: str, ns: int,
                     values: Mapping[str, Any] | Iterable[Any]) -> array.array:
    """The data of the labelled array ``label`` stamped ``ns`` with ``values`` (see
    :func:`fill`, which sets it; acc_common.wire packs it as bytes), checked as fill says."""
    fields = _FIELDS_OF_LABEL.get(label)
    if fields is None:
        fields = _FIELDS_OF_LABEL.setdefault(label, tuple(label.split(',')[1:]))
    if isinstance(values, Mapping):
        if len(values) == len(fields):  # as many as the fields: all of them, or a KeyError
            try:
                return array.array('d', [ns * 1e-9, *map(float, map(values.__getitem__,
                                                                    fields))])
            except KeyError:
                pass
        missing = [f for f in fields if f not in values]
        extra = [k for k in values if k not in fields]
        raise ValueError(f'labelled array {label!r}: missing {missing}, unknown {extra}')
    data = array.array('d', [ns * 1e-9, *map(float, values)])
    if len(data) != len(fields) + 1:
        raise ValueError(f'labelled array {label!r}: {len(data) - 1} values for '
                         f'{len(fields)} fields')
    return data


def labels(msg: Float64MultiArray) -> list[str]:
    """Field names of a labelled array."""
    return msg.layout.dim[0].label.split(',') if msg.layout.dim else []


class MalformedMessage(ValueError):
    """A received message that cannot be read as what its topic carries."""


@functools.lru_cache(maxsize=64)
def _label_shape(label: str) -> tuple[str, int]:
    """The first name and the number of names of a label (a topic keeps its label, so this is
    split once, not per message)."""
    names = label.split(',')
    return names[0], len(names)


def check_labelled(msg: Float64MultiArray) -> str:
    """The label of a well-formed labelled array (one dimension, ``stamp_s`` first, as many
    values as labels, a finite stamp); raises :class:`MalformedMessage` otherwise."""
    dims = msg.layout.dim
    if len(dims) != 1:
        raise MalformedMessage(f'{len(dims)} layout dimensions, not 1')
    label = dims[0].label
    first, count = _label_shape(label)
    if first != 'stamp_s':
        raise MalformedMessage(f'first label {first!r}, not stamp_s')
    if len(msg.data) != count:
        raise MalformedMessage(f'{len(msg.data)} values for {count} labels')
    if not is_sample_time(msg.data[0]):
        raise MalformedMessage(f'stamp {msg.data[0]!r} s is not a sample time')
    return label


def is_sample_time(stamp_s: float) -> bool:
    """A labelled array's ``stamp_s`` is a sample time: finite, in [-1 ns, 1e7 s) (-1 ns is
    'none yet')."""
    return math.isfinite(stamp_s) and -1.0 <= stamp_s < 1e7


def array_stamp_ns(msg: Float64MultiArray) -> int:
    """Integer-nanosecond stamp of a labelled array."""
    return round(msg.data[0] * 1e9)


def as_dict(msg: Float64MultiArray) -> dict[str, float]:
    """``{field: value}`` of a labelled array."""
    return dict(zip(labels(msg), msg.data))


class FieldPicker:
    """Values of named fields of a labelled array, in the order asked.

    The positions are looked up once, from the first message's labels: a topic of the graph
    keeps its layout, so the per-message cost is indexing only (``as_dict`` splits the labels
    and builds a dict every time).  Given the array's ``fields`` (after ``stamp_s``, as
    acc_common.fields declares them), it picks from the numbers of the array (``stamp_s``
    first: what an acc_common.wire input gives) instead of from a message.
    """

    def __init__(self, names: Sequence[str], fields: Sequence[str] | None = None) -> None:
        self.names = tuple(names)
        self._index: tuple[int, ...] | None = None
        self._numbers = fields is not None
        if fields is not None:
            order = ('stamp_s', *fields)
            self._index = tuple(order.index(name) for name in self.names)

    def __call__(self, msg: Any) -> tuple[float, ...]:
        """The fields of ``msg``: a labelled array, or with ``fields`` its numbers."""
        if self._index is None:
            order = labels(msg)
            self._index = tuple(order.index(name) for name in self.names)
        data = msg if self._numbers else msg.data
        return tuple(data[i] for i in self._index)


def all_finite(*values: float) -> bool:
    """True if every value is a finite float."""
    return all(math.isfinite(v) for v in values)
