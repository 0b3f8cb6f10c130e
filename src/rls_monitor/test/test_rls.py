"""Unit tests of the normalized RLS core (lesson section 5, problems 4 and 5)."""

import numpy as np
import pytest

from acc_common.config import ConfigError, replace
from rls_monitor.rls import (RlsConfig, RlsEstimator, covariance_health, mass_from_gain,
                             scaled_regressor, unscale)

LESSON = RlsConfig()


def test_problem_4_mass_from_propulsion_gain():
    assert mass_from_gain(8.0e-4, 0.90, 4.0, 0.32) == pytest.approx(14062.5)


def test_problem_4_through_the_estimator():
    cfg = replace(LESSON, driveline_efficiency=0.9, gear_ratio=4.0, wheel_radius_m=0.32,
                  beta_init=(0.8, 0.1, 0.1, 0.1))
    assert RlsEstimator(cfg).mass_kg == pytest.approx(14062.5)
    assert np.isnan(RlsEstimator(LESSON).mass_kg)


def test_problem_5_scaling_identity():
    rng = np.random.default_rng(0)
    b, a0, a1, a2 = 9e-4, 0.08, 0.005, 4e-4
    torque, v = rng.uniform(-2500, 2500, 100), rng.uniform(0, 40, 100)
    unscaled = b * torque - a0 - a1 * v - a2 * v ** 2
    beta_bar = np.array([1000 * b, a0, 30 * a1, 900 * a2])
    phi_bar = scaled_regressor(torque, v, 1000.0, 30.0)
    assert phi_bar @ beta_bar == pytest.approx(unscaled, rel=1e-12, abs=1e-15)
    assert unscale(beta_bar, 1000.0, 30.0) == pytest.approx([b, a0, a1, a2])


def test_rls_recovers_parameters_from_exciting_data():
    rng = np.random.default_rng(1)
    b, a0, a1, a2 = 7.2e-4, 0.08, 0.005, 4e-4
    est = RlsEstimator(LESSON)
    for _ in range(3000):
        torque, v, grade = rng.uniform(-2500, 2500), rng.uniform(5, 35), rng.uniform(-.05, .05)
        accel = b * torque - a0 - a1 * v - a2 * v * v - 9.81 * np.sin(grade)
        est.update(torque, v, accel, grade)
    assert est.physical == pytest.approx([b, a0, a1, a2], rel=1e-5)
    assert abs(float(est.residual)) < 1e-6  # of accelerations of order 1 m/s^2


def test_constant_cruise_is_rank_one_and_ill_conditioned():
    """Problem 6: identical regressors constrain one direction only."""
    est = RlsEstimator(replace(LESSON, forgetting_factor=1.0))
    for _ in range(2000):
        est.update(1200.0, 25.0, 0.0, 0.0)
    eig = np.linalg.eigvalsh(est.covariance)
    # One direction is learnt (its variance collapses); the other three keep the prior p0.
    assert eig[0] < 1e-3 * LESSON.covariance_init
    assert eig[1:] == pytest.approx([LESSON.covariance_init] * 3, rel=1e-9)
    assert covariance_health(est.covariance)[1] > 1e5


def test_batch_equals_single_estimators():
    rng = np.random.default_rng(2)
    n = 5
    batch, singles = RlsEstimator(LESSON, (n,)), [RlsEstimator(LESSON) for _ in range(n)]
    for _ in range(200):
        t, v, a, g = (rng.uniform(-2000, 2000, n), rng.uniform(5, 30, n), rng.normal(0, 1, n),
                      rng.uniform(-.03, .03, n))
        batch.update(t, v, a, g)
        for i, s in enumerate(singles):
            s.update(t[i], v[i], a[i], g[i])
    assert batch.beta == pytest.approx(np.array([s.beta for s in singles]), rel=1e-10)


def test_covariance_health_of_identity():
    trace, cond = covariance_health(100.0 * np.eye(4))
    assert trace == pytest.approx(400.0) and cond == pytest.approx(1.0)


@pytest.mark.parametrize('changes, match', [
    ({'forgetting_factor': 1.2}, 'forgetting_factor=1.2 is above'),
    ({'gear_ratio': 4.0}, 'must be given together'),
    ({'beta_init': (1.0, 2.0)}, 'beta_init needs 4 elements'),
])
def test_config_refuses_bad_values(changes, match):
    with pytest.raises(ConfigError, match=match):
        replace(LESSON, **changes)


def test_covariance_wind_up_without_excitation_does_not_break_the_estimator():
    """Flat, constant cruise: P grows by 1/lambda per sample until it overflows (finding of a
    one-hour drive); the estimator must refuse non-finite updates instead of failing."""
    est = RlsEstimator(replace(LESSON, forgetting_factor=0.5))
    for _ in range(2000):
        est.update(1200.0, 25.0, 0.0, 0.0)
    assert np.isfinite(est.beta).all() and np.isfinite(est.covariance).all()
    assert est.rejected > 0
    trace, cond = covariance_health(np.full((4, 4), np.inf))
    assert cond == np.inf
