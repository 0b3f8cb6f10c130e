"""``acc-run`` as a user runs it: separate processes (default) and --in-process."""

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from reference_figures import (COLUMNS, FINAL_B_HAT, MAX_TRACKING_ERROR_MPS, MIN_GAP_M, ROWS,
                               SAMPLE_COUNT)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ACC_RUN = [sys.executable, '-m', 'acc_bringup.run']


def run(args, timeout=300):
    return subprocess.run(ACC_RUN + args, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(params=['processes', 'in-process'])
def reference_drive(request, tmp_path):
    """acc-run of the reference drive: a process per node (the session's one drive) or in one
    process: (output dir, stdout)."""
    if request.param == 'processes':
        out, _ = request.getfixturevalue('reference_run')
        return out, (out / 'stdout.txt').read_text(encoding='utf-8')
    proc = run(['--scenario', 'reference', '--out', str(tmp_path), '--in-process'])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return tmp_path, proc.stdout


def test_reference_drive_matches_the_lesson(reference_drive):
    tmp_path, stdout = reference_drive
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert metrics['ok'] and metrics['errors'] == []
    assert metrics['min_gap_m'] == pytest.approx(MIN_GAP_M, abs=5e-4)
    assert metrics['max_tracking_error_mps'] == pytest.approx(MAX_TRACKING_ERROR_MPS, abs=5e-4)
    assert metrics['final_b_hat'] == pytest.approx(FINAL_B_HAT, rel=1e-3)
    assert metrics['wall_time_s'] > 0
    assert set(metrics['messages_per_topic'].values()) == {SAMPLE_COUNT + 1}
    assert set(metrics['node_exit_codes'].values()) == {0}
    with open(tmp_path / 'trajectory.csv', newline='') as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == SAMPLE_COUNT
    for index, values in ROWS:
        for column, expected in zip(COLUMNS, values):
            got = float(rows[index][column])
            tol = 1e-3 if column == 'estimated_propulsion_gain' else 1e-9
            assert abs(got - expected) <= tol * max(abs(expected), 1.0), (column, index)
    assert 'minimum gap             33.191 m' in stdout
    # what the cores did during the drive: the drive's own processes counted, others apart
    cores = metrics['machine']
    assert cores['wall_s'] > 0 and cores['cores'] >= 1 and cores['drive_cpu_s'] > 0
    assert 0 < cores['drive_share'] <= 1.1 and cores['other_share'] >= 0, cores
    assert '  machine                 ' in stdout


def test_a_node_that_refuses_its_parameters_fails_the_run(tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text('adaptive_inner:\n  ros__parameters:\n'
                      '    theta_lower: [3000.0, 0.0, 0.0, 0.0, 300.0]\n')
    proc = run(['--params', str(params), '--out', str(tmp_path / 'out'),
                '--startup-timeout', '20'], timeout=120)
    assert proc.returncode == 1
    assert 'adaptive_inner' in proc.stdout and 'exit' in proc.stdout
    log = (tmp_path / 'out' / 'logs' / 'adaptive_inner.log').read_text()
    assert 'theta_lower[0]=3000.0 is above theta_upper[0]=2500.0' in log


def test_out_of_range_parameter_is_refused_at_start_up(tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text('acc_outer:\n  ros__parameters:\n    time_headway_s: 9.0\n')
    proc = run(['--params', str(params), '--in-process'], timeout=120)
    assert proc.returncode == 1
    assert 'refused configuration' in proc.stdout
    assert 'time_headway_s out of range Min: 0.1, Max: 5.0, value: 9.0' in proc.stdout
    # the one error, said once: no "recording unreadable" for a drive that never began
    assert proc.stdout.count('ERROR:') == 1, proc.stdout


@pytest.mark.parametrize('command', ['acc-run', 'acc-sweep', 'acc-analyze', 'acc-replay',
                                     'acc-whatif', 'acc-bag-recover', 'vehicle_sim', 'acc_outer',
                                     'adaptive_inner', 'rls_monitor', 'recorder',
                                     'safety_supervisor'])
def test_console_commands_are_installed_in_the_environment(command):
    path = Path(sys.executable).parent / command
    assert path.exists(), f'{path} missing: run scripts/setup_env.sh'
    if command.startswith('acc-'):
        proc = subprocess.run([str(path), '--help'], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0 and 'usage' in proc.stdout.lower(), proc.stderr


def test_unknown_scenario_is_a_usage_error():
    proc = run(['--scenario', 'nowhere'], timeout=60)
    assert proc.returncode == 2
    assert "unknown scenario 'nowhere'" in proc.stderr and 'reference' in proc.stderr


def test_sigint_stops_every_node_cleanly(tmp_path):
    proc = subprocess.Popen(ACC_RUN + ['--out', str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    log = tmp_path / 'logs' / 'vehicle_sim.log'
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if log.exists() and 'graph connected' in log.read_text():
                break
            time.sleep(0.1)
        else:
            pytest.fail('the drive did not start')
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:  # whatever failed above, no drive outlives the test
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == 130, out
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert 'interrupted by SIGINT' in metrics['errors']
    # Every node got SIGINT from acc-run and exited by itself (no SIGKILL: code 0).
    assert set(metrics['node_exit_codes'].values()) == {0}, metrics['node_exit_codes']
    assert 0 < metrics['samples'] < SAMPLE_COUNT


def test_a_start_that_does_not_connect_is_retried_with_fresh_processes(tmp_path, monkeypatch,
                                                                       capsys):
    """The first start fails as a graph that never connects does (injected here: the real
    failure is rare); acc-run keeps that attempt's output and drives again in a fresh process."""
    from acc_bringup import run as acc_run
    from vehicle_sim.ending import START_FAILED

    def failed_start(self):
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / 'metrics.json').write_text('{}')
        self.errors.append('vehicle_sim: graph not connected after 60.0 s: no ready message '
                           'on /recorder/progress')
        self.sim_ended = START_FAILED  # what the simulator's exit code and report say
        return acc_run.EXIT_FAILED
    monkeypatch.setattr(acc_run.Run, 'execute', failed_start)
    out = tmp_path / 'retry'
    code = acc_run.main(['--in-process', '--no-record', '--duration', '1', '--out', str(out)])
    assert code == 0
    assert 'starting it again with fresh processes (1 retry left' in capsys.readouterr().out
    assert (tmp_path / 'retry.failed-start' / 'metrics.json').read_text() == '{}'
    assert json.loads((out / 'metrics.json').read_text())['ok']


def test_the_simulator_says_how_a_drive_ended_by_exit_code_and_report(tmp_path):
    """A simulator whose graph never connects ends with its own exit code and ``ended`` in its
    JSON report (vehicle_sim.ending): what acc-run reads, never the text of its log."""
    from vehicle_sim.ending import EXIT_START_FAILED, START_FAILED
    report = tmp_path / 'vehicle_sim.json'
    proc = subprocess.run([sys.executable, '-m', 'vehicle_sim.node', '--ros-args',
                           '-p', 'start_timeout_s:=1.0', '-p', f'report_path:={report}',
                           '-p', 'unauthenticated:=true'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == EXIT_START_FAILED, proc.stdout + proc.stderr
    assert json.loads(report.read_text())['ended'] == START_FAILED


def test_an_outside_subscriber_echoes_the_standard_topics_during_a_drive(tmp_path):
    """What ``ros2 topic echo /ego/twist`` and ``ros2 topic hz`` see: a process outside the
    graph subscribes (reliable, as deep as the sample topics: with a depth of 10 a slow
    echo drops samples, as it would from any publisher) while acc-run drives with a process
    per node; from the first message it gets on, it gets every sample, 0.01 s of sim time
    apart, on /ego/twist and /lead/pose (the simulator's) and /acc/accel_ref (acc_outer's),
    and /clock at every 10th sample and the last. The drive is 40 s of sim time (about 6 s
    of wall time here): in one loaded CI run the echo had not matched acc_outer's writer by
    the end of a 10 s drive (1.5 s of wall time), which says nothing about the samples."""
    from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
    from rosgraph_msgs.msg import Clock

    from acc_common.conversions import header_ns
    from rostools import ros_context, spin_until

    got: dict[str, list[int]] = {'/ego/twist': [], '/lead/pose': [], '/acc/accel_ref': [],
                                 '/clock': []}
    proc = subprocess.Popen(ACC_RUN + ['--duration', '40', '--out', str(tmp_path), '--quiet',
                                       '--no-record'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with ros_context('events') as (ctx, executor):
            from rclpy.node import Node
            node = Node('echo', context=ctx)
            node.create_subscription(TwistStamped, '/ego/twist',
                                     lambda m: got['/ego/twist'].append(header_ns(m)), 1000)
            node.create_subscription(PoseStamped, '/lead/pose',
                                     lambda m: got['/lead/pose'].append(header_ns(m)), 1000)
            node.create_subscription(AccelStamped, '/acc/accel_ref',
                                     lambda m: got['/acc/accel_ref'].append(header_ns(m)), 1000)
            node.create_subscription(
                Clock, '/clock',
                lambda m: got['/clock'].append(m.clock.sec * 10**9 + m.clock.nanosec), 1000)
            executor.add_node(node)
            spin_until(executor, lambda: proc.poll() is not None, 200.0)
            node.destroy_node()
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    last = 4001 * 10_000_000  # 4001 control samples of 40 s, then the final state
    for topic in ('/ego/twist', '/lead/pose', '/acc/accel_ref'):
        stamps = got[topic]
        assert len(stamps) > 500 and stamps[-1] == last, (topic, len(stamps))
        assert stamps == list(range(stamps[0], last + 1, 10_000_000)), topic  # no gap
    clock = got['/clock']
    assert clock and clock[-1] == last and all(s % 100_000_000 == 0 for s in clock[:-1])
