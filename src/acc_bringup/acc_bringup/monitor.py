"""Run monitor: collects the per-sample series of a drive and computes its summary metrics.

It subscribes to the state topics of the graph, keeps every sample by stamp, and at the end
assembles the series the offline closed loop produces (same names), so the two can be compared
sample for sample, and the lesson's table (:func:`acc_bringup.closed_loop.lesson_table`).
"""

from __future__ import annotations

import csv
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from acc_bringup.closed_loop import LESSON_COLUMNS, lesson_table
from acc_common import topics
from acc_common.conversions import labels, stamp_ns

#: topic -> (message type, {series name: field or callable})
WATCHED = {
    topics.LEAD_TWIST: (TwistStamped, {'v_lead': lambda m: m.twist.linear.x}),
    topics.EGO_TWIST: (TwistStamped, {'v_ego': lambda m: m.twist.linear.x}),
    topics.TRUTH: (Float64MultiArray, {'gain_true': 'gain_true', 'grade': 'grade_rad'}),
    topics.OUTER_STATE: (Float64MultiArray, {'gap': 'gap_m', 'desired_gap': 'desired_gap_m',
                                             'a_ref': 'a_ref_mps2'}),
    topics.INNER_STATE: (Float64MultiArray, {
        'v_c': 'v_c_mps', 'a_c': 'a_c_mps2', 'e': 'e_mps', 'torque': 'torque_nm',
        'torque_raw': 'torque_raw_nm', 'theta_0': 'theta_0', 'theta_1': 'theta_1',
        'theta_2': 'theta_2', 'theta_3': 'theta_3', 'theta_4': 'theta_4',
        'inner_saturated': 'saturated', 'inner_valid': 'valid'}),
    topics.RLS_ESTIMATE: (Float64MultiArray, {
        'b_hat': 'b_hat', 'a0_hat': 'a0_hat_mps2', 'a1_hat': 'a1_hat_per_s',
        'a2_hat': 'a2_hat_per_m', 'residual': 'residual_mps2',
        'covariance_condition': 'covariance_condition'}),
}


class RunMonitor(Node):
    """Collects the drive's series; see module docstring."""

    WATCHED_TOPICS = tuple(WATCHED)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('run_monitor', **kwargs)
        self.counts: Counter = Counter()
        self._rows: dict[str, dict[int, tuple]] = {t: {} for t in WATCHED}
        self._subs = [self.create_subscription(msg_type, topic, self._callback(topic, fields),
                                               topics.SAMPLE_QOS)
                      for topic, (msg_type, fields) in WATCHED.items()]

    @property
    def topics(self) -> tuple[str, ...]:
        return tuple(WATCHED)

    def _callback(self, topic: str, fields: dict):
        rows = self._rows[topic]
        names = list(fields)
        getters = [f for f in fields.values() if callable(f)]
        indices: list[int] = []

        def receive(msg: Any) -> None:
            self.counts[topic] += 1
            if getters:
                rows[stamp_ns(msg.header.stamp)] = tuple(g(msg) for g in getters)
                return
            if not indices:
                order = labels(msg)
                indices.extend(order.index(fields[n]) for n in names)
            data = msg.data
            rows[round(data[0] * 1e9)] = tuple(data[i] for i in indices)
        return receive

    def has_all(self, n_samples: int) -> bool:
        """True when every watched topic delivered ``n_samples`` messages."""
        return all(self.counts[t] >= n_samples for t in WATCHED)

    def series(self) -> dict[str, np.ndarray]:
        """Series aligned on the stamps every topic delivered (NaN where one is missing)."""
        stamps = sorted(set().union(*(rows.keys() for rows in self._rows.values())))
        out: dict[str, np.ndarray] = {'stamp_ns': np.array(stamps, dtype=np.int64),
                                      't': np.array(stamps, dtype=float) * 1e-9}
        for topic, (_, fields) in WATCHED.items():
            rows = self._rows[topic]
            nan_row = (np.nan,) * len(fields)
            table = np.array([rows.get(s, nan_row) for s in stamps], dtype=float)
            table = table.reshape(len(stamps), len(fields))
            for j, name in enumerate(fields):
                out[name] = table[:, j]
        out['theta'] = np.stack([out[f'theta_{i}'] for i in range(5)], axis=-1)
        return out


def summary_metrics(series: dict[str, np.ndarray]) -> dict[str, float]:
    """Headline metrics, defined on the lesson's table so they match the listing's figures."""
    table = lesson_table(series)
    return {
        'min_gap_m': float(np.nanmin(table['gap'])),
        'max_tracking_error_mps': float(np.nanmax(np.abs(table['velocity_tracking_error']))),
        'final_b_hat': float(table['estimated_propulsion_gain'][-1]),
        'torque_saturated_share': float(np.nanmean(series['inner_saturated'][:-1] != 0.0)),
    }


def write_trajectory(series: dict[str, np.ndarray], path: Path) -> None:
    """The drive in the lesson listing's CSV columns (same rows as its ``results.csv``)."""
    table = lesson_table(series)
    with open(path, 'w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle)
        writer.writerow(LESSON_COLUMNS)
        writer.writerows(zip(*(table[c].tolist() for c in LESSON_COLUMNS)))
