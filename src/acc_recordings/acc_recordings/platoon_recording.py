"""A platoon's recording read back: each car's series (its ``/car<i>/`` channels), the string
of cars as :class:`acc_studies.platoon.StringDrive`, and the figures and plots of its
amplification (what ``acc-analyze`` prints for a platoon's recording, and
``python -m acc_bringup.platoon_graph`` after a drive)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np


def is_platoon_recording(path: str | Path) -> bool:
    """Whether the recording holds a platoon (``/car<i>/`` channels of the graph's topics);
    False for anything that is not a readable recording (its reader says why)."""
    import re

    from mcap.reader import make_reader

    from acc_common.graph_topics import graph_topic
    from acc_recordings.recording import mcap_path
    try:
        with open(mcap_path(path), 'rb') as handle:
            summary = make_reader(handle).get_summary()
    except Exception:  # noqa: BLE001 - not a recording: the single-vehicle reader reports it
        return False
    if summary is None:
        return False
    return any(re.match(r'^/car\d+/', ch.topic) and graph_topic(ch.topic)
               for ch in summary.channels.values())


def series_of_recording(path: str | Path) -> list[dict[str, np.ndarray]]:
    """Each car's series from a platoon's recording (car 1 first), as the monitors assemble
    them live: the channels under ``/car<i>`` are that car's graph topics."""
    import re

    from acc_recordings.series import series_from_recording
    from acc_common.graph_topics import graph_topic
    from acc_recordings.recording import read_recording
    channels = read_recording(path)
    cars: dict[int, dict[str, Any]] = {}
    for name, channel in channels.items():
        match = re.match(r'^/car(\d+)(/.*)$', name)
        if match and graph_topic(name) == match.group(2):
            cars.setdefault(int(match.group(1)), {})[match.group(2)] = channel
    if not cars:
        from acc_recordings.recording import RecordingReadError
        raise RecordingReadError(f'{path}: no platoon in it (no /car<i>/ topics)')
    return [series_from_recording(cars[i]) for i in sorted(cars)]


def string_of(result: dict[str, Any], reference_mps: float | None = None) -> Any:
    """The drive as an :class:`acc_studies.platoon.StringDrive` (lead, then car 1..N)."""
    from acc_studies.platoon import StringDrive
    from acc_outer.policy import OuterConfig
    series = result['series']
    cfg = OuterConfig()
    size = min(len(s['t']) for s in series)
    speeds = np.column_stack([series[0]['v_lead'][:size]]
                             + [s['v_ego'][:size] for s in series])
    gaps = np.column_stack([s['gap'][:size] for s in series])
    spacing = gaps - (cfg.standstill_gap_m + cfg.time_headway_s * speeds[:, 1:])
    return StringDrive(series[0]['t'][:size], speeds, gaps, spacing, np.any(gaps <= 0, axis=0))


def _print_cars(series: list[dict[str, np.ndarray]], amp: Any, reference_mps: float,
                predicted: Any = None) -> None:
    print('car  min gap [m]  max |v - v_lead| [m/s]  speed-error L2 ratio to the car ahead '
          f'(errors against {reference_mps:g} m/s): measured / predicted')
    for i, one in enumerate(series):
        guess = f' / {predicted.speed_l2[i]:.3f}' if predicted is not None else ''
        print(f'{i + 1:>3}  {np.nanmin(one["gap"]):11.2f}  '
              f'{np.nanmax(np.abs(one["v_ego"] - one["v_lead"])):22.3f}  '
              f'{amp.speed_l2[i]:.3f}{guess}')


def report(result: dict[str, Any], out: Path | None) -> int:
    """Each car's figures and the string's measured and predicted amplification, printed;
    the space-time and amplification plots in ``out``; 3 if the drive collided, else 0."""
    from acc_studies.platoon import (amplification, amplification_figure, predicted_for,
                                     space_time_figure)
    drive = string_of(result)
    amp = amplification(drive)  # speed errors against the lead's first speed
    predicted = predicted_for(drive)
    _print_cars(result['series'], amp, float(drive.speed_mps[0, 0]), predicted)
    if result['collision']:
        print(f'COLLISION: {result["collision"]}')
    if out:
        out.mkdir(parents=True, exist_ok=True)
        space_time_figure(drive, f'platoon of {drive.followers} on the bus',
                          out / 'platoon_space_time.png')
        amplification_figure(amp, predicted, f'platoon of {drive.followers}: measured and '
                             'predicted', out / 'platoon_amplification.png')
        print(f'plots: {out / "platoon_space_time.png"}, '
              f'{out / "platoon_amplification.png"}')
    return 3 if result['collision'] else 0


def analyze(path: str | Path, out: Path | None, prog: str = 'acc-analyze') -> int:
    """A platoon's recording read back to the figures of :func:`report` (2: not readable)."""
    from acc_recordings.recording import RecordingReadError
    try:
        series = series_of_recording(path)
    except (RecordingReadError, OSError) as err:
        print(f'{prog}: {err}', file=sys.stderr)
        return 2
    print(f'platoon of {len(series)} in {path}: {len(series[0]["t"])} samples')
    return report({'series': series, 'collision': None}, out)
