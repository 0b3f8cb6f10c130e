"""Kinematic figures shared by the simulator, the supervisor and the analyses (pure numpy)."""

from __future__ import annotations

import numpy as np

from acc_common.elementwise import clip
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
