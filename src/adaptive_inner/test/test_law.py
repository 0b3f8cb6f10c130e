"""Unit tests of the adaptive torque law (lesson sections 4 and 7, problem 3)."""

import numpy as np
import pytest

from acc_common.config import ConfigError, replace
from adaptive_inner.law import (AdaptiveConfig, AdaptiveInnerLoop, adaptation_rate,
                                command_speed_step, error_dynamics, ideal_theta, lyapunov,
                                lyapunov_derivative, projected_gradient_step, regressor)

LESSON = AdaptiveConfig()


def test_problem_3_lyapunov_derivative_is_minus_ke_e_squared_on_random_states():
    rng = np.random.default_rng(0)
    n = 10_000
    e = rng.normal(0.0, 2.0, n)
    theta_tilde = rng.normal(0.0, 100.0, (n, 5))
    phi = regressor(rng.normal(0, 2, n), e, rng.uniform(0, 40, n), rng.uniform(-0.1, 0.1, n),
                    LESSON.kv_inner, LESSON.gravity_mps2)
    b = rng.uniform(2e-4, 2e-3, n)
    gamma = np.array(LESSON.gamma)
    v_dot = lyapunov_derivative(e, theta_tilde, phi, b, LESSON.kv_inner, gamma)
    # The cross term cancels: dV/dt = -k_e e^2 <= 0, whatever the parameter error.
    scale = np.abs(b * e * np.einsum('ij,ij->i', theta_tilde, phi)) + e * e
    assert np.all(np.abs(v_dot + LESSON.kv_inner * e * e) <= 1e-9 * scale)
    assert np.all(v_dot <= 1e-9 * scale)
    assert np.all(lyapunov(e, theta_tilde, b, gamma) >= 0.0)


def test_lyapunov_derivative_matches_a_finite_difference_of_v():
    rng = np.random.default_rng(1)
    e, theta_tilde = 0.7, rng.normal(0, 50, 5)
    phi = regressor(0.3, e, 22.0, 0.02, LESSON.kv_inner, LESSON.gravity_mps2)
    b, gamma, h = 9e-4, np.array(LESSON.gamma), 1e-6

    def v_along(step):  # V after moving along the closed-loop vector field by `step`
        e_h = e + step * error_dynamics(e, theta_tilde, phi, b, LESSON.kv_inner)
        return lyapunov(e_h, theta_tilde + step * adaptation_rate(phi, e, gamma), b, gamma)

    numeric = (v_along(h) - v_along(-h)) / (2 * h)
    assert numeric == pytest.approx(-LESSON.kv_inner * e * e, rel=1e-6)


def test_discrete_step_is_the_euler_step_of_the_law_inside_the_box():
    theta = np.array(LESSON.theta_init)
    phi = regressor(0.5, 0.1, 20.0, 0.01, LESSON.kv_inner, LESSON.gravity_mps2)
    nxt, at_bound = projected_gradient_step(theta, phi, 0.1, np.array(LESSON.gamma), 0.01,
                                            np.array(LESSON.theta_lower),
                                            np.array(LESSON.theta_upper))
    assert nxt == pytest.approx(theta + 0.01 * adaptation_rate(phi, 0.1, np.array(LESSON.gamma)))
    assert not at_bound.any()


def test_projection_holds_theta_in_the_box():
    theta = np.array(LESSON.theta_upper)
    phi = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
    nxt, at_bound = projected_gradient_step(theta, phi, -100.0, np.array(LESSON.gamma), 0.01,
                                            np.array(LESSON.theta_lower),
                                            np.array(LESSON.theta_upper))
    assert nxt.tolist() == list(LESSON.theta_upper)
    assert at_bound.all()


def test_command_speed_saturates_between_zero_and_set_speed():
    v, a = command_speed_step(29.99, 2.0, 0.01, 30.0)
    assert v == 30.0 and a == pytest.approx(1.0)
    v, a = command_speed_step(0.01, -3.5, 0.01, 30.0)
    assert v == 0.0 and a == pytest.approx(-1.0)


def test_torque_saturation_is_flagged():
    loop = AdaptiveInnerLoop(LESSON, v0=20.0)
    out = loop.update(2.0, 10.0, 0.0)  # far below the command: large propulsion request
    assert out.torque_raw > LESSON.torque_max_nm
    assert out.torque == LESSON.torque_max_nm and out.saturated == 1.0


def test_ideal_theta_gives_exact_tracking_on_the_nominal_plant():
    b, a0, a1, a2 = 9e-4, 0.08, 0.005, 4e-4
    theta = ideal_theta(b, a0, a1, a2)
    v, a_c, grade = 20.0, 0.4, 0.02
    phi = regressor(a_c, 0.0, v, grade, LESSON.kv_inner, LESSON.gravity_mps2)
    accel = b * (theta @ phi) - a0 - a1 * v - a2 * v * v - LESSON.gravity_mps2 * np.sin(grade)
    assert accel == pytest.approx(a_c)


def test_batch_equals_single_vehicle_runs():
    rng = np.random.default_rng(2)
    n = 8
    a_ref, v, grade = rng.normal(0, 1, (30, n)), rng.uniform(10, 30, (30, n)), rng.uniform(
        -0.05, 0.05, (30, n))
    batch = AdaptiveInnerLoop(LESSON, v0=np.full(n, 20.0), batch_shape=(n,))
    singles = [AdaptiveInnerLoop(LESSON, v0=20.0) for _ in range(n)]
    for k in range(30):
        out = batch.update(a_ref[k], v[k], grade[k])
        for i, loop in enumerate(singles):
            one = loop.update(a_ref[k, i], v[k, i], grade[k, i])
            assert out.torque[i] == pytest.approx(float(one.torque), rel=1e-14, abs=1e-9)
    assert batch.theta_hat == pytest.approx(np.array([s.theta_hat for s in singles]))


@pytest.mark.parametrize('changes, match', [
    ({'theta_lower': (3000.0, 0.0, 0.0, 0.0, 300.0)}, r'theta_lower\[0\]=3000.0 is above'),
    ({'torque_min_nm': 10.0}, 'torque_min_nm=10.0 is above'),
    ({'gamma': (1.0, 1.0)}, 'gamma needs 5 elements'),
    ({'gamma': (50.0, -5.0, 0.2, 0.002, 50.0)}, r'gamma\[1\]=-5.0 is below'),
    ({'theta_lower': (0.0, 0.0, 0.0, 0.0, 0.0), 'theta_init': (0.0, 0, 0, 0, 0)},
     'must be positive'),
])
def test_config_refuses_bad_values(changes, match):
    with pytest.raises(ConfigError, match=match):
        replace(LESSON, **changes)


def test_torque_rate_limit_holds_every_step_through_zero():
    cfg = replace(LESSON, torque_rate_max_nmps=2000.0)
    loop = AdaptiveInnerLoop(cfg, v0=20.0)
    torques = [float(loop.update(a, 20.0, 0.0).torque) for a in [2.0] * 50 + [-3.5] * 200]
    steps = np.abs(np.diff(torques))
    assert steps.max() <= 2000.0 * cfg.sample_time_s + 1e-9
    assert max(torques) > 0 > min(torques), 'propulsion to braking without a step'


def test_override_gates_adaptation_and_bumpless_transfer_restarts_from_the_applied_torque():
    cfg = replace(LESSON, saturation_gating=True, bumpless_transfer=True,
                  torque_rate_max_nmps=5000.0)
    loop = AdaptiveInnerLoop(cfg, v0=20.0)
    out = loop.update(0.5, 20.0, 0.0, 1, None)
    theta = loop.theta_hat.copy()
    # the supervisor braked instead (-3000 N m applied): overridden, no adaptation, v_c := v
    out = loop.update(0.5, 19.0, 0.0, 1, -3000.0)
    assert out.overridden and out.gated
    assert np.array_equal(loop.theta_hat, theta)
    assert out.v_c == pytest.approx(19.0 + 0.5 * cfg.sample_time_s)
    assert out.torque <= -3000.0 + 5000.0 * cfg.sample_time_s + 1e-9  # from the applied torque
    # authority back: the applied torque equals the command, adaptation resumes
    out = loop.update(0.5, 19.0, 0.0, 1, float(out.torque))
    assert not out.overridden


def test_a_lagging_actuator_is_not_an_override_when_the_accepted_command_is_reported():
    """With 0.2 s of actuator lag the applied torque trails every command: judged on it, every
    sample is an override and each command restarts from the lag (a controller as slow as its
    actuator, measured in the lead-braking sweep); the accepted command tells them apart."""
    cfg = replace(LESSON, saturation_gating=True, bumpless_transfer=True,
                  torque_rate_max_nmps=4000.0)
    ts, lag = cfg.sample_time_s, 0.2
    for by_accepted in (True, False):
        loop = AdaptiveInnerLoop(cfg, v0=20.0)
        applied = accepted = None
        state, overrides, torques = 0.0, 0, []
        for a_ref in [1.0] * 50 + [-3.0] * 100:
            out = loop.update(a_ref, 20.0, 0.0, 1, applied, None,
                              accepted if by_accepted else None)
            overrides += bool(out.overridden)
            torques.append(float(out.torque))
            accepted = float(out.torque)             # the powertrain took the command
            state += ts / (lag + ts) * (accepted - state)  # and applies it with its lag
            applied = state
        if by_accepted:
            assert overrides == 0
            assert min(torques) < -2000.0, 'the command reaches braking at the rate limit'
        else:
            assert overrides > 100 and min(torques) > -2000.0


def test_command_speed_anti_windup_does_not_drive_on_at_full_torque():
    """A vehicle that cannot follow a_ref (the torque saturated): without anti-windup the
    command speed runs ahead and the torque stays at full propulsion after a_ref falls to 0;
    with it the torque leaves saturation at once."""
    cfg = replace(LESSON, torque_max_nm=1500.0)
    for anti_windup in (False, True):
        loop = AdaptiveInnerLoop(replace(cfg, command_anti_windup=anti_windup), v0=20.0)
        v = 20.0
        for _ in range(300):  # 3 s at a_ref = 2 while the truck gains 0.2 m/s^2 at most
            out = loop.update(2.0, v, 0.0)
            v += 0.2 * cfg.sample_time_s
        assert out.saturated == 1.0
        out = loop.update(0.0, v, 0.0)
        if anti_windup:
            assert out.saturated == 0.0 and abs(out.e) < 0.05
        else:
            assert out.saturated == 1.0 and out.e < -4.0


def two_gears(theta_0: float):
    """Gear scheduling over two gears (b 2e-3 and 1e-3), theta_0 and theta_4 starting at
    ``theta_0`` in gear 1, inside a box for gear 1."""
    return replace(LESSON, gear_scheduling=True, gear_gains_nominal=(2.0e-3, 1.0e-3),
                   theta_init=(theta_0, 40.0, 2.0, 0.2, theta_0),
                   theta_lower=(100.0, 0.0, 0.0, 0.0, 100.0),
                   theta_upper=(1500.0, 200.0, 20.0, 2.0, 1500.0))


def test_gear_scheduling_scales_theta_by_the_gain_ratio_at_a_shift():
    cfg = two_gears(500.0)
    loop = AdaptiveInnerLoop(cfg, v0=20.0)
    out = loop.update(0.0, 20.0, 0.0, 2, None)  # starts in gear 2: gear 1's theta x b1/b2
    assert out.theta.tolist() == pytest.approx([1000.0, 80.0, 4.0, 0.4, 1000.0])
    before = loop.theta_hat.copy()
    out = loop.update(0.0, 20.0, 0.0, 1, None)  # downshift: theta x b2/b1
    assert out.theta == pytest.approx(before / 2.0)
    assert out.gear == 1


def test_standstill_hold_brakes_while_the_command_speed_is_zero():
    cfg = replace(LESSON, standstill_hold_nm=400.0)
    loop = AdaptiveInnerLoop(cfg, v0=0.0)
    out = loop.update(-1.0, 0.0, 0.0)
    assert out.holding and out.torque <= -400.0 and out.gated
    out = loop.update(1.0, 0.0, 0.0)  # the lead drives off: a_ref > 0
    assert not out.holding and out.torque > 0.0


def test_a_runtime_change_projects_on_the_box_of_the_engaged_gear():
    cfg = two_gears(1200.0)
    loop = AdaptiveInnerLoop(cfg, v0=20.0)
    loop.update(0.0, 20.0, 0.0, 2, None)  # gear 2: theta_0 ~ 2400, its box up to 3000
    before = loop.theta_hat.copy()
    loop.set_config(replace(cfg, kv_inner=2.0))
    assert np.array_equal(loop.theta_hat, before), 'inside gear 2 box: kept, not cut to gear 1'


def test_road_gating_stops_adaptation_only_where_the_road_cannot_carry_the_command():
    """theta_0 = 900 (b = 1/900): a braking command of about -2000 N m asks the tyres for about
    2.2 m/s^2, beyond an icy road (0.98 m/s^2) and within a dry one (8.8 m/s^2)."""
    cfg = replace(LESSON, road_gating=True, torque_min_nm=-10000.0)
    for friction, gated in ((0.1, True), (0.9, False), (float('nan'), False)):
        loop = AdaptiveInnerLoop(cfg, v0=20.0)
        out = loop.update(-1.0, 21.0, 0.0, friction=friction)  # above v_c: it brakes
        assert -2500.0 < out.torque < -1500.0
        assert bool(out.gated) == gated, friction
        assert np.array_equal(out.theta_next, out.theta) == gated
    # off (the lesson's law), the road is not looked at
    loop = AdaptiveInnerLoop(LESSON, v0=20.0)
    assert not bool(loop.update(-1.0, 21.0, 0.0, friction=0.1).gated)
