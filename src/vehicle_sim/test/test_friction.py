"""Tyre-road friction in the plant (pure cores, no ROS): the road limits what the tyres carry."""

import math

import numpy as np
import pytest

from acc_common.config import ConfigError, read_yaml
from acc_common.road import accel_range, tyre_limits
from vehicle_sim.plant import WorldSim
from vehicle_sim.preventability import reference_drive
from vehicle_sim.scenario import (DRY_FRICTION, load_scenario, member, scenario_from_dict,
                                  scenario_path)
from vehicle_sim.families import batch_scenario

G = 9.81


def truck(friction=DRY_FRICTION, grade=0.0, payload=0.0, v0=25.0, share=0.6, extra=None):
    """The shipped 12.5 t truck with a lead far ahead (nothing to hit)."""
    data = {
        'name': 'truck', 'dt_s': 0.01, 'duration_s': 60.0,
        'lead': {'x0_m': 5000.0, 'v0_mps': 30.0},
        'ego': {'x0_m': 0.0, 'v0_mps': v0},
        'road': {'grade_rad': grade, 'a0_mps2': 0.08, 'a1_per_s': 0.005, 'a2_per_m': 0.0004,
                 'friction': friction},
        'powertrain': {'mass_kg': 12500.0, 'payload_kg': payload, 'wheel_radius_m': 0.32,
                       'efficiency': 0.9, 'gear_ratios': [9.6, 6.4, 4.0],
                       'upshift_mps': [7.0, 14.0], 'downshift_mps': [5.0, 12.0],
                       'torque_min_nm': -10000.0, 'torque_max_nm': 2500.0,
                       'drive_axle_load_share': share}}
    data.update(extra or {})
    return scenario_from_dict(data)


def tyre_accel(obs, sc):
    """The tyre force per unit mass the plant passed over the last interval."""
    v_prev = obs.v_ego - obs.accel_ego * sc.dt_s  # the stop clamp is not reached here
    return (obs.accel_ego + sc.a0_mps2 + obs.a1_per_s * v_prev + obs.a2_per_m * v_prev ** 2
            + G * np.sin(obs.grade_rad))


@pytest.mark.parametrize('friction', [0.1, 0.3, 0.5, 0.9, 1.2])
@pytest.mark.parametrize('grade', [-0.1, 0.0, 0.1])
@pytest.mark.parametrize('payload', [0.0, 12500.0])
def test_full_braking_never_exceeds_what_the_road_allows(friction, grade, payload):
    sc = truck(friction, grade, payload)
    world = WorldSim(sc)
    limit = friction * G * math.cos(grade)
    gears = set()
    while world.v_ego > 0.5 and not world.finished:  # on ice downhill it never stops
        world.advance(sc.torque_min_nm)
        obs = world.observe()
        gears.add(int(obs.gear))
        if obs.v_ego > 0.0:
            assert -tyre_accel(obs, sc) <= limit * (1 + 1e-9)
            # what the vehicle decelerates with: the tyres, the road load and the slope
            assert -obs.accel_ego <= limit + 0.08 + 0.005 * 25 + 0.0004 * 625 + G * math.sin(
                grade) + 1e-9
    if world.v_ego <= 0.5:
        assert len(gears) >= 2  # the stop went through the gearbox's downshifts
    else:  # physics: the slope pulls harder than the icy road can hold
        assert G * math.sin(-grade) > 0.9 * limit


@pytest.mark.parametrize('friction', [0.1, 0.4, 0.9])
@pytest.mark.parametrize('grade', [-0.08, 0.0, 0.1])
def test_propulsion_is_limited_to_the_driven_axle(friction, grade):
    sc = truck(friction, grade, 12500.0, v0=2.0)
    world = WorldSim(sc)
    limit = 0.6 * friction * G * math.cos(grade)
    for _ in range(200):
        world.advance(sc.torque_max_nm)
        obs = world.observe()
        assert tyre_accel(obs, sc) <= limit * (1 + 1e-9) or obs.v_ego == 0.0
        assert 0.0 <= obs.friction_used <= 1.0


def test_a_laden_truck_on_ice_cannot_climb_a_steep_grade_and_on_a_dry_road_it_can():
    """Physics, not a stack failure: 0.6 x 0.1 x g < g sin(0.1)."""
    icy = WorldSim(truck(0.1, 0.1, 12500.0, v0=0.0))
    dry = WorldSim(truck(0.9, 0.1, 12500.0, v0=0.0))
    for _ in range(300):
        icy.advance(2500.0)
        dry.advance(2500.0)
    assert icy.v_ego == 0.0 and icy.observe().friction_used == pytest.approx(1.0)
    assert dry.v_ego > 1.0
    lo, hi = accel_range(tyre_limits(0.1, 0.1, G, 0.6), 0.1, G)
    assert hi == 0.0 and lo < -1.0  # the law every controller uses says so too


def test_the_lessons_reference_drive_never_reaches_the_roads_limit():
    from acc_studies.closed_loop import simulate
    series = simulate(load_scenario('reference'))
    assert np.all(series['friction_true'] == DRY_FRICTION)
    assert np.nanmax(series['friction_used']) < 0.5  # it binds nowhere: the listing holds


def test_a_friction_step_during_braking_takes_effect_at_its_sample():
    sc = truck({'type': 'steps', 'initial': 0.9, 'steps': [[1.0, 0.2]]})
    world = WorldSim(sc)
    decel = []
    for _ in range(200):
        world.advance(sc.torque_min_nm)
        decel.append(-world.observe().accel_ego)
    assert decel[50] > 5.0 and decel[150] < 0.2 * G + 0.5


def test_the_observation_reports_friction_and_its_use():
    sc = truck(0.3)
    world = WorldSim(sc)
    world.advance(sc.torque_min_nm)
    obs = world.observe()
    assert obs.friction == 0.3 and obs.friction_used == pytest.approx(1.0)
    assert world.measure().friction == 0.3  # the road-condition input, without faults


def test_the_road_condition_sensor_takes_the_fault_models():
    sc = truck(0.3, extra={'sensors': {'road_friction': {'bias': 0.5}}})
    assert WorldSim(sc).measure().friction == pytest.approx(0.8)


def test_preventability_brakes_on_the_same_road():
    """The reference brakes with the same plant: a stopped vehicle 40 m ahead of a truck at
    20 m/s is avoided on a dry road (about 33 m to stop after 0.5 s) and hit on ice."""
    def approach(friction):
        return truck(friction, extra={'lead': {'x0_m': 40.0 + 4.8, 'v0_mps': 0.0},
                                      'ego': {'x0_m': 0.0, 'v0_mps': 20.0}})
    dry, icy = reference_drive(approach(0.9)), reference_drive(approach(0.1))
    assert bool(dry.preventable) and not bool(icy.preventable)
    assert float(dry.margin_m) > 3.0


@pytest.mark.parametrize('bad', [0.0, -0.1, 2.0, {'type': 'steps', 'initial': 0.5,
                                                  'steps': [[3.0, 0.01]]}])
def test_a_friction_outside_its_range_is_refused_with_its_time(bad):
    with pytest.raises(ConfigError, match='road.friction'):
        truck(bad)


def test_friction_per_member_of_a_batch():
    base = read_yaml(scenario_path('truck_brake_laden_flat'), 'scenario')
    sc = batch_scenario('lead_braking', base,
                        {'speed_mps': np.array([20.0, 20.0]), 'headway_s': 1.4,
                         'decel_mps2': 6.0, 'brake_at_s': 2.0,
                         'road.friction': np.array([0.9, 0.2])})
    world = WorldSim(sc)
    assert world.observe().friction.tolist() == [0.9, 0.2]
    assert member(sc, 1).friction(0.0) == 0.2
