"""The out-of-loop consumers' progress (acc_common.node_tools.ProgressReporter): when it is
published, with no ROS graph (the node is a stand-in that hands out a recording publisher)."""

from __future__ import annotations

import pytest

from acc_common.node_tools import ProgressReporter

STEP_NS = 10_000_000  # 100 Hz
EVERY_NS = 500_000_000


class _Publisher:
    def __init__(self) -> None:
        self.sent: list[tuple[float, ...]] = []

    def publish(self, msg) -> None:
        self.sent.append(tuple(msg.data))


class _Node:
    """What ProgressReporter asks of its node: a publisher and a timer (never fired here)."""

    def __init__(self) -> None:
        self.pub = _Publisher()

    def create_publisher(self, msg_type, topic, qos):
        return self.pub

    def create_timer(self, period_s, callback, clock=None):
        return None


def _reporter(per_sample: list[str], counted: list[str] | None = None):
    node = _Node()
    return ProgressReporter(node, '/x/progress', counted or per_sample, per_sample,
                            EVERY_NS), node.pub.sent


def _drive(reporter: ProgressReporter, topics: list[str], samples: int) -> None:
    """Every topic's message of each sample in turn, as a recorder takes them in."""
    for k in range(samples):
        for topic in topics:
            reporter.seen(topic, k * STEP_NS)


def test_one_message_a_boundary_whatever_the_number_of_topics() -> None:
    topics = [f'/t{i}' for i in range(16)]
    reporter, sent = _reporter(topics)
    _drive(reporter, topics, 201)  # 0 .. 2.00 s: the boundaries 0, 0.5, 1.0, 1.5, 2.0 s
    assert [round(m[0], 3) for m in sent] == [0.0, 0.5, 1.0, 1.5, 2.0]
    # each says the counts once the slowest topic has its boundary sample: all of them
    assert [m[1:] for m in sent] == [(k * 50 + 1,) * 16 for k in range(5)]


def test_a_boundary_is_said_when_the_slowest_topic_reaches_it() -> None:
    reporter, sent = _reporter(['/fast', '/slow'])
    for k in range(60):
        reporter.seen('/fast', k * STEP_NS)
    assert [m[0] for m in sent] == []  # /slow has nothing yet: the progress is -1
    for k in range(51):
        reporter.seen('/slow', k * STEP_NS)
    assert [round(m[0], 3) for m in sent] == [0.0, 0.5]


def test_a_skipped_boundary_sample_is_said_at_the_next_sample() -> None:
    """A consumer that never gets the boundary's own sample (a lost message) still says its
    progress once past it, not only on the wall timer."""
    reporter, sent = _reporter(['/a'])
    for k in (0, 1, 49, 51, 52, 101):
        reporter.seen('/a', k * STEP_NS)
    assert [round(m[0], 3) for m in sent] == [0.0, 0.51, 1.01]


def test_counted_topics_that_are_not_followed_never_publish_by_themselves() -> None:
    reporter, sent = _reporter(['/a'], counted=['/a', '/diagnostics'])
    for _ in range(5):
        reporter.seen('/diagnostics', None)
    assert sent == []
    reporter.seen('/a', 0)
    assert sent == [(0.0, 1.0, 5.0)]


@pytest.mark.parametrize('unfollowed', [['/slow'], ['/slow', '/other']])
def test_an_unfollowed_topic_no_longer_holds_the_progress(unfollowed) -> None:
    reporter, sent = _reporter(['/fast', '/slow', '/other'])
    for k in range(60):
        reporter.seen('/fast', k * STEP_NS)
        if k < 5:
            reporter.seen('/slow', k * STEP_NS)
        reporter.seen('/other', k * STEP_NS)
    assert [round(m[0], 3) for m in sent] == [0.0]
    reporter.unfollow(unfollowed)
    reporter.seen('/fast', 60 * STEP_NS)
    # said at once, with the slowest of the topics still followed (/other took 0.59 s in)
    assert len(sent) == 2 and round(sent[-1][0], 3) == (0.6 if '/other' in unfollowed else 0.59)
