"""A track of the lead: a Kalman filter over the gap and the lead's speed that estimates the
lead's speed and acceleration with their uncertainty (pure numpy, no ROS).  The supervisor and
the outer loop each keep an instance of their own, so the supervisor stays independent.

Differencing two measured speeds, as the supervisor did, turns 0.05 m/s of noise into 5 m/s^2
of "lead braking" at 100 Hz; a radar tracker (openpilot's radard keeps a Kalman filter per lead,
as automotive trackers do) estimates the lead's acceleration from the whole history instead.
The state is ``x = [s, v_L, a_L]`` (bumper gap, lead speed, lead acceleration), the ego's
measured speed ``v`` an input:

    s'   = v_L - v          (the gap closes at the speed difference)
    v_L' = a_L
    a_L' = -a_L / tau + w    (Singer's manoeuvring target: an acceleration that persists for
                              about tau and changes at a jerk of spectral density q)

discretised for the sample period (``F`` exact, ``Q`` the constant-jerk one, accurate for
``dt << tau``).  Both the gap and the lead speed are measured (``R`` from the radar figures in
docs/safety.md); the lead's speed is kept at or above zero (a stationary target's noisy speed
dips below zero: that is noise, not an invalid input).

**The range against the range rate.**  A radar's two channels must agree: the range changes at
the range rate.  The track keeps their disagreement ``d`` as a leaky sum of the range's change
less what the range rate says it should be, ``d <- lambda d + (s_k - s_k-1) - dt (r_k + r_k-1)
/ 2`` (``r = v_L - v``, ``lambda = exp(-dt / T)``): white range noise of deviation ``sigma``
leaves ``d`` about ``sigma`` whatever ``T``, a range rate wrong by ``e`` drives it to ``e T``.
``|d|`` beyond ``gate`` range deviations for ``persistence`` samples running is a **frozen or
implausible signal** (a range rate that repeats its last value while the lead brakes, a range
that stands while the gap closes, a range rate off by a bias): the track then takes the range
alone, its speed and acceleration uncertain again, until the same sum over the last
``recovery_time_s`` (a short ``T``) has stayed within the gate for that long: the two
channels agree again, and ``d`` starts from that short sum (it would keep the old disagreement
for seconds and call the fault again at once).  White range noise keeps the short sum within
three deviations for 0.25 s in 94 % of the tries (within half the gate, as at first, in 3 %: a
fault at the stated noise then lasted seconds after its cause).
Noise alone passes the gate for ``persistence`` samples running about never (white range noise
1.2 times the stated deviation: 1.2 % of the samples beyond 3 deviations, 2.5e-10 five in a
row); a range rate that froze as the lead began to brake at 7 m/s^2 is caught in 0.62 s
(``d`` about ``a t^2 / 2`` against a gate of 0.75 m), a range rate biased by 0.2 m/s never
(``d`` 0.4 m at most, with ``T`` = 2 s).

**A reading that repeats is stale.**  A radar's range and range rate carry noise: two equal
readings in a row are a repeated frame or a frozen value (the shipped dropout model: the last
output repeats), not a measurement.  A reading equal to the one before it ``stale_repeats``
times running is not taken (the other channel alone updates the track, or neither: the track
coasts on its prediction, its uncertainty growing).  A stale range rate as the lead begins to
brake is so kept out of the track from its first repeat instead of after 0.62 s; the track
follows the braking lead from the range meanwhile, and no jump of the range rate at the end of
the dropout reads as a lead braking at 25 m/s^2.  The range against the range rate still
judges the readings as read: a channel that stays frozen while the other moves is caught after
the time above (:attr:`LeadTracker.inconsistent`), but it is a fault of the track
(:attr:`LeadTracker.doubtful`) only where no stale channel explains it or the channel has been
stale for ``stale_fault_s``; and the step of a range coming back from a dropout is what it
missed, not a new target (its sum returns to about zero with it).  In a noise-free simulation
a lead cruising at a steady speed repeats its reading too: the range alone then tells the
same.  A radar that quantises its output (0.1 m/s steps) repeats readings of a steady lead:
set ``stale_repeats`` from the quantum and the noise there, or 0 (every reading taken).
What neither check sees: a radar whose range and range rate freeze together while they agree
(a lead matching the ego's speed) and whose frames still differ (a new noisy value about a
frozen one): only the radar's own message counter or timestamp tells that, which the
simulated sensor does not carry.

The filter is written out component by component with :mod:`acc_common.elementwise` (the
covariance as its six distinct entries), so one vehicle computes with plain floats and a batch
with arrays, the same bits for member i of a batch and a drive of its own.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from acc_common.elementwise import logical_and, logical_not, logical_or, maximum, where


#: A channel's variance in an update that takes the other alone (that one not believed).
RANGE_ONLY_VARIANCE = 1e12
#: Two readings closer than this are the same reading [m, m/s]: far below any radar's noise
#: (0.1 m), far above the rounding of a range rebuilt from positions a few km out (1e-12 m).
STALE_TOLERANCE = 1e-6
#: A disagreement this soon after a stale reading is the stale channel's (module notes) [s]: the
#: short sum that ends a disagreement settles within about twice ``recovery_time_s``.
STALE_EXPLAINS_S = 1.0


class TrackNoise(NamedTuple):
    """The track's noise figures and checks (its owner's parameters; docs/safety.md, "The lead
    track")."""

    range_noise_m: float = 0.25        #: measured gap
    speed_noise_mps: float = 0.1       #: measured lead speed
    jerk_psd: float = 60.0             #: the lead's jerk [m^2/s^5]
    accel_time_constant_s: float = 2.0  #: Singer tau [s]
    init_speed_std_mps: float = 1.0
    init_accel_std_mps2: float = 3.0
    consistency_time_s: float = 2.0     #: T of the range/range-rate disagreement [s]
    consistency_gate: float = 3.0       #: its gate, in range deviations [-]
    consistency_samples: int = 5        #: samples beyond the gate in a row: inconsistent
    recovery_time_s: float = 0.25       #: T of the short sum that ends a disagreement [s]
    new_target_m: float = 2.0           #: a range step beyond this in one sample: a new
    #: target (a cut-in, a cut-out), whose track starts afresh [m]
    doubt_speed_std_mps: float = 1.0    #: added to the speed's deviation when caught
    doubt_accel_std_mps2: float = 3.0   #: added to the acceleration's deviation when caught
    stale_repeats: int = 1              #: a reading equal to the one before this many times
    #: running is stale and not taken (0: every reading taken)
    stale_fault_s: float = 2.0          #: a disagreement of the channels is explained by a
    #: stale channel (not taken anyway) while its run of repeats is shorter than this [s]


class LeadTracker:
    """A Kalman filter per vehicle of ``batch_shape``; call :meth:`update` once per sample."""

    def __init__(self, cfg: TrackNoise, batch_shape: tuple = ()) -> None:
        self.cfg = cfg
        self.batch_shape = tuple(batch_shape)
        self.reset()

    def _full(self, value):
        return value if self.batch_shape == () else np.full(self.batch_shape, value)

    def reset(self) -> None:
        full = self._full
        self.s, self.v_l, self.a_l = full(0.0), full(0.0), full(0.0)
        # the covariance's distinct entries
        self.p00, self.p01, self.p02 = full(0.0), full(0.0), full(0.0)
        self.p11, self.p12, self.p22 = full(0.0), full(0.0), full(0.0)
        self.started = full(False)
        self.nis = full(0.0)  #: normalised innovation squared of the last update
        self.disagreement = full(0.0)  #: d, the range against the range rate [m]
        self._recent = full(0.0)       # the same sum with the short T
        self._agreed = full(0.0)       # how long the short sum has been within the gate
        self.inconsistent = full(False)  #: the two channels disagree: the range alone
        self.new_target = full(False)  #: the range stepped: another vehicle, a new track
        self._beyond = full(0.0)       # samples in a row with |d| beyond the gate
        self._previous: tuple | None = None  # (gap, range rate) of the last valid sample
        self._readings: tuple | None = None  # (gap, range rate) as last read
        self._repeats = (full(0.0), full(0.0))  # how often each has repeated running
        self._since_stale = full(math.inf)  # since the last stale reading [s]
        self._stale_run = full(0.0)     # how long the last run of stale readings lasted [s]
        self.stale_gap = full(False)    #: the gap read is a repeat: not taken
        self.stale_speed = full(False)  #: the range rate read is a repeat: the lead speed
        #: not taken
        self._dt = math.nan

    def _model(self, dt: float) -> None:
        if dt == self._dt:
            return
        cfg = self.cfg
        q = cfg.jerk_psd
        self._decay = math.exp(-dt / cfg.accel_time_constant_s)
        # the leaks of the range/range-rate sums (long: the check; short: its recovery)
        self._leak = math.exp(-dt / cfg.consistency_time_s)
        self._leak_short = math.exp(-dt / cfg.recovery_time_s)
        self._q = (q * dt ** 5 / 20, q * dt ** 4 / 8, q * dt ** 3 / 6, q * dt ** 3 / 3,
                   q * dt ** 2 / 2, q * dt)
        self._dt = dt

    def update(self, dt: float, gap, v_lead, v_ego, valid) -> None:
        """Predict over ``dt`` with the ego's speed ``v_ego``, then take the measured ``gap`` and
        ``v_lead`` where ``valid`` (elsewhere the track coasts on its prediction; where the two
        disagree, the gap alone: see the module notes)."""
        if dt > 0.0:
            self._predict(dt, v_ego)
        was_stale = self.stale_gap
        rate = v_lead - v_ego
        self._stale(dt, gap, rate, valid)
        self._check(dt, gap, rate, valid, was_stale)
        # a step in the range is another vehicle (a cut-in, a cut-out): its track starts anew
        self.started = logical_and(self.started, logical_not(self.new_target))
        fresh = logical_and(valid, logical_not(self.started))
        on = logical_and(valid, self.started)
        # a stale channel is not taken; where the two disagree (and no stale channel explains
        # it) and the range is live, the range alone
        speed_out = logical_or(self.stale_speed, logical_and(self.doubtful,
                                                             logical_not(self.stale_gap)))
        self._correct(where(self.stale_gap, math.nan, gap), where(speed_out, math.nan, v_lead),
                      on)
        cfg = self.cfg
        # the first measurement starts the track
        self.s = where(fresh, gap, self.s)
        self.v_l = where(fresh, v_lead, self.v_l)
        self.a_l = where(fresh, 0.0, self.a_l)
        for name, value in (('p00', cfg.range_noise_m ** 2), ('p01', 0.0), ('p02', 0.0),
                            ('p11', cfg.init_speed_std_mps ** 2), ('p12', 0.0),
                            ('p22', cfg.init_accel_std_mps2 ** 2)):
            setattr(self, name, where(fresh, value, getattr(self, name)))
        self.started = logical_or(self.started, valid)
        self.v_l = maximum(self.v_l, 0.0)  # a lead does not reverse

    def _stale(self, dt: float, gap, rate, valid) -> None:
        """Which readings (the range and the range rate) repeat the one before (module notes,
        "A reading that repeats")."""
        limit = self.cfg.stale_repeats
        if self._readings is None or limit <= 0:
            self._readings = (gap, rate)
            return
        flags = []
        counts = []
        for now, before, count in zip((gap, rate), self._readings, self._repeats):
            same = abs(now - before) <= STALE_TOLERANCE
            count = where(logical_and(valid, same), count + 1.0, 0.0)
            counts.append(count)
            flags.append(logical_and(self.started, count >= limit))
        self._repeats = (counts[0], counts[1])
        self.stale_gap, self.stale_speed = flags
        stale = logical_or(flags[0], flags[1])
        self._stale_run = where(stale, where(self._since_stale > 0.0, 0.0, self._stale_run)
                                + dt, self._stale_run)
        self._since_stale = where(stale, 0.0, self._since_stale + dt)
        self._readings = (where(valid, gap, self._readings[0]),
                          where(valid, rate, self._readings[1]))

    def _check(self, dt: float, gap, rate, valid, resumed=False) -> None:
        """The range against the range rate (module notes): update ``d`` and the verdict; a
        range that was stale before this sample (``resumed``) steps by what it missed, which
        is no new target."""
        cfg = self.cfg
        if self._previous is None or not dt > 0.0:
            self._previous = (gap, rate)
            return
        gap_before, rate_before = self._previous
        self._model(dt)
        lam, lam_short = self._leak, self._leak_short
        change = (gap - gap_before) - 0.5 * dt * (rate + rate_before)
        both = logical_and(valid, change == change)  # NaN: no change to judge
        self.new_target = logical_and(both, abs(change) > cfg.new_target_m,
                                      logical_not(resumed))
        self.disagreement = where(self.new_target, 0.0, where(
            both, lam * self.disagreement + where(both, change, 0.0), self.disagreement))
        self._recent = where(self.new_target, 0.0, where(
            both, lam_short * self._recent + where(both, change, 0.0), self._recent))
        gate = cfg.consistency_gate * cfg.range_noise_m
        size = abs(self.disagreement)
        self._beyond = where(size > gate, self._beyond + 1.0, 0.0)
        was = logical_and(self.inconsistent, logical_not(self.new_target))
        self._agreed = where(abs(self._recent) <= gate, self._agreed + dt, 0.0)
        self.inconsistent = where(was, self._agreed < cfg.recovery_time_s,
                                  self._beyond >= cfg.consistency_samples)
        # agreed again: the old disagreement is over (d would keep it for seconds and call
        # the fault again at once)
        recovered = logical_and(was, logical_not(self.inconsistent))
        self.disagreement = where(recovered, self._recent, self.disagreement)
        self._beyond = where(recovered, 0.0, self._beyond)
        caught = logical_and(self.inconsistent, logical_not(was))
        # just caught: the speed and acceleration the wrong channel gave are uncertain again
        self.p11 = where(caught, self.p11 + cfg.doubt_speed_std_mps ** 2, self.p11)
        self.p22 = where(caught, self.p22 + cfg.doubt_accel_std_mps2 ** 2, self.p22)
        self._previous = (where(valid, gap, gap_before), where(valid, rate, rate_before))

    def _predict(self, dt: float, v_ego) -> None:
        self._model(dt)
        d, h = self._decay, 0.5 * dt * dt
        q00, q01, q02, q11, q12, q22 = self._q
        p00, p01, p02, p11, p12, p22 = (self.p00, self.p01, self.p02, self.p11, self.p12,
                                        self.p22)
        # F P, row by row (P symmetric)
        a00, a01, a02 = p00 + dt * p01 + h * p02, p01 + dt * p11 + h * p12, (
            p02 + dt * p12 + h * p22)
        a11, a12 = p11 + dt * p12, p12 + dt * p22
        a22 = d * p22
        on = self.started
        new = (a00 + dt * a01 + h * a02 + q00, a01 + dt * a02 + q01, d * a02 + q02,
               a11 + dt * a12 + q11, d * a12 + q12, d * a22 + q22)
        for name, value in zip(('p00', 'p01', 'p02', 'p11', 'p12', 'p22'), new):
            setattr(self, name, where(on, value, getattr(self, name)))
        s = self.s + dt * self.v_l + h * self.a_l - dt * v_ego
        self.s = where(on, s, self.s)
        self.v_l = where(on, self.v_l + dt * self.a_l, self.v_l)
        self.a_l = where(on, d * self.a_l, self.a_l)

    def _correct(self, gap, v_lead, on) -> None:
        """The Kalman update with the gap and the lead speed; with one of them alone where the
        other is NaN (its noise infinite: the same equations, its gain zero), none where both
        are."""
        cfg = self.cfg
        p00, p01, p02, p11, p12, p22 = (self.p00, self.p01, self.p02, self.p11, self.p12,
                                        self.p22)
        range_only = v_lead != v_lead
        speed_only = gap != gap
        on = logical_and(on, logical_not(logical_and(range_only, speed_only)))
        v_lead = where(range_only, self.v_l, v_lead)
        gap = where(speed_only, self.s, gap)
        s00 = where(speed_only, RANGE_ONLY_VARIANCE, p00 + cfg.range_noise_m ** 2)
        s01 = p01
        s11 = where(range_only, RANGE_ONLY_VARIANCE, p11 + cfg.speed_noise_mps ** 2)
        det = s00 * s11 - s01 * s01
        det = where(det > 0.0, det, 1.0)  # a track not started: no update is taken
        k00, k01 = (p00 * s11 - p01 * s01) / det, (p01 * s00 - p00 * s01) / det
        k10, k11 = (p01 * s11 - p11 * s01) / det, (p11 * s00 - p01 * s01) / det
        k20, k21 = (p02 * s11 - p12 * s01) / det, (p12 * s00 - p02 * s01) / det
        y0, y1 = gap - self.s, v_lead - self.v_l
        nis = (y0 * y0 * s11 - 2.0 * y0 * y1 * s01 + y1 * y1 * s00) / det
        take = logical_and(on, nis == nis)  # NaN measurements are not taken
        self.s = where(take, self.s + k00 * y0 + k01 * y1, self.s)
        self.v_l = where(take, self.v_l + k10 * y0 + k11 * y1, self.v_l)
        self.a_l = where(take, self.a_l + k20 * y0 + k21 * y1, self.a_l)
        new = (p00 - (k00 * p00 + k01 * p01), p01 - (k00 * p01 + k01 * p11),
               p02 - (k00 * p02 + k01 * p12), p11 - (k10 * p01 + k11 * p11),
               p12 - (k10 * p02 + k11 * p12), p22 - (k20 * p02 + k21 * p12))
        for name, value in zip(('p00', 'p01', 'p02', 'p11', 'p12', 'p22'), new):
            setattr(self, name, where(take, value, getattr(self, name)))
        self.nis = where(take, nis, self.nis)

    # -- the estimates (numbers for one vehicle, arrays for a batch) -------------------------
    @property
    def doubtful(self):
        """The channels disagree and no stale channel explains it: the track took a wrong
        reading (a bias, a silent freeze), or a channel has been stale for ``stale_fault_s``
        and more.  A disagreement within ``STALE_EXPLAINS_S`` of a shorter run of stale
        readings is that channel's silence and its return (it was not taken)."""
        explained = logical_and(self._since_stale <= STALE_EXPLAINS_S,
                                self._stale_run < self.cfg.stale_fault_s)
        return logical_and(self.inconsistent, logical_not(explained))

    def gap_or_prediction(self, gap):
        """The measured ``gap``, or the track's prediction of it where the range reading is
        stale (what its owner's margin and law take for the gap)."""
        return where(self.stale_gap, self.s, gap)

    @property
    def lead_speed(self):
        return self.v_l

    @property
    def lead_accel(self):
        return self.a_l

    @property
    def lead_speed_std(self):
        return maximum(self.p11, 0.0) ** 0.5

    @property
    def lead_accel_std(self):
        return maximum(self.p22, 0.0) ** 0.5

    @property
    def gap(self):
        return self.s
