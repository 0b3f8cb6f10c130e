"""acc_common.machine: the drive's CPU told apart from other processes' and the host's."""

import os
import subprocess
import sys

import pytest

from acc_common import machine

PROC_STAT = """cpu  1000 5 300 9000 20 0 40 70 0 0
cpu0 500 2 150 4500 10 0 20 35 0 0
intr 12345
"""


def test_the_aggregate_line_gives_busy_and_stolen_ticks():
    assert machine.machine_ticks(PROC_STAT) == (1000 + 5 + 300 + 40, 70)
    # an old kernel without the steal column
    assert machine.machine_ticks('cpu  10 0 5 100 0 0 1\n') == (16, 0)
    with pytest.raises(ValueError):
        machine.machine_ticks('intr 1\n')


def test_a_process_name_with_spaces_and_brackets_is_skipped():
    fields = ['S'] + ['0'] * 10 + ['123', '45'] + ['0'] * 30
    assert machine.process_ticks('42 (a (b) c) ' + ' '.join(fields)) == 168


def snap(at, busy, steal, own, cores=2, processes=5):
    return machine.Snapshot(at, busy, steal, own, cores, processes)


def test_shares_of_the_cores_between_two_snapshots():
    m = machine.during(snap(10.0, 100.0, 1.0, 5.0), snap(20.0, 116.0, 3.0, 17.0))
    assert m['wall_s'] == 10.0 and m['drive_cpu_s'] == 12.0 and m['other_cpu_s'] == 4.0
    assert m['steal_s'] == 2.0 and m['drive_share'] == 0.6 and m['other_share'] == 0.2
    assert m['steal_share'] == 0.1 and m['busy'] is True  # 30 % of 20 core-s not the drive's
    assert 'a busy machine' in machine.summary_line(m)
    quiet = machine.during(snap(0.0, 0.0, 0.0, 0.0), snap(10.0, 19.0, 0.0, 18.5))
    assert quiet['busy'] is False and 'busy' not in machine.summary_line(quiet)
    # one process can use one core: a busy loop on the other one does not crowd it ...
    alone = machine.during(snap(0.0, 0.0, 0.0, 0.0, processes=1),
                           snap(10.0, 19.5, 0.0, 9.6, processes=1))
    assert alone['other_share'] == 0.495 and alone['busy'] is False
    # ... two of them do (one takes a share of the drive's core)
    crowded = machine.during(snap(0.0, 0.0, 0.0, 0.0, processes=1),
                             snap(10.0, 19.9, 0.0, 6.6, processes=1))
    assert crowded['busy'] is True
    assert machine.during(None, snap(1.0, 0, 0, 0)) is None
    assert machine.during(snap(1.0, 0, 0, 0), snap(1.0, 0, 0, 0)) is None


@pytest.mark.skipif(not os.path.exists('/proc/stat'), reason='Linux accounting only')
def test_a_child_process_counts_as_the_drive_and_a_stranger_as_others():
    """Measured, not assumed: a child busy for 0.6 s is the drive's whether it is still
    running at the second snapshot or already reaped; a process not ours is another's."""
    burn = [sys.executable, '-c', 'import time\nt = time.process_time()\n'
            'while time.process_time() - t < 0.6: pass\n'
            'print("burnt", flush=True)\nimport sys; sys.stdin.read()']
    child = subprocess.Popen(burn, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    stranger = subprocess.Popen(burn, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        before = machine.snapshot([child.pid])
        # both burn, then wait on stdin; the stranger is not named as ours
        for proc in (child, stranger):
            assert proc.stdout.readline() == b'burnt\n'
        running = machine.during(before, machine.snapshot([child.pid]))
        child.stdin.close()
        child.wait()
        reaped = machine.during(before, machine.snapshot([child.pid]))
    finally:
        for proc in (child, stranger):
            proc.kill()
            proc.wait()
    for m in (running, reaped):
        assert 0.4 <= m['drive_cpu_s'] <= 1.0, m
        assert m['other_cpu_s'] >= 0.4, m  # the stranger's 0.6 s
