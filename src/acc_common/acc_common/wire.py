"""A node's per-sample messages as CDR bytes and their numbers, without message objects.

rclpy builds a Python message object for every message a subscription takes: 8 us for a
labelled array, 17 us for a ``WrenchStamped`` (its header, time and two vectors), more than the
law the node then runs.  The graph's per-sample inputs have fixed layouts (a labelled array of
known fields; a stamped message with a constant frame id), so their numbers are read from the
bytes with one ``struct`` (:mod:`acc_common.cdr`, under a microsecond).  Any other bytes (an
outside writer's frame id, another layout, bytes that do not parse) take the slow way: rclpy
deserializes them and they are judged as before (:class:`MalformedMessage` for what is not the
topic's layout), so the fast way only ever accepts what the slow one would.

A decoder's ``decode(data)`` gives ``(stamp [ns], numbers)``: a labelled array's numbers are
its data, ``stamp_s`` first; a stamped message's are its fields in order (a wrench: force x, y,
z, torque x, y, z).  :class:`acc_common.node_tools.GuardedInputs` subscribes raw to an input
whose ``stamp_of`` is a decoder and hands the node these numbers.

The other way, :class:`LabelledOutput` and :class:`WrenchOutput` give the bytes a node
publishes (what rclpy serializes of the filled message, but for the padding, which rmw leaves
unwritten and these write as zeros: 1 us where rclpy takes 5-8 us).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from acc_common.cdr import LabelledLayout, StampedLayout
from acc_common.conversions import MalformedMessage, check_labelled, header_ns, is_sample_time
from acc_common.conversions import labelled_array, labelled_numbers

#: What rclpy raises for bytes that are not a message of the type.
_UNREADABLE = (RuntimeError, ValueError, TypeError, OverflowError, IndexError)


def _deserialize(data: bytes, msg_type: Any) -> Any:
    try:
        return deserialize_message(data, msg_type)
    except _UNREADABLE as err:
        raise MalformedMessage(f'not a {msg_type.__name__}: {err}') from None


class _Labelled:
    """A labelled array of ``fields`` (after ``stamp_s``), as acc_common.fields declares a
    graph topic's: its label and its bytes' :attr:`layout`."""

    def __init__(self, fields: Sequence[str]) -> None:
        self.fields = tuple(fields)
        self.label = labelled_array(self.fields).layout.dim[0].label
        self.layout = LabelledLayout(self.label, 1 + len(self.fields))


def _labelled_slowly(data: bytes) -> tuple[str, tuple[float, ...]]:
    """``(label, numbers)`` of a well-formed labelled array, read by rclpy (MalformedMessage
    for anything else)."""
    msg = _deserialize(data, Float64MultiArray)
    return check_labelled(msg), tuple(msg.data)


class LabelledInput(_Labelled):
    """Reads a labelled array of ``fields`` from its bytes."""

    raw = True

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...]]:
        values = self.layout.unpack(data)
        if values is None or not is_sample_time(values[0]):  # judged as any message
            label, values = _labelled_slowly(data)
            if label != self.label:
                raise MalformedMessage(f'labels {label!r}, not {self.label!r}')
        return round(values[0] * 1e9), values


class AnyLabelledInput:
    """Reads a well-formed labelled array of any labels from its bytes (rclpy's way: for
    topics whose layout is not fixed, such as a progress report's per-topic counts)."""

    raw = True

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...]]:
        values = _labelled_slowly(data)[1]
        return round(values[0] * 1e9), values


def labelled_input(fields: Sequence[str] | None) -> LabelledInput | AnyLabelledInput:
    """The reader of a labelled array of ``fields``, or of any labels (None)."""
    return AnyLabelledInput() if fields is None else LabelledInput(fields)


#: The frame of the graph's torque command and request (the ego's).
COMMAND_FRAME = 'ego'


class StampedInput:
    """A message of ``msg_type`` with a header and ``n`` float64 after it, sent with the frame
    id ``frame_id`` by the graph; ``numbers_of(msg)`` reads a deserialized one's in order."""

    raw = True

    def __init__(self, msg_type: Any, frame_id: str, n: int,
                 numbers_of: Callable[[Any], tuple[float, ...]]) -> None:
        self.msg_type = msg_type
        self._layout = StampedLayout(frame_id, n)
        self._numbers_of = numbers_of

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...]]:
        got = self._layout.unpack(data)
        if got is not None:
            return got
        msg = _deserialize(data, self.msg_type)
        return header_ns(msg), self._numbers_of(msg)


def wrench_numbers(msg: Any) -> tuple[float, ...]:
    """A ``WrenchStamped``'s numbers: force x, y, z, torque x, y, z."""
    f, t = msg.wrench.force, msg.wrench.torque
    return (f.x, f.y, f.z, t.x, t.y, t.z)


#: Where a wrench's torque about y (the graph's generalized torque) is in its numbers.
TORQUE_Y = 4


def wrench_input() -> StampedInput:
    """The graph's torque command or request: ``WrenchStamped`` in the frame ``ego``."""
    from geometry_msgs.msg import WrenchStamped
    return StampedInput(WrenchStamped, COMMAND_FRAME, 6, wrench_numbers)


class LabelledOutput(_Labelled):
    """The bytes of a labelled array of ``fields``: ``pack(ns, values)`` with ``values`` as
    :func:`acc_common.conversions.fill` takes them (and checks them: by field name, or every
    field in order); :meth:`numbers` and ``layout.pack`` are its two halves."""

    def numbers(self, ns: int, values: Any) -> Sequence[float]:
        """The array's numbers, ``stamp_s`` first, checked."""
        return labelled_numbers(self.label, ns, values)

    def pack(self, ns: int, values: Any) -> bytes:
        return self.layout.pack(self.numbers(ns, values))


class WrenchOutput:
    """The bytes of the graph's ``WrenchStamped`` command: frame ``ego``, the generalized
    torque about y, every other field 0."""

    def __init__(self) -> None:
        self._layout = StampedLayout(COMMAND_FRAME, 6)

    def pack(self, ns: int, torque_y: float) -> bytes:
        return self._layout.pack(ns, (0.0, 0.0, 0.0, 0.0, float(torque_y), 0.0))
