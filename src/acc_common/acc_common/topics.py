"""Topic names of the graph and QoS profiles.

The names below are those of a vehicle stack in the default namespace; the nodes key their
inputs and outputs by them.  At the ROS boundary every vehicle topic goes through
:func:`local`, which makes it relative, so ``--ros-args -r __ns:=/car1`` moves a vehicle's
whole stack (``/car1/ego/pose``, ``/car1/adaptive_inner/state``, ...) while the topics all
vehicles share (``/clock``, ``/diagnostics``) stay where they are.  Single topics are remapped
as usual (``-r /ego/pose:=/other``, the rule matching the resolved name).
"""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

CLOCK = '/clock'
LEAD_POSE = '/lead/pose'
LEAD_TWIST = '/lead/twist'
EGO_POSE = '/ego/pose'
EGO_TWIST = '/ego/twist'
EGO_ACCEL = '/ego/accel'
POWERTRAIN_STATUS = '/powertrain/status'
TRUTH = '/vehicle_sim/truth'
#: The control path's one message per vehicle and sample: what the sensors report (lead and
#: ego position and speed, ego acceleration, pitch, gear, applied torque), a labelled array.
VEHICLE_STATE = '/vehicle_sim/state'
ACCEL_REF = '/acc/accel_ref'
OUTER_STATE = '/acc_outer/state'
TORQUE_CMD = '/powertrain/torque_cmd'
TORQUE_REQUEST = '/powertrain/torque_request'
SUPERVISOR_STATE = '/safety_supervisor/state'
INNER_STATE = '/adaptive_inner/state'
RLS_ESTIMATE = '/rls/estimate'
DIAGNOSTICS = '/diagnostics'
#: Each node's writers and how many readers DDS has matched to each (see
#: acc_common.counting.CountedNode); the simulator's start condition reads it.
WRITERS_MATCHED = '/acc_graph/writers_matched'
#: How far the out-of-loop consumers of acc-run have got (acc_common.node_tools.ProgressReporter):
#: the recorder's and the live monitor's.  With /rls/estimate, what keeps the lockstep simulator
#: in step (its ``sync_topics``).
#: Each node's parameters as it runs with them, announced by the node itself (signed, one per
#: node, kept for late joiners): what the recorder stores (acc_common.counting.CountedNode).
PARAMETERS = '/acc_graph/parameters'
RECORDER_PROGRESS = '/recorder/progress'
MONITOR_PROGRESS = '/run_monitor/progress'

#: The standard topics of the sensors, derived from VEHICLE_STATE, never read by the graph's
#: nodes: the simulator publishes each while it has a subscriber (``ros2 topic echo``, rviz),
#: and the recorder rebuilds them from the state, so a recording shows them at every sample
#: (acc_common.derived has the one conversion).
DERIVED = (LEAD_POSE, LEAD_TWIST, EGO_POSE, EGO_TWIST, EGO_ACCEL, POWERTRAIN_STATUS)
#: acc_outer's standard topic, derived in the same way from its one message per sample,
#: OUTER_STATE (``a_ref_mps2``), which is what adaptive_inner reads.
OUTER_DERIVED = (ACCEL_REF,)
#: Every derived topic and the topic it is derived from (both under the same namespace).
DERIVED_FROM = {**dict.fromkeys(DERIVED, VEHICLE_STATE), **dict.fromkeys(OUTER_DERIVED,
                                                                        OUTER_STATE)}

#: Topics every vehicle of a graph shares: absolute under any namespace.
SHARED = frozenset({CLOCK, DIAGNOSTICS})
#: A vehicle's own topics: relative names at the ROS boundary (:func:`local`).
VEHICLE = frozenset({LEAD_POSE, LEAD_TWIST, EGO_POSE, EGO_TWIST, EGO_ACCEL, POWERTRAIN_STATUS,
                     TRUTH, VEHICLE_STATE, ACCEL_REF, OUTER_STATE, TORQUE_CMD, TORQUE_REQUEST,
                     SUPERVISOR_STATE, INNER_STATE, RLS_ESTIMATE, WRITERS_MATCHED})


def local(topic: str) -> str:
    """The name a node gives ROS for ``topic``: a vehicle topic relative (resolved in the
    node's namespace, so the default namespace gives the absolute name above), anything else
    (shared topics, names of other graphs) as it is."""
    return topic[1:] if topic in VEHICLE else topic


def namespace_of(fully_qualified: str) -> str:
    """``'/car1'`` of ``'/car1/vehicle_sim'``, ``'/'`` of ``'/vehicle_sim'``."""
    head = fully_qualified.rsplit('/', 1)[0]
    return head or '/'


#: Per-sample data: reliable, and deep enough that a consumer lagging the lockstep by the sim's
#: sync window (vehicle_sim's ``sync_window_samples``, 100, plus the 50 samples between two
#: progress reports) never loses a sample, even with 30 messages a sample on one topic.  A
#: reader's history is shared by every writer of its topic: an outside writer sending 7 forged
#: states a sample pushed genuine ones out of the lagging RLS's and recorder's histories at depth
#: 1000 (CI).  Memory is taken only by messages waiting (measured: no change at creation).
SAMPLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

#: /clock: reliable (serves best-effort subscribers too) and as deep as the sample topics, so
#: a recorder lagging by the sync window loses no clock message either.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                       reliability=ReliabilityPolicy.RELIABLE)

#: /diagnostics, the ROS convention (timed, a monitor may join late).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE)

#: /acc_graph/writers_matched: a node's latest report is kept for late joiners (transient
#: local, one per writer); readers keep one per node of the graph.
MATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /acc_graph/parameters: each node's latest announcement kept for late joiners.
PARAMETERS_QOS = MATCHED_QOS
PARAMETERS_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
MATCHED_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
