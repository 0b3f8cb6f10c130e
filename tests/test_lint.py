"""The tree is linted (ruff, ruff.toml) and type-checked (mypy, mypy.ini), both pinned in
requirements.lock: a finding is a failing test, with the tool's own report."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_ruff_finds_nothing():
    proc = run('ruff', 'check', '--no-cache', '.')
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_finds_nothing_in_src():
    proc = run('mypy', '--cache-dir', '/tmp/acc-mypy-cache')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Success' in proc.stdout
