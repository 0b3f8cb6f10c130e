"""The offline closed loop (the cores in the graph's data flow) against the lesson's figures."""

import numpy as np
import pytest

from acc_studies.closed_loop import lesson_table, simulate
from reference_figures import (COLUMNS, FINAL_B_HAT, MAX_TRACKING_ERROR_MPS, MIN_GAP_M, ROWS,
                               SAMPLE_COUNT)
from vehicle_sim.scenario import load_scenario


@pytest.fixture(scope='module')
def table(reference_offline):
    return lesson_table(reference_offline)


def listing_rows():
    """The rows of ROWS as the lesson's listing computes them in this process, when its seed
    text is beside the checkout; else the embedded rows.

    The embedded rows were computed on one OpenBLAS kernel; the listing's own products (``@``
    of 4-vectors and 4x4 matrices) differ in the last bit on another (measured here with
    OPENBLAS_CORETYPE=Haswell: b_hat of row 50 0.0008574829843153087 against ...079 from the
    listing and from the stack alike), so "equal to the listing" is judged against the listing
    run on the same machine."""
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / 'bench' / 'bench_sweep.py'
    spec = importlib.util.spec_from_file_location('bench_sweep_listing', path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    listing = bench.lesson_listing()
    if listing is None:
        return 'embedded', ROWS
    log = listing.run_simulation(listing.SimulationConfig())
    names = {'time': 'time', 'gap': 'gap', 'ego_speed': 'ego_speed',
             'command_speed': 'command_speed', 'torque_command': 'torque_command',
             'estimated_propulsion_gain': 'estimated_propulsion_gain',
             **{f'theta_{i}': f'theta_{i}' for i in range(5)}}
    return 'the listing, run here', tuple(
        (index, tuple(float(log[names[c]][index]) for c in COLUMNS)) for index, _ in ROWS)


def test_reference_drive_reproduces_the_listing_bit_for_bit(table):
    assert len(table['time']) == SAMPLE_COUNT
    source, rows = listing_rows()
    for index, values in rows:
        for column, expected in zip(COLUMNS, values):
            assert table[column][index] == expected, (source, column, index)
    # the embedded rows hold on another kernel too, to the drift its last bits leave in the
    # RLS over 80 s (measured with OPENBLAS_CORETYPE=Haswell: 2.0e-9 relative, b_hat at 47 s)
    for index, values in ROWS:
        for column, expected in zip(COLUMNS, values):
            assert table[column][index] == pytest.approx(expected, rel=1e-8, abs=1e-300), (
                column, index)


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
