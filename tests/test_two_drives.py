"""One drive, one bus (issue 23, item 5): two acc-runs at once on one machine each take a ROS
domain of their own and end ok with only their own messages; a domain asked for that another
acc-run holds is refused in one line, naming it."""

import json
import subprocess
import sys

import pytest

from acc_common.bus import claim_domain

ACC_RUN = [sys.executable, '-m', 'acc_bringup.run']


@pytest.mark.ros
@pytest.mark.slow
def test_two_drives_at_once_each_on_a_bus_of_its_own(tmp_path):
    outs = [tmp_path / 'first', tmp_path / 'second']
    procs = [subprocess.Popen(ACC_RUN + ['--scenario', 'reference', '--duration', '8',
                                         '--in-process', '--domain', 'auto', '--out', str(out)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for out in outs]  # started together: the two graphs overlap for the whole drive
    texts = [proc.communicate(timeout=300)[0] for proc in procs]
    metrics = []
    for proc, text, out in zip(procs, texts, outs):
        assert proc.returncode == 0, text
        one = json.loads((out / 'metrics.json').read_text())
        assert one['ok'] and one['errors'] == [], one['errors']
        assert f'ROS domain {one["ros_domain_id"]} (join it: ROS_DOMAIN_ID=' in text
        # only its own messages: nothing foreign at any consumer, nothing recorded beyond what
        # its own nodes published
        assert not any(kinds.get('foreign_writer') for kinds in one['input_faults'].values())
        for topic, entry in one['recording']['topics'].items():
            if entry.get('published') is not None:
                assert entry['recorded'] == entry['published'], (topic, entry)
        metrics.append(one)
    assert metrics[0]['ros_domain_id'] != metrics[1]['ros_domain_id']
    assert metrics[0]['samples'] == metrics[1]['samples'] == 802
    assert metrics[0]['min_gap_m'] == metrics[1]['min_gap_m'], 'the same drive, twice'


def test_a_domain_another_acc_run_holds_is_refused_in_one_line(tmp_path):
    lease = claim_domain(98, out='runs/theirs')
    try:
        proc = subprocess.run(ACC_RUN + ['--scenario', 'reference', '--domain', '98',
                                         '--out', str(tmp_path / 'mine')],
                              capture_output=True, text=True, timeout=120)
    finally:
        lease.release()
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'ROS domain 98 is taken by another acc-run' in lines[0]
    assert 'writing runs/theirs' in lines[0] and '--domain auto' in lines[0]
    assert 'Traceback' not in proc.stderr
