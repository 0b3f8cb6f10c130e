"""The standard sensor topics of a vehicle, derived from its state message.

The control path carries one labelled array per vehicle and sample,
:data:`acc_common.topics.VEHICLE_STATE`; the graph's nodes read nothing else of the simulator.
The standard topics ROS tools expect (``PoseStamped`` on ``/ego/pose``, ``TwistStamped`` on
``/ego/twist``, ... :data:`acc_common.topics.DERIVED`) are derived from it here, in one place:
the simulator publishes each of them while it has a subscriber (``ros2 topic echo``, rviz,
Foxglove live) and the recorder rebuilds them into the recording from the state it records, so
both show the same messages, at every sample, as when they were the control path.
"""

from __future__ import annotations

import functools

from typing import Callable, Iterable, Iterator, Sequence

from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from std_msgs.msg import Float64MultiArray

from acc_common import topics
from acc_common.cdr import LabelledLayout, StampedLayout
from acc_common.conversions import fill, labelled_array, pitch_quaternion, set_time
from acc_common.fields import LABELLED_FIELDS

#: The fields of the state message after stamp_s, in order.
STATE_FIELDS = LABELLED_FIELDS[topics.VEHICLE_STATE]
#: The layout label of every state message (``stamp_s`` and the fields).
STATE_LABEL = labelled_array(STATE_FIELDS).layout.dim[0].label
#: The message type of each derived topic.
TYPES = {topics.LEAD_POSE: PoseStamped, topics.LEAD_TWIST: TwistStamped,
         topics.EGO_POSE: PoseStamped, topics.EGO_TWIST: TwistStamped,
         topics.EGO_ACCEL: AccelStamped, topics.POWERTRAIN_STATUS: Float64MultiArray}
#: The frame of every derived message (x along the road).
FRAME_ID = 'road'


def state_topic_of(name: str, derived: str) -> str:
    """The state topic the derived topic ``name`` (graph topic ``derived``, under whatever
    prefix) comes from: ``/car1/ego/pose`` -> ``/car1/vehicle_sim/state``."""
    return name[:len(name) - len(derived)] + topics.VEHICLE_STATE


#: Per derived topic, its message's numbers in field order, from a state sample's fields ``v``
#: (in the order of :data:`STATE_FIELDS`): the one conversion, which both the messages of
#: :class:`DerivedMessages` and the bytes of :class:`SerializedDerived` are made of.  A pose is
#: position x, y, z and orientation x, y, z, w; a twist or an accel is linear x, y, z and
#: angular x, y, z; the powertrain status is its labelled fields after ``stamp_s``.
NUMBERS = {
    topics.LEAD_POSE: lambda v: (v[0], 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
    topics.LEAD_TWIST: lambda v: (v[1], 0.0, 0.0, 0.0, 0.0, 0.0),
    topics.EGO_POSE: lambda v: (v[2], 0.0, 0.0, *pitch_quaternion(v[5])),
    topics.EGO_TWIST: lambda v: (v[3], 0.0, 0.0, 0.0, 0.0, 0.0),
    topics.EGO_ACCEL: lambda v: (v[4], 0.0, 0.0, 0.0, 0.0, 0.0),
    topics.POWERTRAIN_STATUS: lambda v: (v[6], v[7]),
}


def _set_pose(msg: PoseStamped, numbers: Sequence[float]) -> None:
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = numbers


def _set_vector(vector) -> Callable[[object, Sequence[float]], None]:
    def set_numbers(msg, numbers: Sequence[float]) -> None:
        linear, angular = getattr(msg, vector).linear, getattr(msg, vector).angular
        linear.x, linear.y, linear.z, angular.x, angular.y, angular.z = numbers
    return set_numbers


_SETTERS = {PoseStamped: _set_pose, TwistStamped: _set_vector('twist'),
            AccelStamped: _set_vector('accel')}


class DerivedMessages:
    """Preallocated standard messages, filled from a state sample (no allocation per sample):
    the derived topics as ROS messages (tools and tests; the simulator and the recorder send
    :class:`SerializedDerived`'s bytes of the same :data:`NUMBERS`)."""

    def __init__(self) -> None:
        self._by_topic = {topic: kind() for topic, kind in TYPES.items()
                          if kind is not Float64MultiArray}
        for msg in self._by_topic.values():
            msg.header.frame_id = FRAME_ID
        self.status = labelled_array(LABELLED_FIELDS[topics.POWERTRAIN_STATUS])
        self._by_topic[topics.POWERTRAIN_STATUS] = self.status

    def fill(self, ns: int, values: Sequence[float]) -> None:
        """Set every message to the sample at ``ns`` whose state fields are ``values`` (in the
        order of :data:`STATE_FIELDS`)."""
        for topic, msg in self._by_topic.items():
            if msg is self.status:
                fill(msg, ns, NUMBERS[topic](values))
            else:
                set_time(msg.header.stamp, ns)
                _SETTERS[type(msg)](msg, NUMBERS[topic](values))

    def messages(self, ns: int, values: Sequence[float],
                 wanted: Iterable[str] = topics.DERIVED) -> Iterator[tuple[str, object]]:
        """``(derived topic, message)`` for each of ``wanted``, filled from the sample."""
        self.fill(ns, values)
        for topic in wanted:
            yield topic, self._by_topic[topic]

    def of(self, topic: str) -> object:
        """The message of ``topic`` as last filled."""
        return self._by_topic[topic]


def _stamped_bytes(layout: StampedLayout, numbers: Callable, ns: int,
                   v: Sequence[float]) -> bytes:
    return layout.pack(ns, numbers(v))


def _labelled_bytes(layout: LabelledLayout, numbers: Callable, ns: int,
                    v: Sequence[float]) -> bytes:
    return layout.pack((ns * 1e-9, *numbers(v)))  # stamp_s first, then the fields


class SerializedDerived:
    """The derived topics of a state sample as CDR bytes: what ``serialize_message`` writes of
    :class:`DerivedMessages`' messages filled from it (padding aside, zeros here), built from
    :data:`NUMBERS` without message objects (:mod:`acc_common.cdr`, ~6x cheaper): what the
    simulator publishes and the recorder rebuilds.  :attr:`state` reads a state message of the
    simulator's layout back to its numbers."""

    def __init__(self) -> None:
        pose, vector = StampedLayout(FRAME_ID, 7), StampedLayout(FRAME_ID, 6)
        status = LabelledLayout(labelled_array(LABELLED_FIELDS[topics.POWERTRAIN_STATUS])
                                .layout.dim[0].label, 3)
        self.state = LabelledLayout(STATE_LABEL, 1 + len(STATE_FIELDS))
        stamped = {topic: pose if kind is PoseStamped else vector
                   for topic, kind in TYPES.items() if kind is not Float64MultiArray}
        self._build: dict[str, Callable[[int, Sequence[float]], bytes]] = {
            topic: functools.partial(_stamped_bytes, layout, NUMBERS[topic])
            for topic, layout in stamped.items()}
        self._build[topics.POWERTRAIN_STATUS] = functools.partial(
            _labelled_bytes, status, NUMBERS[topics.POWERTRAIN_STATUS])
        #: the layout of each derived topic (its padding: ``.pads``)
        self.layouts: dict[str, StampedLayout | LabelledLayout] = {
            **stamped, topics.POWERTRAIN_STATUS: status}

    def of(self, topic: str, ns: int, values: Sequence[float]) -> bytes:
        """The derived ``topic`` of the sample at ``ns`` whose state fields are ``values`` (in
        the order of :data:`STATE_FIELDS`)."""
        return self._build[topic](ns, values)
