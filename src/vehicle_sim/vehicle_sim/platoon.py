"""A platoon from a scenario: its lead, and ``n`` followers in a string (no ROS).

Follower 1 is the scenario's ego; each further follower starts at the ego's speed, the same
bumper gap behind the one ahead as the ego has behind the lead.  The result is a batch scenario
of ``n`` members that :class:`vehicle_sim.plant.WorldSim` runs with ``platoon=True`` (member
``i`` follows member ``i - 1``): the simulator node's ``platoon_vehicles`` and the offline
platoon of ``acc_studies.platoon`` both build it here.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from acc_common.config import ConfigError

#: Most followers a platoon may have.
MAX_VEHICLES = 100


#: Keys of a scenario's ``platoon:`` section.
SECTION = {'vehicles', 'followers'}


def platoon_section(base: Mapping[str, Any]) -> tuple[int, list[dict]]:
    """``(vehicles, followers)`` of a scenario's ``platoon:`` section (``(0, [])`` without one).

    ``followers`` is a list, follower 1 first, of mappings from a number of the scenario by its
    dotted path (``powertrain.payload_kg``, ``road.a0_mps2``, ``powertrain.gain``, ...) or
    ``gap_m`` (the bumper gap to the vehicle ahead at the start) to that follower's value; a
    follower not listed, or a number not named, keeps the scenario's.
    """
    section = base.get('platoon')
    if section is None:
        return 0, []
    if not isinstance(section, Mapping) or set(section) - SECTION:
        raise ConfigError(f'platoon: a mapping with {sorted(SECTION)}, got {section!r}')
    n = section.get('vehicles')
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f'platoon.vehicles: a whole number 1 to {MAX_VEHICLES}, got {n!r}')
    followers = section.get('followers', []) or []
    if not isinstance(followers, list) or len(followers) > n or not all(
            isinstance(f, Mapping) for f in followers):
        raise ConfigError(f'platoon.followers: a list of at most {n} mappings (one per '
                          'follower, from the first)')
    return n, [dict(f) for f in followers]


def _number_at(data: Mapping[str, Any], path: str) -> float:
    node: Any = data
    for key in path.split('.'):
        if not isinstance(node, Mapping) or key not in node:
            raise ConfigError(f'platoon.followers: {path!r} is not a number of the scenario')
        node = node[key]
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        raise ConfigError(f'platoon.followers: {path!r} is not one number in the scenario '
                          f'(got {node!r}); a follower may change numbers only')
    return float(node)


def platoon_dict(base: Mapping[str, Any], n: int,
                 gain_factors: Sequence[float] | None = None) -> dict:
    """The scenario mapping of ``base`` (one lead, one ego) as a platoon of ``n`` followers,
    with the followers' own values of its ``platoon:`` section (:func:`platoon_section`).

    ``gain_factors``: follower ``i``'s propulsion gain is the base's times the ``i``-th factor
    (heterogeneous vehicles; a base with a gain profile, not a gearbox).
    """
    if not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f'platoon: {n} followers; 1 to {MAX_VEHICLES}')
    _, followers = platoon_section(base)
    data = copy.deepcopy(dict(base))
    data.pop('platoon', None)
    gaps = None
    paths = sorted({path for f in followers for path in f})
    for path in paths:
        if path in ('ego.x0_m', 'lead.x0_m'):
            raise ConfigError(f'platoon.followers: {path!r} is set by the string; give gap_m')
        values = []
        for i in range(n):
            value = followers[i].get(path) if i < len(followers) else None
            if value is None:
                value = (float(base['lead']['x0_m']) - float(base.get('ego', {}).get(
                    'x0_m', 0.0)) - float(base['lead'].get('length_m', 4.8))
                         if path == 'gap_m' else _number_at(base, path))
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f'platoon.followers[{i}].{path}: a number, got {value!r}')
            values.append(float(value))
        if path == 'gap_m':
            gaps = np.array(values)
            continue
        from vehicle_sim.families import _set_path
        _set_path(data, path, np.array(values))
    lead, ego = dict(data.get('lead', {})), dict(data.get('ego', {}))
    if 'cut_in' in lead or 'cut_out' in lead:
        raise ConfigError('platoon: a lead change (cut_in/cut_out) does not fit a string')
    for key, value in (('lead.x0_m', lead.get('x0_m')), ('ego.x0_m', ego.get('x0_m', 0.0))):
        if isinstance(value, (list, np.ndarray)):
            raise ConfigError(f'platoon: {key} must be one number')
    length = float(lead.get('length_m', 4.8))
    x0 = float(ego.get('x0_m', 0.0))
    pitch = float(lead['x0_m']) - x0  # lead to ego, bumper gap plus the lead's length
    if gaps is None:
        ego['x0_m'] = x0 - np.arange(n) * pitch
    else:  # follower i at its own gap behind follower i-1 (follower 1: behind the lead)
        if np.any(gaps <= 0):
            raise ConfigError(f'platoon.followers: gap_m must be positive, got {gaps.tolist()}')
        ego['x0_m'] = float(lead['x0_m']) - np.cumsum(gaps + length)
    lead['length_m'] = length
    data['lead'], data['ego'] = lead, ego
    if gain_factors is not None:
        factors = np.asarray(gain_factors, dtype=float)
        if factors.shape != (n,):
            raise ConfigError(f'platoon: {factors.size} gain factors for {n} followers')
        powertrain = dict(data.get('powertrain', {}))
        gain = powertrain.get('gain')
        initial = gain.get('initial') if isinstance(gain, dict) else gain
        if not isinstance(initial, (int, float)) or (isinstance(gain, dict)
                                                     and gain.get('steps')):
            raise ConfigError('platoon: gain factors need a base with one constant gain')
        powertrain['gain'] = {'type': 'steps', 'initial': float(initial) * factors,
                              'steps': []}
        data['powertrain'] = powertrain
    data['name'] = f'{data.get("name", "scenario")}_platoon_{n}'
    return data


def section_vehicles(name_or_file: str) -> int:
    """Followers the scenario's ``platoon:`` section asks for (0: none, or no such file: the
    scenario loader says what is wrong with it)."""
    import yaml

    from vehicle_sim.scenario import scenario_path
    try:
        data = yaml.safe_load(Path(scenario_path(name_or_file)).read_text(encoding='utf-8'))
    except (ConfigError, OSError, ValueError, yaml.YAMLError):  # ValueError: not UTF-8
        return 0
    return platoon_section(data)[0] if isinstance(data, Mapping) else 0


def load_platoon(name_or_file: str, n: int = 0) -> Any:
    """The shipped scenario (or YAML file) ``name_or_file`` as a platoon of ``n`` followers
    (0: as many as its ``platoon:`` section says)."""
    import yaml

    from vehicle_sim.scenario import scenario_from_dict, scenario_path
    path = scenario_path(name_or_file)
    try:
        data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f'{path}: {err}') from err
    if not isinstance(data, Mapping):
        raise ConfigError(f'{path}: a scenario must be a mapping')
    if n == 0:
        n = platoon_section(data)[0]
        if n == 0:
            raise ConfigError(f'{path}: no platoon section, and no number of followers given')
    return scenario_from_dict(platoon_dict(data, n), path)
