"""The standard topics of a vehicle, derived from the one message per sample of their node.

The control path carries one labelled array per vehicle and sample from the simulator,
:data:`acc_common.topics.VEHICLE_STATE`, and one from the outer loop,
:data:`acc_common.topics.OUTER_STATE`; the graph's nodes read nothing else of either.  The
standard topics ROS tools expect (``PoseStamped`` on ``/ego/pose``, ``TwistStamped`` on
``/ego/twist``, ... :data:`acc_common.topics.DERIVED`, and the outer loop's ``AccelStamped`` on
``/acc/accel_ref``) are derived from those here, in one place (:data:`NUMBERS`): their node
publishes each while it has a subscriber (``ros2 topic echo``, rviz, Foxglove live) and the
recorder rebuilds them into the recording from the message it records, so both show the same
messages, at every sample, as when they were the control path.
"""

from __future__ import annotations

import functools

from typing import Callable, Iterable, Iterator, Sequence

from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from std_msgs.msg import Float64MultiArray

from acc_common import topics
from acc_common.cdr import LabelledLayout, StampedLayout
from acc_common.wire import LabelledInput, LabelledOutput
from acc_common.conversions import fill, labelled_array, pitch_quaternion, set_time
from acc_common.fields import LABELLED_FIELDS

#: The fields of the state message after stamp_s, in order.
STATE_FIELDS = LABELLED_FIELDS[topics.VEHICLE_STATE]
#: The layout label of every state message (``stamp_s`` and the fields).
STATE_LABEL = labelled_array(STATE_FIELDS).layout.dim[0].label
#: The fields of the outer loop's state after stamp_s, in order.
OUTER_FIELDS = LABELLED_FIELDS[topics.OUTER_STATE]
#: The fields (after stamp_s) of each topic others are derived from.
SOURCE_FIELDS = {topics.VEHICLE_STATE: STATE_FIELDS, topics.OUTER_STATE: OUTER_FIELDS}
#: The message type of each derived topic.
TYPES = {topics.LEAD_POSE: PoseStamped, topics.LEAD_TWIST: TwistStamped,
         topics.EGO_POSE: PoseStamped, topics.EGO_TWIST: TwistStamped,
         topics.EGO_ACCEL: AccelStamped, topics.POWERTRAIN_STATUS: Float64MultiArray,
         topics.ACCEL_REF: AccelStamped}
#: The frame of the simulator's derived messages (x along the road).
FRAME_ID = 'road'
#: The frame of each stamped derived message: the acceleration reference is the ego's.
FRAMES = {**{t: FRAME_ID for t in topics.DERIVED}, topics.ACCEL_REF: 'ego'}
_A_REF = OUTER_FIELDS.index('a_ref_mps2')


def source_of(name: str, derived: str) -> str:
    """The topic the derived topic ``name`` (graph topic ``derived``, under whatever prefix)
    comes from: ``/car1/ego/pose`` -> ``/car1/vehicle_sim/state``, ``/acc/accel_ref`` ->
    ``/acc_outer/state``."""
    return name[:len(name) - len(derived)] + topics.DERIVED_FROM[derived]


#: Per derived topic, its message's numbers in field order, from a sample's fields ``v`` of the
#: topic it comes from (in the order of :data:`SOURCE_FIELDS`): the one conversion, which both
#: the messages of :class:`DerivedMessages` and the bytes of :class:`SerializedDerived` are
#: made of.  A pose is position x, y, z and orientation x, y, z, w; a twist or an accel is
#: linear x, y, z and angular x, y, z; the powertrain status is its labelled fields after
#: ``stamp_s``.
NUMBERS = {
    topics.LEAD_POSE: lambda v: (v[0], 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
    topics.LEAD_TWIST: lambda v: (v[1], 0.0, 0.0, 0.0, 0.0, 0.0),
    topics.EGO_POSE: lambda v: (v[2], 0.0, 0.0, *pitch_quaternion(v[5])),
    topics.EGO_TWIST: lambda v: (v[3], 0.0, 0.0, 0.0, 0.0, 0.0),
    topics.EGO_ACCEL: lambda v: (v[4], 0.0, 0.0, 0.0, 0.0, 0.0),
    topics.POWERTRAIN_STATUS: lambda v: (v[6], v[7], v[9]),
    topics.ACCEL_REF: lambda v: (v[_A_REF], 0.0, 0.0, 0.0, 0.0, 0.0),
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
    """Preallocated standard messages, filled from a sample of ``source`` (no allocation per
    sample): the topics derived from it as ROS messages (tools and tests; the nodes and the
    recorder send :class:`SerializedDerived`'s bytes of the same :data:`NUMBERS`)."""

    def __init__(self, source: str = topics.VEHICLE_STATE) -> None:
        self.topics = tuple(t for t, s in topics.DERIVED_FROM.items() if s == source)
        self._by_topic = {topic: TYPES[topic]() for topic in self.topics
                          if TYPES[topic] is not Float64MultiArray}
        for topic, msg in self._by_topic.items():
            msg.header.frame_id = FRAMES[topic]
        if topics.POWERTRAIN_STATUS in self.topics:
            self.status = labelled_array(LABELLED_FIELDS[topics.POWERTRAIN_STATUS])
            self._by_topic[topics.POWERTRAIN_STATUS] = self.status

    def fill(self, ns: int, values: Sequence[float]) -> None:
        """Set every message to the sample at ``ns`` whose fields are ``values`` (in the
        order of the source's :data:`SOURCE_FIELDS`)."""
        for topic, msg in self._by_topic.items():
            if isinstance(msg, Float64MultiArray):
                fill(msg, ns, NUMBERS[topic](values))
            else:
                set_time(msg.header.stamp, ns)
                _SETTERS[type(msg)](msg, NUMBERS[topic](values))

    def messages(self, ns: int, values: Sequence[float],
                 wanted: Iterable[str] | None = None) -> Iterator[tuple[str, object]]:
        """``(derived topic, message)`` for each of ``wanted`` (all), filled from the sample."""
        self.fill(ns, values)
        for topic in self.topics if wanted is None else wanted:
            yield topic, self._by_topic[topic]

    def of(self, topic: str) -> object:
        """The message of ``topic`` as last filled."""
        return self._by_topic[topic]


def _stamped_bytes(layout: StampedLayout, numbers: Callable, ns: int,
                   v: Sequence[float]) -> bytes:
    return layout.pack(ns, numbers(v))


def _labelled_bytes(out: LabelledOutput, numbers: Callable, ns: int,
                    v: Sequence[float]) -> bytes:
    return out.pack(ns, numbers(v))


class SerializedDerived:
    """The derived topics of a sample as CDR bytes: what ``serialize_message`` writes of
    :class:`DerivedMessages`' messages filled from it (padding aside, zeros here), built from
    :data:`NUMBERS` without message objects (:mod:`acc_common.cdr`, ~6x cheaper): what the
    simulator and acc_outer publish and the recorder rebuilds.  :attr:`inputs` reads a
    message of a source topic back to its numbers, judged as a node's input is
    (acc_common.wire); :attr:`sources` is each source's layout (:attr:`state`: the
    simulator's)."""

    def __init__(self) -> None:
        status = LabelledOutput(LABELLED_FIELDS[topics.POWERTRAIN_STATUS])
        self.inputs = {source: LabelledInput(fields) for source, fields in SOURCE_FIELDS.items()}
        self.sources = {source: read.layout for source, read in self.inputs.items()}
        self.state = self.sources[topics.VEHICLE_STATE]
        stamped = {topic: StampedLayout(FRAMES[topic], 7 if kind is PoseStamped else 6)
                   for topic, kind in TYPES.items() if kind is not Float64MultiArray}
        self._build: dict[str, Callable[[int, Sequence[float]], bytes]] = {
            topic: functools.partial(_stamped_bytes, layout, NUMBERS[topic])
            for topic, layout in stamped.items()}
        self._build[topics.POWERTRAIN_STATUS] = functools.partial(
            _labelled_bytes, status, NUMBERS[topics.POWERTRAIN_STATUS])
        #: the layout of each derived topic (its padding: ``.pads``)
        self.layouts: dict[str, StampedLayout | LabelledLayout] = {
            **stamped, topics.POWERTRAIN_STATUS: status.layout}

    def rebuild(self, source: str, data: bytes, ns: int,
                targets: Sequence[tuple[str, str]]) -> list[tuple[str, bytes]]:
        """The derived topics ``targets`` (``(name, graph topic)``) of one message ``data`` of
        graph topic ``source`` at ``ns``, as its node would publish them; MalformedMessage for
        bytes that are not the source's layout (read as its consumers read them)."""
        fields = self.inputs[source].decode(data)[1][1:]
        return [(name, self.of(graph, ns, fields)) for name, graph in targets]

    def of(self, topic: str, ns: int, values: Sequence[float]) -> bytes:
        """The derived ``topic`` of the sample at ``ns`` whose source's fields are ``values``
        (in the order of its :data:`SOURCE_FIELDS`)."""
        return self._build[topic](ns, values)
