"""The four nodes on one executor drive the reference scenario and reproduce the lesson."""

import numpy as np
import pytest

from acc_studies.closed_loop import lesson_table
from acc_bringup.graph import NODES, start_condition
from acc_bringup.monitor import RunMonitor
from acc_studies.metrics import summary_metrics
from acc_common.trust import drive_key
from reference_figures import (COLUMNS, FINAL_B_HAT, MAX_TRACKING_ERROR_MPS, MIN_GAP_M, ROWS,
                               SAMPLE_COUNT)
from rostools import ros_context, spin_until
from rclpy.parameter import Parameter
from vehicle_sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: The quantities the issue names, compared at every sample with this relative tolerance
#: (|a - b| <= 1e-9 max(|b|, 1)).
TOLERANCE = 1e-9
COMPARED = ('gap', 'v_ego', 'v_c', 'torque', 'theta')


def drive(executor_kind: str):
    with ros_context(executor_kind) as (ctx, executor):
        wiring = start_condition(extra_subscriptions=RunMonitor.WATCHED_TOPICS)
        key_file, key = drive_key()  # the graph as acc-run runs it: every message signed
        monitor = RunMonitor(context=ctx, message_key=key)
        nodes = []
        for spec in NODES:
            overrides = [Parameter('key_file', value=str(key_file))]
            if spec.name == 'vehicle_sim':
                overrides += [Parameter(k, value=v) for k, v in wiring.items()]
            nodes.append(spec.cls(context=ctx, parameter_overrides=overrides))
        for node in (monitor, *nodes):
            executor.add_node(node)
        sim = nodes[0]
        n = load_scenario('reference').sample_count + 1
        assert spin_until(executor, lambda: sim.done.done() and monitor.has_all(n), 300.0)
        result = sim.exit_code, sim.error, dict(sim.stats), monitor.series(), dict(
            monitor.counts)
        for node in (monitor, *nodes):
            node.destroy_node()
    return result


@pytest.fixture(scope='module')
def events_run():
    return drive('events')


@pytest.fixture(scope='module')
def oracle(reference_offline):
    return reference_offline


def test_drive_completes_without_loss(events_run):
    code, error, stats, series, counts = events_run
    assert (code, error) == (0, None)
    assert stats['samples_published'] == SAMPLE_COUNT + 1
    assert stats['commands_applied'] == SAMPLE_COUNT
    assert stats['stale_commands'] == stats['nonfinite_commands'] == 0
    assert set(counts.values()) == {SAMPLE_COUNT + 1}


def test_graph_equals_the_offline_loop_at_every_sample(events_run, oracle):
    series = events_run[3]
    assert np.array_equal(series['stamp_ns'], np.arange(SAMPLE_COUNT + 1) * 10_000_000)
    for name in COMPARED:
        a, b = series[name], oracle[name]
        assert a.shape == b.shape, name
        worst = np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0))
        assert worst <= TOLERANCE, (name, worst)


def test_graph_reproduces_the_lesson_figures(events_run):
    table = lesson_table(events_run[3])
    for index, values in ROWS:
        for column, expected in zip(COLUMNS, values):
            got = table[column][index]
            tol = 1e-3 if column == 'estimated_propulsion_gain' else TOLERANCE
            assert abs(got - expected) <= tol * max(abs(expected), 1.0), (column, index)
    metrics = summary_metrics(events_run[3])
    assert metrics['min_gap_m'] == pytest.approx(MIN_GAP_M, abs=5e-4)
    assert metrics['max_tracking_error_mps'] == pytest.approx(MAX_TRACKING_ERROR_MPS, abs=5e-4)
    assert metrics['final_b_hat'] == pytest.approx(FINAL_B_HAT, rel=1e-3)


def test_single_threaded_executor_gives_the_same_drive(events_run):
    series = drive('single')[3]
    for name in COMPARED:
        assert np.array_equal(series[name], events_run[3][name]), name
