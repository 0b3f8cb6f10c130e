"""The six section-6 scenarios and what each must show (issue #4), on the supervised stack.

Every scenario is a file of vehicle_sim/scenarios, driven with the shipped ``supervised``
parameters (acc_common/param_files/supervised.yaml) through the offline closed loop of the same
cores the nodes run (fast and deterministic).  Common to all: the gap stays above a stated
margin, the vehicle's jerk stays within the supervisor's limit outside emergency braking,
theta_hat stays finite and inside its (gear-scaled) box, and the supervisor visits the modes it
should, in order.  test_scenario_graph.py drives them through the node graph and checks that the
graph gives the same figures.
"""

import functools

import numpy as np
import pytest

from acc_studies.closed_loop import LoopConfigs, collision_of, loop_configs, simulate
from acc_common.shipped import merged_parameters
from acc_studies.metrics import safety_metrics
from acc_common.shipped import shipped_params
from acc_common.config import replace
from safety_supervisor.supervisor import Mode
from vehicle_sim.scenario import load_scenario

SUPERVISED = merged_parameters([shipped_params('supervised')])
CONFIGS = loop_configs(SUPERVISED, supervised=True)
SUPERVISOR = CONFIGS.supervisor
#: The supervisor limits the jerk of what it commands; the vehicle's jerk also carries the change
#: of road load and grade, a few per cent of it.
JERK_BOUND = 1.1 * SUPERVISOR.jerk_max_mps3
#: The largest scale of the box over the gears (gear 1's box is given; top gear's is b1/b3 times).
GEARS = CONFIGS.inner.gear_gains_nominal
THETA_BOUND = np.array(CONFIGS.inner.theta_upper) * GEARS[0] / GEARS[-1]


@functools.lru_cache(maxsize=None)
def drive(name: str, configs: LoopConfigs = CONFIGS):
    scenario = load_scenario(name)
    hang = next((f.at_s for f in scenario.faults if f.action == 'hang'), None)
    series = simulate(scenario, configs, hang_at_s=hang)
    return series, safety_metrics(series)


def modes(series) -> list[str]:
    """The supervisor's modes in the order visited (repeats collapsed)."""
    mode = series['sup_mode']
    changes = np.flatnonzero(np.diff(mode)) + 1
    return [Mode(int(mode[k])).name for k in np.concatenate([[0], changes])]


def at(series, t):
    return np.searchsorted(series['t'], t)


def assert_common(series, metrics, min_gap_m: float):
    assert metrics['min_gap_m'] > min_gap_m, 'no collision: the gap stays above the margin'
    assert metrics['peak_jerk_mps3'] <= JERK_BOUND, 'jerk limited outside emergency braking'
    theta = series['theta'][np.isfinite(series['theta'][:, 0])]
    assert np.all(np.isfinite(theta)) and np.all(theta <= THETA_BOUND + 1e-9), 'theta bounded'
    assert np.all(theta >= 0.0)


def test_lead_brakes_at_6_to_standstill_from_25():
    s, m = drive('lead_brake_stop')
    assert_common(s, m, min_gap_m=SUPERVISOR.standstill_gap_m)  # 8.9 m here
    # staged (UN R131): a warning, then partial braking is enough; no full braking
    assert modes(s) == ['NOMINAL', 'PARTIAL', 'NOMINAL']
    assert 1.0 < m['partial_s'] < 3.0 and m['override_s'] == 0.0 and m['min_ttc_s'] > 2.0
    first_warning = np.flatnonzero(s['sup_warning'] == 1.0)[0]
    first_partial = np.flatnonzero(s['sup_mode'] == float(Mode.PARTIAL))[0]
    assert first_warning <= first_partial and m['takeover_s'] > 0.5
    assert s['v_lead'][-1] == 0.0 and s['v_ego'][-1] == 0.0, 'both at rest at the end'
    # Without the supervisor the plain CTH ACC (a_ref >= -3.5 m/s^2, no kinematic braking)
    # runs into the lead: the simulator stops it at the contact point and ends the drive there.
    plain = replace(CONFIGS, supervisor=None,
                    outer=replace(CONFIGS.outer, kinematic_braking=False))
    crash, alone = drive('lead_brake_stop', plain)
    collision = collision_of(crash)
    assert collision is not None and collision['relative_speed_mps'] > 1.0
    assert alone['min_gap_m'] < 1e-9 and crash['t'][-1] == collision['t_s'] < 30.0


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_cut_in_halving_the_gap():
    s, m = drive('cut_in')
    k = at(s, 10.0)
    assert s['gap'][k + 1] < 0.55 * s['gap'][k - 1], 'the gap halves at once'
    assert_common(s, m, min_gap_m=15.0)  # 16.8 m here
    # the cut-in vehicle gets a track of its own (a step in the range is another vehicle); the
    # old track took the step for a lead braking at 10 m/s^2 and braked fully for 1.1 s
    assert modes(s) == ['NOMINAL'], 'the ACC alone handles a cut-in with room'
    end = at(s, 38.0)
    assert abs(s['gap'][end] - s['desired_gap'][end]) < 2.0, 'settled on the new lead'


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_stop_and_go_through_standstill():
    s, m = drive('stop_and_go')
    assert_common(s, m, min_gap_m=SUPERVISOR.standstill_gap_m)  # 8.7 m here
    assert modes(s) == ['NOMINAL'], 'no override: the policy stops on its own'
    stopped = s['v_ego'] == 0.0
    runs = np.diff(np.concatenate([[0], stopped.astype(int), [0]]))
    lengths = (np.flatnonzero(runs == -1) - np.flatnonzero(runs == 1)) * 0.01
    # two real stops (4.0 s and 2.0 s: the kinematic braking slows the truck earlier, so it
    # creeps the last metres of the second stop behind the CTH law's approach, 1.4 s later)
    assert len(lengths) == 2 and np.all(lengths > 1.5), 'two real stops of seconds'
    assert s['v_ego'][-1] > 10.0, 'and away again'
    assert np.all(s['v_c'][np.isfinite(s['v_c'])] >= 0.0)
    # At rest the model does not hold (the brakes do): the RLS makes no update there.
    b_hat = s['b_hat']
    assert np.all(b_hat[1:][stopped[1:] & stopped[:-1]] == b_hat[:-1][stopped[1:] & stopped[:-1]])
    assert np.all(np.isfinite(b_hat))


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_climb_and_descent_at_8_percent():
    s, m = drive('climb_descent')
    assert_common(s, m, min_gap_m=30.0)
    assert modes(s) == ['NOMINAL']
    assert np.max(np.abs(s['v_ego'] - s['v_lead'])) < 0.2, 'speed held up and down the hill'
    assert np.max(np.abs(s['e'])) < 0.05


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_payload_doubling_and_shifts_per_gear_banks():
    s, m = drive('payload_doubling')
    assert_common(s, m, min_gap_m=15.0)
    assert modes(s) == ['NOMINAL']
    assert s['mass_true'][-1] == 2 * s['mass_true'][0]
    shifts = np.flatnonzero(np.diff(s['gear'])) + 1
    assert len(shifts) >= 6, 'several shifts between gears 2 and 3'

    def error_after_shifts(series):
        """Median |b_hat / b - 1| 1 to 3 s after each shift that is not during the load."""
        err = np.abs(series['b_hat'] / series['gain_true'] - 1.0)
        t = series['t']
        return [float(np.median(err[k + 100:k + 300])) for k in shifts
                if not 50.0 <= t[k] <= 75.0]
    banked = error_after_shifts(s)
    single, _ = drive('payload_doubling', replace(CONFIGS, rls=replace(CONFIGS.rls,
                                                                       gear_mode='single')))
    one = error_after_shifts(single)
    assert max(banked) < 0.01, 'returning to a gear resumes its estimate'
    assert min(one) > 0.03, 'a single estimator re-converges after every shift'
    assert s['mass_hat'][-1] == pytest.approx(s['mass_true'][-1], rel=0.02), 'mass per bank'
    cruise = s['t'] > 115.0  # steady cruise: not exciting, the estimate is frozen
    assert np.mean(s['rls_frozen'][cruise]) > 0.3


def test_controller_that_stops_publishing():
    s, m = drive('controller_stops')
    assert_common(s, m, min_gap_m=30.0)
    assert modes(s) == ['NOMINAL', 'FALLBACK']
    hang = at(s, 15.0)
    assert np.all(np.isnan(s['torque'][hang:])), 'the controller is silent from 15 s'
    first = np.flatnonzero(s['sup_mode'] == float(Mode.FALLBACK))[0]
    assert first == hang, 'fallback at the first sample without a command'
    assert s['v_ego'][-1] == 0.0, 'brought to a controlled stop'
    decel = -np.diff(s['v_ego'][hang:]) / 0.01
    sc = load_scenario('controller_stops')
    v0 = sc.ego_v0_mps
    road_load = sc.a0_mps2 + sc.a1_per_s * v0 + sc.a2_per_m * v0 * v0
    assert decel.max() <= SUPERVISOR.fallback_decel_mps2 + road_load, 'controlled, no emergency'


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_laden_truck_drives_off_behind_its_lead_on_every_grade_it_can_climb():
    """Stop-and-go behind a lead, unladen and laden (25 t), -8 % to +10 %: the truck is never
    at rest for more than 3 s while the lead drives away and the ACC asks to go (measured
    before: 23 s at -8 %, -6 % and +10 % laden, a fixed point of the inner loop and the
    supervisor, and a verdict of ok)."""
    from acc_studies.batch import STUCK_S, simulate_batch
    from acc_common.config import read_yaml
    from vehicle_sim.families import batch_scenario
    from vehicle_sim.scenario import scenario_path
    base = read_yaml(scenario_path('truck_brake_laden_flat'), 'scenario')
    grades = np.array([-0.08, -0.06, 0.0, 0.06, 0.08, 0.10] * 2)
    payload = np.repeat([0.0, 12500.0], 6)
    n = len(grades)
    scenario = batch_scenario('stop_and_go', base, {
        'speed_mps': np.full(n, 8.0), 'headway_s': 1.5, 'decel_mps2': 2.0, 'accel_mps2': 1.0,
        'stop_s': 5.0, 'start_s': 5.0, 'cycles': 2, 'road.grade_rad': grades,
        'powertrain.payload_kg': payload}, duration_s=60.0)
    result = simulate_batch(scenario, CONFIGS, judge=False)
    assert not np.any(result['collision'])
    assert np.all(result['stuck_s'] < STUCK_S) and not np.any(result['stuck']), result['stuck_s']
    assert np.all(result['min_gap_m'] > 2.0)
