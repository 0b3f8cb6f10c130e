"""The simulator's coordination of the graph without ROS (vehicle_sim.lockstep): the start
condition's settling and timeout, every copy of a command judged, the world stepping only when
every vehicle's command is in and the consumers outside the loop keep up, holds, real time."""

import math

import pytest

from vehicle_sim.lockstep import TAKEN_KEPT, CommandGate, Offer, Start, StartGate, Step

MS = 10_000_000  # one 10 ms sample [ns]


def stats() -> dict:
    return dict.fromkeys(('duplicate_commands', 'conflicting_commands', 'future_commands',
                          'stale_commands', 'nonfinite_commands'), 0)


def test_the_start_condition_must_hold_for_the_settle_time_in_a_row():
    gate = StartGate(settle_s=0.3, timeout_s=5.0, begin_s=100.0)
    assert gate.update(100.1, True) is Start.WAIT
    assert gate.update(100.3, False) is Start.WAIT  # broken: the settle time starts again
    assert gate.update(100.5, True) is Start.WAIT
    assert gate.update(100.7, True) is Start.WAIT
    assert gate.update(100.81, True) is Start.START and gate.started
    assert gate.update(200.0, False) is Start.START  # started once, for good


def test_a_start_condition_that_never_holds_times_out():
    gate = StartGate(settle_s=0.3, timeout_s=5.0, begin_s=0.0)
    assert gate.update(4.9, False) is Start.WAIT
    assert gate.update(5.1, False) is Start.TIMEOUT and not gate.started


def test_the_world_steps_once_every_vehicle_s_command_is_in():
    counts = stats()
    gate = CommandGate(3, counts)
    assert gate.next_step(over=False) is Step.WAIT  # nothing published yet
    gate.await_sample(5 * MS)
    assert gate.offer(0, 5 * MS, 10.0) is Offer.TAKEN and not gate.ready
    assert gate.offer(2, 5 * MS, 30.0) is Offer.TAKEN and not gate.ready
    assert gate.offer(1, 5 * MS, 20.0) is Offer.TAKEN and gate.ready
    assert gate.torque == [10.0, 20.0, 30.0]
    assert gate.next_step(over=False) is Step.STEP
    gate.await_sample(6 * MS)
    assert not gate.ready and gate.torque == [10.0, 20.0, 30.0]  # held until the next ones
    assert counts == stats()


def test_every_copy_is_judged_and_the_first_stays_applied():
    counts = stats()
    gate = CommandGate(1, counts)
    gate.await_sample(5 * MS)
    assert gate.offer(0, 5 * MS, 100.0) is Offer.TAKEN
    assert gate.offer(0, 5 * MS, 100.0) is Offer.DUPLICATE
    assert gate.offer(0, 5 * MS, -1e9) is Offer.CONFLICT
    assert gate.torque == [100.0] and gate.taken(0, 5 * MS) == 100.0
    gate.await_sample(6 * MS)
    assert gate.offer(0, 9 * MS, 1.0) is Offer.FUTURE  # a sample not published yet: made up
    assert gate.offer(0, 4 * MS, 1.0) is Offer.STALE  # an old sample never taken
    assert gate.offer(0, 5 * MS, -1e9) is Offer.CONFLICT  # still remembered
    assert (counts['duplicate_commands'], counts['conflicting_commands'],
            counts['future_commands'], counts['stale_commands']) == (1, 2, 1, 1)
    assert not gate.ready and gate.torque == [100.0]


def test_the_copies_remembered_are_bounded():
    gate = CommandGate(2, stats())
    for k in range(10 * TAKEN_KEPT):
        gate.await_sample(k * MS)
        gate.offer(0, k * MS, 1.0)
        gate.offer(1, k * MS, 2.0)
    assert len(gate._taken) <= 2 * TAKEN_KEPT
    assert gate.taken(0, (10 * TAKEN_KEPT - 1) * MS) == 1.0 and gate.taken(0, 0) is None


def test_a_non_finite_command_applies_no_propulsion_but_keeps_braking():
    counts = stats()
    gate = CommandGate(1, counts)
    gate.await_sample(0)
    gate.offer(0, 0, -500.0)
    gate.await_sample(MS)
    assert gate.offer(0, MS, math.nan) is Offer.TAKEN and gate.torque == [-500.0]
    gate.await_sample(2 * MS)
    gate.offer(0, 2 * MS, 800.0)
    gate.await_sample(3 * MS)
    gate.offer(0, 3 * MS, math.inf)
    assert gate.torque == [0.0] and counts['nonfinite_commands'] == 2


def test_the_world_waits_for_consumers_outside_the_loop_and_for_all_of_them_at_the_end():
    gate = CommandGate(1, stats(), sync_topics=['/rls/estimate', '/recorder/progress'],
                       sync_window=3, dt_ns=MS)
    gate.await_sample(10 * MS)
    gate.offer(0, 10 * MS, 0.0)
    gate.sync('/rls/estimate', 9 * MS)
    assert gate.next_step(over=False) is Step.WAIT  # the recorder has nothing yet
    gate.sync('/recorder/progress', 6 * MS)
    assert gate.next_step(over=False) is Step.WAIT  # 4 samples behind, 3 allowed
    gate.sync('/recorder/progress', 7 * MS)
    assert gate.next_step(over=False) is Step.STEP
    gate.sync('/recorder/progress', 5 * MS)  # an older stamp moves nothing back
    assert gate.sync_latest['/recorder/progress'] == 7 * MS
    assert gate.next_step(over=True) is Step.WAIT  # the end: every consumer has it all
    gate.sync('/rls/estimate', 10 * MS)
    gate.sync('/recorder/progress', 10 * MS)
    assert gate.next_step(over=True) is Step.FINISH


def test_each_hold_time_holds_once_when_its_sample_is_answered():
    gate = CommandGate(1, stats(), holds_ns=[15 * MS, 12 * MS])
    for k in range(11, 17):
        gate.await_sample(k * MS)
        gate.offer(0, k * MS, 0.0)
        step = gate.next_step(over=False)
        if k == 12:  # the first hold time reached
            assert step is Step.HOLD
            assert gate.next_step(over=False, holding=True) is Step.WAIT
            step = gate.next_step(over=False)  # the hold is over
        if k == 15:
            assert step is Step.HOLD
            step = gate.next_step(over=False)
        assert step is Step.STEP, k
    assert gate.holds_ns == []


def test_in_real_time_each_fresh_command_is_taken_as_it_comes():
    counts = stats()
    gate = CommandGate(1, counts, realtime=True, holds_ns=[MS])
    assert gate.offer(0, 3 * MS, 5.0) is Offer.TAKEN and gate.last_ns == 3 * MS
    assert gate.offer(0, 2 * MS, 4.0) is Offer.TAKEN and gate.torque == [4.0]  # late, taken
    assert gate.offer(0, 3 * MS, 6.0) is Offer.CONFLICT and gate.torque == [4.0]
    assert counts['conflicting_commands'] == 1 and counts['stale_commands'] == 0


def test_the_latency_meter_measures_publication_to_answer_and_forgets_the_unanswered():
    from vehicle_sim.lockstep import LatencyMeter
    meter = LatencyMeter(kept=3)
    assert meter.figures() == {'latency_samples': 0}
    for k in range(5):  # sample k published at k ms, answered 0.5 + 0.1 k ms later
        meter.published(k * 10_000_000, k * 1_000_000)
        meter.answered(k * 10_000_000, k * 1_000_000 + 500_000 + k * 100_000)
    meter.answered(4 * 10_000_000, 4 * 1_000_000 + 2_000_000)  # a second vehicle's answer
    meter.answered(99, 1)  # a stamp never published is not counted
    for k in range(5, 10):  # published, never answered: kept only 3 deep
        meter.published(k * 10_000_000, k * 1_000_000)
    meter.answered(5 * 10_000_000, 10**9)  # forgotten by now (older than the 3 kept)
    figures = meter.figures()
    assert figures['latency_samples'] == 6
    assert figures['latency_max_ms'] == pytest.approx(2.0)
    assert figures['latency_p50_ms'] == pytest.approx(0.75)
    assert 0.9 < figures['latency_p99_ms'] < 2.0
