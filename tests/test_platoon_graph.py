"""A platoon on the bus (section 3.2): one simulator publishing a lead and three followers
under car1..car3 with one /clock, and three namespaced stacks (acc_outer, adaptive_inner,
rls_monitor under __ns:=/car<i>), in lockstep across all of them; every car's series equal the
offline platoon's (the same cores, WorldSim in platoon mode)."""

import numpy as np
import pytest
from rclpy.node import Node
from geometry_msgs.msg import WrenchStamped

from acc_studies.closed_loop import simulate
from acc_bringup.platoon_graph import drive_platoon, main
from acc_common import topics
from reference_figures import clock_messages
from rostools import UNAUTHENTICATED, ros_context
from vehicle_sim.platoon import load_platoon

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CARS = 3
DURATION_S = 30.0
SAMPLES = int(round(DURATION_S / 0.01)) + 1  # control samples: t_0 .. t_N-1, N + 1 states
SAMPLES_DIP = int(round(26.0 / 0.01)) + 1


@pytest.fixture(scope='module')
def platoon_drive():
    """The reference scenario as a string of three; an outsider commands car2 under the name
    adaptive_inner, from the root namespace, all along."""
    def intruder(ctx):
        node = Node('adaptive_inner', context=ctx)
        forged = node.create_publisher(WrenchStamped, '/car2/powertrain/torque_cmd',
                                       topics.SAMPLE_QOS)

        def forge():
            msg = WrenchStamped()
            msg.wrench.torque.y = 2500.0
            forged.publish(msg)
        node.create_timer(0.01, forge)
        return [node]
    with ros_context('events') as (ctx, _):
        return drive_platoon(CARS, 'reference', DURATION_S, context=ctx,
                             extra_nodes=intruder, timeout_s=200.0)


@pytest.fixture(scope='module')
def offline_platoon():
    scenario = load_platoon('reference', CARS)
    scenario = type(scenario)(**{**scenario.__dict__, 'duration_s': DURATION_S})
    return simulate(scenario, platoon=True)


def test_one_simulator_drives_three_namespaced_stacks_in_lockstep(platoon_drive):
    assert (platoon_drive['code'], platoon_drive['error']) == (0, None)
    samples = SAMPLES
    stats = platoon_drive['stats']
    assert stats['samples_published'] == samples + 1
    assert stats['commands_applied'] == samples
    found = platoon_drive['topics']
    for i in range(1, CARS + 1):
        for topic in (topics.EGO_POSE, topics.LEAD_TWIST, topics.TORQUE_CMD, topics.RLS_ESTIMATE,
                      topics.OUTER_STATE):
            assert f'/car{i}{topic}' in found
    assert topics.EGO_POSE not in found and topics.TORQUE_CMD not in found
    assert platoon_drive['published'][topics.CLOCK] == clock_messages(samples + 1)


def test_the_intruder_is_not_car2_s_controller(platoon_drive):
    """/adaptive_inner is not /car2/adaptive_inner: its commands are never applied."""
    assert platoon_drive['stats']['foreign_commands'] > 100


def test_every_car_s_series_equal_the_offline_platoon(platoon_drive, offline_platoon):
    for i, series in enumerate(platoon_drive['series']):
        for name in ('gap', 'v_ego', 'v_lead', 'torque', 'theta', 'b_hat'):
            a, b = series[name], offline_platoon[name][:, i]
            assert a.shape == b.shape, (i, name)
            worst = np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0))
            assert worst <= 1e-9, (i, name, worst)
    # each car's lead is the car ahead
    first, second = platoon_drive['series'][:2]
    assert np.array_equal(second['v_lead'], first['v_ego'])



def test_the_platoon_command_line_prints_every_car_and_plots(tmp_path, capfd):
    # capfd, not capsys: rclpy's EventsExecutor enables faulthandler on the real stderr
    assert main(['--vehicles', '2', '--duration', '26', '--out', str(tmp_path)]) == 0
    out = capfd.readouterr().out
    assert 'every car in lockstep' in out and '\n  2  ' in out
    assert (tmp_path / 'platoon_space_time.png').stat().st_size > 10_000
    assert main(['--vehicles', '0']) == 2
    assert main(['--vehicles', '1', '--scenario', 'no_such_scenario']) == 2
    assert "no_such_scenario" in capfd.readouterr().err
    assert main(['--vehicles', '1', '--record']) == 2
    assert '--record needs --out' in capfd.readouterr().err
    assert main(['--analyze', str(tmp_path / 'nothing')]) == 2
    assert main(['--analyze', str(tmp_path / 'platoon_space_time.png')]) == 2
    capfd.readouterr()


def test_the_command_line_analyses_a_platoon_recording(recorded_platoon, tmp_path, capfd):
    assert main(['--analyze', recorded_platoon['recording'], '--out', str(tmp_path)]) == 0
    out = capfd.readouterr().out
    assert 'platoon of 2 in' in out and '\n  2  ' in out and 'measured / predicted' in out
    assert (tmp_path / 'platoon_space_time.png').is_file()
    assert (tmp_path / 'platoon_amplification.png').is_file()


@pytest.fixture(scope='module')
def recorded_platoon(tmp_path_factory):
    """A platoon of two recorded into one MCAP file."""
    bag = tmp_path_factory.mktemp('platoon') / 'bag'
    with ros_context('events') as (ctx, _):
        return drive_platoon(2, 'platoon_dip', 26.0, context=ctx, record=bag, timeout_s=200.0,
                             monitors=True)  # live series too, to compare with the file's


def test_a_recorded_platoon_holds_every_car_s_every_message(recorded_platoon):
    result = recorded_platoon
    assert (result['code'], result['error'], result['recorder_error']) == (0, None, None)
    recorded, published = result['recorded'], result['published']
    from acc_common.graph_topics import derived_source
    for topic, count in published.items():  # the simulator's: every car's, and /clock
        if (topic in recorded and topic != topics.DIAGNOSTICS  # (every node writes that)
                and derived_source(topic) is None):  # (rebuilt: one per state, below)
            assert recorded[topic] == count, topic
    states = SAMPLES_DIP + 1
    for car in ('/car1', '/car2'):
        for topic in (topics.VEHICLE_STATE, topics.EGO_POSE, topics.LEAD_TWIST,
                      topics.TORQUE_CMD, topics.OUTER_STATE, topics.INNER_STATE,
                      topics.RLS_ESTIMATE, topics.TRUTH):
            assert recorded[car + topic] == states, car + topic
    assert recorded[topics.CLOCK] == clock_messages(states)
    assert not any(t.startswith('/acc_graph/untrusted') for t in recorded)


def test_the_recording_gives_the_live_series_back(recorded_platoon):
    from acc_recordings.platoon_recording import series_of_recording, string_of
    from acc_studies.platoon import amplification
    back = series_of_recording(recorded_platoon['recording'])
    assert len(back) == 2
    for live, again in zip(recorded_platoon['series'], back):
        for name in ('gap', 'v_ego', 'v_lead', 'torque', 'theta', 'b_hat', 'gap_true'):
            assert np.array_equal(live[name], again[name], equal_nan=True), name
    a = amplification(string_of(recorded_platoon), reference_mps=20.0)
    b = amplification(string_of({'series': back}), reference_mps=20.0)
    assert np.array_equal(a.speed_l2, b.speed_l2)


def test_a_recorded_platoon_without_monitors_reads_its_series_from_the_file(tmp_path):
    with ros_context('events') as (ctx, _):
        result = drive_platoon(2, 'platoon_dip', 21.0, context=ctx, record=tmp_path / 'bag',
                               timeout_s=200.0)
    assert (result['code'], result['error'], result['recorder_error']) == (0, None, None)
    assert len(result['series']) == 2
    assert len(result['series'][1]['v_ego']) == int(round(21.0 / 0.01)) + 2
    assert np.array_equal(result['series'][1]['v_lead'], result['series'][0]['v_ego'])


def test_a_platoon_waits_for_every_car_and_names_the_one_that_is_silent():
    """Only car1's inner loop answers: the simulator does not step without car2's command, and
    after command_timeout_s it fails the drive naming car2."""
    from rclpy.parameter import Parameter
    from rostools import spin_until
    from vehicle_sim.node import VehicleSimNode
    with ros_context('events') as (ctx, executor):
        sim = VehicleSimNode(context=ctx, parameter_overrides=[
            UNAUTHENTICATED,  # the test's own car1 publishes unsigned
            Parameter('platoon_vehicles', value=2), Parameter('start_publishers', value=''),
            Parameter('start_settle_s', value=0.1), Parameter('command_timeout_s', value=1.0),
            Parameter('scenario', value='platoon_dip')])
        car1 = Node('adaptive_inner', namespace='/car1', context=ctx)
        command = car1.create_publisher(WrenchStamped, 'powertrain/torque_cmd',
                                        topics.SAMPLE_QOS)
        sent = []

        def answer():
            if sim.gate.awaiting_ns is not None and not sent:
                command.publish(WrenchStamped())  # stamped t_0 = 0
                sent.append(1)
        car1.create_timer(0.05, answer)
        for node in (sim, car1):
            executor.add_node(node)
        assert spin_until(executor, sim.done.done, 30.0)
        assert sent and sim.stats['commands_applied'] == 0
        assert sim.exit_code == 1
        assert sim.error.startswith('no torque command from car2 for t=0.000 s'), sim.error
        for node in (sim, car1):
            node.destroy_node()
