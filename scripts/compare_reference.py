#!/usr/bin/env python3
"""Compare a run's trajectory.csv with the lesson's reference CSV, column by column.

Usage: scripts/compare_reference.py RUN_DIR/trajectory.csv [lesson_reference.csv]

Prints, per column, the largest absolute difference, the largest relative difference
(|a - b| / max(|b|, 1)) and the share of samples that are bit-identical.  Exits 1 if a column
differs by more than 1e-9 relative.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    run = np.genfromtxt(sys.argv[1], delimiter=',', names=True)
    default = Path(__file__).resolve().parents[2] / 'shared/reference/lesson_reference.csv'
    ref = np.genfromtxt(sys.argv[2] if len(sys.argv) > 2 else default, delimiter=',',
                        names=True)
    if len(run) != len(ref):
        print(f'row counts differ: run {len(run)}, reference {len(ref)}')
        return 1
    worst = 0.0
    print(f'{"column":28s} {"max abs":>10s} {"max rel":>10s} {"identical":>9s}')
    for name in ref.dtype.names:
        diff = np.abs(run[name] - ref[name])
        rel = float(np.max(diff / np.maximum(np.abs(ref[name]), 1.0)))
        worst = max(worst, rel)
        print(f'{name:28s} {diff.max():10.3e} {rel:10.3e} {np.mean(diff == 0):9.4f}')
    print(f'{len(ref)} rows; worst relative difference {worst:.3e}')
    return 0 if worst <= 1e-9 else 1


if __name__ == '__main__':
    sys.exit(main())
