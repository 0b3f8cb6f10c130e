"""A platoon from a scenario: its lead, and ``n`` followers in a string (no ROS).

Follower 1 is the scenario's ego; each further follower starts at the ego's speed, the same
bumper gap behind the one ahead as the ego has behind the lead.  The result is a batch scenario
of ``n`` members that :class:`vehicle_sim.plant.WorldSim` runs with ``platoon=True`` (member
``i`` follows member ``i - 1``): the simulator node's ``platoon_vehicles`` and the offline
platoon of ``acc_bringup.platoon`` both build it here.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from acc_common.config import ConfigError

#: Most followers a platoon may have.
MAX_VEHICLES = 100


def platoon_dict(base: Mapping[str, Any], n: int,
                 gain_factors: Sequence[float] | None = None) -> dict:
    """The scenario mapping of ``base`` (one lead, one ego) as a platoon of ``n`` followers.

    ``gain_factors``: follower ``i``'s propulsion gain is the base's times the ``i``-th factor
    (heterogeneous vehicles; a base with a gain profile, not a gearbox).
    """
    if not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f'platoon: {n} followers; 1 to {MAX_VEHICLES}')
    data = copy.deepcopy(dict(base))
    lead, ego = dict(data.get('lead', {})), dict(data.get('ego', {}))
    if 'cut_in' in lead or 'cut_out' in lead:
        raise ConfigError('platoon: a lead change (cut_in/cut_out) does not fit a string')
    for key, value in (('lead.x0_m', lead.get('x0_m')), ('ego.x0_m', ego.get('x0_m', 0.0))):
        if isinstance(value, (list, np.ndarray)):
            raise ConfigError(f'platoon: {key} must be one number')
    length = float(lead.get('length_m', 4.8))
    x0 = float(ego.get('x0_m', 0.0))
    pitch = float(lead['x0_m']) - x0  # lead to ego, bumper gap plus the lead's length
    ego['x0_m'] = x0 - np.arange(n) * pitch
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


def load_platoon(name_or_file: str, n: int) -> Any:
    """The shipped scenario (or YAML file) ``name_or_file`` as a platoon of ``n`` followers."""
    import yaml

    from vehicle_sim.scenario import scenario_from_dict, scenario_path
    path = scenario_path(name_or_file)
    try:
        data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f'{path}: {err}') from err
    if not isinstance(data, Mapping):
        raise ConfigError(f'{path}: a scenario must be a mapping')
    return scenario_from_dict(platoon_dict(data, n), path)
