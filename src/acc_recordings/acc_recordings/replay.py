"""``acc-replay``: republish a recording with its original timing, like ``ros2 bag play``.

Messages go out serialized, as recorded, in log-time order; ``/clock`` is replayed from the
recording, so nodes with ``use_sim_time`` follow the recorded time.

Usage::

    acc-replay RECORDING [--rate F] [--start S] [--topics T ...] [--remap OLD:=NEW ...] [--loop]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from mcap.reader import make_reader

from acc_common.progress import seconds_bar
from acc_recordings.recording import RecordingReadError, check_mcap


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        old, sep, new = item.partition(':=')
        if not sep or not old.startswith('/') or not new.startswith('/'):
            raise ValueError(f'expected /old:=/new, got {item!r}')
        out[old] = new
    return out


def replay(path: str | Path, rate: float = 1.0, start_s: float = 0.0,
           topics: Sequence[str] | None = None, remap: dict[str, str] | None = None,
           loop: bool = False, context=None, should_stop=lambda: False,
           quiet: bool = True) -> dict[str, int]:
    """Publish the recording; returns the number of messages published per (output) topic
    (a bar of the recording's time on a terminal unless ``quiet``)."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from acc_common.graph_topics import message_class
    if not rate > 0 or not math.isfinite(rate):
        raise ValueError(f'--rate must be positive and finite, got {rate}')
    if not math.isfinite(start_s) or start_s < 0:
        raise ValueError(f'--start must be finite and >= 0, got {start_s}')
    remap = remap or {}
    file = check_mcap(path)  # before any ROS: a bad file is one line
    own_context = context is None
    if own_context:
        rclpy.init()
    node = rclpy.create_node('acc_replay', context=context)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    publishers: dict = {}
    counts: dict[str, int] = {}
    try:
        while True:
            with open(file, 'rb') as handle:
                reader = make_reader(handle)
                summary = reader.get_summary()
                if summary is None or summary.statistics is None:
                    raise RecordingReadError(f'{file} is not finalized (acc-bag-recover)')
                first = summary.statistics.message_start_time
                begin = first + int(start_s * 1e9)
                wall0 = time.monotonic()
                shown = seconds_bar((summary.statistics.message_end_time - begin) * 1e-9,
                                    'acc-replay: recording', quiet)
                for schema, channel, message in _messages(reader, file, topics, begin):
                    if should_stop():
                        shown.close()
                        return counts
                    shown.update_to((message.log_time - begin) * 1e-9)
                    out_topic = remap.get(channel.topic, channel.topic)
                    pub = publishers.get(out_topic)
                    if pub is None:
                        pub = publishers[out_topic] = node.create_publisher(
                            message_class(schema.name), out_topic, qos)
                    due = wall0 + (message.log_time - begin) * 1e-9 / rate
                    delay = due - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    pub.publish(message.data)
                    counts[out_topic] = counts.get(out_topic, 0) + 1
                shown.close()
            if not loop:
                return counts
    finally:
        node.destroy_node()
        if own_context:
            rclpy.try_shutdown()


def _messages(reader, file, topics, begin):
    """The recording's messages in log-time order; a corrupt part ends it with
    :class:`RecordingReadError` (after everything before it was published)."""
    try:
        yield from reader.iter_messages(topics=list(topics) if topics else None,
                                        starting_at=begin, log_time_order=True)
    except RecordingReadError:
        raise
    except Exception as err:  # noqa: BLE001 - mcap, zstd and struct errors of a bad file
        raise RecordingReadError(f'{file}: unreadable from here on ({type(err).__name__}: '
                                 f'{err})') from err


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='acc-replay', description=__doc__.splitlines()[0])
    parser.add_argument('recording', help='bag directory or .mcap file')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    parser.add_argument('--start', type=float, default=0.0, metavar='S',
                        help='start this many seconds into the recording')
    parser.add_argument('--topics', nargs='+', help='replay only these topics')
    parser.add_argument('--remap', nargs='+', default=[], metavar='OLD:=NEW')
    parser.add_argument('--loop', action='store_true', help='start over at the end')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        counts = replay(args.recording, args.rate, args.start, args.topics,
                        parse_remaps(args.remap), args.loop, quiet=args.quiet)
    except (ValueError, RecordingReadError) as err:
        print(f'acc-replay: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(f'acc-replay: published {sum(counts.values())} messages on {len(counts)} topics')
    return 0


if __name__ == '__main__':
    sys.exit(main())
