"""What the road carries: the tyre-road friction limits of a vehicle, pure numpy (no ROS).

One law, used by the plant (the truth: :mod:`vehicle_sim.dynamics`), the outer loop (no
acceleration reference beyond the road) and the supervisor (no deceleration counted on beyond
the road): the tyres' longitudinal force is at most ``mu N``.  Braking acts on every wheel, so
per unit mass its limit is ``mu g cos(alpha)``; propulsion acts on the driven axle only, which
carries the share ``s`` of the normal load (static: no load transfer), so its limit is
``s mu g cos(alpha)``.  docs/safety.md ("The road") has the figures and their sources.
"""

from __future__ import annotations

from typing import NamedTuple

from acc_common import elementwise as ew
from acc_common.types import Real

#: Standard gravity, for the controllers' use of the law (the plant takes its scenario's) [m/s^2].
GRAVITY_MPS2 = 9.81
#: A friction coefficient outside this range is no road (a sensor's report is then invalid).
FRICTION_PLAUSIBLE = (0.05, 1.3)


class TyreLimits(NamedTuple):
    """What the road carries now, per unit mass [m/s^2] (both positive)."""

    brake_mps2: Real  #: strongest braking force, every wheel: ``mu g cos(alpha)``
    drive_mps2: Real  #: strongest propulsion force, the driven axle: ``s mu g cos(alpha)``


def tyre_limits(friction: Real, grade_rad: Real, g: float, drive_share: Real) -> TyreLimits:
    """The road's limits on the tyre force (see the module notes)."""
    brake = friction * g * ew.cos(grade_rad)
    return TyreLimits(brake, drive_share * brake)


def accel_range(limits: TyreLimits, grade_rad: Real, g: float) -> tuple[Real, Real]:
    """The vehicle accelerations the road allows, road load left out (it helps braking and is
    small): ``[-(mu g cos a + g sin a), s mu g cos a - g sin a]``, each side clipped at 0 (a
    descent the tyres cannot hold, a climb they cannot take: asking for 0 is the most there is)
    [m/s^2]."""
    slope = g * ew.sin(grade_rad)
    return (ew.minimum(-(limits.brake_mps2 + slope), 0.0),
            ew.maximum(limits.drive_mps2 - slope, 0.0))


def plausible_friction(friction: Real) -> Real:
    """Per element: a finite friction coefficient within :data:`FRICTION_PLAUSIBLE`."""
    lo, hi = FRICTION_PLAUSIBLE
    return ew.logical_and(ew.isfinite(friction), lo <= friction, friction <= hi)

