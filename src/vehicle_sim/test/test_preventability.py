"""Collisions in the plant and the preventability reference (pure cores, no ROS)."""

import math

import numpy as np
import pytest

from acc_common.config import ConfigError
from vehicle_sim.plant import WorldSim
from vehicle_sim.preventability import (NotJudgeable, ReferenceDriver, collision_line, judge,
                                        reference_drive)
from vehicle_sim.scenario import load_scenario, scenario_from_dict

B = 1.0e-3      # gain [m/s^2 per N m]
T_MIN = -6000.0  # full braking: 6 m/s^2 with this gain


def braking_scenario(gap0=40.0, v0=20.0, lead_decel=8.0, at=2.0, torque_min=T_MIN,
                     duration=20.0, length=4.8):
    """No road load, flat, constant gain: the reference's stop has a closed form."""
    return scenario_from_dict({
        'name': 'analytic', 'dt_s': 0.01, 'duration_s': duration,
        'lead': {'x0_m': gap0 + length, 'v0_mps': v0, 'length_m': length,
                 'accel_mps2': {'type': 'piecewise', 'default': 0.0,
                                'segments': [[at, duration, -lead_decel]]}},
        'ego': {'x0_m': 0.0, 'v0_mps': v0},
        'road': {'grade_rad': 0.0, 'a0_mps2': 0.0, 'a1_per_s': 0.0, 'a2_per_m': 0.0},
        'powertrain': {'gain': B, 'torque_min_nm': torque_min, 'torque_max_nm': 2500.0}})


def analytic_margin(gap0, v0, lead_decel, tau, rise, a_b):
    """Gap left when both are at rest: the lead's stop against the reference's (hold for tau,
    a linear ramp to a_b over rise, full braking to rest)."""
    d_lead = v0 * v0 / (2 * lead_decel)
    v_ramp = v0 - a_b * rise / 2
    d_ego = v0 * tau + v0 * rise - a_b * rise * rise / 6 + v_ramp * v_ramp / (2 * a_b)
    return gap0 + d_lead - d_ego


@pytest.mark.parametrize('tau, rise', [(0.5, 0.3), (1.0, 0.0), (0.2, 0.6)])
def test_the_reference_stops_as_the_closed_form_says(tau, rise):
    sc = braking_scenario()
    r = reference_drive(sc, ReferenceDriver(reaction_time_s=tau, brake_rise_time_s=rise))
    expected = analytic_margin(40.0, 20.0, 8.0, tau, rise, -B * T_MIN)
    assert bool(r.preventable) and r.hazard_s == pytest.approx(2.0, abs=0.011)
    assert r.brake_s == pytest.approx(2.0 + tau, abs=0.011)
    # semi-implicit Euler at 10 ms: within a few centimetres of the continuous answer
    assert float(r.margin_m) == pytest.approx(expected, abs=0.25)


def test_a_late_reference_collides_and_the_drive_is_not_preventable():
    sc = braking_scenario(gap0=10.0)
    r = reference_drive(sc, ReferenceDriver(reaction_time_s=1.5))
    assert not bool(r.preventable) and float(r.margin_m) == 0.0
    assert math.isfinite(float(r.collision_s)) and r.collision_s > r.brake_s


def test_arrays_of_references_equal_one_at_a_time():
    sc = braking_scenario(gap0=15.0)
    taus = np.array([0.2, 0.5, 0.8, 1.2])
    rises = np.array([[0.0], [0.4]])
    batch = reference_drive(sc, reaction_time_s=taus, brake_rise_time_s=rises)
    assert batch.margin_m.shape == (2, 4)
    for i, rise in enumerate(rises[:, 0]):
        for j, tau in enumerate(taus):
            one = reference_drive(sc, ReferenceDriver(reaction_time_s=tau,
                                                      brake_rise_time_s=rise))
            assert batch.margin_m[i, j] == pytest.approx(float(one.margin_m), abs=1e-9)
            assert bool(batch.preventable[i, j]) == bool(one.preventable)
    assert np.any(batch.preventable) and not np.all(batch.preventable), 'the sweep crosses'


def test_hazards_lead_braking_cut_in_and_time_to_collision():
    assert reference_drive(load_scenario('cut_in')).hazard_s == pytest.approx(10.0)
    # a stationary lead far ahead: no braking to see, the time to collision is the hazard
    sc = braking_scenario(gap0=200.0, lead_decel=0.0)
    slow = scenario_from_dict({**_as_dict(sc), 'lead': {'x0_m': 204.8, 'v0_mps': 0.0}})
    r = reference_drive(slow, ReferenceDriver(hazard_ttc_s=4.0))
    assert r.hazard_s == pytest.approx(200.0 / 20.0 - 4.0, abs=0.02)
    assert bool(r.preventable)
    # a cruise with nothing happening has no hazard and never brakes
    calm = reference_drive(load_scenario('climb_descent'))
    assert math.isnan(float(calm.hazard_s)) and math.isnan(float(calm.brake_s))


def _as_dict(sc):
    return {'name': sc.name, 'dt_s': sc.dt_s, 'duration_s': sc.duration_s,
            'ego': {'x0_m': 0.0, 'v0_mps': sc.ego_v0_mps},
            'road': {'grade_rad': 0.0, 'a0_mps2': 0.0, 'a1_per_s': 0.0, 'a2_per_m': 0.0},
            'powertrain': {'gain': B, 'torque_min_nm': T_MIN, 'torque_max_nm': 2500.0}}


def test_without_an_actuator_range_a_drive_cannot_be_judged():
    sc = braking_scenario(torque_min=0.0)
    sc = type(sc)(**{**sc.__dict__, 'torque_min_nm': -math.inf})
    with pytest.raises(NotJudgeable, match='no actuator range'):
        reference_drive(sc)
    figures = judge(sc)
    assert figures['preventable'] is None and 'actuator range' in figures['preventability_note']


def test_the_same_plant_brakes_a_laden_truck_less():
    unladen = judge(load_scenario('truck_brake_unladen_flat'))
    laden = judge(load_scenario('truck_brake_laden_flat'))
    assert unladen['preventable'] and laden['preventable']
    assert laden['reference_margin_m'] < unladen['reference_margin_m'] - 10.0


def test_contact_stops_the_ego_at_the_lead_and_ends_the_drive():
    sc = braking_scenario(gap0=5.0, lead_decel=8.0, at=0.0)
    world = WorldSim(sc)
    while not world.finished:
        world.advance(np.asarray(0.0))  # no braking at all
    obs = world.observe()
    assert bool(world.collided) and world.k < sc.sample_count
    assert obs.gap_m == pytest.approx(0.0, abs=1e-9) and obs.v_ego == obs.v_lead
    assert obs.collision_speed_mps > 0.0 and obs.t == pytest.approx(float(world.collision_t))


def test_a_batch_goes_on_for_the_members_that_did_not_collide():
    sc = braking_scenario(gap0=5.0, lead_decel=4.0, at=0.0, duration=3.0)
    world = WorldSim(sc, batch_shape=(2,))
    while not world.finished:
        world.advance(np.array([0.0, T_MIN]))  # the second brakes fully
    assert world.k == sc.sample_count, 'not every member collided: the drive ran to its end'
    assert list(world.collided) == [True, False]
    gap = world.observe().gap_m
    assert gap[0] == pytest.approx(0.0, abs=1e-9) and gap[1] > 0.0


def test_a_scenario_starting_in_contact_is_refused():
    with pytest.raises(ConfigError, match='positive gap'):
        braking_scenario(gap0=-1.0)


def test_collision_line_says_whether_it_was_preventable():
    line = collision_line({'t_s': 12.5, 'relative_speed_mps': 4.25},
                          {'preventable': True, 'reference_margin_m': 9.5})
    assert line == ('COLLISION at t = 12.50 s, relative speed 4.25 m/s in a preventable drive '
                    '(the reference stops with 9.50 m to spare)')
    assert 'not preventable' in collision_line({'t_s': 1.0, 'relative_speed_mps': 1.0},
                                               {'preventable': False})


def test_the_comfort_reference_says_where_ordinary_braking_was_enough():
    """Braking within ISO 15622 (3.5 m/s^2 above 20 m/s, 2.5 m/s^3) from the hazard: a lead
    braking at 2 m/s^2 40 m ahead leaves room for it; one braking at 8 m/s^2 does not."""
    from vehicle_sim.preventability import comfort_decel, comfort_drive
    assert comfort_decel(25.0) == 3.5 and comfort_decel(2.0) == 5.0
    mild = comfort_drive(braking_scenario(gap0=40.0, v0=20.0, lead_decel=2.0, at=1.0))
    hard = comfort_drive(braking_scenario(gap0=40.0, v0=25.0, lead_decel=8.0, at=1.0))
    assert float(mild) >= 2.0 and float(hard) == 0.0
    # a batch of lead decelerations at once, each its own reference
    both = comfort_drive(braking_scenario(gap0=40.0, v0=20.0, lead_decel=np.array([2.0, 9.0]),
                                          at=1.0))
    assert both[0] == pytest.approx(float(mild)) and both[1] < 2.0


def test_the_comfort_reference_uses_no_more_than_its_share_of_the_grip():
    """On ice (mu 0.15) a lead braking as hard as the road carries: braking at the road's limit
    (ABS) would keep 2 m, but that is emergency braking; comfort braking at 0.75 of the grip
    does not keep them, so a full braking there is not needless.  On a dry road the ISO figure
    (3.5 m/s^2, 40 % of the grip) binds first and the share changes nothing."""
    from vehicle_sim.preventability import comfort_drive
    icy = scenario_from_dict({
        'name': 'icy', 'dt_s': 0.01, 'duration_s': 20.0,
        'lead': {'x0_m': 34.8, 'v0_mps': 15.0, 'length_m': 4.8,
                 'accel_mps2': {'type': 'piecewise', 'default': 0.0,
                                'segments': [[1.0, 20.0, -8.0]]}},
        'ego': {'x0_m': 0.0, 'v0_mps': 15.0},
        'road': {'grade_rad': 0.0, 'a0_mps2': 0.0, 'a1_per_s': 0.0, 'a2_per_m': 0.0,
                 'friction': 0.15},
        'powertrain': {'gain': B, 'torque_min_nm': T_MIN, 'torque_max_nm': 2500.0}})
    full_grip = comfort_drive(icy, ReferenceDriver(comfort_friction_share=1.0))
    comfort = comfort_drive(icy, ReferenceDriver())
    assert float(full_grip) >= 2.0 > float(comfort)
    dry = braking_scenario(gap0=40.0, v0=20.0, lead_decel=2.0, at=1.0)
    assert float(comfort_drive(dry)) == float(comfort_drive(
        dry, ReferenceDriver(comfort_friction_share=1.0)))
