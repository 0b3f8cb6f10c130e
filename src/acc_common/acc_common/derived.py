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

from typing import Iterable, Iterator, Sequence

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


class DerivedMessages:
    """Preallocated standard messages, filled from a state sample (no allocation per sample)."""

    def __init__(self) -> None:
        self.lead_pose, self.ego_pose = PoseStamped(), PoseStamped()
        self.lead_twist, self.ego_twist = TwistStamped(), TwistStamped()
        self.ego_accel = AccelStamped()
        self.status = labelled_array(LABELLED_FIELDS[topics.POWERTRAIN_STATUS])
        self._stamped = (self.lead_pose, self.lead_twist, self.ego_pose, self.ego_twist,
                         self.ego_accel)
        for msg in self._stamped:
            msg.header.frame_id = FRAME_ID
        self.lead_pose.pose.orientation.w = 1.0
        self._by_topic = {topics.LEAD_POSE: self.lead_pose, topics.LEAD_TWIST: self.lead_twist,
                          topics.EGO_POSE: self.ego_pose, topics.EGO_TWIST: self.ego_twist,
                          topics.EGO_ACCEL: self.ego_accel, topics.POWERTRAIN_STATUS: self.status}

    def fill(self, ns: int, values: Sequence[float]) -> None:
        """Set every message to the sample at ``ns`` whose state fields are ``values`` (in the
        order of :data:`STATE_FIELDS`)."""
        lead_x, lead_v, ego_x, ego_v, ego_a, pitch, gear, applied = values
        for msg in self._stamped:
            set_time(msg.header.stamp, ns)
        self.lead_pose.pose.position.x = lead_x
        self.lead_twist.twist.linear.x = lead_v
        self.ego_pose.pose.position.x = ego_x
        o = self.ego_pose.pose.orientation
        o.x, o.y, o.z, o.w = pitch_quaternion(pitch)
        self.ego_twist.twist.linear.x = ego_v
        self.ego_accel.accel.linear.x = ego_a
        fill(self.status, ns, (gear, applied))

    def messages(self, ns: int, values: Sequence[float],
                 wanted: Iterable[str] = topics.DERIVED) -> Iterator[tuple[str, object]]:
        """``(derived topic, message)`` for each of ``wanted``, filled from the sample."""
        self.fill(ns, values)
        for topic in wanted:
            yield topic, self._by_topic[topic]

    def of(self, topic: str) -> object:
        """The message of ``topic`` as last filled."""
        return self._by_topic[topic]


class SerializedDerived:
    """The derived topics of a state sample as CDR bytes: what ``serialize_message`` writes of
    :class:`DerivedMessages`' messages filled from it, built without message objects
    (:mod:`acc_common.cdr`; the recorder's path, ~6x cheaper). :attr:`state` reads a state
    message of the simulator's layout back to its numbers."""

    def __init__(self) -> None:
        pose, vector = StampedLayout(FRAME_ID, 7), StampedLayout(FRAME_ID, 6)
        status = LabelledLayout(labelled_array(LABELLED_FIELDS[topics.POWERTRAIN_STATUS])
                                .layout.dim[0].label, 3)
        self.state = LabelledLayout(STATE_LABEL, 1 + len(STATE_FIELDS))
        zero = 0.0

        def lead_pose(ns: int, v: Sequence[float]) -> bytes:
            return pose.pack(ns, (v[0], zero, zero, zero, zero, zero, 1.0))

        def ego_pose(ns: int, v: Sequence[float]) -> bytes:
            return pose.pack(ns, (v[2], zero, zero, *pitch_quaternion(v[5])))

        def twist(index: int):
            return lambda ns, v: vector.pack(ns, (v[index], zero, zero, zero, zero, zero))
        #: the layout of each derived topic (its padding: :attr:`acc_common.cdr.LabelledLayout
        #: .pads`)
        self.layouts = {topics.LEAD_POSE: pose, topics.LEAD_TWIST: vector, topics.EGO_POSE: pose,
                        topics.EGO_TWIST: vector, topics.EGO_ACCEL: vector,
                        topics.POWERTRAIN_STATUS: status}
        self._build = {topics.LEAD_POSE: lead_pose, topics.LEAD_TWIST: twist(1),
                       topics.EGO_POSE: ego_pose, topics.EGO_TWIST: twist(3),
                       topics.EGO_ACCEL: twist(4),
                       topics.POWERTRAIN_STATUS: lambda ns, v: status.pack(
                           (ns * 1e-9, float(v[6]), float(v[7])))}

    def of(self, topic: str, ns: int, values: Sequence[float]) -> bytes:
        """The derived ``topic`` of the sample at ``ns`` whose state fields are ``values`` (in
        the order of :data:`STATE_FIELDS`)."""
        return self._build[topic](ns, values)
