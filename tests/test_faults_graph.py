"""Each sensor and actuator fault through the node graph equals the offline loop, sample for
sample: the faults live in the plant core, which both drive (lesson section 14.1, item 4)."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from acc_studies.closed_loop import lesson_table, simulate
from acc_studies.metrics import safety_metrics
from test_scenarios import CONFIGS
from vehicle_sim.scenario import load_scenario, scenario_path

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FAULTS = {
    'white noise on the range': {'sensors': {'seed': 1, 'lead_position': {'noise_std': 0.5}}},
    'band-limited noise on the speed': {'sensors': {'seed': 2, 'ego_speed': {
        'noise_std': 0.2, 'bandwidth_hz': 1.0}}},
    'bias and scale on the acceleration': {'sensors': {'ego_accel': {'bias': 0.3,
                                                                     'scale': 1.1}}},
    'delayed lead speed': {'sensors': {'lead_speed': {'delay_samples': 20}}},
    'radar dropout': {'sensors': {'lead_position': {'dropouts': [[10.5, 11.5]]},
                                  'lead_speed': {'dropouts': [[10.5, 11.5]]}}},
    'actuator lag and dead time': {'actuator': {'lag_s': 0.3, 'dead_time_s': 0.05}},
    'torque quantisation': {'actuator': {'quantum_nm': 100.0}},
}


@pytest.mark.parametrize('title', list(FAULTS))
def test_the_graph_equals_the_offline_loop_under_a_fault(tmp_path, title):
    with open(scenario_path('lead_brake_stop'), encoding='utf-8') as handle:
        data = yaml.safe_load(handle)
    data.update(FAULTS[title], name='faulty', duration_s=14.0)
    path = tmp_path / 'faulty.yaml'
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / 'run'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario', str(path),
                           '--supervisor', '--params', 'supervised', '--in-process', '--out',
                           str(out), '--quiet'], capture_output=True, text=True, timeout=300)
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['samples'] == 1402, proc.stdout + proc.stderr
    scenario = load_scenario(str(path))
    assert scenario.fault_models.active
    series = simulate(scenario, CONFIGS)
    offline = safety_metrics(series)
    for key in ('min_gap_m', 'min_ttc_s', 'override_s', 'fallback_s', 'peak_jerk_mps3'):
        assert metrics['safety'][key] == pytest.approx(offline[key], rel=1e-9, abs=1e-9), key
    graph = np.genfromtxt(out / 'trajectory.csv', delimiter=',', names=True)
    table = lesson_table(series)
    for column in ('gap', 'ego_speed', 'lead_speed', 'torque_command'):
        assert np.allclose(graph[column], table[column], rtol=1e-9, atol=1e-9,
                           equal_nan=True), column
    # and the fault did change the drive: the truth is not what the controllers saw
    clean = simulate(load_scenario('lead_brake_stop'), CONFIGS)
    n = len(series['t'])
    changed = [name for name in ('torque_cmd', 'b_hat', 'v_ego', 'x_lead')
               if not np.array_equal(series[name], clean[name][:n])]
    assert changed, title
