"""The estimator's change detection on the lesson's reference drive: offline and through the
node graph (acc-run --params change_detection), against the defaults."""

import json
import subprocess
import sys

import numpy as np
import pytest

from acc_common.shipped import merged_parameters, shipped_params
from acc_studies.closed_loop import loop_configs, simulate
from acc_studies.change_study import CASES, step_figures
from vehicle_sim.scenario import load_scenario

STEP_S = 45.0  # the reference's gain drops from 9.0e-4 to 7.2e-4


@pytest.fixture(scope='module')
def detected():
    configs = loop_configs(merged_parameters([shipped_params('change_detection')]))
    return simulate(load_scenario('reference'), configs)


def test_the_reference_step_is_found_at_once_and_b_hat_is_within_10_percent_in_5_s(
        detected, reference_offline):
    on = step_figures({k: v[:, None] for k, v in detected.items()}, STEP_S)
    off = step_figures({k: v[:, None] for k, v in reference_offline.items()}, STEP_S)
    assert on['false_changes'][0] == 0 and on['changes_after'][0] == 1
    assert on['delay_s'][0] <= 0.1
    assert on['settle_s'][0] <= 5.0 < off['settle_s'][0]  # defaults: 15.3 s
    # the estimate is out of the loop: gap and tracking are the defaults' (within 10 %)
    assert on['min_gap_m'][0] == pytest.approx(off['min_gap_m'][0], rel=0.1)
    assert on['max_tracking_error_mps'][0] == pytest.approx(off['max_tracking_error_mps'][0],
                                                            rel=0.1)
    # the residual after the step: the defaults' settles slowly, this one at once
    assert on['rms_residual_after'][0] < 0.5 * off['rms_residual_after'][0]


def test_the_study_cases_drive_their_families():
    assert set(CASES) == {'gain_step', 'payload_step'}
    assert CASES['payload_step'].configs(True).rls.change_detection
    assert not CASES['payload_step'].configs(False).rls.change_detection
    assert CASES['payload_step'].configs(True).rls.gear_mode == 'banks'  # the supervised truck


@pytest.mark.ros
@pytest.mark.slow
def test_acc_run_with_change_detection_equals_the_offline_drive(tmp_path, detected):
    out = tmp_path / 'run'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario', 'reference',
                           '--params', 'change_detection', '--in-process', '--quiet',
                           '--out', str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / 'metrics.json').read_text())
    assert summary['rls_changes_at_s'] == [pytest.approx(45.03)]
    assert 'estimator               1 change(s) detected, at 45.03 s' in proc.stdout
    analysed = subprocess.run([sys.executable, '-m', 'acc_recordings.analyze', str(out),
                               '--no-plots', '--quiet'], capture_output=True, text=True,
                              timeout=300)
    assert analysed.returncode == 0, analysed.stdout + analysed.stderr
    metrics = json.loads((out / 'analysis' / 'metrics.json').read_text())
    assert metrics['rls_changes'] == 1
    assert metrics['b_within_10pct_s'] <= 5.0
    from acc_recordings.analyze import load_series
    series = load_series(out)
    n = len(detected['t'])
    assert np.allclose(series['b_hat'][:n], detected['b_hat'], rtol=1e-9, atol=0.0)
    assert np.array_equal(series['rls_changes'][:n], detected['rls_changes'])
