"""Shared fixtures of the graph tests."""

import json
import subprocess
import sys

import pytest


@pytest.fixture(scope='session')
def reference_run(tmp_path_factory):
    """The reference drive through acc-run (a process per node), recorded: (dir, metrics)."""
    out = tmp_path_factory.mktemp('runs') / 'reference'
    proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--out', str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, json.loads((out / 'metrics.json').read_text())
