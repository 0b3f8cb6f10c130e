"""Message authentication on the graph's bus, as AUTOSAR SecOC does where the transport has none
(no ROS import).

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
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from pathlib import Path
from typing import Any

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


_ZEROS = tuple(b'\x00' * k for k in range(4))
_TAGS = tuple(MAGIC + bytes([k]) for k in range(4))


class KeyError_(ValueError):
    """A key file that cannot be used (missing, readable by others, not a key)."""


class MessageKey:
    """A drive's key: :meth:`sign` appends the trailer to a message's bytes, :meth:`verify`
    gives them back without it, or None when the trailer is missing or wrong."""

    __slots__ = ('_topics', '_key')

    def __init__(self, key: bytes) -> None:
        if len(key) < 16:
            raise KeyError_(f'a key of {len(key)} bytes; at least 16 are needed')
        self._key = bytes(key)
        self._topics: dict[str, Any] = {}  # an HMAC with the topic already hashed in

    def _mac(self, topic: str, payload: bytes) -> bytes:
        started = self._topics.get(topic)
        if started is None:
            mac = hmac.new(self._key, topic.encode('utf-8') + b'\x00', hashlib.sha256)
            # the C object under the wrapper where there is one: a third less per message
            started = self._topics[topic] = getattr(mac, '_hmac', None) or mac
        mac = started.copy()
        mac.update(payload)
        return mac.digest()[:MAC_BYTES]

    def sign(self, topic: str, payload: bytes) -> bytes:
        """``payload`` with its trailer for ``topic`` (the fully qualified topic name)."""
        pad = -len(payload) % 4
        return payload + _ZEROS[pad] + _TAGS[pad] + self._mac(topic, payload)

    def verify(self, topic: str, data: bytes) -> bytes | None:
        """The message's bytes without the trailer when it verifies on ``topic``, else None."""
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
    return MessageKey(key)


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
