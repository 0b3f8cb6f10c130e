"""Real-time figures: the latency from a state sample's publication to the command that
answers it (p50, p99, max), deadline misses (a sample the simulator stepped without its own
command), the longest stall, in the summary and metrics.json; a drive past the limits fails."""

import json
import subprocess
import sys

import pytest
import yaml

from vehicle_sim.scenario import scenario_path

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def realtime_drive(tmp_path, name, scenario, *extra):
    out = tmp_path / name
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario', str(scenario),
                           '--in-process', '--mode', 'realtime', '--out', str(out), *extra],
                          capture_output=True, text=True, timeout=300)
    return proc, json.loads((out / 'metrics.json').read_text())


def test_a_controller_stall_in_real_time_is_counted_and_fails_the_drive(tmp_path):
    """The lesson's graph at twice wall speed; adaptive_inner stops being executed at 4 s:
    from then on every sample is a deadline miss (the last command held), the drive fails on
    its stall, and the latency figures are those of the samples that were answered."""
    with open(scenario_path('reference'), encoding='utf-8') as handle:
        data = yaml.safe_load(handle)
    data.update(name='reference_stall', duration_s=8.0,
                faults=[{'at_s': 4.0, 'node': 'adaptive_inner', 'action': 'hang'}])
    scenario = tmp_path / 'stall.yaml'
    scenario.write_text(yaml.safe_dump(data, sort_keys=False), encoding='utf-8')
    params = tmp_path / 'fast.yaml'
    params.write_text('vehicle_sim:\n  ros__parameters:\n    real_time_factor: 2.0\n')
    proc, metrics = realtime_drive(tmp_path, 'stall', scenario, '--params', str(params))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    real_time = metrics['real_time']
    # 4 s of sim after the hang, 400 samples, each stepped without its command
    assert 380 <= real_time['deadline_misses'] <= 420, real_time
    assert real_time['deadline_misses'] == real_time['late_commands']
    assert real_time['longest_stall_s'] >= 3.8
    assert any('without a fresh command' in e for e in metrics['errors']), metrics['errors']
    latency = metrics['latency']
    assert 350 <= latency['latency_samples'] <= 420, latency
    assert (0.0 < latency['latency_p50_ms'] <= latency['latency_p99_ms']
            <= latency['latency_max_ms'])
    assert 'latency                 state to command p50' in proc.stdout
    # each node's own latency, from an input's arrival to the output it answers with: the
    # stalled node only for the samples before its stall
    per_node = metrics['latency_per_node']
    outer = per_node['acc_outer']['/acc_outer/state']
    inner = per_node['adaptive_inner']['/powertrain/torque_cmd']
    assert outer['samples'] >= 790 and 350 <= inner['samples'] <= 420, (outer, inner)
    for figures in (outer, inner):
        assert 0.0 < figures['p50_ms'] <= figures['p99_ms'] <= figures['max_ms']
    assert 'latency per node        ' in proc.stdout
    assert 'real time' in proc.stdout and 'held the last' in proc.stdout


def test_a_latency_past_its_limit_fails_a_real_time_drive(tmp_path):
    """The same figures judged: a limit below what any graph achieves (0.1 ms at the 99th
    percentile; the controllers' answer takes longer here) fails a drive that is otherwise
    fine, naming the figure; lockstep drives report the latency and are never judged on it."""
    params = tmp_path / 'fast.yaml'
    params.write_text('vehicle_sim:\n  ros__parameters:\n    real_time_factor: 2.0\n')
    proc, metrics = realtime_drive(tmp_path, 'tight', 'reference', '--duration', '4',
                                   '--params', str(params), '--max-latency', '0.0001')
    p99 = metrics['latency']['latency_p99_ms']
    if p99 <= 0.1:  # a machine this fast makes the limit no limit: the verdict must agree
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert any('--max-latency 0.1 ms' in e for e in metrics['errors']), metrics['errors']
    lockstep = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--in-process',
                               '--duration', '4', '--max-latency', '0.0001', '--quiet',
                               '--out', str(tmp_path / 'lockstep')],
                              capture_output=True, text=True, timeout=300)
    assert lockstep.returncode == 0, lockstep.stdout + lockstep.stderr
    figures = json.loads((tmp_path / 'lockstep' / 'metrics.json').read_text())['latency']
    assert figures['latency_samples'] >= 399
