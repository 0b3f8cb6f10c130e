"""Direct adaptive torque law with box projection (lesson sections 4 and 7), pure numpy.

The plant is ``dv/dt = b T - a0 - a1 v - a2 v^2 - g sin(alpha)`` with unknown ``b > 0``.  With the
regressor ``phi = [a_c - k_e e, 1, v, v^2, g sin(alpha)]`` the ideal torque is
``T* = theta*^T phi``, ``theta* = [1/b, a0/b, a1/b, a2/b, 1/b]``.  The implemented recursion
(section 7) is::

    v_c[k+1]   = sat[0, v_set](v_c[k] + Ts a_ref[k])          command speed
    a_c[k]     = (v_c[k+1] - v_c[k]) / Ts                      its realised derivative
    e[k]       = v[k] - v_c[k+1]                               tracking error
    T[k]       = sat[T_min, T_max](theta_hat[k]^T phi[k])      torque (+ drive, - brake)
    theta[k+1] = Proj_box(theta_hat[k] - Ts Gamma phi[k] e[k]) gradient step, box projection

Every function broadcasts: scalars for one vehicle, arrays of shape ``(n,)`` (and ``(n, 5)`` for
vectors) for a batch of scenarios.  The evaluation order is the lesson listing's, so a scalar run
agrees with it bit for bit.

References
----------
Lesson sections 4, 4.1 and 7; Ioannou & Kokotovic (1984).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from acc_common.types import Real

from acc_common.config import check_ordered, check_ranges, param, require
from acc_common.elementwise import clip, logical_and, logical_or, minimum, scalar, where
from acc_common.linalg import dot
from acc_common.road import plausible_friction, tyre_limits

N_THETA = 5
#: Held at a standstill by command yet still this fast: the hold does not hold [m/s].
HOLD_ROLLING_MPS = 0.05


@dataclass(frozen=True)
class AdaptiveConfig:
    """Gains, limits and initial estimate of the adaptive law; defaults are the lesson's."""

    sample_time_s: float = param(0.01, 'Controller sample period T_s [s]', 1e-4, 1.0)
    command_speed_max_mps: float = param(30.0, 'Upper limit of the command speed v_c (v_set) '
                                         '[m/s]', 0.0, 70.0)
    kv_inner: float = param(1.5, 'Tracking-error gain k_e of the regressor [1/s]', 1e-3, 50.0)
    gravity_mps2: float = param(9.81, 'Gravitational acceleration g [m/s^2]', 9.0, 10.5)
    torque_min_nm: float = param(-2500.0, 'Lower torque limit (full braking) [N m]',
                                 -1e6, 0.0)
    torque_max_nm: float = param(2500.0, 'Upper torque limit (full propulsion) [N m]', 0.0, 1e6)
    gamma: tuple = param((50.0, 5.0, 0.20, 0.002, 50.0),
                         'Adaptation gains diag(Gamma), one per theta component', 0.0, 1e6,
                         size=N_THETA)
    theta_init: tuple = param((900.0, 80.0, 4.0, 0.30, 900.0),
                              'Initial estimate theta_hat(0) ~ [1/b, a0/b, a1/b, a2/b, 1/b]',
                              -1e7, 1e7, size=N_THETA)
    theta_lower: tuple = param((300.0, 0.0, 0.0, 0.0, 300.0),
                               'Lower corner of the projection box Omega', -1e7, 1e7,
                               size=N_THETA)
    theta_upper: tuple = param((2500.0, 500.0, 50.0, 5.0, 2500.0),
                               'Upper corner of the projection box Omega', -1e7, 1e7,
                               size=N_THETA)
    # Robust modifications of section 6; all off by default, so the ideal law of the lesson's
    # reference drive stays reproducible bit for bit.
    saturation_gating: bool = param(False, 'Section 6 chi_sat: no gradient adaptation while the '
                                    'applied torque differs from the requested one')
    sigma_leakage: float = param(0.0, 'Section 6 sigma-leakage of theta_hat toward theta_leak '
                                 '[1/s]; 0 = off', 0.0, 10.0)
    theta_leak: tuple = param((900.0, 80.0, 4.0, 0.30, 900.0),
                              'Leakage target theta_0 (nominal parameters)', -1e7, 1e7,
                              size=N_THETA)
    dead_zone_mps: float = param(0.0, 'Section 6 dead zone: no gradient adaptation while '
                                 '|e| <= epsilon [m/s]; 0 = off', 0.0, 5.0)
    torque_rate_max_nmps: float = param(0.0, 'Rate limit of the torque command, through zero '
                                        'between propulsion and braking too [N m/s]; 0 = off',
                                        0.0, 1e7)
    override_tolerance_nm: float = param(1.0, 'The applied torque (powertrain status) differs '
                                         'from the last command by more than this: overridden '
                                         '(by the supervisor or the actuator) [N m]', 0.0, 1e6)
    bumpless_transfer: bool = param(False, 'While overridden, the command speed follows the '
                                    'speed and the command restarts from the applied torque '
                                    '(rate-limited), so authority returns without a bump')
    standstill_hold_nm: float = param(0.0, 'Stop-and-go: braking torque held while the command '
                                      'speed is zero and a_ref <= 0, so the car comes to rest '
                                      'and stays there (no adaptation meanwhile; while it still '
                                      'rolls, the hold grows by itself every second) [N m]; '
                                      '0 = off', 0.0, 1e5)
    command_anti_windup: bool = param(False, 'The command speed v_c does not run further ahead '
                                      'of the speed while the last torque was saturated in '
                                      'that direction (conditional integration; a_c stays '
                                      'a_ref): a vehicle that cannot follow a_ref does not '
                                      'wind v_c up and then drive on at full torque when '
                                      'a_ref falls')
    gear_scheduling: bool = param(False, 'Section 6.1: schedule theta_0 by gear and adapt the '
                                  'residual: at a shift theta_hat, the box and theta_leak are '
                                  'scaled by b_old / b_new (theta_init and the box are gear 1\'s)')
    gear_gains_nominal: tuple = param((1.0e-3,), 'Nominal propulsion gain b_g of each gear, '
                                      'gear 1 first (with gear_scheduling) [m/s^2 per N m]',
                                      1e-7, 1.0)
    road_gating: bool = param(False, 'No gradient adaptation while the command asks the tyres '
                              'for more than the road-condition input says the road carries '
                              '(T / theta_0 beyond acc_common.road\'s limits): the tyres '
                              'slip, and the model b T no longer holds')
    drive_axle_load_share: float = param(0.6, 'The driven axle\'s share of the normal load (the '
                                         'vehicle\'s calibration), for road_gating [-]',
                                         0.05, 1.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        require(self.torque_min_nm < self.torque_max_nm,
                f'torque_min_nm={self.torque_min_nm} must be below '
                f'torque_max_nm={self.torque_max_nm}')
        check_ordered('theta_lower', self.theta_lower, 'theta_upper', self.theta_upper)
        check_ordered('theta_lower', self.theta_lower, 'theta_init', self.theta_init)
        check_ordered('theta_init', self.theta_init, 'theta_upper', self.theta_upper)
        require(self.theta_lower[0] > 0.0,
                f'theta_lower[0]={self.theta_lower[0]} must be positive: 1/b > 0 is known')


class InnerOutput(NamedTuple):
    """One step of :meth:`AdaptiveInnerLoop.update`."""

    v_c: np.ndarray          #: command speed v_c[k+1] [m/s]
    a_c: np.ndarray          #: realised command acceleration [m/s^2]
    e: np.ndarray            #: tracking error v - v_c [m/s]
    phi: np.ndarray          #: regressor, shape (..., 5)
    theta: np.ndarray        #: estimate used for this torque, shape (..., 5)
    torque_raw: np.ndarray   #: theta^T phi before saturation [N m]
    torque: np.ndarray       #: saturated command [N m]
    saturated: np.ndarray    #: -1 at T_min, +1 at T_max, 0 inside
    theta_next: np.ndarray   #: estimate after the projected update, shape (..., 5)
    at_bound: np.ndarray     #: bool (..., 5): component held by the projection
    gated: np.ndarray        #: bool: gradient term switched off (saturation or dead zone)
    in_dead_zone: np.ndarray  #: bool: |e| <= epsilon
    overridden: np.ndarray   #: bool: the last command was not what the vehicle got
    rate_limited: np.ndarray  #: bool: the torque rate limit held this command
    gear: Real               #: gear the scheduling used (1 without scheduling)
    holding: np.ndarray      #: bool: the standstill hold brakes the car


def command_speed_step(v_c: Real, a_ref: Real, ts: float,
                       v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Saturated integration of ``a_ref`` (section 7); returns ``(v_c_next, a_c)``."""
    v_next = clip(v_c + ts * a_ref, 0.0, v_max)
    return v_next, (v_next - v_c) / ts


def regressor(a_c: Real, e: Real, v: Real, grade_rad: Real,
              kv: float, g: float) -> Real:
    """``phi = [a_c - k_e e, 1, v, v^2, g sin(alpha)]``, stacked on the last axis."""
    if scalar(a_c, e, v, grade_rad):  # one vehicle: the same arithmetic, one array built
        return np.array([a_c - kv * e, 1.0, v, v * v, g * np.sin(grade_rad)])
    a_c, e, v, grade_rad = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                                 for x in (a_c, e, v, grade_rad)))
    return np.stack([a_c - kv * e, np.ones_like(v), v, v * v, g * np.sin(grade_rad)], axis=-1)


def saturate_torque(torque_raw: Real, lo: float, hi: float) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """Clip to ``[lo, hi]``; returns ``(torque, flag)`` with flag -1/0/+1."""
    flag = where(torque_raw < lo, -1.0, where(torque_raw > hi, 1.0, 0.0))
    return clip(torque_raw, lo, hi), flag


def adaptation_rate(phi: Real, e: Real, gamma: Real) -> Real:
    """Continuous-time law ``d theta_hat / dt = -Gamma phi e`` (section 4)."""
    return -(np.asarray(gamma) * phi * np.asarray(e)[..., None])


def projected_gradient_step(theta: Real, phi: Real, e: Real,
                            gamma: Real, ts: float, lower: Real,
                            upper: Real) -> tuple[np.ndarray, np.ndarray]:
    """Euler step of :func:`adaptation_rate` projected on the box (section 7).

    Returns ``(theta_next, at_bound)`` where ``at_bound`` marks components the box held.
    """
    unconstrained = theta - ts * np.asarray(gamma) * phi * np.asarray(e)[..., None]
    theta_next = np.clip(unconstrained, lower, upper)
    return theta_next, theta_next != unconstrained


def robust_step(theta: Real, phi: Real, e: Real, gamma: Real,
                ts: float, lower: Real, upper: Real, chi: Real,
                sigma: float, theta_leak: Real) -> tuple[np.ndarray, np.ndarray]:
    """Euler step of the robust law of section 6, projected on the box.

    ``theta_next = Proj[theta - Ts (chi Gamma phi e + sigma (theta - theta_0))]``; ``chi`` is 1
    where the gradient term applies and 0 where saturation gating or the dead zone stop it.
    Returns ``(theta_next, at_bound)``.
    """
    chi = np.asarray(chi, dtype=float)[..., None]
    gradient = np.asarray(gamma) * phi * np.asarray(e)[..., None]
    rate = chi * gradient + sigma * (theta - np.asarray(theta_leak))
    unconstrained = theta - ts * rate
    theta_next = np.clip(unconstrained, lower, upper)
    return theta_next, theta_next != unconstrained


def error_dynamics(e: Real, theta_tilde: Real, phi: Real, b: Real,
                   kv: float) -> Real:
    """``de/dt = -k_e e + b theta_tilde^T phi`` (section 4.1)."""
    return -kv * e + b * dot(theta_tilde, phi)


def lyapunov(e: Real, theta_tilde: Real, b: Real,
             gamma: Real) -> Real:
    """``V = e^2 / 2 + (b / 2) theta_tilde^T Gamma^-1 theta_tilde`` (section 4.1)."""
    return 0.5 * e * e + 0.5 * b * dot(theta_tilde, theta_tilde / np.asarray(gamma))


def lyapunov_derivative(e: Real, theta_tilde: Real, phi: Real, b: Real,
                        kv: float, gamma: Real) -> Real:
    """``dV/dt`` along the closed loop with the implemented :func:`adaptation_rate`."""
    theta_dot = adaptation_rate(phi, e, gamma)
    return e * error_dynamics(e, theta_tilde, phi, b, kv) + b * dot(
        theta_tilde, theta_dot / np.asarray(gamma))


def ideal_theta(b: float, a0: float, a1: float, a2: float) -> Real:
    """``theta* = [1/b, a0/b, a1/b, a2/b, 1/b]`` for a known plant (section 4)."""
    return np.array([1.0 / b, a0 / b, a1 / b, a2 / b, 1.0 / b])


class AdaptiveInnerLoop:
    """State (command speed and theta_hat) and one-sample update of the adaptive law.

    ``batch_shape`` is ``()`` for one vehicle or ``(n,)`` for n scenarios in parallel.
    """

    def __init__(self, cfg: AdaptiveConfig, v0: np.ndarray | float = 0.0,
                 batch_shape: tuple = ()) -> None:
        self._take(cfg)
        self.batch_shape = batch_shape
        self.reset(v0)

    def _take(self, cfg: AdaptiveConfig) -> None:
        """The config and its vectors as arrays (built here, not every sample)."""
        self.cfg = cfg
        self._gamma = np.array(cfg.gamma)
        self._lower = np.array(cfg.theta_lower)
        self._upper = np.array(cfg.theta_upper)
        self._leak = np.array(cfg.theta_leak)

    def reset(self, v0: np.ndarray | float) -> None:
        """Restart from ``theta_init`` with the command speed at the current speed ``v0``."""
        self.v_c: Real = np.broadcast_to(np.asarray(v0, dtype=float), self.batch_shape).copy()
        if self.batch_shape == ():
            self.v_c = float(self.v_c)
        self.theta_hat = np.broadcast_to(np.array(self.cfg.theta_init),
                                         self.batch_shape + (N_THETA,)).copy()
        self.torque_prev: Real | None = None  # last command (None before the first)
        self.saturated_prev: Real = np.zeros(self.batch_shape)  # its saturation flag
        self._hold_extra: Real = np.zeros(self.batch_shape)  # the hold's added braking [N m]
        self._shift: Real = np.ones(self.batch_shape)  # theta's scale at this sample's shift
        self.gear: Real | None = None          # gear of the schedule (None: not yet)
        self._scale = np.ones(self.batch_shape)      # b_1 / b_gear of the box and theta_leak

    def gear_scale(self, gear: Real) -> Real:
        """``b_1 / b_g``: how theta* of gear ``g`` relates to gear 1's (section 6.1)."""
        gains = np.asarray(self.cfg.gear_gains_nominal, float)
        index = np.clip(np.asarray(gear, int), 1, len(gains)) - 1
        return gains[0] / gains[index]

    def _schedule(self, gear: Real) -> None:
        """Carry theta_hat across a shift: the residual relative to the nominal is kept."""
        scale = self.gear_scale(gear)
        if self.gear is None:  # first sample: start from the engaged gear's nominal
            self.theta_hat = self.theta_hat * scale[..., None]
            self._shift = np.ones(np.shape(scale))
        else:
            self._shift = scale / self._scale
            self.theta_hat = self.theta_hat * self._shift[..., None]
        self._scale = scale
        self.gear = np.asarray(gear)

    def set_config(self, cfg: AdaptiveConfig) -> None:
        """Take new gains and limits at run time, keeping the state (projected on the box)."""
        self._take(cfg)
        scale = self._scale[..., None]  # the box of the engaged gear (gear scheduling)
        self.theta_hat = np.clip(self.theta_hat, self._lower * scale, self._upper * scale)

    def update(self, a_ref: Real, v: Real, grade_rad: Real,
               gear: Real | None = None,
               torque_applied: Real | None = None,
               friction: Real | None = None,
               torque_accepted: Real | None = None) -> InnerOutput:
        """Advance one sample: torque for ``(a_ref, v, grade)``, then adapt theta_hat.

        ``gear`` is the engaged gear (used with ``gear_scheduling``); ``torque_applied`` what
        the vehicle applied over the last interval (the powertrain's status);
        ``torque_accepted`` the command the powertrain accepted for it (within its range,
        before its lag and dead time).  The accepted command (the applied torque without it)
        tells whether the last command was overridden (by the supervisor or the actuator's
        range), and an overridden command restarts from it; the applied torque would take a
        lagging actuator for an override and pull every command back to its lag;
        ``friction`` the road-condition input (used with ``road_gating``).  All may be
        omitted (the lesson's loop).
        """
        cfg = self.cfg
        ts = cfg.sample_time_s
        if cfg.gear_scheduling and gear is not None:
            self._schedule(gear)
        zeros = np.zeros(np.shape(v), dtype=bool) if np.ndim(v) else False
        overridden = zeros
        got = torque_applied if torque_accepted is None else torque_accepted
        if got is not None and self.torque_prev is not None:
            overridden = np.abs(np.asarray(got) - self.torque_prev) > cfg.override_tolerance_nm
        base: Real | None = self.torque_prev
        if cfg.bumpless_transfer and np.any(overridden):  # the controller was not in charge
            self.v_c = np.where(overridden, v, self.v_c)
            base = np.where(overridden, got, self.torque_prev)
        v_c, a_c = command_speed_step(self.v_c, a_ref, ts, cfg.command_speed_max_mps)
        if cfg.command_anti_windup:
            v_c, a_c = self._hold_command(v_c, a_c, v)
        e = v - v_c
        phi = regressor(a_c, e, v, grade_rad, cfg.kv_inner, cfg.gravity_mps2)
        theta = self.theta_hat
        torque_raw = dot(theta, phi)
        torque, saturated = saturate_torque(torque_raw, cfg.torque_min_nm, cfg.torque_max_nm)
        holding = zeros
        if cfg.standstill_hold_nm > 0:  # at rest by command: brake, whatever theta_hat says
            holding = (v_c <= 0.0) & (np.asarray(a_ref) <= 0.0)
            # a hold that does not hold (a laden truck creeping down a descent at 0.27 m/s
            # against 400 N m, into the lead) brakes harder by the hold every second it rolls
            rolling = holding & (np.asarray(v) > HOLD_ROLLING_MPS)
            self._hold_extra = where(holding, self._hold_extra + where(
                rolling, cfg.standstill_hold_nm * ts, 0.0), 0.0)
            torque = where(holding, minimum(torque, -cfg.standstill_hold_nm - self._hold_extra),
                           torque)
        rate_limited = zeros
        if cfg.torque_rate_max_nmps > 0 and base is not None:
            step = cfg.torque_rate_max_nmps * ts
            if cfg.gear_scheduling:  # from the last torque in this gear's terms: a shift that
                # needs 1.5 times the torque for the same acceleration is no torque step
                base = base * self._shift
            limited = clip(torque, base - step, base + step)
            rate_limited = limited != torque
            torque = limited
        in_dead_zone = abs(e) <= cfg.dead_zone_mps if cfg.dead_zone_mps > 0 else zeros
        gated = in_dead_zone | holding | ((saturated != 0.0) | rate_limited | overridden
                                           if cfg.saturation_gating else False)
        if cfg.road_gating and friction is not None:
            gated = gated | self._beyond_road(torque, theta, friction, grade_rad)
        if self.robust:
            scale = self._scale[..., None]
            theta_next, at_bound = robust_step(theta, phi, e, self._gamma, ts,
                                               self._lower * scale, self._upper * scale,
                                               np.logical_not(gated), cfg.sigma_leakage,
                                               self._leak * scale)
        else:  # the lesson's ideal law, evaluated exactly as its listing does
            theta_next, at_bound = projected_gradient_step(theta, phi, e, self._gamma, ts,
                                                           self._lower, self._upper)
        self.v_c = v_c
        self.theta_hat = theta_next
        self.torque_prev = torque
        self.saturated_prev = saturated
        used_gear = (self.gear if self.gear is not None
                     else np.ones(np.shape(v), dtype=int) if np.ndim(v) else 1)
        return InnerOutput(v_c, a_c, e, phi, theta, torque_raw, torque, saturated, theta_next,
                           at_bound, np.asarray(gated), np.asarray(in_dead_zone),
                           np.asarray(overridden), np.asarray(rate_limited), used_gear,
                           np.asarray(holding))

    def _hold_command(self, v_c: Real, a_c: Real, v: Real) -> tuple[Real, Real]:
        """Conditional integration of the command speed: where the last torque was saturated
        high (low), ``v_c`` does not rise (fall) further while it is ahead of (behind) ``v``.
        The feedforward ``a_c`` stays what was asked (zeroing it would unsaturate the torque
        and chatter between the two); adaptation is gated while saturated anyway
        (``saturation_gating``), so the Lyapunov argument is not leaned on there."""
        sat = self.saturated_prev
        hold = logical_or(logical_and(sat > 0.0, logical_and(v_c > self.v_c, v_c > v)),
                          logical_and(sat < 0.0, logical_and(v_c < self.v_c, v_c < v)))
        return where(hold, self.v_c, v_c), a_c

    def _beyond_road(self, torque: Real, theta: Real, friction: Real, grade_rad: Real) -> Real:
        """The command asks for a tyre force the road cannot carry (as reported; a report that
        is no road gates nothing): ``T / theta_0`` is the law's own estimate of ``b T``."""
        limits = tyre_limits(friction, grade_rad, self.cfg.gravity_mps2,
                             self.cfg.drive_axle_load_share)
        tyre = torque / theta[..., 0]
        beyond = logical_or(tyre < -limits.brake_mps2, tyre > limits.drive_mps2)
        return np.asarray(logical_and(plausible_friction(friction), beyond))

    @property
    def robust(self) -> bool:
        """True when any robust modification of sections 6 and 6.1 is switched on."""
        cfg = self.cfg
        return (cfg.saturation_gating or cfg.sigma_leakage > 0 or cfg.dead_zone_mps > 0
                or cfg.gear_scheduling or cfg.torque_rate_max_nmps > 0 or cfg.bumpless_transfer
                or cfg.standstill_hold_nm > 0 or cfg.road_gating or cfg.command_anti_windup)
