"""The simulated world of one scenario: lead and ego state advanced sample by sample (no ROS).

Sample ``k`` is at ``t_k = k dt``.  Step order (the lesson listing's): the lead is advanced with
``a_L(t_k)`` at the start of sample ``k`` (so the lead state observed at ``t_k`` has been
integrated ``k + 1`` times from the scenario's ``x0``, ``v0``); the controller's torque for
``t_k`` is then applied to the ego over ``[t_k, t_k+1]`` with the gain, grade and road load of
``t_k``.  :meth:`WorldSim.observe` gives what the sensors see at ``t_k``, including the
acceleration realised over the previous interval.

The state is held in arrays of ``batch_shape``, so one object can simulate many copies of a
scenario, or the members of a batch scenario (:mod:`vehicle_sim.families`: one world per
member, each with its own lead motion, road, load, lead change and faults; ``dt`` and the
duration shared); the nodes use ``batch_shape=()``.

A platoon (``platoon=True``, ``batch_shape=(n,)``): member 0 follows the scenario's lead and
member ``i`` follows member ``i - 1``: its lead is that vehicle (position and speed at the same
sample, its length ``lead_length_m``), so the members are one string of followers, each with
its own powertrain, load and road from the batch scenario, instead of n separate worlds.

The road: the tyres carry the driveline's force only up to the road's friction
(:func:`vehicle_sim.dynamics.tyre_acceleration`, the scenario's ``road.friction`` profile and
``powertrain.drive_axle_load_share``); the observation reports the friction and how much of it
the last interval used.  The lead drives on the same road: its acceleration profile is
limited to what the road carries at each sample (:func:`acc_common.road.accel_range`).

Collisions: after every step the bumper gap ``x_lead - x_ego - L`` (``L`` the lead's length) is
checked; at contact (gap <= 0) the time and the relative speed ``v_ego - v_lead`` are kept, the
ego is put at the contact point with the lead's speed (no driving through the lead) and stays
there, and a drive of one vehicle is over (:attr:`WorldSim.finished`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from acc_common import elementwise as ew
from acc_common.types import Real

from acc_common.road import TyreLimits, accel_range, tyre_limits
from vehicle_sim.dynamics import (ego_acceleration, ego_step, friction_utilisation, lead_step,
                                  tyre_acceleration)
from vehicle_sim.scenario import Scenario
from vehicle_sim.sensors import Actuator, Measurement, Sensors


class Observation(NamedTuple):
    """What the world looks like at sample ``k`` (true values; sensors add nothing yet)."""

    k: int
    stamp_ns: int
    t: float
    x_lead: np.ndarray
    v_lead: np.ndarray
    x_ego: np.ndarray
    v_ego: np.ndarray
    accel_ego: np.ndarray  #: acceleration realised over [t_k-1, t_k] (0 at k = 0)
    grade_rad: np.ndarray  #: road grade at t_k (uphill positive)
    gain: np.ndarray       #: true propulsion gain b(t_k) [m/s^2 per N m]
    lead_accel: np.ndarray  #: lead acceleration used for the lead's latest step [m/s^2]
    gear: np.ndarray       #: gear engaged for the interval [t_k, t_k+1] (1 without gearbox)
    mass_kg: np.ndarray    #: true mass incl. payload (NaN without gearbox) [kg]
    torque_applied: np.ndarray  #: torque the actuator applied over [t_k-1, t_k] [N m]
    a1_per_s: np.ndarray   #: true road-load coefficients at t_k (a1, a2 scale with 1/m)
    a2_per_m: np.ndarray
    gap_m: np.ndarray      #: true bumper gap x_lead - x_ego - L [m]
    collision_speed_mps: np.ndarray  #: relative speed at contact; NaN while there was none
    friction: np.ndarray   #: tyre-road friction coefficient at t_k [-]
    friction_used: np.ndarray  #: share of the grip the tyres used over [t_k-1, t_k] (1: ABS
    #: or traction control acting; 0 at k = 0) [-]
    #: the command the powertrain accepted for [t_k-1, t_k]: within its range, before its
    #: dynamics (dead time, lag, quantisation), so a slow actuator is not an override [N m]
    torque_accepted: Real = 0.0


class _Conditions(NamedTuple):
    """What the road and the powertrain are at one sample (evaluated once per sample)."""

    grade_rad: Real
    gain: Real
    mass_kg: Real
    a0: Real
    a1: Real
    a2: Real
    friction: Real
    tyres: TyreLimits  #: what the road carries at this sample


class WorldSim:
    """Lead and ego of one scenario, advanced one sample per :meth:`advance`."""

    def __init__(self, scenario: Scenario, batch_shape: tuple | None = None,
                 platoon: bool = False) -> None:
        """``batch_shape``: copies of the scenario (default: one per member of a batch
        scenario, else one world); it must hold the scenario's own batch shape.  ``platoon``:
        the members are a string, each following the one before (see the module notes)."""
        self.scenario = scenario
        self.platoon = platoon
        if batch_shape is None:
            batch_shape = scenario.batch_shape
        if np.broadcast_shapes(batch_shape, scenario.batch_shape) != tuple(batch_shape):
            raise ValueError(f'batch_shape {batch_shape} does not hold the scenario\'s '
                             f'{scenario.batch_shape} members')
        self.batch_shape = tuple(batch_shape)
        if platoon and (len(self.batch_shape) != 1 or scenario.cut_in is not None):
            raise ValueError('a platoon is one string of vehicles: batch_shape (n,), and no '
                             'lead change (cut_in) in its scenario')
        cut = scenario.cut_in
        #: the sample of the lead change per member (None without one)
        self.lead_change_k = (None if cut is None
                              else np.rint(np.asarray(cut.at_s) / scenario.dt_s))
        self.reset()

    def reset(self) -> None:
        sc = self.scenario
        if self.batch_shape == ():  # one vehicle: plain floats, no numpy call per operation
            full: Any = float
        else:
            full = lambda value: np.full(self.batch_shape, value, dtype=float)  # noqa: E731
        self.k = 0
        self.x_lead, self.v_lead = full(sc.lead_x0_m), full(sc.lead_v0_mps)
        self.x_ego, self.v_ego = full(sc.ego_x0_m), full(sc.ego_v0_mps)
        self.accel_ego = full(0.0)
        self.torque_applied = full(0.0)
        self.torque_accepted = full(0.0)
        self.friction_used = full(0.0)
        self.lead_length = full(sc.lead_length_m)
        self.collision_t = full(np.nan)       #: time of contact [s] (NaN: none)
        self.collision_speed = full(np.nan)   #: v_ego - v_lead at contact [m/s]
        self.sensors = Sensors(sc.fault_models, sc.dt_s, self.batch_shape)
        self.actuator = Actuator(sc.fault_models.actuator, sc.dt_s, self.batch_shape,
                                 sc.torque_min_nm)
        self._measured: tuple[int, Measurement] | None = None
        box = sc.gearbox
        self.gear = (box.initial_gear(self.v_ego) if box is not None
                     else np.ones(self.batch_shape, dtype=int))
        self._advance_lead()
        self._here = self._conditions()

    @property
    def t(self) -> float:
        """Sim time of the current sample, ``k dt`` (the listing's ``index * dt``)."""
        return self.k * self.scenario.dt_s

    @property
    def collided(self) -> Real:
        """Which vehicles have touched their lead."""
        return ew.isfinite(self.collision_t)

    @property
    def finished(self) -> bool:
        """True once every control sample has been applied, or every vehicle has collided
        (the final state is observable)."""
        return self.k >= self.scenario.sample_count or ew.all_of(self.collided)

    def _advance_lead(self) -> None:
        sc = self.scenario
        cut = sc.cut_in
        if cut is not None and np.any(self.k == self.lead_change_k):  # a new lead (per member)
            now = np.broadcast_to(self.k == self.lead_change_k, self.batch_shape)
            bumper_gap = self.x_lead - self.x_ego - cut.vehicle_length_m
            self.x_lead = np.where(now, self.x_ego + cut.vehicle_length_m
                                   + cut.gap_fraction * bumper_gap, self.x_lead)
            self.v_lead = np.where(now, cut.v_mps, self.v_lead)
            self.lead_length = np.where(now, cut.vehicle_length_m, self.lead_length)
        # the lead is on the same road: it brakes and accelerates no harder than it carries
        grade = sc.grade(self.t)
        lo, hi = accel_range(tyre_limits(sc.friction(self.t), grade, sc.gravity_mps2,
                                         sc.drive_axle_load_share), grade, sc.gravity_mps2)
        self.lead_accel = ew.clip(sc.lead_accel(self.t), lo, hi)
        self.x_lead, self.v_lead = lead_step(self.x_lead, self.v_lead, self.lead_accel, sc.dt_s,
                                             sc.lead_v_min_mps)
        if self.platoon:  # each follower's lead is the vehicle ahead, at this sample
            self.x_lead = np.concatenate([self.x_lead[:1], self.x_ego[:-1]])
            self.v_lead = np.concatenate([self.v_lead[:1], self.v_ego[:-1]])
            self.lead_accel = np.concatenate([np.broadcast_to(self.lead_accel,
                                                              self.batch_shape)[:1],
                                              self.accel_ego[:-1]])

    def _conditions(self) -> _Conditions:
        """Grade, gain and road load of the current sample, for the engaged gear.

        Without a gearbox the gain is the scenario's profile and the mass unknown (NaN); with
        one, ``m = m_unladen + payload(t)`` and ``b = eta i_g / (m R_w)``, and the speed
        dependent road-load forces are fixed, so a1, a2 scale with ``m_unladen / m`` (a0 =
        g C_r does not depend on mass).
        """
        sc = self.scenario
        t = self.t
        grade, friction = sc.grade(t), sc.friction(t)
        tyres = tyre_limits(friction, grade, sc.gravity_mps2, sc.drive_axle_load_share)
        if sc.gearbox is None:
            assert sc.gain is not None  # a powertrain without a gearbox has a gain profile
            return _Conditions(grade, sc.gain(t), np.nan, sc.a0_mps2, sc.a1_per_s,
                               sc.a2_per_m, friction, tyres)
        mass = sc.mass_kg + sc.payload_kg(t)
        scale = sc.mass_kg / mass
        return _Conditions(grade, sc.gearbox.gain(self.gear, mass), mass, sc.a0_mps2,
                           sc.a1_per_s * scale, sc.a2_per_m * scale, friction, tyres)

    def observe(self) -> Observation:
        sc = self.scenario
        here = self._here
        return Observation(self.k, self.k * sc.dt_ns, self.t, self.x_lead, self.v_lead,
                           self.x_ego, self.v_ego, self.accel_ego, here.grade_rad, here.gain,
                           self.lead_accel, self.gear, here.mass_kg, self.torque_applied,
                           here.a1, here.a2, self.x_lead - self.x_ego - self.lead_length,
                           self.collision_speed, here.friction, self.friction_used,
                           self.torque_accepted)

    def measure(self) -> Measurement:
        """What the sensors report at the current sample (the scenario's sensor faults on the
        true state; the truth without them).  The sensors advance once per sample: asked
        again for the same sample, the same measurement."""
        if self._measured is None or self._measured[0] != self.k:
            obs = self.observe()
            self._measured = (self.k, self.sensors.measure(obs.t, obs.x_lead, obs.v_lead,
                                                           obs.x_ego, obs.v_ego,
                                                           obs.accel_ego, obs.friction))
        return self._measured[1]

    def holding_torque(self) -> Real:
        """The torque that keeps the ego's speed over the next interval: it cancels the true
        road load, grade and disturbance of the current sample [N m] (an oracle: it knows the
        true gain and mass; on a road that cannot carry it, the tyres give what they can)."""
        sc = self.scenario
        here = self._here
        v = self.v_ego
        load = (here.a0 + here.a1 * v + here.a2 * v * v
                + sc.gravity_mps2 * np.sin(here.grade_rad) - sc.disturbance(self.t))
        return load / here.gain

    def advance(self, torque: Real) -> None:
        """Apply ``torque`` [N m] over ``[t_k, t_k+1]`` and move to sample ``k + 1``."""
        if self.finished:
            raise RuntimeError(f'scenario {self.scenario.name!r} is over '
                               f'({self.scenario.sample_count} samples applied)')
        sc = self.scenario
        here = self._here
        # the actuator: its dynamics (scenario faults), then its range
        self.torque_accepted = ew.clip(torque, sc.torque_min_nm, sc.torque_max_nm)
        torque = ew.clip(self.actuator.apply(torque), sc.torque_min_nm, sc.torque_max_nm)
        disturbance = sc.disturbance(self.t)
        tyre = tyre_acceleration(here.gain * torque, here.tyres)
        accel = ego_acceleration(tyre, self.v_ego, here.grade_rad, here.a0, here.a1, here.a2,
                                 sc.gravity_mps2, disturbance)
        road = accel - tyre  # load, grade, disturbance
        self.x_ego, self.v_ego, self.accel_ego = ego_step(self.x_ego, self.v_ego, accel, sc.dt_s)
        # the force the tyres passed: all of it moving, what held the car once it stood
        self.friction_used = ew.clip(friction_utilisation(self.accel_ego - road, here.tyres),
                                     0.0, 1.0)
        self.torque_applied = torque
        before = self.gear
        if sc.gearbox is not None:  # the schedule picks the gear of the next interval
            self.gear = sc.gearbox.shift(self.gear, self.v_ego)
        self.k += 1
        self._advance_lead()
        self._contact()
        self._here = self._conditions()
        if sc.gearbox is not None and np.any(self.gear != before):
            # the brakes act at the wheels: braking torque in flight keeps its wheel torque
            self.actuator.rescale_braking(ew.where(self.gear != before,
                                                   here.gain / self._here.gain, 1.0))

    def _contact(self) -> None:
        """Detect contact with the lead; a vehicle that touched it stays at the contact point
        and moves with the lead from then on."""
        gap = self.x_lead - self.x_ego - self.lead_length
        new = ew.logical_and(gap <= 0.0, ew.logical_not(self.collided))
        if ew.any_of(new):
            self.collision_t = ew.where(new, self.t, self.collision_t)
            self.collision_speed = ew.where(new, self.v_ego - self.v_lead,
                                            self.collision_speed)
        stuck = self.collided
        if ew.any_of(stuck):
            self.x_ego = ew.where(stuck, self.x_lead - self.lead_length, self.x_ego)
            self.v_ego = ew.where(stuck, self.v_lead, self.v_ego)
