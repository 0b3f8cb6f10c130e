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


def write_report(path: str, node_name: str, published: Counter, extra: dict | None = None) -> None:
    """Write ``{"node", "published": {topic: count}, ...}`` as JSON (for acc-run's summary)."""
    if not path:
        return
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({'node': node_name, 'published': dict(published),
                                      **(extra or {})}, indent=1))


class CountedNode(Node):
    """A Node that counts its publications and reports them when it is destroyed.

    Use :meth:`counted_publisher` for the node's own topics.  With the parameter ``report_path``
    set, ``destroy_node`` writes the counts there as JSON (acc-run compares them with the
    recording).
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
        from acc_common.params import declare_plain
        self._report_path = declare_plain(self, 'report_path', '', 'Where to write this node\'s '
                                          'publication counts as JSON at shutdown; empty = not')

    def counted_publisher(self, msg_type: Any, topic: str, qos: Any) -> CountingPublisher:
        return CountingPublisher(self, msg_type, topic, qos, self.published)

    def report_extra(self) -> dict:
        """More fields for the JSON report: the input faults counted (override to add)."""
        inputs = getattr(self, 'inputs', None)
        return {'faults': dict(inputs.faults)} if inputs is not None else {}

    def destroy_node(self) -> None:
        try:
            write_report(self._report_path, self.get_name(), self.published, self.report_extra())
        finally:
            super().destroy_node()
