"""Graph equals offline on a sample of every shipped sweep (issue 21): a drive of each spec,
written as the scenario file acc-run replays, driven through the node graph (supervised,
recorded) gives the smallest true gap and the time in full and partial braking of the sweep's
batch, sample for sample: in one process for every sweep, with a process per node for the
lead-braking and the stale-sensor sweeps."""

import dataclasses
import json
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest
import yaml

from acc_studies.sweep import load_spec, row_values, run_chunk, unit_samples
from vehicle_sim.families import member_dict

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SWEEPS = resources.files('acc_studies') / 'sweeps'
#: (spec, drive, a process per node, a parameter file added to the spec's): the drive is an
#: ordinary member, not a chosen one; the barrier filter's drive is one where it brakes
CASES = [('lead_braking_truck', 11, True, ''), ('friction_truck', 11, False, ''),
         ('ordinary_driving_truck', 11, False, ''), ('approach_truck', 11, False, ''),
         ('cut_out_truck', 11, False, ''), ('stop_and_go_truck', 11, False, ''),
         ('sensor_dropout_truck', 11, True, ''), ('range_dropout_truck', 11, False, ''),
         ('lead_braking_truck', 10, False, 'barrier')]


@pytest.mark.parametrize('name, drive, per_node, extra', CASES)
def test_a_drive_of_the_sweep_through_the_graph_is_the_batch_drive(tmp_path, name, drive,
                                                                    per_node, extra):
    spec = load_spec(str(SWEEPS / f'{name}.yaml'))
    spec = dataclasses.replace(spec, params=spec.params + ((extra,) if extra else ()))
    unit = unit_samples(spec)
    table = run_chunk(spec, unit[[drive]], np.array([drive]))
    # the member's own end: past the horizon while it was mid-approach
    data = member_dict(spec.family, spec.base, row_values(spec, table, 0), 0,
                       spec.member_duration_s(table['end_t_s'][0]), f'{name}-drive-{drive}')
    scenario = tmp_path / 'drive.yaml'
    scenario.write_text(yaml.safe_dump(data, sort_keys=False), encoding='utf-8')
    out = tmp_path / 'run'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--scenario', str(scenario),
                           *(f'--params={p}' for p in spec.params), '--supervisor', '--quiet',
                           '--out', str(out), *([] if per_node else ['--in-process'])],
                          capture_output=True, text=True, timeout=600)
    metrics = json.loads((out / 'metrics.json').read_text())
    assert proc.returncode == (1 if table['collision'][0] else 0), proc.stdout + proc.stderr
    safety = metrics['safety']
    assert safety['min_true_gap_m'] == pytest.approx(table['min_gap_m'][0], abs=1e-9)
    assert safety['override_s'] == pytest.approx(table['override_s'][0], abs=1e-9)
    assert safety['partial_s'] == pytest.approx(table['partial_s'][0], abs=1e-9)
    if extra:  # the barrier's drive: it braked partially
        assert table['partial_s'][0] > 0.5
