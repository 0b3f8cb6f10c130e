"""Scenario families: parametrised templates of the situations a verification campaign sweeps.

A family turns a few named parameters into a scenario mapping on top of a *base* scenario (the
vehicle, its powertrain and the road come from the base; the family writes the lead's motion,
the initial state and what it is about).  Parameters are numbers for one drive, or arrays of
shape ``(n,)`` for a batch scenario of n different drives (:func:`batch_scenario`), which the
plant and the whole stack simulate at once.  Member ``i`` of a batch is exactly the scenario
built from the ``i``-th values (:func:`member_dict`, a YAML mapping that ``acc-run`` replays).

The families (in the spirit of Euro NCAP's car-to-car rear tests and UN R157's cut-in and
cut-out cases; the lateral motion reduced to the moment the new lead appears):

``lead_braking``   CCRb: both at ``speed_mps`` with a bumper gap of ``headway_s`` seconds; at
                   ``brake_at_s`` the lead brakes at ``decel_mps2`` to a standstill.
``approach``       CCRm / CCRs: the ego at ``speed_mps`` comes up on a lead at the constant
                   ``lead_speed_mps`` (0: stationary) from ``gap_m``.
``cut_in``         at ``at_s`` a vehicle cuts in at ``gap_fraction`` of the gap, slower than the
                   ego by ``relative_speed_mps``.
``cut_out``        at ``at_s`` the lead changes lanes and reveals a vehicle ``gap_fraction``
                   times the gap ahead at ``revealed_speed_mps`` (0: stopped).
``stop_and_go``    the lead brakes at ``decel_mps2`` to a stop, waits ``stop_s``, accelerates
                   back at ``accel_mps2``, ``cycles`` times.
``grade_step``     cruise behind a steady lead; at ``at_s`` the grade steps to ``grade_rad``.
``payload_step``   at ``at_s`` the payload steps to ``payload_kg`` (a gearbox base).
``gain_step``      at ``at_s`` the propulsion gain steps by ``gain_ratio`` (a base with a gain
                   profile, no gearbox).
``friction_step``  CCRb on a road whose friction steps from ``friction_before`` to
                   ``friction`` at ``at_s`` (a wet patch, ice), while the lead brakes.

Every family also takes *overrides*: any number of the scenario by its dotted path
(``road.grade_rad``, ``powertrain.payload_kg``, ``sensors.lead_position.noise_std``,
``actuator.lag_s``, ``sensors.seed``, ...), so each family combines with the fault models.  A
dropout, a list in the scenario, is two numbers here: ``sensors.<signal>.dropout_at_s`` and
``sensors.<signal>.dropout_s`` (when the signal freezes and for how long) add the interval
``[at, at + duration]`` to the signal's ``dropouts``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from acc_common.config import ConfigError
from vehicle_sim.scenario import Scenario, scenario_from_dict


@dataclass(frozen=True)
class FamilyParameter:
    """A parameter of a family: its admissible range and default."""

    name: str
    lo: float
    hi: float
    default: float
    description: str
    shared: bool = False  #: one value for every member of a batch (it shapes the scenario)


@dataclass(frozen=True)
class Family:
    name: str
    description: str
    parameters: tuple
    build: Callable[[dict, dict], None]  #: writes the family into a scenario mapping

    def parameter(self, name: str) -> FamilyParameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)


def _gap_ahead(data: dict, bumper_gap: Any) -> Any:
    """The lead's x0 for a bumper gap ahead of the ego."""
    return data['ego'].get('x0_m', 0.0) + data['lead'].get('length_m', 4.8) + bumper_gap


def _lead_braking(data: dict, p: dict) -> None:
    _steady(data, p)
    data['lead']['accel_mps2'] = {'type': 'piecewise', 'default': 0.0, 'segments': [
        [p['brake_at_s'], np.maximum(p['brake_at_s'], data['duration_s']) + 1.0,
         -p['decel_mps2']]]}


def _approach(data: dict, p: dict) -> None:
    data['ego']['v0_mps'] = p['speed_mps']
    data['lead']['v0_mps'] = p['lead_speed_mps']
    data['lead']['x0_m'] = _gap_ahead(data, p['gap_m'])
    data['lead']['v_min_mps'] = 0.0
    data['lead']['accel_mps2'] = 0.0


def _steady(data: dict, p: dict) -> None:
    v = p['speed_mps']
    data['ego']['v0_mps'] = data['lead']['v0_mps'] = v
    data['lead']['x0_m'] = _gap_ahead(data, np.maximum(p['headway_s'] * v, 2.0))
    data['lead']['v_min_mps'] = 0.0
    data['lead']['accel_mps2'] = 0.0


def _cut_in(data: dict, p: dict) -> None:
    _steady(data, p)
    data['lead']['cut_in'] = {'at_s': p['at_s'], 'gap_fraction': p['gap_fraction'],
                              'v_mps': np.maximum(p['speed_mps'] - p['relative_speed_mps'],
                                                  0.0)}


def _cut_out(data: dict, p: dict) -> None:
    _steady(data, p)
    data['lead']['cut_out'] = {'at_s': p['at_s'], 'gap_fraction': p['gap_fraction'],
                               'v_mps': p['revealed_speed_mps']}


def _stop_and_go(data: dict, p: dict) -> None:
    _steady(data, p)
    v, decel, accel, stop = p['speed_mps'], p['decel_mps2'], p['accel_mps2'], p['stop_s']
    segments, t = [], p['start_s']
    for _ in range(int(p['cycles'])):
        braking = v / decel  # it keeps braking at rest (held at 0) till it drives off
        t_off = t + braking + stop
        segments.append([t, t_off, -decel])
        t = t_off
        segments.append([t, t + v / accel, accel])
        t = t + v / accel + 5.0
    data['lead']['accel_mps2'] = {'type': 'piecewise', 'default': 0.0, 'segments': segments}


def _grade_step(data: dict, p: dict) -> None:
    _steady(data, p)
    data['road']['grade_rad'] = {'type': 'steps', 'initial': 0.0,
                                 'steps': [[p['at_s'], p['grade_rad']]]}


def _payload_step(data: dict, p: dict) -> None:
    _steady(data, p)
    if 'gear_ratios' not in data['powertrain']:
        raise ConfigError('family payload_step needs a base with a gearbox (mass and payload)')
    data['powertrain']['payload_kg'] = {'type': 'steps', 'initial': p['payload_before_kg'],
                                        'steps': [[p['at_s'], p['payload_kg']]]}


def _gain_step(data: dict, p: dict) -> None:
    _steady(data, p)
    gain = data['powertrain'].get('gain')
    if gain is None:
        raise ConfigError('family gain_step needs a base whose powertrain has a gain '
                          '(no gearbox): the reference scenario, say')
    if isinstance(gain, Mapping):  # the gain the base starts with
        gain = gain.get('value', gain.get('initial'))
        if gain is None:
            raise ConfigError('family gain_step needs a base gain that is a number, a constant '
                              'or steps (it starts from their initial value)')
    gain = float(gain)
    data['powertrain']['gain'] = {'type': 'steps', 'initial': gain,
                                  'steps': [[p['at_s'], gain * p['gain_ratio']]]}


def _friction_step(data: dict, p: dict) -> None:
    _lead_braking(data, p)
    data['road']['friction'] = {'type': 'steps', 'initial': p['friction_before'],
                                'steps': [[p['at_s'], p['friction']]]}


_P = FamilyParameter
_SPEED = _P('speed_mps', 0.5, 40.0, 25.0, 'Initial speed of the ego (and of the lead) [m/s]')
_HEADWAY = _P('headway_s', 0.2, 6.0, 1.7, 'Initial bumper gap over the speed [s] (at least 2 m)')

FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family('lead_braking', 'The lead brakes to a standstill (Euro NCAP CCRb-style)', (
        _SPEED, _HEADWAY,
        _P('decel_mps2', 0.5, 10.0, 6.0, 'Lead deceleration [m/s^2]'),
        _P('brake_at_s', 0.0, 1e4, 5.0, 'When the lead starts braking [s]')), _lead_braking),
    Family('approach', 'Coming up on a slower or stationary lead (CCRm/CCRs-style)', (
        _SPEED, _P('lead_speed_mps', 0.0, 40.0, 10.0, 'Constant lead speed (0: stopped) [m/s]'),
        _P('gap_m', 2.0, 1000.0, 150.0, 'Initial bumper gap [m]')), _approach),
    Family('cut_in', 'A slower vehicle cuts in (UN R157-style)', (
        _SPEED, _HEADWAY, _P('at_s', 0.0, 1e4, 8.0, 'When it cuts in [s]'),
        _P('gap_fraction', 0.05, 1.0, 0.5, 'Its gap over the gap before [-]'),
        _P('relative_speed_mps', -20.0, 40.0, 5.0, 'Ego speed minus its speed [m/s]')),
     _cut_in),
    Family('cut_out', 'The lead cuts out and reveals a slower or stopped vehicle', (
        _SPEED, _HEADWAY, _P('at_s', 0.0, 1e4, 8.0, 'When the lead cuts out [s]'),
        _P('gap_fraction', 1.0, 50.0, 2.0, 'Gap to the revealed vehicle over the gap [-]'),
        _P('revealed_speed_mps', 0.0, 40.0, 0.0, 'Speed of the revealed vehicle [m/s]')),
     _cut_out),
    Family('stop_and_go', 'The lead stops and drives off, again and again', (
        _SPEED, _HEADWAY, _P('decel_mps2', 0.2, 8.0, 2.0, 'Lead braking [m/s^2]'),
        _P('accel_mps2', 0.2, 5.0, 1.0, 'Lead acceleration [m/s^2]'),
        _P('stop_s', 0.0, 120.0, 5.0, 'Time at rest [s]'),
        _P('start_s', 0.0, 1e4, 5.0, 'When the first stop begins [s]'),
        _P('cycles', 1.0, 20.0, 2.0, 'Stops (one number for a whole batch) [-]', True)),
     _stop_and_go),
    Family('grade_step', 'A step in the road grade under steady following', (
        _SPEED, _HEADWAY, _P('at_s', 0.0, 1e4, 10.0, 'When the grade steps [s]'),
        _P('grade_rad', -0.15, 0.15, 0.05, 'Grade after the step (uphill positive) [rad]')),
     _grade_step),
    Family('payload_step', 'A step in the payload (loading on the move, a trailer)', (
        _SPEED, _HEADWAY, _P('at_s', 0.0, 1e4, 10.0, 'When the payload steps [s]'),
        _P('payload_before_kg', 0.0, 1e5, 0.0, 'Payload before the step [kg]'),
        _P('payload_kg', 0.0, 1e5, 12500.0, 'Payload after the step [kg]')), _payload_step),
    Family('gain_step', 'A step in the propulsion gain (a base with a gain profile)', (
        _SPEED, _HEADWAY, _P('at_s', 0.0, 1e4, 10.0, 'When the gain steps [s]'),
        _P('gain_ratio', 0.2, 5.0, 0.5, 'Gain after the step over the gain before [-]')),
     _gain_step),
    Family('friction_step', 'The lead brakes while the road\'s friction steps (a wet patch, ice)',
           (_SPEED, _HEADWAY,
            _P('decel_mps2', 0.5, 10.0, 6.0, 'Lead deceleration (no more than the road '
               'carries) [m/s^2]'),
            _P('brake_at_s', 0.0, 1e4, 5.0, 'When the lead starts braking [s]'),
            _P('at_s', 0.0, 1e4, 5.5, 'When the friction steps [s]'),
            _P('friction_before', 0.05, 1.3, 0.9, 'Friction coefficient before the step [-]'),
            _P('friction', 0.05, 1.3, 0.3, 'Friction coefficient after the step [-]')),
           _friction_step),
)}


def _set_path(data: dict, path: str, value: Any) -> None:
    keys = path.split('.')
    node = data
    for key in keys[:-1]:
        child = node.get(key)
        if child is None:
            child = node[key] = {}
        if not isinstance(child, dict):
            raise ConfigError(f'override {path!r}: {key!r} is not a section of the scenario')
        node = child
    node[keys[-1]] = value


def family_dict(family: str, base: Mapping, values: Mapping[str, Any],
                duration_s: float | None = None, name: str | None = None) -> dict:
    """The scenario mapping of ``family`` on ``base`` for ``values`` (family parameters by name
    and overrides by dotted path; numbers, or arrays of one value per member).  Family
    parameters not given take their defaults."""
    if family not in FAMILIES:
        raise ConfigError(f'unknown family {family!r}: one of {sorted(FAMILIES)}')
    fam = FAMILIES[family]
    names = {p.name for p in fam.parameters}
    data = copy.deepcopy(dict(base))
    for section in ('lead', 'ego', 'road', 'powertrain'):
        data[section] = dict(data.get(section) or {})
    data.pop('faults', None)  # node faults of the base are not part of the family
    data['lead'].pop('cut_in', None)
    data['lead'].pop('cut_out', None)
    if duration_s is not None:
        data['duration_s'] = duration_s
    data['name'] = name or f'{family}'
    data['description'] = f'{fam.description}; family {family} on {base.get("name", "base")}'
    params = {}
    for p in fam.parameters:
        value = values.get(p.name, p.default)
        array = np.asarray(value, dtype=float)
        if np.any(~np.isfinite(array)) or np.any(array < p.lo) or np.any(array > p.hi):
            bad = array[(~np.isfinite(array)) | (array < p.lo) | (array > p.hi)].ravel()[0]
            raise ConfigError(f'family {family}: {p.name}={bad} is outside [{p.lo}, {p.hi}]')
        if p.shared and array.ndim:
            raise ConfigError(f'family {family}: {p.name} shapes the scenario and is shared by '
                              'every member: one number, not one per member')
        params[p.name] = array if array.ndim else float(array)
    fam.build(data, params)
    for path, value in values.items():
        if path in names:
            continue
        if '.' not in path and path not in ('dt_s', 'duration_s', 'gravity_mps2',
                                            'disturbance_mps2'):
            raise ConfigError(f'family {family}: unknown parameter {path!r} (parameters: '
                              f'{sorted(names)}; or a dotted path into the scenario)')
        _set_path(data, path, value)
    _dropouts(data)
    return data


def _dropouts(data: dict) -> None:
    """Turn each signal's ``dropout_at_s`` and ``dropout_s`` into a ``dropouts`` interval."""
    for name, spec in (data.get('sensors') or {}).items():
        if not isinstance(spec, dict) or not {'dropout_at_s', 'dropout_s'} & set(spec):
            continue
        if not {'dropout_at_s', 'dropout_s'} <= set(spec):
            raise ConfigError(f'override sensors.{name}: dropout_at_s and dropout_s go '
                              'together (when the signal freezes, for how long)')
        at, duration = spec.pop('dropout_at_s'), spec.pop('dropout_s')
        if np.any(np.asarray(duration, dtype=float) <= 0.0):
            raise ConfigError(f'override sensors.{name}.dropout_s must be positive')
        spec['dropouts'] = list(spec.get('dropouts') or []) + [[at, at + duration]]


def batch_scenario(family: str, base: Mapping, values: Mapping[str, Any],
                   duration_s: float | None = None, source: str = '<family>') -> Scenario:
    """The batch scenario of ``family`` (one member per element of the arrays in ``values``),
    validated member by member."""
    return scenario_from_dict(family_dict(family, base, values, duration_s), source)


def member_values(values: Mapping[str, Any], i: int) -> dict:
    """The values of member ``i`` (numbers)."""
    out = {}
    for key, value in values.items():
        array = np.asarray(value)
        item = array[i] if array.ndim else array
        out[key] = int(item) if array.dtype.kind in 'iu' else float(item)
    return out


def member_dict(family: str, base: Mapping, values: Mapping[str, Any], i: int,
                duration_s: float | None = None, name: str | None = None) -> dict:
    """Member ``i`` as a plain scenario mapping (numbers and lists: YAML for ``acc-run``)."""
    data = family_dict(family, base, member_values(values, i), duration_s, name)
    return _plain(data)


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
