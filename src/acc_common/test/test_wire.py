"""Inputs read from their bytes (acc_common.wire) give what rclpy's messages give, and take
the slow way, judged as before, for anything else."""

import math

import numpy as np
import pytest

pytest.importorskip('rclpy')
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension  # noqa: E402

from acc_common.conversions import MalformedMessage, fill, labelled_array, to_time  # noqa: E402
from acc_common.wire import (TORQUE_Y, LabelledInput, wrench_input,  # noqa: E402
                                 wrench_numbers)
from acc_common.derived import STATE_FIELDS  # noqa: E402

pytestmark = pytest.mark.ros

SPECIAL = [0.0, -0.0, 1e-300, -1e300, math.inf, -math.inf, math.nan]
STAMPS = [0, 1, 999_999_799, 1_000_000_000, 10_000_000, 80_010_000_000, 9_999_999 * 10**9]


def _same(a, b) -> bool:
    return np.array_equal(np.array(a, dtype=float), np.array(b, dtype=float), equal_nan=True)


def test_a_state_s_numbers_from_its_bytes_equal_the_message_s_data():
    state, decoder = labelled_array(STATE_FIELDS), LabelledInput(STATE_FIELDS)
    rng = np.random.default_rng(5)
    for i in range(200):
        values = list(rng.normal(size=len(STATE_FIELDS)) * 100)
        values[i % len(values)] = SPECIAL[i % len(SPECIAL)]
        ns = STAMPS[i % len(STAMPS)] + i
        msg = fill(state, ns, values)
        stamp, numbers = decoder.decode(serialize_message(msg))
        assert stamp == round(msg.data[0] * 1e9) and _same(numbers, msg.data)


@pytest.mark.parametrize('case', ['nan stamp', 'stamp 2e7 s', 'stamp -5 s', 'other labels',
                                  'one field short', 'no layout', 'labels, no data',
                                  'not CDR', 'empty'])
def test_anything_but_the_topic_s_layout_at_a_sample_time_is_malformed(case):
    decoder = LabelledInput(STATE_FIELDS)
    values = [1.0] * len(STATE_FIELDS)
    state = labelled_array(STATE_FIELDS)
    if case == 'nan stamp':
        fill(state, 0, values).data[0] = math.nan
        data = serialize_message(state)
    elif case.startswith('stamp'):
        ns = {'stamp 2e7 s': 2 * 10**16, 'stamp -5 s': -5 * 10**9}[case]
        data = serialize_message(fill(state, ns, values))
    elif case == 'other labels':
        data = serialize_message(fill(labelled_array(('a',) * len(values)), 0, values))
    elif case == 'one field short':
        data = serialize_message(fill(labelled_array(STATE_FIELDS[:-1]), 0, values[:-1]))
    elif case == 'no layout':
        data = serialize_message(Float64MultiArray(data=[0.0, 1.0]))
    elif case == 'labels, no data':
        empty = Float64MultiArray()
        empty.layout.dim = [MultiArrayDimension(label=state.layout.dim[0].label,
                                                size=len(STATE_FIELDS) + 1)]
        data = serialize_message(empty)
    elif case == 'not CDR':
        data = b'\x07' * 91
    else:
        data = b''
    with pytest.raises(MalformedMessage):
        decoder.decode(data)


@pytest.mark.parametrize('frame', ['ego', '', 'base_link'])
def test_a_wrench_s_numbers_from_its_bytes_in_any_frame(frame):
    """The graph's frame 'ego' is read from the bytes; another writer's frame the slow way:
    the same numbers either way."""
    decoder = wrench_input()
    for i, ns in enumerate(STAMPS):
        msg = WrenchStamped()
        msg.header.stamp = to_time(ns)
        msg.header.frame_id = frame
        msg.wrench.torque.y = SPECIAL[i % len(SPECIAL)]
        msg.wrench.force.x = -12.5 * i
        stamp, numbers = decoder.decode(serialize_message(msg))
        assert stamp == ns and _same(numbers, wrench_numbers(msg))
        assert _same([numbers[TORQUE_Y]], [msg.wrench.torque.y])


def test_bytes_that_are_no_wrench_are_malformed():
    decoder = wrench_input()
    good = serialize_message(WrenchStamped())
    for data in (b'', b'\x00\x01\x00\x00', good[:-8], b'\xff' * len(good)):
        with pytest.raises(MalformedMessage):
            decoder.decode(data)


def _unpadded(data: bytes, pads) -> bytes:
    kept = bytearray(data)
    for a, b in pads:
        kept[a:b] = b'\x00' * (b - a)
    return bytes(kept)


def test_what_a_node_publishes_is_rclpy_s_serialization_of_the_filled_message():
    """A labelled array's and a command's bytes equal serialize_message of the message the
    node used to fill (rmw's padding aside), and read back to the same numbers."""
    from acc_common.cdr import LabelledLayout, StampedLayout
    from acc_common.wire import LabelledOutput, WrenchOutput
    out, state = LabelledOutput(STATE_FIELDS), labelled_array(STATE_FIELDS)
    pads = LabelledLayout(out.label, 1 + len(STATE_FIELDS)).pads
    command, wrench = WrenchOutput(), WrenchStamped()
    wrench.header.frame_id = 'ego'
    wrench_pads = StampedLayout('ego', 6).pads
    rng = np.random.default_rng(9)
    for i in range(100):
        ns = STAMPS[i % len(STAMPS)] + i
        values = dict(zip(STATE_FIELDS, rng.normal(size=len(STATE_FIELDS)) * 50))
        values[STATE_FIELDS[i % len(STATE_FIELDS)]] = SPECIAL[i % len(SPECIAL)]
        ours = out.pack(ns, values)
        assert ours == _unpadded(serialize_message(fill(state, ns, values)), pads)
        assert _same(LabelledInput(STATE_FIELDS).decode(ours)[1], state.data)
        torque = SPECIAL[i % len(SPECIAL)] if i % 3 else float(rng.normal() * 1000)
        wrench.header.stamp = to_time(ns)
        wrench.wrench.torque.y = torque
        ours = command.pack(ns, torque)
        assert ours == _unpadded(serialize_message(wrench), wrench_pads)
        assert wrench_input().decode(ours)[0] == ns


def test_a_labelled_output_checks_its_fields_as_fill_does():
    from acc_common.wire import LabelledOutput
    out = LabelledOutput(('a', 'b'))
    with pytest.raises(ValueError, match='missing'):
        out.pack(0, {'a': 1.0})
    with pytest.raises(ValueError, match='unknown'):
        out.pack(0, {'a': 1.0, 'b': 2.0, 'c': 3.0})
    with pytest.raises(ValueError, match='3 values for 2 fields'):
        out.pack(0, (1.0, 2.0, 3.0))
