"""The start handshake: every node says how many readers DDS matched to each of its writers,
and the simulator does not start before each writer has all its readers."""

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from acc_common import topics
from acc_common.counting import CountedNode, matched_report
from rostools import UNAUTHENTICATED, ros_context, spin_until
from vehicle_sim.node import VehicleSimNode

pytestmark = [pytest.mark.ros]

PROBE = '/handshake_probe'


class Talker(CountedNode):
    """A node of the graph's kind with one writer; like the simulator here, unauthenticated
    (the start condition's name rules are what these tests judge)."""

    def __init__(self, **kwargs):
        super().__init__('talker', parameter_overrides=[UNAUTHENTICATED], **kwargs)
        self.pub = self.counted_publisher(Float64MultiArray, PROBE, topics.SAMPLE_QOS)


def listen(ctx, reports):
    from rclpy.node import Node
    node = Node('handshake_listener', context=ctx)
    node.create_subscription(DiagnosticStatus, topics.WRITERS_MATCHED,
                             lambda msg: reports.append(matched_report(msg)),
                             topics.MATCHED_READER_QOS)
    return node


def test_a_node_reports_its_writers_matched_readers_as_they_change():
    reports = []
    with ros_context() as (ctx, executor):
        talker = Talker(context=ctx)
        listener = listen(ctx, reports)
        for node in (talker, listener):
            executor.add_node(node)
        assert spin_until(executor, lambda: ('talker', {PROBE: 0}) in reports, 10.0), reports
        reader = listener.create_subscription(Float64MultiArray, PROBE, lambda m: None,
                                              topics.SAMPLE_QOS)
        assert spin_until(executor, lambda: reports[-1] == ('talker', {PROBE: 1}), 10.0), reports
        listener.destroy_subscription(reader)
        assert spin_until(executor, lambda: reports[-1] == ('talker', {PROBE: 0}), 10.0), reports
        # a message published, then waited for: the reader has acknowledged it
        got = []
        listener.create_subscription(Float64MultiArray, PROBE, got.append, topics.SAMPLE_QOS)
        assert spin_until(executor, lambda: talker.writers_matched() == {PROBE: 1}, 10.0)
        talker.pub.publish(Float64MultiArray(data=[1.0]))
        assert talker.flush_writers(5.0) == []
        assert talker.pub.wait_for_all_acked(0.0)  # nothing left in flight
        assert spin_until(executor, lambda: len(got) == 1, 5.0)
        for node in (talker, listener):
            node.destroy_node()


def sim_with(ctx, **params):
    overrides = [UNAUTHENTICATED] + [Parameter(k, value=v) for k, v in {
        'start_timeout_s': 1.0, 'start_publishers': '', **params}.items()]
    return VehicleSimNode(context=ctx, parameter_overrides=overrides)


def test_the_sim_does_not_start_without_a_report_of_a_named_node():
    with ros_context() as (ctx, executor):
        sim = sim_with(ctx, start_matched_nodes='ghost')
        executor.add_node(sim)
        assert spin_until(executor, sim.done.done, 10.0)
        assert sim.exit_code != 0
        assert 'no report from ghost on /acc_graph/writers_matched' in sim.error
        assert sim.stats['samples_published'] == 0
        sim.destroy_node()


def test_the_sim_does_not_start_while_a_writer_misses_a_reader():
    """The talker's writer has no reader while the start condition wants one: no t_0, and
    the reason names the writer."""
    with ros_context() as (ctx, executor):
        talker = Talker(context=ctx)
        sim = sim_with(ctx, start_matched_nodes='talker', start_subscribers=f'{PROBE}=1')
        for node in (talker, sim):
            executor.add_node(node)
        assert spin_until(executor, sim.done.done, 10.0)
        assert "talker's writer on /handshake_probe has 0/1 readers matched" in sim.error
        assert sim.stats['samples_published'] == 0
        for node in (talker, sim):
            node.destroy_node()


def test_the_sim_starts_once_every_writer_has_its_readers():
    with ros_context() as (ctx, executor):
        talker = Talker(context=ctx)
        sim = sim_with(ctx, start_matched_nodes='talker', start_subscribers=f'{PROBE}=1',
                       start_timeout_s=10.0, command_timeout_s=0.2, start_settle_s=0.0)
        sim.create_subscription(Float64MultiArray, PROBE, lambda m: None, topics.SAMPLE_QOS)
        for node in (talker, sim):
            executor.add_node(node)
        assert spin_until(executor, sim.done.done, 20.0)
        # it started (t_0 went out), then waited in vain for a controller's command
        assert sim.stats['samples_published'] >= 1
        assert 'graph not connected' not in (sim.error or '')
        for node in (talker, sim):
            node.destroy_node()


def test_a_report_from_another_node_does_not_start_the_drive():
    """Once, any writer on /acc_graph/writers_matched could report the talker's writer matched
    for it: the simulator took the report (913041c: the start condition no longer named the
    talker's writer, which had no reader), so a forgery could start a drive before DDS had
    matched a writer.  A report counts only from the node it is about: the forgery is counted
    (and fails the drive, foreign_writer), and the start condition still names the writer."""
    from diagnostic_msgs.msg import KeyValue
    from rclpy.node import Node
    with ros_context() as (ctx, executor):
        talker = Talker(context=ctx)
        sim = sim_with(ctx, start_matched_nodes='talker', start_subscribers=f'{PROBE}=1',
                       start_timeout_s=3.0)
        intruder = Node('intruder', context=ctx)
        forged = intruder.create_publisher(DiagnosticStatus, topics.WRITERS_MATCHED,
                                           topics.MATCHED_QOS)
        report = DiagnosticStatus(name='talker', values=[KeyValue(key=PROBE, value='1')])
        intruder.create_timer(0.1, lambda: forged.publish(report))
        for node in (talker, sim, intruder):
            executor.add_node(node)
        assert spin_until(executor, sim.done.done, 15.0)
        assert sim.stats['samples_published'] == 0, 'the forged report started the drive'
        assert "talker's writer on /handshake_probe has 0/1 readers matched" in sim.error
        assert sim.stats['foreign_reports'] > 0
        assert sim.report_extra()['faults']['foreign_writer'] == sim.stats['foreign_reports']
        for node in (talker, sim, intruder):
            node.destroy_node()
