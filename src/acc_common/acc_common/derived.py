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
