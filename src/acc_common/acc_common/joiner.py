"""Exact-stamp join of several input streams (no ROS import).

Every topic of the graph carries one message per sample, stamped with the sample's sim time, so a
consumer's inputs for one sample are the messages that share a stamp.  :class:`StampJoiner`
collects them and hands complete samples over strictly in stamp order.  It also classifies what
does not fit, so that the node can count and log it:

* ``stale``: a message whose stamp is not newer than the last sample handed over;
* ``duplicate``: a second, equal copy of a message on one topic for a stamp being collected
  (or just handed over);
* ``conflict``: a second copy with *other* values: the sample is not handed over as complete
  (which copy is true is not for the joiner to guess: "first wins" would let any writer that
  is faster decide), but given up like a missing one, so the node answers it with its safe
  output; a conflicting copy of the sample just handed over is counted, too late to withhold;
* ``future``: a stamp more than ``max_ahead_ns`` ahead of the last sample handed over (before
  the first one, of t = 0, where the simulator's samples start): a stamp from a wall clock, or
  one made up; refused, and never the last sample (else every real sample after it would be
  stale);
* ``missing``: a sample that stayed incomplete while a newer one completed, or for longer than
  the wall-clock timeout (``expire``).  Its partial inputs are reported with it.

A message stamped ``t = 0`` after later samples is a new drive (``on_restart``), not stale.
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
    conflict: int = 0
    future: int = 0


@dataclass
class _Pending:
    first_seen: float
    parts: dict[str, Any] = field(default_factory=dict)
    conflict: bool = False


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
    max_ahead_ns
        Stamps further than this ahead of the last sample handed over are ``future``
        (None: no bound).
    on_restart
        Called with the last stamp when a message of ``t = 0`` comes after later samples: the
        simulator started a new drive (its samples always start at 0).  The joiner then
        forgets the old drive and takes the new one; the node resets its own state.
    """

    def __init__(self, topics: Sequence[str], on_complete: Callable[[int, dict], None],
                 on_missing: Callable[[int, dict], None],
                 clock: Callable[[], float] = time.monotonic,
                 max_ahead_ns: int | None = None,
                 on_restart: Callable[[int], None] | None = None) -> None:
        self.topics = tuple(topics)
        self._on_complete = on_complete
        self._on_missing = on_missing
        self._on_restart = on_restart
        self.restarts = 0
        self._clock = clock
        self.max_ahead_ns = max_ahead_ns
        self._pending: dict[int, _Pending] = {}
        self.last_stamp_ns: int | None = None
        self._last_parts: dict[str, Any] = {}
        self.stats = JoinStats()

    def add(self, topic: str, stamp_ns: int, msg: Any) -> str:
        """Add one message; returns ``'ok'``, ``'stale'``, ``'duplicate'``, ``'conflict'`` or
        ``'future'``."""
        last = self.last_stamp_ns
        if stamp_ns == 0 and last is not None and last > 0 and self._on_restart is not None:
            self.restarts += 1
            self._pending.clear()
            self._last_parts = {}
            self.last_stamp_ns = last = None
            self._on_restart(stamp_ns)
        if last is not None and stamp_ns <= last:
            if stamp_ns == last and topic in self._last_parts:
                return self._copy(self._last_parts[topic], msg, None)
            self.stats.stale += 1
            return 'stale'
        if self._too_far(stamp_ns):
            self.stats.future += 1
            return 'future'
        pending = self._pending.get(stamp_ns)
        if pending is None:
            pending = self._pending[stamp_ns] = _Pending(self._clock())
        if topic in pending.parts:
            return self._copy(pending.parts[topic], msg, pending)
        pending.parts[topic] = msg
        if len(pending.parts) == len(self.topics):
            self._release_through(stamp_ns)
        return 'ok'

    def _copy(self, first: Any, second: Any, pending: _Pending | None) -> str:
        """A second message on a topic for one stamp: equal, or a conflict."""
        if first == second:
            self.stats.duplicate += 1
            return 'duplicate'
        self.stats.conflict += 1
        if pending is not None:
            pending.conflict = True
        return 'conflict'

    def expire(self, timeout_s: float) -> int:
        """Give up the oldest samples that waited longer than ``timeout_s``; returns how many.

        (A sample waiting is never far ahead: :meth:`add` refused those, and the last sample
        only moves forward.)
        """
        now = self._clock()
        given_up = 0
        while self._pending:
            oldest = min(self._pending)
            if now - self._pending[oldest].first_seen < timeout_s:
                break
            self._give_up(oldest)
            given_up += 1
        return given_up

    def _too_far(self, stamp_ns: int) -> bool:
        """Ahead of the last sample by more than the bound (before the first, of t = 0: the
        simulator's samples start there)."""
        if self.max_ahead_ns is None:
            return False
        reference = self.last_stamp_ns if self.last_stamp_ns is not None else 0
        return stamp_ns - reference > self.max_ahead_ns

    @property
    def pending(self) -> int:
        """Number of samples being collected."""
        return len(self._pending)

    def _give_up(self, stamp_ns: int) -> None:
        parts = self._pending.pop(stamp_ns).parts
        self.last_stamp_ns = stamp_ns
        self._last_parts = parts
        self.stats.missing += 1
        self._on_missing(stamp_ns, parts)

    def _release_through(self, stamp_ns: int) -> None:
        for older in sorted(s for s in self._pending if s < stamp_ns):
            self._give_up(older)
        pending = self._pending.pop(stamp_ns)
        self.last_stamp_ns = stamp_ns
        self._last_parts = pending.parts
        if pending.conflict:  # two versions of an input: answered as a sample without it
            self._on_missing(stamp_ns, pending.parts)
            return
        self.stats.complete += 1
        self._on_complete(stamp_ns, pending.parts)


def same_copy(first: float, second: float) -> bool:
    """Two copies of one number the same (NaN as NaN: a repeated non-finite value is a
    duplicate, not two versions)."""
    return first == second or (first != first and second != second)
