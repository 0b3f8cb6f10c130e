"""Parameters locked while a drive runs: an outside SetParameters call is refused, named in
the summary and the drive's figures are the unattacked drive's; ``--tunable`` lets a node take
changes, each one logged and named, and such a drive is never a plain ok either.

The attack is issue 23's: at 3 s of sim time an outside process sets the supervisor's
``torque_min_nm`` and ``decel_max_mps2``, the inner loop's ``torque_min_nm`` and the outer
loop's ``accel_min_mps2`` to 0 (each within its range), which left the truck without brakes
and collided at 22 m/s while every call was accepted and nothing counted.
"""

import json
import subprocess
import sys

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from acc_studies.closed_loop import simulate
from acc_studies.metrics import safety_metrics
from acc_common import topics
from acc_common.conversions import array_stamp_ns
from rostools import UNAUTHENTICATED, Outsider
from test_scenarios import CONFIGS
from vehicle_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros]

ATTACK = {'safety_supervisor': {'torque_min_nm': 0.0, 'decel_max_mps2': 0.0},
          'adaptive_inner': {'torque_min_nm': 0.0},
          'acc_outer': {'accel_min_mps2': 0.0}}


def _node(context, tunable=False):
    from acc_outer.node import AccOuterNode
    return AccOuterNode(context=context, parameter_overrides=[UNAUTHENTICATED] + (
        [Parameter('tunable', value=True)] if tunable else []))


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()


def test_a_built_node_refuses_parameter_changes_and_still_answers_questions(context):
    node = _node(context)
    try:
        before = node.get_parameter('time_headway_s').value
        # before the lock (building, a test poking a node) changes are taken as ever
        assert node.set_parameters([Parameter('kp_gap', value=0.3)])[0].successful
        node.lock_parameters()
        result = node.set_parameters([Parameter('time_headway_s', value=0.1)])[0]
        assert not result.successful and 'locked while the drive runs' in result.reason
        assert node.get_parameter('time_headway_s').value == before  # unchanged
        assert not node.set_parameters([Parameter('use_sim_time', value=True)])[0].successful
        # get, list and describe keep working
        assert node.describe_parameter('time_headway_s').description
        assert 'time_headway_s' in node._parameters
        refused = [c['name'] for c in node.parameters_refused]
        assert refused == ['time_headway_s', 'use_sim_time']
        assert node.report_extra()['parameters']['refused'][0]['value'] == 0.1
    finally:
        node.destroy_node()


def test_a_tunable_node_takes_changes_and_names_each(context):
    node = _node(context, tunable=True)
    try:
        node.lock_parameters()
        assert node.set_parameters([Parameter('time_headway_s', value=1.8)])[0].successful
        assert node.get_parameter('time_headway_s').value == 1.8
        # still within the ranges: a tunable node refuses what it would refuse at start-up
        assert not node.set_parameters([Parameter('time_headway_s', value=-1.0)])[0].successful
        assert [(c['name'], c['value']) for c in node.parameters_tuned] == [
            ('time_headway_s', 1.8)]
        assert node.report_extra()['parameters']['refused'] == []
    finally:
        node.destroy_node()


class ParameterAttacker(Outsider):
    """An outside node that, once the drive passes ``at_s``, calls the SetParameters service
    of each node in :data:`ATTACK` (on its own thread)."""

    def __init__(self, at_s: float = 3.0) -> None:
        from rcl_interfaces.srv import SetParameters
        super().__init__('tuner')
        self.clients = {name: self.node.create_client(SetParameters, f'/{name}/set_parameters')
                        for name in ATTACK}
        self.at_ns = int(at_s * 1e9)
        self.fired = False
        self.results: dict[str, list] = {}
        self.node.create_subscription(Float64MultiArray, topics.TRUTH, self._on_sample,
                                      topics.SAMPLE_QOS)
        self.start()

    def _on_sample(self, msg: Float64MultiArray) -> None:
        if self.fired or array_stamp_ns(msg) < self.at_ns:
            return
        from rcl_interfaces.srv import SetParameters
        self.fired = True
        for name, values in ATTACK.items():
            request = SetParameters.Request(parameters=[
                Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
            future = self.clients[name].call_async(request)
            future.add_done_callback(
                lambda f, name=name: self.results.__setitem__(name, f.result().results))


def _drive(tmp_path, name, *extra, mode=('--in-process',)):
    out = tmp_path / name
    settle = tmp_path / 'settle.yaml'  # the outsider's discovery is done by t_0
    settle.write_text('vehicle_sim:\n  ros__parameters:\n    start_settle_s: 2.0\n')
    proc = subprocess.run(
        [sys.executable, '-m', 'acc_bringup.run', '--scenario', 'lead_brake_stop',
         '--supervisor', '--params', 'supervised', '--params', str(settle), '--out', str(out),
         '--quiet', '--no-record', *mode, *extra],
        capture_output=True, text=True, timeout=300)
    return proc, json.loads((out / 'metrics.json').read_text())


@pytest.mark.slow
@pytest.mark.parametrize('mode', [('--in-process',), ()],
                         ids=['one process', 'a process per node'])
def test_an_outside_parameter_attack_is_refused_named_and_changes_nothing(tmp_path, mode):
    attacker = ParameterAttacker()
    try:
        proc, metrics = _drive(tmp_path, 'attacked', mode=mode)
    finally:
        attacker.close()
    assert attacker.fired and set(attacker.results) == set(ATTACK), attacker.results
    assert all(not r.successful and 'locked' in r.reason
               for results in attacker.results.values() for r in results)
    # the verdict names what was tried; the car did not notice
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert metrics['ok'] is False
    attack = [e for e in metrics['errors'] if e.startswith('ATTACK: parameter changes')]
    assert attack and 'safety_supervisor torque_min_nm=0.0' in attack[0], metrics['errors']
    assert 'ATTACK: parameter changes' in proc.stdout
    changes = metrics['parameter_changes']
    assert {n: sorted(c['name'] for c in v['refused']) for n, v in changes.items()} == {
        n: sorted(values) for n, values in ATTACK.items()}
    # stamped with the node's (sim) time: after the attack began, within the drive
    assert all(3.0 <= c['t_s'] <= 30.0 for v in changes.values() for c in v['refused'])
    assert metrics['collision'] is None
    offline = safety_metrics(simulate(load_scenario('lead_brake_stop'), CONFIGS))
    for key in ('min_gap_m', 'min_ttc_s', 'override_s', 'peak_jerk_mps3'):
        assert metrics['safety'][key] == pytest.approx(offline[key], rel=1e-9, abs=1e-9), key


@pytest.mark.slow
def test_a_tuned_drive_takes_the_change_and_is_never_a_plain_ok(tmp_path):
    attacker = ParameterAttacker()
    try:
        proc, metrics = _drive(tmp_path, 'tuned', '--tunable', 'acc_outer')
    finally:
        attacker.close()
    assert attacker.results['acc_outer'][0].successful
    assert not any(r.successful for name in ('safety_supervisor', 'adaptive_inner')
                   for r in attacker.results[name])
    assert proc.returncode == 1 and metrics['ok'] is False
    tuned = [e for e in metrics['errors'] if e.startswith('TUNED while driving')]
    assert tuned and 'acc_outer accel_min_mps2=0.0 at t = ' in tuned[0], metrics['errors']
    assert metrics['parameter_changes']['acc_outer']['tuned'][0]['value'] == 0.0


def test_tunable_names_a_node_of_the_graph():
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--tunable', 'acc_outr',
                           '--no-record', '--duration', '1'], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and 'no node' in proc.stderr and 'Traceback' not in proc.stderr
