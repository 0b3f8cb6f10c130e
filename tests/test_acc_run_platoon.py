"""``acc-run --platoon N``: a process per node (or one process), every car recorded into one
MCAP file, the summary and metrics.json per car; the recording equals the offline platoon."""

import json
import subprocess
import sys

import numpy as np
import pytest

from acc_studies.closed_loop import simulate
from acc_recordings.platoon_recording import series_of_recording
from vehicle_sim.platoon import load_platoon

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DURATION_S = 26.0


def acc_run(*args, timeout=300):
    return subprocess.run([sys.executable, '-m', 'acc_bringup.run', *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def offline():
    scenario = load_platoon('platoon_dip', 2)
    scenario = type(scenario)(**{**scenario.__dict__, 'duration_s': DURATION_S})
    return simulate(scenario, platoon=True)


@pytest.mark.parametrize('where', [[], ['--in-process']], ids=['processes', 'in-process'])
def test_a_recorded_platoon_of_two_is_the_offline_platoon(tmp_path, offline, where):
    out = tmp_path / 'platoon'
    proc = acc_run('--platoon', '2', '--scenario', 'platoon_dip', '--duration', str(DURATION_S),
                   '--out', str(out), *where)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['result'] == 'ok' and metrics['errors'] == [] and metrics['lost'] == {}
    assert [car['car'] for car in metrics['cars']] == ['car1', 'car2']
    assert metrics['recorded']['/car2/ego/pose'] == int(round(DURATION_S / 0.01)) + 2
    assert 'result                  ok' in proc.stdout
    cores = metrics['machine']  # what the machine's cores did: the platoon's own, others'
    assert cores['drive_cpu_s'] > 0 and 0 < cores['drive_share'] <= 1.1, cores
    assert '  machine                 ' in proc.stdout
    series = series_of_recording(out)
    for i, car in enumerate(series):
        for name in ('gap', 'v_ego', 'torque', 'theta', 'b_hat'):
            a, b = car[name], offline[name][:, i]
            assert a.shape == b.shape, (i, name)
            assert np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)) <= 1e-9, (i, name)
    assert metrics['cars'][1]['min_gap_m'] == pytest.approx(float(np.nanmin(series[1]['gap'])))
    for car in metrics['cars']:  # beside the section 3.2 model's answer to the same lead
        assert 0.0 < car['predicted_speed_error_l2_ratio'] <= 1.0
    for name in ('platoon_space_time.png', 'platoon_amplification.png'):
        assert (out / name).stat().st_size > 10_000, name
    # acc-analyze knows a platoon's recording: each car, the string, measured and predicted
    analysed = subprocess.run([sys.executable, '-m', 'acc_recordings.analyze', str(out)],
                              capture_output=True, text=True, timeout=120)
    assert analysed.returncode == 0, analysed.stdout + analysed.stderr
    assert 'platoon of 2 in' in analysed.stdout and 'measured / predicted' in analysed.stdout
    assert (out / 'analysis' / 'platoon_amplification.png').is_file()


def test_a_platoon_that_collides_is_never_ok(tmp_path):
    """Without the supervisor the string behind a lead braking to a stop collides: exit code 3
    and COLLISION, naming the car."""
    out = tmp_path / 'crash'
    proc = acc_run('--platoon', '2', '--scenario', 'lead_brake_stop', '--in-process',
                   '--out', str(out))
    assert proc.returncode == 3, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['result'] == 'COLLISION'
    assert metrics['collision']['vehicle'] in ('car1', 'car2')
    assert 'result                  COLLISION' in proc.stdout


@pytest.mark.parametrize('extra, message', [
    (['--params', 'no_such_params'], 'no_such_params'),
    (['--mode', 'realtime'], '--platoon runs in lockstep only'),
    (['--live'], '--live serves one vehicle'),
    (['--scenario', 'cut_in'], 'lead change'),
    (['--scenario', 'controller_stops'], 'scenario faults'),
])
def test_what_a_platoon_cannot_do_yet_is_refused_in_one_line(tmp_path, extra, message):
    proc = acc_run('--platoon', '2', '--out', str(tmp_path / 'x'), *extra, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr and 'Traceback' not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_platoon_without_a_scenario_drives_a_strings_test_drive(tmp_path):
    """``acc-run --platoon 3`` alone once drove the reference scenario, whose lead drives off
    from rest behind no one, and printed an L2 ratio of 1107 to the car ahead, ``ok``."""
    out = tmp_path / 'plain'
    proc = acc_run('--platoon', '2', '--in-process', '--duration', '30', '--out', str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['scenario'] == 'platoon_dip' and metrics['result'] == 'ok'
    ratios = [car['speed_error_l2_ratio'] for car in metrics['cars']]
    assert all(0.0 < r < 1.5 for r in ratios), ratios


def test_a_scenario_with_a_platoon_section_is_driven_as_that_platoon(tmp_path):
    """platoon_mixed: four different followers (gain, rolling resistance, gap); acc-run needs
    no --platoon for it, and every car is recorded and summarised."""
    out = tmp_path / 'mixed'
    proc = acc_run('--scenario', 'platoon_mixed', '--in-process', '--duration', '21',
                   '--out', str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['vehicles'] == 4 and len(metrics['cars']) == 4
    assert metrics['result'] == 'ok' and metrics['lost'] == {}
    series = series_of_recording(out)
    # the starting gaps of the section (car1's lead is one step ahead of its observation at
    # t_0, the lesson's order: 0.2 m at 20 m/s)
    assert [round(float(s['gap'][0]), 6) for s in series] == [36.2, 30.0, 40.0, 36.0]


def test_a_supervised_platoon_stops_behind_a_lead_braking_to_a_standstill(tmp_path):
    """The section 6 drive no unsupervised string survives (above), with the safety supervisor
    on each car's command path, a process per node: no contact, and each car's smallest gap is
    the offline supervised platoon's."""
    from test_scenarios import CONFIGS
    out = tmp_path / 'supervised'
    proc = acc_run('--platoon', '2', '--supervisor', '--params', 'supervised',
                   '--scenario', 'lead_brake_stop', '--out', str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['result'] == 'ok' and metrics['lost'] == {} and metrics['collision'] is None
    offline = simulate(load_platoon('lead_brake_stop', 2), CONFIGS, platoon=True)
    for i, car in enumerate(metrics['cars']):
        assert car['min_gap_m'] == pytest.approx(float(np.nanmin(offline['gap'][:, i])),
                                                 rel=1e-6)
    assert '/car2/safety_supervisor/state' in metrics['recorded']


def test_a_car_whose_node_refuses_its_parameters_fails_the_platoon_in_plain_words(tmp_path):
    """Every car's acc_outer refuses a negative headway and exits 2: the drive is FAILED (exit
    1) naming the node, never ok, and no traceback."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('acc_outer:\n  ros__parameters:\n    time_headway_s: -1.0\n')
    out = tmp_path / 'bad'
    proc = acc_run('--platoon', '2', '--params', str(bad), '--scenario', 'platoon_dip',
                   '--duration', '5', '--startup-timeout', '10', '--out', str(out))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['result'] == 'FAILED'
    assert any('acc_outer' in e for e in metrics['errors']), metrics['errors']


@pytest.mark.parametrize('where', [[], ['--in-process']], ids=['processes', 'in-process'])
def test_an_attacked_platoon_is_never_ok_and_names_what_was_tried(tmp_path, where):
    """The platoon's verdict once read only collisions and dead nodes: a string whose car2
    got forged commands all along and whose car1 ACC got an outside parameter change said
    ``ok``.  Now each node's counted alarms and refused changes are the single drive's
    verdict lines (ATTACK), and the string drives as if unattacked."""
    from geometry_msgs.msg import WrenchStamped
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    from acc_common import topics
    from rostools import Outsider
    outsider = Outsider('adaptive_inner')
    forged = outsider.node.create_publisher(WrenchStamped, '/car2/powertrain/torque_cmd',
                                            topics.SAMPLE_QOS)
    outsider.node.create_timer(0.01, lambda: forged.publish(
        WrenchStamped(wrench=WrenchStamped().wrench.__class__())))
    tuner = outsider.node.create_client(SetParameters, '/car1/acc_outer/set_parameters')
    asked: list = []

    def tune() -> None:
        if not asked and tuner.service_is_ready():
            asked.append(tuner.call_async(SetParameters.Request(parameters=[
                Parameter('time_headway_s', value=0.2).to_parameter_msg()])))
    outsider.node.create_timer(0.1, tune)
    outsider.start()
    out = tmp_path / 'attacked'
    try:
        proc = acc_run('--platoon', '2', '--scenario', 'platoon_dip', '--duration',
                       str(DURATION_S), '--out', str(out), *where)
    finally:
        outsider.close()
    assert proc.returncode == 1, proc.stdout + proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['result'] == 'FAILED' and metrics['collision'] is None
    errors = ' | '.join(metrics['errors'])
    assert 'ATTACK or broken graph' in errors and 'vehicle_sim' in errors, errors
    assert asked, 'the tuner never found /car1/acc_outer'
    assert 'ATTACK: parameter changes' in errors and 'time_headway_s=0.2' in errors, errors
    assert 'result                  FAILED' in proc.stdout
    assert metrics['lost'] == {}


def test_a_platoon_recording_knows_how_it_was_made(tmp_path):
    """A platoon's recording once lacked the acc_stack/parameters and acc_stack/scenario
    metadata every acc-run recording has: each car's nodes' parameters, as each announced
    them, and the scenario with the number of vehicles; acc-whatif refuses it in one line."""
    from acc_recordings.recording import recorded_parameters, recorded_scenario
    out = tmp_path / 'made'
    proc = acc_run('--platoon', '2', '--scenario', 'platoon_dip', '--in-process', '--duration',
                   '3', '--out', str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    params = recorded_parameters(out)
    assert set(params) == {'vehicle_sim', 'car1/acc_outer', 'car1/adaptive_inner',
                           'car1/rls_monitor', 'car2/acc_outer', 'car2/adaptive_inner',
                           'car2/rls_monitor'}, set(params)
    assert params['car2/acc_outer']['time_headway_s'] > 0
    scenario = recorded_scenario(out)
    assert scenario is not None and scenario['name'].startswith('platoon_dip')
    assert scenario['vehicles'] == '2' and float(scenario['duration_s']) == 3.0
    assert 'platoon' in scenario['yaml']
    whatif = subprocess.run([sys.executable, '-m', 'acc_bringup.whatif', str(out), '--node',
                             'acc_outer', '-p', 'time_headway_s:=2.0', '--out',
                             str(tmp_path / 'w')], capture_output=True, text=True, timeout=120)
    assert whatif.returncode == 2 and 'holds a platoon' in whatif.stderr
    assert len(whatif.stderr.strip().splitlines()) == 1


def test_sigint_ends_a_platoon_drive_with_its_summary(tmp_path):
    """Ctrl-C (or SIGINT from a script) ends a platoon's drive with a process per node where
    it is, as it ends one vehicle's: the nodes stopped, the summary and metrics.json written,
    the verdict FAILED with the interruption named, exit 130.  It used to end in rclpy's
    ExternalShutdownException and a traceback."""
    import signal
    import time
    out = tmp_path / 'platoon'
    proc = subprocess.Popen([sys.executable, '-m', 'acc_bringup.run', '--platoon', '2',
                             '--duration', '60', '--out', str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 90
        while not (out / 'platoon_0.mcap').exists():  # the recorder is up: the drive begins
            assert time.monotonic() < deadline and proc.poll() is None, 'the drive did not start'
            time.sleep(0.1)
        time.sleep(2.0)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        text, _ = proc.communicate(timeout=60)
        took = time.monotonic() - sent
    finally:  # whatever failed above, no drive outlives the test
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == 130, text
    assert 'Traceback' not in text and 'ERROR: interrupted by SIGINT' in text, text
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['result'] == 'FAILED' and metrics['errors'][0] == 'interrupted by SIGINT'
    assert metrics['stats']['samples_published'] < 6001  # stopped where it was
    assert took < 30.0
