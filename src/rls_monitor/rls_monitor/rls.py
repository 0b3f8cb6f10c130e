"""Normalized exponentially weighted recursive least squares (lesson section 5), pure numpy.

Regression ``y = dv/dt + g sin(alpha) = varphi^T vartheta`` with ``varphi = [T, -1, -v, -v^2]``
and ``vartheta = [b, a0, a1, a2]``.  The scaled form of the lesson is estimated,
``varphi_bar = [T/T_s, -1, -v/v_s, -(v/v_s)^2]`` and ``vartheta_bar = [T_s b, a0, v_s a1,
v_s^2 a2]`` with ``T_s = 1000 N m`` and ``v_s = 30 m/s`` by default, which keeps the covariance
well conditioned.  Every function broadcasts over leading (batch) axes.

References
----------
Lesson sections 2.1, 5 and 5.1; Vahidi, Stefanopoulou & Peng (2005).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from acc_common.config import check_ranges, param, require
from acc_common.linalg import dot, matvec, vecmat

N_BETA = 4
GEAR_MODES = ('single', 'banks', 'reset')


@dataclass(frozen=True)
class RlsConfig:
    """Forgetting, scaling, prior and physical constants; defaults are the lesson's."""

    forgetting_factor: float = param(0.997, 'Exponential forgetting factor lambda in (0, 1]',
                                     0.5, 1.0)
    torque_scale_nm: float = param(1000.0, 'Regressor scaling T_s of the torque column [N m]',
                                   1e-3, 1e6)
    speed_scale_mps: float = param(30.0, 'Regressor scaling v_s of the speed columns [m/s]',
                                   1e-3, 1e3)
    beta_init: tuple = param((0.80, 0.10, 0.10, 0.10),
                             'Initial scaled estimate [T_s b, a0, v_s a1, v_s^2 a2]', -1e6, 1e6,
                             size=N_BETA)
    covariance_init: float = param(100.0, 'Initial covariance P(0) = p0 I', 1e-6, 1e9)
    gravity_mps2: float = param(9.81, 'Gravitational acceleration g [m/s^2]', 9.0, 10.5)
    driveline_efficiency: float = param(0.0, 'eta_g for the mass estimate; 0 = unknown, no mass',
                                        0.0, 1.0)
    gear_ratios: tuple = param((0.0,), 'Overall ratio i_g of each gear (gear 1 first) for the '
                               'mass estimate; one value serves every gear; 0 = unknown',
                               0.0, 100.0)
    wheel_radius_m: float = param(0.0, 'Tyre radius R_w for the mass estimate; 0 = unknown [m]',
                                  0.0, 3.0)
    # Excitation (section 5.1, problem 6): off by default, so the lesson's drive is unchanged.
    excitation_gating: bool = param(False, 'Freeze the estimate (no update, no covariance '
                                    'inflation) while the windowed information matrix is not '
                                    'exciting')
    excitation_window_samples: int = param(200, 'Samples in the sliding information-matrix '
                                           'window', 4, 100000)
    excitation_min_rank: int = param(2, 'Freeze while the windowed information matrix has '
                                     'fewer than this many significant directions (problem 6: '
                                     'constant cruise is rank one)', 1, 4)
    excitation_rank_tol: float = param(1.0e-7, 'Eigenvalue, relative to the largest, below '
                                       'which a direction of the window counts as unexcited',
                                       1e-15, 0.5)
    covariance_trace_max: float = param(0.0, 'Bound on trace(P): a step that would exceed it '
                                        'is taken without forgetting (no wind-up in unexcited '
                                        'directions); 0 = unbounded (the lesson)', 0.0, 1e300)

    # Modes (section 6.1): off by default ('single' is the lesson's one estimator).
    gear_mode: str = param('single', "Gear changes: 'single' (one estimator, gears ignored), "
                           "'banks' (one estimator per gear, resumed on return) or 'reset' (one "
                           "estimator, covariance reset to P0 at a validated shift)")
    gear_validation_samples: int = param(20, 'A shift counts once the new gear has held this '
                                         'many samples; no update meanwhile (the data straddle '
                                         'two modes)', 1, 100000)
    standstill_speed_mps: float = param(0.0, 'No update for an interval that ends at or below '
                                        'this speed: at rest the brakes hold the car and the '
                                        'model does not apply [m/s]', 0.0, 10.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        require(len(self.gear_ratios) >= 1, 'gear_ratios needs at least one value')
        known = [self.driveline_efficiency > 0, all(r > 0 for r in self.gear_ratios),
                 self.wheel_radius_m > 0]
        require(all(known) or not any(known),
                'driveline_efficiency, gear_ratios and wheel_radius_m must be given together '
                f'(got {self.driveline_efficiency}, {list(self.gear_ratios)}, '
                f'{self.wheel_radius_m})')
        require(self.gear_mode in GEAR_MODES,
                f'gear_mode={self.gear_mode!r} is not one of {GEAR_MODES}')

    def gear_ratio(self, gear: int) -> float:
        """i_g of ``gear`` (the last value for gears beyond the list)."""
        return self.gear_ratios[min(max(int(gear), 1), len(self.gear_ratios)) - 1]

    @property
    def mass_known(self) -> bool:
        """True when eta_g, i_g and R_w are all given (section 2.1)."""
        return self.driveline_efficiency > 0


class RlsStep(NamedTuple):
    """One update of :func:`rls_update`."""

    beta: np.ndarray       #: scaled estimate after the update, shape (..., 4)
    covariance: np.ndarray  #: P after the update, shape (..., 4, 4)
    residual: np.ndarray   #: a-priori one-step prediction error y - phi^T beta_prev [m/s^2]
    gain: np.ndarray       #: K, shape (..., 4)


def scaled_regressor(torque: np.ndarray, v: np.ndarray, torque_scale: float,
                     speed_scale: float) -> np.ndarray:
    """``[T/T_s, -1, -v/v_s, -(v/v_s)^2]`` stacked on the last axis (problem 5)."""
    torque, v = np.broadcast_arrays(np.asarray(torque, float), np.asarray(v, float))
    vn = v / speed_scale
    return np.stack([torque / torque_scale, -np.ones_like(v), -vn, -vn ** 2], axis=-1)


def measured_output(accel: np.ndarray, grade_rad: np.ndarray, g: float) -> np.ndarray:
    """``y = dv/dt + g sin(alpha)`` [m/s^2] (section 5)."""
    return accel + g * np.sin(grade_rad)


def rls_update(beta: np.ndarray, covariance: np.ndarray, phi: np.ndarray, y: np.ndarray,
               lam: float) -> RlsStep:
    """One exponentially weighted RLS step (section 5).

    ``K = P phi / (lambda + phi^T P phi)``, ``beta += K (y - phi^T beta)``,
    ``P = (P - K phi^T P) / lambda``; evaluated in the lesson listing's order.
    """
    y = np.asarray(y, dtype=float)
    denominator = lam + dot(vecmat(phi, covariance), phi)
    gain = matvec(covariance, phi) / np.asarray(denominator)[..., None]
    residual = y - dot(phi, beta)
    beta_next = beta + gain * residual[..., None]
    outer = gain[..., :, None] * phi[..., None, :]
    covariance_next = (covariance - outer @ covariance) / lam
    return RlsStep(beta_next, covariance_next, residual, gain)


def unscale(beta: np.ndarray, torque_scale: float, speed_scale: float) -> np.ndarray:
    """``[b, a0, a1, a2]`` from the scaled estimate (problem 5)."""
    beta = np.asarray(beta, dtype=float)
    return np.stack([beta[..., 0] / torque_scale, beta[..., 1], beta[..., 2] / speed_scale,
                     beta[..., 3] / (speed_scale * speed_scale)], axis=-1)


def mass_from_gain(b: np.ndarray, efficiency: float, gear_ratio: float,
                   wheel_radius_m: float) -> np.ndarray:
    """``m = eta_g i_g / (R_w b)`` [kg] (section 2.1, problem 4)."""
    return efficiency * gear_ratio / (wheel_radius_m * np.asarray(b, dtype=float))


def covariance_health(covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(trace P, condition number of P)``; inf if P is singular or not finite."""
    trace = np.trace(covariance, axis1=-2, axis2=-1)
    if not np.all(np.isfinite(covariance)):
        return trace, np.full(np.shape(trace), np.inf)
    eig = np.linalg.eigvalsh(0.5 * (covariance + np.swapaxes(covariance, -1, -2)))
    smallest, largest = eig[..., 0], eig[..., -1]
    with np.errstate(divide='ignore', invalid='ignore'):
        cond = np.where(smallest > 0, largest / smallest, np.inf)
    return trace, cond


class ExcitationWindow:
    """Information matrix ``S = sum phi phi^T`` over the last ``size`` scaled regressors.

    Kept recursively (add the newest outer product, subtract the one leaving the window), with a
    full recomputation every ``size`` samples so rounding cannot accumulate.  Rank and condition
    number say how many parameter directions the recent data constrain (problem 6: constant
    cruise on a flat road is rank one).
    """

    def __init__(self, size: int, n: int = N_BETA) -> None:
        self.size = size
        self._buffer = np.zeros((size, n))
        self._count = 0
        self.information = np.zeros((n, n))

    def add(self, phi: np.ndarray) -> None:
        slot = self._count % self.size
        old = self._buffer[slot]
        self._buffer[slot] = phi
        self._count += 1
        if self._count % self.size == 0:
            self.information = self._buffer.T @ self._buffer
        else:
            self.information = self.information + np.outer(phi, phi) - np.outer(old, old)

    @property
    def full(self) -> bool:
        return self._count >= self.size

    def health(self, rel_tol: float = 1e-9) -> tuple[int, float]:
        """``(rank, condition number)`` of the windowed information matrix."""
        eig = np.linalg.eigvalsh(0.5 * (self.information + self.information.T))
        largest = eig[-1]
        if largest <= 0 or not np.isfinite(largest):
            return 0, np.inf
        rank = int(np.count_nonzero(eig > rel_tol * largest))
        return rank, (largest / eig[0]) if eig[0] > 0 else np.inf


class RlsEstimator:
    """State (scaled estimate and covariance) of one normalized RLS estimator."""

    def __init__(self, cfg: RlsConfig, batch_shape: tuple = ()) -> None:
        self.cfg = cfg
        self.batch_shape = batch_shape
        self.reset()

    def reset(self) -> None:
        """Back to the prior ``beta_init`` and ``P = p0 I``."""
        self.beta = np.broadcast_to(np.array(self.cfg.beta_init),
                                    self.batch_shape + (N_BETA,)).copy()
        self.covariance = np.broadcast_to(self.cfg.covariance_init * np.eye(N_BETA),
                                          self.batch_shape + (N_BETA, N_BETA)).copy()
        self.residual = np.zeros(self.batch_shape)
        self.rejected = np.zeros(self.batch_shape, dtype=int)
        self.frozen = False
        self.excitation = (ExcitationWindow(self.cfg.excitation_window_samples)
                           if self.batch_shape == () else None)

    def update(self, torque: np.ndarray, v: np.ndarray, accel: np.ndarray,
               grade_rad: np.ndarray) -> RlsStep:
        """Fold in one sample: torque applied, speed, measured acceleration and grade.

        An update whose estimate or covariance is not finite is refused (the state keeps its
        last finite value) and counted in ``rejected``.
        """
        cfg = self.cfg
        phi = scaled_regressor(torque, v, cfg.torque_scale_nm, cfg.speed_scale_mps)
        y = measured_output(accel, grade_rad, cfg.gravity_mps2)
        if self.excitation is not None:
            self.excitation.add(phi)
            if cfg.excitation_gating:
                rank, _ = self.excitation.health(cfg.excitation_rank_tol)
                self.frozen = bool(self.excitation.full and rank < cfg.excitation_min_rank)
                if self.frozen:  # not exciting: keep estimate and covariance (no wind-up)
                    self.residual = y - dot(phi, self.beta)
                    return RlsStep(self.beta, self.covariance, self.residual,
                                   np.zeros_like(self.beta))
        step = rls_update(self.beta, self.covariance, phi, y, cfg.forgetting_factor)
        if cfg.covariance_trace_max > 0 and cfg.forgetting_factor < 1.0:
            trace = np.trace(step.covariance, axis1=-2, axis2=-1)
            over = trace > cfg.covariance_trace_max
            if np.any(over):  # this step without forgetting: P * lambda undoes the 1/lambda
                bounded = step.covariance * cfg.forgetting_factor
                step = step._replace(covariance=np.where(over[..., None, None], bounded,
                                                         step.covariance))
        finite = np.isfinite(step.beta).all(axis=-1) & np.isfinite(step.covariance).all(
            axis=(-2, -1))
        if np.all(finite):
            self.beta, self.covariance, self.residual = step.beta, step.covariance, step.residual
        else:  # numerical breakdown (e.g. covariance wind-up): keep the last finite state
            self.rejected = self.rejected + np.logical_not(finite)
            keep = finite[..., None]
            self.beta = np.where(keep, step.beta, self.beta)
            self.covariance = np.where(keep[..., None], step.covariance, self.covariance)
            self.residual = np.where(finite, step.residual, np.nan)
        return step

    @property
    def physical(self) -> np.ndarray:
        """Current ``[b, a0, a1, a2]``."""
        return unscale(self.beta, self.cfg.torque_scale_nm, self.cfg.speed_scale_mps)

    def mass_kg(self, gear: int = 1) -> np.ndarray:
        """Mass estimate (section 2.1) in ``gear``, NaN when eta_g, i_g, R_w are not given."""
        cfg = self.cfg
        b = self.physical[..., 0]
        if not cfg.mass_known:
            return np.full(np.shape(b), np.nan)
        return mass_from_gain(b, cfg.driveline_efficiency, cfg.gear_ratio(gear),
                              cfg.wheel_radius_m)


class GearRls:
    """The estimator of section 6.1 for piecewise-constant powertrain modes (one vehicle).

    ``gear_mode`` 'single' is one :class:`RlsEstimator` that ignores the gear (the lesson);
    'banks' keeps one estimator per gear and switches at a validated shift, so that returning
    to a gear resumes its estimate; 'reset' keeps one estimator and resets its covariance at a
    validated shift.  A shift is validated once the new gear has held ``gear_validation_samples``
    samples; until then no update is made.  Intervals ending at rest (``standstill_speed_mps``)
    are not used either.
    """

    def __init__(self, cfg: RlsConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.banks: dict[int, RlsEstimator] = {}
        self.gear = 1            # gear of the active estimator
        self._started = False    # the first interval's gear is adopted, not a shift
        self._candidate: int | None = None
        self._held = 0
        self.switches = 0        # validated shifts acted on
        self.skipped = 0         # updates not made (shift being validated, or at rest)
        self.validating = False
        self.active = self._bank(1)

    def _bank(self, gear: int) -> RlsEstimator:
        if gear not in self.banks:
            self.banks[gear] = RlsEstimator(self.cfg)
        return self.banks[gear]

    def set_config(self, cfg: RlsConfig) -> None:
        self.cfg = cfg
        for bank in self.banks.values():
            bank.cfg = cfg

    def update(self, torque: float, v: float, accel: float, grade_rad: float,
               gear: int = 1) -> RlsStep | None:
        """Fold in an interval driven in ``gear``; None when no update was made."""
        cfg = self.cfg
        if cfg.gear_mode != 'single' and not self._started:
            self.banks = {gear: self.active}
            self.gear = self._candidate = gear
        self._started = True
        if cfg.gear_mode != 'single':
            if gear != self._candidate:
                self._candidate, self._held = gear, 0
            self._held += 1
            if gear != self.gear:
                self.validating = self._held < cfg.gear_validation_samples
                if self.validating:
                    self.skipped += 1
                    return None
                self._switch(gear)
            self.validating = False
        if v <= cfg.standstill_speed_mps:
            self.skipped += 1
            return None
        return self.active.update(torque, v, accel, grade_rad)

    def _switch(self, gear: int) -> None:
        self.switches += 1
        if self.cfg.gear_mode == 'banks':
            first = gear not in self.banks
            old = self.active
            self.active = self._bank(gear)
            if first:  # start from the old bank's road load; b rescaled by i_g when known
                self.active.beta = old.beta.copy()
                if self.cfg.mass_known:
                    self.active.beta[..., 0] *= (self.cfg.gear_ratio(gear)
                                                 / self.cfg.gear_ratio(self.gear))
        else:  # 'reset': same estimate, fresh covariance for the new mode
            self.active.covariance = self.cfg.covariance_init * np.eye(N_BETA)
        self.gear = gear

    # the active estimator's view, as RlsEstimator has it
    @property
    def physical(self) -> np.ndarray:
        return self.active.physical

    @property
    def covariance(self) -> np.ndarray:
        return self.active.covariance

    @property
    def residual(self) -> np.ndarray:
        return self.active.residual

    @property
    def frozen(self) -> bool:
        return self.active.frozen

    @property
    def excitation(self) -> ExcitationWindow | None:
        return self.active.excitation

    @property
    def rejected(self) -> int:
        return int(sum(int(b.rejected) for b in self.banks.values()))

    def mass_kg(self) -> float:
        return float(self.active.mass_kg(self.gear))

    def bank_estimates(self) -> dict[int, dict[str, float]]:
        """Per gear: ``b_hat`` and the mass estimate of its bank."""
        return {g: {'b_hat': float(bank.physical[0]), 'mass_hat_kg': float(bank.mass_kg(g))}
                for g, bank in sorted(self.banks.items())}
