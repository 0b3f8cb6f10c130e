"""Scenario families (pure cores): every family builds a valid batch whose members differ as
their parameters say, member i of a batch is the scenario of its own values, and bad values are
refused naming the member."""

import numpy as np
import pytest
import yaml

from acc_common.config import ConfigError
from vehicle_sim.families import FAMILIES, batch_scenario, family_dict, member_dict
from vehicle_sim.plant import WorldSim
from vehicle_sim.scenario import member, scenario_from_dict, scenario_path


def base(name='truck_brake_laden_flat'):
    with open(scenario_path(name), encoding='utf-8') as handle:
        return yaml.safe_load(handle)


def drive_plant(scenario, seconds, torque=0.0):
    """The plant alone, holding speed (its oracle torque) or a fixed torque; truth per sample."""
    world = WorldSim(scenario)
    rows = []
    for _ in range(int(seconds / scenario.dt_s)):
        obs = world.observe()
        rows.append(obs)
        if world.finished:
            break
        world.advance(world.holding_torque() if torque is None else np.full(
            world.batch_shape, torque))
    return rows


def series(rows, name):
    return np.array([getattr(r, name) for r in rows])


def test_every_family_has_a_test_and_its_defaults_build():
    tested = {'lead_braking', 'approach', 'cut_in', 'cut_out', 'stop_and_go', 'grade_step',
              'payload_step', 'gain_step', 'friction_step'}
    assert set(FAMILIES) == tested
    for name in FAMILIES:
        data = family_dict(name, base('reference' if name == 'gain_step' else
                                      'truck_brake_laden_flat'), {})
        assert scenario_from_dict(data).batch_shape == ()


def test_lead_braking_members_brake_as_given():
    decel = np.array([2.0, 5.0, 8.0])
    sc = batch_scenario('lead_braking', base(), {'decel_mps2': decel, 'speed_mps': 20.0,
                                                 'brake_at_s': 1.0}, duration_s=8.0)
    assert sc.batch_shape == (3,)
    rows = drive_plant(sc, 6.0, None)
    v_lead = series(rows, 'v_lead')
    k = int(2.0 / sc.dt_s)
    assert np.allclose((v_lead[k] - v_lead[k + 100]) / 1.0, decel, rtol=1e-9)
    assert np.all(v_lead[-1][1:] == 0.0) and v_lead[-1][0] > 0.0  # 8 m/s^2 stops in 2.5 s


def test_friction_step_members_brake_on_the_road_they_reach():
    """The lead brakes at 6 m/s^2; at 1.5 s the road steps to each member's friction, and the
    lead then brakes no harder than that road carries (mu g on the flat)."""
    friction = np.array([0.9, 0.3, 0.1])
    sc = batch_scenario('friction_step', base(), {
        'speed_mps': 25.0, 'decel_mps2': 6.0, 'brake_at_s': 1.0, 'at_s': 1.5,
        'friction_before': 0.9, 'friction': friction}, duration_s=5.0)
    rows = drive_plant(sc, 4.0, None)
    assert series(rows, 'friction')[100].tolist() == [0.9] * 3  # before the step
    assert series(rows, 'friction')[200].tolist() == friction.tolist()
    decel = -series(rows, 'lead_accel')
    assert np.allclose(decel[120], 6.0)  # braking on the dry road
    assert np.allclose(decel[300], np.minimum(6.0, friction * 9.81))


def test_approach_to_a_stationary_lead():
    sc = batch_scenario('approach', base(), {'lead_speed_mps': np.array([0.0, 10.0]),
                                             'gap_m': np.array([100.0, 50.0])}, 5.0)
    rows = drive_plant(sc, 1.0, None)
    # the lead has made its first step at t_0 (the listing's order)
    assert np.allclose(series(rows, 'gap_m')[0], [100.0, 50.0 + sc.dt_s * 10.0])
    assert np.all(series(rows, 'v_lead')[:, 0] == 0.0)


def test_cut_in_and_cut_out_change_the_gap_at_their_time():
    values = {'at_s': np.array([1.0, 2.0]), 'gap_fraction': np.array([0.5, 0.25]),
              'speed_mps': 20.0, 'headway_s': 2.0}
    sc = batch_scenario('cut_in', base(), values, 5.0)
    gap = series(drive_plant(sc, 3.0, None), 'gap_m')
    for i, (at, fraction) in enumerate(zip(values['at_s'], values['gap_fraction'])):
        k = int(round(at / sc.dt_s))
        assert gap[k, i] == pytest.approx(fraction * gap[k - 1, i], abs=0.5)
    out = batch_scenario('cut_out', base(), {'at_s': 1.0, 'gap_fraction': np.array([2.0, 4.0]),
                                             'revealed_speed_mps': 0.0}, 5.0)
    rows = drive_plant(out, 2.0, None)
    gap, v_lead = series(rows, 'gap_m'), series(rows, 'v_lead')
    k = int(1.0 / out.dt_s)
    assert np.allclose(gap[k] / gap[k - 1], [2.0, 4.0], rtol=0.02)
    assert np.all(v_lead[k + 1:] == 0.0), 'the revealed vehicle is stopped'


def test_stop_and_go_stops_the_lead_each_cycle():
    sc = batch_scenario('stop_and_go', base(), {'speed_mps': np.array([10.0, 15.0]),
                                                'cycles': 2, 'stop_s': 3.0}, 60.0)
    v = series(drive_plant(sc, 60.0, -10000.0), 'v_lead')  # the ego stays back
    for i in range(2):
        stopped = v[:, i] == 0.0
        assert np.count_nonzero(np.diff(stopped.astype(int)) == 1) == 2, 'two stops'
    with pytest.raises(ConfigError, match='shared'):
        batch_scenario('stop_and_go', base(), {'cycles': np.array([1.0, 2.0])}, 60.0)


def test_grade_payload_and_gain_steps():
    grade = batch_scenario('grade_step', base(), {'at_s': 1.0, 'grade_rad': np.array(
        [-0.05, 0.08])}, 3.0)
    rows = drive_plant(grade, 2.0, None)
    assert np.allclose(series(rows, 'grade_rad')[-1], [-0.05, 0.08])
    assert np.all(series(rows, 'grade_rad')[0] == 0.0)
    payload = batch_scenario('payload_step', base(), {'at_s': 1.0, 'payload_before_kg': 0.0,
                                                      'payload_kg': np.array([0.0, 12500.0])},
                             3.0)
    mass = series(drive_plant(payload, 2.0, None), 'mass_kg')
    assert np.allclose(mass[-1], [12500.0, 25000.0]) and np.allclose(mass[0], 12500.0)
    gain = batch_scenario('gain_step', base('reference'), {'at_s': 1.0, 'gain_ratio': np.array(
        [0.5, 2.0])}, 3.0)
    b = series(drive_plant(gain, 2.0, 0.0), 'gain')
    assert np.allclose(b[-1] / b[0], [0.5, 2.0])
    with pytest.raises(ConfigError, match='has a gain'):
        family_dict('gain_step', base(), {})


def test_member_i_of_a_batch_is_the_scenario_of_its_own_values():
    rng = np.random.default_rng(0)
    values = {'speed_mps': rng.uniform(10, 30, 4), 'decel_mps2': rng.uniform(2, 8, 4),
              'road.grade_rad': rng.uniform(-0.05, 0.05, 4),
              'sensors.ego_speed.noise_std': rng.uniform(0, 0.2, 4),
              'sensors.seed': np.arange(4), 'actuator.dead_time_s': np.array([0, .02, .05, .1])}
    sc = batch_scenario('lead_braking', base(), values, 10.0)
    for i in range(4):
        own = scenario_from_dict(member_dict('lead_braking', base(), values, i, 10.0))
        picked = member(sc, i)
        assert picked.lead_v0_mps == own.lead_v0_mps and picked.grade(3.0) == own.grade(3.0)
        assert yaml.safe_load(yaml.safe_dump(member_dict('lead_braking', base(), values, i,
                                                         10.0))) is not None


def test_bad_values_are_refused_naming_the_member():
    with pytest.raises(ConfigError, match='decel_mps2=12.0'):
        family_dict('lead_braking', base(), {'decel_mps2': np.array([3.0, 12.0])})
    with pytest.raises(ConfigError, match='member 1'):
        batch_scenario('lead_braking', base(), {'road.a0_mps2': np.array([0.1, -1.0])})
    with pytest.raises(ConfigError, match='shared'):
        batch_scenario('lead_braking', base(), {'dt_s': np.array([0.01, 0.02])})
    with pytest.raises(ConfigError, match='unknown parameter'):
        family_dict('lead_braking', base(), {'decel': 3.0})
    with pytest.raises(ConfigError, match='different lengths'):
        batch_scenario('lead_braking', base(), {'decel_mps2': np.array([3.0, 4.0]),
                                                'speed_mps': np.array([10.0, 20.0, 30.0])})


def test_a_dropout_is_two_numbers_of_a_family():
    """``sensors.<signal>.dropout_at_s`` and ``dropout_s`` become the interval the signal
    repeats its last value in (per member in a batch); half of the pair is refused."""
    with open(scenario_path('truck_brake_laden_flat'), encoding='utf-8') as handle:
        base = yaml.safe_load(handle)
    data = family_dict('lead_braking', base, {'sensors.lead_speed.dropout_at_s': 5.0,
                                              'sensors.lead_speed.dropout_s': 1.5})
    assert data['sensors']['lead_speed'] == {'dropouts': [[5.0, 6.5]]}
    batch = family_dict('lead_braking', base, {
        'sensors.lead_speed.dropout_at_s': np.array([4.0, 5.0]),
        'sensors.lead_speed.dropout_s': np.array([0.5, 1.0])})
    start, end = batch['sensors']['lead_speed']['dropouts'][0]
    assert list(start) == [4.0, 5.0] and list(end) == [4.5, 6.0]
    with pytest.raises(ConfigError, match='go together'):
        family_dict('lead_braking', base, {'sensors.lead_speed.dropout_s': 1.5})
