"""Unit tests of the CTH policy core (lesson section 3, problems 1 and 2)."""

import numpy as np
import pytest

from acc_common.config import ConfigError, replace
from acc_common.kinematics import required_decel
from acc_outer.policy import (MODE_GAP, MODE_SPEED, OuterConfig, accel_reference,
                              characteristic_polynomial, gap, gap_mode_matrix,
                              string_gain, string_stability_margin, RESERVE_EASE_MPS2, reserve_cap)

LESSON = OuterConfig()


def test_problem_1_gap_mode_polynomial_and_roots():
    coeffs = characteristic_polynomial(LESSON)
    assert coeffs == pytest.approx([1.0, 1.142, 0.28])
    discriminant = coeffs[1] ** 2 - 4 * coeffs[2]
    assert discriminant == pytest.approx(0.184164)
    roots = np.sort(np.roots(coeffs).real)
    assert roots == pytest.approx([-0.785, -0.357], abs=1e-3)  # the lesson's three figures
    # The state matrix has the same eigenvalues: the polynomial is its characteristic one.
    assert np.sort(np.linalg.eigvals(gap_mode_matrix(LESSON)).real) == pytest.approx(roots)


def test_problem_2_string_stability_figure():
    assert string_stability_margin(LESSON) == pytest.approx(2.6488)
    omega = np.logspace(-3, 2, 400)
    assert np.all(string_gain(LESSON, omega) <= 1.0 + 1e-12)


def test_string_instability_is_detected_below_the_margin():
    weak = replace(LESSON, kd_relative_speed=0.2, time_headway_s=0.8)
    assert string_stability_margin(weak) < 2.0
    assert string_gain(weak, np.logspace(-3, 1, 400)).max() > 1.0


@pytest.mark.parametrize('title, s, v, v_lead, expected_mode, expected', [
    ('open road below set speed: speed mode', 200.0, 25.0, 30.0, MODE_SPEED, 2.0),
    ('close behind a slower lead: gap mode, braking saturates', 10.0, 25.0, 15.0, MODE_GAP, -3.5),
    ('at the desired gap, equal speeds: zero demand', 36.0, 20.0, 20.0, MODE_GAP, 0.0),
])
def test_mode_selection_and_saturation(title, s, v, v_lead, expected_mode, expected):
    out = accel_reference(LESSON, s, v, v_lead)
    assert out.mode == expected_mode, title
    assert float(out.a_ref) == pytest.approx(expected, abs=1e-12), title


def test_gap_and_batch_broadcasting():
    assert gap(45.24, 0.0, 4.8) == pytest.approx(40.44)
    rng = np.random.default_rng(0)
    s, v, vl = rng.uniform(5, 80, 50), rng.uniform(0, 35, 50), rng.uniform(0, 35, 50)
    batch = accel_reference(LESSON, s, v, vl).a_ref
    single = [float(accel_reference(LESSON, s[i], v[i], vl[i]).a_ref) for i in range(50)]
    assert batch.tolist() == single


@pytest.mark.parametrize('changes, match', [
    ({'time_headway_s': 0.0}, 'time_headway_s=0.0 is below'),
    ({'accel_min_mps2': 1.0}, 'accel_min_mps2=1.0 is above'),
    ({'accel_min_mps2': -1.0, 'accel_max_mps2': 0.0}, None),
    ({'kp_gap': float('nan')}, 'not finite'),
])
def test_config_refuses_bad_values(changes, match):
    if match is None:
        replace(LESSON, **changes)
        return
    with pytest.raises(ConfigError, match=match):
        replace(LESSON, **changes)


def test_config_refuses_inverted_limits():
    with pytest.raises(ConfigError, match='must be below'):
        replace(LESSON, accel_min_mps2=0.0, accel_max_mps2=0.0)


def test_stop_and_go_completes_the_stop_behind_a_stopped_lead():
    cfg = replace(LESSON, stop_speed_mps=0.5, stop_decel_mps2=1.0)
    # creeping up at 0.2 m/s, 0.5 m beyond s0 behind a stopped lead: stop now
    out = accel_reference(cfg, np.array([8.5, 30.0, 8.5]), np.array([0.2, 0.2, 0.2]),
                          np.array([0.0, 0.0, 2.0]))
    assert out.stopping.tolist() == [True, False, False]
    assert out.a_ref[0] <= -1.0
    assert accel_reference(LESSON, 8.5, 0.2, 0.0).a_ref > -1.0  # off by default


def test_the_reference_stays_within_what_the_road_carries():
    """0.9 of the reported friction: braking to mu g cos + g sin, driving to s mu g cos - g sin;
    a report that is no road leaves the configured limits."""
    import math
    cfg = OuterConfig()
    hard = accel_reference(cfg, 5.0, 25.0, 0.0, 0.1, 0.0)  # far too close to a stopped lead
    assert hard.a_ref == pytest.approx(-0.9 * 0.1 * 9.81) and hard.saturated == -1.0
    free = accel_reference(cfg, 500.0, 5.0, 30.0, 0.1, 0.05)  # far behind, on an icy climb
    assert free.a_ref == pytest.approx(max(0.6 * 0.9 * 0.1 * 9.81 * math.cos(0.05)
                                           - 9.81 * math.sin(0.05), 0.0))
    dry = accel_reference(cfg, 5.0, 25.0, 0.0, 0.9, 0.0)
    assert dry.a_ref == cfg.accel_min_mps2  # a dry road does not bind
    for bad in (math.nan, 0.0, 5.0):
        assert accel_reference(cfg, 5.0, 25.0, 0.0, bad, 0.0).a_ref == cfg.accel_min_mps2
    batch = accel_reference(cfg, np.array([5.0, 5.0]), 25.0, 0.0, np.array([0.1, 0.9]), 0.0)
    assert batch.a_ref[0] == pytest.approx(-0.9 * 0.1 * 9.81)
    assert batch.a_ref[1] == cfg.accel_min_mps2


RESERVED = OuterConfig(kinematic_braking=True, reserve_lead_decel_mps2=3.5, reserve_share=0.7)


def test_the_reserve_limits_closing_in_and_leaves_following_alone():
    """Closing at +3 m/s on a lead 55.6 m ahead at 25.7 m/s (an ordinary sweep's drive,
    from a 2.4 s gap): a lead braking at 3.5 m/s^2 would then need more than 0.7 of the ACC's
    3.5 m/s^2, so the ACC does not accelerate on (it eases off, at most RESERVE_EASE_MPS2);
    at the lead's speed with the policy's own 1.4 s gap it follows as without a reserve, and
    far behind it closes in freely."""
    need = required_decel(55.6, 28.6, 25.7, 3.5, RESERVED.kinematic_gap_m,
                          RESERVED.kinematic_dead_time_s)
    assert need > 0.7 * 3.5
    cap = reserve_cap(RESERVED, 55.6, 28.6, 25.7, 0.0)
    assert -RESERVE_EASE_MPS2 <= cap <= 0.0
    out = accel_reference(RESERVED, 55.6, 28.6, 25.7)
    assert out.a_ref <= cap
    following = RESERVED.standstill_gap_m + RESERVED.time_headway_s * 25.0
    assert reserve_cap(RESERVED, following, 25.0, 25.0, 0.0) == RESERVED.accel_max_mps2
    without = replace(RESERVED, reserve_lead_decel_mps2=0.0)
    for s, v, v_lead in ((following, 25.0, 25.0), (150.0, 28.0, 25.0), (55.6, 28.6, 25.7)):
        free = accel_reference(without, s, v, v_lead).a_ref
        held = accel_reference(RESERVED, s, v, v_lead).a_ref
        assert held == free if (s, v, v_lead) != (55.6, 28.6, 25.7) else held < free
    assert reserve_cap(RESERVED, 150.0, 28.0, 25.0, 0.0) == RESERVED.accel_max_mps2
