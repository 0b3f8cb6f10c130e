#!/usr/bin/env python3
"""Consecutive multi-process starts of the graph on a loaded machine: does the start handshake
ever fail?

    bench/bench_starts.py [--starts 50] [--burners 1] [--out runs/bench_starts]

Each start is a short recorded drive (``acc-run --duration 1 --startup-retries 0``: a failed
handshake is a failure, not a retry) with a process per node, while ``--burners`` processes
keep cores busy beside it.  Prints every start's wall time and the count of failures; exit 1 if
any start failed.  Loopback only; a ROS domain of its own.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path


def burn(stop_at: float) -> None:
    """Keep one core busy until ``stop_at`` (wall time)."""
    x = 0
    while time.time() < stop_at:
        x = (x * 1103515245 + 12345) % 2**31


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--starts', type=int, default=50)
    parser.add_argument('--burners', type=int, default=1)
    parser.add_argument('--out', type=Path, default=Path('runs/bench_starts'))
    args = parser.parse_args()
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': os.environ.get('ROS_DOMAIN_ID', '222')}
    shutil.rmtree(args.out, ignore_errors=True)
    burners = [multiprocessing.Process(target=burn, args=(time.time() + 3600,), daemon=True)
               for _ in range(args.burners)]
    for b in burners:
        b.start()
    failures, times = [], []
    try:
        for i in range(args.starts):
            out = args.out / f'start_{i:03d}'
            begin = time.monotonic()
            proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--duration', '1',
                                   '--startup-retries', '0', '--startup-timeout', '60',
                                   '--out', str(out), '--quiet'], capture_output=True,
                                  text=True, env=env, timeout=300)
            took = time.monotonic() - begin
            times.append(took)
            ok = proc.returncode == 0
            if not ok:
                errors = json.loads((out / 'metrics.json').read_text()).get('errors', []) \
                    if (out / 'metrics.json').is_file() else [proc.stderr[-300:]]
                failures.append((i, errors[:1]))
            print(f'start {i + 1:3d}/{args.starts}: {"ok" if ok else "FAILED"} in {took:.1f} s',
                  flush=True)
    finally:
        for b in burners:
            b.terminate()
    print(f'{args.starts - len(failures)} of {args.starts} starts drove (burners: '
          f'{args.burners}); wall per start median {statistics.median(times):.1f} s, '
          f'max {max(times):.1f} s')
    for i, errors in failures:
        print(f'  start {i + 1}: {errors}')
    return 1 if failures else 0


if __name__ == '__main__':
    raise SystemExit(main())
