"""Topic names of the graph (absolute; remap with ``--ros-args -r old:=new``) and QoS profiles."""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

CLOCK = '/clock'
LEAD_POSE = '/lead/pose'
LEAD_TWIST = '/lead/twist'
EGO_POSE = '/ego/pose'
EGO_TWIST = '/ego/twist'
EGO_ACCEL = '/ego/accel'
POWERTRAIN_STATUS = '/powertrain/status'
TRUTH = '/vehicle_sim/truth'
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

#: Per-sample data: reliable, and deep enough that a consumer lagging the lockstep by the sim's
#: sync window (see vehicle_sim's ``sync_window_samples``) never loses a sample.
SAMPLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

#: /clock: reliable (serves best-effort subscribers too) and as deep as the sample topics, so
#: a recorder lagging by the sync window loses no clock message either.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)

#: /diagnostics, the ROS convention (timed, a monitor may join late).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE)

#: /acc_graph/writers_matched: a node's latest report is kept for late joiners (transient
#: local, one per writer); readers keep one per node of the graph.
MATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
MATCHED_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
