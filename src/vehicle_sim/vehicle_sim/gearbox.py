"""Stepped gearbox with a speed shift schedule (lesson sections 2 and 6.1), pure numpy.

The propulsion gain of gear ``g`` is ``b_g = eta_g i_g / (m R_w)`` (section 6.1): a shift makes
it jump, a payload change scales it by ``m_old / m_new``.  The shift schedule is by speed with
hysteresis: gear ``g`` shifts up when ``v > upshift[g-1]`` and down when ``v < downshift[g-2]``,
with every downshift speed below the upshift speed of the same pair, so the box cannot hunt
between two gears at a constant speed.  One shift per sample at most.

Gears are numbered from 1; all functions broadcast over arrays of gears and speeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from acc_common.types import Real

from acc_common.config import ConfigError


@dataclass(frozen=True)
class Gearbox:
    """Ratios, schedule and the driveline constants that make ``b_g``."""

    ratios: tuple          #: overall ratio i_g of each gear (gearbox x final drive), gear 1 first
    upshift_mps: tuple     #: len(ratios) - 1 speeds: shift g -> g+1 above upshift[g-1]
    downshift_mps: tuple   #: len(ratios) - 1 speeds: shift g+1 -> g below downshift[g-1]
    efficiency: float      #: driveline efficiency eta_g
    wheel_radius_m: float  #: tyre rolling radius R_w [m]

    def __post_init__(self) -> None:
        n = len(self.ratios)
        if n < 1 or any(r <= 0 for r in self.ratios):
            raise ConfigError(f'gear_ratios must be positive, at least one: {self.ratios}')
        if any(b >= a for a, b in zip(self.ratios, self.ratios[1:])):
            raise ConfigError(f'gear_ratios must decrease from gear 1 up: {self.ratios}')
        for name, speeds in (('upshift_mps', self.upshift_mps),
                             ('downshift_mps', self.downshift_mps)):
            if len(speeds) != n - 1:
                raise ConfigError(f'{name} needs {n - 1} speeds for {n} gears, got {speeds}')
            if any(b <= a for a, b in zip(speeds, speeds[1:])):
                raise ConfigError(f'{name} must increase: {speeds}')
        for i, (up, down) in enumerate(zip(self.upshift_mps, self.downshift_mps)):
            if not 0.0 <= down < up:
                raise ConfigError(f'gear {i + 1}<->{i + 2}: downshift {down} m/s must be in '
                                  f'[0, upshift {up} m/s) (hysteresis)')
        if not 0.0 < self.efficiency <= 1.0 or self.wheel_radius_m <= 0.0:
            raise ConfigError(f'efficiency {self.efficiency} must be in (0, 1] and '
                              f'wheel_radius_m {self.wheel_radius_m} positive')

    @property
    def gear_count(self) -> int:
        return len(self.ratios)

    def initial_gear(self, v: Real) -> Real:
        """Gear engaged at speed ``v`` from rest: one above every upshift speed passed."""
        return 1 + np.searchsorted(np.asarray(self.upshift_mps, float), np.asarray(v, float),
                                   side='left')

    def shift(self, gear: Real, v: Real) -> Real:
        """The gear after one step of the schedule at speed ``v``."""
        up = np.append(np.asarray(self.upshift_mps, float), np.inf)
        down = np.insert(np.asarray(self.downshift_mps, float), 0, -np.inf)
        index = np.asarray(gear) - 1
        v = np.asarray(v, float)
        return np.where(v > up[index], gear + 1, np.where(v < down[index], gear - 1, gear))

    def ratio(self, gear: Real) -> Real:
        return np.asarray(self.ratios, float)[np.asarray(gear) - 1]

    def gain(self, gear: Real, mass_kg: Real) -> Real:
        """``b_g = eta_g i_g / (m R_w)`` [m/s^2 per N m]."""
        return self.efficiency * self.ratio(gear) / (np.asarray(mass_kg, float)
                                                     * self.wheel_radius_m)
