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

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from acc_common.types import Real

from acc_common.config import check_ranges, param, require
from acc_common import elementwise as ew
from acc_common.elementwise import all_of, scalar
from acc_common.road import plausible_friction, tyre_limits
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
    road_share_max: float = param(0.0, 'No update for an interval whose measured tyre force, '
                                  'abs(a + g sin(alpha)), reached this share of what the '
                                  'road-condition input says the road carries (mu g cos(alpha)): '
                                  'the tyres were at the limit and b T did not reach the road; '
                                  '0 = off [-]', 0.0, 1.0)

    # Change detection (section 6.1's third strategy, section 14's residual before and after):
    # off by default, so the lesson's drive is unchanged.  A CUSUM on the normalized one-step
    # residual (:class:`ChangeDetector`), validated before it acts.
    change_detection: bool = param(False, 'Detect a change of the powertrain or road load by a '
                                   'CUSUM test on the normalized one-step residual and answer a '
                                   'validated one with a covariance reset')
    change_sigma_ratio: float = param(3.0, 'Residual standard deviation after a change over '
                                      'the in-control one that the CUSUM is tuned to (its '
                                      'log-likelihood ratio) [-]', 1.01, 1000.0)
    change_threshold: float = param(25.0, 'CUSUM threshold h on the summed log-likelihood '
                                    'ratio: higher means fewer false alarms and later '
                                    'detection [-]', 0.1, 1e6)
    change_persistence_samples: int = param(3, 'A change counts once the statistic has stayed '
                                            'above the threshold, with torque applied, this '
                                            'many updates in a row', 1, 100000)
    change_min_torque_nm: float = param(100.0, 'Excitation a change needs before it counts: '
                                        '|torque| at least this over the persistence samples '
                                        '(a gain change cannot show without torque) [N m]',
                                        0.0, 1e6)
    change_noise_floor_mps2: float = param(0.01, 'Least in-control residual standard deviation '
                                           'the test assumes (noise-free drives still have '
                                           'model and discretisation error) [m/s^2]',
                                           1e-9, 10.0)
    change_noise_window_samples: int = param(500, 'Samples over which the in-control residual '
                                             'variance is averaged (exponentially)', 2, 10**7)
    change_holdoff_samples: int = param(300, 'Updates after the start and after a detection in '
                                        'which no change is declared (the estimate converges; '
                                        'the residual variance is learnt meanwhile)',
                                        0, 10**7)
    change_replay_samples: int = param(200, 'Samples kept to re-estimate from the change\'s '
                                       'onset (the last time the statistic was zero) with the '
                                       'reset covariance; 0 = reset in place, no replay',
                                       0, 100000)
    change_reset_covariance: tuple = param((100.0, 10.0, 10.0, 10.0), 'Added to the scaled '
                                           'covariance diagonal at a validated change '
                                           '[T_s b, a0, v_s a1, v_s^2 a2]: the directions '
                                           'the change is believed to move', 0.0, 1e9,
                                           size=N_BETA)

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


def scaled_regressor(torque: Real, v: Real, torque_scale: float,
                     speed_scale: float) -> Real:
    """``[T/T_s, -1, -v/v_s, -(v/v_s)^2]`` stacked on the last axis (problem 5)."""
    if scalar(torque, v):  # one vehicle: the same arithmetic, one array built
        vn = v / speed_scale
        return np.array([torque / torque_scale, -1.0, -vn, -np.float_power(vn, 2)])
    torque, v = np.broadcast_arrays(np.asarray(torque, float), np.asarray(v, float))
    vn = v / speed_scale
    # float_power is libm pow for a number and an array alike: the listing squares a number
    # with ** (pow), and numpy squares an array as x * x, which differs in the last bit
    return np.stack([torque / torque_scale, -np.ones_like(v), -vn, -np.float_power(vn, 2)],
                    axis=-1)


def measured_output(accel: Real, grade_rad: Real, g: float) -> Real:
    """``y = dv/dt + g sin(alpha)`` [m/s^2] (section 5)."""
    return accel + g * np.sin(grade_rad)


def rls_update(beta: np.ndarray, covariance: np.ndarray, phi: np.ndarray, y: Real,
               lam: Real) -> RlsStep:
    """One exponentially weighted RLS step (section 5).

    ``K = P phi / (lambda + phi^T P phi)``, ``beta += K (y - phi^T beta)``,
    ``P = (P - K phi^T P) / lambda``; evaluated in the lesson listing's order.
    """
    y = np.asarray(y, dtype=float)
    lam_ = np.asarray(lam, dtype=float)  # a number, or one per element of the batch
    with np.errstate(over='ignore', invalid='ignore'):  # a broken step is refused by the caller
        denominator = lam_ + dot(vecmat(phi, covariance), phi)
        gain = matvec(covariance, phi) / np.asarray(denominator)[..., None]
        residual = y - dot(phi, beta)
        beta_next = beta + gain * residual[..., None]
        outer = gain[..., :, None] * phi[..., None, :]
        covariance_next = (covariance - outer @ covariance) / lam_[..., None, None]
    return RlsStep(beta_next, covariance_next, residual, gain)


def unscale(beta: Real, torque_scale: float, speed_scale: float) -> Real:
    """``[b, a0, a1, a2]`` from the scaled estimate (problem 5)."""
    # one division per element (by 1 for a0, which is exact): the same bits as dividing the
    # components one by one, for a vector and a batch alike
    return np.asarray(beta, dtype=float) / np.array(
        [torque_scale, 1.0, speed_scale, speed_scale * speed_scale])


def mass_from_gain(b: Real, efficiency: float, gear_ratio: float,
                   wheel_radius_m: float) -> Real:
    """``m = eta_g i_g / (R_w b)`` [kg] (section 2.1, problem 4)."""
    return efficiency * gear_ratio / (wheel_radius_m * np.asarray(b, dtype=float))


def covariance_health(covariance: Real) -> tuple[np.ndarray, np.ndarray]:
    """``(trace P, condition number of P)``; inf if P is singular or not finite."""
    trace = np.trace(covariance, axis1=-2, axis2=-1)
    if not np.all(np.isfinite(covariance)):
        return trace, np.full(np.shape(trace), np.inf)
    eig = np.linalg.eigvalsh(0.5 * (covariance + np.swapaxes(covariance, -1, -2)))
    smallest, largest = eig[..., 0], eig[..., -1]
    with np.errstate(divide='ignore', invalid='ignore'):
        cond = np.where(smallest > 0, largest / smallest, np.inf)
    return trace, cond


def _flat(x: Real, shape: tuple) -> Real:
    """``x`` broadcast to ``shape``, flattened (a view when it has the shape already)."""
    return (x if x.shape == shape else np.broadcast_to(x, shape)).reshape(-1)


#: Index pairs (i, j) of an n x n outer product, row-major.
_OUTER = {n: (np.repeat(np.arange(n), n), np.tile(np.arange(n), n)) for n in range(1, 9)}


class ExcitationWindow:
    """Information matrix ``S = sum phi phi^T`` over the last ``size`` scaled regressors.

    Kept recursively (add the newest outer product, subtract the one leaving the window), with a
    full recomputation every ``size`` samples so rounding cannot accumulate.  Rank and condition
    number say how many parameter directions the recent data constrain (problem 6: constant
    cruise on a flat road is rank one).  One window per element of ``batch_shape``; each counts
    its own samples (:meth:`add` may add to some of them only).
    """

    def __init__(self, size: int, n: int = N_BETA, batch_shape: tuple = ()) -> None:
        self.size = size
        self.batch_shape = batch_shape
        # slot-major: the windows of a batch fill the same slot together, side by side
        self._buffer: np.ndarray = np.zeros((size,) + batch_shape + (n,))
        self._count = np.zeros(batch_shape, dtype=int)
        self.information = np.zeros(batch_shape + (n, n))

    def add(self, phi: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Add ``phi`` to the windows of ``rows`` (indices into the flattened batch; ``phi`` of
        shape ``(len(rows), n)``), or of every element (``phi`` of the batch shape)."""
        n = self._buffer.shape[-1]
        # flat views and row indices: numpy's fastest gathers and scatters
        samples = self._buffer.reshape(-1, n)
        count = self._count.reshape(-1)
        information = self.information.reshape(-1, n * n)
        phi = np.asarray(phi, dtype=float).reshape(-1, n)
        if rows is None:
            rows = np.arange(len(count))
        seen = count[rows]
        slot = (seen % self.size) * len(count) + rows
        old = samples.take(slot, axis=0)
        samples[slot] = phi
        count[rows] = seen + 1
        # outer products as rows of n*n (the same products as phi phi^T, faster than 3-d
        # broadcasting with inner loops of n)
        first, second = _OUTER[n]
        updated = (information.take(rows, axis=0) + phi[:, first] * phi[:, second]
                   - old[:, first] * old[:, second])
        renew = (seen + 1) % self.size == 0
        if renew.any():
            full = np.moveaxis(self._buffer.reshape(self.size, -1, n)[:, rows[renew]], 0, 1)
            updated[renew] = (np.swapaxes(full, -1, -2) @ full).reshape(-1, n * n)
        information[rows] = updated

    def add_one(self, phi: np.ndarray, row: int) -> None:
        """:meth:`add` of one vector ``phi`` (shape ``(n,)``) to the window of flat ``row``:
        the same arithmetic without the batch's gathering (one vehicle's path)."""
        n = self._buffer.shape[-1]
        samples = self._buffer.reshape(self.size, -1, n)
        count = self._count.reshape(-1)
        information = self.information.reshape(-1, n * n)
        seen = int(count[row])
        slot = seen % self.size
        old = samples[slot, row].copy()
        samples[slot, row] = phi
        count[row] = seen + 1
        first, second = _OUTER[n]
        if (seen + 1) % self.size == 0:  # renewed as :meth:`add` does, one member's stack
            full = samples[:, row][None]
            information[row] = (np.swapaxes(full, -1, -2) @ full).reshape(n * n)
        else:
            information[row] = (information[row] + phi[first] * phi[second]
                                - old[first] * old[second])

    @property
    def full(self):
        full = self._count >= self.size
        return bool(full) if self.batch_shape == () else full

    def rank_below(self, min_rank: int, rel_tol: float, rows: Real) -> Real:
        """Whether the windows of ``rows`` have fewer than ``min_rank`` significant directions
        (eigenvalues above ``rel_tol`` times the largest): the decision of :meth:`health`'s
        rank, with the eigenvalues computed only where a cheap bound does not settle it.

        The bound, for ``min_rank`` 2: by Cauchy interlacing the smaller eigenvalue of a 2x2
        principal submatrix is at most the second eigenvalue of S, and the largest eigenvalue
        is at most the trace; so a submatrix whose smaller eigenvalue exceeds twice
        ``rel_tol * trace`` proves rank >= 2 (the factor 2 covers rounding, which is ~1e-16 of
        the trace against a tolerance of ~1e-7).  Torque against the constant column, and speed
        against it, are the two submatrices tried: any varied drive excites one of them.
        """
        info = self.information.reshape((-1,) + self.information.shape[-2:])[rows]
        below = np.zeros(len(rows), dtype=bool)
        undecided = np.ones(len(rows), dtype=bool)
        if min_rank == 2:
            trace = np.trace(info, axis1=-2, axis2=-1)
            proven = np.zeros(len(rows), dtype=bool)
            for i, j in ((0, 1), (1, 2)):
                a, b, c = info[:, i, i], info[:, j, j], info[:, i, j]
                half = 0.5 * (a - b)
                smaller = 0.5 * (a + b) - np.sqrt(half * half + c * c)
                proven |= smaller > 2.0 * rel_tol * trace
            undecided = ~proven & np.isfinite(trace)
            below = ~proven & ~np.isfinite(trace)
        if undecided.any():
            rank, _ = self.health(rel_tol, rows[undecided])
            below[undecided] = rank < min_rank
        return below

    def health(self, rel_tol: float = 1e-9, rows: Real | None = None):
        """``(rank, condition number)`` of the windowed information matrix: ints and floats for
        one window, arrays for a batch (or for ``rows`` of it)."""
        info = self.information
        if rows is not None:
            info = info.reshape((-1,) + info.shape[-2:])[rows]
        eig = np.linalg.eigvalsh(0.5 * (info + np.swapaxes(info, -1, -2)))
        largest, smallest = eig[..., -1], eig[..., 0]
        usable = (largest > 0) & np.isfinite(largest)
        rank = np.where(usable, np.count_nonzero(eig > rel_tol * largest[..., None], axis=-1),
                        0)
        with np.errstate(divide='ignore', invalid='ignore'):
            cond = np.where(usable & (smallest > 0), largest / smallest, np.inf)
        if rows is None and self.batch_shape == ():
            return int(rank), float(cond)
        return rank, cond


class ChangeDetector:
    """A CUSUM test for an increase of the RLS residual's variance, one per estimator of a batch.

    The a-priori residual ``e_k = y_k - phi_k^T beta_k-1`` of an estimator whose model holds
    has the variance ``sigma0^2 (1 + phi_k^T P_k-1 phi_k)`` (the prediction's own uncertainty
    in the second term); a change of b or of the road load makes it larger.  With the
    normalized residual ``z_k^2 = e_k^2 / (sigma0^2 (1 + phi^T P phi))`` and ``r`` the ratio of
    standard deviations the test is tuned to, the log-likelihood ratio of a sample is
    ``s_k = z_k^2 (1 - 1/r^2) / 2 - ln r`` and Page's statistic ``g_k = max(0, g_k-1 + s_k)``
    (Page 1954; Basseville & Nikiforov 1993, *Detection of Abrupt Changes*, sections 2.2 and
    2.6 for the change in variance).  It is sign-free: a gain change shows as +db T with the
    sign of the torque, a road-load change with the opposite sign.

    ``sigma0^2`` is learnt from the residuals (their mean, then an exponential average over
    ``change_noise_window_samples``, only while the statistic is below half the threshold, and
    never below ``change_noise_floor_mps2``).  A change is *validated* when ``g`` has stayed
    above ``change_threshold`` for ``change_persistence_samples`` updates with torque applied
    (``change_min_torque_nm``: without it a gain change cannot show, and a reset would only
    wind the covariance up) and not in the hold-off after the start or the last detection.

    The last time ``g`` was zero is the test's estimate of the change's onset (Page's
    stopping-time estimate); the estimator's state there is kept, with the samples since, so
    the response can re-estimate from the onset (:meth:`RlsEstimator._respond`).
    """

    def __init__(self, cfg: RlsConfig, batch_shape: tuple, beta: np.ndarray,
                 covariance: np.ndarray) -> None:
        self.cfg = cfg
        shape = batch_shape
        self.statistic = np.zeros(shape)
        self.noise_var = np.full(shape, cfg.change_noise_floor_mps2 ** 2)
        self.persist = np.zeros(shape, dtype=int)
        self.since = np.zeros(shape, dtype=int)        # updates since the start or a detection
        self.learnt = np.zeros(shape, dtype=int)       # residuals the variance has learnt
        self.detections = np.zeros(shape, dtype=int)
        self.onset_beta = beta.copy()                  # the state at the onset estimate
        self.onset_covariance = covariance.copy()
        self.onset_age = np.zeros(shape, dtype=int)    # updates since that state
        window = cfg.change_replay_samples
        # slot-major, as the excitation window: the rows of a batch fill a slot side by side
        self.phi = np.zeros((window,) + shape + (N_BETA,))
        self.y = np.zeros((window,) + shape)
        self.count = np.zeros(shape, dtype=int)

    STATE = ('statistic', 'noise_var', 'persist', 'since', 'learnt', 'detections',
             'onset_beta', 'onset_covariance', 'onset_age', 'count')

    def observe(self, rows: np.ndarray, phi: np.ndarray, y: np.ndarray, torque: np.ndarray,
                beta: np.ndarray, covariance: np.ndarray) -> np.ndarray:
        """Fold in the updates of flat ``rows`` (``beta`` and ``covariance`` after the
        update); returns which of them validated a change."""
        cfg = self.cfg
        flat = {name: getattr(self, name).reshape((-1,) + getattr(self, name).shape[
            len(self.statistic.shape):]) for name in self.STATE}
        # the residual of the model at the onset estimate, not of the estimate that is
        # already absorbing the change: a change then shows in full for as long as it lasts
        onset_beta, onset_cov = flat['onset_beta'][rows], flat['onset_covariance'][rows]
        residual = y - dot(phi, onset_beta)
        # P is positive definite: a rounding that says otherwise is taken as no spread
        spread = np.maximum(dot(vecmat(phi, onset_cov), phi), 0.0)
        ratio = cfg.change_sigma_ratio
        sigma2 = np.maximum(flat['noise_var'][rows], cfg.change_noise_floor_mps2 ** 2)
        squared = residual * residual
        z2 = squared / (sigma2 * (1.0 + spread))
        llr = 0.5 * z2 * (1.0 - 1.0 / (ratio * ratio)) - math.log(ratio)
        holding = flat['since'][rows] < cfg.change_holdoff_samples
        g = np.where(holding, 0.0, np.maximum(0.0, flat['statistic'][rows] + llr))
        learn = holding | (g < 0.5 * cfg.change_threshold)
        noise = flat['noise_var'][rows]
        # a growing window up to its length, then exponential: the first samples count in full
        # (from the floor, the first hold-off would learn too small a variance)
        learnt = flat['learnt'][rows]
        weight = 1.0 / np.minimum(learnt + 1, cfg.change_noise_window_samples)
        flat['noise_var'][rows] = np.where(learn, noise + (squared / (1.0 + spread) - noise)
                                           * weight, noise)
        flat['learnt'][rows] = learnt + learn
        excited = np.abs(torque) >= cfg.change_min_torque_nm
        persist = np.where((g > cfg.change_threshold) & excited & ~holding,
                           flat['persist'][rows] + 1, 0)
        flat['statistic'][rows] = g
        flat['persist'][rows] = persist
        flat['since'][rows] += 1
        window = cfg.change_replay_samples
        if window:
            seen = flat['count'][rows]
            slot = (seen % window) * flat['count'].size + rows
            self.phi.reshape(-1, N_BETA)[slot] = phi
            self.y.reshape(-1)[slot] = y
            flat['count'][rows] = seen + 1
        zero = g == 0.0  # no evidence of a change up to here: the onset is later
        flat['onset_beta'][rows] = np.where(zero[:, None], beta, onset_beta)
        flat['onset_covariance'][rows] = np.where(zero[:, None, None], covariance, onset_cov)
        flat['onset_age'][rows] = np.where(zero, 0, flat['onset_age'][rows] + 1)
        return persist >= cfg.change_persistence_samples

    def since_onset(self, row: int) -> list[tuple[np.ndarray, float]]:
        """The samples of flat ``row`` after its onset state, oldest first; empty when they
        are no longer all kept."""
        window = self.cfg.change_replay_samples
        age = int(self.onset_age.reshape(-1)[row])
        count = int(self.count.reshape(-1)[row])
        if window == 0 or age > window or age > count:
            return []
        size = self.count.size
        phi, y = self.phi.reshape(-1, N_BETA), self.y.reshape(-1)
        return [(phi[(k % window) * size + row], float(y[(k % window) * size + row]))
                for k in range(count - age, count)]

    def restart(self, row: int, beta: np.ndarray, covariance: np.ndarray) -> None:
        """After the response in flat ``row``: a new hold-off from the new state."""
        for name in ('statistic', 'persist', 'since', 'onset_age'):
            getattr(self, name).reshape(-1)[row] = 0
        self.detections.reshape(-1)[row] += 1
        self.onset_beta.reshape(-1, N_BETA)[row] = beta
        self.onset_covariance.reshape(-1, N_BETA, N_BETA)[row] = covariance

    def keep(self, old: 'ChangeDetector', kept: tuple) -> None:
        """Take ``old``'s state into the elements ``kept`` of this (larger) batch."""
        for name in self.STATE:
            getattr(self, name)[kept] = getattr(old, name)
        self.phi[(slice(None),) + kept] = old.phi
        self.y[(slice(None),) + kept] = old.y


class RlsEstimator:
    """State (scaled estimate and covariance) of normalized RLS estimators, one per element of
    ``batch_shape`` (``()``: one)."""

    def __init__(self, cfg: RlsConfig, batch_shape: tuple = ()) -> None:
        self.cfg = cfg
        self.batch_shape = tuple(batch_shape)
        self.reset()

    def reset(self) -> None:
        """Back to the prior ``beta_init`` and ``P = p0 I``."""
        shape = self.batch_shape
        self.beta = np.broadcast_to(np.array(self.cfg.beta_init), shape + (N_BETA,)).copy()
        self.covariance = np.broadcast_to(self.cfg.covariance_init * np.eye(N_BETA),
                                          shape + (N_BETA, N_BETA)).copy()
        self.residual = np.zeros(shape)
        self.rejected = np.zeros(shape, dtype=int)
        self._frozen = np.zeros(shape, dtype=bool)
        # the window is kept for one estimator (its health is reported) and for a batch that
        # gates on it
        self.excitation = (ExcitationWindow(self.cfg.excitation_window_samples,
                                            batch_shape=shape)
                           if shape == () or self.cfg.excitation_gating else None)
        self.change = (ChangeDetector(self.cfg, shape, self.beta, self.covariance)
                       if self.cfg.change_detection else None)

    @property
    def frozen(self):
        """The last update was gated off (not exciting): a bool for one estimator."""
        return bool(self._frozen) if self.batch_shape == () else self._frozen

    def update(self, torque: Real, v: Real, accel: Real,
               grade_rad: Real, where: np.ndarray | None = None,
               rows: np.ndarray | None = None) -> RlsStep | None:
        """Fold in one sample: torque applied, speed, measured acceleration and grade.

        ``where`` (bool, of the batch shape) selects the estimators that take the sample; the
        others keep their state whole.  An update whose estimate or covariance is not finite is
        refused (the state keeps its last finite value) and counted in ``rejected``.  Returns
        the step of the updated estimators (of the batch shape, or of the selected ones in
        order; None when none was selected).
        """
        cfg = self.cfg
        shape = self.batch_shape
        size = int(np.prod(shape, dtype=int))
        given = rows is not None  # the inputs are those of the rows, in order
        if rows is None:
            rows = (np.arange(size) if where is None
                    else np.flatnonzero(np.broadcast_to(where, shape).reshape(-1)))
        if len(rows) == 0:
            return None
        picked: np.ndarray = rows

        def take(x):
            x = np.asarray(x, dtype=float)
            if given:
                return x if x.shape == picked.shape else np.broadcast_to(x, picked.shape)
            return _flat(x, shape)[picked]
        beta = self.beta.reshape(-1, N_BETA)
        covariance = self.covariance.reshape(-1, N_BETA, N_BETA)
        residual = self.residual.reshape(-1)
        beta_now, cov_now = beta[picked], covariance[picked]
        phi = scaled_regressor(take(torque), take(v), cfg.torque_scale_nm, cfg.speed_scale_mps)
        y = measured_output(take(accel), take(grade_rad), cfg.gravity_mps2)
        frozen = np.zeros(len(picked), dtype=np.bool_)
        if self.excitation is not None:
            self.excitation.add(phi, picked)
            if cfg.excitation_gating:  # not exciting: keep estimate and covariance (no wind-up)
                full = self.excitation._count.reshape(-1)[picked] >= self.excitation.size
                frozen = np.zeros(len(picked), dtype=np.bool_)
                if full.any():
                    frozen[full] = self.excitation.rank_below(
                        cfg.excitation_min_rank, cfg.excitation_rank_tol, picked[full])
        self._frozen.reshape(-1)[picked] = frozen
        lam = np.asarray(cfg.forgetting_factor, dtype=float)
        if lam.ndim:  # one per vehicle of a batch (the leading axes of the batch shape)
            lam = np.broadcast_to(lam.reshape(lam.shape + (1,) * (len(shape) - lam.ndim)),
                                  shape).reshape(-1)[picked]
        step = self._step(beta_now, cov_now, phi, y, lam)
        finite = np.isfinite(step.beta).all(axis=-1) & np.isfinite(step.covariance).all(
            axis=(-2, -1))
        take_step = finite & np.logical_not(frozen)
        beta[picked] = np.where(take_step[:, None], step.beta, beta_now)
        covariance[picked] = np.where(take_step[:, None, None], step.covariance, cov_now)
        residual[picked] = np.where(frozen, y - dot(phi, beta_now),
                                  np.where(finite, step.residual, np.nan))
        self.rejected.reshape(-1)[picked] += np.logical_not(finite) & np.logical_not(frozen)
        if self.change is not None:
            step = self._detect(picked, take_step, phi, y, step, take(torque), lam)
        if frozen.any():
            step = RlsStep(np.where(frozen[:, None], beta_now, step.beta),
                           np.where(frozen[:, None, None], cov_now, step.covariance),
                           residual[picked], np.where(frozen[:, None], 0.0, step.gain))
        if where is None and not given:
            step = RlsStep(*(x.reshape(shape + x.shape[1:]) for x in step))
        return step

    def _step(self, beta: np.ndarray, covariance: np.ndarray, phi: np.ndarray, y: Real,
              lam: Real) -> RlsStep:
        """:func:`rls_update`, and with ``covariance_trace_max`` the step that would exceed
        it taken without forgetting (no wind-up in unexcited directions)."""
        step = rls_update(beta, covariance, phi, y, lam)
        lam = np.asarray(lam, dtype=float)
        if self.cfg.covariance_trace_max > 0 and (lam < 1.0).any():
            trace = np.trace(step.covariance, axis1=-2, axis2=-1)
            over = trace > self.cfg.covariance_trace_max
            if np.any(over):  # this step without forgetting: P * lambda undoes the 1/lambda
                bounded = step.covariance * lam[..., None, None]
                step = step._replace(covariance=np.where(np.asarray(over)[..., None, None],
                                                         bounded, step.covariance))
        return step

    def _detect(self, picked: np.ndarray, took: np.ndarray, phi: np.ndarray, y: np.ndarray,
                step: RlsStep, torque: np.ndarray, lam: np.ndarray) -> RlsStep:
        """The change test on the updates just taken (``took`` of ``picked``), and the
        response to each validated change; returns ``step`` with the responded rows' state."""
        assert self.change is not None
        taken = np.flatnonzero(took)
        if taken.size == 0:
            return step
        rows = picked[taken]
        beta = self.beta.reshape(-1, N_BETA)
        covariance = self.covariance.reshape(-1, N_BETA, N_BETA)
        detected = self.change.observe(rows, phi[taken], y[taken], torque[taken], beta[rows],
                                       covariance[rows])
        if not detected.any():
            return step
        lam = np.broadcast_to(np.asarray(lam, dtype=float), picked.shape)
        new_beta, new_cov = step.beta.copy(), step.covariance.copy()
        for i in taken[detected]:
            self._respond(int(picked[i]), float(lam[i]))
            new_beta[i], new_cov[i] = beta[picked[i]], covariance[picked[i]]
        return step._replace(beta=new_beta, covariance=new_cov)

    def _respond(self, row: int, lam: float) -> None:
        """A validated change in flat ``row``: back to the state at the change's onset, the
        covariance raised by ``change_reset_covariance`` there, and the samples since folded
        in again (so the old mode's estimate has not already absorbed the change into the
        wrong parameters); in place when the samples since the onset are no longer kept."""
        cfg = self.cfg
        assert self.change is not None
        beta = self.beta.reshape(-1, N_BETA)
        covariance = self.covariance.reshape(-1, N_BETA, N_BETA)
        raise_by = np.diag(np.asarray(cfg.change_reset_covariance, dtype=float))
        samples = self.change.since_onset(row)
        if samples:
            b = self.change.onset_beta.reshape(-1, N_BETA)[row].copy()
            p = self.change.onset_covariance.reshape(-1, N_BETA, N_BETA)[row] + raise_by
            for phi, y in samples:
                step = self._step(b, p, phi, y, lam)
                if np.isfinite(step.beta).all() and np.isfinite(step.covariance).all():
                    b, p = step.beta, step.covariance
            beta[row], covariance[row] = b, p
        else:
            covariance[row] = covariance[row] + raise_by
        self.change.restart(row, beta[row], covariance[row])

    def update_one(self, row: int, torque: float, v: float, accel: float,
                   grade_rad: float) -> RlsStep:
        """:meth:`update` of the one estimator in flat row ``row``, with numbers: the same law
        (:func:`rls_update`) and the same refusals, without the batch's gathering and
        scattering (one vehicle's path: a node's, ~4x faster).  Without excitation gating or
        change detection and with one forgetting factor; otherwise it is :meth:`update`
        itself."""
        cfg = self.cfg
        if cfg.excitation_gating or cfg.change_detection or np.ndim(cfg.forgetting_factor):
            step = self.update(np.array([torque]), np.array([v]), np.array([accel]),
                               np.array([grade_rad]), rows=np.array([row]))
            assert step is not None
            return RlsStep(*(x[0] for x in step))
        beta = self.beta.reshape(-1, N_BETA)
        covariance = self.covariance.reshape(-1, N_BETA, N_BETA)
        phi = scaled_regressor(torque, v, cfg.torque_scale_nm, cfg.speed_scale_mps)
        y = measured_output(accel, grade_rad, cfg.gravity_mps2)
        if self.excitation is not None:  # kept for the health figures (no gating here)
            self.excitation.add_one(phi, row)
        step = self._step(beta[row], covariance[row], phi, y, float(cfg.forgetting_factor))
        self._frozen.reshape(-1)[row] = False
        if np.isfinite(step.beta).all() and np.isfinite(step.covariance).all():
            beta[row] = step.beta
            covariance[row] = step.covariance
            self.residual.reshape(-1)[row] = step.residual
        else:  # refused: the state keeps its last finite value
            self.residual.reshape(-1)[row] = math.nan
            self.rejected.reshape(-1)[row] += 1
        return step

    @property
    def physical(self) -> Real:
        """Current ``[b, a0, a1, a2]``."""
        return unscale(self.beta, self.cfg.torque_scale_nm, self.cfg.speed_scale_mps)

    def mass_kg(self, gear: int = 1) -> Real:
        """Mass estimate (section 2.1) in ``gear``, NaN when eta_g, i_g, R_w are not given."""
        cfg = self.cfg
        b = self.physical[..., 0]
        if not cfg.mass_known:
            return np.full(np.shape(b), np.nan)
        return mass_from_gain(b, cfg.driveline_efficiency, cfg.gear_ratio(gear),
                              cfg.wheel_radius_m)


class _Active(NamedTuple):
    """The engaged bank's estimate and covariance (a snapshot)."""

    beta: np.ndarray
    covariance: np.ndarray


class _WindowView:
    """The excitation window of one bank of one estimator, as :class:`ExcitationWindow`."""

    def __init__(self, window: ExcitationWindow, row: int) -> None:
        self._window, self._row = window, row

    @property
    def information(self) -> Real:
        return self._window.information.reshape(-1, N_BETA, N_BETA)[self._row]

    @property
    def full(self) -> bool:
        return bool(self._window._count.reshape(-1)[self._row] >= self._window.size)

    def health(self, rel_tol: float = 1e-9) -> tuple[int, float]:
        rank, cond = self._window.health(rel_tol, np.array([self._row]))
        return int(rank[0]), float(cond[0])


class GearRls:
    """The estimator of section 6.1 for piecewise-constant powertrain modes.

    ``gear_mode`` 'single' is one estimator that ignores the gear (the lesson); 'banks' keeps
    one estimator per gear and switches at a validated shift, so that returning to a gear
    resumes its estimate (a bank first used starts from the road load of the one before, its
    gain rescaled by the ratios when they are known); 'reset' keeps one estimator and resets
    its covariance at a validated shift.  A shift is validated once the new gear has held
    ``gear_validation_samples`` samples; until then no update is made.  Intervals ending at rest
    (``standstill_speed_mps``) are not used either.

    ``batch_shape`` ``()`` is one vehicle (the node: gear, counters and flags as ints and
    bools); ``(n,)`` runs n vehicles, each with its own gear, banks and counters, through the
    same code.  The banks are one :class:`RlsEstimator` over ``batch_shape + (gears,)`` of which
    each sample updates the engaged bank of each vehicle only.
    """

    def __init__(self, cfg: RlsConfig, batch_shape: tuple = ()) -> None:
        self.cfg = cfg
        self.batch_shape = tuple(batch_shape)
        self.reset()

    def reset(self) -> None:
        shape = self.batch_shape
        gears = len(self.cfg.gear_ratios) if self.cfg.gear_mode == 'banks' else 1
        self.bank = RlsEstimator(self.cfg, shape + (gears,))
        self._has = np.zeros(shape + (gears,), dtype=bool)   # a bank in use (created)
        self._gear = np.ones(shape, dtype=int)     # gear of the active estimator
        self._first_gear = np.ones(shape, dtype=int)
        self._started = False    # the first interval's gear is adopted, not a shift
        self._candidate = np.ones(shape, dtype=int)
        self._held = np.zeros(shape, dtype=int)
        self._switches = np.zeros(shape, dtype=int)   # validated shifts acted on
        self._skipped = np.zeros(shape, dtype=int)    # updates not made (validating, at rest)
        self._validating = np.zeros(shape, dtype=bool)
        self._has[..., 0] = True

    def _scalar(self, value, kind):
        return kind(value) if self.batch_shape == () else value

    gear = property(lambda self: self._scalar(self._gear, int),
                    doc='Gear of the active estimator')
    switches = property(lambda self: self._scalar(self._switches, int))
    skipped = property(lambda self: self._scalar(self._skipped, int))
    validating = property(lambda self: self._scalar(self._validating, bool))

    def set_config(self, cfg: RlsConfig) -> None:
        self.cfg = cfg
        self.bank.cfg = cfg

    def _grow(self, gears: int) -> None:
        """Room for banks up to ``gears`` (a gear beyond the configured ratios)."""
        old, have = self.bank, self._has
        extra = gears - have.shape[-1]
        self.bank = RlsEstimator(self.cfg, self.batch_shape + (gears,))
        axis = len(self.batch_shape)  # the gear axis
        kept = (slice(None),) * axis + (slice(0, have.shape[-1]),)
        for name in ('beta', 'covariance', 'residual', 'rejected', '_frozen'):
            getattr(self.bank, name)[kept] = getattr(old, name)
        if old.excitation is not None:
            for name in ('_count', 'information'):
                getattr(self.bank.excitation, name)[kept] = getattr(old.excitation, name)
            assert self.bank.excitation is not None  # the same config as the old bank
            self.bank.excitation._buffer[(slice(None),) + kept] = old.excitation._buffer
        if old.change is not None:
            assert self.bank.change is not None
            self.bank.change.keep(old.change, kept)
        self._has = np.concatenate([have, np.zeros(have.shape[:-1] + (extra,), bool)], -1)

    def _index(self, gear: Real) -> Real:
        """The bank of ``gear`` (0-based; one bank unless 'banks')."""
        if self.cfg.gear_mode == 'banks':
            return gear - 1
        return 0 if self.batch_shape == () else np.zeros_like(gear)

    def update(self, torque, v, accel, grade_rad, gear=1, friction=None) -> RlsStep | None:
        """Fold in an interval driven in ``gear``.  One vehicle: the step, or None when no
        update was made; a batch: None (the state tells).  ``friction`` is the road-condition
        input (used with ``road_share_max``)."""
        cfg = self.cfg
        shape = self.batch_shape
        one = shape == ()  # one vehicle: numbers, no array built for its flags
        validating: Real = False if one else np.zeros(shape, dtype=bool)
        if cfg.gear_mode != 'single':  # the gear picks the bank (the lesson's: one, no gear)
            gear = np.broadcast_to(np.asarray(gear, dtype=int), shape).copy()
            if cfg.gear_mode == 'banks' and int(gear.max()) > self._has.shape[-1]:
                self._grow(int(gear.max()))
            if not self._started:  # the first gear's bank is the one made at reset
                index = self._index(gear)
                self._move_bank(0, index)
                self._gear, self._candidate = gear.copy(), gear.copy()
                self._first_gear = gear.copy()
            changed = gear != self._candidate
            self._candidate = np.where(changed, gear, self._candidate)
            self._held = np.where(changed, 0, self._held) + 1
            shifting = gear != self._gear
            validating = shifting & (self._held < cfg.gear_validation_samples)
            switch = shifting & ~validating
            if switch.any():
                self._switch(switch, gear)
            self._validating = validating
        self._started = True
        still = (v if one else np.asarray(v, dtype=float)) <= cfg.standstill_speed_mps
        skip = validating | still
        if cfg.road_share_max > 0 and friction is not None:
            skip = skip | self._at_road_limit(accel, grade_rad, friction)
        self._skipped = self._skipped + skip
        if all_of(skip):
            return None
        if one:  # its engaged bank, with numbers
            row = int(self._rows(self._index(self._gear)))
            return self.bank.update_one(row, float(torque), float(v), float(accel),
                                        float(grade_rad))
        members = np.flatnonzero(~skip.reshape(-1))
        rows = self._rows(self._index(self._gear)).reshape(-1)[members]

        def each(x):
            return _flat(np.asarray(x, dtype=float), shape)[members]
        self.bank.update(each(torque), each(v), each(accel), each(grade_rad), rows=rows)
        return None

    def _at_road_limit(self, accel, grade_rad, friction):
        """The interval's measured tyre force reached ``road_share_max`` of the road (as
        reported; a report that is no road stops nothing)."""
        g = self.cfg.gravity_mps2
        limit = tyre_limits(friction, grade_rad, g, 1.0).brake_mps2
        tyre = accel + g * ew.sin(grade_rad)
        return ew.logical_and(plausible_friction(friction),
                              abs(tyre) >= self.cfg.road_share_max * limit)

    def _rows(self, index: Real) -> Real:
        """Flat rows of the banks' arrays: bank ``index`` of each vehicle."""
        gears = self._has.shape[-1]
        if self.batch_shape == ():
            return int(index)
        return np.arange(index.size).reshape(index.shape) * gears + index

    def _move_bank(self, source: int, index: Real) -> None:
        """Adopt the (untouched) first bank as the bank of ``index`` at the first interval."""
        if self.cfg.gear_mode != 'banks' or np.all(index == source):
            return
        self._has[...] = False
        np.put_along_axis(self._has, index[..., None], True, axis=-1)

    def _pick(self, array: Real, index: Real, tail: int) -> Real:
        """Bank ``index`` of each vehicle from an array of shape batch + (gears,) + tail."""
        rest = array.shape[array.ndim - tail:]
        if self.batch_shape == ():  # one vehicle: its bank's row
            return array.reshape((-1,) + rest)[self._rows(index)]
        flat = array.reshape((-1,) + rest).take(self._rows(index).reshape(-1), axis=0)
        return flat.reshape(index.shape + rest)

    def _switch(self, switch: Real, gear: Real) -> None:
        cfg = self.cfg
        self._switches = self._switches + switch
        if cfg.gear_mode == 'banks':
            new, old = gear - 1, self._gear - 1
            first = switch & ~np.take_along_axis(self._has, new[..., None], -1)[..., 0]
            if first.any():  # start from the old bank's road load; b rescaled by i_g
                beta = self._pick(self.bank.beta, old, 1).copy()
                if cfg.mass_known:
                    ratios = np.asarray(cfg.gear_ratios, dtype=float)
                    beta[..., 0] *= (ratios[np.clip(gear, 1, len(ratios)) - 1]
                                     / ratios[np.clip(self._gear, 1, len(ratios)) - 1])
                target = (np.arange(self._has.shape[-1]) == new[..., None]) & first[..., None]
                self.bank.beta = np.where(target[..., None], beta[..., None, :],
                                          self.bank.beta)
                self._has = self._has | target
        else:  # 'reset': same estimate, fresh covariance for the new mode
            self.bank.covariance = np.where(switch[..., None, None, None],
                                            cfg.covariance_init * np.eye(N_BETA),
                                            self.bank.covariance)
        self._gear = np.where(switch, gear, self._gear)

    # the active estimator's view, as RlsEstimator has it
    def _active(self, array: Real, tail: int) -> Real:
        return self._pick(array, self._index(self._gear), tail)

    @property
    def active(self) -> _Active:
        return _Active(self._active(self.bank.beta, 1), self._active(self.bank.covariance, 2))

    @property
    def physical(self) -> Real:
        return unscale(self._active(self.bank.beta, 1), self.cfg.torque_scale_nm,
                       self.cfg.speed_scale_mps)

    @property
    def covariance(self) -> Real:
        return self._active(self.bank.covariance, 2)

    @property
    def residual(self) -> Real:
        return self._active(self.bank.residual, 0)

    @property
    def frozen(self):
        return self._scalar(self._active(self.bank._frozen, 0), bool)

    @property
    def excitation(self) -> _WindowView | None:
        """The active bank's window (one vehicle)."""
        if self.bank.excitation is None or self.batch_shape != ():
            return None
        return _WindowView(self.bank.excitation, int(self._index(self._gear)))

    @property
    def rejected(self):
        return self._scalar(self.bank.rejected.sum(axis=-1), int)

    @property
    def change_statistic(self):
        """The active bank's CUSUM statistic (NaN without change detection)."""
        if self.bank.change is None:
            return self._scalar(np.full(self.batch_shape, np.nan), float)
        return self._scalar(self._active(self.bank.change.statistic, 0), float)

    @property
    def changes(self):
        """Validated changes answered so far, over every bank."""
        if self.bank.change is None:
            return self._scalar(np.zeros(self.batch_shape, dtype=int), int)
        return self._scalar(self.bank.change.detections.sum(axis=-1), int)

    def mass_kg(self):
        cfg = self.cfg
        if not cfg.mass_known:
            return self._scalar(np.full(self.batch_shape, np.nan), float)
        b = self._active(self.bank.beta, 1)[..., 0] / cfg.torque_scale_nm  # unscale's b
        ratios = np.asarray(cfg.gear_ratios, dtype=float)
        ratio = ratios[np.clip(self._gear, 1, len(ratios)) - 1]
        return self._scalar(mass_from_gain(b, cfg.driveline_efficiency, ratio,
                                           cfg.wheel_radius_m), float)

    def bank_estimates(self) -> dict[int, dict[str, float]]:
        """Per gear: ``b_hat`` and the mass estimate of its bank (one vehicle)."""
        cfg = self.cfg
        out = {}
        for index in np.flatnonzero(self._has):
            gear = int(index) + 1 if cfg.gear_mode == 'banks' else int(self._first_gear)
            b = float(self.bank.beta[index, 0] / cfg.torque_scale_nm)
            mass = (float(mass_from_gain(b, cfg.driveline_efficiency, cfg.gear_ratio(gear),
                                         cfg.wheel_radius_m)) if cfg.mass_known else math.nan)
            out[gear] = {'b_hat': b, 'mass_hat_kg': mass}
        return out
