"""String stability measured (lesson section 3.2): a string of followers, kinematic (the model
of the prediction) and with the whole stack (WorldSim in platoon mode), against python-control's
prediction of acc_outer.string_stability."""

from dataclasses import replace

import numpy as np
import pytest

from acc_studies.closed_loop import simulate
from acc_studies.platoon import (amplification, full_stack_platoon, kinematic_string,
                                 lead_pulse, main, platoon_scenario, tone_gain)
from acc_outer.policy import OuterConfig
from acc_outer.string_stability import peak_gain
from vehicle_sim.plant import WorldSim
from vehicle_sim.scenario import load_scenario, member

LESSON = OuterConfig()
WEAK_KD = replace(OuterConfig(), kd_relative_speed=0.1)  # h^2 k_p + 2 h k_d = 0.83 < 2


def predicted(cfg, omega, lag=0.0, delay=0.0):
    return peak_gain(cfg, lag, delay, np.array([omega])).peak


@pytest.mark.parametrize('omega', [0.1, 0.3, 1.0])
def test_the_lesson_s_gains_measured_equal_the_prediction(omega):
    """A sinusoidal lead speed: each follower's amplitude over the one ahead is |G(j w)|, within
    0.5 % (the discretisation at dt = 0.01 s; 0.3 % at 1 rad/s), and below 1 at every w."""
    measured = tone_gain(LESSON, omega, 3)
    assert measured == pytest.approx(predicted(LESSON, omega), rel=5e-3)
    assert np.all(measured < 1.0)


def test_a_string_unstable_tuning_grows_down_the_string_as_predicted():
    gain = peak_gain(WEAK_KD)
    assert gain.margin < 2 and gain.peak > 1.2
    measured = tone_gain(WEAK_KD, gain.omega_radps, 10)
    assert measured == pytest.approx(gain.peak, rel=5e-3)
    # growth over ten vehicles: |G|^10 = 7.7; measured within 3 %
    assert np.prod(measured) == pytest.approx(gain.peak ** 10, rel=0.03)
    # and a speed dip of the lead grows from vehicle to vehicle (L2 of the speed error): the
    # first follower filters the dip's fast part (|G| < 1 above 0.6 rad/s here), then what is
    # left lies in the band that grows, and the ratio rises towards the peak with N
    pulse = kinematic_string(WEAK_KD, lead_pulse(20.0, 0.01, 200.0, decel_mps2=0.2), 0.01, 10)
    l2 = amplification(pulse).speed_l2
    assert np.all(l2[1:] > 1.0) and np.all(np.diff(l2) > 0), l2
    assert l2[-1] < gain.peak
    assert not pulse.collided.any()


def test_the_lesson_s_gains_attenuate_a_speed_dip_down_ten_vehicles():
    pulse = kinematic_string(LESSON, lead_pulse(20.0, 0.01, 200.0), 0.01, 10)
    amp = amplification(pulse)
    assert np.all(amp.speed_l2 <= 1.0), amp.speed_l2  # ||G||_inf <= 1 bounds the L2 ratio
    assert np.all(amp.speed_peak <= 1.0), amp.speed_peak
    assert not pulse.collided.any()


def test_lag_and_delay_break_string_stability_where_predicted():
    """tau = 0.5 s, theta = 0.2 s: predicted peak 1.064 near 0.99 rad/s (the delay as a Pade
    approximation of order 3); measured with the true delay of 20 samples within 1 %."""
    gain = peak_gain(LESSON, 0.5, 0.2)
    assert gain.peak > 1.05 and 0.8 < gain.omega_radps < 1.2
    measured = tone_gain(LESSON, gain.omega_radps, 4, lag_s=0.5, delay_s=0.2)
    assert measured == pytest.approx(gain.peak, rel=0.01)
    assert np.all(measured > 1.0)
    # the rest is the zero-order hold's half sample: predicted with 0.205 s, within 0.05 %
    held = predicted(LESSON, gain.omega_radps, 0.5, 0.2 + 0.005)
    assert measured == pytest.approx(held, rel=5e-4)


@pytest.fixture(scope='module')
def stack_platoons():  # two 80 s drives of ten whole stacks, ~6 s
    return {spread: full_stack_platoon(platoon_scenario(10, gain_spread=spread))
            for spread in (0.0, 0.2)}


@pytest.mark.slow
def test_each_follower_s_lead_is_the_vehicle_ahead(stack_platoons):
    _, series = stack_platoons[0.2]
    assert series['v_ego'].shape[1] == 10
    assert np.array_equal(series['x_lead'][:, 1:], series['x_ego'][:, :-1])
    assert np.array_equal(series['v_lead'][:, 1:], series['v_ego'][:, :-1])


@pytest.mark.slow
def test_the_first_follower_is_its_own_single_drive(stack_platoons):
    """The string changes nothing for the first follower: it is the single-vehicle drive of
    member 0 of the platoon's scenario, bit for bit."""
    _, series = stack_platoons[0.2]
    alone = simulate(member(platoon_scenario(10, gain_spread=0.2), 0))
    for name in ('v_ego', 'gap', 'torque', 'b_hat', 'theta'):
        assert np.array_equal(series[name][:, 0], alone[name]), name


@pytest.mark.slow
@pytest.mark.parametrize('spread', [0.0, 0.2])
def test_the_whole_stack_attenuates_the_lead_s_dip(stack_platoons, spread):
    """Adaptive inner loop, RLS and plant in each follower, identical or with the propulsion gain
    spread +-20 %: the dip shrinks from vehicle to vehicle; what the adaptation's start adds
    before the dip stays small (reported in docs/platoon)."""
    drive, _ = stack_platoons[spread]
    assert not drive.collided.any()
    dip = amplification(drive, from_s=40.0, reference_mps=20.0)
    assert np.all(dip.speed_l2 < 1.0), dip.speed_l2
    before = np.max(np.abs(drive.speed_mps[drive.t_s < 40.0] - 20.0))
    assert before < 0.1


def test_a_platoon_is_one_string():
    scenario = load_scenario('reference')
    with pytest.raises(ValueError, match='one string'):
        WorldSim(scenario, (2, 3), platoon=True)
    with pytest.raises(ValueError, match='one string'):
        WorldSim(load_scenario('cut_in'), (3,), platoon=True)


@pytest.mark.slow
def test_the_report_writes_its_table_and_figures(tmp_path, capsys):
    assert main(['--out', str(tmp_path), '--vehicles', '3']) == 0
    text = (tmp_path / 'platoon.md').read_text()
    assert 'k_d = 0.1' in text and 'Whole stack' in text
    for name in ('string_0.png', 'string_1.png', 'string_2.png', 'stack_same.png',
                 'stack_hetero.png'):
        assert (tmp_path / name).stat().st_size > 10_000, name
    assert main(['--out', str(tmp_path), '--vehicles', '0']) == 2
    assert '--vehicles must be 1..100' in capsys.readouterr().err


#: The shipped scenarios whose lead brakes hard (the long cruising ones are left out for the
#: suite's time: 60 s for all thirteen; they pass too, 8.68 m the smallest gap of any of them)
SHIPPED_STRINGS = ['lead_brake_stop', 'stop_and_go', 'truck_brake_laden_climb',
                   'truck_brake_laden_descent', 'truck_brake_laden_flat',
                   'truck_brake_unladen_climb', 'truck_brake_unladen_descent',
                   'truck_brake_unladen_flat']


@pytest.mark.slow
@pytest.mark.parametrize('name', SHIPPED_STRINGS)
def test_every_braking_scenario_as_a_supervised_string_of_four_is_collision_free(name):
    """Each shipped hard-braking scenario as a platoon of four with
    the supervisor on every car's command path: the hard-braking leads that the section 6
    scenarios are about stop the whole string without contact; the first car is the single
    drive (above), the others brake behind a vehicle that itself brakes under supervision."""
    from test_scenarios import CONFIGS
    from vehicle_sim.platoon import load_platoon
    series = simulate(load_platoon(name, 4), CONFIGS, platoon=True)
    assert not np.isfinite(series['collision_speed']).any(), name
    assert np.nanmin(series['gap_true']) > 5.0, np.nanmin(series['gap_true'], axis=0)


def test_a_lead_change_does_not_make_a_string():
    from acc_common.config import ConfigError
    from vehicle_sim.platoon import load_platoon
    with pytest.raises(ConfigError, match='lead change'):
        load_platoon('cut_in', 3)
    with pytest.raises(ConfigError, match='1 to 100'):
        load_platoon('reference', 101)
    with pytest.raises(ConfigError, match='no platoon section'):
        load_platoon('reference')  # 0: as many as its section says, and it has none


def test_the_prediction_for_a_measured_string_is_the_model_driven_by_its_lead():
    """Fed a kinematic string (the model itself), predicted_for gives its own ratios back."""
    from acc_studies.platoon import predicted_for
    pulse = kinematic_string(LESSON, lead_pulse(20.0, 0.01, 120.0), 0.01, 5)
    again = predicted_for(pulse)
    assert np.array_equal(again.speed_l2, amplification(pulse).speed_l2)


def test_a_platoon_section_gives_each_follower_its_own_vehicle_and_gap():
    from vehicle_sim.platoon import load_platoon, section_vehicles
    scenario = load_platoon('platoon_mixed')  # as many as its section says
    assert scenario.batch_shape == (4,)
    assert list(scenario.gain(0.0)) == [9.0e-4, 7.2e-4, 1.08e-3, 8.1e-4]
    assert list(scenario.a0_mps2) == [0.08, 0.12, 0.10, 0.08]
    gaps = -np.diff(np.concatenate([[scenario.lead_x0_m], scenario.ego_x0_m])) - 4.8
    assert gaps == pytest.approx([36.0, 30.0, 40.0, 36.0])
    assert section_vehicles('platoon_mixed') == 4 and section_vehicles('reference') == 0
    series = simulate(scenario, platoon=True)  # the string drives, without contact
    assert not np.isfinite(series['collision_speed']).any()
    assert np.array_equal(series['gain_true'][0], scenario.gain(0.0))


@pytest.mark.parametrize('section, message', [
    ({'vehicles': 0}, 'platoon.vehicles'),
    ({'vehicles': 2, 'followers': [{}, {}, {}]}, 'at most 2'),
    ({'vehicles': 2, 'followers': [{'road.nothing': 1.0}]}, 'not a number of the scenario'),
    ({'vehicles': 2, 'followers': [{'road.grade_rad': 0.01}]}, 'grade_rad'),
    ({'vehicles': 2, 'followers': [{'ego.x0_m': 3.0}]}, 'give gap_m'),
    ({'vehicles': 2, 'followers': [{'gap_m': -1.0}]}, 'positive'),
    ({'vehicles': 2, 'size': 3}, 'a mapping with'),
])
def test_a_bad_platoon_section_is_refused_naming_what(section, message):
    import yaml

    from acc_common.config import ConfigError
    from vehicle_sim.platoon import platoon_dict
    from vehicle_sim.scenario import scenario_from_dict, scenario_path
    base = yaml.safe_load(open(scenario_path('reference'), encoding='utf-8'))
    base['road']['grade_rad'] = {'type': 'sine', 'amplitude': 0.03, 'omega_radps': 0.08}
    base['platoon'] = section
    with pytest.raises(ConfigError, match=message):
        scenario_from_dict(platoon_dict(base, section.get('vehicles') or 2))
