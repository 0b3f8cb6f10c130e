"""The drive live in Foxglove: every topic of the graph on a Foxglove WebSocket server.

A node (``live_view``) subscribes to the graph's topics as the recorder does (the writer check
and, on an authenticated drive, each message's MAC first: what does not verify is counted and
not served) and hands each message's CDR bytes, unchanged, to a channel of the Foxglove SDK's
server (``foxglove-sdk``, no C++ bridge), with the same ``ros2msg`` schema the recordings
carry, so Foxglove's own panels decode them.  The derived standard topics (poses, twists,
``/acc/accel_ref``, ``/powertrain/status``) are rebuilt from the messages they come from, as
the recorder rebuilds them: serving them costs the graph nothing.  The server listens on
127.0.0.1 only.

``acc-run --live [PORT]`` serves its own drive; ``acc-live`` joins any running graph (with
the drive's ``drive.key``, or ``--unauthenticated`` beside a drive run so).  Open Foxglove,
"Open connection", ``ws://127.0.0.1:8765``, and the layout ``docs/foxglove/acc_layout.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from typing import Any, Sequence

from rclpy.node import Node

from acc_common import topics
from acc_common.conversions import MalformedMessage
from acc_common.derived import SerializedDerived
from acc_common.graph_topics import (GRAPH_TOPICS, PARAMETER_EVENTS, graph_topic,
                                     message_class, rebuilt_from, subscribed)
from acc_recordings.bag import message_definition, stamp_reader

#: The port Foxglove opens by default.
DEFAULT_PORT = 8765
#: What is served: every graph topic but rclpy's own parameter events (the recording keeps
#: those for what-if; a live view has nothing to show of them).
SERVED = tuple(t for t in GRAPH_TOPICS if t != PARAMETER_EVENTS)


class LiveNode(Node):
    """Serves ``names`` (default :data:`SERVED`) on a Foxglove WebSocket server at
    ``127.0.0.1:port``; :attr:`served` counts what went out per topic, :attr:`untrusted` what
    was not served (a writer the graph does not expect, or no valid MAC)."""

    def __init__(self, port: int = DEFAULT_PORT, names: Sequence[str] | None = None,
                 trusted: str = '', message_key: Any = None, **kwargs: Any) -> None:
        super().__init__('live_view', **kwargs)
        import foxglove

        from acc_common.trust import (WriterCheck, trusted_subscription, trusted_writers,
                                      writers_of)
        self.message_key = message_key
        self.served: Counter = Counter()
        self.untrusted: Counter = Counter()
        self.malformed: Counter = Counter()
        names = list(names or SERVED)
        unknown = [t for t in names if graph_topic(t) is None]
        if unknown:
            raise ValueError(f'live view: {unknown} are not topics of the graph')
        self.foxglove_context = foxglove.Context()  # (Node.context is rclpy's)
        self.server = foxglove.start_server(name='acc_stack live view', host='127.0.0.1',
                                            port=port, context=self.foxglove_context)
        self.port = self.server.port
        schemas: dict[str, Any] = {}
        self._channels: dict[str, Any] = {}
        for name in names:
            type_name = GRAPH_TOPICS[graph_topic(name) or name]
            if type_name not in schemas:
                schemas[type_name] = foxglove.Schema(
                    name=type_name, encoding='ros2msg',
                    data=message_definition(type_name).encode('utf-8'))
            self._channels[name] = foxglove.Channel(name, schema=schemas[type_name],
                                                    message_encoding='cdr',
                                                    context=self.foxglove_context)
        #: per source topic, the derived topics rebuilt from it: (name, graph topic)
        self._rebuild = rebuilt_from(names)
        self._derived = SerializedDerived()
        sources = subscribed(names)
        check = WriterCheck(trusted_writers(trusted, sources),
                            lambda t: writers_of(self, topics.local(t)), self.get_namespace())
        self._subs = [trusted_subscription(
            self, check, message_class(GRAPH_TOPICS[graph_topic(t) or t]), t,
            self._callback(t, t in self._channels), topics.SAMPLE_QOS, self._untrusted,
            raw=True) for t in sources]
        self.get_logger().info(f'live view on ws://127.0.0.1:{self.port}: {len(names)} '
                               'channels (Foxglove: Open connection, Foxglove WebSocket)')

    def _callback(self, topic: str, serve: bool):
        channel = self._channels[topic] if serve else None
        stamp_of = stamp_reader(GRAPH_TOPICS[graph_topic(topic) or topic])
        rebuild = self._rebuild.get(topic, [])
        source = graph_topic(topic) or topic
        derived = self._derived

        def receive(data: bytes) -> None:
            try:
                stamp = stamp_of(data) if stamp_of else time.time_ns()
            except Exception:  # noqa: BLE001 - served as it came, stamped now
                self.malformed[topic] += 1
                stamp = time.time_ns()
            if channel is not None:
                channel.log(data, log_time=stamp)
                self.served[topic] += 1
            if rebuild:
                try:
                    rebuilt = derived.rebuild(source, data, stamp, rebuild)
                except MalformedMessage:  # not its node's layout: nothing rebuilt
                    self.malformed[topic] += 1
                    return
                for name, message in rebuilt:
                    self._channels[name].log(message, log_time=stamp)
                    self.served[name] += 1
        return receive

    def _untrusted(self, topic: str, writer: str, msg: Any) -> None:
        self.untrusted[topic] += 1

    def has_viewers(self) -> bool:
        """Whether any client is subscribed to any channel."""
        return any(channel.has_sinks() for channel in self._channels.values())

    def close(self) -> None:
        """Stop the server (the node itself is destroyed by its owner)."""
        self.server.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """acc-live: serve a running graph's topics live until Ctrl-C."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from acc_common.runtime import ensure_loopback
    parser = argparse.ArgumentParser(prog='acc-live', description=(
        'Serve a running ACC graph live to Foxglove (a WebSocket server on 127.0.0.1) until '
        'Ctrl-C: every topic, as CDR with the recordings\' ros2msg schemas.'))
    parser.add_argument('--port', type=int, default=DEFAULT_PORT,
                        help=f'the server\'s port on 127.0.0.1 (default {DEFAULT_PORT})')
    parser.add_argument('--key-file', help='the drive\'s key (RUN/drive.key): served are only '
                        'the messages it verifies')
    parser.add_argument('--unauthenticated', action='store_true',
                        help='no key: every message whose writer is the graph\'s node is '
                        'served (beside a drive run with --unauthenticated)')
    parser.add_argument('--namespace', default='', help='the graph\'s namespace (a car of a '
                        'platoon: /car1)')
    args = parser.parse_args(argv)
    if not 1 <= args.port <= 65535:
        print('acc-live: --port must be 1..65535', file=sys.stderr)
        return 2
    if (args.key_file is None) == (not args.unauthenticated):
        print('acc-live: give --key-file RUN/drive.key, or --unauthenticated', file=sys.stderr)
        return 2
    key = None
    if args.key_file is not None:
        from acc_common.trust import KeyError_, load_key_file
        try:
            key = load_key_file(args.key_file)
        except KeyError_ as err:
            print(f'acc-live: {err}', file=sys.stderr)
            return 2
    ensure_loopback()
    rclpy.init()
    try:
        node = LiveNode(args.port, message_key=key, namespace=args.namespace or None)
    except (OSError, RuntimeError, ValueError) as err:
        print(f'acc-live: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    print(f'acc-live: serving on ws://127.0.0.1:{node.port} (Ctrl-C ends)', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f'acc-live: served {sum(node.served.values())} messages, '
              f'{sum(node.untrusted.values())} not trusted', flush=True)
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
