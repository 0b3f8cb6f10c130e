#!/usr/bin/env python3
"""Drive the shipped section-6 scenarios through the supervised graph and print the docs table.

    scripts/scenario_table.py [--out runs/scenarios] [--multi-process]

Each scenario runs with ``acc-run --supervisor --params supervised`` (in one process unless
--multi-process) and is recorded under ``--out``; the table is made from each run's
metrics.json (``safety``, ``preventable``, ``reference_margin_m``), the figures ``acc-analyze``
reads from the same recording.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

SCENARIOS = ('lead_brake_stop', 'cut_in', 'stop_and_go', 'climb_descent', 'payload_doubling',
             'controller_stops', *(f'truck_brake_{load}_{road}' for load in ('unladen', 'laden')
                                   for road in ('flat', 'descent', 'climb')),
             'truck_brake_wet', 'truck_brake_icy', 'truck_brake_friction_step')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=Path('runs/scenarios'))
    parser.add_argument('--multi-process', action='store_true')
    args = parser.parse_args()
    rows = ['| scenario | preventable | reference margin [m] | min gap [m] | min TTC [s] | '
            'peak jerk [m/s^3] | override [s] | fallback [s] | supervisor modes | result |',
            '|---|---|---|---|---|---|---|---|---|---|']
    failed = 0
    for name in SCENARIOS:
        out = args.out / name
        command = [sys.executable, '-m', 'acc_bringup.run', '--scenario', name, '--supervisor',
                   '--params', 'supervised', '--out', str(out), '--quiet']
        if not args.multi_process:
            command.append('--in-process')
        print(f'driving {name} ...', file=sys.stderr, flush=True)
        proc = subprocess.run(command, capture_output=True, text=True)
        metrics = json.loads((out / 'metrics.json').read_text())
        report = json.loads((out / 'reports' / 'safety_supervisor.json').read_text())
        visited = ' -> '.join(['NOMINAL'] + [t['to'] for t in report['transitions']])
        s = metrics['safety']
        ttc = f'{s["min_ttc_s"]:.2f}' if s['min_ttc_s'] < 100.0 else '> 100'
        failed += proc.returncode != 0
        prevent = {True: 'yes', False: 'no', None: 'n/a'}[metrics['preventable']]
        margin = metrics['reference_margin_m']
        rows.append(f'| `{name}` | {prevent} | '
                    f'{"n/a" if margin is None else format(margin, ".2f")} | '
                    f'{s["min_true_gap_m"]:.2f} | {ttc} | {s["peak_jerk_mps3"]:.2f} | '
                    f'{s["override_s"]:.2f} | {s["fallback_s"]:.2f} | {visited} | '
                    f'{"ok" if proc.returncode == 0 else "FAILED"} |')
    print('\n'.join(rows))
    return 1 if failed else 0


if __name__ == '__main__':
    raise SystemExit(main())
