"""The recorder's CDR bytes of the derived topics equal rclpy's serialization of the same
messages (acc_common.cdr, acc_common.derived.SerializedDerived)."""

import math

import numpy as np
import pytest

pytest.importorskip('rclpy')
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from acc_common import topics  # noqa: E402
from acc_common.conversions import fill, labelled_array  # noqa: E402
from acc_common.derived import (OUTER_FIELDS, STATE_FIELDS, DerivedMessages,  # noqa: E402
                                SerializedDerived)

pytestmark = pytest.mark.ros

STAMPS = [0, 1, 999_999_799, 1_000_000_000, 10_000_000, 80_010_000_000, 2**31 * 10**9 - 1000]


def samples():
    rng = np.random.default_rng(3)
    special = [0.0, -0.0, 1e-300, -1e300, math.inf, -math.inf, math.nan]
    for i in range(200):
        values = list(rng.normal(size=10) * [100, 30, 100, 30, 3, 0.05, 3, 2000, 1, 2000])
        if i < 2 * len(special):  # in the positions, speeds, accel and torque (not pitch, gear)
            values[(0, 1, 2, 3, 4, 7)[i % 6]] = special[i % len(special)]
        values[6] = float(int(abs(values[6])) + 1)  # a gear
        yield STAMPS[i % len(STAMPS)] + i, values


def unpadded(data, pads):
    """The bytes but their padding (rmw leaves it unwritten: not the same twice)."""
    kept = bytearray(data)
    for a, b in pads:
        kept[a:b] = b'\x00' * (b - a)
    return bytes(kept)


def test_derived_bytes_equal_rclpy_serialization_of_the_filled_messages():
    messages, fast = DerivedMessages(), SerializedDerived()
    for ns, values in samples():
        messages.fill(ns, values)
        for topic in topics.DERIVED:
            ours, theirs = fast.of(topic, ns, values), serialize_message(messages.of(topic))
            pads = fast.layouts[topic].pads
            assert ours == unpadded(ours, pads), 'zeros in the padding'
            assert ours == unpadded(theirs, pads), topic
            back = deserialize_message(ours, type(messages.of(topic)))
            assert (serialize_message(back) == serialize_message(messages.of(topic))
                    or unpadded(serialize_message(back), pads) == ours), topic


def test_accel_ref_bytes_equal_rclpy_serialization_of_the_filled_message():
    """acc_outer's /acc/accel_ref from its state (frame 'ego', another prefix length)."""
    messages, fast = DerivedMessages(topics.OUTER_STATE), SerializedDerived()
    pads = fast.layouts[topics.ACCEL_REF].pads
    for ns, values in samples():
        outer = (values * 2)[:len(OUTER_FIELDS)]
        messages.fill(ns, outer)
        ours = fast.of(topics.ACCEL_REF, ns, outer)
        theirs = serialize_message(messages.of(topics.ACCEL_REF))
        assert ours == unpadded(ours, pads) and ours == unpadded(theirs, pads)
        back = fast.sources[topics.OUTER_STATE].unpack(
            serialize_message(fill(labelled_array(OUTER_FIELDS), ns, outer)))
        assert np.array_equal(np.array(back[1:]), np.array(outer), equal_nan=True)


def test_state_bytes_are_read_back_to_their_numbers_and_other_bytes_are_not():
    fast = SerializedDerived()
    state = labelled_array(STATE_FIELDS)
    for ns, values in samples():
        values[6] = values[7]  # any number, NaN and infinities too
        data = serialize_message(fill(state, ns, values))
        expected = deserialize_message(data, Float64MultiArray).data
        got = fast.state.unpack(data)
        assert got is not None
        assert np.array_equal(np.array(got), np.array(expected), equal_nan=True)
    # another layout, a short or a longer message, other bytes: not read (the slow path judges)
    other = serialize_message(fill(labelled_array(('a', 'b')), 1, (1.0, 2.0)))
    good = serialize_message(fill(state, 5, [1.0] * len(STATE_FIELDS)))
    for data in (other, good[:-8], good + b'\x00' * 8, b'', b'\x00\x01\x00\x00'):
        assert fast.state.unpack(data) is None
