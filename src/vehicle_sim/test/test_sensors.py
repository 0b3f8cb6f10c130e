"""Sensor and actuator fault models (pure cores): each fault does what it says, seeded."""

import math

import numpy as np
import pytest

from acc_common.config import ConfigError
from vehicle_sim.plant import WorldSim
from vehicle_sim.scenario import load_scenario, scenario_from_dict
from vehicle_sim.sensors import Actuator, ActuatorFaults, Sensor, SensorFaults, WhiteNoise

DT = 0.01


def run(faults, values, seed=0, batch_shape=()):
    sensor = Sensor(faults, DT, WhiteNoise(np.random.SeedSequence(seed), batch_shape),
                    batch_shape)
    return np.array([sensor.measure(k * DT, np.full(batch_shape, v)) for k, v in
                     enumerate(values)])


def test_no_fault_is_the_identity_bit_for_bit():
    values = np.linspace(0.0, 30.0, 50)
    assert np.array_equal(run(SensorFaults(), values), values)
    actuator = Actuator(ActuatorFaults(), DT)
    assert all(actuator.apply(v) is v for v in (1.5, -3.0))


def test_bias_and_scale():
    out = run(SensorFaults(bias=0.5, scale=1.1), [10.0, 20.0])
    assert out == pytest.approx([11.5, 22.5])


def test_delay_in_samples():
    values = np.arange(20.0)
    out = run(SensorFaults(delay_samples=3), values)
    assert np.array_equal(out[3:], values[:-3]) and np.all(out[:3] == 0.0)


def test_white_noise_has_its_standard_deviation_and_is_reproducible():
    values = np.zeros(20000)
    out = run(SensorFaults(noise_std=0.3), values, seed=4)
    assert np.std(out) == pytest.approx(0.3, rel=0.03) and abs(np.mean(out)) < 0.01
    assert abs(np.corrcoef(out[1:], out[:-1])[0, 1]) < 0.03, 'white'
    assert np.array_equal(out, run(SensorFaults(noise_std=0.3), values, seed=4))
    assert not np.array_equal(out, run(SensorFaults(noise_std=0.3), values, seed=5))


def test_band_limited_noise_keeps_its_deviation_and_is_correlated():
    out = run(SensorFaults(noise_std=0.3, bandwidth_hz=2.0), np.zeros(40000), seed=1)
    rho = math.exp(-2 * math.pi * 2.0 * DT)
    assert np.std(out[1000:]) == pytest.approx(0.3, rel=0.1)
    assert np.corrcoef(out[1:], out[:-1])[0, 1] == pytest.approx(rho, abs=0.02)


def test_dropout_repeats_the_last_output():
    values = np.arange(100.0)
    out = run(SensorFaults(dropouts=((0.2, 0.5),)), values)
    assert np.all(out[20:50] == 19.0) and out[50] == 50.0 and np.array_equal(out[:20],
                                                                               values[:20])


def test_batch_members_draw_their_own_noise():
    out = run(SensorFaults(noise_std=1.0), np.zeros(500), batch_shape=(3,))
    assert out.shape == (500, 3)
    assert abs(np.corrcoef(out[:, 0], out[:, 1])[0, 1]) < 0.15


def test_actuator_quantisation_dead_time_and_lag():
    quant = Actuator(ActuatorFaults(quantum_nm=50.0), DT)
    assert quant.apply(np.asarray(124.0)) == 100.0 and quant.apply(np.asarray(126.0)) == 150.0
    dead = Actuator(ActuatorFaults(dead_time_s=0.05), DT)
    assert [float(dead.apply(np.asarray(float(k)))) for k in range(8)] == [0, 0, 0, 0, 0, 0,
                                                                          1, 2]
    lag = Actuator(ActuatorFaults(lag_s=0.5), DT)
    step = [float(lag.apply(np.asarray(1000.0))) for _ in range(50)]
    assert step[-1] == pytest.approx(1000.0 * (1 - math.exp(-0.5 / 0.5)), rel=0.02)
    assert all(b > a for a, b in zip(step, step[1:])), 'first order: no overshoot'


def test_the_brakes_build_their_pressure_up_and_let_go_at_once():
    brakes = Actuator(ActuatorFaults(brake_rise_s=0.4), DT, (), full_braking_nm=-10000.0)
    onset = [float(brakes.apply(np.asarray(-10000.0))) for _ in range(50)]
    assert onset[0] == pytest.approx(-10000.0 * DT / 0.4)  # a ramp, not a step
    assert onset[39] == pytest.approx(-10000.0) and min(onset) == -10000.0
    assert float(brakes.apply(np.asarray(500.0))) == 500.0  # released (and propulsion) at once
    assert float(brakes.apply(np.asarray(-100.0))) == -100.0  # within one sample's rise
    assert float(brakes.apply(np.asarray(-10000.0))) == pytest.approx(-100.0 - 250.0)
    with pytest.raises(ValueError, match='torque_min_nm'):
        Actuator(ActuatorFaults(brake_rise_s=0.4), DT)  # no full braking to rise to
    # in the plant: full braking from cruise reaches the brakes' torque after brake_rise_s
    truck = load_scenario('truck_brake_laden_flat')
    assert truck.fault_models.actuator.brake_rise_s == 0.4
    world = WorldSim(truck)
    applied = []
    for _ in range(60):
        world.advance(truck.torque_min_nm)
        applied.append(float(world.torque_applied))
    k = int(round(0.4 / truck.dt_s))
    assert applied[k - 2] > truck.torque_min_nm and applied[k + 1] == truck.torque_min_nm


def _scenario(**extra):
    return {'name': 'faults', 'dt_s': DT, 'duration_s': 1.0,
            'lead': {'x0_m': 50.0, 'v0_mps': 20.0}, 'ego': {'v0_mps': 20.0},
            'road': {'a0_mps2': 0.0, 'a1_per_s': 0.0, 'a2_per_m': 0.0},
            'powertrain': {'gain': 1e-3}, **extra}


def test_scenario_sections_are_validated():
    sc = scenario_from_dict(_scenario(sensors={'seed': 3, 'ego_speed': {'noise_std': 0.1}},
                                      actuator={'lag_s': 0.2}))
    assert sc.fault_models.seed == 3 and sc.fault_models.active
    assert sc.fault_models.sensors['ego_speed'].noise_std == 0.1
    for bad, match in (({'sensors': {'radar': {}}}, 'unknown signals'),
                       ({'sensors': {'ego_speed': {'noise': 1}}}, 'expected a mapping'),
                       ({'sensors': {'ego_speed': {'dropouts': [[2, 1]]}}}, 't_start < t_end'),
                       ({'actuator': {'lag': 0.1}}, 'expected lag_s'),
                       ({'sensors': {'ego_speed': {'noise_std': -1.0}}}, 'outside')):
        with pytest.raises(ConfigError, match=match):
            scenario_from_dict(_scenario(**bad))
    assert not load_scenario('reference').fault_models.active


def _approach(sensors):
    """A truck at 25 m/s closing at 10 m/s on a lead 60 m ahead, with the given faults."""
    return scenario_from_dict({
        'name': 'radar', 'dt_s': DT, 'duration_s': 5.0,
        'lead': {'x0_m': 60.0 + 4.8, 'v0_mps': 15.0},
        'ego': {'x0_m': 0.0, 'v0_mps': 25.0},
        'road': {'a0_mps2': 0.0, 'a1_per_s': 0.0, 'a2_per_m': 0.0},
        'powertrain': {'gain': 1e-3}, 'sensors': sensors})


def measured_gaps(sensors, seconds=3.0):
    from vehicle_sim.plant import WorldSim
    world = WorldSim(_approach(sensors))
    rows = []
    for _ in range(int(seconds / DT)):
        m, obs = world.measure(), world.observe()
        rows.append((m.x_lead - m.x_ego - 4.8, obs.gap_m, m.v_lead - m.v_ego,
                     obs.v_lead - obs.v_ego))
        world.advance(world.holding_torque())
    return np.array(rows)


def test_the_lead_is_measured_as_a_radar_does_range_and_range_rate():
    """A delay delays the range: closing at 10 m/s, 20 samples (0.2 s) read 2 m long, so a
    delay makes the stack see the lead late (the absolute position's delay read it short); a
    1 % scale is 1 % of the range (0.6 m), not of the lead's absolute position; a dropout
    freezes the range while the ego moves on."""
    delayed = measured_gaps({'lead_position': {'delay_samples': 20}})
    assert delayed[100, 0] - delayed[100, 1] == pytest.approx(2.0, abs=1e-6)
    scaled = measured_gaps({'lead_position': {'scale': 1.01}})
    assert scaled[0, 0] - scaled[0, 1] == pytest.approx(0.01 * (scaled[0, 1] + 4.8), abs=1e-9)
    frozen = measured_gaps({'lead_position': {'dropouts': [[1.0, 2.0]]}})
    assert np.ptp(frozen[105:195, 0]) == 0.0 and np.ptp(frozen[105:195, 1]) > 8.0
    rate = measured_gaps({'lead_speed': {'delay_samples': 10, 'bias': 0.5}})
    assert rate[50, 2] == pytest.approx(rate[40, 3] + 0.5)  # the range rate, delayed
