"""The supervisor core: margin, hysteresis, limits, validity, watchdog (lesson section 6.2)."""

import math

import pytest

from acc_common.config import ConfigError, replace
from safety_supervisor.supervisor import (Mode, Supervisor, SupervisorConfig,
                                          achievable_decel, next_mode, safe_gap,
                                          time_to_collision)

CFG = SupervisorConfig()
DT = 0.01
#: Without a reaction delay the margin is the lesson's formula.
LESSON = replace(CFG, reaction_time_s=0.0)


def test_safe_gap_formula():
    # s0 + h v + (v^2 - vL^2) / (2 a): 5 + 0.5*25 + (625 - 100) / 12
    assert safe_gap(LESSON, 25.0, 10.0) == pytest.approx(5 + 12.5 + 525 / 12)
    assert safe_gap(LESSON, 10.0, 25.0) == pytest.approx(5 + 5.0)  # opening: no closing term
    assert time_to_collision(30.0, 25.0, 10.0) == pytest.approx(2.0)
    assert time_to_collision(30.0, 10.0, 25.0) == math.inf


def test_override_on_violation_and_release_with_hysteresis():
    sup = Supervisor(CFG)
    d = sup.step(DT, 20.0, 25.0, 10.0, 1.0, 0.0)  # far inside s_safe: emergency braking
    assert d.mode == Mode.OVERRIDE and d.transition and d.accel_cmd_mps2 == -6.0
    s_safe = safe_gap(CFG, 10.0, 10.0)
    d = sup.step(DT, s_safe + 1.0, 10.0, 10.0, 1.0, 0.0)  # clear, but inside the margin
    assert d.mode == Mode.OVERRIDE
    for _ in range(int(CFG.release_time_s / DT) + 1):
        d = sup.step(DT, s_safe + 4.0, 10.0, 10.0, 1.0, 0.0)  # (a step: another vehicle)
    assert d.mode == Mode.NOMINAL


def test_jerk_and_acceleration_limits_in_nominal():
    sup = Supervisor(CFG)
    d = sup.step(DT, 200.0, 20.0, 20.0, 5.0, 0.0)
    assert d.accel_cmd_mps2 == pytest.approx(CFG.jerk_max_mps3 * DT)
    for _ in range(500):
        d = sup.step(DT, 200.0, 20.0, 20.0, 5.0, 0.0)
    assert d.accel_cmd_mps2 == pytest.approx(CFG.accel_max_mps2)


@pytest.mark.parametrize('gap', [CFG.gap_max_m + 1.0, 600.0, 1e6])
def test_no_target_within_range_is_a_state_not_a_fault(gap):
    """Nothing within the validity range (an empty lane): the command passes, nothing brakes
    (it was a FAULT braking at 2 m/s^2 from 25 to 16 m/s)."""
    sup = Supervisor(CFG)
    for _ in range(300):
        d = sup.step(DT, gap, 25.0, 25.0, 1.0, 0.0)
    assert d.mode == Mode.NOMINAL and not d.warning
    assert d.accel_cmd_mps2 == pytest.approx(1.0)


def test_a_stationary_targets_noisy_speed_is_not_a_fault():
    """0.05 m/s of noise about a stopped lead dips below zero: noise, not an invalid input
    (the mode flipped between FAULT and EMERGENCY hundreds of times)."""
    import numpy as np
    rng = np.random.default_rng(4)
    sup = Supervisor(CFG)
    # the gap closes at the ego's speed, as it does behind a stopped vehicle
    modes = {sup.step(DT, 120.0 - 10.0 * DT * k, 10.0, 0.05 * rng.standard_normal(), -0.5,
                      0.0).mode for k in range(500)}
    assert Mode.FAULT not in modes


@pytest.mark.parametrize('title, gap, v, v_lead, accel_request', [
    ('NaN gap', math.nan, 20.0, 20.0, 0.0),
    ('negative speed', 50.0, -3.0, 20.0, 0.0),
    ('gap out of range behind', -1e6, 20.0, 20.0, 0.0),
    ('infinite gap', math.inf, 20.0, 20.0, 0.0),
    ('lead speed far below zero', 50.0, 20.0, -3.0, 0.0),
    ('infinite request', 50.0, 20.0, 20.0, math.inf),
])
def test_invalid_inputs_are_faults_with_controlled_deceleration(title, gap, v, v_lead,
                                                                 accel_request):
    sup = Supervisor(CFG)
    d = sup.step(DT, gap, v, v_lead, accel_request, 0.0)
    assert d.mode == Mode.FAULT, title
    for _ in range(200):
        d = sup.step(DT, gap, v, v_lead, accel_request, 0.0)
    assert d.accel_cmd_mps2 == pytest.approx(-CFG.fallback_decel_mps2), title


def test_watchdog_falls_back_within_a_bounded_time():
    sup = Supervisor(CFG)
    age, t = 0.0, 0.0
    while sup.mode != Mode.FALLBACK:
        t += DT
        age += DT
        sup.step(DT, 200.0, 20.0, 20.0, 0.0, age)
        assert t < CFG.watchdog_timeout_s + 2 * DT
    steps_to_full = math.ceil(CFG.fallback_decel_mps2 / (CFG.jerk_max_mps3 * DT))
    for _ in range(steps_to_full):
        d = sup.step(DT, 200.0, 20.0, 20.0, 0.0, age)
    assert d.accel_cmd_mps2 == pytest.approx(-CFG.fallback_decel_mps2)


def test_mode_priorities():
    # a collision the valid kinematic inputs show coming is braked for, whatever else is wrong
    assert next_mode(Mode.NOMINAL, False, 0.0, True, 0.0, CFG) == Mode.OVERRIDE
    assert next_mode(Mode.NOMINAL, False, 0.0, False, 0.0, CFG) == Mode.FAULT
    assert next_mode(Mode.OVERRIDE, False, 0.0, False, 0.0, CFG) == Mode.OVERRIDE  # held
    assert next_mode(Mode.FALLBACK, True, 9.0, True, 0.0, CFG) == Mode.OVERRIDE
    assert next_mode(Mode.OVERRIDE, True, 9.0, False, 0.0, CFG) == Mode.OVERRIDE
    assert next_mode(Mode.OVERRIDE, True, 9.0, False, 5.0, CFG) == Mode.FALLBACK


def test_config_refuses_inconsistent_decelerations():
    with pytest.raises(ConfigError, match='must be at least'):
        replace(CFG, emergency_decel_mps2=1.0, fallback_decel_mps2=2.0)


GEARS = replace(CFG, gear_gains_nominal=(2.0e-3, 1.0e-3))


def test_torque_domain_uses_the_calibrated_gain_of_the_gear():
    sup = Supervisor(GEARS)
    for _ in range(400):  # far from the lead, steady request: the limits are not active
        d = sup.command(DT, 200.0, 20.0, 20.0, 500.0, 0.0, gear=2)
    assert d.mode == Mode.NOMINAL and d.torque_nm == pytest.approx(500.0)
    assert d.accel_cmd_mps2 == pytest.approx(0.5)
    d = sup.command(DT, 200.0, 20.0, 20.0, 500.0, 0.0, gear=1)  # same request, gear 1: b doubles
    assert d.accel_cmd_mps2 == pytest.approx(0.5 + GEARS.jerk_max_mps3 * DT)  # jerk-limited
    assert d.torque_nm == pytest.approx(d.accel_cmd_mps2 / 2.0e-3)


def test_emergency_braking_torque_and_unknown_gear_fault():
    sup = Supervisor(GEARS)
    d = sup.command(DT, 20.0, 25.0, 10.0, 800.0, 0.0, gear=2)
    # full braking authority at once, not the torque a model of the vehicle says it needs
    assert d.mode == Mode.OVERRIDE and d.torque_nm == GEARS.torque_min_nm
    assert 'full braking' in d.reason and d.warning and d.takeover
    d = Supervisor(replace(GEARS, staged_response=False)).command(DT, 20.0, 25.0, 10.0, 800.0,
                                                                  0.0, gear=2)
    assert d.mode == Mode.OVERRIDE and 'safe gap' in d.reason  # the margin response
    d = Supervisor(GEARS).command(DT, 200.0, 20.0, 25.0, 800.0, 0.0, gear=3)
    assert d.mode == Mode.FAULT and 'gear=3' in d.reason


def test_a_missing_request_holds_the_last_command_until_the_watchdog():
    sup = Supervisor(CFG)
    for _ in range(400):
        held = sup.command(DT, 200.0, 20.0, 20.0, 1000.0, 0.0)
    d = sup.command(DT, 200.0, 20.0, 20.0, None, 0.05)
    assert d.mode == Mode.NOMINAL and d.torque_nm == held.torque_nm
    d = sup.command(DT, 200.0, 20.0, 20.0, None, CFG.watchdog_timeout_s + DT)
    assert d.mode == Mode.FALLBACK and d.transition and 'no command' in d.reason
    assert d.torque_nm < held.torque_nm


def test_safe_gap_counts_the_reaction_delay_and_a_harder_braking_lead():
    tau, a_up = CFG.reaction_time_s, CFG.accel_max_mps2
    v_brake = 20.0 + a_up * tau
    d_ego = 20.0 * tau + 0.5 * a_up * tau ** 2 + v_brake ** 2 / (2 * 4.0)
    assert safe_gap(CFG, 20.0, 20.0, 4.0, 4.0) == pytest.approx(
        5 + 10 + d_ego - 400 / 8.0)  # equal speeds: only what the delay costs
    assert safe_gap(CFG, 20.0, 20.0, 4.0, 8.0) == pytest.approx(5 + 10 + d_ego - 400 / 16.0)
    assert safe_gap(CFG, 20.0, 20.0, 4.0, 8.0) > safe_gap(CFG, 20.0, 20.0, 4.0, 4.0)


@pytest.mark.parametrize('title, gain, grade, expected', [
    ('unladen bound of gear 3, flat', 9.0e-4, 0.0, 9.0e-4 * 1e4 / 2.0),
    ('the same on a 5 % descent', 9.0e-4, -0.05, 4.5 - 9.81 * math.sin(0.05)),
    ('climb helps', 9.0e-4, 0.05, 4.5 + 9.81 * math.sin(0.05)),
    ('gear 1 is capped at brake_decel', 2.16e-3, 0.0, 6.0),
    ('weak brakes on a steep descent: floor', 1.0e-5, -0.15, 0.1),
])
def test_achievable_decel_is_full_braking_of_the_heaviest_admissible_load(title, gain, grade,
                                                                          expected):
    assert achievable_decel(CFG, gain, grade) == pytest.approx(expected), title


def test_a_negative_gap_is_an_emergency_not_a_fault():
    d = Supervisor(CFG).command(DT, -3.0, 10.0, 5.0, 100.0, 0.0)
    assert d.mode == Mode.OVERRIDE and d.torque_nm == CFG.torque_min_nm


def test_a_fault_never_brakes_less_than_the_collision_it_sees_coming():
    # the request is garbage (a fault), but gap and speeds are valid and show a collision
    d = Supervisor(CFG).command(DT, 15.0, 25.0, 5.0, math.nan, 0.0)
    assert d.mode == Mode.OVERRIDE and d.torque_nm == CFG.torque_min_nm
    d = Supervisor(CFG).command(DT, 200.0, 25.0, 25.0, math.nan, 0.0)  # nothing coming
    assert d.mode == Mode.FAULT


def drive_plant(sup, samples, mass_ratio, grade_rad, request=None, age=0.0, v0=25.0):
    """A vehicle whose true gain is the calibration's over ``mass_ratio``; returns the
    accelerations it realised and the decisions."""
    gain = sup.cfg.gear_gains_nominal[0] / mass_ratio
    v, accel, out = v0, math.nan, []
    for k in range(samples):
        d = sup.command(DT if k else 0.0, 300.0, v, v, request, age, 1.0, accel, grade_rad)
        accel = gain * d.torque_nm - 9.81 * math.sin(grade_rad)
        v = max(0.0, v + DT * accel)
        out.append((accel, d))
    return out


@pytest.mark.parametrize('mass_ratio', [1.0, 1.5, 2.0])
@pytest.mark.parametrize('grade_rad', [-0.06, 0.0, 0.06])
def test_fallback_decelerates_as_asked_whatever_the_load_and_grade(mass_ratio, grade_rad):
    sup = Supervisor(CFG)
    out = drive_plant(sup, 400, mass_ratio, grade_rad, request=None,
                      age=CFG.watchdog_timeout_s + DT)
    assert all(d.mode == Mode.FALLBACK for _, d in out)
    # the command is jerk-limited for the lightest vehicle, so a laden one takes longer: 3 s
    settled = [a for a, _ in out[300:]]
    assert max(abs(a + CFG.fallback_decel_mps2) for a in settled) < 0.02
    jerks = [abs(b[0] - a[0]) / DT for a, b in zip(out[1:], out[2:])]
    assert max(jerks) <= CFG.jerk_max_mps3 * 1.01
    # feedforward alone (the loop off) brakes a laden vehicle on a descent by far less
    if mass_ratio == 2.0 and grade_rad < 0:
        alone = drive_plant(Supervisor(replace(CFG, decel_loop_gain_per_s=0.0)), 400,
                            mass_ratio, grade_rad, request=None,
                            age=CFG.watchdog_timeout_s + DT)
        assert -alone[-1][0] < 0.5 * CFG.fallback_decel_mps2


def test_a_request_clipped_at_the_comfort_limit_is_achieved_when_laden():
    sup = Supervisor(CFG)
    request = -8.0 / CFG.gear_gains_nominal[0]  # asks for 8 m/s^2: clipped at 3.5
    out = drive_plant(sup, 400, 2.0, 0.0, request=request)
    assert all(d.mode == Mode.NOMINAL for _, d in out)
    assert out[-1][0] == pytest.approx(-CFG.decel_max_mps2, abs=0.02)
    # a request within the limits is passed as asked: the loop lets go of it without a jump
    out = drive_plant(sup, 300, 2.0, 0.0, request=-1.0 / CFG.gear_gains_nominal[0])
    jumps = [abs(b[0] - a[0]) / DT for a, b in zip(out, out[1:])]
    assert max(jumps) <= CFG.jerk_max_mps3 * 1.01
    assert out[-1][1].torque_nm == pytest.approx(-1.0 / CFG.gear_gains_nominal[0])


# -- the road (issue 22) -----------------------------------------------------------------------
def test_the_achievable_deceleration_is_no_more_than_the_road_carries():
    gain = CFG.gear_gains_nominal[0]
    brakes = gain * -CFG.torque_min_nm / CFG.mass_ratio_max  # 4.5 m/s^2 for the laden bound
    dry = achievable_decel(CFG, gain, 0.0, 0.9)
    assert dry == brakes == achievable_decel(CFG, gain, 0.0)  # dry: the brakes bind, not the road
    for friction in (0.1, 0.3, 0.5):
        for grade in (-0.06, 0.0, 0.06):
            a_e = achievable_decel(CFG, gain, grade, friction)
            expected = min(brakes, CFG.friction_use_share * friction * 9.81 * math.cos(grade)
                           ) + 9.81 * math.sin(grade)
            assert a_e == pytest.approx(max(expected, 0.1)), (friction, grade)
    # the margin on ice is the longer one
    assert safe_gap(CFG, 20.0, 0.0, achievable_decel(CFG, gain, 0.0, 0.1)) > 150.0


@pytest.mark.parametrize('bad', [math.nan, math.inf, -0.2, 0.0, 3.0])
def test_an_invalid_road_report_is_a_snowy_road_for_the_margin_not_a_fault(bad):
    sup = Supervisor(CFG)
    d = sup.command(DT, 200.0, 20.0, 20.0, 0.0, 0.0, 1.0, 0.0, 0.0, bad)
    assert d.mode == Mode.NOMINAL and d.friction == CFG.friction_fallback
    assert d.brake_decel_mps2 == pytest.approx(CFG.friction_use_share * CFG.friction_fallback
                                               * 9.81)


def test_a_road_report_of_dry_on_ice_is_found_out_by_the_first_emergency_braking():
    """The report says 0.9; the vehicle decelerates at 1 m/s^2 at full braking.  Once full
    braking has settled, the margin counts on what was measured, for the rest of the emergency,
    and the override is not released on the report's word."""
    sup = Supervisor(CFG)
    v, gap, decels = 20.0, 30.0, []
    for k in range(150):
        d = sup.command(DT if k else 0.0, gap, v, 0.0, 0.0, 0.0, 1.0,
                        -1.0 if k else 0.0, 0.0, 0.9)
        decels.append(d.brake_decel_mps2)
        v = max(0.0, v - DT * 1.0)
        gap -= DT * v
    assert decels[0] == achievable_decel(CFG, CFG.gear_gains_nominal[0], 0.0)  # the report's
    assert d.mode == Mode.OVERRIDE
    assert decels[-1] == pytest.approx(1.0)  # measured, not reported
    assert d.safe_gap_m > safe_gap(CFG, v, 0.0, decels[0])


def test_controlled_decelerations_ask_no_more_than_the_reported_road():
    sup = Supervisor(CFG)
    request = -8.0 / CFG.gear_gains_nominal[0]
    for k in range(400):  # NOMINAL, the request clipped at the comfort limit and the road
        d = sup.command(DT if k else 0.0, 300.0, 20.0, 20.0, request, 0.0, 1.0, math.nan,
                        0.0, 0.15)
    assert d.mode == Mode.NOMINAL
    assert -d.accel_cmd_mps2 <= 0.15 * 9.81 + 1e-9


@pytest.mark.parametrize('mass_ratio', [1.0, 1.5, 2.0])
def test_the_jerk_limit_holds_for_the_vehicle_as_it_is(mass_ratio):
    """A comfort braking's onset ramps at the jerk limit in the model's terms; the response
    learned from that ramp takes the limit to the vehicle's own terms: a laden truck reached
    3.5 m/s^2 at half the limit (a partial braking in the ordinary sweep, drive 872)."""
    request = -8.0 / CFG.gear_gains_nominal[0]  # clipped at the comfort limit, 3.5 m/s^2

    def onset(cfg):
        out = drive_plant(Supervisor(cfg), 500, mass_ratio, 0.0, request=request)
        assert all(d.mode == Mode.NOMINAL for _, d in out)
        accel = [a for a, _ in out]
        reached = next(k for k, a in enumerate(accel) if a <= -0.97 * CFG.decel_max_mps2) * DT
        second = int(round(1.0 / DT))  # ISO 15622's jerk: averaged over 1 s
        jerk = max(abs(accel[k + second] - accel[k]) for k in range(1, len(accel) - second))
        return reached, jerk

    reached, jerk = onset(CFG)
    assert jerk <= CFG.jerk_max_mps3 * 1.02  # never beyond the limit, laden or not
    unladen = 0.97 * CFG.decel_max_mps2 / CFG.jerk_max_mps3
    if mass_ratio == 1.0:
        assert reached == pytest.approx(unladen, abs=0.05)
    else:  # the model's terms alone take mass_ratio times as long; learned, far less
        alone, jerk_alone = onset(replace(CFG, ramp_response_window_s=0.0))
        assert jerk_alone == pytest.approx(CFG.jerk_max_mps3 / mass_ratio, rel=0.02)
        assert alone >= 0.95 * mass_ratio * unladen
        assert reached <= unladen + CFG.dead_time_s + 2 * CFG.ramp_response_window_s
