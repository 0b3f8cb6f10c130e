"""Emergency braking that stops the truck whatever its load, and collisions that are never ok.

A lead brakes hard (6-8 m/s^2) to a standstill in front of a 12.5 t truck, unladen or laden to
25 t, on a flat road, a descent and a climb.  The supervised stack must stop behind it whenever
the stated reference (vehicle_sim.preventability: an AEB-like driver with a reaction time and
the vehicle's full braking) can; and a drive that does end in a collision fails, whichever
way it was run (offline, one process, a process per node, acc-analyze of the recording).
"""

import copy
from pathlib import Path
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from scipy.stats import qmc

from acc_studies.closed_loop import collision_of, loop_configs, simulate
from acc_studies.metrics import safety_metrics
from safety_supervisor.supervisor import Mode
from test_scenarios import CONFIGS, JERK_BOUND, SUPERVISED, modes
from vehicle_sim.preventability import judge
from vehicle_sim.scenario import load_scenario, scenario_from_dict, scenario_path

#: The gap the stack must keep where the reference can stop [m].
MIN_GAP_M = 2.0
TRUCKS = [f'truck_brake_{load}_{road}' for load in ('unladen', 'laden')
          for road in ('flat', 'descent', 'climb')] + [
    'truck_brake_wet', 'truck_brake_icy', 'truck_brake_friction_step']  # the road


def true_min_gap(series) -> float:
    return float(np.nanmin(series['gap_true']))


@pytest.mark.parametrize('name', TRUCKS)
def test_truck_behind_a_lead_braking_hard_stops_behind_it(name):
    scenario = load_scenario(name)
    figures = judge(scenario)
    assert figures['preventable'], 'the reference stops in time: physics allows a stop'
    series = simulate(scenario, CONFIGS)
    metrics = safety_metrics(series)
    assert collision_of(series) is None
    assert true_min_gap(series) >= MIN_GAP_M
    assert series['v_ego'][-1] == 0.0 and series['v_lead'][-1] == 0.0, 'both at rest'
    seen = modes(series)
    assert seen[0] == 'NOMINAL' and seen[1] in ('PARTIAL', 'OVERRIDE'), 'the supervisor braked'
    # staged (UN R131): the warning is on no later than the first braking stage
    braking = np.isin(series['sup_mode'], (float(Mode.PARTIAL), float(Mode.OVERRIDE)))
    warned = series['sup_warning'] == 1.0
    assert np.flatnonzero(warned)[0] <= np.flatnonzero(braking)[0]
    assert metrics['peak_jerk_mps3'] <= JERK_BOUND, 'jerk limited outside emergency braking'
    # emergency braking is the actuator's full authority, at once
    override = series['sup_mode'] == float(Mode.OVERRIDE)
    assert np.all(series['torque_cmd'][override] == CONFIGS.supervisor.torque_min_nm)


def family_member(base: dict, decel: float, grade: float, payload: float, v0: float) -> dict:
    """The lead-braking family: a lead at ``v0`` brakes at ``decel`` to a standstill at 10 s,
    the truck at the same speed at the policy gap, on ``grade`` with ``payload``."""
    data = copy.deepcopy(base)
    data['name'] = ('brake_family' if np.ndim(decel) else
                    f'brake_{decel:.2f}_grade_{grade:+.3f}_payload_{payload:.0f}_v_{v0:.1f}')
    data['lead']['accel_mps2']['segments'] = [[10.0, data['duration_s'], -decel]]
    data['lead']['v0_mps'] = data['ego']['v0_mps'] = v0
    policy = CONFIGS.outer
    data['lead']['x0_m'] = (policy.standstill_gap_m + policy.time_headway_s * v0
                            + data['lead']['length_m'])
    data['road']['grade_rad'] = grade
    data['powertrain']['payload_kg'] = payload
    return data


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_no_preventable_collision_across_the_lead_braking_family():
    """A Latin hypercube over deceleration 6-8 m/s^2, grade +-5 %, payload 0-12.5 t and speed
    15-30 m/s (seeded): wherever the reference stops in time, so does the stack.  The 16 drives
    run as one batch (member i is its own drive bit for bit, tests/test_batch.py)."""
    from acc_studies.batch import simulate_batch
    with open(scenario_path('truck_brake_laden_flat'), encoding='utf-8') as handle:
        base = yaml.safe_load(handle)
    decel, grade, payload, v0 = qmc.scale(qmc.LatinHypercube(d=4, seed=8).random(16),
                                          [6.0, -0.05, 0.0, 15.0], [8.0, 0.05, 12500.0, 30.0]).T
    data = family_member(base, decel, grade, payload, v0)
    figures = simulate_batch(scenario_from_dict(data), CONFIGS)
    preventable = figures['preventable'] == 1.0
    failures = np.flatnonzero(preventable & (figures['collision'] | (figures['min_gap_m']
                                                                     < MIN_GAP_M)))
    assert np.count_nonzero(preventable) >= 12, 'the family is mostly preventable'
    assert failures.tolist() == [], figures['min_gap_m'][failures]


def test_the_acc_alone_collides_offline_and_the_series_say_so():
    """The graph acc_run() below drives, offline: the same collision, to the sample.  The ACC
    with its kinematic braking (as shipped) stops 4.5 m behind the same lead by itself."""
    from acc_common.shipped import merged_parameters
    from acc_common.shipped import shipped_params
    kinematic = simulate(load_scenario('lead_brake_stop'), loop_configs(SUPERVISED))
    assert collision_of(kinematic) is None and np.min(kinematic['gap_true']) > 4.0
    plain = merged_parameters([shipped_params('supervised'), PLAIN_CTH])
    series = simulate(load_scenario('lead_brake_stop'), loop_configs(plain))
    collision = collision_of(series)
    assert collision is not None and collision['t_s'] == pytest.approx(15.71)
    assert collision['relative_speed_mps'] == pytest.approx(5.75, abs=0.01)
    k = int(np.flatnonzero(np.isfinite(series['collision_speed']))[0])
    assert k == len(series['t']) - 1, 'the drive ends at the sample of contact'
    assert series['gap_true'][k] == pytest.approx(0.0, abs=1e-9)
    assert np.all(series['gap_true'][:k] > 0.0)


#: The supervised stack's ACC with the lesson's linear law alone (no kinematic braking).
PLAIN_CTH = str(Path(__file__).parent / 'data' / 'plain_cth.yaml')


def acc_run(out, *extra):
    """The plain CTH ACC alone (no supervisor, no kinematic braking) on the truck of
    lead_brake_stop: it runs into the lead."""
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario',
                           'lead_brake_stop', '--params', 'supervised', '--params', PLAIN_CTH,
                           '--out', str(out), '--quiet', *extra], capture_output=True,
                          text=True, timeout=300)
    return proc, json.loads((out / 'metrics.json').read_text())


def assert_collision_fails(proc, metrics):
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert metrics['ok'] is False
    assert metrics['collision']['t_s'] == pytest.approx(15.71)
    assert metrics['preventable'] is True and metrics['reference_margin_m'] > 30.0
    assert 'COLLISION at t = 15.71 s, relative speed 5.75 m/s' in proc.stdout
    assert 'result                  FAILED' in proc.stdout
    assert metrics['samples'] == 1572, 'the drive ended at the contact'
    assert not [e for e in metrics['errors'] if 'missing' in e or 'lost' in e]


@pytest.mark.ros
@pytest.mark.slow
def test_a_collision_fails_the_drive_in_one_process(tmp_path):
    assert_collision_fails(*acc_run(tmp_path / 'crash', '--in-process'))


@pytest.mark.ros
@pytest.mark.slow
def test_a_collision_fails_the_drive_with_a_process_per_node_and_in_acc_analyze(tmp_path):
    out = tmp_path / 'crash'
    proc, metrics = acc_run(out)
    assert_collision_fails(proc, metrics)
    assert metrics['node_exit_codes']['vehicle_sim'] == 3, 'the simulator says how it ended'
    report = json.loads((out / 'reports' / 'vehicle_sim.json').read_text())
    assert report['collision']['t_s'] == pytest.approx(15.71)
    analysis = subprocess.run([sys.executable, '-m', 'acc_recordings.analyze', str(out),
                               '--no-plots'], capture_output=True, text=True, timeout=120)
    assert analysis.returncode == 1, analysis.stdout + analysis.stderr
    assert 'COLLISION at t = 15.71 s' in analysis.stdout
    analyzed = json.loads((out / 'analysis' / 'metrics.json').read_text())
    assert analyzed['ok'] is False and analyzed['collision'] == metrics['collision']
    assert analyzed['preventable'] is True
    assert analyzed['reference_margin_m'] == pytest.approx(metrics['reference_margin_m'])


@pytest.mark.ros
@pytest.mark.slow
def test_a_collision_fails_the_drive_without_a_recording(tmp_path):
    assert_collision_fails(*acc_run(tmp_path / 'crash', '--in-process', '--no-record'))


@pytest.mark.slow  # over 5 s: the full suite, not the fast tier
def test_a_stale_lead_speed_during_hard_braking_is_caught_and_the_truck_stops_behind():
    """Issue 21's stale sensor: the laden truck at 25 m/s, the lead braking at 6-7 m/s^2 and its
    range rate repeating its last value for 1.5 s from the moment it brakes.  Believing the
    frozen value the stack hit the lead at about 10 m/s (it still does with both checks
    switched off: no repeat check, the range/range-rate gate at 100 deviations).  Each check
    alone keeps 2 m wherever the reference stops in time: the repeat check by leaving the
    stale channel out from its first repeat (no fault needed: the range carries the track),
    the range against the range rate by catching it (a FAULT of the sensor)."""
    import dataclasses

    from acc_studies.batch import simulate_batch
    from vehicle_sim.families import batch_scenario
    with open(scenario_path('truck_brake_laden_flat'), encoding='utf-8') as handle:
        base = yaml.safe_load(handle)
    decel = np.array([6.0, 6.5, 7.0])
    values = {'speed_mps': 25.0, 'headway_s': 1.7, 'decel_mps2': decel, 'brake_at_s': 5.0,
              'sensors.lead_speed.dropout_at_s': 5.0, 'sensors.lead_speed.dropout_s': 1.5}
    scenario = batch_scenario('lead_braking', base, values, 20.0)

    def drive(**changes):
        sup = dataclasses.replace(CONFIGS.supervisor, **changes)
        outer = dataclasses.replace(CONFIGS.outer, stale_repeats=changes.get(
            'stale_repeats', CONFIGS.outer.stale_repeats))
        return simulate_batch(scenario, dataclasses.replace(CONFIGS, supervisor=sup,
                                                            outer=outer))

    unchecked = drive(stale_repeats=0, range_rate_gate=100.0)
    assert np.all(unchecked['collision']), unchecked['min_gap_m']
    for changes in ({}, {'range_rate_gate': 100.0}, {'stale_repeats': 0}):
        checked = drive(**changes)
        assert np.all(checked['preventable'] == 1.0)
        assert not np.any(checked['collision']) and np.all(checked['min_gap_m'] >= MIN_GAP_M), (
            changes, checked['min_gap_m'])
        if changes.get('stale_repeats') == 0:
            assert np.all(checked['fault_s'] > 0.0)  # caught by the range against the rate
