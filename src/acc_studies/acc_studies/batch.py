"""Many different drives at once: the closed loop over a batch scenario, reduced as it runs.

:class:`~acc_studies.closed_loop.Loop` advances every member of a batch scenario (its own lead
motion, road, load, faults, seeds) through the same core calls as one vehicle; this module
keeps, per member, the figures a verification campaign asks for instead of the series (a
series of every member would take 2 MB per 80 s drive):

* ``min_gap_m`` (true bumper gap), ``min_ttc_s`` (true), ``collision``, ``collision_t_s``,
  ``collision_speed_mps`` (from the plant's contact detection);
* ``peak_jerk_mps3`` of the true acceleration, outside emergency braking and stops (the
  definition of :func:`acc_studies.metrics.safety_metrics`);
* ``max_tracking_error_mps`` of the inner loop, ``rls_settled_s`` (the time from which the
  gain estimate stays within ``RLS_SETTLED_REL`` of the true gain to the end; NaN when it is
  not there at the end), time in each supervisor mode, mode changes;
* ``preventable`` and ``reference_margin_m`` of :mod:`vehicle_sim.preventability`, for the
  same batch.

A member that collided is masked from then on (its figures stop; the batch goes on for the
others).  Optionally every ``keep_every``-th sample of a few series is kept, for plots.
"""

from __future__ import annotations

import numpy as np

from acc_studies.closed_loop import Loop, LoopConfigs
from collections import deque

from acc_common.kinematics import iso15622_decel, time_to_collision
from safety_supervisor.supervisor import Mode
from vehicle_sim.preventability import NotJudgeable, comfort_drive, reference_drive
from vehicle_sim.scenario import Scenario

#: The gain estimate counts as settled within this relative error of the true gain.
RLS_SETTLED_REL = 0.10

#: Figures per member, in the order of the sweep's table.
FIGURES = ('min_gap_m', 't_min_gap_s', 'min_ttc_s', 'peak_jerk_mps3', 'max_tracking_error_mps',
           'rls_settled_s', 'nominal_s', 'override_s', 'fault_s', 'fallback_s', 'partial_s',
           'warning_s', 'takeover_s', 'first_warning_s', 'first_partial_s', 'first_full_s',
           'transitions', 'collision', 'collision_t_s', 'collision_speed_mps', 'final_speed_mps',
           'preventable', 'reference_margin_m', 'comfort_margin_m', 'needless_emergency',
           'needless_partial', 'stuck_s', 'stuck', 'comfort_violation_s', 'end_t_s',
           'approaching_at_end')
#: Mid-approach: the ego moving (above 0.1 m/s) and closing on the lead faster than
#: APPROACH_CLOSING_MPS, or braking harder than APPROACH_BRAKING_MPS2 (true values).  A drive
#: given a horizon (:func:`simulate_batch`) ends at its first sample from the horizon on that
#: is not mid-approach, so its smallest gap is never cut off by the clock.
APPROACH_CLOSING_MPS = 0.2
APPROACH_BRAKING_MPS2 = 0.3
#: An emergency is needless where the comfort reference keeps at least this gap [m].
NEEDLESS_GAP_M = 2.0
#: Standing this long while the lead drives away and the ACC asks to go is ``stuck`` [s].
STUCK_S = 3.0
#: Comfort outside the interventions (ISO 15622's envelope of an ACC, judged on the true
#: acceleration while the supervisor, if any, has been in NOMINAL and done ramping out of full
#: braking for COMFORT_WINDOW_S, so an episode's jerk-limited ramp out belongs to the episode
#: (``sup_releasing`` on the supervisor's state), and the vehicle has moved for as
#: long (a window across a stop measures the stop's step to rest, not a jerk); the first
#: COMFORT_SETTLE_S of a drive are its engagement): a deceleration beyond the ISO figure at the
#: speed, an acceleration beyond ACCEL_COMFORT_MPS2, or a jerk averaged over COMFORT_WINDOW_S
#: beyond ISO's (2.5 m/s^3 above 20 m/s, 5 below 5), each with COMFORT_TOLERANCE of slack
#: for road load and noise.
COMFORT_SETTLE_S = 1.0
COMFORT_WINDOW_S = 1.0
COMFORT_TOLERANCE = 0.5
ACCEL_COMFORT_MPS2 = 2.0


def standing_for_nothing(v, v_lead, a_ref, mode) -> np.ndarray:
    """Per sample: at rest (0.1 m/s) although the lead moves away (above 1 m/s), the ACC asks
    to go (a_ref above 0.3 m/s^2) and no safety reason holds the vehicle (the supervisor, if
    there is one, in NOMINAL): what ``stuck`` counts."""
    mode = np.asarray(mode, dtype=float)
    calm = np.isnan(mode) | (mode == float(Mode.NOMINAL))
    return ((np.asarray(v) <= 0.1) & (np.asarray(v_lead) > 1.0)
            & (np.asarray(a_ref, dtype=float) > 0.3) & calm)

#: Series kept (decimated) when asked for.
KEPT_SERIES = ('t', 'gap_true', 'v_ego_true', 'v_lead_true', 'accel_true', 'sup_mode',
               'torque_cmd', 'b_hat', 'gain_true')


class RunningFigures:
    """The figures of :data:`FIGURES`, folded in one sample at a time (arrays per member)."""

    def __init__(self, batch_shape: tuple, dt_s: float, horizon_k: int | None = None) -> None:
        full = lambda value: np.full(batch_shape, value, dtype=float)  # noqa: E731
        self.dt = dt_s
        #: the sample index from which a member's drive may end (None: the scenario's end)
        self.horizon_k = horizon_k
        self.ended = np.zeros(batch_shape, dtype=bool)  # its figures are final
        self.end_t = full(np.nan)
        self.approaching = np.zeros(batch_shape, dtype=bool)  # at the last sample folded in
        self.min_gap = full(np.inf)
        self.t_min_gap = full(np.nan)
        self.min_ttc = full(np.inf)
        self.peak_jerk = full(0.0)
        self.max_error = full(0.0)
        self.last_unsettled = full(-np.inf)
        self.settled_now = np.zeros(batch_shape, dtype=bool)
        self.in_mode = {mode: full(0.0) for mode in Mode}
        self.transitions = full(0.0)
        self._mode = [full(np.nan), full(np.nan)]   # modes of the last two samples
        self._accel = full(np.nan)
        self._v = full(np.nan)
        self.k = 0
        self.final_speed = full(np.nan)
        self.warning_s, self.takeover_s = full(0.0), full(0.0)
        self.standing, self.stuck_s = full(0.0), full(0.0)
        self.first = {name: full(np.nan) for name in ('warning', 'partial', 'full')}
        self.comfort_violation_s = full(0.0)
        self._window_n = max(1, int(round(COMFORT_WINDOW_S / dt_s))) + 1
        self._window_span_s = (self._window_n - 1) * dt_s
        self._window: deque = deque(maxlen=self._window_n)
        self._calm_for = full(0.0)  # samples in a row without an intervention
        self._moving_for = full(0.0)  # samples in a row above 0.1 m/s

    def add(self, values: dict) -> None:
        obs = values['truth']
        t = obs.t
        collided = np.isfinite(obs.collision_speed_mps)
        ended = self.ended
        live = ~collided & ~ended  # members still driving
        gap = np.where(collided, 0.0, obs.gap_m)  # at rest against the lead from contact on
        closer = (gap < self.min_gap) & ~ended
        self.t_min_gap = np.where(closer, t, self.t_min_gap)
        self.min_gap = np.where(closer, gap, self.min_gap)
        ttc = time_to_collision(obs.gap_m, obs.v_ego, obs.v_lead)
        self.min_ttc = np.where(live, np.minimum(self.min_ttc, ttc), self.min_ttc)
        mode = np.broadcast_to(np.asarray(values['sup_mode'], dtype=float), live.shape)
        accel, v = obs.accel_ego, obs.v_ego
        if self.k >= 2:  # nothing was applied before t_0
            jerk = np.abs(accel - self._accel) / self.dt
            emergency = (float(Mode.OVERRIDE), float(Mode.PARTIAL))
            excluded = (np.isin(self._mode[0], emergency) | np.isin(self._mode[1], emergency)
                        | (v <= 0.0) | (self._v <= 0.0) | ~live)
            self.peak_jerk = np.where(excluded, self.peak_jerk,
                                      np.fmax(self.peak_jerk, jerk))
        e = np.abs(np.asarray(values['e'], dtype=float))
        self.max_error = np.where(live, np.fmax(self.max_error, e), self.max_error)
        with np.errstate(divide='ignore', invalid='ignore'):
            error = np.abs(np.asarray(values['b_hat']) / obs.gain - 1.0)
        self.settled_now = np.where(ended, self.settled_now, error <= RLS_SETTLED_REL)
        self.last_unsettled = np.where(live & ~self.settled_now, t, self.last_unsettled)
        for m, total in self.in_mode.items():
            total += np.where(live & (mode == float(m)), self.dt, 0.0)
        idle = live & standing_for_nothing(v, obs.v_lead, values['a_ref'], mode)
        self.standing = np.where(idle, self.standing + self.dt, 0.0)
        self.stuck_s = np.maximum(self.stuck_s, self.standing)
        warning = np.asarray(values.get('sup_warning', np.nan), dtype=float) == 1.0
        takeover = np.asarray(values.get('sup_takeover', np.nan), dtype=float) == 1.0
        self.warning_s += np.where(live & warning, self.dt, 0.0)
        self.takeover_s += np.where(live & takeover, self.dt, 0.0)
        for name, now in (('warning', warning), ('partial', mode == float(Mode.PARTIAL)),
                          ('full', mode == float(Mode.OVERRIDE))):
            first = self.first[name]
            self.first[name] = np.where(np.isnan(first) & now & live, t, first)
        releasing = np.asarray(values.get('sup_releasing', np.nan), dtype=float) == 1.0
        self._comfort(t, live, np.where(releasing, float(Mode.OVERRIDE), mode),
                      np.asarray(accel, dtype=float), np.asarray(v, dtype=float))
        changed = live & np.isfinite(self._mode[0]) & (mode != self._mode[0])
        self.transitions += changed
        self._mode = [mode.copy(), self._mode[0]]
        self._accel, self._v = np.asarray(accel, dtype=float), np.asarray(v, dtype=float)
        self.final_speed = np.where(ended, self.final_speed, np.asarray(v, dtype=float))
        self.approaching = np.where(ended, self.approaching, (v > 0.1) & (
            (v - obs.v_lead > APPROACH_CLOSING_MPS) | (accel < -APPROACH_BRAKING_MPS2)))
        if self.horizon_k is not None and self.k >= self.horizon_k:
            done = live & ~self.approaching
            self.end_t = np.where(done, t, self.end_t)
            self.ended = ended | done
        self.k += 1

    def _comfort(self, t: float, live, mode, accel, v) -> None:
        """Fold one sample into ``comfort_violation_s`` (see :data:`COMFORT_SETTLE_S`)."""
        calm = np.isnan(mode) | (mode == float(Mode.NOMINAL))
        self._calm_for = np.where(calm, self._calm_for + 1.0, 0.0)
        self._moving_for = np.where(v > 0.1, self._moving_for + 1.0, 0.0)
        if self.k >= 1:  # t_0's acceleration is a placeholder: nothing was applied before it
            self._window.append(accel)
        if t < COMFORT_SETTLE_S:
            return
        if len(self._window) < self._window_n:
            return
        tol = COMFORT_TOLERANCE
        bad = (-accel > iso15622_decel(v) + tol) | (accel > ACCEL_COMFORT_MPS2 + tol)
        jerk = np.abs(accel - self._window[0]) / self._window_span_s
        bad |= jerk > iso15622_decel(v, 5.0, 2.5) + tol  # ISO 15622's jerk, 5 to 2.5 m/s^3
        moving = (live & (self._calm_for >= self._window_n)
                  & (self._moving_for >= self._window_n))
        self.comfort_violation_s += np.where(moving & bad, self.dt, 0.0)

    def result(self, world) -> dict[str, np.ndarray]:
        settled = np.where(self.settled_now, np.where(np.isfinite(self.last_unsettled),
                                                      self.last_unsettled + self.dt, 0.0),
                           np.nan)
        collided = world.collided
        return {'min_gap_m': self.min_gap, 't_min_gap_s': self.t_min_gap,
                'min_ttc_s': self.min_ttc, 'peak_jerk_mps3': self.peak_jerk,
                'max_tracking_error_mps': self.max_error, 'rls_settled_s': settled,
                'nominal_s': self.in_mode[Mode.NOMINAL],
                'override_s': self.in_mode[Mode.OVERRIDE], 'fault_s': self.in_mode[Mode.FAULT],
                'fallback_s': self.in_mode[Mode.FALLBACK], 'transitions': self.transitions,
                'partial_s': self.in_mode[Mode.PARTIAL], 'warning_s': self.warning_s,
                'takeover_s': self.takeover_s, 'first_warning_s': self.first['warning'],
                'first_partial_s': self.first['partial'], 'first_full_s': self.first['full'],
                'stuck_s': self.stuck_s, 'stuck': self.stuck_s > STUCK_S,
                'comfort_violation_s': self.comfort_violation_s,
                'collision': collided.copy(), 'collision_t_s': np.array(world.collision_t),
                'collision_speed_mps': np.array(world.collision_speed),
                'final_speed_mps': self.final_speed,
                'end_t_s': np.where(self.ended, self.end_t, np.where(
                    collided, np.array(world.collision_t), world.t)),
                'approaching_at_end': ~self.ended & ~collided & self.approaching}


def simulate_batch(scenario: Scenario, configs: LoopConfigs | None = None,
                   keep_every: int | None = None, judge: bool = True,
                   progress=None, horizon_s: float | None = None) -> dict[str, np.ndarray]:
    """Drive every member of ``scenario`` (a batch scenario, or one world) with the stack of
    ``configs``; returns the figures of :data:`FIGURES` per member (arrays of the batch
    shape) and, with ``keep_every``, the series of :data:`KEPT_SERIES` at every
    ``keep_every``-th sample (``series/<name>``, shape ``(samples, members)``).

    ``horizon_s`` (below the scenario's duration, which is then the longest a drive may
    take): each member's drive ends at its first sample from the horizon's last on that is not
    mid-approach (:data:`APPROACH_CLOSING_MPS`), its figures final from there (``end_t_s``,
    that sample's time; a drive of the member's scenario with ``end_t_s - dt`` as its duration
    is the same drive); the batch stops when every member has ended.  A member still
    mid-approach at the scenario's end is ``approaching_at_end``.  Without it every member
    drives the whole scenario.

    ``judge`` runs the preventability reference on the same batch; ``progress(samples)`` is
    called now and then with the samples done since the last call.
    """
    loop = Loop(scenario, configs)
    horizon_k = None
    if horizon_s is not None and horizon_s < scenario.duration_s:
        horizon_k = int(horizon_s / scenario.dt_s + 1e-6) + 1  # the last sample's index
    figures = RunningFigures(loop.batch_shape, scenario.dt_s, horizon_k)
    kept: dict[str, list] = {name: [] for name in KEPT_SERIES} if keep_every else {}
    done = 0
    while not loop.finished and not np.all(figures.ended | loop.world.collided):
        values = loop.step()
        figures.add(values)
        if keep_every and (figures.k - 1) % keep_every == 0:
            obs = values['truth']
            row = {'t': np.full(loop.batch_shape, obs.t), 'gap_true': obs.gap_m,
                   'v_ego_true': obs.v_ego, 'v_lead_true': obs.v_lead,
                   'accel_true': obs.accel_ego, 'sup_mode': values['sup_mode'],
                   'torque_cmd': values['torque_cmd'], 'b_hat': values['b_hat'],
                   'gain_true': obs.gain}
            for name in KEPT_SERIES:
                kept[name].append(np.broadcast_to(np.asarray(row[name], dtype=float),
                                                  loop.batch_shape).copy())
        done += 1
        if progress is not None and done % 200 == 0:
            progress(200)
    if progress is not None and done % 200:
        progress(done % 200)
    result = figures.result(loop.world)
    nan = np.full(loop.batch_shape, np.nan)
    result['preventable'], result['reference_margin_m'] = nan.copy(), nan.copy()
    result['comfort_margin_m'] = nan.copy()
    if judge:
        try:
            reference = reference_drive(scenario)
            result['preventable'] = np.broadcast_to(reference.preventable,
                                                    loop.batch_shape).copy()
            result['reference_margin_m'] = np.broadcast_to(reference.margin_m,
                                                           loop.batch_shape).copy()
        except NotJudgeable:
            pass
        result['comfort_margin_m'] = np.broadcast_to(comfort_drive(scenario),
                                                     loop.batch_shape).copy()
    roomy = result['comfort_margin_m'] >= NEEDLESS_GAP_M  # NaN (not judged): False
    result['needless_emergency'] = roomy & (result['override_s'] > 0.0)
    result['needless_partial'] = roomy & (result['partial_s'] > 0.0)
    for name, rows in kept.items():
        result[f'series/{name}'] = np.array(rows)
    return result
