"""The section-6 scenarios through the node graph (acc-run --supervisor): the supervisor on the
command path, its transitions on /diagnostics and in the recording, and its watchdog in lockstep
(in-process and with a process per node) and in real time."""

import json
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from acc_studies.closed_loop import simulate
from acc_studies.metrics import safety_metrics
from test_scenarios import CONFIGS, drive, modes
from vehicle_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def acc_run(out, scenario, *extra):
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario', scenario,
                           '--supervisor', '--params', 'supervised', '--out', str(out), *extra],
                          capture_output=True, text=True, timeout=300)
    metrics = json.loads((out / 'metrics.json').read_text())
    return proc, metrics


def supervisor_diagnostics(out):
    """The supervisor's /diagnostics statuses in the recording: (stamp s, level, message)."""
    found = []
    with open(out / f'{out.name}_0.mcap', 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=['/diagnostics']):
            for status in msg.status:
                if status.name == 'safety_supervisor':
                    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                    found.append((round(stamp, 3), status.level, status.message))
    return found


@pytest.mark.parametrize('scenario', ['lead_brake_stop', 'controller_stops',
                                      'truck_brake_laden_descent'])
def test_graph_gives_the_offline_figures_and_records_every_transition(tmp_path, scenario):
    out = tmp_path / scenario
    proc, metrics = acc_run(out, scenario, '--in-process')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    series, offline = drive(scenario)
    graph = metrics['safety']
    for key in ('min_gap_m', 'min_ttc_s', 'peak_jerk_mps3', 'override_s', 'fallback_s'):
        assert graph[key] == pytest.approx(offline[key], rel=1e-9, abs=1e-9), key
    assert graph['transitions'] == offline['transitions']
    report = json.loads((out / 'reports' / 'safety_supervisor.json').read_text())
    visited = ['NOMINAL'] + [t['to'] for t in report['transitions']]
    assert visited == modes(series)
    diagnostics = supervisor_diagnostics(out)
    for transition in report['transitions']:  # each on /diagnostics at its own sample
        at = round(transition['t_s'], 3)
        assert any(t == at and m.startswith(transition['to']) for t, _, m in diagnostics), (
            transition, diagnostics)
    logs = proc.stdout + proc.stderr
    for transition in report['transitions']:  # and logged once
        line = f'{transition["from"]} -> {transition["to"]} at {transition["t_s"]:.3f} s'
        assert logs.count(line) == 1, line
    # acc-analyze reads the same figures back from the recording, with the supervisor's plot
    from acc_recordings.analyze import main as analyze
    assert analyze([str(out), '--out', str(tmp_path / 'analysis')]) == 0
    analysis = json.loads((tmp_path / 'analysis' / 'metrics.json').read_text())
    assert analysis['override_s'] == graph['override_s']
    assert analysis['fallback_s'] == graph['fallback_s']
    assert analysis['partial_s'] == graph['partial_s']
    assert analysis['warning_s'] == graph['warning_s']
    assert (tmp_path / 'analysis' / 'supervisor_and_gears.png').is_file()
    if scenario == 'lead_brake_stop':  # a closed-loop what-if of a supervised drive keeps it
        from acc_bringup.whatif import run_closed_loop
        again = tmp_path / 'whatif'
        assert run_closed_loop(out, 'adaptive_inner', {'kv_inner': 3.0}, again) == 0
        redo = json.loads((again / 'metrics.json').read_text())
        # the supervisor still brakes there: partial braking (staged), full braking not needed
        assert redo['supervised'] and redo['safety']['partial_s'] > 1.0


def test_watchdog_catches_a_hung_controller_process(tmp_path):
    """A process per node; at 15 s acc-run SIGSTOPs adaptive_inner (alive, silent)."""
    proc, metrics = acc_run(tmp_path / 'hang', 'controller_stops')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # Fast DDS's shared memory is kept out of a drive between processes (a stopped and then
    # killed peer can leave a port locked, and a surviving node hung at shutdown)
    assert metrics['dds_transport'] == 'udp'
    assert metrics['injected_faults'][0]['node'] == 'adaptive_inner'
    # The simulator holds at 15 s (hold_at_s) and SIGSTOP goes out inside the hold, so the
    # controller hangs right after the sample of 15 s, whatever the machine's load (it lagged
    # by up to 14 samples without the hold); the offline loop silenced from there agrees.
    published = metrics['recording']['topics']['/powertrain/torque_request']['recorded']
    offline = safety_metrics(simulate(load_scenario('controller_stops'), CONFIGS,
                                      hang_at_s=(published - 0.5) * 0.01))
    assert metrics['safety']['fallback_s'] == pytest.approx(offline['fallback_s'], abs=0.011)
    assert metrics['safety']['min_gap_m'] == pytest.approx(offline['min_gap_m'], rel=1e-3)
    log = (tmp_path / 'hang' / 'logs' / 'safety_supervisor.log').read_text()
    assert 'NOMINAL -> FALLBACK' in log
    # the hung process is killed, never continued: its topics end at the hang, with no gap
    # before it, and /diagnostics is complete for every node that reported
    assert metrics['node_exit_codes']['adaptive_inner'] == -9
    topics_ = metrics['recording']['topics']
    hang_s = metrics['injected_faults'][0]['injected_at_sim_s']
    # The simulator reached the hang's sample only with the command of the one before, so that
    # torque request is out; the SIGSTOP may land before the same callback's state went out.
    # The hold starts once the hang's sample is answered, so that one is out too, unless the
    # machine took the whole FAULT_SIGNAL_AFTER_S to answer it.
    hang_k = round(hang_s / 0.01)
    for topic, at_least in (('/adaptive_inner/state', hang_k - 1),
                            ('/powertrain/torque_request', hang_k)):
        assert topics_[topic]['published'] is None and topics_[topic]['gaps_before_hang'] == 0
        assert at_least <= topics_[topic]['recorded'] <= hang_k + 1, topic
    assert topics_['/diagnostics']['published'] == topics_['/diagnostics']['recorded']
    assert topics_['/diagnostics']['recorded_from_killed']['adaptive_inner'] >= 15


def test_watchdog_in_real_time(tmp_path):
    """Real time at twice wall speed: the fallback follows the hang within the wall-clock
    watchdog (0.2 s wall = 0.4 s sim) plus a sample or two of scheduling."""
    params = tmp_path / 'fast.yaml'
    params.write_text('vehicle_sim:\n  ros__parameters:\n    real_time_factor: 2.0\n')
    out = tmp_path / 'realtime'
    proc, metrics = acc_run(out, 'controller_stops', '--in-process', '--mode', 'realtime',
                            '--duration', '19', '--params', str(params))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads((out / 'reports' / 'safety_supervisor.json').read_text())
    fallback = [t for t in report['transitions'] if t['to'] == 'FALLBACK']
    hang = metrics['injected_faults'][0]['injected_at_sim_s']
    assert len(fallback) == 1
    assert 0.0 <= fallback[0]['t_s'] - hang <= 0.2 * 2.0 + 0.1, (fallback, hang)
    series = np.genfromtxt(out / 'trajectory.csv', delimiter=',', names=True)
    after = series['time'] > fallback[0]['t_s'] + 1.0
    assert np.all(np.diff(series['ego_speed'][after]) < 0), 'decelerating'
