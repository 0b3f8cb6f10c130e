"""The estimator's change detection measured: settling after a step, false alarms, residuals.

The ``gain_step`` family on the lesson's reference drive (its vehicle and 3 % sine grade, a
steady lead) and the ``payload_step`` family on the supervised truck (a 3-speed gearbox, so the
gain of the engaged gear moves with the mass), each with the step ratio swept over 0.5-2, with
and without sensor noise, driven by the stack without and with the shipped
``change_detection`` parameter file.  Per drive (figures of :func:`step_figures`): when the gain
estimate is within 10 % of the new gain for good (``settle_s``, from the step), how many
changes the estimator declared before the step (false) and after it, the delay of the first
one after it, the RMS one-step residual before and after the step, and the drive's smallest
gap and largest tracking error (the controllers do not use the estimate, so these must not
move).  :func:`false_alarms` drives long noisy stop-and-go and steady drives and counts every
declared change (there is none to find).

``python -m acc_studies.change_study --out docs/change_detection`` writes the tables
(``study.md``) and the plot (``settling.png``) that docs/change_detection.md shows (about 8
minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from acc_common.config import ConfigError, read_yaml
from acc_common.shipped import merged_parameters, shipped_params
from acc_studies.closed_loop import Loop, LoopConfigs, loop_configs
from vehicle_sim.families import batch_scenario
from vehicle_sim.scenario import scenario_path

#: The estimate is settled within this relative error of the new gain (batch's RLS_SETTLED_REL).
SETTLED_REL = 0.10
#: The noise of the noisy drives: the radar's stated figures (as the sweeps) and the ego's
#: wheel speed and accelerometer.
NOISE = {'sensors.lead_position.noise_std': 0.25, 'sensors.lead_speed.noise_std': 0.1,
         'sensors.ego_speed.noise_std': 0.02, 'sensors.ego_accel.noise_std': 0.05}
STEP_AT_S = 20.0
DURATION_S = 45.0


@dataclass(frozen=True)
class Case:
    """A family on a base, with the parameter files of the stack it is driven by."""

    family: str
    base: str
    params: tuple          #: parameter files of the stack without change detection
    supervisor: bool
    speed_mps: float
    #: the road's grade in place of the base's (steady cruise on a flat road excites one
    #: direction only: the estimator, gated, would learn nothing to lose)
    grade: Any = None

    def base_dict(self, unchanging: bool = False) -> dict:
        """The base scenario (``unchanging``: its gain held at its initial value; the
        reference's steps at 45 s)."""
        data = copy.deepcopy(read_yaml(scenario_path(self.base), 'scenario'))
        if self.grade is not None:
            data['road']['grade_rad'] = copy.deepcopy(self.grade)
        gain = data['powertrain'].get('gain')
        if unchanging and isinstance(gain, dict):
            data['powertrain']['gain'] = float(gain['initial'] if 'initial' in gain
                                               else gain['value'])
        return data

    def configs(self, detection: bool) -> LoopConfigs:
        files = list(self.params) + (['change_detection'] if detection else [])
        return loop_configs(merged_parameters([shipped_params(p) for p in files]),
                            supervised=self.supervisor)


CASES = {
    'gain_step': Case('gain_step', 'reference', (), False, 22.0),
    'payload_step': Case('payload_step', 'truck_brake_unladen_flat', ('supervised',), True,
                         22.0, {'type': 'sine', 'amplitude': 0.03, 'omega_radps': 0.08}),
}


def step_values(case: Case, ratios: np.ndarray, noisy: bool, seed0: int = 1) -> dict:
    """Family values of one drive per ratio (new gain over old; for the payload, old mass
    over new, so that it too is the gain's ratio)."""
    n = len(ratios)
    values: dict[str, Any] = {'speed_mps': np.full(n, case.speed_mps),
                              'headway_s': np.full(n, 1.7), 'at_s': np.full(n, STEP_AT_S)}
    if case.family == 'gain_step':
        values['gain_ratio'] = np.asarray(ratios, dtype=float)
    else:  # b ~ 1/m: a gain ratio r is a mass ratio 1/r; the unladen truck is 12.5 t
        base = read_yaml(scenario_path(case.base), 'scenario')
        unladen = float(base['powertrain']['mass_kg'])
        mass_ratio = 1.0 / np.asarray(ratios, dtype=float)
        # heavier: from unladen to laden; lighter: from laden to unladen
        values['payload_before_kg'] = np.where(mass_ratio >= 1.0, 0.0,
                                               unladen * (1.0 / mass_ratio - 1.0))
        values['payload_kg'] = np.where(mass_ratio >= 1.0, unladen * (mass_ratio - 1.0), 0.0)
    if noisy:
        values.update({k: np.full(n, v) for k, v in NOISE.items()})
        values['sensors.seed'] = seed0 + np.arange(n)
    return values


def _drive(case: Case, values: dict, detection: bool, duration_s: float,
           family: str | None = None) -> dict[str, np.ndarray]:
    """Series (samples, members) of the few signals the figures need; another ``family``
    than the case's drives its base with nothing changing."""
    scenario = batch_scenario(family or case.family, case.base_dict(family is not None),
                              values, duration_s)
    loop = Loop(scenario, case.configs(detection))
    names = ('t', 'b_hat', 'gain_true', 'residual', 'gap_true', 'e', 'rls_frozen',
             'rls_changes')
    log: dict[str, list] = {k: [] for k in names}
    while not loop.finished:
        v = loop.step()
        for k in names:
            log[k].append(np.broadcast_to(np.asarray(v[k], dtype=float), loop.batch_shape))
    return {k: np.array(x) for k, x in log.items()}


def step_figures(series: dict[str, np.ndarray], step_s: float) -> dict[str, np.ndarray]:
    """Per member: ``settle_s`` (NaN when not within :data:`SETTLED_REL` at the end),
    ``false_changes`` (declared before the step), ``changes_after``, ``delay_s`` (of the first
    after the step), ``rms_residual_before``/``_after`` [m/s^2] (the updates' one-step
    residual, the first 5 s of the drive left out as its start), ``min_gap_m``,
    ``max_tracking_error_mps``."""
    t = series['t'][:, 0] if series['t'].ndim > 1 else series['t']
    after = t >= step_s
    error = np.abs(series['b_hat'] / series['gain_true'] - 1.0)
    inside = error[after] <= SETTLED_REL
    last_out = np.where(inside.all(axis=0), -1,
                        inside.shape[0] - 1 - np.argmax(~inside[::-1], axis=0))
    settle = np.where(inside[-1], t[after][np.minimum(last_out + 1, inside.shape[0] - 1)]
                      - step_s, np.nan)
    settle = np.where(inside.all(axis=0), 0.0, settle)
    changes = series['rls_changes']
    before_step = changes[~after][-1] if (~after).any() else np.zeros(changes.shape[1])
    later = changes[after] - before_step
    first = np.argmax(later > 0, axis=0)
    delay = np.where(later[-1] > 0, t[after][first] - step_s, np.nan)
    residual = np.where(series['rls_frozen'] > 0, np.nan, series['residual'])
    early = t >= 5.0

    def rms(mask):
        with warnings.catch_warnings():  # a member without an update there: NaN, said so
            warnings.simplefilter('ignore', RuntimeWarning)
            return np.sqrt(np.nanmean(residual[mask] ** 2, axis=0))
    return {'settle_s': settle, 'false_changes': before_step, 'changes_after': later[-1],
            'delay_s': delay, 'rms_residual_before': rms(early & ~after),
            'rms_residual_after': rms(after), 'min_gap_m': np.nanmin(series['gap_true'], axis=0),
            'max_tracking_error_mps': np.nanmax(np.abs(series['e']), axis=0)}


def step_sweep(case: Case, ratios: np.ndarray, noisy: bool, detection: bool,
               duration_s: float = DURATION_S) -> dict[str, np.ndarray]:
    """:func:`step_figures` of one drive per ratio."""
    series = _drive(case, step_values(case, ratios, noisy), detection, duration_s)
    return step_figures(series, STEP_AT_S)


def false_alarms(case: Case, drives: int, duration_s: float,
                 seed0: int = 101) -> dict[str, float]:
    """Declared changes in ``drives`` long drives of ``case``'s base with sensor noise and
    nothing changing: stop-and-go (the lead stops and drives off every minute) on half of
    them, steady following on the other half.  Returns the count, the hours driven and the
    rate per hour."""
    n = drives // 2
    noise = {k: np.full(n, v) for k, v in NOISE.items()}
    speeds = np.linspace(10.0, 28.0, n)
    total = 0.0
    for family, extra in (('stop_and_go', {'decel_mps2': np.full(n, 2.0),
                                          'accel_mps2': np.full(n, 1.0),
                                          'stop_s': np.full(n, 10.0),
                                          'start_s': np.full(n, 20.0),
                                          'cycles': max(1, int(duration_s // 60))}),
                          ('grade_step', {'at_s': np.full(n, 0.5 * duration_s),
                                          'grade_rad': np.linspace(-0.04, 0.04, n)})):
        values = {'speed_mps': speeds, 'headway_s': np.full(n, 1.7), **noise,
                  'sensors.seed': seed0 + np.arange(n) + (n if family != 'stop_and_go' else 0),
                  **extra}
        series = _drive(case, values, True, duration_s, family)
        total += float(series['rls_changes'][-1].sum())
    hours = 2 * n * duration_s / 3600.0
    return {'drives': 2 * n, 'hours': hours, 'changes': total, 'per_hour': total / hours}


# -- report -------------------------------------------------------------------------------


def _fmt(x: float, spec: str = '.2f') -> str:
    return 'never' if not math.isfinite(x) else format(x, spec)


def report_table(rows: list[tuple[str, dict]]) -> str:
    """Markdown: one line per (label, figures of a sweep)."""
    head = ('| drives | settled (within 10 %) | settle median / max [s] | false changes | '
            'detected after the step | delay median [s] | RMS residual before / after '
            '[m/s^2] | min gap [m] | max tracking error [m/s] |\n'
            '|---|---|---|---|---|---|---|---|---|\n')
    lines = []
    for label, f in rows:
        settle = f['settle_s']
        ok = np.isfinite(settle)
        med = float(np.median(settle[ok])) if ok.any() else math.nan
        worst = float(np.max(np.where(ok, settle, np.inf)))
        detected = f['changes_after'] > 0
        delay = float(np.nanmedian(f['delay_s'])) if detected.any() else math.nan
        lines.append(
            f'| {label} | {int(ok.sum())}/{len(settle)} | {_fmt(med)} / {_fmt(worst)} | '
            f'{int(f["false_changes"].sum())} | {int(detected.sum())}/{len(settle)} | '
            f'{_fmt(delay)} | {np.nanmedian(f["rms_residual_before"]):.4f} / '
            f'{np.nanmedian(f["rms_residual_after"]):.4f} | {np.min(f["min_gap_m"]):.2f} | '
            f'{np.max(f["max_tracking_error_mps"]):.3f} |')
    return head + '\n'.join(lines) + '\n'


def plot(results: dict, ratios: np.ndarray, path: Path) -> None:
    """Settling time against the step ratio, per family and noise, without and with."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(CASES), figsize=(11, 4), sharey=True)
    for ax, family in zip(np.atleast_1d(axes), CASES):
        for (noisy, detection), style in (((False, False), 'C0--'), ((True, False), 'C1--'),
                                          ((False, True), 'C0-o'), ((True, True), 'C1-o')):
            settle = results[family, noisy, detection]['settle_s']
            shown = np.where(np.isfinite(settle), settle, DURATION_S - STEP_AT_S)
            ax.plot(ratios, shown, style, ms=3,
                    label=f'{"change detection" if detection else "default"}, '
                          f'{"noisy" if noisy else "no noise"}')
        ax.axhline(5.0, color='grey', lw=0.8, ls=':')
        ax.set_xscale('log')
        ax.minorticks_off()
        ax.set_xticks([0.5, 0.7, 1.0, 1.4, 2.0], ['0.5', '0.7', '1', '1.4', '2'])
        ax.set_title(family)
        ax.set_xlabel('new gain / old gain')
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel(f'b_hat within 10 % after [s] (top: not by '
                                      f'{DURATION_S - STEP_AT_S:.0f} s)')
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m acc_studies.change_study',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, required=True, help='directory for the report')
    parser.add_argument('--ratios', type=int, default=13,
                        help='step ratios, log-spaced over 0.5-2 (default 13)')
    parser.add_argument('--false-alarm-drives', type=int, default=32)
    parser.add_argument('--false-alarm-s', type=float, default=600.0)
    args = parser.parse_args(argv)
    try:
        if args.ratios < 2 or args.false_alarm_drives < 2 or args.false_alarm_s <= 60:
            raise ConfigError('--ratios and --false-alarm-drives need at least 2, '
                              '--false-alarm-s more than 60')
        args.out.mkdir(parents=True, exist_ok=True)
        ratios = np.geomspace(0.5, 2.0, args.ratios)
        ratios = ratios[np.abs(ratios - 1.0) > 1e-9]  # a ratio of 1 is no step
        results = {}
        text = []
        for family, case in CASES.items():
            rows = []
            for noisy in (False, True):
                for detection in (False, True):
                    print(f'{family}: noise {noisy}, change detection {detection} ...',
                          file=sys.stderr)
                    f = step_sweep(case, ratios, noisy, detection)
                    results[family, noisy, detection] = f
                    rows.append((f'{"change detection" if detection else "default"}, '
                                 f'{"noisy" if noisy else "no noise"}', f))
            text.append(f'### {family} (base {case.base})\n\n' + report_table(rows))
        for family, case in CASES.items():
            print(f'{family}: false alarms ...', file=sys.stderr)
            fa = false_alarms(case, args.false_alarm_drives, args.false_alarm_s)
            text.append(f'false alarms, {family} stack: {int(fa["changes"])} changes declared '
                        f'in {fa["drives"]} drives ({fa["hours"]:.2f} h) of noisy stop-and-go '
                        f'and steady following: {fa["per_hour"]:.2f} per hour\n')
        plot(results, ratios, args.out / 'settling.png')
        (args.out / 'study.md').write_text(
            '<!-- written by python -m acc_studies.change_study --out docs/change_detection -->'
            '\n\n' + '\n'.join(text))
        print('\n'.join(text))
    except ConfigError as exc:
        print(f'change_study: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
