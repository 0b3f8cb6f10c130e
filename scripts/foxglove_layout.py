#!/usr/bin/env python3
"""Write docs/foxglove/acc_layout.json, the Foxglove layout of a drive served live
(``acc-run --live``, ``acc-live``) or recorded (an MCAP file opened in Foxglove): plots of the
gap and the desired gap, the speeds, the accelerations, the torque, the gain estimate against
the truth, the supervisor's mode, warnings and take-over requests, the RLS's health, and the
nodes' /diagnostics.  The plots' paths index the labelled arrays by the fields acc_common.fields
declares (``data[0]`` is ``stamp_s``), so the layout follows a field that moves.

Usage: scripts/foxglove_layout.py [--check]   (--check: exit 1 if the shipped file differs)
       scripts/foxglove_layout.py --preview RECORDING PNG   (the layout's plots, drawn from a
       recording with matplotlib: what the panels show, for the docs)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from acc_common import topics
from acc_common.fields import LABELLED_FIELDS

OUT = Path(__file__).resolve().parents[1] / 'docs' / 'foxglove' / 'acc_layout.json'

#: panel id -> (title, [(topic, field), ...])
PLOTS = {
    'Plot!gap': ('gap and desired gap [m]', [(topics.OUTER_STATE, 'gap_m'),
                                              (topics.OUTER_STATE, 'desired_gap_m'),
                                              (topics.TRUTH, 'gap_m')]),
    'Plot!speeds': ('speeds [m/s]', [(topics.VEHICLE_STATE, 'lead_v_mps'),
                                     (topics.VEHICLE_STATE, 'ego_v_mps'),
                                     (topics.INNER_STATE, 'v_c_mps')]),
    'Plot!accel': ('accelerations [m/s^2]', [(topics.VEHICLE_STATE, 'ego_a_mps2'),
                                             (topics.OUTER_STATE, 'a_ref_mps2'),
                                             (topics.TRUTH, 'lead_accel_mps2')]),
    'Plot!torque': ('torque [N m]', [(topics.INNER_STATE, 'torque_nm'),
                                     (topics.VEHICLE_STATE, 'torque_applied_nm'),
                                     (topics.SUPERVISOR_STATE, 'torque_nm')]),
    'Plot!gain': ('gain estimate b_hat against the truth [m/s^2 per N m]',
                  [(topics.RLS_ESTIMATE, 'b_hat'), (topics.TRUTH, 'gain_true')]),
    'Plot!supervisor': ('supervisor: mode (0 nominal, 1 full, 2 fault, 3 fallback, 4 partial), '
                        'warning, take-over', [(topics.SUPERVISOR_STATE, 'mode'),
                                               (topics.SUPERVISOR_STATE, 'warning'),
                                               (topics.SUPERVISOR_STATE, 'takeover')]),
    'Plot!rls': ('RLS health: residual [m/s^2], covariance condition', [
        (topics.RLS_ESTIMATE, 'residual_mps2'), (topics.RLS_ESTIMATE, 'covariance_condition')]),
}


def path(topic: str, field: str) -> str:
    """The message path of ``field`` of a labelled array on ``topic``."""
    return f'{topic}.data[{("stamp_s", *LABELLED_FIELDS[topic]).index(field)}]'


def layout() -> dict:
    config: dict = {}
    for panel, (title, series) in PLOTS.items():
        config[panel] = {
            'title': title, 'showLegend': True, 'legendDisplay': 'floating',
            'xAxisVal': 'timestamp', 'followingViewWidth': 30,
            'paths': [{'value': path(topic, field), 'enabled': True, 'label': field,
                       'timestampMethod': 'receiveTime'} for topic, field in series]}
    config['DiagnosticSummary!diag'] = {'topicToRender': topics.DIAGNOSTICS, 'minLevel': 0}
    plots = list(PLOTS)

    def column(ids: list[str]) -> dict | str:
        if len(ids) == 1:
            return ids[0]
        half = len(ids) // 2
        return {'first': column(ids[:half]), 'second': column(ids[half:]),
                'direction': 'column', 'splitPercentage': 100 * half / len(ids)}
    return {'configById': config, 'globalVariables': {}, 'userNodes': {},
            'playbackConfig': {'speed': 1.0},
            'layout': {'first': column(plots[:4]),
                       'second': column(plots[4:] + ['DiagnosticSummary!diag']),
                       'direction': 'row', 'splitPercentage': 55}}


def preview(recording: str, png: str) -> None:
    """The layout's plot panels drawn from ``recording`` (its labelled arrays by the same
    field indices), in the layout's order."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from acc_recordings.recording import read_recording
    channels = read_recording(recording)
    fig, axes = plt.subplots(4, 2, figsize=(13, 11), sharex=True)
    for ax, (panel, (title, series)) in zip(axes.T.ravel(), PLOTS.items()):
        for topic, field in series:
            channel = channels.get(topic)
            if channel is None or field not in channel.columns:
                continue
            ax.plot(channel.publish_ns * 1e-9, channel.columns[field], lw=1.0,
                    label=path(topic, field).replace('.data', ' data') + f' ({field})')
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=6, loc='best')
        ax.grid(True, alpha=0.3)
    axes[-1, 1].axis('off')
    axes[-1, 1].text(0.02, 0.5, 'DiagnosticSummary panel: every node\'s /diagnostics status\n'
                     '(drawn by Foxglove; not reproduced here)', fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel('sim time [s]')
    fig.suptitle(f'docs/foxglove/acc_layout.json, its plots drawn from {Path(recording).name}',
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(png, dpi=90)


def main() -> int:
    if sys.argv[1:2] == ['--preview'] and len(sys.argv) == 4:
        preview(sys.argv[2], sys.argv[3])
        return 0
    text = json.dumps(layout(), indent=2) + '\n'
    if '--check' in sys.argv[1:]:
        return 0 if OUT.read_text(encoding='utf-8') == text else 1
    OUT.write_text(text, encoding='utf-8')
    print(OUT)
    return 0


if __name__ == '__main__':
    sys.exit(main())
