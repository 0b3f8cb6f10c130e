"""The shipped lead-braking sweep (2,048 drives of the supervised truck, Sobol): no preventable
drive collides or comes closer than the margin; its report is what docs/sweeps holds."""

from importlib import resources

import numpy as np
import pyarrow.parquet as pq

from acc_bringup.sweep import main

SHIPPED = str(resources.files('acc_bringup') / 'sweeps' / 'lead_braking_truck.yaml')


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
