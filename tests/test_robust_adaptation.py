"""Lesson problem 7: sustained torque saturation makes the ideal law drift; section 6 fixes it."""

import numpy as np
import pytest

from acc_studies.closed_loop import LoopConfigs, simulate
from acc_common.config import replace
from adaptive_inner.law import AdaptiveConfig, AdaptiveInnerLoop
from vehicle_sim.scenario import scenario_from_dict

#: An 8 % climb from 10 s to 40 s with a torque limit too low to hold the set speed on it.
CLIMB = scenario_from_dict({
    'name': 'steep_climb_low_torque', 'dt_s': 0.01, 'duration_s': 90.0,
    'lead': {'x0_m': 400.0, 'v0_mps': 30.0},
    'ego': {'v0_mps': 20.0},
    'road': {'grade_rad': {'type': 'piecewise', 'default': 0.0,
                           'segments': [[10.0, 40.0, 0.08]]},
             'a0_mps2': 0.08, 'a1_per_s': 0.005, 'a2_per_m': 0.0004},
    'powertrain': {'gain': 9.0e-4}})
LOW_TORQUE = AdaptiveConfig(torque_max_nm=1200.0)


def drive(cfg):
    s = simulate(CLIMB, LoopConfigs(inner=cfg))
    return s['t'], s['theta'], s['e'], s['torque']


def test_problem_7_ideal_law_drifts_to_its_bounds_under_sustained_saturation():
    t, theta, e, torque = drive(LOW_TORQUE)
    climb = (t >= 10) & (t < 40)
    assert np.mean(torque[climb] >= LOW_TORQUE.torque_max_nm) > 0.95  # saturated throughout
    at_40 = theta[np.searchsorted(t, 40.0)]
    assert at_40.tolist() == list(LOW_TORQUE.theta_upper)  # every component on its bound


@pytest.mark.parametrize('title, changes', [
    ('saturation gating', {'saturation_gating': True}),
    ('gating and sigma-leakage', {'saturation_gating': True, 'sigma_leakage': 0.05}),
])
def test_problem_7_robust_law_stays_bounded_and_recovers_tracking(title, changes):
    cfg = replace(LOW_TORQUE, **changes)
    t, theta, e, _ = drive(cfg)
    upper = np.array(cfg.theta_upper)
    assert np.all(theta.max(axis=0) < 0.5 * upper), title  # far from the box
    _, _, e_nominal, _ = drive(LOW_TORQUE)
    late = t > 60.0
    assert np.abs(e[late]).max() < 0.02, title  # tracking recovered after the climb
    assert np.abs(e[late]).max() < 0.1 * np.abs(e_nominal[late]).max(), title


def test_dead_zone_and_leakage_stop_slow_drift_on_noisy_speed():
    """Zero-mean speed noise, no excitation: the ideal law random-walks, the robust one not."""
    robust = replace(AdaptiveConfig(), dead_zone_mps=0.05, sigma_leakage=0.02)
    loops = {'ideal': AdaptiveInnerLoop(AdaptiveConfig(), v0=25.0),
             'robust': AdaptiveInnerLoop(robust, v0=25.0)}
    drift = {}
    for name, loop in loops.items():
        noise = np.random.default_rng(1)
        for _ in range(30_000):  # 5 minutes at 100 Hz of steady cruise
            loop.update(0.0, 25.0 + noise.normal(0.0, 0.04), 0.0)
        drift[name] = np.abs(loop.theta_hat - np.array(loop.cfg.theta_init)) / np.array(
            loop.cfg.theta_init)
    assert drift['ideal'].max() > 5 * drift['robust'].max()
    assert drift['robust'].max() < 0.1


def test_robust_terms_off_by_default_keep_the_ideal_law_exact():
    assert not AdaptiveInnerLoop(AdaptiveConfig()).robust
