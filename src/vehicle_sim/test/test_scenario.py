"""Scenario files and the plant core."""

import numpy as np
import pytest

from acc_common.config import ConfigError
from vehicle_sim.dynamics import ego_step
from vehicle_sim.plant import WorldSim
from vehicle_sim.scenario import available_scenarios, load_scenario, scenario_from_dict


def test_reference_scenario_has_the_listing_numbers():
    sc = load_scenario('reference')
    assert (sc.dt_s, sc.duration_s, sc.sample_count, sc.dt_ns) == (0.01, 80.0, 8001, 10_000_000)
    assert (sc.lead_x0_m, sc.lead_v0_mps, sc.lead_v_min_mps) == (45.0, 24.0, 5.0)
    assert (sc.ego_x0_m, sc.ego_v0_mps) == (0.0, 20.0)
    assert (sc.a0_mps2, sc.a1_per_s, sc.a2_per_m, sc.gravity_mps2) == (0.08, 0.005, 4e-4, 9.81)
    t = np.array([0.0, 19.99, 20.0, 23.99, 24.0, 40.0, 45.99, 46.0, 60.0, 63.99, 64.0])
    assert sc.lead_accel(t).tolist() == [0, 0, -1.5, -1.5, 0, 1, 1, 0, -1, -1, 0]
    assert sc.gain(np.array([0.0, 44.99, 45.0, 80.0])).tolist() == [9e-4, 9e-4, 7.2e-4, 7.2e-4]
    assert float(sc.grade(10.0)) == pytest.approx(0.03 * np.sin(0.8))
    assert 'reference' in available_scenarios()


def test_lead_is_advanced_before_the_first_observation():
    obs = WorldSim(load_scenario('reference')).observe()
    assert obs.x_lead == pytest.approx(45.24) and obs.v_lead == 24.0 and obs.stamp_ns == 0


def test_stop_clamp_reports_the_realised_acceleration():
    step = ego_step(0.0, 0.05, -10.0, 0.01)
    assert step.v == 0.0 and step.accel == pytest.approx(-5.0)


@pytest.mark.parametrize('edit, match', [
    (lambda d: d.update(dt_s=0.0), 'dt_s'),
    (lambda d: d['road'].update(a0_mps2='x'), 'a0_mps2'),
    (lambda d: d.update(typo=1), 'unknown keys'),
    (lambda d: d['lead'].update(x0_m=-5.0), 'must start ahead'),
    (lambda d: d['powertrain'].update(gain={'type': 'wobble'}), 'unknown profile type'),
    (lambda d: d['lead'].update(accel_mps2={'type': 'piecewise', 'segments': [[5, 1, 0]]}),
     'before it starts'),
])
def test_bad_scenarios_are_refused_with_a_reason(edit, match):
    data = {'dt_s': 0.01, 'duration_s': 1.0, 'lead': {'x0_m': 30.0, 'v0_mps': 20.0},
            'ego': {'v0_mps': 20.0}, 'road': {'a0_mps2': 0.0, 'a1_per_s': 0.0, 'a2_per_m': 0.0},
            'powertrain': {'gain': 9e-4}}
    scenario_from_dict(data)
    edit(data)
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict(data)


def test_unknown_scenario_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match='reference'):
        load_scenario('no_such_scenario')


GEARBOX = {'name': 'g', 'dt_s': 0.01, 'duration_s': 10.0,
           'lead': {'x0_m': 50.0, 'v0_mps': 10.0}, 'ego': {'v0_mps': 10.0},
           'road': {'a0_mps2': 0.08, 'a1_per_s': 0.005, 'a2_per_m': 0.0004},
           'powertrain': {'mass_kg': 12500.0, 'wheel_radius_m': 0.32, 'efficiency': 0.9,
                          'gear_ratios': [9.6, 6.4, 4.0], 'upshift_mps': [7.0, 14.0],
                          'downshift_mps': [5.0, 12.0],
                          'payload_kg': {'type': 'steps', 'initial': 0.0,
                                         'steps': [[5.0, 12500.0]]}}}


def test_gearbox_schedule_has_hysteresis_and_one_shift_per_sample():
    box = scenario_from_dict(GEARBOX).gearbox
    assert box.initial_gear(np.array([0.0, 6.9, 7.1, 13.0, 20.0])).tolist() == [1, 1, 2, 2, 3]
    # between downshift and upshift speeds the gear stays, whichever it is
    assert box.shift(np.array([1, 2]), 6.0).tolist() == [1, 2]
    assert box.shift(np.array([1, 2, 3]), np.array([7.5, 4.5, 11.0])).tolist() == [2, 1, 2]
    assert box.shift(1, 30.0) == 2  # one gear at a time
    assert box.gain(3, 12500.0) == pytest.approx(0.9 * 4.0 / (12500.0 * 0.32))


def test_payload_scales_gain_and_speed_dependent_road_load():
    world = WorldSim(scenario_from_dict(GEARBOX))
    before = world.observe()
    while world.t < 5.0:
        world.advance(0.0)
    after = world.observe()
    assert before.gear == 2 and before.mass_kg == 12500.0 and after.mass_kg == 25000.0
    assert after.gain == pytest.approx(0.9 * 6.4 / (25000.0 * 0.32))
    assert (after.a1_per_s, after.a2_per_m) == pytest.approx((0.0025, 0.0002))


def test_actuator_range_and_applied_torque():
    sc = scenario_from_dict({**GEARBOX, 'powertrain': {**GEARBOX['powertrain'],
                                                       'torque_max_nm': 1000.0}})
    world = WorldSim(sc)
    world.advance(5000.0)
    assert world.observe().torque_applied == 1000.0


def test_cut_in_halves_the_gap_and_sets_the_new_lead_speed():
    sc = scenario_from_dict({**GEARBOX, 'lead': {'x0_m': 50.0, 'v0_mps': 10.0, 'cut_in': {
        'at_s': 1.0, 'gap_fraction': 0.5, 'v_mps': 8.0}}})
    world = WorldSim(sc)
    while world.k < 99:  # the sample before the cut-in
        world.advance(300.0)
    gap_before = float(world.x_lead - world.x_ego - 4.8)
    world.advance(300.0)
    obs = world.observe()
    assert obs.v_lead == 8.0
    assert float(obs.x_lead - obs.x_ego - 4.8) == pytest.approx(0.5 * gap_before, abs=0.3)


@pytest.mark.parametrize('change, match', [
    ({'powertrain': {**GEARBOX['powertrain'], 'gain': 9e-4}}, 'excludes the gearbox keys'),
    ({'powertrain': {**GEARBOX['powertrain'], 'downshift_mps': [7.5, 12.0]}}, 'hysteresis'),
    ({'powertrain': {**GEARBOX['powertrain'], 'gear_ratios': [4.0, 6.4, 9.6]}}, 'decrease'),
    ({'powertrain': {'mass_kg': 1000.0}}, 'the gearbox needs'),
    ({'faults': [{'at_s': 1.0, 'node': 'adaptive_inner', 'action': 'explode'}]}, 'not one of'),
    ({'road': {**GEARBOX['road'], 'grade_rad': {'type': 'linear', 'points': [[2, 0], [1, 0]]}}},
     'must increase'),
])
def test_bad_gearbox_and_events_are_refused(change, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict({**GEARBOX, **change})


def test_shipped_section_6_scenarios_load():
    for name in ('lead_brake_stop', 'cut_in', 'stop_and_go', 'climb_descent',
                 'payload_doubling', 'controller_stops'):
        sc = load_scenario(name)
        assert sc.gearbox is not None and sc.gearbox.gear_count == 3, name
    assert load_scenario('controller_stops').faults[0].node == 'adaptive_inner'


@pytest.mark.parametrize('spec', [
    {'type': 'constant', 'value': -0.7},
    {'type': 'piecewise', 'default': 0.1, 'segments': [[1.0, 2.0, -1.5], [1.5, 3.0, 2.0]]},
    {'type': 'steps', 'initial': 9e-4, 'steps': [[1.0, 7.2e-4], [2.5, 8e-4]]},
    {'type': 'linear', 'points': [[0.0, 0.0], [2.0, 0.03]]},
    {'type': 'sine', 'amplitude': 0.03, 'omega_radps': 0.08, 'phase_rad': 0.3, 'offset': 0.01},
    {'type': 'sum', 'terms': [0.2, {'type': 'sine', 'amplitude': 1.0, 'omega_radps': 2.0}]},
], ids=lambda spec: spec['type'])
def test_a_profile_at_one_time_equals_its_value_in_an_array_of_times(spec):
    """One vehicle evaluates its profiles at a float (plain numbers, no array), a sweep at
    arrays of times: the same bits, including at window edges and step times."""
    from vehicle_sim.profiles import profile_from_spec
    profile = profile_from_spec(spec)
    times = np.array([0.0, 0.99, 1.0, 1.5, 1.999, 2.0, 2.5, 2.75, 3.0, 10.0])
    batch = np.asarray(profile(times), dtype=float)
    one = np.array([profile(float(t)) for t in times], dtype=float)
    assert np.array_equal(one, batch)


@pytest.mark.parametrize('actuator', [{'lag_s': 0.2}, {'lag_s': 0.2, 'dead_time_s': 0.05},
                                      {'dead_time_s': 0.05}])
def test_braking_torque_in_flight_is_continuous_at_the_wheel_across_a_downshift(actuator):
    """The service brakes act at the wheels: braking at -2000 N m through a lagging or
    delayed actuator, the 12 m/s downshift (ratio 4.0 -> 6.4) leaves the wheel's torque
    (gain x applied) where the lag had it; before, the lag's state carried the higher gear's
    engine torque into the lower gear, 1.6 times the wheel torque in one sample (the sweeps'
    comfort violations at 12 m/s).  The command itself is the controller's, in the new gear's
    terms once it knows the shift (here it keeps asking for the same wheel torque)."""
    sc = scenario_from_dict({**GEARBOX, 'ego': {'v0_mps': 16.0},
                             'powertrain': {**GEARBOX['powertrain'], 'payload_kg': 0.0},
                             'actuator': actuator})
    world = WorldSim(sc)
    wheel, gears = [], []
    while world.observe().v_ego > 10.0:
        obs = world.observe()
        command = -2000.0 * (4.0 / 6.4 if obs.gear == 2 else 1.0)  # the same wheel torque
        world.advance(command)
        wheel.append(obs.gain * world.torque_applied)  # over [t_k, t_k+1], gear of t_k
        gears.append(obs.gear)
    gears, wheel = np.array(gears), np.array(wheel)
    shift = int(np.argmax(gears == 2))
    assert shift > 0 and gears[shift - 1] == 3
    steady = wheel[shift - 1]
    assert abs(wheel[shift] - steady) <= 0.02 * abs(steady), (wheel[shift - 2:shift + 3])
