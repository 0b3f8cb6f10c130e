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
    gear_ratio: float = param(0.0, 'Overall ratio i_g for the mass estimate; 0 = unknown',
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

    def __post_init__(self) -> None:
        check_ranges(self)
        known = [self.driveline_efficiency > 0, self.gear_ratio > 0, self.wheel_radius_m > 0]
        require(all(known) or not any(known),
                'driveline_efficiency, gear_ratio and wheel_radius_m must be given together '
                f'(got {self.driveline_efficiency}, {self.gear_ratio}, {self.wheel_radius_m})')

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

    @property
    def mass_kg(self) -> np.ndarray:
        """Mass estimate (section 2.1), NaN when eta_g, i_g, R_w are not configured."""
        cfg = self.cfg
        b = self.physical[..., 0]
        if not cfg.mass_known:
            return np.full(np.shape(b), np.nan)
        return mass_from_gain(b, cfg.driveline_efficiency, cfg.gear_ratio, cfg.wheel_radius_m)
