"""Exact-stamp join of several input streams (no ROS import).

Every topic of the graph carries one message per sample, stamped with the sample's sim time, so a
consumer's inputs for one sample are the messages that share a stamp.  :class:`StampJoiner`
collects them and hands complete samples over strictly in stamp order.  It also classifies what
does not fit, so that the node can count and log it:

* ``stale``: a message whose stamp is not newer than the last sample handed over;
* ``duplicate``: a second message on one topic for a stamp still being collected;
* ``missing``: a sample that stayed incomplete while a newer one completed, or for longer than
  the wall-clock timeout (``expire``).  Its partial inputs are reported with it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence


@dataclass
class JoinStats:
    """Counters of what the joiner saw; published by the nodes as diagnostics."""

    complete: int = 0
    stale: int = 0
    duplicate: int = 0
    missing: int = 0


@dataclass
class _Pending:
    first_seen: float
    parts: dict[str, Any] = field(default_factory=dict)


class StampJoiner:
    """Join messages of ``topics`` by exact stamp (integer nanoseconds).

    Parameters
    ----------
    topics
        Names of the inputs that make a complete sample.
    on_complete
        Called as ``on_complete(stamp_ns, parts)`` for each complete sample, in stamp order.
    on_missing
        Called as ``on_missing(stamp_ns, parts)`` for a sample given up as incomplete (``parts``
        holds what did arrive).  It is called before any newer sample is completed.
    clock
        Wall-clock source for :meth:`expire`, injectable for tests.
    """

    def __init__(self, topics: Sequence[str], on_complete: Callable[[int, dict], None],
                 on_missing: Callable[[int, dict], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.topics = tuple(topics)
        self._on_complete = on_complete
        self._on_missing = on_missing
        self._clock = clock
        self._pending: dict[int, _Pending] = {}
        self.last_stamp_ns: int | None = None
        self.stats = JoinStats()

    def add(self, topic: str, stamp_ns: int, msg: Any) -> str:
        """Add one message; returns ``'ok'``, ``'stale'`` or ``'duplicate'``."""
        if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
            self.stats.stale += 1
            return 'stale'
        pending = self._pending.get(stamp_ns)
        if pending is None:
            pending = self._pending[stamp_ns] = _Pending(self._clock())
        if topic in pending.parts:
            self.stats.duplicate += 1
            return 'duplicate'
        pending.parts[topic] = msg
        if len(pending.parts) == len(self.topics):
            self._release_through(stamp_ns)
        return 'ok'

    def expire(self, timeout_s: float) -> int:
        """Give up the oldest samples that waited longer than ``timeout_s``; returns how many."""
        now = self._clock()
        given_up = 0
        while self._pending:
            oldest = min(self._pending)
            if now - self._pending[oldest].first_seen < timeout_s:
                break
            self._give_up(oldest)
            given_up += 1
        return given_up

    @property
    def pending(self) -> int:
        """Number of samples being collected."""
        return len(self._pending)

    def _give_up(self, stamp_ns: int) -> None:
        parts = self._pending.pop(stamp_ns).parts
        self.last_stamp_ns = stamp_ns
        self.stats.missing += 1
        self._on_missing(stamp_ns, parts)

    def _release_through(self, stamp_ns: int) -> None:
        for older in sorted(s for s in self._pending if s < stamp_ns):
            self._give_up(older)
        parts = self._pending.pop(stamp_ns).parts
        self.last_stamp_ns = stamp_ns
        self.stats.complete += 1
        self._on_complete(stamp_ns, parts)
