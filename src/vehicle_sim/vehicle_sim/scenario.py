"""Scenario files: the world a drive happens in (lead motion, road, powertrain, initial state).

A scenario is a YAML file; the shipped ones live in ``vehicle_sim/scenarios/`` and are found by
name (``reference`` is the lesson's drive, every number equal to the section 9 listing).  Any
other path ending in ``.yaml``/``.yml`` is read as a file.  Unknown keys are refused, so a typo
cannot silently fall back to a default.

A *batch* scenario is the same mapping with arrays of shape ``(n,)`` in place of numbers, one
value per member (:mod:`vehicle_sim.families` builds them): every member is validated (an
error names the first bad member), and the plant, the sensors and the profiles then simulate
``n`` different worlds at once.  What shapes the simulation itself is shared and stays a number:
``dt_s``, ``duration_s``, ``gravity_mps2`` and the gearbox's ratios and shift speeds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from acc_common.config import ConfigError, read_yaml
from vehicle_sim.gearbox import Gearbox
from vehicle_sim.profiles import Constant, Profile, profile_from_spec
from vehicle_sim.sensors import FaultModels, fault_models_from_spec

#: Tyre-road friction of a road whose scenario gives none: dry asphalt (docs/safety.md, "The
#: road", has the figures by surface and where they come from).
DRY_FRICTION = 0.9
#: Road friction a scenario may give, per sample (below: no road; above: racing slicks).
FRICTION_RANGE = (0.05, 1.3)
#: The driven axle's share of the normal load when a scenario gives none: a two-axle truck or
#: car driven on one axle (docs/safety.md, "The road").
DRIVE_AXLE_LOAD_SHARE = 0.6

#: What a scenario's ``faults`` may do to a node of the graph (the harness, acc-run, does it).
FAULT_ACTIONS = ('hang', 'kill')


@dataclass(frozen=True)
class Fault:
    """A fault injected into the running graph at sim time ``at_s``.

    ``hang``: the node stops being executed (a controller that hangs or died without its
    process ending: it publishes nothing more).  ``kill``: its process is killed (SIGKILL;
    with a process per node, else the same as ``hang``).
    """

    at_s: float
    node: str
    action: str


@dataclass(frozen=True)
class CutIn:
    """The lead changes at ``at_s``: the new lead is ``gap_fraction`` of the bumper-to-bumper
    gap ahead of the ego, at ``v_mps``.  A cut-in (``lead.cut_in``) puts a vehicle into the gap
    (fraction <= 1); a cut-out (``lead.cut_out``) is the lead changing lanes, which reveals the
    vehicle ahead of it (fraction >= 1), often slower or stopped."""

    at_s: float
    gap_fraction: float
    v_mps: float
    vehicle_length_m: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.  Times in s, lengths in m, speeds in m/s."""

    name: str
    description: str
    dt_s: float
    duration_s: float
    gravity_mps2: float
    lead_x0_m: float
    lead_v0_mps: float
    lead_v_min_mps: float
    lead_accel: Profile
    ego_x0_m: float
    ego_v0_mps: float
    grade: Profile
    a0_mps2: float
    a1_per_s: float
    a2_per_m: float
    gain: Profile | None  #: propulsion gain b(t), when the powertrain has no gearbox
    disturbance: Profile
    source: str = ''
    gearbox: Gearbox | None = None   #: stepped gearbox (then b = eta i_g / (m R_w))
    mass_kg: float = math.nan        #: unladen mass with a gearbox [kg]
    payload_kg: Profile = Constant(0.0)  #: payload on top of mass_kg [kg]
    torque_min_nm: float = -math.inf  #: actuator: strongest braking torque applied [N m]
    torque_max_nm: float = math.inf   #: actuator: largest propulsion torque applied [N m]
    faults: tuple = ()               #: :class:`Fault` events, by time
    cut_in: CutIn | None = None      #: a vehicle cutting in (it becomes the lead)
    lead_length_m: float = 4.8       #: the lead's length: contact at x_lead - x_ego - L <= 0
    #: tyre-road friction coefficient mu(t) of the road (vehicle_sim.dynamics) [-]
    friction: Profile = Constant(DRY_FRICTION)
    #: the driven axle's share of the normal load: propulsion is limited to s mu g cos(alpha)
    drive_axle_load_share: float = DRIVE_AXLE_LOAD_SHARE
    fault_models: FaultModels = FaultModels()  #: sensor and actuator faults (none by default)
    #: ``()`` for one world; ``(n,)`` for a batch scenario of n members (set on validation)
    batch_shape: tuple = ()

    @property
    def sample_count(self) -> int:
        """Control samples ``t_k = k dt``, ``k = 0 .. n-1`` (the listing's ``int(T/dt) + 1``)."""
        # the listing's int(T/dt) + 1, robust to a T/dt one rounding below a whole number (a
        # duration written as k dt, e.g. a sweep member's end at 0.29 s, is 28.999... dt)
        return int(self.duration_s / self.dt_s + 1e-6) + 1

    @property
    def dt_ns(self) -> int:
        """Sample period in integer nanoseconds (stamps are ``k * dt_ns``)."""
        return round(self.dt_s * 1e9)


_TOP = {'name', 'description', 'dt_s', 'duration_s', 'gravity_mps2', 'lead', 'ego', 'road',
        'powertrain', 'disturbance_mps2', 'faults', 'sensors', 'actuator',
        'platoon'}  # the string it makes (vehicle_sim.platoon); a single drive is follower 1
_LEAD = {'x0_m', 'v0_mps', 'v_min_mps', 'accel_mps2', 'cut_in', 'cut_out', 'length_m'}
_EGO = {'x0_m', 'v0_mps'}
_ROAD = {'grade_rad', 'a0_mps2', 'a1_per_s', 'a2_per_m', 'friction'}
_POWERTRAIN = {'gain', 'mass_kg', 'payload_kg', 'wheel_radius_m', 'efficiency', 'gear_ratios',
               'upshift_mps', 'downshift_mps', 'torque_min_nm', 'torque_max_nm',
               'drive_axle_load_share'}
_GEARBOX = _POWERTRAIN - {'gain', 'torque_min_nm', 'torque_max_nm', 'drive_axle_load_share'}


def _section(data: Mapping, key: str, allowed: set, where: str) -> Mapping:
    section = data.get(key, {})
    if not isinstance(section, Mapping):
        raise ConfigError(f'{where}: "{key}" must be a mapping')
    unknown = set(section) - allowed
    if unknown:
        raise ConfigError(f'{where}: unknown keys in "{key}": {sorted(unknown)} '
                          f'(allowed: {sorted(allowed)})')
    return section


def _mapping(data: Mapping, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f'{where}: "{key}" must be a mapping, got {type(value).__name__}')
    return dict(value)


def _num(section: Mapping, key: Any, where: str, lo: float, hi: float,
         default: float | None = None, shared: bool = False) -> Any:
    """A number in ``[lo, hi]``; in a batch scenario an array of them, one per member, unless
    the value is ``shared`` by every member (then an array is refused)."""
    if key not in section:
        if default is None:
            raise ConfigError(f'{where}: missing "{key}"')
        return default
    value = section[key]
    if isinstance(value, np.ndarray):
        if shared:
            raise ConfigError(f'{where}: "{key}" is shared by every member of a batch: '
                              'one number, not an array')
        if value.ndim != 1 or value.dtype.kind not in 'iuf':
            raise ConfigError(f'{where}: "{key}" must be numbers, one per member')
        bad = ~np.isfinite(value) | (value < lo) | (value > hi)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ConfigError(f'{where}: "{key}"={value[i]} of member {i} is outside '
                              f'[{lo}, {hi}]')
        return value.astype(float)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f'{where}: "{key}" must be a finite number, got {value!r}')
    if not lo <= value <= hi:
        raise ConfigError(f'{where}: "{key}"={value} is outside [{lo}, {hi}]')
    return float(value)


def _speeds(section: Mapping, key: str, where: str) -> tuple:
    values = section.get(key, [])
    if not isinstance(values, (list, tuple)):
        raise ConfigError(f'{where}: "{key}" must be a list of numbers')
    return tuple(_num(dict(enumerate(values)), i, f'{where}: {key}', 0.0, 1e3, shared=True)
                 for i in range(len(values)))


def _gearbox(powertrain: Mapping, where: str) -> tuple[Gearbox | None, float, Profile]:
    given = set(powertrain) & _GEARBOX
    if 'gain' in powertrain:
        if given:
            raise ConfigError(f'{where}: "powertrain.gain" excludes the gearbox keys '
                              f'{sorted(given)}: give a gain profile or a gearbox, not both')
        return None, math.nan, Constant(0.0)
    if not given:
        raise ConfigError(f'{where}: "powertrain" needs "gain" or a gearbox '
                          f'({sorted(_GEARBOX)})')
    missing = sorted(_GEARBOX - {'payload_kg', 'upshift_mps', 'downshift_mps'} - given)
    if missing:
        raise ConfigError(f'{where}: the gearbox needs {missing}')
    ratios = powertrain['gear_ratios']
    if not isinstance(ratios, (list, tuple)) or not ratios:
        raise ConfigError(f'{where}: "gear_ratios" must be a non-empty list')
    gearbox = Gearbox(
        ratios=tuple(_num(dict(enumerate(ratios)), i, f'{where}: gear_ratios', 1e-3, 1e3,
                          shared=True) for i in range(len(ratios))),
        upshift_mps=_speeds(powertrain, 'upshift_mps', where),
        downshift_mps=_speeds(powertrain, 'downshift_mps', where),
        efficiency=_num(powertrain, 'efficiency', f'{where}: powertrain', 1e-3, 1.0,
                        shared=True),
        wheel_radius_m=_num(powertrain, 'wheel_radius_m', f'{where}: powertrain', 0.05, 3.0,
                            shared=True))
    mass = _num(powertrain, 'mass_kg', f'{where}: powertrain', 1.0, 1e6)
    payload = profile_from_spec(powertrain.get('payload_kg', 0.0),
                                f'{where}: powertrain.payload_kg')
    return gearbox, mass, payload


def _cut_in(lead: Mapping, where: str) -> CutIn | None:
    if 'cut_in' in lead and 'cut_out' in lead:
        raise ConfigError(f'{where}: "lead" has both cut_in and cut_out: one lead change')
    key = 'cut_out' if 'cut_out' in lead else 'cut_in'
    spec = lead.get(key)
    if spec is None:
        return None
    at = f'{where}: lead.{key}'
    lo, hi = (1.0, 50.0) if key == 'cut_out' else (0.01, 1.0)
    keys = {'at_s', 'gap_fraction', 'v_mps', 'vehicle_length_m'}
    if not isinstance(spec, Mapping) or set(spec) - keys or not {'at_s', 'gap_fraction',
                                                                  'v_mps'} <= set(spec):
        raise ConfigError(f'{at}: expected {sorted(keys)} (vehicle_length_m optional), '
                          f'got {spec!r}')
    return CutIn(_num(spec, 'at_s', at, 0.0, 1e6), _num(spec, 'gap_fraction', at, lo, hi),
                 _num(spec, 'v_mps', at, 0.0, 100.0),
                 _num(spec, 'vehicle_length_m', at, 0.0, 30.0, 4.8))


def _friction(road: Mapping, dt: float, duration: float, where: str) -> Profile:
    """The road's friction profile, checked at every sample of the drive (a profile is free in
    shape, but the plant divides by it)."""
    profile = profile_from_spec(road.get('friction', DRY_FRICTION), f'{where}: road.friction')
    times = np.arange(int(duration / dt) + 1) * dt
    values = np.asarray(profile(times[:, None] if _batched(profile) else times), dtype=float)
    lo, hi = FRICTION_RANGE
    bad = ~np.isfinite(values) | (values < lo) | (values > hi)
    if np.any(bad):
        k = np.argwhere(bad)[0]
        raise ConfigError(f'{where}: road.friction is {values[tuple(k)]} at t = '
                          f'{times[k[0]]:.2f} s' + (f' (member {k[1]})' if len(k) > 1 else '')
                          + f', outside [{lo}, {hi}]')
    return profile


def _batched(profile: Profile) -> bool:
    return bool(_arrays(profile))


def _faults(data: Mapping, where: str) -> tuple:
    items = data.get('faults', [])
    if not isinstance(items, (list, tuple)):
        raise ConfigError(f'{where}: "faults" must be a list')
    out = []
    for i, item in enumerate(items):
        at = f'{where}: faults[{i}]'
        if not isinstance(item, Mapping) or set(item) != {'at_s', 'node', 'action'}:
            raise ConfigError(f'{at}: expected {{at_s, node, action}}, got {item!r}')
        if item['action'] not in FAULT_ACTIONS:
            raise ConfigError(f'{at}: action {item["action"]!r} is not one of {FAULT_ACTIONS}')
        out.append(Fault(_num(item, 'at_s', at, 0.0, 1e6), str(item['node']), item['action']))
    return tuple(sorted(out, key=lambda f: f.at_s))


def scenario_from_dict(data: Mapping[str, Any], source: str = '<dict>') -> Scenario:
    """Validate a scenario mapping (the parsed YAML) and build a :class:`Scenario`."""
    if not isinstance(data, Mapping):
        raise ConfigError(f'{source}: a scenario must be a mapping, got {type(data).__name__}')
    unknown = set(data) - _TOP
    if unknown:
        raise ConfigError(f'{source}: unknown keys {sorted(unknown)} (allowed: {sorted(_TOP)})')
    lead = _section(data, 'lead', _LEAD, source)
    ego = _section(data, 'ego', _EGO, source)
    road = _section(data, 'road', _ROAD, source)
    powertrain = _section(data, 'powertrain', _POWERTRAIN, source)
    dt = _num(data, 'dt_s', source, 1e-4, 1.0, shared=True)
    duration = _num(data, 'duration_s', source, dt, 1e6, shared=True)
    gearbox, mass, payload = _gearbox(powertrain, source)
    scenario = Scenario(
        name=str(data.get('name', Path(source).stem)),
        description=str(data.get('description', '')),
        dt_s=dt,
        duration_s=duration,
        gravity_mps2=_num(data, 'gravity_mps2', source, 9.0, 10.5, 9.81, shared=True),
        lead_x0_m=_num(lead, 'x0_m', f'{source}: lead', -1e6, 1e6),
        lead_v0_mps=_num(lead, 'v0_mps', f'{source}: lead', 0.0, 100.0),
        lead_v_min_mps=_num(lead, 'v_min_mps', f'{source}: lead', 0.0, 100.0, 0.0),
        lead_accel=profile_from_spec(lead.get('accel_mps2', 0.0), f'{source}: lead.accel_mps2'),
        ego_x0_m=_num(ego, 'x0_m', f'{source}: ego', -1e6, 1e6, 0.0),
        ego_v0_mps=_num(ego, 'v0_mps', f'{source}: ego', 0.0, 100.0),
        grade=profile_from_spec(road.get('grade_rad', 0.0), f'{source}: road.grade_rad'),
        a0_mps2=_num(road, 'a0_mps2', f'{source}: road', 0.0, 5.0),
        a1_per_s=_num(road, 'a1_per_s', f'{source}: road', 0.0, 5.0),
        a2_per_m=_num(road, 'a2_per_m', f'{source}: road', 0.0, 1.0),
        gain=(profile_from_spec(powertrain['gain'], f'{source}: powertrain.gain')
              if gearbox is None else None),
        disturbance=profile_from_spec(data.get('disturbance_mps2', Constant(0.0).value),
                                      f'{source}: disturbance_mps2'),
        source=source,
        gearbox=gearbox,
        mass_kg=mass,
        payload_kg=payload,
        torque_min_nm=_num(powertrain, 'torque_min_nm', f'{source}: powertrain', -1e6, 0.0,
                           -math.inf),
        torque_max_nm=_num(powertrain, 'torque_max_nm', f'{source}: powertrain', 0.0, 1e6,
                           math.inf),
        faults=_faults(data, source),
        cut_in=_cut_in(lead, source),
        lead_length_m=_num(lead, 'length_m', f'{source}: lead', 0.0, 30.0, 4.8),
        friction=_friction(road, dt, duration, source),
        drive_axle_load_share=_num(powertrain, 'drive_axle_load_share',
                                   f'{source}: powertrain', 0.05, 1.0, DRIVE_AXLE_LOAD_SHARE),
        fault_models=fault_models_from_spec(_mapping(data, 'sensors', source),
                                            _mapping(data, 'actuator', source), source, _num),
    )
    behind = np.asarray(scenario.lead_x0_m - scenario.lead_length_m <= scenario.ego_x0_m)
    if np.any(behind):
        i = int(np.flatnonzero(behind.ravel())[0])
        member = (lambda x: np.ravel(x)[i] if np.ndim(x) else x)  # noqa: E731
        raise ConfigError(f'{source}: the lead (x0_m={member(scenario.lead_x0_m)}, length_m='
                          f'{member(scenario.lead_length_m)}) must start ahead of the ego '
                          f'(x0_m={member(scenario.ego_x0_m)}) with a positive gap'
                          + (f' (member {i})' if behind.ndim else ''))
    scenario = dataclasses.replace(scenario, batch_shape=_members(scenario, source))
    if abs(scenario.dt_ns - scenario.dt_s * 1e9) > 1e-3:
        raise ConfigError(f'{source}: dt_s={dt} is not a whole number of nanoseconds')
    return scenario


def _arrays(obj: Any) -> list:
    """Every array held by a scenario's values (profiles, lead change, fault models)."""
    if isinstance(obj, np.ndarray):
        return [obj]
    if isinstance(obj, (tuple, list)):
        return [a for item in obj for a in _arrays(item)]
    if isinstance(obj, dict):
        return [a for item in obj.values() for a in _arrays(item)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return [a for f in dataclasses.fields(obj) if f.init and f.name != 'batch_shape'
                for a in _arrays(getattr(obj, f.name))]  # not the profiles' own caches
    return []


def _members(scenario: Scenario, source: str) -> tuple:
    """The batch shape of a scenario: ``()``, or ``(n,)`` when its values are arrays of n."""
    sizes = sorted({a.shape for a in _arrays(scenario)})
    if len(sizes) > 1:
        raise ConfigError(f'{source}: per-member values of different lengths {sizes}')
    return sizes[0] if sizes else ()


def member(scenario: Scenario, i: int) -> Scenario:
    """Member ``i`` of a batch scenario, as a scenario of one world."""
    def pick(obj: Any) -> Any:
        if isinstance(obj, np.ndarray):
            value = obj[i]
            return int(value) if obj.dtype.kind in 'iu' else float(value)
        if isinstance(obj, tuple):
            return tuple(pick(x) for x in obj)
        if isinstance(obj, dict):
            return {k: pick(v) for k, v in obj.items()}
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            return type(obj)(**{f.name: pick(getattr(obj, f.name))
                                for f in dataclasses.fields(obj) if f.init})
        return obj
    if scenario.batch_shape == ():
        return scenario
    return dataclasses.replace(pick(scenario), batch_shape=())


def available_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    folder = resources.files('vehicle_sim') / 'scenarios'
    return sorted(p.name.rsplit('.', 1)[0] for p in folder.iterdir()
                  if p.name.endswith('.yaml'))


def scenario_path(name_or_file: str) -> str:
    """Resolve a shipped scenario name or a file path; raises ConfigError if neither."""
    path = Path(name_or_file)
    if path.suffix in ('.yaml', '.yml') or path.exists():
        if not path.is_file():
            raise ConfigError(f'scenario file {name_or_file!r} does not exist')
        return str(path)
    shipped = resources.files('vehicle_sim') / 'scenarios' / f'{name_or_file}.yaml'
    if not shipped.is_file():
        raise ConfigError(f'unknown scenario {name_or_file!r}: not a file, and not one of '
                          f'{available_scenarios()}')
    return str(shipped)


def load_scenario(name_or_file: str) -> Scenario:
    """Load a shipped scenario by name, or a scenario file by path."""
    path = scenario_path(name_or_file)
    return scenario_from_dict(read_yaml(path, 'scenario'), path)
