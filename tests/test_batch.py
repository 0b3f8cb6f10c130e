"""The batch closed loop: n different drives at once through the whole supervised stack.

Members are drawn from a Sobol sample of the lead-braking family on the truck with sensor and
actuator faults (each member its own seed); member i of the batch must equal the drive of its
own scenario at every sample.  Tolerance: none, the series are compared for equality (the
products are the same stacked operations, see acc_common.linalg); a member that collides is
compared up to its contact, where the single drive ends.
"""

from importlib import resources

import numpy as np
import pytest
import yaml
from scipy.stats import qmc

from acc_studies.batch import FIGURES, simulate_batch
from acc_studies.closed_loop import SERIES, LoopConfigs, simulate
from acc_studies.metrics import safety_metrics
from acc_studies.sweep import load_spec, stack_configs
from acc_common.config import replace
from adaptive_inner.law import AdaptiveConfig
from rls_monitor.rls import RlsConfig
from test_scenarios import CONFIGS
from vehicle_sim.families import batch_scenario, member_dict
from vehicle_sim.preventability import judge
from vehicle_sim.scenario import load_scenario, scenario_from_dict, scenario_path

with open(scenario_path('truck_brake_laden_flat'), encoding='utf-8') as _handle:
    BASE = yaml.safe_load(_handle)
DURATION_S = 14.0
SWEEPS = resources.files('acc_studies') / 'sweeps'


def sweep_values(n: int = 8) -> dict:
    unit = qmc.Sobol(d=7, seed=4).random(n)
    lo = np.array([12.0, 0.4, 2.0, -0.05, 0.0, 0.0, 0.0])
    hi = np.array([30.0, 2.0, 9.5, 0.05, 12500.0, 0.3, 0.15])
    x = qmc.scale(unit, lo, hi)
    # and one that physics cannot save: laden, downhill, 7 m behind a lead braking at 10 m/s^2
    # at once
    x[-1, :5] = [35.0, 0.2, 10.0, -0.05, 12500.0]
    return {'speed_mps': x[:, 0], 'headway_s': x[:, 1], 'decel_mps2': x[:, 2],
            'brake_at_s': np.where(np.arange(n) == n - 1, 0.0, 3.0), 'road.grade_rad': x[:, 3],
            'powertrain.payload_kg': x[:, 4],
            'sensors.lead_position.noise_std': x[:, 5],
            'sensors.ego_speed.noise_std': x[:, 5] / 10, 'sensors.ego_speed.bandwidth_hz': 2.0,
            'sensors.lead_speed.delay_samples': np.arange(n) % 3,
            'actuator.lag_s': x[:, 6], 'actuator.quantum_nm': 10.0,
            'sensors.seed': 100 + np.arange(n)}


@pytest.fixture(scope='module')
def swept():
    values = sweep_values()
    batch = batch_scenario('lead_braking', BASE, values, DURATION_S)
    return values, batch, simulate(batch, CONFIGS)


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_member_i_of_a_batch_equals_its_own_drive_at_every_sample(swept):
    values, batch, series = swept
    collided = 0
    for i in range(batch.batch_shape[0]):
        own = simulate(scenario_from_dict(member_dict('lead_braking', BASE, values, i,
                                                      DURATION_S)), CONFIGS)
        n = len(own['t'])
        collided += n < len(series['t'])
        for name in SERIES:
            mine = series[name][:n] if series[name].ndim == 1 else series[name][:n, i]
            assert np.array_equal(mine, own[name], equal_nan=True), (i, name)
    assert 0 < collided < batch.batch_shape[0], 'the sample holds drives that collide and not'


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_batch_figures_are_the_drives_figures():
    """Without sensor faults the measured gap is the true one: the running figures of a batch
    equal safety_metrics of each drive and the preventability judgement of each scenario."""
    values = {k: v for k, v in sweep_values(4).items() if not k.startswith(('sensors',
                                                                          'actuator'))}
    figures = simulate_batch(batch_scenario('lead_braking', BASE, values, DURATION_S), CONFIGS)
    assert set(FIGURES) <= set(figures)
    for i in range(4):
        scenario = scenario_from_dict(member_dict('lead_braking', BASE, values, i, DURATION_S))
        own = simulate(scenario, CONFIGS)
        metrics = safety_metrics(own)
        hit = np.isfinite(own['collision_speed']).any()
        assert bool(figures['collision'][i]) == hit
        if not hit:
            assert figures['min_gap_m'][i] == pytest.approx(metrics['min_gap_m'], abs=1e-12)
            assert figures['min_ttc_s'][i] == pytest.approx(metrics['min_ttc_s'], abs=1e-12)
            assert figures['peak_jerk_mps3'][i] == pytest.approx(metrics['peak_jerk_mps3'],
                                                                 rel=1e-9)
            assert figures['override_s'][i] == pytest.approx(metrics['override_s'], abs=1e-9)
        else:
            assert figures['min_gap_m'][i] == 0.0
        assert bool(figures['preventable'][i]) == judge(scenario)['preventable']
        assert figures['max_tracking_error_mps'][i] == pytest.approx(
            np.nanmax(np.abs(own['e'][:len(own['t']) - hit])), rel=1e-12)


def test_per_member_gains_and_forgetting_are_each_members_own():
    """Controller parameters may differ per member too (checked per member)."""
    short = replace(load_scenario('reference'), duration_s=6.0)
    gamma = np.array([[50.0, 5.0, 0.2, 0.002, 50.0], [10.0, 1.0, 0.1, 0.001, 10.0],
                      [80.0, 8.0, 0.3, 0.003, 80.0]])
    lam = np.array([0.997, 0.99, 1.0])
    batch = simulate(short, LoopConfigs(inner=AdaptiveConfig(gamma=gamma),
                                        rls=RlsConfig(forgetting_factor=lam)),
                     batch_shape=(3,))
    for i in range(3):
        own = simulate(short, LoopConfigs(inner=AdaptiveConfig(gamma=tuple(gamma[i])),
                                          rls=RlsConfig(forgetting_factor=float(lam[i]))))
        for name in ('theta', 'b_hat', 'a0_hat', 'torque', 'v_ego'):
            assert np.array_equal(batch[name][:, i], own[name], equal_nan=True), (i, name)
    with pytest.raises(ValueError, match=r'forgetting_factor\[1\]=1.5'):
        RlsConfig(forgetting_factor=np.array([0.99, 1.5]))


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_comfort_violation_is_counted_only_outside_the_interventions():
    """``comfort_violation_s``: the ACC of the supervised stack braking for a lead at 2 m/s^2
    stays within ISO 15622 (3.5 m/s^2 above 20 m/s, 2.5 m/s^3 over 1 s); the same ACC allowed
    6 m/s^2 and a torque that jumps (no supervisor) brakes beyond it, and is counted."""
    with open(scenario_path('truck_brake_unladen_flat'), encoding='utf-8') as handle:
        base = yaml.safe_load(handle)
    scenario = batch_scenario('lead_braking', base, {
        'speed_mps': 25.0, 'headway_s': np.array([1.6, 0.9]), 'decel_mps2': 2.0,
        'brake_at_s': 3.0}, 20.0)
    calm = simulate_batch(scenario, CONFIGS)
    assert np.all(calm['comfort_violation_s'] == 0.0)
    harsh = replace(CONFIGS, supervisor=None, outer=replace(CONFIGS.outer, accel_min_mps2=-6.0),
                    inner=replace(CONFIGS.inner, torque_rate_max_nmps=0.0))
    rough = simulate_batch(scenario, harsh)
    assert rough['comfort_violation_s'][1] > 0.1


def _sweep_drives(spec_name: str, rows: list[dict]):
    """Drives of a shipped sweep, given by their values (its table's columns)."""
    spec = load_spec(str(SWEEPS / f'{spec_name}.yaml'))
    values = {key: np.array([row[key] for row in rows]) for key in rows[0]}
    return batch_scenario(spec.family, spec.base, values, spec.duration_s), stack_configs(spec)


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_the_release_from_full_braking_ramps_out_within_iso15622():
    """Drives of the shipped sweeps that broke ISO 15622's comfort after full braking: the
    release stepped the command to the comfort limit, which the actuator's lag turned into
    6 m/s^3 over the next second (the first three, laden trucks behind a lead braking at
    7-8 m/s^2), and, after a downshift at the tyres' limit, a response read into the larger
    torque kept the released truck braking at 9 m/s^2 for a second in NOMINAL (the fourth,
    the lead's speed stale before it brakes).  The ramp out now starts from the measured
    deceleration at ISO's jerk for the speed; none of them counts a comfort violation, and
    full braking was needed in each (so the test sees a release)."""
    lead = [dict(zip(('speed_mps', 'headway_s', 'decel_mps2', 'road.grade_rad',
                      'powertrain.payload_kg', 'sensors.lead_position.noise_std',
                      'actuator.lag_s', 'sensors.seed'), row)) | {'brake_at_s': 5.0}
            for row in ((29.15, 1.97, 7.19, 0.0288, 4230.0, 0.065, 0.194, 109198357),
                        (28.53, 1.84, 7.53, 0.0484, 1124.0, 0.161, 0.085, 1345844454),
                        (29.05, 1.62, 7.93, 0.0542, 1963.0, 0.147, 0.058, 681853227))]
    scenario, configs = _sweep_drives('lead_braking_truck', lead)
    figures = simulate_batch(scenario, configs)
    assert np.all(figures['override_s'] > 0.0) and not np.any(figures['collision'])
    assert np.all(figures['comfort_violation_s'] == 0.0), figures['comfort_violation_s']
    stale = {'brake_at_s': 5.0, 'speed_mps': 27.958, 'headway_s': 2.3513, 'decel_mps2': 5.9448,
             'powertrain.payload_kg': 2541.5, 'sensors.lead_speed.dropout_at_s': 4.6919,
             'sensors.lead_speed.dropout_s': 1.2319, 'sensors.lead_position.noise_std': 0.2482,
             'sensors.lead_speed.noise_std': 0.0486, 'sensors.seed': 2026921132}
    scenario, configs = _sweep_drives('sensor_dropout_truck', [stale])
    figures = simulate_batch(scenario, configs)
    assert figures['override_s'][0] > 0.0 and not figures['collision'][0]
    assert figures['comfort_violation_s'][0] == 0.0


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_release_under_0_3_s_of_lag_and_0_1_s_of_dead_time_keeps_comfort_and_the_gap():
    """The actuator slower than any shipped sweep (0.3 s lag, 0.1 s dead time): a truck
    released from full braking once brakes on at nearly full braking for a while (14-20 m/s^2
    in NOMINAL, 635 m/s^3, before the ramp out started from the measured deceleration).  Eight
    drives at 20 and 28 m/s, a 1.4 s headway, a lead braking at 6 or 7.5 m/s^2, unladen and
    laden: no comfort violation outside the interventions, no preventable collision, and full
    braking released in most (so the test sees releases)."""
    rows = [{'speed_mps': v, 'headway_s': 1.4, 'decel_mps2': d, 'road.grade_rad': 0.0,
             'powertrain.payload_kg': p, 'sensors.lead_position.noise_std': 0.1,
             'actuator.lag_s': 0.3, 'actuator.dead_time_s': 0.1, 'sensors.seed': 5,
             'brake_at_s': 5.0}
            for v in (20.0, 28.0) for d in (6.0, 7.5) for p in (0.0, 12500.0)]
    scenario, configs = _sweep_drives('lead_braking_truck', rows)
    figures = simulate_batch(scenario, configs)
    assert np.sum(figures['override_s'] > 0.0) >= 4
    assert np.all(figures['comfort_violation_s'] == 0.0), figures['comfort_violation_s']
    preventable = np.asarray(figures['preventable'], bool)
    assert preventable.sum() >= 5
    assert not np.any(np.asarray(figures['collision'], bool) & preventable)
    assert np.all(figures['min_gap_m'][preventable] >= 2.0), figures['min_gap_m']


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_comfort_is_not_judged_on_the_placeholder_at_t0_nor_across_a_stop():
    """t_0's acceleration is a placeholder (nothing was applied before it): a truck that
    starts inside its headway behind a lead and brakes from the first sample at 2.2 m/s^3
    read 3.2 m/s^3 against that 0.  A 1 s window across a stop measures the step to rest,
    not a jerk (a truck that stopped at 9 m/s^2 and crept on toward the stopped lead read
    9 m/s^3).  Neither is counted; a real violation still is (test_a_comfort_violation_...)."""
    rows = [{'brake_at_s': 5.0, 'speed_mps': 29.80, 'headway_s': 0.628, 'decel_mps2': 2.264,
             'road.grade_rad': 0.0526, 'powertrain.payload_kg': 827.0,
             'sensors.lead_position.noise_std': 0.091, 'actuator.lag_s': 0.045,
             'sensors.seed': 1475053725},
            {'brake_at_s': 5.0, 'speed_mps': 29.87, 'headway_s': 1.750, 'decel_mps2': 7.869,
             'road.grade_rad': -0.0405, 'powertrain.payload_kg': 6205.0,
             'sensors.lead_position.noise_std': 0.039, 'actuator.lag_s': 0.0098,
             'sensors.seed': 2108420518}]
    scenario, configs = _sweep_drives('lead_braking_truck', rows)
    figures = simulate_batch(scenario, configs)
    assert np.all(figures['comfort_violation_s'] == 0.0), figures['comfort_violation_s']


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_drive_mid_approach_at_the_horizon_goes_on_until_it_is_not():
    """A sweep once cut 116 of its lead-braking drives off at the 25 s horizon while the truck
    was still closing in; 103 of them came closer later.  With a horizon each member drives
    on while it is mid-approach (closing or braking), its figures those of its own drive to
    that end; a member at rest by the horizon is cut off there as before; one still closing at
    the longest horizon is ``approaching_at_end``."""
    values = {'speed_mps': np.array([25.0, 12.0]), 'headway_s': np.array([1.5, 1.5]),
              'decel_mps2': np.array([1.5, 6.0]), 'brake_at_s': np.array([3.0, 3.0]),
              'powertrain.payload_kg': np.array([12500.0, 0.0])}
    horizon, longest = 14.0, 40.0
    cut = simulate_batch(batch_scenario('lead_braking', BASE, values, horizon), CONFIGS)
    assert list(cut['approaching_at_end']) == [True, False]  # 25 m/s at 1.5 m/s^2: not yet
    figures = simulate_batch(batch_scenario('lead_braking', BASE, values, longest), CONFIGS,
                             horizon_s=horizon)
    assert not figures['approaching_at_end'].any()
    dt = BASE['dt_s']
    assert figures['end_t_s'][1] == pytest.approx(horizon + dt)  # at rest already: as cut
    assert horizon + 2 * dt < figures['end_t_s'][0] < longest
    assert figures['min_gap_m'][0] < cut['min_gap_m'][0] - 1.0, 'it came closer after'
    for name in ('min_gap_m', 'override_s', 'partial_s', 'peak_jerk_mps3', 'final_speed_mps'):
        assert figures[name][1] == cut[name][1], name
    own = simulate(scenario_from_dict(member_dict(
        'lead_braking', BASE, values, 0, round(figures['end_t_s'][0] - dt, 9))), CONFIGS)
    assert own['t'][-1] == pytest.approx(figures['end_t_s'][0])
    assert figures['min_gap_m'][0] == safety_metrics(own)['min_gap_m']
    assert figures['final_speed_mps'][0] == own['v_ego'][-1] <= 0.1
    short = simulate_batch(batch_scenario('lead_braking', BASE, values, horizon + 1.0),
                           CONFIGS, horizon_s=horizon)
    assert list(short['approaching_at_end']) == [True, False]
