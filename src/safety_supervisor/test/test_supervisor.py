"""The supervisor core: margin, hysteresis, limits, validity, watchdog (lesson section 6.2)."""

import math

import pytest

from acc_common.config import ConfigError, replace
from safety_supervisor.supervisor import (Mode, Supervisor, SupervisorConfig, next_mode,
                                          safe_gap, time_to_collision)

CFG = SupervisorConfig()
DT = 0.01


def test_safe_gap_formula():
    # s0 + h v + (v^2 - vL^2) / (2 a): 5 + 0.5*25 + (625 - 100) / 12
    assert safe_gap(CFG, 25.0, 10.0) == pytest.approx(5 + 12.5 + 525 / 12)
    assert safe_gap(CFG, 10.0, 25.0) == pytest.approx(5 + 5.0)  # opening: no closing term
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
        d = sup.step(DT, s_safe + 3.0, 10.0, 10.0, 1.0, 0.0)
    assert d.mode == Mode.NOMINAL


def test_jerk_and_acceleration_limits_in_nominal():
    sup = Supervisor(CFG)
    d = sup.step(DT, 200.0, 20.0, 25.0, 5.0, 0.0)
    assert d.accel_cmd_mps2 == pytest.approx(CFG.jerk_max_mps3 * DT)
    for _ in range(500):
        d = sup.step(DT, 200.0, 20.0, 25.0, 5.0, 0.0)
    assert d.accel_cmd_mps2 == pytest.approx(CFG.accel_max_mps2)


@pytest.mark.parametrize('title, gap, v, v_lead, accel_request', [
    ('NaN gap', math.nan, 20.0, 20.0, 0.0),
    ('negative speed', 50.0, -3.0, 20.0, 0.0),
    ('gap out of range', 1e6, 20.0, 20.0, 0.0),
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
    assert next_mode(Mode.NOMINAL, False, 0.0, True, 0.0, CFG) == Mode.FAULT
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
        d = sup.command(DT, 200.0, 20.0, 25.0, 500.0, 0.0, gear=2)
    assert d.mode == Mode.NOMINAL and d.torque_nm == pytest.approx(500.0)
    assert d.accel_cmd_mps2 == pytest.approx(0.5)
    d = sup.command(DT, 200.0, 20.0, 25.0, 500.0, 0.0, gear=1)  # same request, gear 1: b doubles
    assert d.accel_cmd_mps2 == pytest.approx(0.5 + GEARS.jerk_max_mps3 * DT)  # jerk-limited
    assert d.torque_nm == pytest.approx(d.accel_cmd_mps2 / 2.0e-3)


def test_emergency_braking_torque_and_unknown_gear_fault():
    sup = Supervisor(GEARS)
    d = sup.command(DT, 20.0, 25.0, 10.0, 800.0, 0.0, gear=2)
    assert d.mode == Mode.OVERRIDE and d.torque_nm == pytest.approx(-6.0 / 1.0e-3)
    assert 'safe gap' in d.reason
    d = Supervisor(GEARS).command(DT, 200.0, 20.0, 25.0, 800.0, 0.0, gear=3)
    assert d.mode == Mode.FAULT and 'gear=3' in d.reason


def test_a_missing_request_holds_the_last_command_until_the_watchdog():
    sup = Supervisor(CFG)
    for _ in range(400):
        held = sup.command(DT, 200.0, 20.0, 25.0, 1000.0, 0.0)
    d = sup.command(DT, 200.0, 20.0, 25.0, None, 0.05)
    assert d.mode == Mode.NOMINAL and d.torque_nm == held.torque_nm
    d = sup.command(DT, 200.0, 20.0, 25.0, None, CFG.watchdog_timeout_s + DT)
    assert d.mode == Mode.FALLBACK and d.transition and 'no command' in d.reason
    assert d.torque_nm < held.torque_nm
