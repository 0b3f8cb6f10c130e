"""One drive, one bus (issue 23, item 5): the domain lease and the port probe."""

import socket
import subprocess
import sys

import pytest

from acc_common.bus import (AUTO_DOMAINS, claim_domain, own_domain, participant_port,
                            participants_on)
from acc_common.config import ConfigError


def hold_port(domain, participant=0):
    """A socket bound where a DDS participant of ``domain`` would be (somebody else's)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', participant_port(domain, participant)))
    return sock


def test_a_taken_domain_is_refused_naming_who_holds_it():
    first = claim_domain(97, out='runs/first')
    try:
        with pytest.raises(ConfigError, match=r'ROS domain 97 is taken by another acc-run '
                                              r'\(pid \d+, since .*writing runs/first\)'):
            claim_domain(97)
        # another process is refused too (the lease is a lock, not a note)
        proc = subprocess.run([sys.executable, '-c', 'from acc_common.bus import claim_domain;'
                               'claim_domain(97)'], capture_output=True, text=True, timeout=60)
        assert proc.returncode != 0 and 'taken by another acc-run' in proc.stderr
    finally:
        first.release()
    claim_domain(97).release()  # let go: free again


def test_auto_skips_leased_and_occupied_domains():
    with own_domain('auto') as first:
        assert first.domain in AUTO_DOMAINS and first.others == 0
        busy = hold_port(first.domain + 1)  # somebody's participant on the next one
        try:
            with own_domain('auto') as second:
                assert second.domain not in (first.domain, first.domain + 1)
        finally:
            busy.close()


def test_a_crowded_domain_asked_for_by_number_is_taken_and_says_so():
    sock = hold_port(96, 1)
    try:
        assert participants_on(96) == 1
        lease = claim_domain(96)
        assert lease.domain == 96 and lease.others == 1
        lease.release()
    finally:
        sock.close()
    assert participants_on(96) == 0


@pytest.mark.parametrize('bad', ['-1', '233', 'seven'])
def test_bad_domains_are_one_line(bad):
    with pytest.raises(ConfigError, match='ROS domain'):
        claim_domain(bad)
