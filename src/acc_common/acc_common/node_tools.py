"""What every node of the graph does the same way: guarded inputs, counted faults, diagnostics.

:class:`GuardedInputs` wraps a :class:`~acc_common.joiner.StampJoiner` with subscriptions, a
wall-clock expiry timer and fault bookkeeping: each kind of bad input (non-finite field, stale
stamp, duplicate, missing input) is counted, logged at most once per second, and handed to the
node so it can answer with its safe output.  :class:`DiagnosticsTimer` publishes those counters
and the node's own health as ``diagnostic_msgs/DiagnosticArray`` every ``period_s`` of sim time
(driven by sample stamps, so it is deterministic in lockstep).
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Any, Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from acc_common import topics
from acc_common.conversions import MalformedMessage, check_labelled, labelled_array, to_time
from acc_common.joiner import StampJoiner

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR

#: Fault kinds counted by every node.  ``foreign_writer``: a message from a writer the node
#: does not trust (acc_common.trust); ``conflict``: two different messages on one topic for
#: one sample; ``future``: a stamp too far ahead; ``malformed``: a message that cannot be read
#: (a labelled array with other labels, a wrong length, a NaN stamp); ``implausible``: a finite
#: value outside physical ranges (acc_common.plausible).
FAULTS = ('nonfinite', 'stale', 'duplicate', 'missing', 'foreign_writer', 'conflict', 'future',
          'malformed', 'implausible')
#: Faults that are not noise but an attack or a broken graph: /diagnostics says ERROR.
ALARMS = ('foreign_writer', 'conflict', 'future', 'malformed')


class GuardedInputs:
    """Subscriptions joined by exact stamp, with faults counted and logged (throttled).

    Parameters
    ----------
    node
        Owner of the subscriptions and of the expiry timer.
    inputs
        ``(topic, msg_type, stamp_of)`` triples; ``stamp_of(msg)`` gives integer nanoseconds,
        or ``stamp_of`` is a decoder of :mod:`acc_common.wire`: the input is then taken
        as bytes and its part is the message's numbers (``decode(data)``).
    on_sample
        ``on_sample(stamp_ns, parts)`` with ``parts`` keyed by topic, for complete samples.
    on_missing
        ``on_missing(stamp_ns, parts)`` for a sample given up incomplete (the node answers it
        with its safe output).
    timeout_s
        Wall-clock time a partial sample may wait before it is given up; 0 disables expiry.
    max_ahead_s
        Stamps further ahead of the last sample are refused (``future``).

    A node with a writer check (``CountedNode.create_trusted_subscription``) takes only the
    messages of the writers it trusts; a labelled array taken as a message must keep the labels
    of the first one on its topic (a decoder knows its topic's labels from the start).
    """

    def __init__(self, node: Node, inputs: Sequence[tuple[str, Any, Any]],
                 on_sample: Callable[[int, dict], None],
                 on_missing: Callable[[int, dict], None], qos: Any,
                 timeout_s: float, max_ahead_s: float = 10.0,
                 on_restart: Callable[[], None] | None = None) -> None:
        self._node = node
        self._log = node.get_logger()
        self.faults: Counter = Counter({kind: 0 for kind in FAULTS})
        self._on_missing = on_missing
        self._on_restart = on_restart
        self.joiner = StampJoiner([t for t, _, _ in inputs], on_sample, self._missing,
                                  max_ahead_ns=round(max_ahead_s * 1e9),
                                  on_restart=self._restart)
        self.timeout_s = timeout_s
        self._labels: dict[str, str] = {}
        self._foreign_seen: set = set()
        trusted = getattr(node, 'create_trusted_subscription', None)
        self.subscriptions = []
        for topic, msg_type, stamp_of in inputs:
            raw = getattr(stamp_of, 'raw', False)  # a decoder (acc_common.wire): bytes
            callback = self._callback(topic, stamp_of.decode if raw else
                                      self._reader(topic, stamp_of,
                                                   hasattr(msg_type, 'layout')))
            self.subscriptions.append(
                trusted(msg_type, topic, callback, qos, self.foreign, raw=raw)
                if trusted is not None
                else node.create_subscription(msg_type, topics.local(topic), callback, qos,
                                              raw=raw))
        self._timer = None
        if timeout_s > 0:
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            # a quarter of the timeout, at most 0.25 s: a sample is found incomplete within
            # 1.25 timeouts, and a node with the default 2 s wakes 4 times a second for it
            self._timer = node.create_timer(min(0.25, timeout_s / 4), self._expire, clock=steady)

    def _reader(self, topic: str, stamp_of: Callable[[Any], int],
                labelled: bool) -> Callable[[Any], tuple]:
        """``read(msg) -> (stamp, msg)`` of an input taken as a message, a labelled array's
        labels checked (the first one's on its topic); raises for a malformed one (an input
        taken as bytes is read by its decoder's ``decode`` instead)."""
        labels = self._labels

        def read(msg: Any) -> tuple[int, Any]:
            if labelled:
                label = check_labelled(msg)
                if labels.setdefault(topic, label) != label:
                    raise MalformedMessage(f'labels {label!r}, not {labels[topic]!r}')
            return stamp_of(msg), msg
        return read

    def _callback(self, topic: str, read: Callable[[Any], tuple]) -> Callable[[Any], None]:
        """What a subscription calls: ``read(msg) -> (stamp, part)``, then the joiner."""
        add = self.joiner.add

        def receive(msg: Any) -> None:
            try:
                stamp, part = read(msg)
            except (MalformedMessage, ValueError, IndexError, TypeError, OverflowError) as err:
                self.fault('malformed', f'malformed message on {topic}: {err}; dropped')
                return
            verdict = add(topic, stamp, part)
            if verdict != 'ok':
                self.fault(verdict, f'{verdict} message on {topic} (stamp {stamp} ns, '
                           f'last sample {self.joiner.last_stamp_ns} ns): dropped')
        return receive

    def _restart(self, stamp_ns: int) -> None:
        self._log.warning('the simulator started a new drive (a sample at t = 0 after '
                          f'{self.joiner.restarts} drive(s)): state reset, following it')
        if self._on_restart is not None:
            self._on_restart()

    def foreign(self, topic: str, writer: str, msg: Any = None) -> None:
        """A message from a writer this node does not trust: dropped, counted, logged (an
        error, once per writer and topic)."""
        self.faults['foreign_writer'] += 1
        if (topic, writer) not in self._foreign_seen:
            self._foreign_seen.add((topic, writer))
            name = self._node.resolve_topic_name(topics.local(topic))
            self._log.error(f'{name}: message from {writer}, which is not a trusted writer of '
                            'this topic: dropped (and every further one) [foreign_writer]')

    def fault(self, kind: str, message: str) -> None:
        """Count a fault of ``kind`` and log it, at most once per second per call site."""
        self.faults[kind] += 1
        self._log.warning(f'{message} [{kind} #{self.faults[kind]}]',
                          throttle_duration_sec=1.0)

    def _missing(self, stamp_ns: int, parts: dict) -> None:
        absent = [t for t in self.joiner.topics if t not in parts]
        self.fault('missing', f'sample at {stamp_ns * 1e-9:.3f} s given up: no message on '
                   f'{", ".join(absent)}; answering with the safe output')
        self._on_missing(stamp_ns, parts)

    def _expire(self) -> None:
        self.joiner.expire(self.timeout_s)


class DiagnosticsTimer:
    """Publish a DiagnosticStatus for the node every ``period_s`` of sample time."""

    def __init__(self, node: Node, period_s: float,
                 report: Callable[[], tuple[int, str, dict[str, Any]]]) -> None:
        self._node = node
        self._period_ns = round(period_s * 1e9)
        self._report = report
        self._next_ns: int | None = None
        make = getattr(node, 'counted_publisher', node.create_publisher)
        self._pub = make(DiagnosticArray, topics.DIAGNOSTICS,
                                          topics.DIAGNOSTICS_QOS)
        # /diagnostics is shared by every vehicle: a node outside the default namespace says
        # which vehicle it is of (car1/acc_outer); the default namespace keeps the bare name
        ns = node.get_namespace().strip('/')
        self._name = f'{ns}/{node.get_name()}' if ns else node.get_name()
        self._last_level: int | None = None

    def tick(self, stamp_ns: int) -> None:
        """Call once per sample; publishes when a period has elapsed since the last report."""
        if self._period_ns <= 0:
            return
        if self._next_ns is not None and stamp_ns < self._next_ns:
            return
        self._next_ns = stamp_ns + self._period_ns
        self.publish(stamp_ns)

    def publish(self, stamp_ns: int) -> None:
        """Publish the node's status now."""
        level, message, values = self._report()
        status = DiagnosticStatus(level=level, name=self._name, message=message,
                                  hardware_id='acc_stack',
                                  values=[KeyValue(key=k, value=f'{v}') for k, v in
                                          values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = to_time(stamp_ns)
        self._pub.publish(msg)
        if level != self._last_level and self._last_level is not None:
            text = (f'status {self._level_name(self._last_level)} -> {self._level_name(level)}: '
                    f'{message}')
            # rclpy ties a severity to a call site, so warnings and infos are logged apart.
            if level >= WARN:
                self._node.get_logger().warning(text)
            else:
                self._node.get_logger().info(text)
        self._last_level = level

    @staticmethod
    def _level_name(level: int) -> str:
        return {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR'}.get(level, str(level))


def fault_level(faults: Counter) -> tuple[int, str]:
    """OK when no fault was counted, ERROR after an alarm (:data:`ALARMS`), WARN otherwise,
    with a one-line summary."""
    bad = {k: v for k, v in faults.items() if v}
    if not bad:
        return OK, 'nominal'
    level = ERROR if any(k in ALARMS for k in bad) else WARN
    return level, 'input faults: ' + ', '.join(f'{k}={v}' for k, v in sorted(bad.items()))


class ProgressReporter:
    """Tell the lockstep simulator how far an out-of-loop consumer has got.

    Publishes a labelled array on ``topic``: its stamp is the oldest latest stamp over the
    ``per_sample`` topics the consumer takes in (so the simulator can bound the lag and wait at
    the end, see vehicle_sim's ``sync_topics``); its fields are the messages received per topic.
    Published once each time the slowest topic passes a multiple of ``every_samples_ns`` of
    sample time, and on a 20 Hz wall timer.  (It was published whenever any topic's message
    stamped at such a multiple came, with new counts each time: a recorder of 16 topics sent 15
    progress messages a boundary where one says it all.)
    """

    def __init__(self, node: Node, topic: str, counted: Sequence[str],
                 per_sample: Sequence[str], every_samples_ns: int = 500_000_000) -> None:
        from acc_common.conversions import fill
        self._fill = fill
        self.received: dict[str, int] = dict.fromkeys(counted, 0)
        self._latest: dict[str, int] = {t: -1 for t in per_sample}
        self._names = list(counted)
        self._msg = labelled_array(tuple(self._names))
        make = getattr(node, 'counted_publisher', node.create_publisher)
        self._pub = make(type(self._msg), topic, topics.SAMPLE_QOS)
        self._last: tuple = (-1, -1)
        self._every_ns = every_samples_ns
        self._next_ns = 0  # the next multiple of every_samples_ns the slowest topic passes
        self._node = node
        self._created = time.monotonic()
        self.subscriptions: list = []
        self._ready = True
        self._timer = node.create_timer(0.05, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def watch(self, subscriptions: Sequence[Any]) -> None:
        """Publish nothing until each of ``subscriptions`` has met a publisher."""
        self.subscriptions = list(subscriptions)
        self._ready = not self.subscriptions

    def _matched(self) -> bool:
        """Every subscription has met at least one publisher (a matched DDS reader)."""
        if not self._ready:
            waiting = [sub.topic_name for sub in self.subscriptions
                       if sub.get_publisher_count() < 1]
            self._ready = not waiting
            if waiting and time.monotonic() - self._created > 2.0:
                self._node.get_logger().info(f'waiting for publishers of {waiting}',
                                             throttle_duration_sec=5.0)
        return self._ready

    def seen(self, topic: str, stamp_ns: int | None) -> None:
        """Count one message of ``topic`` (with its sample stamp, if it is a per-sample topic)."""
        self.received[topic] += 1
        if stamp_ns is not None and topic in self._latest:
            self._latest[topic] = stamp_ns
            if stamp_ns >= self._next_ns:  # this topic passed the boundary; the slowest too?
                slowest = min(self._latest.values())
                if slowest >= self._next_ns:
                    self._next_ns = (slowest // self._every_ns + 1) * self._every_ns
                    self.publish()

    @property
    def stamp_ns(self) -> int:
        return min(self._latest.values()) if self._latest else -1

    @property
    def newest_ns(self) -> int:
        """The newest sample stamp taken in on any followed topic (-1: none yet)."""
        return max(self._latest.values()) if self._latest else -1

    def unfollow(self, topics_: Sequence[str]) -> None:
        """Stop following ``topics_`` (their publisher died): the progress no longer waits for
        them, so the simulator does not either."""
        for topic in topics_:
            self._latest.pop(topic, None)

    def publish(self) -> None:
        """Publish if anything changed; nothing at all until every input is matched, so that
        the simulator (``start_ready_topics``) does not start the drive before this consumer can
        hear it."""
        if not self._matched():
            return
        state = (self.stamp_ns, sum(self.received.values()))
        # Until the first sample, say it again on every tick: this message is the consumer's
        # "ready" (the simulator's start_ready_topics), and a volatile message that went out
        # before the simulator's reader matched would otherwise never reach it.
        if state != self._last or state[0] < 0:
            self._last = state
            self._pub.publish(self._fill(self._msg, state[0],
                                         (self.received[t] for t in self._names)))
