"""Safety supervisor core (lesson section 6.2), pure numpy, independent of the adaptive loop.

It sees only its own inputs (gap, ego and lead speed, the ego's measured acceleration and road
grade, the engaged gear, the requested command, the time since the last command) and decides
what reaches the vehicle:

* a kinematic margin ``s_safe`` (:func:`safe_gap`): the lesson's
  ``s0 + h v + max(0, v^2 - v_L^2) / (2 a_brake)``, made honest about what section 6.2 says it
  leaves out: the supervisor's own reaction delay, the deceleration the vehicle can *achieve
  now* (:func:`achievable_decel`: full braking of the engaged gear for the heaviest
  admissible load, no more than the road's friction carries, on the measured grade; and no
  more than full braking was measured to achieve in this emergency), and a lead that brakes
  harder than that (its measured deceleration);
* emergency braking (OVERRIDE) when ``s <= s_safe``, with the actuator's full braking authority
  (``torque_min_nm``) at once, released with hysteresis when ``s > s_safe + margin`` for
  ``release_time_s``; a negative gap is a collision, so it is an emergency, never a fault;
* acceleration and jerk limits on the command it passes (emergency braking excepted); the
  release from full braking starts from the deceleration the vehicle has then and ramps to
  the controller's request at the jerk limit in the vehicle's own terms (its measured braking
  response, :func:`jerk_step`), instead of stepping to the comfort limit (a step the
  actuator's lag turned into 6 m/s^3 over the next second);
* sensor validity (non-finite or out-of-range inputs are faults) and a command watchdog:
  without a command for ``watchdog_timeout_s`` the vehicle gets a controlled deceleration
  (FALLBACK).  Neither brakes less than a collision the valid kinematic inputs still show
  coming: the margin is checked first, whatever else is wrong.

The controlled decelerations (FAULT, FALLBACK and a request clipped at the comfort limit) run
through a deceleration loop on the measured acceleration (:func:`decel_loop_step`), so the
vehicle decelerates as asked whether laden or not and on any grade; feedforward alone, through
the calibrated gain of the unladen vehicle, would brake a laden one by the mass ratio less.

Modes are a small state machine, :func:`next_mode`, kept apart from the stateful class, so that
transitions are testable on their own.

On the command path the supervisor works in the torque domain (:meth:`Supervisor.command`): it
reads the requested torque as the *propulsive* acceleration ``b_g T`` of its own calibrated
model of the unladen vehicle (a gain per gear, ``gear_gains_nominal``; nothing from the adaptive
loop or the estimator), limits and rate-limits that acceleration, and converts back with the
same gain.  The unladen vehicle has the largest plausible gain, so a laden one accelerates and
jerks less than the limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np

from acc_common.types import Real

from acc_common.config import check_ranges, param, require
from acc_common.elementwise import (clip, isfinite, logical_and, logical_not, logical_or,
                                    maximum, minimum, select, sin, where)
from acc_common.kinematics import barrier_accel_bound, iso15622_decel, required_decel
from acc_common.recent import RecentSamples
from acc_common.road import accel_range, plausible_friction, tyre_limits
from acc_common.tracker import LeadTracker, TrackNoise
from acc_common.kinematics import time_to_collision  # noqa: F401  (part of this API)


#: Full braking measured beyond this share of the road's reported deceleration is the tyres'
#: doing, and tells nothing of the vehicle's braking response.
TYRE_BOUND_SHARE = 0.95


class Mode(IntEnum):
    """What the supervisor does with the command."""

    NOMINAL = 0   #: pass the controller's command (acceleration and jerk limited)
    OVERRIDE = 1  #: emergency braking: the margin is violated
    FAULT = 2     #: an input is invalid: controlled deceleration
    FALLBACK = 3  #: no command within the watchdog time: controlled deceleration
    PARTIAL = 4   #: partial braking: beyond the ACC's authority, partial braking still avoids it


#: Below this speed the vehicle is taken as stopped: the brakes hold it, so the measured
#: acceleration no longer answers the command and the deceleration loop does not integrate.
STANDSTILL_SPEED_MPS = 0.1
#: At rest (this slow for AT_REST_S): the brakes let go of the car at once when asked to (it
#: stands while they do; the last samples of a stop pass below the speed, not for that long).
AT_REST_SPEED_MPS = 0.02
AT_REST_S = 0.2
#: A measured acceleration beyond this is not believed (the loop holds) [m/s^2].
ACCEL_PLAUSIBLE_MPS2 = 50.0
#: The ACC's authority is at most this share of the full-braking threshold (on a slippery road
#: the ISO 15622 figures exceed what the road gives): warning and partial braking come first.
ROAD_AUTHORITY_SHARE = 0.75
#: While the lead's range and range rate disagree (a frozen or implausible signal), the margin
#: and the stages take the lead this many of the track's deviations slower and braking harder.
FAULT_TRACK_SIGMAS = 1.0
#: A request at the comfort limit stays in the deceleration loop until it is this far within.
LOOP_HYSTERESIS_MPS2 = 0.5
#: The achievable deceleration is never taken below this (a steep descent with weak brakes
#: would otherwise make the margin infinite) [m/s^2].
DECEL_FLOOR_MPS2 = 0.1

#: The barrier filter acts where its bound is this far below the request (a bound that grazes
#: the request is no intervention) [m/s^2].
BARRIER_TOLERANCE_MPS2 = 0.05


@dataclass(frozen=True)
class SupervisorConfig:
    """Margins, limits and timing of the supervisor."""

    standstill_gap_m: float = param(5.0, 'Margin standstill gap s0 of s_safe [m]', 0.0, 50.0)
    time_headway_s: float = param(0.5, 'Margin headway h of s_safe [s]', 0.0, 5.0)
    brake_decel_mps2: float = param(6.0, 'Deceleration a_brake assumed by s_safe, at most; the '
                                    'margin takes less when full braking achieves less '
                                    '(achievable_decel) [m/s^2]', 0.5, 15.0)
    reaction_time_s: float = param(0.05, 'The supervisor\'s own reaction delay in s_safe: the '
                                   'ego may still accelerate at accel_max_mps2 for this long '
                                   'before it brakes (a sample of hold and the actuator) [s]',
                                   0.0, 2.0)
    mass_ratio_max: float = param(2.0, 'Heaviest admissible vehicle over the unladen one of '
                                  'the calibration (payload bound); full braking is assumed '
                                  'to decelerate it no more than this allows [-]', 1.0, 10.0)
    lead_decel_max_mps2: float = param(10.0, 'Largest lead deceleration taken from the lead\'s '
                                       'measured speeds into s_safe (larger steps are clipped: '
                                       'a cut-in, not braking) [m/s^2]', 0.5, 30.0)
    gravity_mps2: float = param(9.81, 'Gravity in the grade term of the achievable '
                                'deceleration [m/s^2]', 9.0, 10.5)
    grade_max_rad: float = param(0.15, 'Steepest plausible grade; a grade beyond it (or not '
                                 'finite) is invalid, and the margin then assumes a descent '
                                 'this steep [rad]', 0.0, 0.5)
    release_margin_m: float = param(2.0, 'Hysteresis: release the override only above '
                                    's_safe + this [m]', 0.0, 50.0)
    release_time_s: float = param(1.0, 'Hysteresis: ... held for this long [s]', 0.0, 60.0)
    emergency_decel_mps2: float = param(6.0, 'Emergency braking deceleration of the '
                                        'acceleration-domain step(); on the command path '
                                        'emergency braking is the full authority, '
                                        'torque_min_nm [m/s^2]', 0.5, 15.0)
    fallback_decel_mps2: float = param(2.0, 'Controlled deceleration on fault or watchdog '
                                       '[m/s^2]', 0.1, 10.0)
    accel_max_mps2: float = param(2.0, 'Largest acceleration passed in NOMINAL [m/s^2]',
                                  0.0, 10.0)
    decel_max_mps2: float = param(3.5, 'Largest deceleration passed in NOMINAL [m/s^2]',
                                  0.0, 15.0)
    jerk_max_mps3: float = param(2.5, 'Jerk limit outside emergency braking [m/s^3]',
                                 0.1, 100.0)
    ramp_response_window_s: float = param(0.3, 'The braking response (the vehicle\'s gain over '
                                          'the unladen model\'s) is also learned from the '
                                          'command\'s braking ramps: the measured '
                                          'acceleration\'s change over this window against '
                                          'the command\'s, dead_time_s earlier; the jerk '
                                          'limit then holds for the vehicle as it is (a laden '
                                          'truck jerked half the limit) [s]; 0 = only in full '
                                          'braking', 0.0, 5.0)
    decel_loop_gain_per_s: float = param(8.0, 'Integral gain of the deceleration loop on the '
                                         'measured acceleration (FAULT, FALLBACK, a request '
                                         'clipped at decel_max_mps2); 0 = feedforward only '
                                         '[1/s]', 0.0, 50.0)
    decel_loop_authority_mps2: float = param(10.0, 'Largest correction the deceleration loop '
                                             'adds to its target [m/s^2]', 0.0, 30.0)
    watchdog_timeout_s: float = param(0.2, 'No command for this long: FALLBACK [s]',
                                      0.001, 10.0)
    speed_max_mps: float = param(70.0, 'Speeds above this are invalid [m/s]', 1.0, 200.0)
    gap_max_m: float = param(500.0, 'Gaps above this (or below its negative) are invalid [m]',
                             1.0, 1e5)
    gear_gains_nominal: tuple = param((9.0e-4,), 'Calibrated propulsion gain b_g of each gear '
                                      '(gear 1 first) of the unladen vehicle; one value serves '
                                      'every gear [m/s^2 per N m]', 1e-7, 1.0)
    torque_min_nm: float = param(-10000.0, 'Strongest braking torque the supervisor commands: '
                                 'the actuator\'s full braking authority, commanded in '
                                 'emergency braking [N m]', -1e6, 0.0)
    torque_max_nm: float = param(2500.0, 'Largest propulsion torque the supervisor passes '
                                 '[N m]', 0.0, 1e6)
    friction_use_share: float = param(0.9, 'Share of the road-condition input\'s friction '
                                      'coefficient the margin counts on (the input\'s '
                                      'uncertainty) [-]', 0.1, 1.0)
    friction_fallback: float = param(0.3, 'Friction coefficient the margin assumes while the '
                                     'road-condition input is invalid (not finite, or outside '
                                     '[0.05, 1.3]): a snowy road [-]', 0.05, 1.3)
    brake_settle_s: float = param(0.5, 'Full braking commanded for this long: the deceleration '
                                  'measured from then on is what full braking achieves here, '
                                  'and the margin counts on no more for the rest of the '
                                  'emergency [s]', 0.0, 5.0)
    # the staged response (docs/safety.md, "Stages"): warning, partial, full braking
    staged_response: bool = param(True, 'Warn, brake partially, brake fully as the deceleration '
                                  'needed to stay gap_min_m behind the lead grows (UN R131); '
                                  'false: full braking whenever the gap is within s_safe (the '
                                  'margin response)')
    gap_min_m: float = param(3.0, 'The gap the staged response keeps to the lead at least: the '
                             'required deceleration is the one that stops this far behind '
                             '[m]', 0.0, 50.0)
    dead_time_s: float = param(0.3, 'Time from a decision to the brakes\' full effect in the '
                               'required deceleration: the supervisor\'s sample, the '
                               'actuator\'s dead time and half its build-up [s]', 0.0, 3.0)
    acc_decel_max_mps2: float = param(3.5, 'The ACC\'s own braking authority above 20 m/s '
                                      '(ISO 15622); more needed is a take-over request and '
                                      'partial braking [m/s^2]', 0.5, 10.0)
    acc_decel_low_speed_mps2: float = param(5.0, 'The ACC\'s braking authority below 5 m/s '
                                            '(ISO 15622; linear between) [m/s^2]', 0.5, 10.0)
    warning_share: float = param(0.8, 'Forward-collision warning when the required '
                                 'deceleration passes this share of the ACC\'s authority [-]',
                                 0.1, 1.0)
    partial_share: float = param(0.85, 'Partial braking brakes at most at this share of the '
                                 'achievable deceleration; needed beyond it, full braking [-]',
                                 0.1, 1.0)
    partial_share_road: float = param(0.95, 'The same share where the road\'s grip (as '
                                      'reported, counted at friction_use_share: a margin of '
                                      'its own) and not the brakes limit full braking: on ice '
                                      'partial braking may go nearer the derated grip [-]',
                                      0.1, 1.0)
    partial_gain: float = param(1.25, 'Partial braking asks this multiple of the required '
                                'deceleration (a margin for the lead braking harder) [-]',
                                1.0, 3.0)
    partial_jerk_mps3: float = param(10.0, 'Jerk of the partial-braking onset (a brake '
                                     'system\'s pressure build-up) [m/s^3]', 0.5, 200.0)
    stage_onset_s: float = param(0.1, 'Partial braking starts once the take-over request has '
                                 'held this long (0.03 s let a noisy track\'s spike past the '
                                 'ACC\'s authority start it: 1.7 % of the ordinary sweep\'s '
                                 'drives more) [s]', 0.0, 2.0)
    full_onset_s: float = param(0.1, 'Full braking starts once it has been needed this long '
                                '(partial braking, already asking for what the brakes give, '
                                'meanwhile; 0: at once) [s]', 0.0, 1.0)
    cbf_rate_per_s: float = param(0.0, 'A control-barrier-function filter instead of the '
                                  'partial stage: the ACC\'s request is lowered only as much as '
                                  'keeping the stopping-distance barrier at the ACC\'s authority '
                                  '(dh/dt >= -rate h) needs, and that is partial braking; this '
                                  'is the rate [1/s]; 0: the staged partial braking',
                                  0.0, 20.0)
    stage_release_s: float = param(0.5, 'A stage ends once what it was for has held off this '
                                   'long [s]', 0.0, 10.0)
    lead_speed_tolerance_mps: float = param(1.0, 'A measured lead speed down to minus this is '
                                            'noise about a stationary target, not an invalid '
                                            'input [m/s]', 0.0, 10.0)
    range_noise_m: float = param(0.25, 'Lead track: standard deviation of the measured gap '
                                 '(automotive long-range radar: 0.1-0.4 m) [m]', 1e-3, 10.0)
    lead_speed_noise_mps: float = param(0.1, 'Lead track: standard deviation of the measured '
                                        'lead speed (radar range rate: 0.1 m/s) [m/s]', 1e-3,
                                        10.0)
    lead_jerk_psd: float = param(60.0, 'Lead track: spectral density of the lead\'s jerk (from '
                                 'cruise to full braking in about 0.3 s) [m^2/s^5]', 1e-3, 1e4)
    lead_accel_time_constant_s: float = param(2.0, 'Lead track: how long a lead\'s '
                                              'acceleration persists (Singer\'s tau) [s]', 0.05,
                                              60.0)
    range_rate_check_s: float = param(2.0, 'Lead track: time constant T of the disagreement '
                                      'between the range\'s change and the range rate (a '
                                      'frozen or implausible signal) [s]', 0.05, 10.0)
    range_rate_gate: float = param(3.0, 'Lead track: the disagreement beyond this many '
                                   'range_noise_m for 5 samples running is a sensor fault: the '
                                   'track takes the range alone, the mode is FAULT [-]', 2.0,
                                   100.0)
    stale_repeats: int = param(1, 'Lead track: a range or lead-speed reading equal to the one '
                               'before this many times running is stale (a repeated frame, a '
                               'frozen value) and not taken; 0: every reading taken (a radar '
                               'that quantises its output repeats readings) [-]', 0, 1000)
    stale_fault_s: float = param(2.0, 'Lead track: a stale channel (not taken) that the other '
                                 'channel contradicts is a fault once it has been stale this '
                                 'long; shorter, the track goes on with the other channel [s]',
                                 0.05, 60.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        require(len(self.gear_gains_nominal) >= 1, 'gear_gains_nominal needs at least one gain')
        require(self.emergency_decel_mps2 >= self.fallback_decel_mps2,
                f'emergency_decel_mps2={self.emergency_decel_mps2} must be at least '
                f'fallback_decel_mps2={self.fallback_decel_mps2}')


def achievable_decel(cfg: SupervisorConfig, gain: Real,
                     grade_rad: Real, friction: Real = math.inf,
                     mass_ratio: float | None = None) -> Real:
    """Deceleration that full braking achieves at least now, capped at ``brake_decel_mps2``.

    ``min(b_g |T_min| / mass_ratio_max, s_f mu g cos(alpha)) + g sin(alpha)`` [m/s^2]: the
    engaged gear's calibrated gain ``gain`` scaled to the heaviest admissible load (a bound,
    not a measurement: it holds before the first braking and cannot be talked down by a load
    the supervisor has not seen), no more than the road carries (``friction`` as the
    road-condition input reports it, counted at ``friction_use_share``: the law of
    :mod:`acc_common.road`), on the measured grade (uphill helps, downhill costs).  Road load,
    which helps, is left out.  Gears only shift down while braking, and a lower gear has the
    larger gain, so the bound of the engaged gear holds for the rest of the stop.
    """
    ratio = cfg.mass_ratio_max if mass_ratio is None else mass_ratio
    full = gain * -cfg.torque_min_nm / ratio
    road = tyre_limits(cfg.friction_use_share * friction, grade_rad, cfg.gravity_mps2, 1.0)
    decel = minimum(full, road.brake_mps2) + cfg.gravity_mps2 * sin(grade_rad)
    return clip(decel, DECEL_FLOOR_MPS2, cfg.brake_decel_mps2)


def safe_gap(cfg: SupervisorConfig, v: Real, v_lead: Real,
             ego_decel_mps2: Real | None = None,
             lead_decel_mps2: Real | None = None) -> Real:
    """The margin ``s_safe`` [m] (section 6.2, with the delay and decelerations it asks for).

    ``s_safe = s0 + h v + max(0, d_ego - v_L^2 / (2 a_L))`` with the ego's stopping distance
    after its reaction time ``tau`` (accelerating at most at ``a_up = accel_max_mps2`` till
    then) ``d_ego = v tau + a_up tau^2 / 2 + (v + a_up tau)^2 / (2 a_e)``.  ``a_e`` is the
    ego's deceleration (default ``brake_decel_mps2``; the supervisor passes
    :func:`achievable_decel`), ``a_L`` the lead's (default ``a_e``, the lesson's assumption
    that the lead brakes no harder; the supervisor passes the larger of the two and the lead's
    measured deceleration).  With ``tau = 0`` and ``a_L = a_e = a_brake`` it is the lesson's
    ``s0 + h v + max(0, v^2 - v_L^2) / (2 a_brake)``.
    """
    a_e = cfg.brake_decel_mps2 if ego_decel_mps2 is None else ego_decel_mps2
    a_lead = a_e if lead_decel_mps2 is None else lead_decel_mps2
    tau, a_up = cfg.reaction_time_s, cfg.accel_max_mps2
    v_brake = v + a_up * tau
    d_ego = v * tau + 0.5 * a_up * tau * tau + v_brake * v_brake / (2.0 * a_e)
    closing = maximum(0.0, d_ego - v_lead * v_lead / (2.0 * a_lead))
    return cfg.standstill_gap_m + cfg.time_headway_s * v + closing


def acc_authority(cfg: SupervisorConfig, v: Real) -> Real:
    """The ACC's braking authority at speed ``v`` (ISO 15622: ``acc_decel_low_speed_mps2``
    below 5 m/s, ``acc_decel_max_mps2`` above 20 m/s, linear between) [m/s^2]."""
    return iso15622_decel(v, cfg.acc_decel_low_speed_mps2, cfg.acc_decel_max_mps2)


def kinematics_valid(cfg: SupervisorConfig, gap, v, v_lead):
    """Finite and physically plausible gap and speeds: what the margin needs (per element).

    A negative gap is valid: it is a collision (or one about to be measured), answered by
    emergency braking, not a sensor fault.  A gap beyond ``gap_max_m`` is valid too: no target
    within range (:func:`has_target`), a state, not a fault.  A lead speed slightly below zero
    (``lead_speed_tolerance_mps``) is a stationary target's noise.
    """
    return logical_and(isfinite(gap), isfinite(v), isfinite(v_lead),
                       -cfg.gap_max_m <= gap, 0.0 <= v, v <= cfg.speed_max_mps,
                       -cfg.lead_speed_tolerance_mps <= v_lead, v_lead <= cfg.speed_max_mps)


def has_target(cfg: SupervisorConfig, gap):
    """A lead within range: nothing beyond ``gap_max_m`` (nothing ahead, an empty lane after a
    cut-out) is to be braked for."""
    return gap <= cfg.gap_max_m


def inputs_valid(cfg: SupervisorConfig, gap, v, v_lead, grade_rad=0.0):
    """Every input plausible: the kinematics and the grade."""
    return logical_and(kinematics_valid(cfg, gap, v, v_lead), isfinite(grade_rad),
                       abs(grade_rad) <= cfg.grade_max_rad)


def next_mode(mode, valid, command_age_s, violated, released_for_s, cfg: SupervisorConfig,
              partial=False, partial_clear_s=math.inf):
    """The supervisor's mode transition (per element; a :class:`Mode` for scalars).

    Priority: emergency (full braking is needed, judged on the kinematic inputs whenever they
    are valid, whatever else is wrong), the override's hysteresis, partial braking (needed, or
    its hysteresis: ``partial_clear_s`` since it was last needed), fault, watchdog, nominal.
    """
    out = where(command_age_s > cfg.watchdog_timeout_s, int(Mode.FALLBACK), int(Mode.NOMINAL))
    out = where(valid, out, int(Mode.FAULT))
    in_partial = logical_or(partial, logical_and(mode == Mode.PARTIAL,
                                                 partial_clear_s < cfg.stage_release_s))
    out = where(in_partial, int(Mode.PARTIAL), out)
    held = logical_and(mode == Mode.OVERRIDE, released_for_s < cfg.release_time_s)
    out = where(logical_or(held, violated), int(Mode.OVERRIDE), out)
    return Mode(int(out)) if np.ndim(out) == 0 else out


def limit_rate(previous, target, max_step: float):
    """Move from ``previous`` toward ``target`` by at most ``max_step``."""
    return previous + clip(target - previous, -max_step, max_step)


def jerk_step(cfg: SupervisorConfig, mode, dt: float, releasing=False, response=1.0):
    """The largest step of the command in one sample, in the unladen model's terms [m/s^2]:
    the partial braking's build-up in PARTIAL, ``jerk_max_mps3`` otherwise (the unladen
    vehicle has the largest gain: a laden one jerks less); while ``releasing`` (the ramp out
    of full braking), ``jerk_max_mps3`` for the vehicle as it answered the braking
    (``response``, its gain over the model's: a laden truck needs the larger step in the
    model's terms for the same jerk; at the model's, a laden truck released at 6 m/s from
    9 m/s^2 stayed beyond the comfort deceleration for well over a second)."""
    step = where(mode == Mode.PARTIAL, cfg.partial_jerk_mps3, cfg.jerk_max_mps3) * dt
    vehicle = cfg.jerk_max_mps3 * dt / maximum(response, 1e-3)
    if cfg.ramp_response_window_s > 0.0:  # learned from ramps too: the limit holds for the
        return where(mode == Mode.PARTIAL, step, vehicle)  # vehicle as it is
    return where(releasing, vehicle, step)


def decel_loop_step(correction, target_mps2, measured_mps2, v, dt: float,
                    cfg: SupervisorConfig, held=False):
    """One step of the deceleration loop's integral correction [m/s^2].

    ``correction += k_i dt (target - measured)``, bounded by ``decel_loop_authority_mps2``;
    ``target`` is the acceleration asked over the interval just measured.  It does not
    integrate at a standstill (the brakes hold the car whatever the command), with a
    non-finite measurement, or while the command was ``held`` from following it (the
    actuator's braking authority or the jerk limit: anti-windup).
    """
    error = target_mps2 - measured_mps2
    hold = logical_or(logical_not(isfinite(error)), v <= STANDSTILL_SPEED_MPS, held)
    step = where(hold, 0.0, cfg.decel_loop_gain_per_s * dt * where(hold, 0.0, error))
    limit = cfg.decel_loop_authority_mps2
    return clip(correction + step, -limit, limit)


class Decision(NamedTuple):
    mode: Any               #: a Mode (one vehicle) or an int array of modes (a batch)
    accel_cmd_mps2: Real   #: acceleration that reaches the vehicle
    safe_gap_m: Real
    ttc_s: Real
    transition: Any        #: the mode changed at this sample
    warning: Any = False   #: forward-collision warning
    takeover: Any = False  #: take-over request: the ACC's authority is not enough
    required_decel_mps2: Real = math.nan  #: to stay gap_min_m behind the tracked lead


class TorqueDecision(NamedTuple):
    mode: Any               #: a Mode (one vehicle) or an int array of modes (a batch)
    torque_nm: Real        #: torque that reaches the vehicle
    accel_cmd_mps2: Real   #: its propulsive acceleration b_g T in the supervisor's model
    safe_gap_m: Real
    ttc_s: Real
    transition: Any
    reason: str             #: why the mode is what it is (for the log and /diagnostics)
    brake_decel_mps2: Real = math.nan  #: the achievable deceleration the margin assumed
    loop_correction_mps2: Real = 0.0   #: the deceleration loop's correction
    friction: Real = math.nan          #: the friction coefficient the margin assumed
    warning: Any = False               #: forward-collision warning
    takeover: Any = False              #: take-over request
    required_decel_mps2: Real = math.nan
    lead_speed_mps: Real = math.nan    #: the lead track's speed
    lead_accel_mps2: Real = math.nan   #: the lead track's acceleration
    releasing: Any = False             #: ramping out of full braking (still the episode's)


def nominal_gain(cfg: SupervisorConfig, gear):
    """The calibrated gain of ``gear``; NaN for a gear the calibration does not know."""
    gains = cfg.gear_gains_nominal
    if np.ndim(gear) == 0:
        gear = float(gear)
        if len(gains) == 1:
            return gains[0]
        if not math.isfinite(gear) or gear != int(gear) or not 1 <= gear <= len(gains):
            return math.nan
        return gains[int(gear) - 1]
    table = np.asarray(gains, dtype=float)
    gear = np.asarray(gear, dtype=float)
    if len(table) == 1:
        return np.full(gear.shape, table[0])
    with np.errstate(invalid='ignore'):
        known = np.isfinite(gear) & (gear == np.round(gear)) & (1 <= gear) & (
            gear <= len(table))
    index = np.where(known, gear, 1).astype(int) - 1
    return np.where(known, table[index], np.nan)


class Supervisor:
    """Stateful supervisor: call :meth:`step` (acceleration domain) or :meth:`command` (torque
    domain, the command path) once per sample with the elapsed time ``dt``.

    ``batch_shape`` is ``()`` for one vehicle (the node: plain floats and a :class:`Mode`, no
    numpy call per operation) or ``(n,)`` for n vehicles at once (the batch loop: arrays).  The
    decisions are written once, with :mod:`acc_common.elementwise`, so both give the same
    numbers.
    """

    def __init__(self, cfg: SupervisorConfig, batch_shape: tuple = ()) -> None:
        self.cfg = cfg
        self.batch_shape = tuple(batch_shape)
        self.reset()

    def _full(self, value):
        if self.batch_shape == ():
            return value
        return np.full(self.batch_shape, value)

    def _input(self, value):
        """A float for one vehicle; an array of the batch shape for a batch."""
        if self.batch_shape == ():
            return float(value)
        return np.broadcast_to(np.asarray(value, dtype=float), self.batch_shape)

    def reset(self) -> None:
        self._mode = self._full(int(Mode.NOMINAL))
        self.accel = self._full(0.0)
        self._clear_for = self._full(0.0)
        self._v_lead_prev = self._full(math.nan)
        self.correction = self._full(0.0)        # deceleration loop's integral correction
        self._loop_target = self._full(math.nan)  # what the loop asked over the interval
        self._held = self._full(False)           # the last command could not follow the loop
        self._propulsive = self._full(0.0)       # the last command, as b_g T [m/s^2]
        self.response = self._full(1.0)          # measured braking response over the model's
        self._braking_for = self._full(0.0)      # full braking commanded for this long [s]
        self._partial_clear = self._full(math.inf)  # partial braking not needed for this long
        self._takeover_for = self._full(0.0)     # the take-over request has held this long
        self._needed_for = self._full(0.0)       # full braking has been needed this long
        self._at_rest_for = self._full(0.0)      # at rest for this long [s]
        self._releasing = self._full(False)      # ramping out of full braking
        # (command, measured, gear, moving) a sample, the last ramp_response spans' worth
        self._ramp = RecentSamples((float, float, float, bool))
        cfg = self.cfg
        self.tracker = LeadTracker(TrackNoise(cfg.range_noise_m, cfg.lead_speed_noise_mps,
                                              cfg.lead_jerk_psd, cfg.lead_accel_time_constant_s,
                                              consistency_time_s=cfg.range_rate_check_s,
                                              consistency_gate=cfg.range_rate_gate,
                                              stale_repeats=cfg.stale_repeats,
                                              stale_fault_s=cfg.stale_fault_s),
                                   self.batch_shape)
        self.decel_achieved = self._full(math.inf)  # what full braking achieved here [m/s^2]

    def _ramp_response(self, dt: float, accel_meas, v, gear, road_decel):
        """The braking response learned from a braking ramp of the command (NOMINAL's jerk
        limit, a comfort braking's onset): the measured acceleration's change over
        ``ramp_response_window_s`` against the command's change over the same window
        ``dead_time_s`` earlier, where the command has ramped down at a steady pace through
        both windows (and the lag before them: a lagging actuator's answer to a ramp is the
        ramp, late), in one gear, moving, short of the tyres' limit.  Differences, not
        levels: road load and grade cancel.  Clipped to ``[1 / mass_ratio_max, 1]``, the
        bound the margin already assumes; elsewhere the response stays what it was."""
        cfg = self.cfg
        if not dt > 0.0:  # the first sample: no interval yet
            return self.response
        window = max(1, int(round(cfg.ramp_response_window_s / dt)))
        delay = int(round(cfg.dead_time_s / dt))
        span = delay + 2 * window
        ramp = self._ramp
        # the command of the sample before this one (what accel_meas answers, late)
        ramp.append((self._propulsive, accel_meas, gear,
                     logical_and(v > STANDSTILL_SPEED_MPS, -accel_meas < TYRE_BOUND_SHARE
                                 * road_decel)), keep=span + 1)
        if len(ramp) <= span:
            return self.response
        cmd, acc, gears, ok = ramp.windows()
        steps = np.diff(cmd, axis=0)
        # a steady braking ramp: every step down by at least a quarter of the model's jerk
        # limit and by no more than the heaviest vehicle's (no full-braking step, no release),
        # all within 5 % of each other (a ramp that slows as it ends read as a lighter vehicle)
        low = -cfg.mass_ratio_max * cfg.jerk_max_mps3 * dt * (1.0 + 1e-6)
        with np.errstate(invalid='ignore', divide='ignore'):
            fine = (np.all((steps <= -0.25 * cfg.jerk_max_mps3 * dt) & (steps >= low), axis=0)
                    & np.all(ok, axis=0) & np.all(np.isfinite(acc), axis=0)
                    & np.all(gears == gears[-1], axis=0))
            # the pace (the steps' median) only where all else holds: the median is most of
            # this function's cost, and few of a batch are mid-ramp at any sample
            # (one vehicle and a batch alike, as columns: one vehicle is one column)
            shape, fine = np.shape(fine), np.array(fine).reshape(-1)
            if np.any(fine):
                candidates = steps.reshape(len(steps), -1)[:, fine]
                pace = np.median(candidates, axis=0)
                fine[fine] = np.all(np.abs(candidates - pace) <= 0.05 * np.abs(pace), axis=0)
            fine = fine.reshape(shape)
            d_cmd = cmd[-1 - delay] - cmd[-1 - delay - window]
            d_acc = acc[-1] - acc[-1 - window]
            measured = clip(d_acc / np.where(fine, d_cmd, -1.0), 1.0 / cfg.mass_ratio_max, 1.0)
        learned = where(fine, measured, self.response)
        return float(learned) if self.batch_shape == () else learned

    @property
    def mode(self):
        """The mode now: a :class:`Mode` for one vehicle, an int array for a batch."""
        return Mode(int(self._mode)) if self.batch_shape == () else self._mode

    @mode.setter
    def mode(self, value) -> None:
        self._mode = (int(value) if self.batch_shape == () else
                      np.broadcast_to(np.asarray(value, dtype=int), self.batch_shape).copy())

    def _lead_decel(self, dt: float, v_lead):
        """The lead's deceleration over the last interval, from its measured speeds."""
        previous, self._v_lead_prev = self._v_lead_prev, v_lead
        if not dt > 0.0:
            return self._full(0.0)
        decel = clip((previous - v_lead) / dt, 0.0, self.cfg.lead_decel_max_mps2)
        return where(isfinite(decel), decel, 0.0)

    def step(self, dt: float, gap, v, v_lead, requested_mps2, command_age_s,
             ego_decel_mps2=None, grade_rad=0.0, accel_meas_mps2=math.nan,
             road_decel_mps2=math.inf, best_decel_mps2=None,
             accel_cap_mps2=None, partial_share=None) -> Decision:
        """Decide the acceleration passed to the vehicle for this sample.

        ``ego_decel_mps2`` is the deceleration the margin may count on (default
        ``brake_decel_mps2``; :meth:`command` passes :func:`achievable_decel`);
        ``road_decel_mps2`` the most the road gives as reported (inf: unknown), beyond which
        no controlled deceleration is asked (the tyres would only slip); ``best_decel_mps2``
        what full braking gives at best (the unladen vehicle: default ``ego_decel_mps2``),
        against which the staged response judges whether partial braking can still avoid the
        collision (a laden vehicle's partial braking saturates at its own full braking, and the
        deceleration loop on the measured acceleration takes it there); ``accel_cap_mps2`` the
        largest propulsive acceleration passed (default ``accel_max_mps2``; :meth:`command`
        passes one that lets a laden vehicle climb); ``partial_share`` the share of it beyond
        which full braking is needed (default ``cfg.partial_share``; :meth:`command` passes
        ``partial_share_road`` where the road limits it).
        """
        cfg = self.cfg
        gap, v, v_lead, requested_mps2, accel_meas_mps2, grade_rad = (
            self._input(x) for x in (gap, v, v_lead, requested_mps2, accel_meas_mps2,
                                     grade_rad))
        command_age_s = self._input(command_age_s)
        with np.errstate(invalid='ignore', over='ignore'):  # arrays only; floats never warn
            kinematic = kinematics_valid(cfg, gap, v, v_lead)
            valid = logical_and(kinematic, inputs_valid(cfg, gap, v, v_lead, grade_rad),
                                isfinite(requested_mps2))
            a_e = (cfg.brake_decel_mps2 if ego_decel_mps2 is None
                   else self._input(ego_decel_mps2))
            target_on = logical_and(kinematic, has_target(cfg, gap))
            if cfg.staged_response:  # the lead's speed and deceleration from its track
                self.tracker.update(dt, gap, v_lead, v, target_on)
                # a frozen or implausible lead signal is a fault (the track takes the range
                # alone meanwhile, and the margin and the stages go on with it)
                track = self.tracker
                doubt = logical_and(target_on, track.doubtful)
                # a stale range: the track's prediction stands in for it
                gap = where(target_on, track.gap_or_prediction(gap), gap)
                valid = logical_and(valid, logical_not(doubt))
                # in doubt, the pessimistic edge of the track: a slower lead braking harder
                sigmas = where(doubt, FAULT_TRACK_SIGMAS, 0.0)
                v_lead = where(target_on, maximum(track.lead_speed - sigmas
                                                  * track.lead_speed_std, 0.0), v_lead)
                lead_decel = where(target_on, clip(-track.lead_accel + sigmas
                                                   * track.lead_accel_std, 0.0,
                                                   cfg.lead_decel_max_mps2), 0.0)
            else:  # the margin response: two measured speeds differenced
                lead_decel = self._lead_decel(dt, v_lead)
            s_safe = where(target_on, safe_gap(cfg, v, v_lead, a_e, maximum(a_e, lead_decel)),
                           math.nan)
            a_req = where(target_on, required_decel(gap, v, v_lead, lead_decel, cfg.gap_min_m,
                                                    cfg.dead_time_s), 0.0)
            # full braking once partial braking can no longer avoid the collision; partial
            # braking once the ACC's authority is not enough, on a slippery road a share of
            # what the road gives (so the stages keep their order there too)
            best = a_e if best_decel_mps2 is None else self._input(best_decel_mps2)
            full = (cfg.partial_share if partial_share is None
                    else self._input(partial_share)) * best
            a_acc = minimum(acc_authority(cfg, v), ROAD_AUTHORITY_SHARE * full)
            warning = logical_and(target_on, a_req > cfg.warning_share * a_acc)
            takeover = logical_and(target_on, a_req > a_acc)
            previous = self._mode
            bound = None  # the barrier filter's bound on the acceleration, where it is on
            if cfg.staged_response:
                needed = logical_and(target_on, a_req > full)
                # full braking once needed for full_onset_s (a noisy track's spike past the
                # threshold is not a situation; partial braking, asking for what the brakes
                # give, acts meanwhile), at once where not even that would do (or in contact)
                self._needed_for = where(needed, self._needed_for + dt, 0.0)
                violated = logical_and(needed, logical_or(
                    self._needed_for >= cfg.full_onset_s - 1e-9, previous == Mode.OVERRIDE,
                    a_req >= best, gap <= 0.0))
                if cfg.cbf_rate_per_s > 0.0:  # the barrier filter: partial braking is
                    # where the ACC's request would leave the barrier at its own authority
                    bound = where(target_on, barrier_accel_bound(
                        gap, v, v_lead, lead_decel, cfg.gap_min_m, cfg.dead_time_s,
                        maximum(a_acc, DECEL_FLOOR_MPS2), cfg.cbf_rate_per_s), math.inf)
                    stage = logical_and(target_on, bound < requested_mps2 - BARRIER_TOLERANCE_MPS2)
                else:
                    stage = takeover
                # partial braking once its cause has held for stage_onset_s (a noisy track's
                # spike past the ACC's authority is not a situation)
                self._takeover_for = where(stage, self._takeover_for + dt, 0.0)
                partial = logical_and(stage, logical_not(violated), logical_or(
                    self._takeover_for >= cfg.stage_onset_s - 1e-9, previous == Mode.PARTIAL))
                clear = logical_and(valid, a_req <= 0.5 * full)
                self._partial_clear = where(logical_or(stage, previous == Mode.OVERRIDE), 0.0,
                                            self._partial_clear + dt)
            else:
                # released, the vehicle brakes at most at the comfort limit: clear only if that
                # suffices against a lead braking as hard (or harder, as measured)
                a_comfort = minimum(a_e, max(cfg.decel_max_mps2, DECEL_FLOOR_MPS2))
                s_release = where(target_on, safe_gap(cfg, v, v_lead, a_comfort, maximum(
                    a_comfort, lead_decel)), math.nan)
                violated = logical_and(target_on, gap <= s_safe)
                partial = False
                clear = logical_and(valid, logical_or(
                    logical_not(target_on), gap > maximum(s_safe, s_release)
                    + cfg.release_margin_m))
            self._clear_for = where(clear, self._clear_for + dt, 0.0)
            mode = next_mode(previous, valid, command_age_s, violated, self._clear_for, cfg,
                             partial, self._partial_clear)
            mode = int(mode) if self.batch_shape == () else mode
            transition = mode != previous
            self._mode = mode
            # leave emergency braking from what the vehicle does now (no braking harder than
            # full braking), then ramp out at the release jerk (measured-acceleration terms)
            start = where(isfinite(accel_meas_mps2), accel_meas_mps2, -cfg.decel_max_mps2)
            leaving = logical_and(previous == Mode.OVERRIDE, mode != Mode.OVERRIDE)
            releasing = logical_and(mode == Mode.NOMINAL, logical_or(leaving, self._releasing))
            max_step = jerk_step(cfg, mode, dt, releasing, self.response)
            accel = where(leaving, minimum(start, cfg.accel_max_mps2), self.accel)
            # no controlled deceleration beyond what the road gives (as reported)
            decel_max = minimum(cfg.decel_max_mps2, maximum(road_decel_mps2, DECEL_FLOOR_MPS2))
            cap = cfg.accel_max_mps2 if accel_cap_mps2 is None else self._input(accel_cap_mps2)
            target = clip(requested_mps2, -decel_max, cap)
            # partial braking: what is needed with a margin, at most the achievable deceleration
            # (the controller's own request when it brakes harder)
            most = maximum(road_decel_mps2, a_e)
            if bound is not None:  # the barrier's bound: the filter's QP in closed form (with
                limit = maximum(bound, -most)  # the clip below)
            else:
                limit = -minimum(cfg.partial_gain * a_req, most)
            target = where(mode == Mode.PARTIAL, minimum(target, limit), target)
            controlled = logical_or(mode == Mode.FAULT, mode == Mode.FALLBACK)
            self.accel = where(
                mode == Mode.OVERRIDE, -cfg.emergency_decel_mps2,  # emergency: no jerk limit
                where(controlled, limit_rate(accel, -minimum(cfg.fallback_decel_mps2, decel_max),
                                             max_step),
                      limit_rate(accel, target, max_step)))
            # the ramp out ends where the acceleration has come back to what is asked
            self._releasing = logical_and(releasing, self.accel < target - 1e-9)
            ttc = where(target_on, time_to_collision(gap, v, v_lead), math.nan)
        if self.batch_shape == ():
            return Decision(Mode(mode), self.accel, s_safe, float(ttc), bool(transition),
                            bool(warning), bool(takeover), float(a_req))
        return Decision(mode, self.accel, s_safe, ttc, transition, warning, takeover, a_req)

    def command(self, dt: float, gap, v, v_lead, torque_request, command_age_s,
                gear=1.0, accel_meas_mps2=math.nan, grade_rad=0.0,
                friction=math.nan) -> TorqueDecision:
        """Decide the torque passed to the vehicle for this sample (see the module notes).

        ``torque_request`` is None when the controller's request for this sample is missing
        (the last command is held until the watchdog trips); ``command_age_s`` is the time
        since the last request arrived.  ``accel_meas_mps2`` is the acceleration measured over
        the last interval (/ego/accel), ``grade_rad`` the road grade (uphill positive),
        ``friction`` the road-condition input's friction coefficient (``friction_fallback``
        while it is invalid).  The margin counts on no more deceleration than full braking
        was measured to achieve in this emergency (``brake_settle_s``), whatever the road's
        input says: a road-condition input that reports a dry road on ice is found out by the
        first emergency braking.
        """
        cfg = self.cfg
        gap, v, v_lead, grade_rad, accel_meas_mps2, friction = (
            self._input(x) for x in (gap, v, v_lead, grade_rad, accel_meas_mps2, friction))
        if self.batch_shape == ():
            gear = float(gear)
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):  # arrays only
            # NaN too: the loop holds
            accel_meas_mps2 = where(abs(accel_meas_mps2) <= ACCEL_PLAUSIBLE_MPS2,
                                    accel_meas_mps2, math.nan)
            gain = nominal_gain(cfg, gear)
            model_gain = where(isfinite(gain), gain, min(cfg.gear_gains_nominal))
            grade_ok = logical_and(isfinite(grade_rad), abs(grade_rad) <= cfg.grade_max_rad)
            reported = plausible_friction(friction)
            friction = where(reported, friction, cfg.friction_fallback)
            grade_sup = where(grade_ok, grade_rad, -cfg.grade_max_rad)
            # what full braking achieved in this emergency, once it has settled (moving)
            settled = logical_and(self._mode == Mode.OVERRIDE,
                                  self._braking_for >= cfg.brake_settle_s,
                                  isfinite(accel_meas_mps2), v > STANDSTILL_SPEED_MPS)
            self.decel_achieved = where(settled, minimum(self.decel_achieved, maximum(
                -accel_meas_mps2, DECEL_FLOOR_MPS2)), self.decel_achieved)
            a_e = minimum(achievable_decel(cfg, model_gain, grade_sup, friction),
                          self.decel_achieved)
            road_decel = where(reported, -accel_range(tyre_limits(
                friction, grade_sup, cfg.gravity_mps2, 1.0), grade_sup, cfg.gravity_mps2)[0],
                math.inf)
            # the acceleration limit holds for the vehicle as it is: on a climb a laden vehicle
            # needs up to mass_ratio_max times the slope in the unladen model's terms to move
            # at all (926 N m held a 25 t truck at rest on 10 %); where the measured
            # acceleration is already at the limit, the command rises no further
            climb = maximum(where(grade_ok, cfg.gravity_mps2 * sin(where(grade_ok, grade_rad,
                                                                         0.0)), 0.0), 0.0)
            cap = cfg.accel_max_mps2 + cfg.mass_ratio_max * climb
            at_limit = logical_and(isfinite(accel_meas_mps2),
                                   accel_meas_mps2 >= cfg.accel_max_mps2)
            cap = where(at_limit, minimum(cap, maximum(self._propulsive, cfg.accel_max_mps2)),
                        cap)
            best = minimum(achievable_decel(cfg, model_gain, grade_sup, friction, 1.0),
                           self.decel_achieved)
            # the road, not the brakes, limits full braking: its derated grip is a margin of
            # its own
            brakes = minimum(achievable_decel(cfg, model_gain, grade_sup, math.inf, 1.0),
                             self.decel_achieved)
            share = where(best < brakes - 1e-9, cfg.partial_share_road, cfg.partial_share)
            # what the loop learns from the interval just measured (taken if it goes on)
            loop_on = isfinite(self._loop_target)
            learned = where(loop_on, decel_loop_step(self.correction, self._loop_target,
                                                     accel_meas_mps2, v, dt, cfg, self._held),
                            0.0)
            grade_term = where(grade_ok, cfg.gravity_mps2 * sin(where(grade_ok, grade_rad,
                                                                      0.0)), 0.0)
            previous = self._mode
            answered = logical_and(previous == Mode.OVERRIDE, self._propulsive < 0.0,
                                   isfinite(accel_meas_mps2), v > STANDSTILL_SPEED_MPS)
            # how the vehicle answered full braking: its gain over the calibration's, not
            # measured where the tyres, not the brakes, set the deceleration (after a downshift
            # a truck braked at the road's 9 m/s^2; the response that read into the larger
            # torque kept the released command at the tyres' limit for a second)
            answered = logical_and(answered, -accel_meas_mps2 < TYRE_BOUND_SHARE * road_decel)
            self.response = where(answered, clip(
                (accel_meas_mps2 + grade_term) / where(answered, self._propulsive, -1.0),
                1.0 / cfg.mass_ratio_max, 1.0), self.response)
            if cfg.ramp_response_window_s > 0.0:
                self.response = self._ramp_response(dt, accel_meas_mps2, v, gear, road_decel)
            requested = (self.accel if torque_request is None
                         else gain * self._input(torque_request))
        d = self.step(dt, gap, v, v_lead, where(isfinite(gain), requested, math.nan),
                      command_age_s, a_e, grade_rad, accel_meas_mps2, road_decel, best, cap,
                      share)
        mode = int(d.mode) if self.batch_shape == () else d.mode
        accel = self.accel  # what step() decided, in the acceleration domain
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            # a request at the comfort limit: looped until it is LOOP_HYSTERESIS_MPS2 within
            # it (a request hovering at the limit toggled the loop every sample, each time
            # dropping its correction: a laden truck asked for 3.5 got 2.1 m/s^2 for 3 s)
            at_limit = logical_or(requested < -cfg.decel_max_mps2, logical_and(
                loop_on, requested < -cfg.decel_max_mps2 + LOOP_HYSTERESIS_MPS2))
            looped = logical_and(cfg.decel_loop_gain_per_s > 0.0, logical_or(
                mode == Mode.FAULT, mode == Mode.FALLBACK, mode == Mode.PARTIAL, logical_and(
                    mode == Mode.NOMINAL, isfinite(requested), at_limit)))
            override = mode == Mode.OVERRIDE
            released = logical_and(logical_not(override), previous == Mode.OVERRIDE)
            releasing = logical_and(mode == Mode.NOMINAL, logical_or(released, self._releasing))
            max_step = jerk_step(cfg, mode, dt, releasing, self.response)
            # at rest, asked to brake less than the brakes hold: they let go at once (the car
            # stands while they do, so nothing jerks), and the loop lets go of its correction;
            # held instead, the inner loop re-based on the held torque and the two stood still
            # for 23 s behind a lead driving away (a laden truck on a 6-8 % descent)
            rest_release = logical_and(
                mode == Mode.NOMINAL, self._at_rest_for >= AT_REST_S, isfinite(requested),
                self._propulsive < 0.0, requested > self._propulsive)
            free = logical_and(logical_not(override), logical_not(released),
                               logical_not(rest_release))
            loop = logical_and(free, looped)
            handed = logical_and(free, logical_not(looped))
            # released: go on from what the vehicle does now (within the comfort limits), with
            # the command the measured braking response says that takes
            start = accel
            from_release = (start + grade_term) / self.response
            # the loop: target plus its correction, jerk-limited too
            correction_loop = where(loop_on, learned, 0.0)
            target = accel + correction_loop
            loop_cmd = limit_rate(self._propulsive, target, max_step)
            # handed over: the loop hands over what it sent, bumpless
            handed_target = clip(requested, -cfg.decel_max_mps2, cap)
            bumpless = limit_rate(self._propulsive, handed_target, max_step)
            handed_accel = where(loop_on, bumpless, accel)
            let_go = minimum(clip(requested, -cfg.decel_max_mps2, cfg.accel_max_mps2), 0.0)
            propulsive = select([override, released, rest_release, loop],
                                [model_gain * cfg.torque_min_nm, from_release, let_go, loop_cmd],
                                handed_accel)
            released_looped = logical_and(released, looped)
            self.accel = select([released_looped, released, rest_release, handed],
                                [start, from_release, let_go, handed_accel], accel)
            self.correction = select([override, released_looped, released, loop],
                                     [0.0, from_release - start, 0.0, correction_loop], 0.0)
            self._loop_target = select([released_looped, loop], [start, accel], math.nan)
            held = logical_and(loop, loop_cmd != target)
            # the ramp out ends where the command has come back to what is asked: the loop's
            # target ramps in step(); handed over, the command ramps here
            self._releasing = select([loop, handed, rest_release], [
                self._releasing, logical_and(releasing, propulsive < handed_target - 1e-9),
                False], releasing)
            torque = clip(propulsive / model_gain, cfg.torque_min_nm, cfg.torque_max_nm)
        self._held = logical_or(held, torque <= cfg.torque_min_nm)
        self._propulsive = model_gain * torque
        self._braking_for = where(override, self._braking_for + dt, 0.0)
        self._at_rest_for = where(v <= AT_REST_SPEED_MPS, self._at_rest_for + dt, 0.0)
        self.decel_achieved = where(override, self.decel_achieved, math.inf)  # per emergency
        track = self.tracker
        if self.batch_shape != ():
            return TorqueDecision(mode, torque, self._propulsive, d.safe_gap_m, d.ttc_s,
                                  d.transition, '', a_e, self.correction, friction, d.warning,
                                  d.takeover, d.required_decel_mps2, track.lead_speed,
                                  track.lead_accel, self._releasing)
        if d.mode == Mode.OVERRIDE and cfg.staged_response:
            reason = (f'{d.required_decel_mps2:.2f} m/s^2 needed to stay {cfg.gap_min_m} m '
                      f'behind the lead, over {cfg.partial_share} of the achievable '
                      f'{a_e:.2f} m/s^2: full braking')
        elif d.mode == Mode.OVERRIDE:
            reason = (f'gap {gap:.2f} m within the safe gap {d.safe_gap_m:.2f} m '
                      f'(achievable deceleration {a_e:.2f} m/s^2): full braking')
        elif d.mode == Mode.PARTIAL and cfg.cbf_rate_per_s > 0.0:
            reason = (f'the barrier at the ACC\'s {acc_authority(cfg, v):.2f} m/s^2 lowers the '
                      f'request ({d.required_decel_mps2:.2f} m/s^2 needed): partial braking')
        elif d.mode == Mode.PARTIAL:
            reason = (f'{d.required_decel_mps2:.2f} m/s^2 needed, beyond the ACC\'s '
                      f'{acc_authority(cfg, v):.2f}: take-over request, partial braking')
        elif d.mode == Mode.FAULT and bool(track.doubtful):
            reason = (f'the lead\'s range and range rate disagree by '
                      f'{float(track.disagreement):.2f} m over {cfg.range_rate_check_s} s (a '
                      'frozen or implausible signal): the range alone, controlled deceleration')
        elif d.mode == Mode.FAULT:
            reason = (f'invalid input: gap={gap}, v={v}, v_lead={v_lead}, '
                      f'torque_request={torque_request}, gear={gear}, grade={grade_rad}')
        elif d.mode == Mode.FALLBACK:
            reason = f'no command for {float(command_age_s):.3f} s'
        else:
            reason = 'nominal'
        return TorqueDecision(d.mode, float(torque), float(self._propulsive), d.safe_gap_m,
                              d.ttc_s, d.transition, reason, float(a_e), float(self.correction),
                              float(friction), d.warning, d.takeover, d.required_decel_mps2,
                              track.lead_speed, track.lead_accel, bool(self._releasing))
