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
