"""acc-run's own node: the drive's series live from the topics (--no-record), and the
recorder's progress.  The series are those a recording gives (acc_recordings.series)."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from acc_common import topics
from acc_common.fields import LABELLED_FIELDS
from acc_common.node_tools import ProgressReporter
from acc_recordings.series import LESSON_GRAPH_TOPICS, SERIES_SPEC, assemble

#: Progress of the live monitor, for the simulator's sync (see ProgressReporter).
MONITOR_PROGRESS = topics.MONITOR_PROGRESS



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
