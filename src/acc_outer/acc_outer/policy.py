"""Constant-time-headway (CTH) spacing policy: gap and speeds into an acceleration reference.

Pure numpy, no ROS: every function takes scalars or arrays of any matching shape, so the same code
serves the node (one vehicle) and batch studies (an array of scenarios).

References
----------
Lesson section 3 (equations of 3, 3.1 and 3.2); Ioannou & Chien (1993).
"""

from __future__ import annotations

import math

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from acc_common.types import Real

from acc_common.config import check_ranges, param, require
from acc_common.elementwise import clip, isfinite, logical_and, maximum, minimum, where
from acc_common.kinematics import iso15622_decel, required_decel
from acc_common.road import GRAVITY_MPS2, accel_range, plausible_friction, tyre_limits
from acc_common.tracker import LeadTracker, TrackNoise

#: Modes reported in :class:`OuterOutput.mode`.
MODE_GAP = 0.0
MODE_SPEED = 1.0
#: A tracked lead deceleration beyond this is not braking (a track starting) [m/s^2].
LEAD_DECEL_MAX_MPS2 = 10.0
#: The reserve's cap on a_ref falls from accel_max to 0 over this much of needed deceleration
#: beyond its limit, and eases off at most this hard past it [m/s^2].
RESERVE_BAND_MPS2 = 0.5
RESERVE_EASE_MPS2 = 0.5
#: The reserve caps a_ref fully from this much faster than the lead on (none at its speed) [m/s].
RESERVE_CLOSING_MPS = 1.0


@dataclass(frozen=True)
class OuterConfig:
    """Gains and limits of the CTH policy; defaults are the lesson's (section 9 listing)."""

    vehicle_length_m: float = param(4.8, 'Effective lead-vehicle length L in s = x_L - x - L [m]',
                                    0.0, 30.0)
    standstill_gap_m: float = param(8.0, 'Standstill gap s0 of the policy s_d = s0 + h v [m]',
                                    0.5, 50.0)
    time_headway_s: float = param(1.4, 'Constant time headway h [s]', 0.1, 5.0)
    speed_setpoint_mps: float = param(30.0, 'Driver set speed v_set [m/s]', 0.0, 70.0)
    kp_gap: float = param(0.28, 'Gap-mode spacing-error gain k_p [1/s^2]', 1e-4, 10.0)
    kd_relative_speed: float = param(0.75, 'Gap-mode relative-speed gain k_d [1/s]', 1e-4, 10.0)
    kp_speed: float = param(0.60, 'Speed-mode gain k_v^s [1/s]', 1e-4, 10.0)
    accel_min_mps2: float = param(-3.5, 'Lower saturation a_min of a_ref [m/s^2]', -15.0, 0.0)
    accel_max_mps2: float = param(2.0, 'Upper saturation a_max of a_ref [m/s^2]', 0.0, 10.0)
    stop_speed_mps: float = param(0.0, 'Stop-and-go: below this speed, behind a lead slower '
                                  'than it and within stop_gap_margin of s_d, a_ref is at most '
                                  '-stop_decel, so the car stops and waits for the lead to '
                                  'drive off instead of creeping up [m/s]; 0 = off', 0.0, 5.0)
    stop_gap_margin_m: float = param(2.0, 'Stop-and-go: stop when the gap error is below this '
                                     '[m]', 0.0, 50.0)
    stop_decel_mps2: float = param(1.0, 'Deceleration that completes a stop [m/s^2]', 0.05,
                                   5.0)
    friction_use_share: float = param(0.9, 'Share of the road-condition input\'s friction '
                                      'coefficient a_ref may use: no reference beyond what '
                                      'the road carries (acc_common.road) [-]', 0.1, 1.0)
    drive_axle_load_share: float = param(0.6, 'The driven axle\'s share of the normal load '
                                         '(the vehicle\'s calibration): the most the road '
                                         'carries when accelerating [-]', 0.05, 1.0)
    # the ACC inside its own envelope (docs/safety.md, "The ACC's envelope"); off in the
    # lesson's drive, which stays the listing's
    kinematic_braking: bool = param(False, 'Brake as the kinematics need: a_ref at most minus '
                                    'kinematic_gain x the constant deceleration that stops '
                                    'kinematic_gap_m behind the lead (its own track of the '
                                    'lead: speed and braking), so the ACC brakes early and '
                                    'evenly instead of when the linear law reacts; a take-over '
                                    'request where that exceeds its ISO 15622 authority')
    kinematic_gap_m: float = param(5.0, 'The gap the kinematic braking stops behind the lead '
                                   '(the policy stops at standstill_gap_m itself) [m]', 0.0,
                                   50.0)
    kinematic_gain: float = param(1.2, 'Kinematic braking asks this multiple of the needed '
                                  'deceleration (a margin for a lead braking harder) [-]', 1.0,
                                  3.0)
    kinematic_dead_time_s: float = param(0.5, 'Time from the reference to the deceleration it '
                                         'asks, in the needed deceleration (the inner loop, '
                                         'the actuator) [s]', 0.0, 3.0)
    kinematic_onset_mps2: float = param(0.3, 'Needed deceleration from which kinematic braking '
                                        'starts to cap a_ref; it caps it fully from twice '
                                        'this plus 0.4 [m/s^2]', 0.0, 5.0)
    authority_low_speed_mps2: float = param(5.0, 'The ACC\'s braking authority below 5 m/s '
                                            '(ISO 15622; linear to the next above 20 m/s): '
                                            'needed beyond it, a take-over request [m/s^2]',
                                            0.5, 10.0)
    authority_mps2: float = param(3.5, 'The ACC\'s braking authority above 20 m/s (ISO 15622) '
                                  '[m/s^2]', 0.5, 10.0)
    reserve_lead_decel_mps2: float = param(0.0, 'Kinematic braking: the ACC closes in on a '
                                           'lead only while a lead braking this hard would '
                                           'need at most reserve_share of its authority (the '
                                           'needed deceleration of kinematic_braking), and '
                                           'eases off beyond (at most RESERVE_EASE_MPS2); 0: '
                                           'no reserve [m/s^2]', 0.0, 10.0)
    reserve_share: float = param(0.9, 'Kinematic braking: the share of the ACC\'s authority '
                                 'the reserve may use [-]', 0.1, 1.0)
    range_noise_m: float = param(0.25, 'Lead track (kinematic braking): standard deviation of '
                                 'the measured gap [m]', 1e-3, 10.0)
    lead_speed_noise_mps: float = param(0.1, 'Lead track (kinematic braking): standard '
                                        'deviation of the measured lead speed [m/s]', 1e-3,
                                        10.0)
    stale_repeats: int = param(1, 'Lead track (kinematic braking): a range or lead-speed '
                               'reading equal to the one before this many times running is '
                               'stale and not taken; 0: every reading taken [-]', 0, 1000)

    def __post_init__(self) -> None:
        check_ranges(self)
        require(self.accel_min_mps2 < self.accel_max_mps2,
                f'accel_min_mps2={self.accel_min_mps2} must be below '
                f'accel_max_mps2={self.accel_max_mps2}')


class OuterOutput(NamedTuple):
    """Result of :func:`accel_reference`: arrays of the broadcast input shape, or numbers
    for numbers (one vehicle)."""

    a_ref: Real        #: saturated acceleration reference [m/s^2]
    desired_gap: Real  #: s_d = s0 + h v [m]
    gap_error: Real    #: e_s = s - s_d [m]
    relative_speed: Real  #: dv = v_L - v [m/s]
    a_gap: Real        #: gap-mode acceleration k_p e_s + k_d dv [m/s^2]
    a_speed: Real      #: speed-mode acceleration k_v^s (v_set - v) [m/s^2]
    mode: Real         #: MODE_GAP or MODE_SPEED, whichever the min selected
    saturated: Real    #: -1 at a_min, +1 at a_max, 0 inside
    stopping: Real     #: bool: the stop-and-go stop completes a stop
    required_decel: Real = 0.0  #: kinematic braking: the deceleration needed [m/s^2]
    takeover: Real = False      #: kinematic braking: needed beyond the ACC's authority


def gap(x_lead: Real, x_ego: Real, vehicle_length_m: float) -> Real:
    """Bumper-to-bumper gap ``s = x_L - x - L`` [m]."""
    return x_lead - x_ego - vehicle_length_m


def road_accel_limits(cfg: OuterConfig, friction: Real, grade_rad: Real) -> tuple[Real, Real]:
    """``[a_min, a_max]`` no wider than the road allows at ``friction_use_share`` of the
    reported friction (:func:`acc_common.road.accel_range`); the configured limits alone while
    the report is invalid (the supervisor answers that)."""
    limits = tyre_limits(cfg.friction_use_share * friction, grade_rad, GRAVITY_MPS2,
                         cfg.drive_axle_load_share)
    lo, hi = accel_range(limits, grade_rad, GRAVITY_MPS2)
    known = plausible_friction(friction)
    return (where(known, maximum(cfg.accel_min_mps2, lo), cfg.accel_min_mps2),
            where(known, minimum(cfg.accel_max_mps2, hi), cfg.accel_max_mps2))


def accel_reference(cfg: OuterConfig, s: Real, v: Real,
                    v_lead: Real, friction: Real = math.nan,
                    grade_rad: Real = 0.0, lead_decel: Real = 0.0,
                    lead_speed: Real | None = None) -> OuterOutput:
    """CTH policy ``a_ref = sat[a_min, a_max](min(a_g, a_v))``.

    Parameters
    ----------
    cfg
        Policy gains and limits.
    s
        Gap [m].
    v, v_lead
        Ego and lead speed [m/s].
    friction, grade_rad
        The road-condition input's friction coefficient and the grade: the saturation is no
        wider than the road allows (:func:`road_accel_limits`; NaN: the configured limits).
    lead_decel, lead_speed
        With ``kinematic_braking``: the lead's deceleration (>= 0) and speed as a track of it
        says (:class:`OuterLoop`; the measured ``v_lead`` when None).

    Notes
    -----
    Lesson section 3: ``s_d = s0 + h v``, ``e_s = s - s_d``, ``a_g = k_p e_s + k_d (v_L - v)``,
    ``a_v = k_v^s (v_set - v)``.  The evaluation order is the lesson listing's, so results agree
    with it bit for bit.
    """
    desired_gap = cfg.standstill_gap_m + cfg.time_headway_s * v
    gap_error = s - desired_gap
    relative_speed = v_lead - v
    a_gap = cfg.kp_gap * gap_error + cfg.kd_relative_speed * relative_speed
    a_speed = cfg.kp_speed * (cfg.speed_setpoint_mps - v)
    # elementwise: numbers for one vehicle (no numpy call per operation), arrays for a batch
    a_min_sel = minimum(a_gap, a_speed)
    a_needed, takeover = 0.0, False
    if cfg.kinematic_braking:
        speed = v_lead if lead_speed is None else lead_speed
        a_needed, takeover, cap = kinematic_cap(cfg, s, v, speed, lead_decel)
        a_min_sel = minimum(a_min_sel, cap)
        if cfg.reserve_lead_decel_mps2 > 0.0:
            a_min_sel = minimum(a_min_sel, reserve_cap(cfg, s, v, speed, lead_decel))
    a_lo, a_hi = road_accel_limits(cfg, friction, grade_rad)
    a_ref = clip(a_min_sel, a_lo, a_hi)
    mode = where(a_gap <= a_speed, MODE_GAP, MODE_SPEED)
    saturated = where(a_min_sel < a_lo, -1.0, where(a_min_sel > a_hi, 1.0, 0.0))
    stopping = np.zeros(np.shape(a_ref), dtype=bool) if np.ndim(a_ref) else False
    if cfg.stop_speed_mps > 0:
        stopping = ((v < cfg.stop_speed_mps) & (v_lead < cfg.stop_speed_mps)
                    & (gap_error < cfg.stop_gap_margin_m))
        a_ref = where(stopping, minimum(a_ref, -cfg.stop_decel_mps2), a_ref)
    return OuterOutput(a_ref, desired_gap, gap_error, relative_speed, a_gap, a_speed, mode,
                       saturated, stopping, a_needed, takeover)


def kinematic_cap(cfg: OuterConfig, s: Real, v: Real, v_lead: Real,
                  lead_decel: Real) -> tuple[Real, Real, Real]:
    """``(a_needed, takeover, cap)``: the constant deceleration that stops ``kinematic_gap_m``
    behind a lead braking at ``lead_decel`` after ``kinematic_dead_time_s``
    (:func:`acc_common.kinematics.required_decel`), whether it exceeds the ACC's ISO 15622
    authority (a take-over request), and the cap on ``a_ref``: ``accel_max_mps2`` while little
    is needed, ``-kinematic_gain * a_needed`` from ``2 onset + 0.4`` on, linear between (no
    step where it starts)."""
    needed = required_decel(s, v, v_lead, lead_decel, cfg.kinematic_gap_m,
                            cfg.kinematic_dead_time_s)
    on = cfg.kinematic_onset_mps2
    share = clip((needed - on) / (on + 0.4), 0.0, 1.0)
    free = cfg.accel_max_mps2
    cap = where(share > 0.0, free + share * (-cfg.kinematic_gain * needed - free), free)
    authority = iso15622_decel(v, cfg.authority_low_speed_mps2, cfg.authority_mps2)
    return needed, needed > authority, cap


def reserve_cap(cfg: OuterConfig, s: Real, v: Real, v_lead: Real, lead_decel: Real) -> Real:
    """The cap on ``a_ref`` that keeps a reserve against a lead braking at
    ``reserve_lead_decel_mps2`` (or harder, as tracked): ``accel_max_mps2`` while the
    deceleration that would then be needed (:func:`kinematic_cap`'s) is at least
    ``RESERVE_BAND_MPS2`` within ``reserve_share`` of the ACC's authority, falling linearly to
    0 at the limit and to ``-RESERVE_EASE_MPS2`` beyond.  Closing in on a lead from a 2.4 s
    gap at +3 m/s, the ACC met a lead braking at 3.3 m/s^2 with more than its authority needed
    (partial braking in 4 % of the ordinary-driving sweep); at a steady 1.4 s gap a lead
    braking at 3.5 m/s^2 needs 2.7 m/s^2 at 25 m/s and 2.8 at 30: the reserve leaves
    following as it is."""
    needed = required_decel(s, v, v_lead, maximum(lead_decel, cfg.reserve_lead_decel_mps2),
                            cfg.kinematic_gap_m, cfg.kinematic_dead_time_s)
    limit = cfg.reserve_share * iso15622_decel(v, cfg.authority_low_speed_mps2,
                                               cfg.authority_mps2)
    with np.errstate(invalid='ignore'):
        cap = clip(cfg.accel_max_mps2 * (limit - needed) / RESERVE_BAND_MPS2,
                   -RESERVE_EASE_MPS2, cfg.accel_max_mps2)
    # it limits closing in, not following: no cap at the lead's speed, all of it from
    # RESERVE_CLOSING_MPS faster on
    weight = clip((v - v_lead) / RESERVE_CLOSING_MPS, 0.0, 1.0)
    return cfg.accel_max_mps2 + weight * (cap - cfg.accel_max_mps2)


class OuterLoop:
    """The CTH policy with its own track of the lead (for ``kinematic_braking``): call
    :meth:`update` once per sample.  Without ``kinematic_braking`` it is
    :func:`accel_reference` itself, sample for sample."""

    def __init__(self, cfg: OuterConfig, batch_shape: tuple = ()) -> None:
        self.cfg = cfg
        self.batch_shape = tuple(batch_shape)
        self.tracker = LeadTracker(TrackNoise(cfg.range_noise_m, cfg.lead_speed_noise_mps,
                                              stale_repeats=cfg.stale_repeats),
                                   self.batch_shape)

    def update(self, dt: float, s: Real, v: Real, v_lead: Real,
               friction: Real = math.nan, grade_rad: Real = 0.0) -> OuterOutput:
        cfg = self.cfg
        if not cfg.kinematic_braking:
            return accel_reference(cfg, s, v, v_lead, friction, grade_rad)
        track = self.tracker
        with np.errstate(invalid='ignore'):
            valid = logical_and(isfinite(s), isfinite(v), isfinite(v_lead))
            track.update(dt, s, v_lead, v, valid)
            decel = where(track.started, clip(-track.lead_accel, 0.0, LEAD_DECEL_MAX_MPS2), 0.0)
            speed = where(track.started, track.lead_speed, v_lead)
            s = track.gap_or_prediction(s)  # a stale range: the track's prediction
        return accel_reference(cfg, s, v, v_lead, friction, grade_rad, decel, speed)


def gap_mode_matrix(cfg: OuterConfig) -> Real:
    """State matrix of ``z = [e_s, dv]`` under ideal tracking and constant lead speed (3.1)."""
    h, kp, kd = cfg.time_headway_s, cfg.kp_gap, cfg.kd_relative_speed
    return np.array([[-h * kp, 1.0 - h * kd], [-kp, -kd]])


def characteristic_polynomial(cfg: OuterConfig) -> Real:
    """Coefficients of ``p(lambda) = lambda^2 + (h k_p + k_d) lambda + k_p`` (3.1)."""
    return np.array([1.0, cfg.time_headway_s * cfg.kp_gap + cfg.kd_relative_speed, cfg.kp_gap])


def string_stability_margin(cfg: OuterConfig) -> float:
    """``h^2 k_p + 2 h k_d``; at least 2 is the sufficient string-stability condition (3.2)."""
    h = cfg.time_headway_s
    return h * h * cfg.kp_gap + 2.0 * h * cfg.kd_relative_speed


def string_gain(cfg: OuterConfig, omega: Real) -> Real:
    """``|G(j omega)|`` of the lead-to-ego speed transfer function (3.2)."""
    s = 1j * np.asarray(omega, dtype=float)
    kp, kd, h = cfg.kp_gap, cfg.kd_relative_speed, cfg.time_headway_s
    return np.abs((kd * s + kp) / (s * s + (kd + h * kp) * s + kp))
