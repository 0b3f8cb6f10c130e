"""One drive, one bus: a ROS domain of the drive's own.

Two graphs on one domain hear each other: each recording holds the other's messages and the
writer checks of both count the other's nodes as impostors.  :func:`claim_domain` gives a drive a
domain no other graph on this machine uses, and holds it for the drive:

- a **lease**: an exclusive ``flock`` on ``<tmp>/acc-stack-<uid>/domains/<d>.lock``, which holds
  who took it (pid, command, run directory, since when) for the next acc-run to name; the
  kernel lets go of it when the process ends, however it ends (no stale lease after a kill);
- a **probe** of the domain's DDS ports on 127.0.0.1: a participant of domain ``d`` binds the
  metatraffic unicast port ``7400 + 250 d + 10 + 2 p`` of its participant id ``p`` (the RTPS
  port mapping), so a bound port is a participant of somebody else's graph (any user's, any
  ROS tool's, that this machine runs).

``auto`` takes the first domain of :data:`AUTO_DOMAINS` with neither; a domain asked for by
number (``--domain`` or ``ROS_DOMAIN_ID``) is refused when another acc-run holds it, naming that
drive, and taken with a one-line note when other participants are on it.  No ROS import: the
probe is a socket bind, the lease a file lock.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from acc_common.config import ConfigError

#: Domains ``auto`` chooses from: 1-101 are the ids whose ports stay below Linux's ephemeral
#: range (ROS 2's "The ROS_DOMAIN_ID"); 0 is left to whatever else runs ROS here.
AUTO_DOMAINS = range(1, 102)
#: Participant ids probed per domain (the first few ids: a graph takes 0, 1, 2, ... in order).
PROBED_PARTICIPANTS = 8
#: The largest domain id ROS 2 accepts (its port mapping).
DOMAIN_MAX = 232


def participant_port(domain: int, participant: int) -> int:
    """The RTPS metatraffic unicast port of ``participant`` in ``domain``."""
    return 7400 + 250 * domain + 10 + 2 * participant


def participants_on(domain: int, probed: int = PROBED_PARTICIPANTS) -> int:
    """How many of the first ``probed`` participant ids of ``domain`` are bound on this host
    (a socket bind on 127.0.0.1 that fails: somebody holds the port)."""
    bound = 0
    for p in range(probed):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(('127.0.0.1', participant_port(domain, p)))
            except OSError:
                bound += 1
    return bound


def _lease_folder() -> Path:
    folder = Path(tempfile.gettempdir()) / f'acc-stack-{os.getuid()}' / 'domains'
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    return folder


@dataclass
class DomainLease:
    """A domain held for one drive; :meth:`release` (or the process's end) lets it go."""

    domain: int
    #: participants of other graphs found on it when it was taken (0 for ``auto``)
    others: int
    _handle: IO[str] | None = None

    def release(self) -> None:
        handle, self._handle = self._handle, None
        if handle is not None:
            handle.close()  # closes the descriptor: the flock goes with it

    def join_hint(self) -> str:
        """How to join this drive's bus with ROS tools."""
        return (f'ROS_DOMAIN_ID={self.domain} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST '
                'ros2 topic list')


def _holder(path: Path) -> str:
    """Who holds the lease at ``path``, as its file says."""
    try:
        info = json.loads(path.read_text(encoding='utf-8'))
        since = time.strftime('%H:%M:%S', time.localtime(float(info['since'])))
        return (f'pid {info["pid"]}, since {since}, {info["command"]}'
                + (f', writing {info["out"]}' if info.get('out') else ''))
    except (OSError, ValueError, KeyError, TypeError):
        return 'a drive that has not said who it is yet'


def _try_lease(domain: int, out: str | None) -> IO[str] | None:
    """An exclusive lease of ``domain``, or None when another process holds it."""
    path = _lease_folder() / f'{domain}.lock'
    handle = open(path, 'a+', encoding='utf-8')  # noqa: SIM115 (held for the drive)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(json.dumps({'pid': os.getpid(), 'since': time.time(),
                             'command': ' '.join([Path(sys.argv[0]).name, *sys.argv[1:]])[:200],
                             'out': out}))
    handle.flush()
    return handle


def claim_domain(asked: int | str | None, out: str | None = None) -> DomainLease:
    """The domain for a drive: ``asked`` a number (the user's choice), or ``None``/``'auto'``
    (a free one).  Raises :class:`ConfigError` in one line when a number is out of range or
    another acc-run holds it, or when no domain is free."""
    if asked is None or asked == 'auto':
        for domain in AUTO_DOMAINS:
            if participants_on(domain, 2):  # somebody's graph: not even a lease to try
                continue
            handle = _try_lease(domain, out)
            if handle is None:
                continue
            if participants_on(domain, 2):  # came up meanwhile
                handle.close()
                continue
            return DomainLease(domain, 0, handle)
        raise ConfigError(f'no free ROS domain among {AUTO_DOMAINS.start}-'
                          f'{AUTO_DOMAINS.stop - 1}: every one has a lease or DDS participants')
    try:
        domain = int(asked)
    except (TypeError, ValueError):
        raise ConfigError(f'ROS domain {asked!r}: give a number 0-{DOMAIN_MAX} or auto') from None
    if not 0 <= domain <= DOMAIN_MAX:
        raise ConfigError(f'ROS domain {domain}: out of 0-{DOMAIN_MAX}')
    handle = _try_lease(domain, out)
    if handle is None:
        raise ConfigError(f'ROS domain {domain} is taken by another acc-run '
                          f'({_holder(_lease_folder() / f"{domain}.lock")}); two drives on one '
                          'bus hear each other: use --domain auto (or another number)')
    return DomainLease(domain, participants_on(domain), handle)


def parse_domain(text: str) -> int | str:
    """argparse type of ``--domain``: ``auto`` or a domain id."""
    import argparse
    if text == 'auto':
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: give a ROS domain id 0-{DOMAIN_MAX} or '
                                         'auto') from None
    if not 0 <= value <= DOMAIN_MAX:
        raise argparse.ArgumentTypeError(f'{value}: a ROS domain id is 0-{DOMAIN_MAX}')
    return value


class own_domain:  # noqa: N801 (a context manager, used as a statement)
    """``with own_domain(asked, out) as lease:``: :func:`claim_domain`, ``ROS_DOMAIN_ID`` set
    for this process and its children, the lease let go at the end (before ``rclpy.init``)."""

    def __init__(self, asked: int | str | None = None, out: str | None = None) -> None:
        self.asked = asked if asked is not None else (os.environ.get('ROS_DOMAIN_ID') or 'auto')
        self.out = out
        self.lease: DomainLease | None = None

    def __enter__(self) -> DomainLease:
        self.lease = claim_domain(self.asked, self.out)
        os.environ['ROS_DOMAIN_ID'] = str(self.lease.domain)
        return self.lease

    def __exit__(self, *exc) -> None:
        if self.lease is not None:
            self.lease.release()
