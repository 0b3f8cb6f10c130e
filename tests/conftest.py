"""Shared fixtures of the graph tests."""

import json
import subprocess
import sys

import pytest


@pytest.fixture(scope='session')
def reference_run(tmp_path_factory):
    """The reference drive through acc-run (a process per node), recorded: (dir, metrics);
    run once per test run, its summary kept in ``dir/stdout.txt``."""
    out = tmp_path_factory.mktemp('runs') / 'reference'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--out', str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (out / 'stdout.txt').write_text(proc.stdout, encoding='utf-8')
    return out, json.loads((out / 'metrics.json').read_text())


@pytest.fixture(scope='session')
def reference_offline():
    """The reference drive through the offline loop of the cores (the graph's oracle), once."""
    from acc_studies.closed_loop import simulate
    from vehicle_sim.scenario import load_scenario
    return simulate(load_scenario('reference'))
