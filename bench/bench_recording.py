#!/usr/bin/env python3
"""Cost of recording, and speed of analysis, as ratios against baselines in the same process.

1. Recorder overhead: the lockstep reference drive with and without the recorder (acc-run, in
   one process and with a process per node), drive time as the simulator measures it.
2. Analysis: acc-analyze's reading and metrics (and plots) on a long recording, against the
   time to read the file's bytes once.

Usage: bench/bench_recording.py [--repeat N] [--long RECORDING] [--no-overhead]
Make a one-hour recording first with:  acc-run --in-process --duration 3600 --out runs/hour
Nothing is asserted here: speed is never a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))


def drive(extra: list[str]) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'run'
        proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--out', str(out),
                               *extra], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(proc.stdout + proc.stderr)
        return json.loads((out / 'metrics.json').read_text())['wall_time_s']


def overhead(repeat: int) -> None:
    print('recorder overhead, reference drive (drive time, median of '
          f'{repeat}; timer resolution {time.get_clock_info("perf_counter").resolution:.0e} s)')
    print(f'{"mode":30s} {"no recording":>14s} {"recording":>11s} {"ratio":>7s}')
    for mode, flags in (('one process', ['--in-process']), ('a process per node', [])):
        base = [drive(flags + ['--no-record']) for _ in range(repeat)]
        rec = [drive(flags) for _ in range(repeat)]
        b, r = statistics.median(base), statistics.median(rec)
        print(f'{mode:30s} {b:12.2f} s {r:9.2f} s {r / b:7.2f}   '
              f'(runs: {[round(x, 2) for x in base]} / {[round(x, 2) for x in rec]})')


def analysis(path: str, repeat: int) -> None:
    from acc_recordings.analyze import load_series, main as analyze_main, validation_metrics
    from acc_recordings.recording import mcap_path
    file = mcap_path(path)
    size = file.stat().st_size

    def timed(fn):
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return statistics.median(times), min(times)

    raw, _ = timed(lambda: file.read_bytes())
    series = load_series(path)
    n = len(series['t'])
    read, _ = timed(lambda: load_series(path))
    metrics, _ = timed(lambda: validation_metrics(load_series(path)))
    with tempfile.TemporaryDirectory() as tmp:
        full, _ = timed(lambda: analyze_main([path, '--out', tmp]))
    print(f'analysis of {file.name}: {n} samples ({series["t"][-1]:.0f} s at '
          f'{(n - 1) / series["t"][-1]:.0f} Hz), {size / 2**20:.1f} MiB; median of {repeat}')
    print(f'{"step":40s} {"seconds":>8s} {"/ read bytes":>12s}')
    for name, value in (('read the file bytes (baseline)', raw),
                        ('decode + assemble series', read),
                        ('series + section 14 metrics', metrics),
                        ('acc-analyze: metrics, 6 plots, report', full)):
        print(f'{name:40s} {value:8.3f} {value / raw:12.1f}')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--long', help='a long recording to analyse (e.g. one hour)')
    parser.add_argument('--no-overhead', action='store_true')
    args = parser.parse_args()
    if not args.no_overhead:
        overhead(args.repeat)
    if args.long:
        analysis(args.long, args.repeat)
    return 0


if __name__ == '__main__':
    sys.exit(main())
