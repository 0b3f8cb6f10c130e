"""A client of the Foxglove WebSocket protocol, as Foxglove's app speaks it (on the
``websockets`` library): it connects, takes the server's channel advertisements, subscribes
to every channel, and decodes each message's CDR bytes with the class its advertised schema
names, so a test sees what a viewer would (ws-protocol: JSON ``advertise`` and ``subscribe``,
binary ``message data`` frames: opcode 1, subscription id u32, log time u64, payload)."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from collections import Counter
from typing import Any

SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
MESSAGE_DATA = 0x01


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for a live view to take)."""
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


class FoxgloveClient(threading.Thread):
    """Connects to ``ws://127.0.0.1:port`` (retrying until ``connect_s``), subscribes to every
    channel advertised, and decodes every message until the server closes or ``run_s``:
    :attr:`decoded` per topic, :attr:`errors` what failed to decode, :attr:`channels` each
    advertised channel."""

    def __init__(self, port: int, connect_s: float = 60.0, run_s: float = 300.0) -> None:
        super().__init__(daemon=True)
        self.port, self.connect_s, self.run_s = port, connect_s, run_s
        self.channels: dict[int, dict[str, Any]] = {}
        self.decoded: Counter = Counter()
        self.errors: list[str] = []
        self.subprotocol: str | None = None
        self.connected = threading.Event()
        self.last: dict[str, Any] = {}

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect
        deadline = time.monotonic() + self.connect_s
        while True:
            try:
                ws = connect(f'ws://127.0.0.1:{self.port}', subprotocols=SUBPROTOCOLS,
                             open_timeout=2.0, max_size=None)
                break
            except OSError:
                if time.monotonic() > deadline:
                    self.errors.append('could not connect')
                    return
                time.sleep(0.05)
        self.subprotocol = ws.subprotocol
        self.connected.set()
        classes: dict[int, Any] = {}
        subscribed: dict[int, int] = {}  # subscription id -> channel id
        end = time.monotonic() + self.run_s
        try:
            while time.monotonic() < end:
                try:
                    frame = ws.recv(timeout=1.0)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    self._control(json.loads(frame), ws, classes, subscribed)
                elif frame and frame[0] == MESSAGE_DATA:
                    sub_id, _log_ns = struct.unpack_from('<IQ', frame, 1)
                    self._decode(subscribed.get(sub_id), bytes(frame[13:]), classes)
        except ConnectionClosed:
            pass
        finally:
            ws.close()

    def _control(self, message: dict, ws: Any, classes: dict, subscribed: dict) -> None:
        if message.get('op') != 'advertise':
            return
        from acc_common.graph_topics import message_class
        subscriptions = []
        for channel in message['channels']:
            self.channels[channel['id']] = channel
            try:
                classes[channel['id']] = message_class(channel['schemaName'])
            except (AttributeError, ImportError, ValueError) as err:
                self.errors.append(f'{channel["topic"]}: schema {channel["schemaName"]}: {err}')
                continue
            sub_id = len(subscribed) + 1
            subscribed[sub_id] = channel['id']
            subscriptions.append({'id': sub_id, 'channelId': channel['id']})
        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subscriptions}))

    def _decode(self, channel_id: int | None, payload: bytes, classes: dict) -> None:
        from rclpy.serialization import deserialize_message
        if channel_id is None or channel_id not in classes:
            self.errors.append(f'a message of an unknown subscription ({channel_id})')
            return
        topic = self.channels[channel_id]['topic']
        try:
            self.last[topic] = deserialize_message(payload, classes[channel_id])
        except Exception as err:  # noqa: BLE001 - what a viewer would fail on
            self.errors.append(f'{topic}: {err}')
            return
        self.decoded[topic] += 1
