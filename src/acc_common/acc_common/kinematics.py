"""Kinematic figures shared by the simulator, the supervisor and the analyses (pure numpy)."""

from __future__ import annotations

import numpy as np

from acc_common.types import Real


def time_to_collision(gap: Real, v: Real, v_lead: Real) -> Real:
    """``s / (v - v_L)`` while closing, inf otherwise [s]."""
    closing = v - v_lead
    if np.ndim(closing) == 0 and np.ndim(gap) == 0:  # one vehicle: plain floats
        closing = float(closing)
        return float(gap) / closing if closing > 1e-9 else np.inf
    closing = np.asarray(closing, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(closing > 1e-9, gap / closing, np.inf)
