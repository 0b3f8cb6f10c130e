"""Physical ranges of the graph's measured quantities: finite but impossible is a fault too.

A speed of 1e308, a negative lead speed or a pitch of two radians is finite, so a finiteness
check lets it through, and the cores would take it (it made the RLS's covariance singular and
moved the lead 73 m through the ego).  Every node checks its inputs against these ranges and
answers a sample with an implausible value as it answers a non-finite one: with its safe output,
counting an ``implausible`` fault.  The ranges are wide (no road vehicle leaves them), so they
refuse nonsense, not unusual driving.  No ROS import.
"""

from __future__ import annotations

import math

#: kind -> closed range [lo, hi].
LIMITS: dict[str, tuple[float, float]] = {
    'position_m': (-1e7, 1e7),
    'speed_mps': (0.0, 100.0),      # longitudinal speed: forward only, 360 km/h at most
    # a measured lead speed: a radar's noise about a stationary target dips below zero (the
    # supervisor's lead_speed_tolerance_mps); refused, it held an ACC stopped behind a stopped
    # lead at a_ref <= 0 in 1,205 of 4,002 samples
    'lead_speed_mps': (-1.0, 100.0),
    'accel_mps2': (-50.0, 50.0),    # five g either way
    'torque_nm': (-1e6, 1e6),
    'pitch_rad': (-0.5, 0.5),       # a 55 % grade
    'gear': (0.0, 50.0),
}


def implausible(**values: tuple[str, float | None]) -> list[str]:
    """The names of ``values`` (``name=(kind, value)``) outside the range of their kind, as
    ``'name=value'`` (non-finite ones are left to the finiteness check)."""
    out = []
    for name, (kind, value) in values.items():
        lo, hi = LIMITS[kind]
        if value is not None and math.isfinite(value) and not lo <= value <= hi:
            out.append(f'{name}={value:g}')
    return out
