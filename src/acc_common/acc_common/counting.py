"""Publishers that count what they publish, so a run can compare published with recorded."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.serialization import serialize_message

from acc_common.latency import samples as latency_samples, spread_ms


class CountingPublisher:
    """A publisher whose ``publish`` also counts, per topic, in a shared Counter, and signs
    what it publishes with the node's ``message_key`` (acc_common.trust), if it has one: a
    message object is serialized first, bytes are taken as they are.  Published from within
    an input's callback (acc_common.trust.trusted_subscription marks the node as serving the
    input that arrived at ``node.serving_ns``), the wall time from that input's arrival to
    this publication is the node's latency for the topic (:func:`latency_figures`)."""

    __slots__ = ('_pub', '_counts', '_topic', '_key', '_node', '_latency')

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: Any, counts: Counter):
        from acc_common.topics import local
        self._pub = node.create_publisher(msg_type, local(topic), qos)
        self._counts = counts
        self._topic = self._pub.topic_name
        from acc_common.trust import UNSIGNED_TOPICS
        self._key = (None if self._topic in UNSIGNED_TOPICS
                     else getattr(node, 'message_key', None))
        self._node = node
        latency = getattr(node, 'output_latency_ns', None)
        if latency is None:
            latency = {}  # topic -> acc_common.latency.samples()
            try:
                setattr(node, 'output_latency_ns', latency)
            except AttributeError:  # a node class that takes no new attributes: not measured
                pass
        self._latency = latency.setdefault(self._topic, latency_samples())

    def publish(self, msg: Any) -> None:
        key = self._key
        if key is not None:
            if not isinstance(msg, bytes):
                msg = serialize_message(msg)
            msg = key.sign(self._topic, msg)
        self._pub.publish(msg)
        self._counts[self._topic] += 1
        since = getattr(self._node, 'serving_ns', None)
        if since is not None:
            self._latency.append(time.perf_counter_ns() - since)

    @property
    def topic_name(self) -> str:
        return self._topic

    def get_subscription_count(self) -> int:
        return self._pub.get_subscription_count()

    def wait_for_all_acked(self, timeout_s: float) -> bool:
        """Block until every matched reliable reader acknowledged all that was published."""
        from rclpy.duration import Duration
        return self._pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))


def latency_figures(node: Any) -> dict[str, dict[str, float | int]]:
    """Per topic the node published from its inputs' callbacks: the number of such messages
    and the median, 99th percentile and maximum of the wall time from the input's arrival to
    the publication [ms] (the node's own latency: verification, its law, signing)."""
    return {topic: spread_ms(samples) for topic, samples in
            (getattr(node, 'output_latency_ns', None) or {}).items() if samples}


def _plain(value: Any) -> Any:
    """A parameter value as JSON holds it (arrays as lists)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return [_plain(v) for v in value]


def write_report(path: str, node_name: str, published: Counter, extra: dict | None = None) -> None:
    """Write ``{"node", "published": {topic: count}, ...}`` as JSON (for acc-run's summary)."""
    if not path:
        return
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps({'node': node_name, 'published': dict(published),
                                          **(extra or {})}, indent=1))
    except OSError as err:  # a full disk: the node still shuts down cleanly; acc-run says so
        import sys
        print(f'[ERROR] {node_name}: could not write its report to {path}: '
              f'{err.strerror or err}', file=sys.stderr)


#: How often a node looks at its writers' matched readers [s, wall time].
MATCH_POLL_S = 0.1
#: Once the counts have not changed for ``MATCH_IDLE_AFTER_S``, they are looked at every
#: ``MATCH_POLL_IDLE_S`` only (back to ``MATCH_POLL_S`` at the next change): a graph that has
#: connected wakes each node once a second for this, not ten times (a platoon of 31 nodes in
#: one process spent ~2 % of its time here).
MATCH_IDLE_AFTER_S = 3.0
MATCH_POLL_IDLE_S = 1.0
_POLL_NS, _POLL_IDLE_NS = round(MATCH_POLL_S * 1e9), round(MATCH_POLL_IDLE_S * 1e9)
#: How long a node being destroyed waits for its readers to acknowledge its last messages [s].
FLUSH_TIMEOUT_S = 2.0


def matched_report(msg: Any) -> tuple[str, dict[str, int]]:
    """``(node, {topic: matched readers})`` of a /acc_graph/writers_matched message."""
    return msg.name, {kv.key: int(kv.value) for kv in msg.values}


class CountedNode(Node):
    """A Node that counts its publications and reports them when it is destroyed.

    Use :meth:`counted_publisher` for the node's own topics.  With the parameter ``report_path``
    set, ``destroy_node`` writes the counts there as JSON (acc-run compares them with the
    recording).

    It also says, on ``/acc_graph/writers_matched`` (a DiagnosticStatus named after the node,
    one key per topic, the value the number of readers matched to its writer), what DDS has
    connected on the writing side, each time that changes (looked at every ``MATCH_POLL_S``
    of wall time).  A reader matched to a writer does not mean the writer is matched to the
    reader: the graph counts and a reader's matches are seen by the subscriber, and this
    machine has shown writers that stayed unmatched for seconds after their readers had
    matched, so that everything they wrote meanwhile went nowhere.  The simulator does not
    start until every node of the graph reports each writer matched (its
    ``start_matched_nodes``).
    """

    #: Topics the node subscribes to and publishes with its default parameters.
    INPUTS: tuple = ()
    OUTPUTS: tuple = ()

    @classmethod
    def declared_parameters(cls, name: str | None = None) -> list[str]:
        """The parameters a node of this class declares (built once, quietly, in a context of
        its own and destroyed): what a tool checks an override's name against."""
        import rclpy
        from rclpy.context import Context
        from rclpy.logging import LoggingSeverity, set_logger_level
        from rclpy.parameter import Parameter
        ctx = Context()
        rclpy.init(context=ctx, args=[])
        try:
            node_name = name or getattr(cls, 'NODE_NAME', None)
            if node_name:
                set_logger_level(node_name, LoggingSeverity.ERROR)
            build: Any = cls  # a concrete node class: its own __init__ names itself
            node = build(context=ctx, parameter_overrides=[Parameter('unauthenticated',
                                                                     value=True)])
            try:
                return sorted(node._parameters)
            finally:
                node.destroy_node()
                if node_name:
                    set_logger_level(node_name, LoggingSeverity.INFO)
        finally:
            ctx.try_shutdown()

    @classmethod
    def io(cls, params: dict) -> tuple[tuple, tuple]:
        """``(inputs, outputs)`` given the node's ROS parameters (override where they matter)."""
        return cls.INPUTS, cls.OUTPUTS

    #: The default of ``exit_with_drive``: off.  On by default, every node of a platoon
    #: started by hand left at the same moment as the simulator, and one of them hung in the
    #: process's teardown (Fast DDS destroying a participant while its peers go) until it was
    #: killed 40 s later, in a clean-clone CI run; asked for, a node ends with the drive.
    EXIT_WITH_DRIVE = False

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.published: Counter = Counter()
        self._writers: dict[str, CountingPublisher] = {}  # counted writers, by topic
        from acc_common.params import declare_plain
        self.message_key = self._message_key(declare_plain(
            self, 'key_file', '', 'The drive\'s message key (acc-run writes one per drive, mode '
            '0600): every message this node publishes is signed with it and every one it takes '
            'verified (acc_common.trust); empty: unauthenticated must be set'),
            declare_plain(self, 'unauthenticated', False, 'Run without a key_file: no message '
                          'is signed or verified, a writer\'s node name is all that is checked '
                          '(said at start-up)'))
        self._report_path = declare_plain(self, 'report_path', '', 'Where to write this node\'s '
                                          'publication counts as JSON at shutdown; empty = not')
        self._trusted_text = declare_plain(
            self, 'trusted_writers', '', 'Writers this node accepts on its inputs, over the '
            'graph\'s defaults: "/topic=node[|node...],..."; "*" accepts any writer (see '
            'acc_common.trust)')
        self._writer_check = None
        self._tunable = declare_plain(
            self, 'tunable', False, 'Accept parameter changes from outside once the drive has '
            'started, each one logged, in the report and named in acc-run\'s summary (a tuned '
            'drive is not a plain ok); off, they are refused (get, list and describe keep '
            'working)')
        #: run_node ends the node once the simulator says its drive has ended
        self.exit_with_drive = declare_plain(
            self, 'exit_with_drive', self.EXIT_WITH_DRIVE, 'End this node (started by itself: '
            'ros2 run, python -m) once the simulator says on its last /diagnostics, signed, '
            'that its drive has ended; false (the default) keeps it for the next drive (it '
            'follows a simulator that starts again at t = 0) until Ctrl-C; acc-run ends its '
            'nodes itself')
        self._parameters_locked = False
        #: parameter changes refused / taken since the lock, ``{'t_s', 'name', 'value'}`` each
        self.parameters_refused: list[dict] = []
        self.parameters_tuned: list[dict] = []
        self.add_on_set_parameters_callback(self._guard_parameters)
        self.add_post_set_parameters_callback(self._note_tuned)

    def _message_key(self, key_file: str, unauthenticated: bool):
        """The key of ``key_file``; None, said, when running ``unauthenticated``; a
        ConfigError (one line) for neither or a file that is not a usable key."""
        from acc_common.config import ConfigError
        from acc_common.trust import KeyError_, load_key_file
        if key_file:
            try:
                return load_key_file(key_file)
            except KeyError_ as err:
                raise ConfigError(str(err)) from None
        if not unauthenticated:
            raise ConfigError(f'{self.get_name()}: no key_file, and unauthenticated is not set: '
                              'acc-run gives each drive a key; to run a node without one, say '
                              'so (-p unauthenticated:=true)')
        self.get_logger().warning('UNAUTHENTICATED: no message key (unauthenticated:=true); '
                                  'messages are neither signed nor verified, a writer\'s node '
                                  'name is all that is checked')
        return None

    def drive_end(self) -> Any:
        """A future done once the simulator's last /diagnostics says its drive has ended
        (``ended``), from the simulator itself (signed, its own status), so an outsider's
        status cannot end the node."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.task import Future

        from acc_common import topics
        from acc_common.trust import identifying_check, is_own, trusted_subscription
        done: Future = Future()

        def receive(msg: Any, writer: str) -> None:
            for status in msg.status:
                if (status.name == 'vehicle_sim' and is_own(writer, status.name)
                        and any(kv.key == 'ended' for kv in status.values)
                        and not done.done()):
                    ended = next(kv.value for kv in status.values if kv.key == 'ended')
                    self.get_logger().info(f'the simulator\'s drive has ended ({ended}): '
                                           'ending (exit_with_drive)')
                    done.set_result(ended)
        self._drive_end_sub = trusted_subscription(
            self, identifying_check(self, [topics.DIAGNOSTICS]), DiagnosticArray,
            topics.DIAGNOSTICS, receive, topics.SAMPLE_QOS, lambda *a: None, with_writer=True)
        return done

    def lock_parameters(self) -> None:
        """The node is built and the drive about to start: from now on a parameter change from
        outside (``ros2 param set``, any SetParameters call) is refused, or with ``tunable``
        taken and named.  rclpy's parameter services do not say who calls them, so every
        change counts as from outside; the node's own parameters are all read at start-up."""
        self._parameters_locked = True
        self.announce_parameters()

    def announce_parameters(self) -> None:
        """Say on ``/acc_graph/parameters`` which parameters this node runs with (JSON
        ``{"node", "parameters"}``, signed like its other messages, the latest kept for late
        joiners): the recorder stores a node's parameters from the node itself, not from
        whichever process answers the parameter services under its name."""
        from std_msgs.msg import String

        from acc_common import topics
        if getattr(self, '_parameters_pub', None) is None:
            self._parameters_pub = CountingPublisher(self, String, topics.PARAMETERS,
                                                     topics.PARAMETERS_QOS, Counter())
        values = {name: _plain(p.value) for name, p in sorted(self._parameters.items())}
        self._parameters_pub.publish(String(data=json.dumps(
            {'node': self.get_fully_qualified_name(), 'parameters': values})))

    def _changes(self, parameters: list) -> tuple[list[dict], str]:
        """The changes asked for, ``{'t_s', 'name', 'value'}`` each, and a line naming them."""
        t_s = self.get_clock().now().nanoseconds * 1e-9
        out = []
        for p in parameters:
            value = p.value
            if not isinstance(value, (bool, int, float, str)) and value is not None:
                value = list(value)
            out.append({'t_s': round(t_s, 6), 'name': p.name, 'value': value})
        return out, ', '.join(f'{c["name"]}={c["value"]}' for c in out)

    def _guard_parameters(self, parameters: list):
        from rcl_interfaces.msg import SetParametersResult
        if not self._parameters_locked or self._tunable:
            return SetParametersResult(successful=True)
        changes, text = self._changes(parameters)
        self.parameters_refused.extend(changes)
        self.get_logger().warning(f'refused a parameter change from outside: {text} (the '
                                  'parameters are locked while the drive runs)')
        return SetParametersResult(
            successful=False, reason='parameters are locked while the drive runs; '
            'start the node with tunable:=true (acc-run --tunable NODE) to tune it')

    def _note_tuned(self, parameters: list) -> None:
        if not self._parameters_locked or not self._tunable:
            return
        changes, text = self._changes(parameters)
        self.parameters_tuned.extend(changes)
        self.get_logger().warning(f'tuned while driving (tunable): {text}')
        self.announce_parameters()

    @property
    def writer_check(self):
        """The :class:`~acc_common.trust.WriterCheck` of this node's inputs."""
        if self._writer_check is None:
            from acc_common.config import ConfigError
            from acc_common.trust import (WriterCheck, WritersError, trusted_writers,
                                          writers_of)
            inputs = self.io(self._param_values())[0]
            try:
                allowed = trusted_writers(self._trusted_text, inputs)
            except WritersError as err:
                raise ConfigError(str(err)) from err
            from acc_common.topics import local
            self._writer_check = WriterCheck(allowed, lambda t: writers_of(self, local(t)),
                                             self.get_namespace())
        return self._writer_check

    def _param_values(self) -> dict:
        return {name: p.value for name, p in self._parameters.items()}

    def create_trusted_subscription(self, msg_type, topic: str, callback, qos, on_reject,
                                    **kwargs):
        """A subscription that hands ``callback(msg)`` only the messages of ``topic`` whose
        writer this node trusts (see :func:`trusted_subscription`)."""
        from acc_common.trust import trusted_subscription
        return trusted_subscription(self, self.writer_check, msg_type, topic, callback, qos,
                                    on_reject, **kwargs)

    def counted_publisher(self, msg_type: Any, topic: str, qos: Any) -> CountingPublisher:
        pub = CountingPublisher(self, msg_type, topic, qos, self.published)
        if not self._writers:  # the first writer: from now on, say what it has matched
            self._start_match_reports()
        self._writers[pub.topic_name] = pub
        return pub

    def _start_match_reports(self) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.clock import Clock, ClockType

        from acc_common import topics
        self._matched_last: dict[str, int] | None = None
        self._matched_since = 0.0  # monotonic time of the last change reported
        self._matched_msg = DiagnosticStatus(name=self.get_name(), hardware_id='acc_stack',
                                             message='readers matched to each writer')
        # signed like the node's own topics (the simulator's start waits on them), not counted
        self._matched_pub = CountingPublisher(self, DiagnosticStatus, topics.WRITERS_MATCHED,
                                              topics.MATCHED_QOS, Counter())
        self._matched_timer = self.create_timer(
            MATCH_POLL_S, self._report_matches, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def writers_matched(self) -> dict[str, int]:
        """Readers DDS has matched to each of this node's counted writers, by topic."""
        return {t: pub.get_subscription_count() for t, pub in self._writers.items()}

    def _report_matches(self) -> None:
        counts = self.writers_matched()
        now = time.monotonic()
        changed = counts != self._matched_last
        if changed:
            self._matched_since = now
        idle = now - self._matched_since > MATCH_IDLE_AFTER_S
        period = _POLL_IDLE_NS if idle else _POLL_NS
        if self._matched_timer.timer_period_ns != period:
            self._matched_timer.timer_period_ns = period
        if not changed:
            return
        from diagnostic_msgs.msg import KeyValue
        self._matched_last = counts
        self._matched_msg.values = [KeyValue(key=t, value=str(n)) for t, n in counts.items()]
        self._matched_pub.publish(self._matched_msg)

    def report_extra(self) -> dict:
        """More fields for the JSON report: the input faults counted (override to add)."""
        inputs = getattr(self, 'inputs', None)
        extra: dict = {'faults': dict(inputs.faults)} if inputs is not None else {}
        latency = latency_figures(self)
        if latency:
            extra['latency'] = latency
        if getattr(self, 'parameters_refused', None) or getattr(self, 'parameters_tuned', None):
            extra['parameters'] = {'refused': self.parameters_refused,
                                   'tuned': self.parameters_tuned}
        return extra

    def flush_writers(self, timeout_s: float = FLUSH_TIMEOUT_S) -> list[str]:
        """Wait (at most ``timeout_s`` in all) until the readers of every counted writer have
        acknowledged what it sent; returns the topics that still had messages in flight.

        Destroying a writer drops what its reliable readers have not acknowledged yet, so a
        node that published its last message (e.g. the simulator's final /diagnostics) and
        was destroyed at once could lose it; acc-run counts that as lost.
        """
        import time
        deadline = time.monotonic() + timeout_s
        late = []
        for topic, pub in self._writers.items():
            try:
                if not pub.wait_for_all_acked(max(0.0, deadline - time.monotonic())):
                    late.append(topic)
            except Exception:  # noqa: BLE001 - a writer whose context is already gone
                continue
        return late

    def destroy_node(self) -> None:
        try:
            late = self.flush_writers()
            if late:
                self.get_logger().warning(f'destroyed with messages not acknowledged by all '
                                          f'readers on {late}')
            # the CPU of the node's process so far (every thread; in one process, all nodes')
            write_report(self._report_path, self.get_name(), self.published,
                         {**self.report_extra(), **({'unacknowledged': late} if late else {}),
                          'process_cpu_s': round(time.process_time(), 3)})
        finally:
            super().destroy_node()
