"""The drive's series: from a recording (the default) or live from the topics (--no-record).

Both paths produce the same dictionary, the one the offline closed loop produces (same names,
values at stamps ``t_k``), so graph, recording and oracle compare sample for sample, and the
lesson's table (:func:`acc_bringup.closed_loop.lesson_table`) and the summary metrics are one
computation for all of them.
"""

from __future__ import annotations

import csv
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from acc_bringup.closed_loop import LESSON_COLUMNS, lesson_table
from acc_common import topics
from acc_common.fields import LABELLED_FIELDS
from acc_common.node_tools import ProgressReporter

#: topic -> {series name: column} (columns as :mod:`acc_bringup.recording` names them).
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
        'mass_hat': 'mass_hat_kg', 'rls_frozen': 'frozen', 'rls_gear': 'gear'},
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
#: Progress of the live monitor, for the simulator's sync (see ProgressReporter).
MONITOR_PROGRESS = topics.MONITOR_PROGRESS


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
    """The series from channels read by :func:`acc_bringup.recording.read_recording`.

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


class RunMonitor(Node):
    """acc-run's own node: live series (when not recording) and the recorder's progress.

    With ``watch_series`` it subscribes to the state topics and keeps every sample by stamp;
    it always follows ``/recorder/progress`` so acc-run knows what the recorder has taken in.
    """

    WATCHED_TOPICS = LESSON_GRAPH_TOPICS

    def __init__(self, watch_series: bool = True, watched: tuple[str, ...] | None = None,
                 progress_topics: tuple[str, ...] | None = None, trusted: str = '',
                 message_key: Any = None, **kwargs: Any) -> None:
        super().__init__('run_monitor', **kwargs)
        #: the drive's key (acc_common.trust): what it takes in is verified with it, what it
        #: publishes (its progress) signed
        self.message_key = message_key
        self._published: Counter = Counter()
        self.counts: Counter = Counter()
        self.watch_series = watch_series
        self.watched = tuple(watched if watched is not None else LESSON_GRAPH_TOPICS)
        self._rows: dict[str, dict[int, tuple]] = {t: {} for t in SERIES_SPEC}
        self._subs = []
        #: messages dropped: from writers the graph does not expect, or malformed
        self.untrusted: Counter = Counter()
        self.malformed: Counter = Counter()
        if watch_series:
            from acc_common.trust import trusted_subscription, writers_of
            from acc_common.trust import WriterCheck, trusted_writers
            check = WriterCheck(trusted_writers(trusted, self.watched),
                                lambda t: writers_of(self, topics.local(t)),
                                self.get_namespace())
            followed = self.watched if progress_topics is None else progress_topics
            self.progress = ProgressReporter(self, MONITOR_PROGRESS, self.watched, followed)
            for topic in self.watched:
                fields = SERIES_SPEC[topic]
                self._subs.append(trusted_subscription(
                    self, check, Float64MultiArray, topic, self._callback(topic, fields),
                    topics.SAMPLE_QOS, self._untrusted, raw=True))
            self.progress.watch([sub for sub, t in zip(self._subs, self.watched)
                                 if t in followed])

    @property
    def topics(self) -> tuple[str, ...]:
        return self.watched

    def _callback(self, topic: str, fields: dict):
        """The series' rows of ``topic`` from its bytes, read as the graph's consumers read
        them (acc_common.wire: a labelled array of the topic's fields; rclpy deserializing
        each of them in Python cost 0.8 s of a 30 s drive, a fifth of the drive's time)."""
        from operator import itemgetter

        from acc_common.wire import labelled_input
        rows = self._rows[topic]
        decode = labelled_input(LABELLED_FIELDS[topic]).decode
        full = ('stamp_s', *LABELLED_FIELDS[topic])
        pick = itemgetter(*(full.index(f) for f in fields.values()))
        single = len(fields) == 1

        seen = self.progress.seen

        def receive(data: bytes) -> None:
            try:
                stamp, numbers = decode(data)
                values = (pick(numbers),) if single else pick(numbers)
            except (ValueError, IndexError) as err:
                self.malformed[topic] += 1
                self.get_logger().error(f'{topic}: malformed message ({err}): not in the '
                                        'series', throttle_duration_sec=1.0)
                return
            rows[stamp] = values
            self.counts[topic] += 1
            seen(topic, stamp)
        return receive

    def counted_publisher(self, msg_type: Any, topic: str, qos: Any):
        """A publisher that signs with the drive's key, as the graph's nodes' do."""
        from acc_common.counting import CountingPublisher
        return CountingPublisher(self, msg_type, topic, qos, self._published)

    def _untrusted(self, topic: str, writer: str, msg: Any) -> None:
        self.untrusted[topic] += 1

    def has_all(self, n_samples: int, topics_: tuple[str, ...] | None = None) -> bool:
        """True when every watched topic (of ``topics_``, default all) delivered
        ``n_samples`` messages (or not watching)."""
        return not self.watch_series or all(self.counts[t] >= n_samples
                                            for t in (topics_ or self.watched))

    def series(self) -> dict[str, np.ndarray]:
        return assemble(self._rows)


def summary_metrics(series: dict[str, np.ndarray]) -> dict[str, float]:
    """Headline metrics, defined on the lesson's table so they match the listing's figures."""
    table = lesson_table(series)
    return {
        'min_gap_m': float(np.nanmin(table['gap'])),
        'max_tracking_error_mps': float(np.nanmax(np.abs(table['velocity_tracking_error']))),
        'final_b_hat': float(table['estimated_propulsion_gain'][-1]),
        'torque_saturated_share': float(np.nanmean(series['inner_saturated'][:-1] != 0.0)),
    }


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
    """The longest time the vehicle stood for nothing (:func:`acc_bringup.batch.
    standing_for_nothing`) and whether that makes the drive ``stuck``."""
    from acc_bringup.batch import STUCK_S, standing_for_nothing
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
