"""CDR bytes of the few fixed-layout messages the recorder rebuilds, without message objects.

The recorder rebuilds the standard topics of every recorded state sample (acc_common.derived).
Filling ROS message objects and serializing them with rclpy costs ~35 us a sample; these
layouts have no variable part but the numbers (the frame id and the label are constant), so
each message is a constant prefix and a ``struct`` of its numbers. The bytes are those rclpy's
``serialize_message`` writes (little-endian CDR, XCDR1 as rmw_fastrtps sends it) but for the
padding, which rmw leaves unwritten and these write as zeros;
``src/acc_common/test/test_cdr.py`` checks that for many values.

Layout rules used (OMG CDR): a 4-byte encapsulation header, then each primitive aligned to its
size counted from the end of that header; a string is a uint32 length (its NUL included), the
characters and a NUL; a sequence is a uint32 count and its elements. No ROS import.
"""

from __future__ import annotations

import struct
from typing import Sequence

#: little-endian CDR (what rmw_fastrtps writes on this machine's little-endian CPU)
ENCAPSULATION = b'\x00\x01\x00\x00'
#: a std_msgs/Header's stamp: int32 sec, uint32 nanosec
_STAMP = struct.Struct('<iI')


class _Builder:
    """The constant bytes of a layout, with where its padding is: rmw_fastrtps leaves the
    padding bytes unwritten (whatever was in its buffer, seen here), so a reader must skip them,
    and these layouts write zeros there."""

    def __init__(self) -> None:
        self.data = bytearray(ENCAPSULATION)
        self.pads: list[tuple[int, int]] = []  # [start, end) of padding, in the whole message

    @property
    def at(self) -> int:  # offset in the payload (alignment counts from its start)
        return len(self.data) - len(ENCAPSULATION)

    def align(self, alignment: int) -> None:
        pad = -self.at % alignment
        if pad:
            self.pads.append((len(self.data), len(self.data) + pad))
            self.data += b'\x00' * pad

    def uint32(self, *values: int) -> None:
        self.align(4)
        self.data += struct.pack(f'<{len(values)}I', *values)

    def string(self, text: str) -> None:
        raw = text.encode('utf-8') + b'\x00'
        self.uint32(len(raw))
        self.data += raw


class StampedLayout:
    """``std_msgs/Header`` with a constant frame id, then ``n`` float64 (PoseStamped: 7,
    TwistStamped and AccelStamped: 6)."""

    def __init__(self, frame_id: str, n: int) -> None:
        head = _Builder()
        head.data += b'\x00' * 8  # the stamp: int32 sec, uint32 nanosec
        head.string(frame_id)
        head.align(8)
        self._frame = bytes(head.data[len(ENCAPSULATION) + 8:])
        self.pads = head.pads
        self._numbers = struct.Struct(f'<{n}d')
        self._at = len(head.data)  # where the numbers start
        self.size = self._at + self._numbers.size
        # what a reader compares: the encapsulation and the frame id, not the stamp or padding
        frame = len(ENCAPSULATION) + 8
        cuts = [frame] + [x for pad in self.pads for x in pad] + [self._at]
        self._checked = [(a, b, bytes(head.data[a:b]))
                         for a, b in zip(cuts[::2], cuts[1::2]) if b > a]

    def pack(self, ns: int, values: Sequence[float]) -> bytes:
        """The message stamped ``ns`` (as :func:`acc_common.conversions.set_time` splits it)
        with ``values`` in field order."""
        return (ENCAPSULATION + _STAMP.pack(ns // 1_000_000_000, ns % 1_000_000_000)
                + self._frame + self._numbers.pack(*values))

    def unpack(self, data: bytes) -> tuple[int, tuple[float, ...]] | None:
        """``(stamp [ns], numbers)`` of a message of exactly this layout, its frame id
        included (padding not looked at); None for any other bytes, a stamp whose nanoseconds
        are not below 1e9 too (the caller reads those the slow way and judges them)."""
        if len(data) != self.size or data[:4] != ENCAPSULATION:
            return None
        for a, b, expected in self._checked:
            if data[a:b] != expected:
                return None
        sec, nanosec = _STAMP.unpack_from(data, 4)
        if nanosec >= 1_000_000_000:
            return None
        return sec * 1_000_000_000 + nanosec, self._numbers.unpack_from(data, self._at)


class LabelledLayout:
    """``std_msgs/Float64MultiArray`` of one labelled dimension (acc_common.conversions
    .labelled_array): ``n`` numbers, ``stamp_s`` first."""

    def __init__(self, label: str, n: int) -> None:
        body = _Builder()
        body.uint32(1)          # layout.dim: one dimension,
        body.string(label)      # its label,
        body.uint32(n, n, 0)    # size, stride; layout.data_offset
        body.uint32(n)          # data: n float64
        body.align(8)
        self.prefix = bytes(body.data)
        self.pads = body.pads
        # what a reader compares: the prefix but its padding
        cuts = [0] + [x for pad in self.pads for x in pad] + [len(self.prefix)]
        self._checked = [(a, b) for a, b in zip(cuts[::2], cuts[1::2]) if b > a]
        self._numbers = struct.Struct(f'<{n}d')
        self.size = len(self.prefix) + self._numbers.size

    def pack(self, values: Sequence[float]) -> bytes:
        return self.prefix + self._numbers.pack(*values)

    def unpack(self, data: bytes) -> tuple[float, ...] | None:
        """The numbers of a message of exactly this layout (its padding not looked at); None
        for any other bytes (the caller reads those the slow way and judges them)."""
        if len(data) != self.size:
            return None
        prefix = self.prefix
        for a, b in self._checked:
            if data[a:b] != prefix[a:b]:
                return None
        return self._numbers.unpack_from(data, len(prefix))
