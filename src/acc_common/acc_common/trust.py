"""Message authentication on the graph's bus, as AUTOSAR SecOC does where the transport has none
(the cores need no ROS graph).

Fast DDS as PyPI ships it has no security plugins (docs/threat_model.md), so a node name is all
DDS says of a writer, and any process on the domain can take one.  Each drive gets a fresh key
(:func:`new_key_file`: 32 random bytes, a file of mode 0600 in the run directory, readable by
the drive's own processes, that is by the user who started it); every message a graph node
publishes carries a MAC over its topic and its bytes, and every node verifies it before anything
else.

**Where the MAC goes.**  After the message's CDR bytes, as SecOC appends its authenticator to
the PDU: 0-3 zero bytes that make the whole a multiple of 4 bytes (Fast DDS pads a payload to
that between processes, after the trailer, where a verifier would not find it), the 3-byte tag
:data:`MAGIC` and the count of those zero bytes, then the first :data:`MAC_BYTES` (16) bytes of
``HMAC-SHA256(key, topic + NUL + message bytes)``.
CDR readers stop where the message type ends, so rclpy, the recorder, Foxglove and ``ros2
topic echo`` read the message as it is and never see the trailer; the topic in the MAC keeps a
message of one topic from being replayed on another.  Freshness is the sample stamp inside the
message, which every consumer already holds against the last sample (a replayed old sample is
``stale``); nothing else in the message needs it.

What it does not stop: a process running as the same user can read the key file (the threat
model says so); a message whose bytes and MAC are copied unchanged onto the same topic is the
same message (the consumers' stamp rules judge it).

**Who may write what** (:class:`WriterCheck`, :data:`DEFAULT_WRITERS`) is the second line: each
consumer also checks the *writer* of every message, the endpoint GID DDS delivers with it,
looked up in the ROS graph; its node must be one the graph's wiring expects on the topic (or the
node's ``trusted_writers``).  A node name is not a credential (any process can take one): the
MAC is.  :func:`trusted_subscription` is the one interface every consumer uses for both (a
node's ``create_trusted_subscription``); publishers sign through
:class:`acc_common.counting.CountingPublisher`.  Everything here but that subscription works
without a ROS graph (the graph lookup is injected), so it is testable alone.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Collection, Iterable, Mapping

from acc_common import topics
from acc_common.topics import namespace_of

#: The bytes of a key.
KEY_BYTES = 32
#: Topics that carry no MAC: ``/clock`` is a fixed-size message (rosgraph_msgs/Clock), and
#: Fast DDS refuses a payload longer than its type ("cannot publish data"); nothing moves the
#: car on it (the nodes pace on the simulator's state stamps).  rclpy's own
#: ``/parameter_events`` and ``/rosout`` are not the graph's to sign.
UNSIGNED_TOPICS = frozenset({'/clock', '/parameter_events', '/rosout'})
#: The tag of the trailer (then a byte: the zero bytes before it), and the bytes of the MAC after
#: it (SecOC truncates too).
MAGIC = b'MAC'
MAC_BYTES = 16
TRAILER_BYTES = len(MAGIC) + 1 + MAC_BYTES  # without the alignment's zero bytes


#: Signed messages a key remembers per topic as verified (:class:`MessageKey`): more than the
#: subscriptions of one process take of one sample before the next.
KNOWN_PER_TOPIC = 8

_ZEROS = tuple(b'\x00' * k for k in range(4))
_TAGS = tuple(MAGIC + bytes([k]) for k in range(4))


class KeyError_(ValueError):
    """A key file that cannot be used (missing, readable by others, not a key)."""


class MessageKey:
    """A drive's key: :meth:`sign` appends the trailer to a message's bytes, :meth:`verify`
    gives them back without it, or None when the trailer is missing or wrong.

    One process holds one object per key (:func:`load_key_file`), and it remembers, per topic,
    the last :data:`KNOWN_PER_TOPIC` signed messages it signed or verified: the same bytes
    arriving at a second subscription of the process (the recorder's, the supervisor's) are
    the bytes already verified, found by one dictionary lookup (a hash and a compare of every
    byte) instead of a second HMAC. Only bytes whose MAC this key computed are ever kept."""

    __slots__ = ('_topics', '_key', '_known')

    def __init__(self, key: bytes) -> None:
        if len(key) < 16:
            raise KeyError_(f'a key of {len(key)} bytes; at least 16 are needed')
        self._key = bytes(key)
        self._topics: dict[str, Any] = {}  # an HMAC with the topic already hashed in
        self._known: dict[str, dict[bytes, bytes]] = {}  # topic -> signed bytes -> payload

    def _mac(self, topic: str, payload: bytes) -> bytes:
        started = self._topics.get(topic)
        if started is None:
            mac = hmac.new(self._key, topic.encode('utf-8') + b'\x00', hashlib.sha256)
            # the C object under the wrapper where there is one: a third less per message
            started = self._topics[topic] = getattr(mac, '_hmac', None) or mac
        mac = started.copy()
        mac.update(payload)
        return mac.digest()[:MAC_BYTES]

    def _remember(self, topic: str, data: bytes, payload: bytes) -> None:
        known = self._known.get(topic)
        if known is None:
            known = self._known[topic] = {}
        elif len(known) >= KNOWN_PER_TOPIC:
            del known[next(iter(known))]  # the oldest (dicts keep their order)
        known[data] = payload

    def sign(self, topic: str, payload: bytes) -> bytes:
        """``payload`` with its trailer for ``topic`` (the fully qualified topic name)."""
        pad = -len(payload) % 4
        data = payload + _ZEROS[pad] + _TAGS[pad] + self._mac(topic, payload)
        self._remember(topic, data, payload)
        return data

    def verify(self, topic: str, data: bytes) -> bytes | None:
        """The message's bytes without the trailer when it verifies on ``topic``, else None."""
        known = self._known.get(topic)
        if known is not None:
            payload = known.get(data)
            if payload is not None:
                return payload
        at = len(data) - TRAILER_BYTES
        if at < 0:
            return None
        if data[at:at + len(MAGIC)] != MAGIC:  # a transport's padding after it, if any
            return self._verify_padded(topic, data)
        pad = data[at + len(MAGIC)]
        cut = at - pad
        if pad > 3 or cut < 0 or data[cut:at] != _ZEROS[pad]:
            return None
        payload = data[:cut]
        if not hmac.compare_digest(self._mac(topic, payload), data[at + len(MAGIC) + 1:]):
            return None
        self._remember(topic, bytes(data), payload)
        return payload

    def _verify_padded(self, topic: str, data: bytes) -> bytes | None:
        """:meth:`verify` of a message with 1-3 zero bytes after its trailer."""
        end = len(data)
        for _ in range(3):
            if end == 0 or data[end - 1] != 0:
                return None
            end -= 1
            at = end - TRAILER_BYTES
            if at >= 0 and data[at:at + len(MAGIC)] == MAGIC:
                return self.verify(topic, bytes(data[:end]))
        return None


def new_key_file(path: str | Path) -> Path:
    """Write a fresh key to ``path`` (created, mode 0600, never over an existing file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'w', encoding='ascii') as handle:
        handle.write(secrets.token_hex(KEY_BYTES) + '\n')
    return path


def load_key_file(path: str | Path) -> MessageKey:
    """The key in ``path``; :class:`KeyError_` (one line) for a file that is not one, is not
    the user's own, or that others may read or write."""
    path = Path(path)
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise KeyError_(f'key file {path}: not a regular file')
        if hasattr(os, 'geteuid') and info.st_uid != os.geteuid():
            raise KeyError_(f'key file {path}: owned by uid {info.st_uid}, not by this user')
        if info.st_mode & 0o077:
            raise KeyError_(f'key file {path}: mode {stat.S_IMODE(info.st_mode):04o}, others '
                            'may read it (chmod 600)')
        text = path.read_text(encoding='ascii').strip()
    except (OSError, UnicodeDecodeError) as err:
        raise KeyError_(f'key file {path}: {getattr(err, "strerror", None) or err}') from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise KeyError_(f'key file {path}: not a hex key (acc-run writes one per drive)') from None
    loaded = _LOADED.get(key)
    if loaded is None:
        loaded = _LOADED[key] = MessageKey(key)
    return loaded


#: One :class:`MessageKey` per key in this process (the nodes of one process share what
#: they verified); the file is checked every time.
_LOADED: dict[bytes, MessageKey] = {}


def drive_key(directory: str | Path | None = None) -> tuple[Path, MessageKey]:
    """A fresh key for one drive: ``(its file, the key)``, the file ``drive.key`` in
    ``directory`` (an earlier drive's replaced) or, without one, in a new private temporary
    directory (mode 0700, removed when this process ends: 72 of them, each with a key, had
    piled up in /tmp)."""
    import tempfile
    if directory is None:
        import atexit
        import shutil
        directory = tempfile.mkdtemp(prefix='acc-key-')
        atexit.register(shutil.rmtree, directory, True)
    path = Path(directory) / 'drive.key'
    path.unlink(missing_ok=True)
    new_key_file(path)
    return path.resolve(), load_key_file(path)


# -- who may write what (the second line) --------------------------------------------------
#: The node that publishes each graph topic in the lesson's graph (a supervised graph has the
#: supervisor write /powertrain/torque_cmd instead: acc-run says so in ``trusted_writers``).
DEFAULT_WRITERS: dict[str, tuple[str, ...]] = {
    **{t: ('vehicle_sim',) for t in (topics.CLOCK, topics.VEHICLE_STATE, topics.TRUTH,
                                      *topics.DERIVED)},
    topics.ACCEL_REF: ('acc_outer',),
    topics.OUTER_STATE: ('acc_outer',),
    topics.TORQUE_CMD: ('adaptive_inner',),
    topics.TORQUE_REQUEST: ('adaptive_inner',),
    topics.INNER_STATE: ('adaptive_inner',),
    topics.RLS_ESTIMATE: ('rls_monitor',),
    topics.SUPERVISOR_STATE: ('safety_supervisor',),
    topics.RECORDER_PROGRESS: ('recorder',),
    topics.MONITOR_PROGRESS: ('run_monitor',),
}

#: The node name the ROS graph gives a writer whose node it does not know yet.
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: How long a message of an unidentified writer is held for its node to become known [s].
IDENTIFY_TIMEOUT_S = 2.0
#: ``trusted_writers`` value that turns the check off; in a :class:`WriterCheck`'s allowed set,
#: every writer whose node the graph knows (a consumer that judges the writer by what it sends:
#: a node's report about itself, checked against the node that wrote it).
ANYONE = '*'
#: The recorder keeps what untrusted writers sent, apart: on this prefix + the topic.
UNTRUSTED_PREFIX = '/acc_graph/untrusted'


def is_own(writer: str, name: str, namespace: str = '/') -> bool:
    """A report or status named ``name`` (a node's name relative to ``namespace``:
    ``car1/acc_outer`` under ``/``) comes from that node itself: its writer ``writer`` (fully
    qualified, as :meth:`WriterCheck.verdict` names it) is that node."""
    return writer == f'{namespace.rstrip("/")}/{name}'


class WritersError(ValueError):
    """A ``trusted_writers`` value that does not parse."""


def parse_trusted(text: str) -> dict[str, tuple[str, ...]] | None:
    """``"/topic=node_a|node_b,/other=node_c"`` -> overrides of :data:`DEFAULT_WRITERS`
    (``""``: none; ``"*"``: None, every writer accepted)."""
    text = text.strip()
    if text == ANYONE:
        return None
    out: dict[str, tuple[str, ...]] = {}
    for item in filter(None, (part.strip() for part in text.split(','))):
        topic, sep, names = item.partition('=')
        nodes = tuple(n.strip() for n in names.split('|') if n.strip())
        if not sep or not topic.strip().startswith('/') or not nodes:
            raise WritersError(f'trusted_writers: expected "/topic=node[|node...]", got {item!r}')
        out[topic.strip()] = nodes
    return out


def trusted_writers(text: str, inputs: Iterable[str]) -> dict[str, frozenset[str]] | None:
    """The writers each of ``inputs`` accepts: the defaults, with the overrides of ``text``."""
    overrides = parse_trusted(text)
    if overrides is None:
        return None
    table = {**DEFAULT_WRITERS, **overrides}
    return {t: frozenset(table[t]) for t in inputs if t in table}


class WriterCheck:
    """Accept a message if its writer's node is expected on its topic.

    ``lookup(topic)`` gives ``(node_name, fully_qualified_name, gid_bytes)`` of every writer of
    the topic the graph knows now; it is asked again only for a GID not seen before.

    An allowed name without a slash (``vehicle_sim``) is a node of the checking node's own
    ``namespace`` (a vehicle's stack: ``/car1/acc_outer`` trusts ``/car1/vehicle_sim``, not
    ``/car2/vehicle_sim``); a fully qualified one (``/sim/vehicle_sim``) is that node anywhere.
    """

    def __init__(self, allowed: Mapping[str, Collection[str]] | None,
                 lookup: Callable[[str], Iterable[tuple[str, str, bytes]]],
                 namespace: str = '/') -> None:
        self.allowed = None if allowed is None else {t: frozenset(n) for t, n in
                                                     allowed.items()}
        self._lookup = lookup
        self.namespace = namespace
        self._names: dict[tuple[str, bytes], tuple[str, str]] = {}
        #: a writer once judged stays judged (its GID names one endpoint of one node)
        self._verdicts: dict[tuple[str, bytes], tuple[str, str]] = {}
        self.rejected: Counter = Counter()  # (topic, writer) -> messages dropped
        #: writer GID -> its node, for every writer a message verified from (its MAC)
        self.signed: dict[bytes, str] = {}

    def signed_participants(self, writer: str) -> set[bytes]:
        """The DDS participants (GUID prefixes: the first 12 bytes of a GID, one process)
        that messages of ``writer`` (a fully qualified node name) came from with a MAC that
        verified."""
        return {gid[:12] for gid, who in self.signed.items() if who == writer}

    def writer(self, topic: str, gid: bytes) -> tuple[str, str] | None:
        """``(node_name, fully_qualified_name)`` of the writer with ``gid``, if the graph knows
        its node yet (DDS may announce a writer before the node that made it: such an entry is
        asked again next time, never kept)."""
        key = (topic, gid)
        if key not in self._names:
            for name, fqn, endpoint in self._lookup(topic):
                if name and name != UNKNOWN_NODE:
                    self._names[(topic, endpoint)] = (name, fqn)
        return self._names.get(key)

    def verdict(self, topic: str, gid: bytes) -> tuple[str, str]:
        """``('trusted' | 'foreign' | 'unknown', writer)``: ``unknown`` while the graph does not
        know the writer's node yet (the caller holds the message a little and asks again)."""
        known = self._verdicts.get((topic, gid))
        if known is not None:
            return known
        allowed = None if self.allowed is None else self.allowed.get(topic)
        if allowed is None:
            return 'trusted', ''
        found = self.writer(topic, gid)
        if found is None:
            return 'unknown', f'an unidentified writer (GID {gid.hex()})'
        if ANYONE in allowed or found[1] in allowed or (
                found[0] in allowed and namespace_of(found[1]) == self.namespace):
            judged = 'trusted', found[1]
        else:
            judged = 'foreign', found[1]
        self._verdicts[(topic, gid)] = judged
        return judged

    def accepts(self, topic: str, gid: bytes) -> tuple[bool, str]:
        """``(accepted, writer)`` now: an unidentified writer is not accepted."""
        verdict, who = self.verdict(topic, gid)
        if verdict != 'trusted':
            self.rejected[(topic, who)] += 1
        return verdict == 'trusted', who


# -- the one subscription every consumer uses ----------------------------------------------
def writers_of(node: Any, topic: str):
    """``(node_name, fully_qualified_name, gid_bytes)`` of every writer of ``topic`` (a name
    relative to the node's namespace, or absolute) the graph knows now (the lookup of
    :class:`acc_common.trust.WriterCheck`)."""
    for info in node.get_publishers_info_by_topic(topic):
        ns = info.node_namespace.rstrip('/')
        yield info.node_name, f'{ns}/{info.node_name}', bytes(info.endpoint_gid)


def identifying_check(node: Any, names: Any) -> Any:
    """A :class:`~acc_common.trust.WriterCheck` that trusts every writer of the topics
    ``names`` whose node the graph knows, and names it (for a consumer that judges a message
    by its writer, with :func:`trusted_subscription`'s ``with_writer``)."""
    from acc_common.topics import local
    return WriterCheck({t: [ANYONE] for t in names}, lambda t: writers_of(node, local(t)),
                       node.get_namespace())


def trusted_subscription(node: Any, check: Any, msg_type: Any, topic: str, callback: Any,
                         qos: Any, on_reject: Any, with_writer: bool = False,
                         with_gid: bool = False, **kwargs: Any) -> Any:
    """A subscription of ``node`` that hands ``callback(msg)`` only the messages of ``topic``
    whose writer ``check`` (a :class:`~acc_common.trust.WriterCheck`) trusts, and calls
    ``on_reject(topic, writer, msg)`` for the others (dropped); ``kwargs`` go to
    ``create_subscription`` (e.g. ``raw``).  With ``with_writer`` it calls
    ``callback(msg, writer)``, the writer's fully qualified node name; with ``with_gid``
    (which implies it) ``callback(msg, writer, gid)``, the writer's GID as well (its first 12
    bytes, the GUID prefix of a DDS participant, name the process that wrote it).

    The writer is the GID DDS delivers with each message (rclpy's message info).  DDS can
    deliver a writer's first messages before the ROS graph knows the node that made it; those
    are held, in order, and judged once it does (asked again on every message, and every 20 ms
    by one timer of the node that runs only while something is held), or rejected after
    ``IDENTIFY_TIMEOUT_S``.  rclpy 9.1's EventsExecutor calls a with-info
    callback with one ``(msg, info)`` tuple where the other executors pass two arguments, so
    the callback takes both forms.

    With the node's ``message_key`` (acc_common.trust) the MAC is judged first, on the bytes
    (the subscription takes them raw and deserializes what verifies, unless ``raw`` was
    asked): a message that does not verify is rejected at once, its writer named ``... (no
    valid MAC)``, and never waits behind or holds another; one that verifies is taken at once
    where the graph does not know its writer's node yet (the MAC is the credential; a consumer
    that needs the writer's name, ``with_writer``, waits for it as before), and the writer's
    name is checked as a second line where it is known.
    """
    import time
    from collections import deque

    from rclpy.serialization import deserialize_message
    from rclpy.subscription import Subscription

    from acc_common.topics import local
    held: deque[tuple[bytes, Any, float]] = deque()  # (gid, msg, wall time) held, in order
    key = getattr(node, 'message_key', None)
    if key is not None and node.resolve_topic_name(local(topic)) in UNSIGNED_TOPICS:
        key = None
    # what verified is taken from a writer the graph does not know yet: the MAC is the
    # credential (a consumer that needs the writer's name waits for it)
    with_writer = with_writer or with_gid
    take_unknown = key is not None and not with_writer

    def dispatch(gid: bytes, msg: Any, since: float, now: float, arrived_ns: int = 0) -> bool:
        verdict, who = check.verdict(topic, gid)
        if verdict == 'unknown' and not take_unknown and now - since < IDENTIFY_TIMEOUT_S:
            return False
        if verdict == 'trusted' or verdict == 'unknown' and take_unknown:
            if key is not None and verdict == 'trusted' and gid not in check.signed:
                check.signed[gid] = who
            # what the callback publishes answers this input (acc_common.counting: latency)
            node.serving_ns = arrived_ns or None
            try:
                if with_gid:
                    callback(msg, who, gid)
                elif with_writer:
                    callback(msg, who)
                else:
                    callback(msg)
            finally:
                node.serving_ns = None
        else:
            check.rejected[(topic, who)] += 1
            on_reject(topic, who, msg)
        return True

    def release() -> bool:
        """Judge what is held, in order; True while something is still held."""
        now = time.monotonic()
        while held and dispatch(held[0][0], held[0][1], held[0][2], now):
            held.popleft()
        return bool(held)

    retry = _held_retry(node)
    retry.releases.append(release)
    raw = kwargs.pop('raw', False)
    name = ['']  # the subscription's topic, fully qualified: what the writer signed

    def receive(*args: Any) -> None:
        arrived_ns = time.perf_counter_ns()
        msg, info = args if len(args) == 2 else args[0]
        gid_info = info.get('publisher_gid') if info else None
        gid = bytes(gid_info['data']) if gid_info else b''
        now = time.monotonic()
        if key is not None:  # the MAC first: what does not verify waits for nothing
            payload = key.verify(name[0], msg)
            if payload is None:
                who = f'{check.verdict(topic, gid)[1]} (no valid MAC)'
                check.rejected[(topic, who)] += 1
                on_reject(topic, who, msg if raw else None)
                return
            msg = payload if raw else deserialize_message(payload, msg_type)
        if held:
            held.append((gid, msg, now))
            release()
        elif not dispatch(gid, msg, now, now, arrived_ns):
            held.append((gid, msg, now))
            retry.wake()
    sub = node.create_subscription(msg_type, local(topic), receive, qos,
                                   raw=raw or key is not None, **kwargs)
    sub._callback_type = Subscription.CallbackType.WithMessageInfo  # see above
    name[0] = sub.topic_name
    return sub


class _HeldRetry:
    """One 20 ms timer per node that judges the held messages of all its trusted
    subscriptions again; cancelled while nothing is held (no wake-ups in a normal drive)."""

    def __init__(self, node: Any) -> None:
        from rclpy.clock import Clock, ClockType
        self.releases: list = []
        self.timer = node.create_timer(0.02, self._tick,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.timer.cancel()

    def wake(self) -> None:
        if self.timer.is_canceled():
            self.timer.reset()

    def _tick(self) -> None:
        still = [release() for release in self.releases]  # every queue, in its order
        if not any(still):
            self.timer.cancel()


def _held_retry(node: Any) -> '_HeldRetry':
    retry = getattr(node, '_acc_held_retry', None)
    if retry is None:
        retry = _HeldRetry(node)
        setattr(node, '_acc_held_retry', retry)
    return retry


def main(argv: list[str] | None = None) -> int:
    """``python -m acc_common.trust FILE``: write a fresh key to FILE (mode 0600), for nodes
    started by hand (``-p key_file:=FILE``, the same file for every node of the graph)."""
    import sys
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0].startswith('-'):
        print('usage: python -m acc_common.trust FILE   (writes a fresh key, mode 0600)',
              file=sys.stderr)
        return 2
    try:
        print(new_key_file(args[0]))
    except FileExistsError:
        print(f'acc_common.trust: {args[0]} exists: a key is never overwritten',
              file=sys.stderr)
        return 2
    except OSError as err:
        print(f'acc_common.trust: {args[0]}: {err.strerror or err}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
