"""The simulator's coordination of the graph, without ROS: when the drive may start, which
command of which vehicle is applied, when the world may step, and when it holds.

The node (:mod:`vehicle_sim.node`) steps the world and publishes; these two classes decide,
on plain numbers (stamps in ns, wall times in s), and count what they refused in the node's
``stats``:

* :class:`StartGate`: before ``t_0`` the graph's start condition (the node's own check of
  subscribers, publishers, matched readers) must hold for ``settle_s`` of wall time in a row;
  it fails after ``timeout_s``.
* :class:`CommandGate`: lockstep, one command per vehicle for the awaited sample.  Every copy
  is judged (no first-copy-wins): a second copy of a stamp already taken is a ``duplicate``
  with the same value, a ``conflict`` with another (an alarm; the first stays applied, it
  cannot be taken back); a command for a sample not yet published is ``future`` (an alarm:
  made up); one for an older sample, or a vehicle's second for the awaited one, ``stale``.  A
  non-finite torque is taken as no propulsion (``nonfinite``).  The world steps once every
  vehicle's command is in and every consumer outside the loop (``sync_topics``) is within
  ``sync_window`` samples; at the end it waits for them to catch up entirely; at each hold
  time it holds once (acc-run lands an injected fault there).  In real time every fresh
  command is taken as it comes (zero-order hold).
* :class:`LatencyMeter`: the wall time from a sample's publication to the command that
  answers it (the graph's end-to-end latency), its median, 99th percentile and maximum.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Iterable

from acc_common.joiner import same_copy
from acc_common.latency import samples, spread_ms

#: Commands kept per vehicle to judge later copies of them (samples).
TAKEN_KEPT = 64


class Start(Enum):
    WAIT = 'wait'
    START = 'start'
    TIMEOUT = 'timeout'


class StartGate:
    """Whether the drive may start: the start condition held for ``settle_s`` (wall time)."""

    def __init__(self, settle_s: float, timeout_s: float, begin_s: float) -> None:
        self.settle_s, self.timeout_s, self.begin_s = settle_s, timeout_s, begin_s
        self._ok_since: float | None = None
        self.started = False

    def update(self, now_s: float, ready: bool) -> Start:
        """The condition's state at wall time ``now_s``: wait, start (once), or time out."""
        if self.started:
            return Start.START
        if not ready:
            self._ok_since = None
            return Start.TIMEOUT if now_s - self.begin_s > self.timeout_s else Start.WAIT
        if self._ok_since is None:
            self._ok_since = now_s
        if now_s - self._ok_since < self.settle_s:
            return Start.WAIT
        self.started = True
        return Start.START


class Offer(Enum):
    """What became of a command offered to the gate."""
    TAKEN = 'taken'
    DUPLICATE = 'duplicate'
    CONFLICT = 'conflict'
    FUTURE = 'future'
    STALE = 'stale'


class Step(Enum):
    """What the world does next (:meth:`CommandGate.next_step`)."""
    WAIT = 'wait'       # a command, or a consumer outside the loop, is not there yet
    HOLD = 'hold'       # hold for the hold time first (then ask again)
    STEP = 'step'       # apply the commands, advance, publish the next sample
    FINISH = 'finish'   # the drive is over and every consumer has the last sample


#: The counters of ``stats`` the gate keeps, by what was refused.
COUNTERS = {Offer.DUPLICATE: 'duplicate_commands', Offer.CONFLICT: 'conflicting_commands',
            Offer.FUTURE: 'future_commands', Offer.STALE: 'stale_commands'}


class CommandGate:
    """The commands of ``vehicles`` vehicles, the consumers ``sync_topics`` and the holds.

    ``stats``: the node's counters (``duplicate_commands``, ``conflicting_commands``,
    ``future_commands``, ``stale_commands``, ``nonfinite_commands``), counted here.
    """

    def __init__(self, vehicles: int, stats: dict, sync_topics: Iterable[str] = (),
                 sync_window: int = 100, dt_ns: int = 10_000_000,
                 holds_ns: Iterable[int] = (), realtime: bool = False) -> None:
        self.vehicles = vehicles
        self.stats = stats
        self.sync_window = sync_window
        self.dt_ns = dt_ns
        self.realtime = realtime
        self.holds_ns = sorted(holds_ns)
        self.sync_latest = {t: -1 for t in sync_topics}
        self.torque = [0.0] * vehicles  # being applied (zero-order hold)
        self.awaiting_ns: int | None = None  # lockstep: the stamp whose commands are awaited
        self.commands_in: set[int] = set()  # lockstep: vehicles whose command is in
        self.last_ns: int | None = None  # real time: the stamp of the last command taken
        #: the command taken for each (vehicle, stamp) of the last samples, to judge copies
        self._taken: dict[tuple[int, int], float] = {}

    # -- commands -----------------------------------------------------------------------------
    def await_sample(self, ns: int) -> None:
        """Lockstep: sample ``ns`` is published; its commands are awaited."""
        self.awaiting_ns = ns
        self.commands_in = set()

    @property
    def ready(self) -> bool:
        """Lockstep: every vehicle's command for the awaited sample is in."""
        return len(self.commands_in) == self.vehicles

    def taken(self, vehicle: int, ns: int) -> float | None:
        """The command taken for ``vehicle`` at stamp ``ns``, if any is remembered."""
        return self._taken.get((vehicle, ns))

    def offer(self, vehicle: int, ns: int, torque: float) -> Offer:
        """Judge one copy of a command; counts every refusal in ``stats``."""
        taken = self._taken.get((vehicle, ns))
        if taken is not None:
            verdict = Offer.DUPLICATE if same_copy(taken, torque) else Offer.CONFLICT
        elif self.realtime:
            verdict = Offer.TAKEN
        elif (self.awaiting_ns is not None and ns > self.awaiting_ns
              and vehicle not in self.commands_in):
            verdict = Offer.FUTURE
        elif ns != self.awaiting_ns or vehicle in self.commands_in:
            verdict = Offer.STALE
        else:
            verdict = Offer.TAKEN
        if verdict is not Offer.TAKEN:
            self.stats[COUNTERS[verdict]] += 1
            return verdict
        self._take(vehicle, ns, torque)
        if self.realtime:
            self.last_ns = ns
        else:
            self.commands_in.add(vehicle)
        return verdict

    def _take(self, vehicle: int, ns: int, torque: float) -> None:
        self._taken[(vehicle, ns)] = torque
        while len(self._taken) > TAKEN_KEPT * self.vehicles:
            del self._taken[next(iter(self._taken))]
        if not math.isfinite(torque):
            self.stats['nonfinite_commands'] += 1
            torque = min(self.torque[vehicle], 0.0)  # no propulsion; braking as before
        self.torque[vehicle] = torque

    # -- the consumers outside the loop -------------------------------------------------------
    def sync(self, topic: str, stamp_ns: int) -> None:
        """A consumer outside the loop has sample ``stamp_ns`` of ``topic``."""
        self.sync_latest[topic] = max(self.sync_latest[topic], stamp_ns)

    def sync_ok(self, ns: int, window: int) -> bool:
        """Every consumer is within ``window`` samples of ``ns``."""
        floor = ns - window * self.dt_ns
        return all(latest >= floor for latest in self.sync_latest.values())

    # -- the next step ------------------------------------------------------------------------
    def next_step(self, over: bool, holding: bool = False) -> Step:
        """Lockstep, once the awaited commands are in: what the world does now.  ``over``: the
        drive has ended (the last sample, or a contact); ``holding``: a hold is under way."""
        ns = self.awaiting_ns
        if ns is None:  # nothing published yet: no sample to wait for
            return Step.WAIT
        if over:
            return Step.FINISH if self.sync_ok(ns, 0) else Step.WAIT
        if not self.sync_ok(ns, self.sync_window) or holding:
            return Step.WAIT
        if self.holds_ns and ns >= self.holds_ns[0] and not self.realtime:
            while self.holds_ns and self.holds_ns[0] <= ns:
                self.holds_ns.pop(0)
            return Step.HOLD
        return Step.STEP


class LatencyMeter:
    """The wall time from publishing a sample (its stamp, ``published``) to taking the command
    stamped with it (``answered``): what the graph's nodes and the transport take between them,
    end to end.  A stamp answered twice (a platoon: one command per vehicle) counts each
    answer; a stamp never published is not counted.  Only the latest ``kept`` stamps wait for
    an answer (an unanswered one is a deadline miss, counted elsewhere)."""

    def __init__(self, kept: int = TAKEN_KEPT) -> None:
        self._sent: dict[int, int] = {}
        self._kept = kept
        self._latencies = samples()

    def published(self, stamp_ns: int, wall_ns: int) -> None:
        self._sent[stamp_ns] = wall_ns
        if len(self._sent) > self._kept:
            del self._sent[next(iter(self._sent))]  # the oldest (insertion order)

    def answered(self, stamp_ns: int, wall_ns: int) -> None:
        sent = self._sent.get(stamp_ns)
        if sent is not None:
            self._latencies.append(wall_ns - sent)

    def figures(self) -> dict[str, float | int]:
        """``latency_samples`` and, with any, ``latency_p50_ms``, ``latency_p99_ms`` and
        ``latency_max_ms``."""
        return {f'latency_{key}': value for key, value in spread_ms(self._latencies).items()}
