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

With a supervisor (``LoopConfigs.supervisor``, the graph of ``acc-run --supervisor``) the inner
loop's torque is a request: the safety supervisor decides what the vehicle gets, the inner loop
learns from the powertrain status (gear, applied torque) whether it was overridden, and the RLS
folds in the applied command.  ``hang_at_s`` silences the inner loop from that time on (a
controller that stops publishing): the supervisor then answers without a request, as its
watchdog does in the graph once the wall-clock timeout has passed.

The final state (``t_N``, after the last control sample) is observed and answered too, so every
series has ``N + 1`` samples; a drive that ends in a collision ends at the sample of contact
(the simulator ends it there too), so its series are shorter (:func:`collision_of`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from acc_outer.policy import OuterConfig, OuterLoop, gap
from adaptive_inner.law import AdaptiveConfig, AdaptiveInnerLoop
from rls_monitor.rls import GearRls, RlsConfig
from safety_supervisor.supervisor import Supervisor, SupervisorConfig
from vehicle_sim.plant import WorldSim
from vehicle_sim.scenario import Scenario


@dataclass(frozen=True)
class LoopConfigs:
    """Configurations of the controllers (defaults: the lesson's); frozen, like each of them."""

    outer: OuterConfig = field(default_factory=OuterConfig)
    inner: AdaptiveConfig = field(default_factory=AdaptiveConfig)
    rls: RlsConfig = field(default_factory=RlsConfig)
    #: The safety supervisor on the command path; None = the lesson's graph.
    supervisor: SupervisorConfig | None = None
    #: The inner loop joins the powertrain status (gear, applied torque); the supervised
    #: graph always does.
    inner_uses_status: bool = False
    #: Lead-vehicle length the supervisor assumes [m].
    supervisor_vehicle_length_m: float = 4.8


def loop_configs(params: dict[str, dict], supervised: bool = False) -> LoopConfigs:
    """The configurations a graph's ROS parameters give (per node name, as
    :func:`acc_bringup.graph.merged_parameters` merges them); node-level parameters that are
    not part of a core (wiring, timeouts) are left out."""
    from acc_common.config import field_specs, replace

    def core(cls, name):
        own = params.get(name, {})
        return replace(cls(), **{f.name: own[f.name] for f in field_specs(cls)
                                 if f.name in own})
    sup = params.get('safety_supervisor', {})
    return LoopConfigs(outer=core(OuterConfig, 'acc_outer'),
                       inner=core(AdaptiveConfig, 'adaptive_inner'),
                       rls=core(RlsConfig, 'rls_monitor'),
                       supervisor=core(SupervisorConfig, 'safety_supervisor') if supervised
                       else None,
                       inner_uses_status=supervised or bool(
                           params.get('adaptive_inner', {}).get('use_powertrain_status')),
                       supervisor_vehicle_length_m=float(sup.get('vehicle_length_m', 4.8)))


#: Series recorded per sample by :func:`simulate` (graph semantics: values at stamp t_k).
SERIES = ('t', 'x_lead', 'v_lead', 'x_ego', 'v_ego', 'accel_ego', 'grade', 'gain_true', 'gap',
          'desired_gap', 'a_ref', 'v_c', 'a_c', 'e', 'torque', 'torque_raw', 'theta',
          'b_hat', 'a0_hat', 'a1_hat', 'a2_hat', 'residual', 'gear', 'mass_true',
          'inner_gated', 'inner_overridden', 'mass_hat', 'rls_frozen', 'rls_gear',
          'torque_cmd', 'sup_mode', 'safe_gap', 'ttc', 'accel_cmd', 'gap_true',
          'collision_speed', 'sup_brake_decel', 'friction_meas', 'friction_true', 'friction_used',
          'sup_warning', 'sup_takeover', 'sup_required_decel', 'lead_accel_track',
          'sup_releasing', 'rls_changes')


class Loop:
    """The controllers of the graph around one world, advanced one sample per :meth:`step`.

    One vehicle (``batch_shape=()``, what :func:`simulate` and the tests' oracle use) or a
    batch: copies of a scenario, or the members of a batch scenario, each with its own world
    and its own controllers' state (supervisor, per-gear banks and all), through the same
    calls.  A member that collided stays where it touched the lead until the batch ends.
    """

    def __init__(self, scenario: Scenario, configs: LoopConfigs | None = None,
                 batch_shape: tuple | None = None, hang_at_s: float | None = None,
                 platoon: bool = False) -> None:
        self.configs = configs = configs or LoopConfigs()
        self.scenario = scenario
        self.world = WorldSim(scenario, batch_shape, platoon)  # platoon: a string of members
        self.batch_shape = shape = self.world.batch_shape
        self.hang_at_s = hang_at_s
        # made at the first sample from the measured speed, as the node does
        self.inner: AdaptiveInnerLoop | None = None
        self.outer = OuterLoop(configs.outer, shape)
        self.rls = GearRls(configs.rls, shape)
        self.supervisor = (Supervisor(configs.supervisor, shape)
                           if configs.supervisor is not None else None)
        self.uses_status = configs.inner_uses_status or self.supervisor is not None
        self._nan = np.full(shape, np.nan)
        self._prev: Any = None  # (command, grade, gear) of t_k-1
        self._last_request_t = 0.0
        self._out: Any = None  # the inner loop's last output (InnerOutput)

    def step(self) -> dict:
        """Observe, decide and log sample ``k`` (the values of :data:`SERIES`, by name), then
        apply the command unless the drive is over (:attr:`finished`)."""
        configs, world, nan = self.configs, self.world, self._nan
        obs = world.observe()     # the truth (series of the truth topic)
        m = world.measure()       # what the sensors report: all the controllers see
        s = gap(m.x_lead, m.x_ego, configs.outer.vehicle_length_m)
        outer = self.outer.update(self.scenario.dt_s if obs.k else 0.0, s, m.v_ego, m.v_lead,
                                  m.friction, obs.grade_rad)
        silent = self.hang_at_s is not None and obs.t >= self.hang_at_s
        if self.inner is None:
            self.inner = AdaptiveInnerLoop(configs.inner, m.v_ego, self.batch_shape)
        inner = self.inner
        if not silent:
            self._out = inner.update(outer.a_ref, m.v_ego, obs.grade_rad,
                                          obs.gear if self.uses_status else None,
                                          obs.torque_applied if self.uses_status and obs.k > 0
                                          else None, m.friction,
                                          obs.torque_accepted if self.uses_status and obs.k > 0
                                          else None)
            self._last_request_t = obs.t
        out = self._out
        if out is None:
            raise ValueError(f'hang_at_s={self.hang_at_s}: the controller must run at least '
                             'once')
        command = out.torque
        sup = None
        if self.supervisor is not None:
            cfg = self.supervisor.cfg
            s_sup = gap(m.x_lead, m.x_ego, configs.supervisor_vehicle_length_m)
            age = 0.0 if not silent else max(obs.t - self._last_request_t,
                                             cfg.watchdog_timeout_s + 1e-9)
            sup = self.supervisor.command(self.scenario.dt_s if obs.k else 0.0, s_sup,
                                          m.v_ego, m.v_lead, None if silent else out.torque,
                                          age, obs.gear, m.accel_ego, obs.grade_rad,
                                          m.friction)
            command = sup.torque_nm
        rls = self.rls
        if self._prev is not None:
            rls.update(self._prev[0], m.v_ego, m.accel_ego, self._prev[1], self._prev[2],
                       m.friction)
        physical = rls.physical
        values = {'t': obs.t, 'x_lead': m.x_lead, 'v_lead': m.v_lead, 'x_ego': m.x_ego,
                  'v_ego': m.v_ego, 'accel_ego': m.accel_ego, 'grade': obs.grade_rad,
                  'gain_true': obs.gain, 'gap': s, 'desired_gap': outer.desired_gap,
                  'a_ref': outer.a_ref}
        if silent:
            values.update(v_c=nan, a_c=nan, e=nan, torque=nan, torque_raw=nan,
                          theta=np.full(self.batch_shape + (5,), np.nan), inner_gated=nan,
                          inner_overridden=nan)
        else:
            values.update(v_c=out.v_c, a_c=out.a_c, e=out.e, torque=out.torque,
                          torque_raw=out.torque_raw, theta=out.theta, inner_gated=out.gated,
                          inner_overridden=out.overridden)
        values.update(b_hat=physical[..., 0], a0_hat=physical[..., 1],
                      a1_hat=physical[..., 2], a2_hat=physical[..., 3], residual=rls.residual,
                      gear=obs.gear, mass_true=obs.mass_kg, mass_hat=rls.mass_kg(),
                      rls_frozen=rls.frozen, rls_gear=rls.gear, rls_changes=rls.changes,
                      torque_cmd=command,
                      gap_true=obs.gap_m, collision_speed=obs.collision_speed_mps,
                      friction_meas=m.friction, friction_true=obs.friction,
                      friction_used=obs.friction_used)
        if sup is not None:
            values.update(sup_mode=sup.mode, safe_gap=sup.safe_gap_m, ttc=sup.ttc_s,
                          accel_cmd=sup.accel_cmd_mps2, sup_brake_decel=sup.brake_decel_mps2,
                          sup_warning=sup.warning, sup_takeover=sup.takeover,
                          sup_required_decel=sup.required_decel_mps2,
                          lead_accel_track=sup.lead_accel_mps2, sup_releasing=sup.releasing)
        else:
            values.update(sup_mode=nan, safe_gap=nan, ttc=nan, accel_cmd=nan,
                          sup_brake_decel=nan, sup_warning=nan, sup_takeover=nan,
                          sup_required_decel=nan, lead_accel_track=nan, sup_releasing=nan)
        # the truth the metrics of a batch need (not series of the graph)
        values['truth'] = obs
        self._prev = (command, obs.grade_rad, obs.gear)
        if not world.finished:
            world.advance(command)
            self.finished = False
        else:
            self.finished = True
        return values

    finished = False


def simulate(scenario: Scenario, configs: LoopConfigs | None = None,
             batch_shape: tuple | None = None,
             hang_at_s: float | None = None, platoon: bool = False) -> dict[str, np.ndarray]:
    """Run the closed loop over the whole scenario; returns series of ``N + 1`` samples (fewer
    when it ends in a collision), every series whole (for long batches use
    :func:`simulate_batch`, which keeps figures per member, not series).

    Series that do not apply (the supervisor's without one) are NaN.  ``platoon``: the members
    of a batch scenario are one string of followers (:class:`vehicle_sim.plant.WorldSim`).
    """
    loop = Loop(scenario, configs, batch_shape, hang_at_s, platoon)
    log: dict[str, list] = {name: [] for name in SERIES}
    while not loop.finished:
        values = loop.step()
        for name in SERIES:
            log[name].append(values[name])  # converted once at the end, not per sample
    result = {name: np.array(values, dtype=float) for name, values in log.items()}
    assert len(result['t']) == scenario.sample_count + 1 or np.all(loop.world.collided)
    return result


def collision_of(series: dict[str, np.ndarray]) -> dict[str, float] | None:
    """The drive's collision, from the simulator's truth: ``{'t_s', 'relative_speed_mps'}`` of
    the first contact, or None.  A drive whose truth is missing (an older recording) falls back
    to a non-positive gap of the outer loop's measurement."""
    speed = series.get('collision_speed')
    if speed is not None and np.any(np.isfinite(speed)):
        k = int(np.flatnonzero(np.isfinite(speed))[0])
        return {'t_s': float(series['t'][k]), 'relative_speed_mps': float(speed[k])}
    gap_true = series.get('gap_true')
    if gap_true is not None and np.any(np.isfinite(gap_true)):
        return None  # the truth was there, and no contact in it
    gap_ = series.get('gap')
    if gap_ is not None and np.any(gap_ <= 0.0):
        k = int(np.flatnonzero(gap_ <= 0.0)[0])
        return {'t_s': float(series['t'][k]),
                'relative_speed_mps': float(series['v_ego'][k] - series['v_lead'][k])}
    return None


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
