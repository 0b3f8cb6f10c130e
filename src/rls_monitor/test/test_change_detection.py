"""The RLS monitor's change detection (lesson 6.1's third strategy): a CUSUM test on the
residual, validated, answered by re-estimating from the onset with the covariance raised."""

import math

import numpy as np
import pytest

from acc_common.config import ConfigError, replace
from rls_monitor.rls import GearRls, RlsConfig, RlsEstimator

ON = replace(RlsConfig(), change_detection=True, covariance_trace_max=1e4)
TRUTH = (9.0e-4, 0.08, 0.005, 4.0e-4)
GAIN_RATIO = 0.7


def drive(cfg, samples, noise_std, gain_at=None, seed=0, batch=()):
    """Synthetic data of the regression (torque and speed varied as a drive varies them, the
    gain stepping by ``GAIN_RATIO`` at sample ``gain_at``): returns the estimator and the
    samples at which one vehicle declared a change (a batch's count is its state's)."""
    rng = np.random.default_rng(seed)
    est = RlsEstimator(cfg, batch)
    b, a0, a1, a2 = TRUTH
    found = []
    for k in range(samples):
        t = 0.01 * k
        torque = 600.0 + 400.0 * math.sin(0.3 * t) + 150.0 * math.sin(2.1 * t)
        v = 20.0 + 3.0 * math.sin(0.05 * t)
        gain = b if gain_at is None or k < gain_at else GAIN_RATIO * b
        accel = gain * torque - a0 - a1 * v - a2 * v * v + noise_std * rng.standard_normal(
            batch or None)
        before = est.change.detections.copy()
        est.update(torque, v, accel, 0.0)
        if batch == () and np.any(est.change.detections != before):
            found.append(k)
    return est, found



@pytest.mark.slow
def test_no_change_is_declared_in_an_hour_and_a_half_of_a_steady_model():
    noise = np.repeat([0.0, 0.05, 0.2], 3)  # nine ten-minute drives, three at each noise
    est, _ = drive(ON, 60_000, noise, seed=3, batch=noise.shape)
    assert est.change.detections.tolist() == [0] * 9
    assert np.sqrt(est.change.noise_var) == pytest.approx(noise, rel=0.2, abs=1e-3)


@pytest.mark.parametrize('noise_std', [0.0, 0.05])
def test_a_gain_step_is_detected_at_once_and_the_estimate_follows_in_seconds(noise_std):
    step = 4_000
    est, found = drive(ON, step + 500, noise_std, gain_at=step, seed=4)
    assert len(found) == 1 and step <= found[0] <= step + 50  # within 0.5 s
    b_hat = est.physical[0]
    assert abs(b_hat / (GAIN_RATIO * TRUTH[0]) - 1) < 0.02  # 5 s later: within 2 %


def test_without_detection_the_same_step_takes_longer():
    step = 4_000
    cfg = replace(ON, change_detection=False)
    rng = np.random.default_rng(4)
    est = RlsEstimator(cfg)
    b, a0, a1, a2 = TRUTH
    for k in range(step + 500):
        t = 0.01 * k
        torque = 600.0 + 400.0 * math.sin(0.3 * t) + 150.0 * math.sin(2.1 * t)
        v = 20.0 + 3.0 * math.sin(0.05 * t)
        gain = b if k < step else GAIN_RATIO * b
        est.update(torque, v, gain * torque - a0 - a1 * v - a2 * v * v
                   + 0.05 * rng.standard_normal(), 0.0)
    assert est.change is None
    assert abs(est.physical[0] / (GAIN_RATIO * b) - 1) > 0.02


def test_no_change_is_declared_in_the_hold_off_after_the_start():
    # a step in the first updates: the estimate is still converging from its prior
    est, found = drive(ON, 2000, 0.0, gain_at=100, seed=5)
    assert all(k >= ON.change_holdoff_samples for k in found)


def test_without_torque_a_change_is_not_validated():
    cfg = replace(ON, change_min_torque_nm=1e5)  # more than any torque of the drive
    est, found = drive(cfg, 5_000, 0.0, gain_at=4_000)
    assert found == []
    assert est.change.statistic > cfg.change_threshold  # the evidence is there


def test_a_batch_detects_as_its_members_do_bit_for_bit():
    rng = np.random.default_rng(7)
    n = 3
    steps = np.array([3000, 4000, 10 ** 9])
    batch = RlsEstimator(ON, (n,))
    singles = [RlsEstimator(ON) for _ in range(n)]
    b, a0, a1, a2 = TRUTH
    for k in range(5000):
        t = 0.01 * k
        torque = 600.0 + 400.0 * np.sin(0.3 * t + np.arange(n))
        v = 20.0 + 3.0 * np.sin(0.05 * t + np.arange(n))
        gain = np.where(k < steps, b, GAIN_RATIO * b)
        accel = gain * torque - a0 - a1 * v - a2 * v * v + 0.05 * rng.standard_normal(n)
        batch.update(torque, v, accel, np.zeros(n))
        for i, est in enumerate(singles):
            est.update_one(0, float(torque[i]), float(v[i]), float(accel[i]), 0.0)
    assert batch.change.detections.tolist() == [1, 1, 0]
    for i, est in enumerate(singles):
        assert np.array_equal(batch.beta[i], est.beta)
        assert np.array_equal(batch.covariance[i], est.covariance)
        assert batch.change.detections[i] == est.change.detections


def test_the_response_re_estimates_from_the_onset_and_raises_the_covariance():
    est, found = drive(ON, 4_010, 0.0, gain_at=4_000)
    assert len(found) == 1
    # the trace jumped (the estimate's confidence shows the change) and then fell again
    trace = np.trace(est.covariance)
    assert trace > 1.0
    kept = est.change.since_onset(0)
    assert kept == [] or len(kept) <= ON.change_replay_samples


def test_replay_off_resets_in_place():
    cfg = replace(ON, change_replay_samples=0)
    est, found = drive(cfg, 4_500, 0.0, gain_at=4_000)
    assert len(found) == 1
    assert est.change.since_onset(0) == []
    assert abs(est.physical[0] / (GAIN_RATIO * TRUTH[0]) - 1) < 0.05


def test_gear_banks_keep_their_detectors_when_a_gear_beyond_the_ratios_appears():
    cfg = replace(ON, gear_mode='banks', gear_ratios=(9.6, 6.4), gear_validation_samples=2,
                  driveline_efficiency=0.9, wheel_radius_m=0.32)
    est = GearRls(cfg)
    for k in range(400):
        est.update(600.0 + 100 * math.sin(0.1 * k), 20.0, 0.3, 0.0, 1)
    statistic = est.bank.change.since.copy()
    est.update(600.0, 20.0, 0.3, 0.0, 3)  # a third gear: the banks grow
    assert est.bank.change.since.shape[-1] == 3
    assert est.bank.change.since[0] == statistic[0]
    assert est.changes == 0 and math.isfinite(est.change_statistic)


def test_off_by_default_and_its_figures_say_so():
    est = GearRls(RlsConfig())
    assert est.bank.change is None
    assert est.changes == 0 and math.isnan(est.change_statistic)


@pytest.mark.parametrize('changes, match', [
    ({'change_sigma_ratio': 1.0}, 'change_sigma_ratio'),
    ({'change_threshold': 0.0}, 'change_threshold'),
    ({'change_reset_covariance': (1.0, 2.0)}, 'change_reset_covariance'),
    ({'change_noise_floor_mps2': 0.0}, 'change_noise_floor_mps2'),
])
def test_bad_change_settings_are_refused(changes, match):
    with pytest.raises(ConfigError, match=match):
        replace(ON, **changes)
