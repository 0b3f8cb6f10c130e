"""A vehicle's whole stack moves with ``--ros-args -r __ns:=/car1`` (section 3.2's platoon needs
several on one bus): every vehicle topic lands under the namespace, the shared ones (/clock,
/diagnostics) stay global, the drive is the same drive, and a node outside the namespace that
calls itself ``vehicle_sim`` is not trusted by the stack inside it."""

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64MultiArray
from rclpy.node import Node
from rclpy.parameter import Parameter

from acc_bringup.graph import NODES, start_condition
from acc_bringup.monitor import RunMonitor
from acc_common import topics
from reference_figures import SAMPLE_COUNT, clock_messages
from rostools import UNAUTHENTICATED, ros_context, spin_until
from vehicle_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = '/car1'
#: The vehicle topics of the lesson's graph and where they must be under NS.
MOVED = (topics.LEAD_POSE, topics.LEAD_TWIST, topics.EGO_POSE, topics.EGO_TWIST,
         topics.EGO_ACCEL, topics.POWERTRAIN_STATUS, topics.TRUTH, topics.VEHICLE_STATE,
         topics.ACCEL_REF,
         topics.OUTER_STATE, topics.TORQUE_CMD, topics.INNER_STATE, topics.RLS_ESTIMATE,
         topics.WRITERS_MATCHED)


def test_local_names():
    assert topics.local(topics.EGO_POSE) == 'ego/pose'
    assert topics.local(topics.CLOCK) == '/clock'
    assert topics.local(topics.DIAGNOSTICS) == '/diagnostics'
    assert topics.local('/recorder/progress') == '/recorder/progress'  # not a vehicle's
    assert topics.namespace_of('/car1/vehicle_sim') == '/car1'
    assert topics.namespace_of('/vehicle_sim') == '/'


@pytest.fixture(scope='module')
def namespaced_drive():
    """The reference drive with every node (and the test's monitor) under NS, as ``ros2 run
    ... --ros-args -r __ns:=/car1`` starts them; an impostor named vehicle_sim in the root
    namespace publishes a wrong ego speed on /car1/vehicle_sim/state all along.  The graph runs
    unauthenticated, so that the writer's name (the second line behind the MAC) is what is
    judged."""
    ns_args = ['--ros-args', '-r', f'__ns:={NS}']
    with ros_context('events') as (ctx, executor):
        wiring = start_condition(extra_subscriptions=RunMonitor.WATCHED_TOPICS)
        monitor = RunMonitor(context=ctx, cli_args=ns_args)
        nodes = []
        for spec in NODES:
            overrides = [UNAUTHENTICATED] + ([Parameter(k, value=v) for k, v in wiring.items()]
                                             if spec.name == 'vehicle_sim' else [])
            nodes.append(spec.cls(context=ctx, cli_args=ns_args,
                                  parameter_overrides=overrides))
        impostor = Node('vehicle_sim', context=ctx)  # namespace '/'
        diagnostics = []
        impostor.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                     lambda msg: diagnostics.extend(msg.status),
                                     topics.DIAGNOSTICS_QOS)
        wrong = impostor.create_publisher(Float64MultiArray, f'{NS}{topics.VEHICLE_STATE}',
                                          topics.SAMPLE_QOS)
        sent = []
        from acc_common.conversions import fill, labelled_array
        from acc_common.derived import STATE_FIELDS
        lies = labelled_array(STATE_FIELDS)

        def lie():
            ns = 1_000_000_000 + len(sent) * 10_000_000
            wrong.publish(fill(lies, ns, {**dict.fromkeys(STATE_FIELDS, 0.0),
                                          'lead_x_m': 100.0, 'ego_v_mps': 55.0, 'gear': 1.0}))
            sent.append(1)
        impostor.create_timer(0.01, lie)
        for node in (monitor, *nodes, impostor):
            executor.add_node(node)
        sim = nodes[0]
        n = load_scenario('reference').sample_count + 1
        assert spin_until(executor, lambda: sim.done.done() and monitor.has_all(n), 150.0)
        names = {name for name, _ in monitor.get_topic_names_and_types()}
        status_names = {s.name for s in diagnostics}
        outer = next(node for node in nodes if node.get_name() == 'acc_outer')
        result = {'code': sim.exit_code, 'error': sim.error, 'stats': dict(sim.stats),
                  'series': monitor.series(), 'topics': names, 'sent': len(sent),
                  'rejected': dict(outer.writer_check.rejected), 'status': status_names,
                  'fqn': sorted(node.get_fully_qualified_name() for node in nodes),
                  'published': {node.get_name(): dict(node.published) for node in nodes}}
        for node in (monitor, *nodes, impostor):
            node.destroy_node()
    return result


def test_every_vehicle_topic_moves_and_the_shared_ones_stay(namespaced_drive):
    found = namespaced_drive['topics']
    assert namespaced_drive['fqn'] == sorted(f'{NS}/{spec.name}' for spec in NODES)
    for topic in MOVED:
        assert NS + topic in found, topic
        assert topic not in found, f'{topic} still published or subscribed outside {NS}'
    assert {topics.CLOCK, topics.DIAGNOSTICS} <= found
    assert not any(t.startswith(f'{NS}/clock') or t.startswith(f'{NS}/diagnostics')
                   for t in found)
    # on the shared /diagnostics, each node says which vehicle's it is
    assert {f'car1/{spec.name}' for spec in NODES} <= namespaced_drive['status']
    published = namespaced_drive['published']
    assert published['vehicle_sim'][f'{NS}{topics.VEHICLE_STATE}'] == SAMPLE_COUNT + 1
    # the standard topics only while someone listens: nobody here
    assert published['vehicle_sim'].get(f'{NS}/ego/pose', 0) == 0
    assert published['vehicle_sim'][topics.CLOCK] == clock_messages(SAMPLE_COUNT + 1)


def test_the_namespaced_drive_is_the_reference_drive(namespaced_drive, reference_offline):
    assert (namespaced_drive['code'], namespaced_drive['error']) == (0, None)
    assert namespaced_drive['stats']['commands_applied'] == SAMPLE_COUNT
    series = namespaced_drive['series']
    for name in ('gap', 'v_ego', 'v_c', 'torque', 'theta'):  # as test_graph_in_process
        a, b = series[name], reference_offline[name]
        assert a.shape == b.shape, name
        assert np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)) <= 1e-9, name


def test_a_namesake_outside_the_namespace_is_not_trusted(namespaced_drive):
    """The impostor's node is called vehicle_sim, but it is /vehicle_sim, not /car1/vehicle_sim:
    acc_outer drops what it sends (and the drive above is unchanged by it)."""
    assert namespaced_drive['sent'] > 100
    dropped = namespaced_drive['rejected'].get((topics.VEHICLE_STATE, '/vehicle_sim'), 0)
    assert dropped > 100, namespaced_drive['rejected']
