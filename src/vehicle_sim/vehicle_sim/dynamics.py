"""Longitudinal dynamics of the lead and the ego vehicle (lesson section 2), pure numpy.

``dv/dt = F_x / m - a0 - a1 v - a2 v^2 - g sin(alpha) + d(t)``, integrated with semi-implicit
Euler (speed first, then position with the new speed) and ``v >= 0``, exactly as the lesson
listing does.  The tyres' longitudinal force per unit mass ``F_x / m`` is the driveline's
``b T`` as long as the road can carry it, and the road's limit beyond (:func:`tyre_acceleration`:
the tyre-road friction, section 6.2).  All functions broadcast, so arrays simulate many
scenarios at once; on plain floats (one vehicle) they compute with floats
(:mod:`acc_common.elementwise`), the same bits.

The tyre model (docs/safety.md, "The road"): a static friction limit, ``|F_x| <= mu N``, the
one law of :mod:`acc_common.road` (braking on every wheel, propulsion on the driven axle's
share ``powertrain.drive_axle_load_share`` of the normal load, no load transfer).  Beyond the
limit the wheels would lock or spin; the vehicle's ABS and traction control hold the slip near
the peak of the friction curve, which this model takes as the limit itself (a saturation, the
simplest form of a Burckhardt or magic-formula curve held at its peak).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from acc_common import elementwise as ew
from acc_common.road import TyreLimits
from acc_common.types import Real


def tyre_acceleration(demanded_mps2: Real, limits: TyreLimits) -> Real:
    """The tyre force per unit mass for the driveline's ``b T``: itself within the road's limits
    (the same bits), the limit beyond (ABS, traction control)."""
    return ew.clip(demanded_mps2, -limits.brake_mps2, limits.drive_mps2)


def friction_utilisation(tyre_mps2: Real, limits: TyreLimits) -> Real:
    """How much of the road's grip the tyres use in their direction: 0 rolling free, 1 at the
    limit (ABS or traction control acting) [-]."""
    return ew.where(tyre_mps2 < 0.0, -tyre_mps2 / limits.brake_mps2,
                    tyre_mps2 / limits.drive_mps2)


def ego_acceleration(tyre_mps2: Real, v: Real, grade_rad: Real,
                     a0: float, a1: float, a2: float, g: float,
                     disturbance: Real = 0.0) -> Real:
    """Model acceleration ``F_x/m - a0 - a1 v - a2 v^2 - g sin(alpha) + d`` [m/s^2] for the
    tyre force per unit mass ``F_x/m`` (:func:`tyre_acceleration` of the driveline's ``b T``;
    ``b T`` itself in the lesson's plant)."""
    return tyre_mps2 - a0 - a1 * v - a2 * v * v - g * np.sin(grade_rad) + disturbance


class EgoStep(NamedTuple):
    x: np.ndarray      #: position after the step [m]
    v: np.ndarray      #: speed after the step [m/s]
    accel: np.ndarray  #: acceleration actually realised over the step [m/s^2]


def ego_step(x: Real, v: Real, accel: Real, dt: float) -> EgoStep:
    """Semi-implicit Euler step with the vehicle held at rest rather than rolling backwards.

    The realised acceleration equals the model acceleration unless the stop clamp acted, in
    which case it is the speed change actually made, ``(v_next - v) / dt``.
    """
    v_free = v + dt * accel
    v_next = ew.maximum(0.0, v_free)  # plain floats for one vehicle, arrays for a batch
    realised = ew.where(v_free < 0.0, (v_next - v) / dt, accel)
    return EgoStep(x + dt * v_next, v_next, realised)


def lead_step(x: Real, v: Real, accel: Real, dt: float,
              v_min: float) -> tuple[np.ndarray, np.ndarray]:
    """Kinematic lead vehicle: ``v = max(v_min, v + dt a)``, then ``x += dt v``."""
    v_next = ew.maximum(v_min, v + dt * accel)
    return x + dt * v_next, v_next


def pitch_from_grade(grade_rad: Real) -> Real:
    """REP 103 pitch of a vehicle on grade alpha (uphill positive): ``pitch = -alpha``."""
    return -np.asarray(grade_rad)


def grade_from_pitch(pitch_rad: Real) -> Real:
    """Inverse of :func:`pitch_from_grade`."""
    return -np.asarray(pitch_rad)
