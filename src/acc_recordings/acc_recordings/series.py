"""A drive's series: the graph's state topics as arrays aligned on their sample stamps.

The same dictionary for a recording (:func:`series_from_recording`), acc-run's live monitor
(acc_bringup.monitor, with ``--no-record``) and the offline closed loop (same names, values at
stamps ``t_k``), so graph, recording and oracle compare sample for sample, and the lesson's
table (:func:`acc_studies.closed_loop.lesson_table`) and the summary metrics
(acc_studies.metrics) are one computation for all of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from acc_common import topics
from acc_common.fields import LABELLED_FIELDS

#: topic -> {series name: column} (columns as :mod:`acc_recordings.recording` names them).
SERIES_SPEC: dict[str, dict[str, str]] = {
    topics.VEHICLE_STATE: {'v_lead': 'lead_v_mps', 'v_ego': 'ego_v_mps',
                           'accel_ego': 'ego_a_mps2', 'gear': 'gear',
                           'torque_applied': 'torque_applied_nm',
                           'friction_meas': 'road_friction'},
    topics.TRUTH: {'gain_true': 'gain_true', 'grade': 'grade_rad', 'mass_true': 'mass_kg',
                   'gap_true': 'gap_m', 'collision_speed': 'collision_speed_mps',
                   'friction_true': 'road_friction', 'friction_used': 'friction_used'},
    topics.OUTER_STATE: {'gap': 'gap_m', 'desired_gap': 'desired_gap_m', 'a_ref': 'a_ref_mps2',
                         'relative_speed': 'relative_speed_mps'},
    topics.INNER_STATE: {
        'v_c': 'v_c_mps', 'a_c': 'a_c_mps2', 'e': 'e_mps', 'torque': 'torque_nm',
        'torque_raw': 'torque_raw_nm', 'theta_0': 'theta_0', 'theta_1': 'theta_1',
        'theta_2': 'theta_2', 'theta_3': 'theta_3', 'theta_4': 'theta_4',
        'inner_saturated': 'saturated', 'inner_projected': 'projected',
        'inner_valid': 'valid', 'inner_gated': 'gated', 'inner_overridden': 'overridden'},
    topics.RLS_ESTIMATE: {
        'b_hat': 'b_hat', 'a0_hat': 'a0_hat_mps2', 'a1_hat': 'a1_hat_per_s',
        'a2_hat': 'a2_hat_per_m', 'residual': 'residual_mps2',
        'covariance_condition': 'covariance_condition', 'rls_updated': 'updated',
        'mass_hat': 'mass_hat_kg', 'rls_frozen': 'frozen', 'rls_gear': 'gear',
        'rls_changes': 'changes'},
    topics.SUPERVISOR_STATE: {
        'sup_mode': 'mode', 'torque_cmd': 'torque_nm', 'safe_gap': 'safe_gap_m', 'ttc': 'ttc_s',
        'accel_cmd': 'accel_cmd_mps2', 'sup_brake_decel': 'brake_decel_mps2',
        'sup_warning': 'warning', 'sup_takeover': 'takeover',
        'sup_required_decel': 'required_decel_mps2', 'lead_accel_track': 'lead_accel_track_mps2',
        'sup_releasing': 'releasing'},
}


def _checked(spec: dict[str, dict[str, str]]) -> dict[str, dict[str, str]]:
    """``spec``, once every labelled-array field it reads is one its topic declares
    (acc_common.fields): a field renamed there cannot silently read NaN here."""
    for topic, fields in spec.items():
        declared = LABELLED_FIELDS.get(topic)
        if declared is None:
            continue  # a standard message (twists, accelerations): its fields are the type's
        unknown = [f for f in fields.values() if f not in declared]
        if unknown:
            raise ValueError(f'SERIES_SPEC reads {unknown} of {topic}, which declares {declared}')
    return spec


SERIES_SPEC = _checked(SERIES_SPEC)
#: Where a recording made before /vehicle_sim/state has the state's series.
LEGACY_STATE_SPEC: dict[str, dict[str, str]] = _checked({
    topics.LEAD_TWIST: {'v_lead': 'linear_x'},
    topics.EGO_TWIST: {'v_ego': 'linear_x'},
    topics.EGO_ACCEL: {'accel_ego': 'linear_x'},
    topics.POWERTRAIN_STATUS: {'gear': 'gear', 'torque_applied': 'torque_applied_nm'},
})
#: The series topics of the lesson's graph (the supervised graph adds the supervisor's).
LESSON_GRAPH_TOPICS = tuple(t for t in SERIES_SPEC if t != topics.SUPERVISOR_STATE)
def assemble(rows: dict[str, dict[int, tuple]]) -> dict[str, np.ndarray]:
    """Series aligned on the union of stamps (NaN where a topic has no message)."""
    stamps = sorted(set().union(*(r.keys() for r in rows.values())))
    out: dict[str, np.ndarray] = {'stamp_ns': np.array(stamps, dtype=np.int64),
                                  't': np.array(stamps, dtype=float) * 1e-9}
    for topic, fields in SERIES_SPEC.items():
        table_rows = rows.get(topic, {})
        nan_row = (np.nan,) * len(fields)
        table = np.array([table_rows.get(s, nan_row) for s in stamps], dtype=float)
        table = table.reshape(len(stamps), len(fields))
        for j, name in enumerate(fields):
            out[name] = table[:, j]
    out['theta'] = np.stack([out[f'theta_{i}'] for i in range(5)], axis=-1)
    return out


def series_from_recording(channels: dict[str, Any]) -> dict[str, np.ndarray]:
    """The series from channels read by :func:`acc_recordings.recording.read_recording`.

    Vectorized: topics are aligned on the union of their stamps with ``searchsorted``, so an
    hour at 100 Hz assembles in milliseconds.
    """
    spec = dict(SERIES_SPEC)
    if topics.VEHICLE_STATE not in channels:  # recorded before the state topic
        del spec[topics.VEHICLE_STATE]
        spec.update(LEGACY_STATE_SPEC)
    present = {t: channels[t] for t in spec if t in channels and channels[t].columns}
    if not present:
        return assemble({})
    stamps = np.unique(np.concatenate([c.publish_ns for c in present.values()]))
    out: dict[str, np.ndarray] = {'stamp_ns': stamps, 't': stamps.astype(float) * 1e-9}
    for topic, fields in spec.items():
        channel = present.get(topic)
        index = np.searchsorted(stamps, channel.publish_ns) if channel is not None else None
        for name, column in fields.items():
            values = np.full(len(stamps), np.nan)
            if channel is not None and column in channel.columns:  # older runs lack some
                values[index] = channel.columns[column]
            out[name] = values
    out['theta'] = np.stack([out[f'theta_{i}'] for i in range(5)], axis=-1)
    return out
