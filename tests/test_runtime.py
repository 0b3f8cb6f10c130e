"""Running a node as a process: the DDS profile that keeps traffic on loopback (and off shared
memory when a drive kills nodes on purpose), and the stack dump of a node that will not stop."""

import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest

from acc_bringup.run_launch import log_tail
from acc_common.runtime import localhost_peers_profile

NS = '{http://www.eprosima.com}'


def addresses(xml_text):
    return [a.text for a in ET.fromstring(xml_text).iter(f'{NS}address')]


@pytest.mark.parametrize('transport', ['shm', 'udp'])
def test_every_address_of_the_profile_is_loopback(transport):
    text = localhost_peers_profile(7, transport=transport)
    found = addresses(text)
    assert found and set(found) == {'127.0.0.1'}
    participant = ET.fromstring(text).find(f'{NS}profiles/{NS}participant/{NS}rtps')
    user_data = participant.find(f'{NS}defaultUnicastLocatorList')
    if transport == 'shm':  # Fast DDS's own locators: shared memory between processes
        assert user_data is None
    else:  # user data to 127.0.0.1 over UDP only
        assert [a.text for a in user_data.iter(f'{NS}address')] == ['127.0.0.1']
        assert [k.tag for k in user_data.iter() if k.tag.startswith(NS + 'udp')] == [
            f'{NS}udpv4']


def test_an_unknown_transport_is_refused():
    with pytest.raises(ValueError, match="unknown DDS transport 'tcp'"):
        localhost_peers_profile(0, transport='tcp')


def test_log_tail_shows_the_stack_dump_when_there_is_one():
    plain = '\n'.join(f'line {i}' for i in range(20))
    assert log_tail(plain) == [f'line {i}' for i in range(15, 20)]
    dumped = plain + '\nThread 0x00007f (most recent call first):\n  File "x.py", line 3 in f\n'
    assert log_tail(dumped) == ['Thread 0x00007f (most recent call first):',
                                '  File "x.py", line 3 in f']


PROBE = """
import rclpy.node
from acc_common.runtime import run_node
raise SystemExit(run_node(lambda: rclpy.node.Node('dump_probe'), []))
"""


@pytest.mark.ros
def test_sigusr1_prints_where_a_running_node_is_then_it_still_stops_on_sigint(tmp_path):
    """acc-run sends SIGUSR1 to a node that did not stop when asked, before it kills it, so its
    log says where it hung; the signal does not stop or disturb the node."""
    log = tmp_path / 'probe.log'
    with open(log, 'w', encoding='utf-8') as handle:
        proc = subprocess.Popen([sys.executable, '-c', PROBE], stdout=handle,
                                stderr=subprocess.STDOUT, env=os.environ.copy())
    try:
        time.sleep(3.0)  # spinning by now
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGUSR1)
        time.sleep(0.5)
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    tail = log_tail(text)
    assert tail[0].startswith(('Thread 0x', 'Current thread 0x')), text
    assert any('spin_until' in row for row in tail), text


HANGS_IN_TEARDOWN = """
import sys, threading
import rclpy.node
from acc_common import runtime
from acc_common.counting import CountedNode
runtime.TEARDOWN_LIMIT_S = float(sys.argv[1])

class HangsAfterItsReport(CountedNode):
    def destroy_node(self):
        super().destroy_node()  # the report is written
        threading.Event().wait()  # and then rclpy's part never returns, as CI saw

raise SystemExit(runtime.run_node(lambda: HangsAfterItsReport('teardown_probe'),
                                  ['--ros-args', '-p', f'report_path:={sys.argv[2]}',
                                   '-p', 'unauthenticated:=true']))
"""


@pytest.mark.ros
def test_a_node_hung_in_its_teardown_ends_itself_and_acc_run_says_so(tmp_path):
    """rclpy can hang for good while destroying a node (CI: the supervisor, after its report,
    stuck 15 s until SIGKILL).  The node ends itself after its teardown limit, with its stacks in
    the log, and acc-run tells that apart from a node that failed: its report is there."""
    from acc_bringup.run_launch import teardown_hung
    log, report = tmp_path / 'probe.log', tmp_path / 'teardown_probe.json'
    with open(log, 'w', encoding='utf-8') as handle:
        proc = subprocess.Popen([sys.executable, '-c', HANGS_IN_TEARDOWN, '1.5', str(report)],
                                stdout=handle, stderr=subprocess.STDOUT, env=os.environ.copy())
    try:
        time.sleep(3.0)
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        started = time.monotonic()
        code = proc.wait(timeout=20)
        took_s = time.monotonic() - started
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert code == 1 and 1.0 < took_s < 10.0, (code, took_s, text)
    assert report.is_file(), text
    assert teardown_hung(code, text, report), text
    assert any('destroy_node' in row for row in log_tail(text)), text  # where it hung
    # not for a node that failed without a report, nor for one that just exited with 1
    assert not teardown_hung(code, text, tmp_path / 'missing.json')
    assert not teardown_hung(code, 'Traceback (most recent call last):', report)
    assert not teardown_hung(0, text, report)
    from acc_bringup.run_launch import teardown_warning  # acc-run's and the platoon's line
    assert teardown_warning('car1.rls_monitor', log) == (
        f"car1.rls_monitor hung in rclpy's teardown after writing its report and ended itself "
        f"after 8 s; its stacks are in {log}")
