"""The standard topics derived from /vehicle_sim/state and /acc_outer/state: one conversion,
the messages ROS tools saw when they were the control path, and the recorder's wiring around
them."""

import math

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from acc_common.graph_topics import DEFAULT_TOPICS, derived_source, subscribed
from acc_bringup.recorder import RecorderNode
from acc_common import topics
from acc_common.conversions import as_dict, quaternion_pitch, stamp_ns
from acc_common.derived import OUTER_FIELDS, TYPES, DerivedMessages, source_of

#: the state fields, in order
VALUES = (245.5, 27.25, 200.0, 20.5, -1.25, -0.03, 3.0, 812.5, 0.9, 850.0)
NS = 12_340_000_000


def test_every_derived_topic_carries_its_field_of_the_state_at_its_stamp():
    derived = DerivedMessages()
    got = dict(derived.messages(NS, VALUES))
    assert set(got) == set(topics.DERIVED) == set(TYPES) - {topics.ACCEL_REF}
    for topic, msg in got.items():
        assert isinstance(msg, TYPES[topic]), topic
    lead_x, lead_v, ego_x, ego_v, ego_a, pitch, gear, applied, _friction, accepted = VALUES
    assert got[topics.LEAD_POSE].pose.position.x == lead_x
    assert got[topics.LEAD_POSE].pose.orientation.w == 1.0
    assert got[topics.LEAD_TWIST].twist.linear.x == lead_v
    assert got[topics.EGO_POSE].pose.position.x == ego_x
    o = got[topics.EGO_POSE].pose.orientation
    assert quaternion_pitch(o.x, o.y, o.z, o.w) == pytest.approx(pitch, abs=1e-15)
    assert got[topics.EGO_TWIST].twist.linear.x == ego_v
    assert got[topics.EGO_ACCEL].accel.linear.x == ego_a
    assert as_dict(got[topics.POWERTRAIN_STATUS]) == {
        'stamp_s': NS * 1e-9, 'gear': gear, 'torque_applied_nm': applied,
        'torque_accepted_nm': accepted}
    for topic in topics.DERIVED[:-1]:
        assert stamp_ns(got[topic].header.stamp) == NS, topic
        assert got[topic].header.frame_id == 'road', topic


def test_the_messages_survive_serialization_and_are_refilled_not_reallocated():
    derived = DerivedMessages()
    first = {t: serialize_message(m) for t, m in derived.messages(NS, VALUES)}
    pose = derived.of(topics.EGO_POSE)
    derived.fill(NS + 10_000_000, (0.0,) * 5 + (0.0, 1.0, 0.0, 0.9, 0.0))
    assert derived.of(topics.EGO_POSE) is pose  # the same object, refilled
    back = deserialize_message(first[topics.EGO_TWIST], TYPES[topics.EGO_TWIST])
    assert back.twist.linear.x == VALUES[3] and stamp_ns(back.header.stamp) == NS
    assert not math.isnan(derived.of(topics.POWERTRAIN_STATUS).data[0])


def test_the_acceleration_reference_is_the_outer_state_s_a_ref_in_the_ego_frame():
    """/acc/accel_ref as acc_outer published it when it was the control path: AccelStamped,
    frame 'ego', a_ref in linear.x, the rest 0, at the state's stamp."""
    values = tuple(float(i) + 0.5 for i in range(len(OUTER_FIELDS)))
    derived = DerivedMessages(topics.OUTER_STATE)
    got = dict(derived.messages(NS, values))
    assert list(got) == [topics.ACCEL_REF]
    msg = got[topics.ACCEL_REF]
    assert isinstance(msg, TYPES[topics.ACCEL_REF]) and msg.header.frame_id == 'ego'
    assert stamp_ns(msg.header.stamp) == NS
    assert msg.accel.linear.x == values[OUTER_FIELDS.index('a_ref_mps2')]
    a = msg.accel
    assert (a.linear.y, a.linear.z, a.angular.x, a.angular.y, a.angular.z) == (0.0,) * 5


@pytest.mark.parametrize('name, graph, state', [
    ('/ego/pose', topics.EGO_POSE, '/vehicle_sim/state'),
    ('/car3/lead/twist', topics.LEAD_TWIST, '/car3/vehicle_sim/state'),
    ('/car1/powertrain/status', topics.POWERTRAIN_STATUS, '/car1/vehicle_sim/state'),
    ('/acc/accel_ref', topics.ACCEL_REF, '/acc_outer/state'),
    ('/car2/acc/accel_ref', topics.ACCEL_REF, '/car2/acc_outer/state'),
])
def test_a_derived_topic_comes_from_its_own_vehicle_s_message(name, graph, state):
    assert source_of(name, graph) == state
    assert derived_source(name) == state


def test_the_recorder_subscribes_to_the_sources_in_place_of_the_derived_topics():
    assert derived_source('/acc_outer/state') is None and derived_source('/clock') is None
    wanted = subscribed(DEFAULT_TOPICS)
    assert not set(wanted) & set(topics.DERIVED_FROM)
    assert wanted.count(topics.VEHICLE_STATE) == 1 and wanted.count(topics.OUTER_STATE) == 1
    assert subscribed(['/car2/ego/pose', '/car2/ego/twist']) == ['/car2/vehicle_sim/state']
    assert RecorderNode.io({})[0] == tuple(wanted)  # what the start condition waits for


def test_a_recording_made_before_the_state_topic_still_gives_its_series(tmp_path):
    """acc-analyze of an older recording, which has the standard topics and no state: its
    speeds, acceleration and gear come from those, as they did."""
    from acc_recordings.analyze import load_series
    from acc_recordings.bag import BagWriter
    from acc_common.graph_topics import GRAPH_TOPICS
    writer = BagWriter(tmp_path / 'old', compression='none')
    derived = DerivedMessages()
    records = {t: writer.add_topic(t, GRAPH_TOPICS[t], [], '') for t in topics.DERIVED}
    for k in range(5):
        ns = k * 10_000_000
        values = (100.0 + k, 25.0 + k, float(k), 20.0 + k, 0.5 * k, 0.0, 2.0, 100.0 * k, 0.9,
                  100.0 * k)
        for topic, msg in derived.messages(ns, values):
            writer.write(records[topic], ns, ns, serialize_message(msg))
    writer.close()
    series = load_series(tmp_path / 'old')
    assert list(series['v_lead']) == [25.0 + k for k in range(5)]
    assert list(series['v_ego']) == [20.0 + k for k in range(5)]
    assert list(series['accel_ego']) == [0.5 * k for k in range(5)]
    assert list(series['gear']) == [2.0] * 5
    assert list(series['torque_applied']) == [100.0 * k for k in range(5)]


def test_the_recorder_rebuilds_from_the_state_bytes_and_judges_a_bad_one_as_before():
    """The recorder reads the state's bytes without rclpy (acc_common.cdr) whatever rmw left in
    their padding, and rebuilds the six topics; a state whose stamp is not a sample time or
    whose layout is another is counted malformed and rebuilds nothing, as the slow path did."""
    from types import SimpleNamespace

    from acc_common.conversions import fill, labelled_array
    from acc_common.derived import STATE_FIELDS, SerializedDerived
    written: list = []
    fake = SimpleNamespace(
        _derived=SerializedDerived(), malformed={},
        writer=SimpleNamespace(write=lambda record, log, stamp, data: written.append(
            (record, stamp, data))),
        _record_for=lambda name: name, progress=SimpleNamespace(seen=lambda name, stamp: None))
    rebuild = [(t, t) for t in topics.DERIVED]
    state = labelled_array(STATE_FIELDS)
    good = serialize_message(fill(state, NS, VALUES))
    RecorderNode._write_derived(fake, topics.VEHICLE_STATE, topics.VEHICLE_STATE, rebuild,
                                good, NS, NS)
    assert [(r, s) for r, s, _ in written] == [(t, NS) for t in topics.DERIVED]
    for topic, _, data in written:
        assert data == fake._derived.of(topic, NS, VALUES)
    bad = [serialize_message(fill(state, ns, VALUES)) for ns in (round(2e16), -5_000_000_000)]
    state.data[0] = math.nan
    bad.append(serialize_message(state))
    bad.append(serialize_message(fill(labelled_array(STATE_FIELDS[:-1]), NS, VALUES[:-1])))
    written.clear()
    for data in bad:
        RecorderNode._write_derived(fake, topics.VEHICLE_STATE, topics.VEHICLE_STATE, rebuild,
                                    data, NS, NS)
    assert written == [] and fake.malformed == {topics.VEHICLE_STATE: len(bad)}
    # the outer loop's state the same way, under a namespace; and a vehicle state on its
    # topic is not its layout
    from acc_common.derived import OUTER_FIELDS
    outer = labelled_array(OUTER_FIELDS)
    values = tuple(0.25 * i for i in range(len(OUTER_FIELDS)))
    written.clear()
    fake.malformed.clear()
    RecorderNode._write_derived(fake, '/car2/acc_outer/state', topics.OUTER_STATE,
                                [('/car2/acc/accel_ref', topics.ACCEL_REF)],
                                serialize_message(fill(outer, NS, values)), NS, NS)
    assert written == [('/car2/acc/accel_ref', NS,
                        fake._derived.of(topics.ACCEL_REF, NS, values))]
    RecorderNode._write_derived(fake, '/car2/acc_outer/state', topics.OUTER_STATE,
                                [('/car2/acc/accel_ref', topics.ACCEL_REF)], good, NS, NS)
    assert len(written) == 1 and fake.malformed == {'/car2/acc_outer/state': 1}
