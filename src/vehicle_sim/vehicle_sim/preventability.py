"""Was a collision preventable?  A stated physical reference, not the controller's belief.

The reference is a careful driver with an automatic emergency brake, in the spirit of UN R157's
preventability models (a careful driver who perceives a hazard, reacts after a stated time and
then brakes) and of RSS's safe longitudinal distance (a response time, then the vehicle's
braking capability).  It drives the *same* world as the stack: :class:`~vehicle_sim.plant.
WorldSim` with the scenario's lead motion, cut-ins, grade, road load, gearbox, mass and payload,
and the actuator's range; it knows the true vehicle (an oracle), which the stack does not:

1. From the scenario's initial state it holds the ego's initial speed (the torque that cancels
   the true road load and grade, within the actuator's range).
2. A *hazard* is the first sample at which the lead brakes harder than ``hazard_decel_mps2``
   (or than ``hazard_friction_share`` of what the road carries, ``mu g cos(alpha)``: on ice no
   lead can brake at 1 m/s^2), a vehicle cuts in, or the time to collision falls to
   ``hazard_ttc_s``.
3. ``reaction_time_s`` after the hazard it starts braking: the torque ramps linearly from the
   holding torque to the actuator's strongest braking (``torque_min_nm`` of the scenario) over
   ``brake_rise_time_s``, and stays there to a standstill (the gearbox shifts down on the way,
   as it does for the stack).  It brakes on the same road as the stack, with the plant's tyre
   model: the true friction limits it as it limits the stack (a careful driver's stop on ice
   is still a stop on ice; ABS holds the tyres at the limit).

The drive is *preventable* when this reference keeps a positive bumper gap to the end; its
smallest gap is the *reference margin*.  A collision of the stack in a preventable drive is the
worst failure this project can have.  The model does not judge what the stack did before the
hazard (a stack that followed closer or faster than the initial state is still held to it).

Every function broadcasts: the reference's numbers may be arrays (one reference per element),
and the drive runs all of them at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from acc_common.types import Real

from acc_common.config import check_ranges, param
from acc_common.kinematics import ISO15622_JERK_MPS3, iso15622_decel, time_to_collision
from acc_common.road import accel_range, tyre_limits
from vehicle_sim.plant import WorldSim
from vehicle_sim.scenario import Scenario


@dataclass(frozen=True)
class ReferenceDriver:
    """The numbers of the reference (documented in docs/safety.md)."""

    reaction_time_s: float = param(0.5, 'Hazard to the first braking: perception and '
                                   'actuation delay of the reference [s]', 0.0, 5.0)
    brake_rise_time_s: float = param(0.3, 'Time the reference takes from the holding torque to '
                                     'full braking (a linear ramp: the jerk limit of its brake) '
                                     '[s]', 0.0, 5.0)
    hazard_decel_mps2: float = param(1.0, 'A lead braking harder than this is a hazard '
                                     '[m/s^2]', 0.0, 20.0)
    hazard_friction_share: float = param(0.5, '... or harder than this share of what the road '
                                         'carries (mu g cos(alpha)): on ice a lead cannot brake '
                                         'at hazard_decel_mps2 at all [-]', 0.0, 1.0)
    hazard_ttc_s: float = param(4.0, 'A time to collision this short is a hazard [s]',
                                0.0, 60.0)
    comfort_friction_share: float = param(0.75, 'The comfort reference brakes with at most this '
                                          'share of the grip (mu g cos(alpha)): beyond it ABS '
                                          'and ESC act, which is emergency braking on any road '
                                          '(on dry asphalt ISO 15622\'s 3.5 m/s^2 is 40 % of '
                                          'the grip) [-]', 0.1, 1.0)

    def __post_init__(self) -> None:
        check_ranges(self)


class Preventability(NamedTuple):
    """What the reference did in a scenario (arrays of the reference's broadcast shape)."""

    preventable: np.ndarray    #: the reference kept a positive gap to the end
    margin_m: np.ndarray       #: its smallest bumper gap [m] (0 at contact)
    hazard_s: np.ndarray       #: when it perceived the hazard (NaN: none)
    brake_s: np.ndarray        #: when it started braking (NaN: never)
    collision_s: np.ndarray    #: when it touched the lead (NaN: never)

    def as_dict(self) -> dict:
        """JSON-ready figures of a scalar reference (NaN as None)."""
        def number(x: Real) -> float | None:
            value = float(x)
            return value if math.isfinite(value) else None
        return {'preventable': bool(self.preventable), 'reference_margin_m': number(
            self.margin_m), 'reference_hazard_s': number(self.hazard_s),
            'reference_brake_s': number(self.brake_s),
            'reference_collision_s': number(self.collision_s)}


class NotJudgeable(ValueError):
    """The scenario has no finite braking authority, so full braking is not defined."""


def _hazard(obs, driver: ReferenceDriver, scenario: Scenario, cut_k) -> np.ndarray:
    """Per element: a hazard at this sample (the module notes, item 2)."""
    ttc = time_to_collision(obs.gap_m, obs.v_ego, obs.v_lead)
    road = tyre_limits(driver.hazard_friction_share * obs.friction, obs.grade_rad,
                       scenario.gravity_mps2, 1.0).brake_mps2
    return ((obs.lead_accel < -np.minimum(driver.hazard_decel_mps2, road))
            | (ttc <= driver.hazard_ttc_s) | (obs.k == cut_k))


def reference_drive(scenario: Scenario, driver: ReferenceDriver | None = None,
                    reaction_time_s: Real | None = None,
                    brake_rise_time_s: Real | None = None) -> Preventability:
    """Drive ``scenario`` with the reference (see the module notes).

    ``reaction_time_s`` and ``brake_rise_time_s``, when given, replace the driver's numbers
    and may be arrays: the reference then runs once per element (broadcast together).
    """
    driver = driver or ReferenceDriver()
    if not np.all(np.isfinite(scenario.torque_min_nm)):
        raise NotJudgeable(f'scenario {scenario.name!r} has no actuator range '
                           '(powertrain.torque_min_nm): full braking is not defined')
    reaction = np.asarray(driver.reaction_time_s if reaction_time_s is None
                          else reaction_time_s, dtype=float)
    rise = np.asarray(driver.brake_rise_time_s if brake_rise_time_s is None
                      else brake_rise_time_s, dtype=float)
    for name, value in (('reaction_time_s', reaction), ('brake_rise_time_s', rise)):
        if not np.all(np.isfinite(value)) or np.any(value < 0.0):
            raise ValueError(f'{name} must be finite and >= 0, got {value}')
    shape = np.broadcast_shapes(reaction.shape, rise.shape, scenario.batch_shape)
    world = WorldSim(scenario, shape)
    cut_k = world.lead_change_k
    nan = np.full(shape, np.nan)
    hazard, brake, margin = nan.copy(), nan.copy(), np.full(shape, np.inf)
    while True:
        obs = world.observe()
        margin = np.minimum(margin, obs.gap_m)
        hazard = np.where(np.isnan(hazard) & _hazard(obs, driver, scenario, cut_k), obs.t,
                          hazard)
        start = hazard + reaction
        braking = obs.t >= start - 1e-9  # NaN hazard: never
        brake = np.where(np.isnan(brake) & braking, obs.t, brake)
        if world.finished or bool(np.all(braking & (obs.v_ego <= 0.0))):
            break  # at rest behind a lead that never reverses: nothing more can happen
        with np.errstate(divide='ignore', invalid='ignore'):
            share = np.where(rise > 0.0, (obs.t - start) / np.where(rise > 0.0, rise, 1.0),
                             1.0)
        share = np.where(braking, np.clip(share, 0.0, 1.0), 0.0)
        hold = world.holding_torque()
        world.advance((1.0 - share) * hold + share * scenario.torque_min_nm)
    margin = np.maximum(margin, 0.0)
    return Preventability(np.logical_not(world.collided), margin, hazard, brake,
                          np.array(world.collision_t))


def comfort_decel(v: Real) -> Real:
    """The ISO 15622 deceleration limit of an ACC at speed ``v`` [m/s^2]."""
    return iso15622_decel(np.asarray(v, dtype=float))


def comfort_drive(scenario: Scenario, driver: ReferenceDriver | None = None) -> np.ndarray:
    """The smallest bumper gap [m] of a *comfort* reference: the same world, the same hazard
    as :func:`reference_drive`, but braking from the moment the hazard appears (no reaction
    time) within an ACC's envelope (ISO 15622: the deceleration of :func:`comfort_decel`,
    reached at 2.5 m/s^3) and within ``comfort_friction_share`` of the grip (on ice the ISO
    figure is more than the road carries, and braking at the road's limit is ABS braking, an
    emergency, not comfort).  It holds the initial speed before (an oracle torque) and brakes to
    a standstill after, with the plant's tyres and the true road.  Where it keeps 2 m, an
    emergency braking of the stack was not needed (``needless_emergency``): the situation left
    room for ordinary braking, judged on the same plant, not on the controller's belief."""
    driver = driver or ReferenceDriver()
    world = WorldSim(scenario)
    shape = world.batch_shape
    cut_k = world.lead_change_k
    hazard = np.full(shape, np.nan)
    margin = np.full(shape, np.inf)
    while True:
        obs = world.observe()
        margin = np.minimum(margin, obs.gap_m)
        hazard = np.where(np.isnan(hazard) & _hazard(obs, driver, scenario, cut_k), obs.t,
                          hazard)
        braking = obs.t >= hazard - 1e-9
        if world.finished or bool(np.all(braking & (obs.v_ego <= 0.0))):
            break
        ramp = np.where(braking, np.minimum(ISO15622_JERK_MPS3 * (obs.t - hazard), 1.0e9), 0.0)
        grip = tyre_limits(driver.comfort_friction_share * obs.friction, obs.grade_rad,
                           scenario.gravity_mps2, 1.0)
        most = -accel_range(grip, obs.grade_rad, scenario.gravity_mps2)[0]
        decel = np.minimum(np.minimum(ramp, comfort_decel(obs.v_ego)), most)
        world.advance(world.holding_torque() - decel / obs.gain)
    return np.maximum(margin, 0.0)


def judge(scenario: Scenario, driver: ReferenceDriver | None = None) -> dict:
    """The preventability figures of a drive for its summary (``metrics.json``): whether the
    reference avoids the collision and the margin it keeps; ``preventable`` None, with the
    reason, when the scenario cannot be judged (no finite braking authority)."""
    try:
        return reference_drive(scenario, driver).as_dict()
    except NotJudgeable as err:
        return {'preventable': None, 'reference_margin_m': None, 'preventability_note': str(err)}


def collision_line(collision: dict, figures: dict) -> str:
    """One line for a collision: when, how fast, and whether the reference would have
    avoided it."""
    text = (f'COLLISION at t = {collision["t_s"]:.2f} s, relative speed '
            f'{collision["relative_speed_mps"]:.2f} m/s')
    if figures.get('preventable'):
        text += (f' in a preventable drive (the reference stops with '
                 f'{figures["reference_margin_m"]:.2f} m to spare)')
    elif figures.get('preventable') is False:
        text += ' (not preventable: the reference collides too)'
    return text
