"""The whole closed loop without ROS: the same cores the nodes call, in the graph's data flow.

This is what the node graph computes, sample for sample, written as one loop over the pure
cores (no law is re-implemented here).  It serves three purposes: a fast oracle for the graph
tests, batch studies over arrays of scenarios (every core broadcasts), and the baseline of the
speed benchmarks.

Data flow per sample ``k`` (as between the nodes):

* vehicle_sim observes ``t_k``: lead and ego state, grade, acceleration over the last interval;
* acc_outer: ``a_ref`` from gap and speeds;
* adaptive_inner: ``T_k`` from ``a_ref``, ``v_k``, grade, then adapts theta_hat;
* rls_monitor: folds in the interval ``[t_k-1, t_k]``: torque ``T_k-1``, acceleration realised
  over it, grade at ``t_k-1``, speed ``v_k``;
* vehicle_sim applies ``T_k``.

The final state (``t_N``, after the last control sample) is observed and answered too, so every
series has ``N + 1`` samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from acc_outer.policy import OuterConfig, accel_reference, gap
from adaptive_inner.law import AdaptiveConfig, AdaptiveInnerLoop
from rls_monitor.rls import RlsConfig, RlsEstimator
from vehicle_sim.plant import WorldSim
from vehicle_sim.scenario import Scenario


@dataclass
class LoopConfigs:
    """Configurations of the three controllers (defaults: the lesson's)."""

    outer: OuterConfig = field(default_factory=OuterConfig)
    inner: AdaptiveConfig = field(default_factory=AdaptiveConfig)
    rls: RlsConfig = field(default_factory=RlsConfig)


#: Series recorded per sample by :func:`simulate` (graph semantics: values at stamp t_k).
SERIES = ('t', 'x_lead', 'v_lead', 'x_ego', 'v_ego', 'accel_ego', 'grade', 'gain_true', 'gap',
          'desired_gap', 'a_ref', 'v_c', 'a_c', 'e', 'torque', 'torque_raw', 'theta',
          'b_hat', 'a0_hat', 'a1_hat', 'a2_hat', 'residual')


def simulate(scenario: Scenario, configs: LoopConfigs | None = None,
             batch_shape: tuple = ()) -> dict[str, np.ndarray]:
    """Run the closed loop over the whole scenario; returns series of ``N + 1`` samples."""
    configs = configs or LoopConfigs()
    world = WorldSim(scenario, batch_shape)
    inner = AdaptiveInnerLoop(configs.inner, scenario.ego_v0_mps, batch_shape)
    rls = RlsEstimator(configs.rls, batch_shape)
    n = scenario.sample_count + 1
    log: dict[str, list] = {name: [] for name in SERIES}
    prev_torque = prev_grade = None
    while True:
        obs = world.observe()
        s = gap(obs.x_lead, obs.x_ego, configs.outer.vehicle_length_m)
        outer = accel_reference(configs.outer, s, obs.v_ego, obs.v_lead)
        out = inner.update(outer.a_ref, obs.v_ego, obs.grade_rad)
        if prev_torque is not None:
            rls.update(prev_torque, obs.v_ego, obs.accel_ego, prev_grade)
        physical = rls.physical
        values = (obs.t, obs.x_lead, obs.v_lead, obs.x_ego, obs.v_ego, obs.accel_ego,
                  obs.grade_rad, obs.gain, s, outer.desired_gap, outer.a_ref, out.v_c, out.a_c,
                  out.e, out.torque, out.torque_raw, out.theta, physical[..., 0],
                  physical[..., 1], physical[..., 2], physical[..., 3], rls.residual)
        for name, value in zip(SERIES, values):
            log[name].append(np.copy(value))
        prev_torque, prev_grade = out.torque, obs.grade_rad
        if world.finished:
            break
        world.advance(out.torque)
    result = {name: np.array(values) for name, values in log.items()}
    assert len(result['t']) == n
    return result


#: Columns of the lesson's CSV (section 9 listing) and how they map onto graph series.
LESSON_COLUMNS = ('time', 'gap', 'desired_gap', 'gap_error', 'ego_speed', 'lead_speed',
                  'command_speed', 'desired_acceleration', 'velocity_tracking_error',
                  'torque_command', 'true_propulsion_gain', 'estimated_propulsion_gain',
                  'estimated_a0', 'estimated_a1', 'estimated_a2', 'theta_0', 'theta_1',
                  'theta_2', 'theta_3', 'theta_4')


def lesson_table(series: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Re-index graph series (values at stamp t_k) into the lesson listing's CSV rows.

    The listing logs, in row ``k``, the quantities of sample ``k`` (gap, command speed, torque,
    ...) beside the state *after* its step: ego speed, theta_hat and the RLS estimate of row
    ``k`` are those the graph holds at ``t_k+1``.  Rows ``0 .. N-1`` are returned.
    """
    now = slice(0, -1)
    nxt = slice(1, None)
    theta_next = series['theta'][nxt]
    table = {
        'time': series['t'][now],
        'gap': series['gap'][now],
        'desired_gap': series['desired_gap'][now],
        'gap_error': series['gap'][now] - series['desired_gap'][now],
        'ego_speed': series['v_ego'][nxt],
        'lead_speed': series['v_lead'][now],
        'command_speed': series['v_c'][now],
        'desired_acceleration': series['a_c'][now],
        'velocity_tracking_error': series['e'][now],
        'torque_command': series['torque'][now],
        'true_propulsion_gain': series['gain_true'][now],
        'estimated_propulsion_gain': series['b_hat'][nxt],
        'estimated_a0': series['a0_hat'][nxt],
        'estimated_a1': series['a1_hat'][nxt],
        'estimated_a2': series['a2_hat'][nxt],
    }
    for i in range(5):
        table[f'theta_{i}'] = theta_next[..., i]
    return table
