"""The shipped sweeps: the lead-braking one (2,048 drives of the supervised truck, Sobol), the
friction one (1,024 drives, roads from dry to ice) and issue 21's (ordinary traffic, approaches,
cut-outs, stop-and-go, a stale radar): no preventable drive collides or comes closer than the
margin, and no drive fails; their reports are what docs/sweeps holds."""

from importlib import resources

import numpy as np
import pyarrow.parquet as pq
import pytest

from acc_studies.sweep import main

pytestmark = pytest.mark.slow  # minutes: the full suite, not the fast tier

SHIPPED = str(resources.files('acc_studies') / 'sweeps' / 'lead_braking_truck.yaml')
FRICTION = str(resources.files('acc_studies') / 'sweeps' / 'friction_truck.yaml')


def test_the_shipped_lead_braking_sweep_has_no_preventable_collision(tmp_path):
    out = tmp_path / 'sweep'
    code = main([SHIPPED, '--out', str(out), '--workers', '2', '--no-progress', '--no-plots'])
    table = pq.read_table(out / 'results.parquet').to_pydict()
    assert len(table['drive']) >= 2000 and sorted(table['drive']) == list(range(2048))
    preventable = np.array(table['preventable']) == 1.0
    collided = np.array(table['collision'])
    assert np.count_nonzero(preventable) > 1500, 'most of the family is preventable'
    assert not np.any(collided & preventable), 'no collision where physics allows a stop'
    assert np.min(np.array(table['min_gap_m'])[preventable]) >= 2.0
    assert code == 0
    assert 'collisions among the preventable (target 0) | 0 |' in (out / 'report.md').read_text()


def test_the_shipped_friction_sweep_stops_wherever_the_road_lets_the_reference_stop(tmp_path):
    out = tmp_path / 'sweep'
    code = main([FRICTION, '--out', str(out), '--workers', '2', '--no-progress', '--no-plots'])
    table = {k: np.array(v) for k, v in pq.read_table(out / 'results.parquet').to_pydict().items()}
    assert sorted(table['drive']) == list(range(1024))
    assert table['road.friction'].min() < 0.11 and table['road.friction'].max() > 0.99
    preventable = table['preventable'] == 1.0
    assert np.count_nonzero(preventable) > 900
    assert not np.any(table['collision'].astype(bool) & preventable)
    assert np.min(table['min_gap_m'][preventable]) >= 2.0
    assert not np.any(table['verdict'] == 'fail') and code == 0
    # icy drives are in it and stop too: the road, not luck
    icy = preventable & (table['road.friction'] < 0.2)
    assert np.count_nonzero(icy) > 50 and np.min(table['min_gap_m'][icy]) >= 2.0


@pytest.mark.slow
@pytest.mark.parametrize('name', ['ordinary_driving_truck', 'approach_truck', 'cut_out_truck',
                                  'stop_and_go_truck', 'sensor_dropout_truck',
                                  'range_dropout_truck'])
def test_the_other_shipped_sweeps_keep_every_preventable_drive_off_the_lead(tmp_path, name):
    """Issue 21's sweeps: ordinary traffic without a single full braking, CCRs/CCRm approaches,
    cut-outs, stop-and-go on -8 % to +10 % without standing for nothing, and a stale radar
    during hard braking: no failure, no preventable drive within 2 m, none stuck."""
    spec = str(resources.files('acc_studies') / 'sweeps' / f'{name}.yaml')
    out = tmp_path / 'sweep'
    code = main([spec, '--out', str(out), '--workers', '2', '--no-progress', '--no-plots'])
    table = {k: np.array(v) for k, v in pq.read_table(out / 'results.parquet').to_pydict().items()}
    preventable = table['preventable'] == 1.0
    assert np.count_nonzero(preventable) > 0.9 * len(preventable)
    assert not np.any(table['collision'].astype(bool) & preventable)
    assert np.min(table['min_gap_m'][preventable]) >= 2.0
    assert not np.any(table['stuck'].astype(bool)) and not np.any(table['verdict'] == 'fail')
    assert code == 0
    if name == 'ordinary_driving_truck':  # the ACC alone handles ordinary traffic
        assert np.all(table['override_s'] == 0.0)
    if name == 'stop_and_go_truck':
        assert np.all(table['override_s'] + table['partial_s'] == 0.0)
    if name in ('sensor_dropout_truck', 'range_dropout_truck'):
        # the frozen channel is left out from its first repeat: the track goes on with the
        # other, no FAULT for a short stale run, and full braking only where it was needed
        # (believing the repeats until the range/range-rate check caught them, full braking
        # was needless in 44 % and 17 % of these drives)
        assert np.mean(table['fault_s'] > 0.0) < 0.02
        assert np.mean(table['needless_emergency']) < 0.03
