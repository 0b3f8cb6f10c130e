"""Unit tests of the normalized RLS core (lesson section 5, problems 4 and 5)."""

import numpy as np
import pytest

from acc_common.config import ConfigError, replace
from rls_monitor.rls import (RlsConfig, RlsEstimator, covariance_health, mass_from_gain,
                             rls_update, scaled_regressor, unscale)

LESSON = RlsConfig()


def test_problem_4_mass_from_propulsion_gain():
    assert mass_from_gain(8.0e-4, 0.90, 4.0, 0.32) == pytest.approx(14062.5)


def test_problem_4_through_the_estimator():
    cfg = replace(LESSON, driveline_efficiency=0.9, gear_ratios=(4.0,), wheel_radius_m=0.32,
                  beta_init=(0.8, 0.1, 0.1, 0.1))
    assert RlsEstimator(cfg).mass_kg() == pytest.approx(14062.5)
    assert np.isnan(RlsEstimator(LESSON).mass_kg())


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
    ({'gear_ratios': (4.0,)}, 'must be given together'),
    ({'gear_mode': 'per-gear'}, 'is not one of'),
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


def test_problem_6_constant_cruise_window_is_rank_one_and_freezes_the_estimate():
    cfg = replace(LESSON, excitation_gating=True, excitation_window_samples=100)
    est = RlsEstimator(cfg)
    for _ in range(150):  # exciting data first: the window fills with varied regressors
        est.update(float(np.random.default_rng(0).uniform(-2000, 2000)), 20.0, 0.3, 0.01)
    for _ in range(200):  # then flat-road constant cruise
        est.update(1200.0, 25.0, 0.0, 0.0)
    rank, _ = est.excitation.health(cfg.excitation_rank_tol)
    assert rank == 1 and est.frozen
    before = est.covariance.copy()
    for _ in range(5000):
        est.update(1200.0, 25.0, 0.0, 0.0)
    assert np.array_equal(est.covariance, before)  # no wind-up while frozen


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_covariance_trace_bound_stops_wind_up_in_unexcited_directions():
    """Torque varies, speed does not: the speed directions are unexcited and, with lambda < 1,
    their variance grows without bound (the lesson's law went unusable after ~28 min of
    cruise); the trace bound keeps P bounded and the gain estimate right."""
    rng = np.random.default_rng(3)
    b, a0, a1, a2 = 7.2e-4, 0.08, 0.005, 4e-4
    plain, bounded = RlsEstimator(LESSON), RlsEstimator(replace(LESSON,
                                                                covariance_trace_max=1e4))
    for _ in range(20_000):
        torque = 1200.0 + rng.normal(0.0, 50.0)
        accel = b * torque - a0 - a1 * 25.0 - a2 * 625.0
        for est in (plain, bounded):
            est.update(torque, 25.0, accel, 0.0)
    assert np.trace(plain.covariance) > 1e20
    assert np.trace(bounded.covariance) <= 1e4 * (1 + 1e-9)
    assert bounded.physical[0] == pytest.approx(b, rel=1e-3)


def test_excitation_options_off_by_default():
    assert not LESSON.excitation_gating and LESSON.covariance_trace_max == 0.0


def _drive(estimator, b, gear, n, rng, v0=15.0):
    """Samples of a plant with gain ``b`` in ``gear`` (speed and torque varied: exciting)."""
    for k in range(n):
        v = v0 + 3.0 * np.sin(0.05 * k)
        torque = 600.0 + 400.0 * np.sin(0.13 * k)
        accel = b * torque - 0.08 - 0.005 * v - 0.0004 * v * v
        estimator.update(torque, v, accel, 0.0, gear)


def test_gear_banks_resume_their_estimate_and_single_does_not():
    from rls_monitor.rls import GearRls
    gains = {2: 1.44e-3, 3: 9.0e-4}
    cfg = replace(LESSON, gear_ratios=(9.6, 6.4, 4.0), driveline_efficiency=0.9,
                  wheel_radius_m=0.32)
    results = {}
    for mode in ('banks', 'single'):
        est = GearRls(replace(cfg, gear_mode=mode))
        rng = np.random.default_rng(0)
        _drive(est, gains[3], 3, 2000, rng)
        _drive(est, gains[2], 2, 2000, rng)
        _drive(est, gains[3], 3, 40, rng)  # back in gear 3: 20 to validate, 20 updates
        results[mode] = est.physical[0] / gains[3] - 1.0
        if mode == 'banks':
            assert est.switches == 2 and est.gear == 3
            assert est.mass_kg() == pytest.approx(12500.0, rel=1e-3)
            assert est.bank_estimates()[2]['mass_hat_kg'] == pytest.approx(12500.0, rel=1e-3)
    assert abs(results['banks']) < 1e-3
    assert abs(results['single']) > 0.05


def test_a_shift_is_validated_before_it_is_used_and_rest_is_skipped():
    from rls_monitor.rls import GearRls
    est = GearRls(replace(LESSON, gear_mode='reset', gear_validation_samples=5,
                          standstill_speed_mps=0.1))
    for k in range(200):
        est.update(500.0 + 100 * np.sin(k), 10.0 + np.cos(0.1 * k), 0.3, 0.0, 1)
    assert est.update(500.0, 10.0, 0.3, 0.0, 2) is None and est.validating
    for _ in range(3):
        assert est.update(500.0, 10.0, 0.3, 0.0, 2) is None
    beta = est.active.beta.copy()
    assert est.update(500.0, 10.0, 0.3, 0.0, 2) is not None  # the 5th sample in gear 2
    assert not est.validating and est.gear == 2 and est.switches == 1
    phi = scaled_regressor(500.0, 10.0, LESSON.torque_scale_nm, LESSON.speed_scale_mps)
    fresh = rls_update(beta, LESSON.covariance_init * np.eye(4), phi, 0.3,
                       LESSON.forgetting_factor)
    assert np.array_equal(est.covariance, fresh.covariance)  # reset to P0, then this update
    skipped = est.skipped
    assert est.update(-800.0, 0.0, 0.0, 0.0, 2) is None and est.skipped == skipped + 1


def test_one_vehicles_window_add_equals_the_batch_add_bit_for_bit():
    """ExcitationWindow.add_one (a node's path) keeps the same information matrix as add on
    the same row, through several renewals of the window (every ``size`` samples)."""
    from rls_monitor.rls import ExcitationWindow
    rng = np.random.default_rng(7)
    one, batch = ExcitationWindow(7, batch_shape=(3,)), ExcitationWindow(7, batch_shape=(3,))
    for _ in range(30):
        phi = rng.normal(size=4) * np.array([3.0, 1.0, 0.5, 0.25])
        one.add_one(phi, 1)
        batch.add(phi[None], np.array([1]))
        assert np.array_equal(one.information, batch.information)
        assert np.array_equal(one._count, batch._count)
    assert np.array_equal(one._buffer, batch._buffer)
    assert not np.any(one.information[[0, 2]])  # the other rows untouched


def test_no_update_from_an_interval_at_the_roads_limit():
    """On ice (0.98 m/s^2 of grip) a measured 0.95 m/s^2 of braking is the tyres at the limit:
    with road_share_max the interval is not used; on a dry road the same interval is."""
    from rls_monitor.rls import GearRls
    cfg = replace(LESSON, road_share_max=0.5)
    for friction, used in ((0.1, False), (0.9, True), (float('nan'), True)):
        rls = GearRls(cfg)
        step = rls.update(-2000.0, 20.0, -0.95, 0.0, 1, friction)
        assert (step is not None) == used, friction
    assert GearRls(LESSON).update(-2000.0, 20.0, -0.95, 0.0, 1, 0.1) is not None  # off
