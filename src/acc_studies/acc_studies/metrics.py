"""A drive's figures from its series (acc_recordings.series, or the offline loop's): the
lesson's headline metrics, what the section-6 scenarios must show, the listing's CSV."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from acc_studies.closed_loop import LESSON_COLUMNS, lesson_table


def summary_metrics(series: dict[str, np.ndarray]) -> dict[str, float]:
    """Headline metrics, defined on the lesson's table so they match the listing's figures."""
    table = lesson_table(series)
    return {
        'min_gap_m': float(np.nanmin(table['gap'])),
        'max_tracking_error_mps': float(np.nanmax(np.abs(table['velocity_tracking_error']))),
        'final_b_hat': float(table['estimated_propulsion_gain'][-1]),
        'torque_saturated_share': float(np.nanmean(series['inner_saturated'][:-1] != 0.0)),
    }


def rls_change_times(series: dict[str, np.ndarray]) -> list[float]:
    """When the RLS monitor's change detection validated a change [s]: the samples at which
    its ``rls_changes`` count went up (none while it is off, or in a recording without it)."""
    count = np.asarray(series.get('rls_changes', np.array([])), dtype=float)
    if not np.isfinite(count).any():
        return []
    held = np.fmax.accumulate(np.nan_to_num(count, nan=0.0))  # a lost sample is no change
    return [float(t) for t in np.asarray(series['t'])[1:][np.diff(held) > 0]]


def safety_metrics(series: dict[str, np.ndarray]) -> dict[str, Any]:
    """What the scenarios must show (section 6.2): gap, TTC, jerk, supervisor modes.

    The jerk is the vehicle's, ``d accel / dt`` between samples, leaving out emergency braking
    (the supervisor in OVERRIDE or PARTIAL for either command behind it) and stops (the
    brakes holding the car at rest end a deceleration at once).  Times in a mode are samples
    times ``dt``.
    """
    from safety_supervisor.supervisor import Mode, time_to_collision
    t = series['t']
    dt = float(np.median(np.diff(t)))
    gap, v, v_lead = series['gap'], series['v_ego'], series['v_lead']
    ttc = time_to_collision(gap, v, v_lead)
    accel = series['accel_ego']
    jerk = np.full(len(t), np.nan)
    jerk[1:] = np.diff(accel) / dt
    mode = series.get('sup_mode', np.full(len(t), np.nan))
    emergency = np.isin(mode, (float(Mode.OVERRIDE), float(Mode.PARTIAL)))
    excluded = np.zeros(len(t), dtype=bool)
    excluded[1:] |= emergency[:-1]
    excluded[2:] |= emergency[:-2]
    excluded[1:] |= (v[1:] <= 0.0) | (v[:-1] <= 0.0)
    excluded[:2] = True  # nothing was applied before t_0
    kept = np.abs(jerk[~excluded])
    theta = series['theta']
    in_mode = {m: float(np.count_nonzero(mode == float(m)) * dt) for m in Mode}
    changes = np.count_nonzero(np.diff(mode[np.isfinite(mode)]) != 0)
    return {
        'min_gap_m': float(np.nanmin(gap)),
        'min_ttc_s': float(np.nanmin(ttc)) if np.any(np.isfinite(ttc)) else float('inf'),
        'peak_jerk_mps3': float(np.nanmax(kept)) if kept.size and np.any(np.isfinite(kept))
        else 0.0,
        'override_s': in_mode[Mode.OVERRIDE], 'fallback_s': in_mode[Mode.FALLBACK],
        'partial_s': in_mode[Mode.PARTIAL],
        'warning_s': float(np.nansum(series.get('sup_warning', np.zeros(1)) == 1.0) * dt),
        'takeover_s': float(np.nansum(series.get('sup_takeover', np.zeros(1)) == 1.0) * dt),
        'fault_s': in_mode[Mode.FAULT], 'transitions': int(changes),
        'theta_max': [float(x) for x in np.nanmax(theta, axis=0)] if np.any(
            np.isfinite(theta)) else [],
        'min_speed_mps': float(np.nanmin(v)),
        'min_true_gap_m': (float(np.nanmin(series['gap_true']))
                           if np.any(np.isfinite(series.get('gap_true', np.nan))) else None),
        **_road(series, dt),
        **_stuck(series, dt, mode),
    }


def _stuck(series: dict[str, np.ndarray], dt: float, mode: np.ndarray) -> dict[str, Any]:
    """The longest time the vehicle stood for nothing (:func:`acc_studies.batch.
    standing_for_nothing`) and whether that makes the drive ``stuck``."""
    from acc_studies.batch import STUCK_S, standing_for_nothing
    if 'a_ref' not in series:
        return {}
    idle = standing_for_nothing(series['v_ego'], series['v_lead'], series['a_ref'], mode)
    longest = run = 0
    for flag in idle:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    return {'stuck_s': float(longest * dt), 'stuck': bool(longest * dt > STUCK_S)}


def _road(series: dict[str, np.ndarray], dt: float) -> dict[str, Any]:
    """The road of the drive (the truth): its friction, and how long the tyres were at its
    limit (ABS or traction control acting) while the vehicle moved or tried to."""
    friction = series.get('friction_true')
    used = series.get('friction_used')
    if friction is None or used is None or not np.any(np.isfinite(friction)):
        return {}
    at_limit = used >= 1.0 - 1e-9
    return {'friction_min': float(np.nanmin(friction)),
            'friction_max': float(np.nanmax(friction)),
            'friction_limited_s': float(np.count_nonzero(at_limit) * dt)}


def write_trajectory(series: dict[str, np.ndarray], path: Path) -> None:
    """The drive in the lesson listing's CSV columns (same rows as its ``results.csv``)."""
    table = lesson_table(series)
    with open(path, 'w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle)
        writer.writerow(LESSON_COLUMNS)
        writer.writerows(zip(*(table[c].tolist() for c in LESSON_COLUMNS)))
