"""Safety supervisor core (lesson section 6.2), pure numpy, independent of the adaptive loop.

It sees only its own inputs (gap, ego and lead speed, the requested command, the time since the
last command) and decides what reaches the vehicle:

* kinematic margin ``s_safe = s0 + h v + max(0, v^2 - v_L^2) / (2 a_brake)``; an override to
  emergency braking when ``s <= s_safe``, released with hysteresis when ``s > s_safe + margin``
  for ``release_time_s``;
* acceleration and jerk limits on the command it passes (emergency braking excepted);
* sensor validity (non-finite, out of range, stale or backwards-in-time inputs are faults) and a
  command watchdog: without a command for ``watchdog_timeout_s`` the vehicle gets a controlled
  deceleration (fallback).

Modes are a small state machine, :func:`next_mode`, kept apart from the stateful class, so that
transitions are testable on their own.

On the command path the supervisor works in the torque domain (:meth:`Supervisor.command`): it
reads the requested torque as the *propulsive* acceleration ``b_g T`` of its own calibrated
model of the unladen vehicle (a gain per gear, ``gear_gains_nominal``; nothing from the adaptive
loop or the estimator), limits and rate-limits that acceleration, and converts back with the
same gain.  The unladen vehicle has the largest plausible gain, so a laden one accelerates and
jerks less than the limits; emergency braking then decelerates less than ``emergency_decel``
too (a real brake system closes a deceleration loop; this model does not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from acc_common.config import check_ranges, param, require


class Mode(IntEnum):
    """What the supervisor does with the command."""

    NOMINAL = 0   #: pass the controller's command (acceleration and jerk limited)
    OVERRIDE = 1  #: emergency braking: the margin is violated
    FAULT = 2     #: an input is invalid: controlled deceleration
    FALLBACK = 3  #: no command within the watchdog time: controlled deceleration


@dataclass(frozen=True)
class SupervisorConfig:
    """Margins, limits and timing of the supervisor."""

    standstill_gap_m: float = param(5.0, 'Margin standstill gap s0 of s_safe [m]', 0.0, 50.0)
    time_headway_s: float = param(0.5, 'Margin headway h of s_safe [s]', 0.0, 5.0)
    brake_decel_mps2: float = param(6.0, 'Deceleration a_brake assumed by s_safe [m/s^2]',
                                    0.5, 15.0)
    release_margin_m: float = param(2.0, 'Hysteresis: release the override only above '
                                    's_safe + this [m]', 0.0, 50.0)
    release_time_s: float = param(1.0, 'Hysteresis: ... held for this long [s]', 0.0, 60.0)
    emergency_decel_mps2: float = param(6.0, 'Emergency braking deceleration [m/s^2]', 0.5, 15.0)
    fallback_decel_mps2: float = param(2.0, 'Controlled deceleration on fault or watchdog '
                                       '[m/s^2]', 0.1, 10.0)
    accel_max_mps2: float = param(2.0, 'Largest acceleration passed in NOMINAL [m/s^2]',
                                  0.0, 10.0)
    decel_max_mps2: float = param(3.5, 'Largest deceleration passed in NOMINAL [m/s^2]',
                                  0.0, 15.0)
    jerk_max_mps3: float = param(2.5, 'Jerk limit outside emergency braking [m/s^3]',
                                 0.1, 100.0)
    watchdog_timeout_s: float = param(0.2, 'No command for this long: FALLBACK [s]',
                                      0.001, 10.0)
    speed_max_mps: float = param(70.0, 'Speeds above this are invalid [m/s]', 1.0, 200.0)
    gap_max_m: float = param(500.0, 'Gaps above this are invalid [m]', 1.0, 1e5)
    gear_gains_nominal: tuple = param((9.0e-4,), 'Calibrated propulsion gain b_g of each gear '
                                      '(gear 1 first) of the unladen vehicle; one value serves '
                                      'every gear [m/s^2 per N m]', 1e-7, 1.0)
    torque_min_nm: float = param(-10000.0, 'Strongest braking torque the supervisor commands '
                                 '[N m]', -1e6, 0.0)
    torque_max_nm: float = param(2500.0, 'Largest propulsion torque the supervisor passes '
                                 '[N m]', 0.0, 1e6)

    def __post_init__(self) -> None:
        check_ranges(self)
        require(len(self.gear_gains_nominal) >= 1, 'gear_gains_nominal needs at least one gain')
        require(self.emergency_decel_mps2 >= self.fallback_decel_mps2,
                f'emergency_decel_mps2={self.emergency_decel_mps2} must be at least '
                f'fallback_decel_mps2={self.fallback_decel_mps2}')


def safe_gap(cfg: SupervisorConfig, v: np.ndarray, v_lead: np.ndarray) -> np.ndarray:
    """``s_safe = s0 + h v + max(0, v^2 - v_L^2) / (2 a_brake)`` [m] (section 6.2)."""
    closing = np.maximum(0.0, v * v - v_lead * v_lead)
    return cfg.standstill_gap_m + cfg.time_headway_s * v + closing / (2.0 * cfg.brake_decel_mps2)


def time_to_collision(gap: np.ndarray, v: np.ndarray, v_lead: np.ndarray) -> np.ndarray:
    """``s / (v - v_L)`` while closing, inf otherwise [s]."""
    closing = np.asarray(v - v_lead, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(closing > 1e-9, gap / closing, np.inf)


def inputs_valid(cfg: SupervisorConfig, gap: float, v: float, v_lead: float) -> bool:
    """Finite and physically plausible inputs."""
    return (all(math.isfinite(x) for x in (gap, v, v_lead)) and -1.0 <= gap <= cfg.gap_max_m
            and 0.0 <= v <= cfg.speed_max_mps and 0.0 <= v_lead <= cfg.speed_max_mps)


def next_mode(mode: Mode, valid: bool, command_age_s: float, violated: bool,
              released_for_s: float, cfg: SupervisorConfig) -> Mode:
    """The supervisor's mode transition (priority: fault, override, watchdog, nominal)."""
    if not valid:
        return Mode.FAULT
    if violated:
        return Mode.OVERRIDE
    if mode == Mode.OVERRIDE and released_for_s < cfg.release_time_s:
        return Mode.OVERRIDE  # hysteresis: hold until clear for long enough
    if command_age_s > cfg.watchdog_timeout_s:
        return Mode.FALLBACK
    return Mode.NOMINAL


def limit_rate(previous: float, target: float, max_step: float) -> float:
    """Move from ``previous`` toward ``target`` by at most ``max_step``."""
    return previous + min(max(target - previous, -max_step), max_step)


class Decision(NamedTuple):
    mode: Mode
    accel_cmd_mps2: float   #: acceleration that reaches the vehicle
    safe_gap_m: float
    ttc_s: float
    transition: bool        #: the mode changed at this sample


class TorqueDecision(NamedTuple):
    mode: Mode
    torque_nm: float        #: torque that reaches the vehicle
    accel_cmd_mps2: float   #: its propulsive acceleration b_g T in the supervisor's model
    safe_gap_m: float
    ttc_s: float
    transition: bool
    reason: str             #: why the mode is what it is (for the log and /diagnostics)


def nominal_gain(cfg: SupervisorConfig, gear: float) -> float:
    """The calibrated gain of ``gear``; NaN for a gear the calibration does not know."""
    gains = cfg.gear_gains_nominal
    if len(gains) == 1:
        return gains[0]
    if not math.isfinite(gear) or gear != int(gear) or not 1 <= gear <= len(gains):
        return math.nan
    return gains[int(gear) - 1]


class Supervisor:
    """Stateful supervisor: call :meth:`step` once per sample with the elapsed time ``dt``."""

    def __init__(self, cfg: SupervisorConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.mode = Mode.NOMINAL
        self.accel = 0.0
        self._clear_for = 0.0

    def step(self, dt: float, gap: float, v: float, v_lead: float, requested_mps2: float,
             command_age_s: float) -> Decision:
        """Decide the acceleration passed to the vehicle for this sample."""
        cfg = self.cfg
        valid = inputs_valid(cfg, gap, v, v_lead) and math.isfinite(requested_mps2)
        s_safe = float(safe_gap(cfg, v, v_lead)) if valid else math.nan
        violated = valid and gap <= s_safe
        clear = valid and gap > s_safe + cfg.release_margin_m
        self._clear_for = self._clear_for + dt if clear else 0.0
        mode = next_mode(self.mode, valid, command_age_s, violated, self._clear_for, cfg)
        transition = mode != self.mode
        self.mode = mode
        jerk_step = cfg.jerk_max_mps3 * dt
        if mode == Mode.OVERRIDE:
            self.accel = -cfg.emergency_decel_mps2  # emergency braking: no jerk limit
        elif mode in (Mode.FAULT, Mode.FALLBACK):
            self.accel = limit_rate(self.accel, -cfg.fallback_decel_mps2, jerk_step)
        else:
            target = min(max(requested_mps2, -cfg.decel_max_mps2), cfg.accel_max_mps2)
            self.accel = limit_rate(self.accel, target, jerk_step)
        ttc = float(time_to_collision(gap, v, v_lead)) if valid else math.nan
        return Decision(mode, self.accel, s_safe, ttc, transition)

    def command(self, dt: float, gap: float, v: float, v_lead: float,
                torque_request: float | None, command_age_s: float,
                gear: float = 1.0) -> TorqueDecision:
        """Decide the torque passed to the vehicle for this sample (see the module notes).

        ``torque_request`` is None when the controller's request for this sample is missing
        (the last command is held until the watchdog trips); ``command_age_s`` is the time
        since the last request arrived.
        """
        cfg = self.cfg
        gain = nominal_gain(cfg, gear)
        requested = self.accel if torque_request is None else gain * torque_request
        d = self.step(dt, gap, v, v_lead, requested if math.isfinite(gain) else math.nan,
                      command_age_s)
        if d.mode == Mode.OVERRIDE:
            reason = f'gap {gap:.2f} m within the safe gap {d.safe_gap_m:.2f} m'
        elif d.mode == Mode.FAULT:
            reason = (f'invalid input: gap={gap}, v={v}, v_lead={v_lead}, '
                      f'torque_request={torque_request}, gear={gear}')
        elif d.mode == Mode.FALLBACK:
            reason = f'no command for {command_age_s:.3f} s'
        else:
            reason = 'nominal'
        if not math.isfinite(gain):  # no trustworthy model: decelerate with the weakest gain
            gain = min(cfg.gear_gains_nominal)
        torque = min(max(d.accel_cmd_mps2 / gain, cfg.torque_min_nm), cfg.torque_max_nm)
        return TorqueDecision(d.mode, torque, d.accel_cmd_mps2, d.safe_gap_m, d.ttc_s,
                              d.transition, reason)
