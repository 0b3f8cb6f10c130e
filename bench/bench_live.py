#!/usr/bin/env python3
"""What serving a drive live to Foxglove costs: the reference drive with ``--live`` and a
viewer subscribed to every channel, against the same drive without it.

Each drive is its own acc-run process (one process for the graph, ``--in-process``, recorded);
the viewer is a client of Foxglove's WebSocket protocol in this process (tests/
foxglove_client.py), so it takes the drive's CPU as a browser beside it would.  The two cases
alternate round by round (the order reversed every other round); printed are the medians of
the drive time (the simulator's own) and the ratio of the medians with a 90 % bootstrap
interval, and how many messages the viewer decoded.

Usage: bench/bench_live.py [--repeat N] [--duration S]
Nothing here is asserted (speed is never a test).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests'))
sys.path.insert(0, str(ROOT / 'bench'))
from bench_auth import ratio_interval  # noqa: E402
from foxglove_client import FoxgloveClient, free_port  # noqa: E402


def drive(duration: float, live: bool) -> tuple[float, int]:
    """One drive's time, and what the viewer decoded (0 without the live view)."""
    client = None
    extra: list[str] = []
    if live:
        port = free_port()
        client = FoxgloveClient(port, run_s=600.0)
        client.start()
        extra = ['--live', str(port)]
    with tempfile.TemporaryDirectory() as out:
        proc = subprocess.run([sys.executable, '-m', 'acc_bringup.run', '--in-process',
                               '--quiet', '--out', out, *(['--duration', str(duration)]
                                                          if duration > 0 else []), *extra],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(proc.stdout + proc.stderr)
        wall = json.loads(Path(out, 'metrics.json').read_text())['wall_time_s']
    decoded = 0
    if client is not None:
        client.join(30.0)
        decoded = sum(client.decoded.values())
    return wall, decoded


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5)
    parser.add_argument('--duration', type=float, default=0.0, help='0 = the scenario\'s')
    opts = parser.parse_args()
    times: dict[bool, list[float]] = {False: [], True: []}
    decoded: list[int] = []
    for k in range(opts.repeat):
        for live in ((False, True) if k % 2 == 0 else (True, False)):
            wall, n = drive(opts.duration, live)
            times[live].append(wall)
            if live:
                decoded.append(n)
        print(f'  round {k + 1}/{opts.repeat} done', file=sys.stderr, flush=True)
    ratio, lo, hi = ratio_interval(times[True], times[False])
    print(f'reference drive, one process, recorded; {opts.repeat} alternating rounds')
    print('| case | drive time, median (min-max) |')
    print('|---|---|')
    for live, name in ((False, 'without the live view'),
                       (True, '--live, a viewer on every channel')):
        t = times[live]
        print(f'| {name} | {statistics.median(t):.2f} s ({min(t):.2f}-{max(t):.2f}) |')
    print(f'live / not: {ratio:.3f} (90 % interval {lo:.3f}-{hi:.3f}); the viewer decoded '
          f'{statistics.median(decoded):.0f} messages a drive (median)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
