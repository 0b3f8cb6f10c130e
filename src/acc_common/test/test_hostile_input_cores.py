"""The pure parts of the hostile-input defences: the stamp joiner's conflict and future
refusals, the writer check, the labelled-array check (no ROS graph)."""

import math

import pytest
from std_msgs.msg import Float64MultiArray

from acc_common.conversions import MalformedMessage, check_labelled, fill, labelled_array
from acc_common.joiner import StampJoiner
from acc_common.trust import (DEFAULT_WRITERS, WriterCheck, WritersError, parse_trusted,
                                trusted_writers)

S = 10_000_000  # one sample [ns]


def joiner(max_ahead_ns=10 * 10**9):
    done, missing = [], []
    j = StampJoiner(('a', 'b'), lambda ns, p: done.append((ns, dict(p))),
                    lambda ns, p: missing.append((ns, dict(p))), clock=lambda: 0.0,
                    max_ahead_ns=max_ahead_ns)
    return j, done, missing


def test_an_equal_second_copy_is_a_duplicate_another_value_a_conflict():
    j, done, missing = joiner()
    assert j.add('a', 0, 1.0) == 'ok'
    assert j.add('a', 0, 1.0) == 'duplicate'
    assert j.add('a', 0, 2.0) == 'conflict'
    assert j.add('b', 0, 5.0) == 'ok'
    assert done == [] and missing == [(0, {'a': 1.0, 'b': 5.0})], 'never "first wins"'
    assert j.stats.conflict == 1 and j.stats.complete == 0
    # a conflicting copy of the sample just handed over is counted (too late to withhold)
    assert j.add('a', S, 1.0) == 'ok' and j.add('b', S, 1.0) == 'ok'
    assert j.add('b', S, 9.0) == 'conflict' and j.add('b', S, 1.0) == 'duplicate'
    assert done == [(S, {'a': 1.0, 'b': 1.0})]


def test_a_stamp_far_ahead_is_refused_and_never_becomes_the_last_sample():
    j, done, missing = joiner(max_ahead_ns=100 * S)
    assert j.add('a', 1000 * 10**9, 0.0) == 'future'  # t + 1000 s, before the first sample
    assert j.add('a', 1_797_000_000 * 10**9, 0.0) == 'future'  # a wall-clock stamp
    for k in range(3):
        assert j.add('a', k * S, 0.0) == 'ok' and j.add('b', k * S, 0.0) == 'ok'
    assert j.add('a', 2 * S + 101 * S, 0.0) == 'future'
    assert j.add('a', 2 * S + 100 * S, 0.0) == 'ok', 'within the bound: waits as usual'
    j.expire(0.0)  # given up as missing: it may become the last sample, it was in bounds
    assert j.last_stamp_ns == 102 * S and j.stats.future == 3
    assert [ns for ns, _ in done] == [0, S, 2 * S]


def test_the_writer_check_accepts_only_the_wiring_s_writers():
    graph = {'/powertrain/torque_cmd': [('adaptive_inner', '/adaptive_inner', b'\x01'),
                                        ('intruder', '/intruder', b'\x02')]}
    asked = []

    def lookup(topic):
        asked.append(topic)
        return graph.get(topic, [])
    check = WriterCheck(trusted_writers('', ['/powertrain/torque_cmd', '/other']), lookup)
    assert check.accepts('/powertrain/torque_cmd', b'\x01') == (True, '/adaptive_inner')
    assert check.accepts('/powertrain/torque_cmd', b'\x02') == (False, '/intruder')
    assert check.verdict('/powertrain/torque_cmd', b'\x03')[0] == 'unknown'
    ok, who = check.accepts('/powertrain/torque_cmd', b'\x03')
    assert not ok and 'unidentified writer' in who
    assert check.accepts('/other', b'\x09') == (True, ''), 'a topic outside the wiring'
    assert check.rejected[('/powertrain/torque_cmd', '/intruder')] == 1
    assert asked.count('/powertrain/torque_cmd') == 3, 'asked again while a GID is unknown'
    # DDS may announce a writer before the graph knows its node: never cached as unknown
    graph['/powertrain/torque_cmd'].append(('_NODE_NAME_UNKNOWN_', '/_NODE_NAME_UNKNOWN_',
                                            b'\x04'))
    assert check.verdict('/powertrain/torque_cmd', b'\x04')[0] == 'unknown'
    graph['/powertrain/torque_cmd'][-1] = ('adaptive_inner', '/adaptive_inner', b'\x04')
    assert check.verdict('/powertrain/torque_cmd', b'\x04') == ('trusted', '/adaptive_inner')
    supervised = WriterCheck(trusted_writers('/powertrain/torque_cmd=safety_supervisor',
                                             ['/powertrain/torque_cmd']), lookup)
    assert not supervised.accepts('/powertrain/torque_cmd', b'\x01')[0]
    assert WriterCheck(trusted_writers('*', ['/x']), lookup).accepts('/x', b'')[0]


def test_trusted_writers_parse_and_refuse():
    assert parse_trusted('') == {}
    assert parse_trusted('*') is None
    assert parse_trusted('/a=x|y, /b=z') == {'/a': ('x', 'y'), '/b': ('z',)}
    for bad in ('/a', 'a=x', '/a='):
        with pytest.raises(WritersError, match='expected'):
            parse_trusted(bad)
    assert set(DEFAULT_WRITERS['/ego/pose']) == {'vehicle_sim'}


@pytest.mark.parametrize('title, make', [
    ('no layout', lambda: Float64MultiArray(data=[0.0, 1.0])),
    ('too short', lambda: _array([0.0])),
    ('too long', lambda: _array([0.0, 1.0, 2.0, 3.0])),
    ('empty', lambda: _array([])),
    ('NaN stamp', lambda: _array([math.nan, 1.0, 2.0])),
    ('wall-clock stamp', lambda: _array([1.797e9, 1.0, 2.0])),
])
def test_malformed_labelled_arrays_are_refused(title, make):
    with pytest.raises(MalformedMessage):
        check_labelled(make())


def _array(values):
    msg = labelled_array(('gear', 'torque_applied_nm'))
    msg.data = values
    return msg


def test_a_well_formed_labelled_array_passes():
    msg = fill(labelled_array(('gear', 'torque_applied_nm')), 5 * S, (2.0, 100.0))
    assert check_labelled(msg) == 'stamp_s,gear,torque_applied_nm'


def test_a_bare_writer_name_is_trusted_in_the_checking_node_s_namespace_only():
    """A vehicle's stack under /car1 trusts /car1/vehicle_sim, not a namesake elsewhere; a
    fully qualified name in trusted_writers is that node wherever the checker is."""
    graph = {'/ego/twist': [('vehicle_sim', '/car1/vehicle_sim', b'\x01'),
                            ('vehicle_sim', '/vehicle_sim', b'\x02'),
                            ('vehicle_sim', '/car2/vehicle_sim', b'\x03')]}
    car1 = WriterCheck(trusted_writers('', ['/ego/twist']), lambda t: graph[t], '/car1')
    assert car1.accepts('/ego/twist', b'\x01') == (True, '/car1/vehicle_sim')
    assert car1.accepts('/ego/twist', b'\x02') == (False, '/vehicle_sim')
    assert car1.accepts('/ego/twist', b'\x03') == (False, '/car2/vehicle_sim')
    root = WriterCheck(trusted_writers('', ['/ego/twist']), lambda t: graph[t])
    assert [root.accepts('/ego/twist', g)[0] for g in (b'\x01', b'\x02', b'\x03')] == [
        False, True, False]
    shared = WriterCheck(trusted_writers('/ego/twist=/vehicle_sim', ['/ego/twist']),
                         lambda t: graph[t], '/car1')
    assert [shared.accepts('/ego/twist', g)[0] for g in (b'\x01', b'\x02', b'\x03')] == [
        False, True, False]
