"""The offline closed loop (the cores in the graph's data flow) against the lesson's figures."""

import numpy as np
import pytest

from acc_bringup.closed_loop import lesson_table, simulate
from reference_figures import (COLUMNS, FINAL_B_HAT, MAX_TRACKING_ERROR_MPS, MIN_GAP_M, ROWS,
                               SAMPLE_COUNT)
from vehicle_sim.scenario import load_scenario


@pytest.fixture(scope='module')
def table(reference_offline):
    return lesson_table(reference_offline)


def test_reference_drive_reproduces_the_listing_bit_for_bit(table):
    assert len(table['time']) == SAMPLE_COUNT
    for index, values in ROWS:
        for column, expected in zip(COLUMNS, values):
            assert table[column][index] == expected, (column, index)


def test_reference_drive_summary_figures(table):
    assert table['gap'].min() == pytest.approx(MIN_GAP_M, abs=5e-4)
    assert np.abs(table['velocity_tracking_error']).max() == pytest.approx(
        MAX_TRACKING_ERROR_MPS, abs=5e-4)
    assert table['estimated_propulsion_gain'][-1] == pytest.approx(FINAL_B_HAT, rel=1e-3)


def test_batch_of_scenarios_equals_single_runs():
    sc = load_scenario('reference')
    short = type(sc)(**{**sc.__dict__, 'duration_s': 5.0})
    single = simulate(short)
    batch = simulate(short, batch_shape=(3,))
    for name in ('v_ego', 'torque', 'theta', 'b_hat'):
        for i in range(3):
            assert batch[name][:, i] == pytest.approx(single[name], rel=1e-12, abs=1e-12), name
