"""Kinematic figures shared by the simulator, the controllers and the analyses (pure numpy)."""

from __future__ import annotations

import math

import numpy as np

from acc_common.elementwise import clip, logical_and, maximum, where
from acc_common.types import Real

#: ISO 15622's braking envelope of an ACC: the deceleration it may use below 5 m/s and above
#: 20 m/s (linear between) [m/s^2], and its jerk [m/s^3] (docs/safety.md, "Stages").
ISO15622_DECEL_MPS2 = (5.0, 3.5)
ISO15622_JERK_MPS3 = 2.5


def iso15622_decel(v: Real, low_speed_mps2: float = ISO15622_DECEL_MPS2[0],
                   high_speed_mps2: float = ISO15622_DECEL_MPS2[1]) -> Real:
    """The deceleration an ACC may use at speed ``v`` (ISO 15622: ``low_speed_mps2`` below
    5 m/s, ``high_speed_mps2`` above 20 m/s, linear between) [m/s^2]."""
    share = clip((v - 5.0) / 15.0, 0.0, 1.0)
    return low_speed_mps2 + share * (high_speed_mps2 - low_speed_mps2)


def time_to_collision(gap: Real, v: Real, v_lead: Real) -> Real:
    """``s / (v - v_L)`` while closing, inf otherwise [s]."""
    closing = v - v_lead
    if np.ndim(closing) == 0 and np.ndim(gap) == 0:  # one vehicle: plain floats
        closing = float(closing)
        return float(gap) / closing if closing > 1e-9 else np.inf
    closing = np.asarray(closing, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(closing > 1e-9, gap / closing, np.inf)


def required_decel(gap: Real, v: Real, v_lead: Real, lead_decel: Real, gap_min_m: float,
                   dead_time_s: float) -> Real:
    """The constant deceleration [m/s^2] the ego needs, from ``dead_time_s`` on, to stay
    ``gap_min_m`` behind a lead that brakes at ``lead_decel`` (>= 0) to a standstill; inf when
    the gap after the dead time is already below ``gap_min_m``.

    During the dead time the ego holds its speed and the lead brakes.  Then either the ego
    reaches the lead's speed while the lead still moves (``a = a_L + (v - v_L)^2 / (2 s)``) or
    the lead stops first and the ego must stop within the gap plus the lead's remaining
    stopping distance (``a = v^2 / (2 (s + v_L^2 / (2 a_L)))``).
    """
    td = dead_time_s
    braking = lead_decel > 0.0
    d_l = maximum(lead_decel, 1e-9)
    stops = v_lead <= lead_decel * td  # the lead is at rest within the dead time
    lead_run = where(stops, v_lead * v_lead / (2.0 * d_l), v_lead * td - 0.5 * lead_decel * td
                     * td)
    v_l = maximum(v_lead - lead_decel * td, 0.0)
    s = gap - gap_min_m + lead_run - v * td
    s_pos = maximum(s, 1e-6)
    closing = maximum(v - v_l, 0.0)
    a_meet = lead_decel + closing * closing / (2.0 * s_pos)
    # the time at which the speeds meet, against the lead's remaining time to stop
    meet_t = where(closing > 0.0, 2.0 * s_pos / maximum(closing, 1e-9), math.inf)
    first = logical_and(braking, meet_t > v_l / d_l)
    a_stop = v * v / (2.0 * (s_pos + v_l * v_l / (2.0 * d_l)))
    a = where(first, a_stop, where(closing > 0.0, a_meet, where(braking, a_stop, 0.0)))
    return where(s > 0.0, a, where(v > 0.0, math.inf, 0.0))


def barrier_accel_bound(gap: Real, v: Real, v_lead: Real, lead_decel: Real, gap_min_m: float,
                        delay_s: float, decel: Real, rate_per_s: float) -> Real:
    """The largest acceleration [m/s^2] a control-barrier-function filter lets the ego have.

    The barrier is the stopping-distance margin (both vehicles brake to rest; the ego after
    ``delay_s`` at ``decel``, the lead at ``a_L = max(lead_decel, decel)``: no softer than the
    ego can, as the lesson's margin assumes, or harder as measured)::

        h = gap - gap_min - v delay - v^2 / (2 decel) + v_L^2 / (2 a_L)

    and the filter keeps ``dh/dt >= -rate h`` (Ames et al., "Control barrier function based
    quadratic programs with application to adaptive cruise control", CDC 2014; with ``a_L``
    held over the sample)::

        dh/dt = (v_L - v) - (delay + v / decel) u - (v_L / a_L) lead_decel

    so ``u <= ((v_L - v) - (v_L / a_L) lead_decel + rate h) / (delay + v / decel)``.  The
    filter's quadratic program, ``min (u - u_ACC)^2`` under this one bound and the actuator's
    range, has the closed form ``clip(min(u_ACC, bound), lo, hi)`` (the min-norm controller);
    ``src/safety_supervisor/test/test_barrier.py`` checks it against OSQP.  ``delay_s`` and
    ``decel`` must be positive.
    """
    a_l = maximum(lead_decel, decel)
    h = (gap - gap_min_m - v * delay_s - v * v / (2.0 * decel)
         + v_lead * v_lead / (2.0 * a_l))
    slope = delay_s + v / decel
    return ((v_lead - v) - (v_lead / a_l) * lead_decel + rate_per_s * h) / slope
