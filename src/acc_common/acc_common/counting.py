"""Publishers that count what they publish, so a run can compare published with recorded."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from rclpy.node import Node


class CountingPublisher:
    """A publisher whose ``publish`` also counts, per topic, in a shared Counter."""

    __slots__ = ('_pub', '_counts', '_topic')

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: Any, counts: Counter):
        self._pub = node.create_publisher(msg_type, topic, qos)
        self._counts = counts
        self._topic = self._pub.topic_name

    def publish(self, msg: Any) -> None:
        self._pub.publish(msg)
        self._counts[self._topic] += 1

    @property
    def topic_name(self) -> str:
        return self._topic

    def get_subscription_count(self) -> int:
        return self._pub.get_subscription_count()

    def wait_for_all_acked(self, timeout_s: float) -> bool:
        """Block until every matched reliable reader acknowledged all that was published."""
        from rclpy.duration import Duration
        return self._pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))


def write_report(path: str, node_name: str, published: Counter, extra: dict | None = None) -> None:
    """Write ``{"node", "published": {topic: count}, ...}`` as JSON (for acc-run's summary)."""
    if not path:
        return
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({'node': node_name, 'published': dict(published),
                                      **(extra or {})}, indent=1))


#: How often a node looks at its writers' matched readers [s, wall time].
MATCH_POLL_S = 0.1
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
    def io(cls, params: dict) -> tuple[tuple, tuple]:
        """``(inputs, outputs)`` given the node's ROS parameters (override where they matter)."""
        return cls.INPUTS, cls.OUTPUTS

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.published: Counter = Counter()
        self._writers: dict[str, CountingPublisher] = {}  # counted writers, by topic
        from acc_common.params import declare_plain
        self._report_path = declare_plain(self, 'report_path', '', 'Where to write this node\'s '
                                          'publication counts as JSON at shutdown; empty = not')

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
        self._matched_msg = DiagnosticStatus(name=self.get_name(), hardware_id='acc_stack',
                                             message='readers matched to each writer')
        self._matched_pub = self.create_publisher(DiagnosticStatus, topics.WRITERS_MATCHED,
                                                  topics.MATCHED_QOS)
        self._matched_timer = self.create_timer(
            MATCH_POLL_S, self._report_matches, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def writers_matched(self) -> dict[str, int]:
        """Readers DDS has matched to each of this node's counted writers, by topic."""
        return {t: pub.get_subscription_count() for t, pub in self._writers.items()}

    def _report_matches(self) -> None:
        counts = self.writers_matched()
        if counts == self._matched_last:
            return
        from diagnostic_msgs.msg import KeyValue
        self._matched_last = counts
        self._matched_msg.values = [KeyValue(key=t, value=str(n)) for t, n in counts.items()]
        self._matched_pub.publish(self._matched_msg)

    def report_extra(self) -> dict:
        """More fields for the JSON report: the input faults counted (override to add)."""
        inputs = getattr(self, 'inputs', None)
        return {'faults': dict(inputs.faults)} if inputs is not None else {}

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
            write_report(self._report_path, self.get_name(), self.published,
                         {**self.report_extra(), **({'unacknowledged': late} if late else {})})
        finally:
            super().destroy_node()
