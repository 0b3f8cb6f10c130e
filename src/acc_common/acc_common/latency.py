"""Latencies as the summaries report them (no ROS import): wall times in ns, kept compactly
as they come, summarised as a count and the median, 99th percentile and maximum in ms."""

from __future__ import annotations

from array import array

import numpy as np


def samples() -> array:
    """An empty store of latencies [ns] (8 bytes each: one per message of a long drive)."""
    return array('q')


def spread_ms(latencies_ns: array | list[int]) -> dict[str, float | int]:
    """``samples``, ``p50_ms``, ``p99_ms`` and ``max_ms`` of ``latencies_ns`` (only
    ``samples`` when there are none)."""
    if len(latencies_ns) == 0:
        return {'samples': 0}
    ms = np.asarray(latencies_ns, dtype=float) * 1e-6
    p50, p99 = np.percentile(ms, [50.0, 99.0])
    return {'samples': int(ms.size), 'p50_ms': float(p50), 'p99_ms': float(p99),
            'max_ms': float(ms.max())}
