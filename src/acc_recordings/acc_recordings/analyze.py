"""``acc-analyze``: validation metrics, plots and a report, from a recording alone.

Usage::

    acc-analyze RECORDING [--out DIR] [--min-gap M] [--min-ttc S] [--max-tracking-error V]
                          [--max-jerk J] [--max-b-settling S]
    acc-analyze --compare A B [--out DIR]

``RECORDING`` is a bag directory or its ``.mcap`` file.  The metrics are those of the lesson's
section 14 (validation); ``--out`` (default ``RECORDING/analysis``) receives ``metrics.json``,
PNG plots and ``report.md``.  A drive that ended in a collision is a failure: ``collision``
(time, relative speed) in the metrics, ``ok`` false, exit code 1, and whether the reference of
:mod:`vehicle_sim.preventability` would have avoided it (from the scenario stored in the
recording).  With a threshold given, the exit code is 3 when it is violated, so CI can gate on
a drive.  Nothing here needs ROS: the recording is read with mcap and numpy.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from acc_recordings.series import series_from_recording
from acc_studies.metrics import summary_metrics
from acc_recordings.recording import RecordingReadError, read_recording
from safety_supervisor.supervisor import time_to_collision

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_THRESHOLD = 0, 1, 2, 3
SETTLING_BAND = 0.02  #: b_hat settles when within 2 % of the new true gain (section 14)


def load_series(path: str | Path, problems: list[str] | None = None) -> dict[str, np.ndarray]:
    """The drive's per-sample series from a recording (what could not be read is said in
    ``problems``, see :func:`acc_recordings.recording.read_recording`)."""
    from acc_recordings.series import LEGACY_STATE_SPEC, SERIES_SPEC
    from acc_common.topics import VEHICLE_STATE

    def read(spec: dict[str, dict[str, str]]) -> dict:
        columns: dict[str, Sequence[str]] = {topic: list(fields.values())
                                             for topic, fields in spec.items()}
        return read_recording(path, topics=set(spec), columns=columns, problems=problems)
    channels = read(SERIES_SPEC)
    if VEHICLE_STATE not in channels:  # recorded before the state topic: its old topics
        channels.update(read(LEGACY_STATE_SPEC))
    return series_from_recording(channels)


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else math.nan


def _peak(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.max(np.abs(x))) if len(x) else math.nan


def gain_steps(t: np.ndarray, gain: np.ndarray) -> list[float]:
    """Times at which the true propulsion gain changes (from /vehicle_sim/truth)."""
    finite = np.isfinite(gain)
    idx = np.nonzero(finite[1:] & finite[:-1] & (np.diff(gain) != 0.0))[0] + 1
    return [float(t[i]) for i in idx]


def settling_time(t: np.ndarray, estimate: np.ndarray, truth: np.ndarray, after: float,
                  band: float = SETTLING_BAND) -> float:
    """Time from ``after`` until ``estimate`` stays within ``band`` of ``truth``; NaN if never."""
    mask = t >= after
    if not mask.any():
        return math.nan
    inside = np.abs(estimate[mask] - truth[mask]) <= band * np.abs(truth[mask])
    if not inside[-1]:
        return math.nan
    outside = np.nonzero(~inside)[0]
    first_good = 0 if len(outside) == 0 else outside[-1] + 1
    return float(t[mask][first_good] - after)


def _last_count(series: np.ndarray | None) -> int | None:
    """The last finite value of a counter series (None when it was not recorded)."""
    if series is None:
        return None
    finite = np.asarray(series, dtype=float)
    finite = finite[np.isfinite(finite)]
    return int(finite[-1]) if len(finite) else None


def validation_metrics(series: dict[str, np.ndarray]) -> dict[str, Any]:
    """Section 14's validation metrics of a drive (control samples, i.e. all but the final)."""
    s = {k: v[:-1] for k, v in series.items()}  # the final state has no applied command
    t = s['t']
    dt = float(np.median(np.diff(t))) if len(t) > 1 else math.nan
    ttc = time_to_collision(s['gap'], s['v_ego'], s['v_lead'])
    spacing_error = s['gap'] - s['desired_gap']
    accel = s['accel_ego'][1:]  # realised over [t_k-1, t_k]; none at t_0
    jerk = np.diff(accel) / dt if len(accel) > 1 else np.array([])
    steps = gain_steps(t, s['gain_true'])
    step = steps[0] if steps else None
    residual = s['residual']
    before = residual[t < step] if step is not None else residual
    after_ = residual[t >= step] if step is not None else np.array([])
    cond = s['covariance_condition']
    metrics: dict[str, Any] = {
        **summary_metrics(series),
        'samples': int(len(series['t'])),
        'duration_s': float(series['t'][-1] - series['t'][0]) if len(series['t']) else 0.0,
        'sample_time_s': dt,
        'min_ttc_s': float(np.min(ttc)) if len(ttc) else math.nan,
        'peak_spacing_error_m': _peak(spacing_error),
        'rms_spacing_error_m': _rms(spacing_error),
        'peak_accel_mps2': _peak(accel),
        'peak_jerk_mps3': _peak(jerk),
        'rms_tracking_error_mps': _rms(s['e']),
        'propulsion_saturation_share': float(np.mean(s['inner_saturated'] > 0)),
        'braking_saturation_share': float(np.mean(s['inner_saturated'] < 0)),
        'theta_at_bound_share': float(np.mean(s['inner_projected'] > 0)),
        'max_covariance_condition': float(np.nanmax(cond)) if len(cond) else math.nan,
        'final_covariance_condition': float(cond[-1]) if len(cond) else math.nan,
        'gain_steps_s': steps,
        'rms_residual_before_step_mps2': _rms(before),
        'rms_residual_after_step_mps2': _rms(after_),
        'b_settling_time_s': (settling_time(t, s['b_hat'], s['gain_true'], step)
                              if step is not None else math.nan),
        'b_within_10pct_s': (settling_time(t, s['b_hat'], s['gain_true'], step, 0.10)
                             if step is not None else math.nan),
        'rls_changes': _last_count(s.get('rls_changes')),
        'b_true_after_step': float(s['gain_true'][-1]) if len(t) else math.nan,
    }
    if np.any(np.isfinite(series.get('sup_mode', np.array([np.nan])))):  # supervised drive
        from acc_studies.metrics import safety_metrics
        safety = safety_metrics(series)
        metrics.update({'peak_jerk_outside_emergency_mps3': safety['peak_jerk_mps3'],
                        'override_s': safety['override_s'], 'fallback_s': safety['fallback_s'],
                        'fault_s': safety['fault_s'], 'partial_s': safety['partial_s'],
                        'warning_s': safety['warning_s'], 'takeover_s': safety['takeover_s'],
                        'supervisor_transitions': safety['transitions']})
    return metrics


# -- plots and report -------------------------------------------------------------------------
def _decimate(t: np.ndarray, *ys: np.ndarray, max_points: int = 20000):
    step = max(1, len(t) // max_points)
    return (t[::step], *(y[::step] for y in ys))


PLOTS = ('speeds', 'gap', 'torque', 'b_hat', 'theta', 'rls_health')


def make_plots(runs: dict[str, dict[str, np.ndarray]], out: Path) -> list[Path]:
    """PNG plots of one or more runs (overlaid, labelled by run name)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    files = []
    styles = ['-', '--', ':', '-.']

    def save(fig, name):
        path = out / f'{name}.png'
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)

    def label(run, what):
        return what if len(runs) == 1 else f'{what} ({run})'

    fig, ax = plt.subplots(figsize=(9, 4))
    for (run, s), ls in zip(runs.items(), styles):
        t, v, vl, vc = _decimate(s['t'], s['v_ego'], s['v_lead'], s['v_c'])
        ax.plot(t, v, ls, label=label(run, 'ego'))
        ax.plot(t, vc, ls, label=label(run, 'command v_c'))
        if run == next(iter(runs)):
            ax.plot(t, vl, 'k', lw=0.8, alpha=0.6, label='lead')
    ax.set(xlabel='time [s]', ylabel='speed [m/s]', title='Speeds')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'speeds')

    fig, ax = plt.subplots(figsize=(9, 4))
    for (run, s), ls in zip(runs.items(), styles):
        t, g, gd = _decimate(s['t'], s['gap'], s['desired_gap'])
        ax.plot(t, g, ls, label=label(run, 'gap s'))
        ax.plot(t, gd, ls, alpha=0.6, label=label(run, 'desired s0 + h v'))
    ax.set(xlabel='time [s]', ylabel='gap [m]', title='Gap against desired gap')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'gap')

    fig, ax = plt.subplots(figsize=(9, 4))
    for (run, s), ls in zip(runs.items(), styles):
        t, tq, raw = _decimate(s['t'], s['torque'], s['torque_raw'])
        ax.plot(t, raw, ls, lw=0.8, alpha=0.5, label=label(run, 'requested theta.phi'))
        ax.plot(t, tq, ls, label=label(run, 'applied T'))
    ax.set(xlabel='time [s]', ylabel='torque [N m]', title='Torque command (+ drive, - brake)')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'torque')

    fig, ax = plt.subplots(figsize=(9, 4))
    for (run, s), ls in zip(runs.items(), styles):
        t, b, bt = _decimate(s['t'], s['b_hat'], s['gain_true'])
        ax.plot(t, 1e3 * b, ls, label=label(run, '1000 b_hat (RLS)'))
        if run == next(iter(runs)):
            ax.plot(t, 1e3 * bt, 'k', lw=1.0, label='1000 b true')
    ax.set(xlabel='time [s]', ylabel='1000 b [m/s^2 per N m]',
           title='Propulsion gain: RLS estimate against truth')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'b_hat')

    fig, axes = plt.subplots(5, 1, figsize=(9, 8), sharex=True)
    for (run, s), ls in zip(runs.items(), styles):
        for i, ax in enumerate(axes):
            t, th = _decimate(s['t'], s['theta'][:, i])
            ax.plot(t, th, ls, label=run if i == 0 and len(runs) > 1 else None)
            ax.set_ylabel(f'theta_{i}')
            ax.grid(True, alpha=0.3)
    axes[0].set_title('Adaptive parameters theta_hat')
    axes[-1].set_xlabel('time [s]')
    if len(runs) > 1:
        axes[0].legend(fontsize=8)
    save(fig, 'theta')

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for (run, s), ls in zip(runs.items(), styles):
        t, r, c = _decimate(s['t'], s['residual'], s['covariance_condition'])
        ax1.plot(t, r, ls, lw=0.8, label=label(run, 'one-step residual'))
        ax2.semilogy(t, c, ls, label=label(run, 'cond(P)'))
    ax1.set(ylabel='residual [m/s^2]', title='RLS one-step prediction residual')
    ax2.set(xlabel='time [s]', ylabel='condition number', title='RLS covariance conditioning')
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    save(fig, 'rls_health')
    modes = {run: srs for run, srs in runs.items()
             if np.any(np.isfinite(srs.get('sup_mode', np.array([np.nan]))))
             or np.nanmax(srs.get('gear', np.array([1.0]))) > 1}
    if modes:  # supervised or geared drives: the supervisor's view, gears and mass
        fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
        for (run, s), ls in zip(modes.items(), styles):
            t, g, sg, mode, gear, ac = _decimate(s['t'], s['gap'], s['safe_gap'],
                                                 s['sup_mode'], s['gear'], s['accel_cmd'])
            axes[0].plot(t, g, ls, label=label(run, 'gap s'))
            axes[0].plot(t, sg, ls, alpha=0.6, label=label(run, 's_safe'))
            axes[1].step(t, mode, ls, where='post', label=label(run, 'mode'))
            axes[1].plot(t, ac, ls, alpha=0.6, label=label(run, 'commanded b_g T [m/s^2]'))
            axes[2].step(t, gear, ls, where='post', label=label(run, 'gear'))
            tm, mh, mt = _decimate(s['t'], s['mass_hat'], s['mass_true'])
            axes[3].plot(tm, mh / 1e3, ls, label=label(run, 'RLS mass (bank in use)'))
            if i_first(run, modes):
                axes[3].plot(tm, mt / 1e3, 'k', lw=1.0, label='true mass')
        axes[0].set(ylabel='[m]', title='Gap and the supervisor\'s safe gap')
        axes[1].set(ylabel='mode / accel', title='Supervisor mode (0 nominal, 1 override, '
                    '2 fault, 3 fallback) and its command')
        axes[2].set(ylabel='gear', title='Gear engaged')
        axes[3].set(xlabel='time [s]', ylabel='[t]', title='Mass: RLS estimate and truth')
        for ax in axes:
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        save(fig, 'supervisor_and_gears')
    return files


def i_first(run: str, runs: dict) -> bool:
    return run == next(iter(runs))


METRIC_ROWS = (
    ('min_gap_m', 'minimum gap', 'm', '.3f'),
    ('reference_margin_m', 'gap the preventability reference keeps', 'm', '.3f'),
    ('min_ttc_s', 'minimum time to collision', 's', '.2f'),
    ('peak_spacing_error_m', 'peak spacing error', 'm', '.3f'),
    ('rms_spacing_error_m', 'RMS spacing error', 'm', '.3f'),
    ('peak_accel_mps2', 'peak acceleration', 'm/s^2', '.3f'),
    ('peak_jerk_mps3', 'peak jerk', 'm/s^3', '.2f'),
    ('max_tracking_error_mps', 'max command-speed tracking error', 'm/s', '.3f'),
    ('rms_tracking_error_mps', 'RMS command-speed tracking error', 'm/s', '.4f'),
    ('propulsion_saturation_share', 'time in propulsion saturation', '', '.2%'),
    ('braking_saturation_share', 'time in braking saturation', '', '.2%'),
    ('theta_at_bound_share', 'time theta_hat touches a bound', '', '.2%'),
    ('max_covariance_condition', 'max RLS covariance condition number', '', '.3g'),
    ('rms_residual_before_step_mps2', 'RMS RLS residual before the gain step', 'm/s^2', '.3g'),
    ('rms_residual_after_step_mps2', 'RMS RLS residual after the gain step', 'm/s^2', '.3g'),
    ('b_settling_time_s', 'b_hat settling (2 % of new gain) after the step', 's', '.2f'),
    ('b_within_10pct_s', 'b_hat within 10 % of the new gain for good, after the step', 's',
     '.2f'),
    ('rls_changes', 'changes the RLS monitor detected (change detection on)', '', 'd'),
    ('final_b_hat', 'final b_hat', '', '.6e'),
    ('peak_jerk_outside_emergency_mps3', 'peak jerk outside emergency braking', 'm/s^3', '.2f'),
    ('override_s', 'supervisor: full braking (override)', 's', '.2f'),
    ('partial_s', 'supervisor: partial braking', 's', '.2f'),
    ('warning_s', 'supervisor: forward-collision warning', 's', '.2f'),
    ('takeover_s', 'supervisor: take-over request', 's', '.2f'),
    ('fallback_s', 'supervisor: fallback (no command)', 's', '.2f'),
    ('fault_s', 'supervisor: fault (invalid input)', 's', '.2f'),
    ('supervisor_transitions', 'supervisor: mode transitions', '', 'd'),
    ('latency_p50_ms', 'latency from a state sample to its command, median (wall)', 'ms', '.2f'),
    ('latency_p99_ms', 'latency from a state sample to its command, 99th percentile', 'ms',
     '.2f'),
    ('latency_max_ms', 'latency from a state sample to its command, maximum', 'ms', '.2f'),
    ('deadline_misses', 'deadline misses (real time: stepped without its own command)', '',
     'd'),
)


def _fmt(value: Any, spec: str) -> str:
    if value is None:
        return 'n/a'
    if isinstance(value, float) and not math.isfinite(value):
        return 'never' if math.isnan(value) else 'inf'
    return format(value, spec)


def write_report(out: Path, metrics: dict[str, dict[str, Any]], plots: list[Path],
                 sources: dict[str, str]) -> Path:
    names = list(metrics)
    lines = ['# ACC drive analysis', '']
    for name in names:
        m = metrics[name]
        verdict = str(m.get('collision_line') if m.get('collision') else 'no collision')
        if m.get('preventable') is not None:
            verdict += '; preventable' if m['preventable'] else '; not preventable'
        lines.append(f'- **{name}**: `{sources[name]}`, {m["samples"]} samples, '
                     f'{m["duration_s"]:.2f} s: **{verdict}**')
    lines += ['', '| metric | ' + ' | '.join(names) + ' | unit |',
              '|---|' + '---|' * len(names) + '---|']
    for key, title, unit, spec in METRIC_ROWS:
        if all(key not in metrics[n] for n in names):  # e.g. the supervisor's, unsupervised
            continue
        values = ' | '.join(_fmt(metrics[n].get(key, math.nan), spec) for n in names)
        lines.append(f'| {title} | {values} | {unit} |')
    lines.append('')
    for path in plots:
        lines += [f'![{path.stem}]({path.name})', '']
    report = out / 'report.md'
    report.write_text('\n'.join(lines), encoding='utf-8')
    return report


THRESHOLDS = (  # option, metric, kind
    ('min_gap', 'min_gap_m', 'min'),
    ('min_ttc', 'min_ttc_s', 'min'),
    ('max_tracking_error', 'max_tracking_error_mps', 'max'),
    ('max_jerk', 'peak_jerk_mps3', 'max'),
    ('max_b_settling', 'b_settling_time_s', 'max'),
)


def check_thresholds(metrics: dict[str, Any], args: argparse.Namespace) -> list[str]:
    """Violations of the thresholds given on the command line."""
    failures = []
    for option, key, kind in THRESHOLDS:
        limit = getattr(args, option)
        if limit is None:
            continue
        value = metrics[key]
        bad = (not math.isfinite(value) and kind == 'max') or (
            value < limit if kind == 'min' else value > limit)
        if bad:
            failures.append(f'{key}={value:.4g} violates --{option.replace("_", "-")} {limit}')
    return failures


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='acc-analyze', description=__doc__.splitlines()[0])
    parser.add_argument('recording', nargs='?', help='bag directory or .mcap file')
    parser.add_argument('--compare', nargs=2, metavar=('A', 'B'),
                        help='put two recordings side by side')
    parser.add_argument('--out', type=Path, help='output directory (default RECORDING/analysis)')
    parser.add_argument('--no-plots', action='store_true', help='metrics only')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    for option, key, kind in THRESHOLDS:
        side = 'below' if kind == 'min' else 'above'
        parser.add_argument(f'--{option.replace("_", "-")}', type=float, default=None,
                            help=f'fail (exit 3) if {key} is {side}')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sources = list(args.compare) if args.compare else ([args.recording] if args.recording
                                                       else [])
    if not sources or (args.compare and args.recording):
        print('acc-analyze: give one RECORDING or --compare A B', file=sys.stderr)
        return EXIT_USAGE
    from acc_recordings.platoon_recording import analyze, is_platoon_recording
    if not args.compare and is_platoon_recording(sources[0]):  # each car, and the string
        folder = Path(sources[0]) if Path(sources[0]).is_dir() else Path(sources[0]).parent
        return analyze(sources[0], args.out or folder / 'analysis')
    start = time.perf_counter()
    runs: dict[str, dict[str, np.ndarray]] = {}
    metrics: dict[str, dict[str, Any]] = {}
    from acc_common.progress import bar
    steps = bar(2 * len(sources) + (0 if args.no_plots else 1), 'acc-analyze', 'step',
                args.quiet)  # reading is most of it: a recording of a minute took 25 s
    try:
        code = _analyze(sources, runs, metrics, steps)
        if code is not None:
            return code
        out = args.out or (Path(sources[0]) if Path(sources[0]).is_dir() else Path(
            sources[0]).parent) / ('comparison' if args.compare else 'analysis')
        out.mkdir(parents=True, exist_ok=True)
        plots: list[Path] = []
        if not args.no_plots:
            steps.set_description('acc-analyze: plotting')
            plots = make_plots(runs, out)
            steps.update()
    finally:
        steps.close()
    return _conclude(args, out, plots, sources, runs, metrics, start)


def _analyze(sources: list, runs: dict, metrics: dict, steps: Any) -> int | None:
    """Read and judge each recording (a step each on the bar); an exit code on failure."""
    for i, source in enumerate(sources):
        name = Path(source).name or f'run{i}'
        if name in runs:
            name = f'{name}#{i}'
        problems: list[str] = []
        steps.set_description(f'acc-analyze: reading {name}')
        try:
            runs[name] = load_series(source, problems)
        except (RecordingReadError, OSError) as err:
            steps.close()  # before the line, so it is not drawn over
            print(f'acc-analyze: {err}', file=sys.stderr)
            return EXIT_USAGE
        steps.update()
        steps.set_description(f'acc-analyze: judging {name}')
        for problem in problems:
            print(f'acc-analyze: WARNING: {problem}', file=sys.stderr)
        if len(runs[name]['t']) < 2:
            steps.close()
            print(f'acc-analyze: {source}: no drive in it (fewer than 2 samples)',
                  file=sys.stderr)
            return EXIT_USAGE
        metrics[name] = validation_metrics(runs[name])
        metrics[name]['recording_problems'] = problems
        metrics[name].update(drive_verdict(runs[name], source))
        metrics[name].update(timing(source))
        steps.update()
    return None


def _conclude(args: argparse.Namespace, out: Path, plots: list[Path], sources: list,
              runs: dict, metrics: dict, start: float) -> int:
    """Write metrics.json and the report, print the figures, return the exit code."""
    payload = metrics[next(iter(metrics))] if len(metrics) == 1 else metrics
    (out / 'metrics.json').write_text(json.dumps(payload, indent=2) + '\n')
    report = write_report(out, metrics, plots, dict(zip(runs, sources)))
    took = time.perf_counter() - start
    for name, m in metrics.items():
        print(f'{name}: min gap {m["min_gap_m"]:.3f} m, min TTC {_fmt(m["min_ttc_s"], ".2f")} s, '
              f'max tracking error {m["max_tracking_error_mps"]:.3f} m/s, final b_hat '
              f'{m["final_b_hat"]:.6e}, b_hat settles in {_fmt(m["b_settling_time_s"], ".2f")} s')
        if m['collision'] is not None:
            print(f'{name}: {m["collision_line"]}')
    print(f'report: {report} ({len(plots)} plots, {took:.2f} s)')
    failures = [f for m in metrics.values() for f in check_thresholds(m, args)]
    for failure in failures:
        print(f'THRESHOLD VIOLATED: {failure}')
    if any(m['collision'] is not None for m in metrics.values()):
        return EXIT_FAILED
    return EXIT_THRESHOLD if failures else EXIT_OK


def timing(source: str | Path) -> dict[str, Any]:
    """The drive's timing as its simulator reported it at the end (recorded on /diagnostics):
    latency p50/p99/max, and deadline misses where it ran in real time (a lockstep drive waits
    for every command, so it misses none)."""
    from acc_recordings.recording import simulator_timing
    try:
        found = simulator_timing(source)
    except Exception:  # noqa: BLE001 - a recording without readable diagnostics: no figures
        return {}
    out: dict[str, Any] = {k: found[k] for k in ('latency_p50_ms', 'latency_p99_ms',
                                                  'latency_max_ms') if k in found}
    if 'late_commands' in found:
        out['deadline_misses'] = int(found['late_commands'])
    return out


def drive_verdict(series: dict[str, np.ndarray], source: str | Path) -> dict[str, Any]:
    """Collision and preventability of a recorded drive (``ok`` false after a collision).

    Preventability needs the scenario, which acc-run stores in the recording; without it (a
    recording of another tool) ``preventable`` is None.
    """
    import yaml

    from acc_studies.closed_loop import collision_of
    from acc_recordings.recording import recorded_scenario
    from acc_common.config import ConfigError
    from vehicle_sim.preventability import collision_line, judge
    from vehicle_sim.scenario import scenario_from_dict
    collision = collision_of(series) if len(series['t']) else None
    figures: dict[str, Any] = {'preventable': None, 'reference_margin_m': None}
    stored = recorded_scenario(source)
    if stored is not None:
        try:
            scenario = scenario_from_dict(yaml.safe_load(stored['yaml']), stored['name'])
            duration = float(stored.get('duration_s') or scenario.duration_s)
            scenario = type(scenario)(**{**scenario.__dict__, 'duration_s': duration})
            figures = judge(scenario)
        except (ConfigError, ValueError, yaml.YAMLError) as err:
            figures['preventability_note'] = f'the stored scenario does not load: {err}'
    else:
        figures['preventability_note'] = 'no scenario stored in the recording'
    out = {'collision': collision, **figures, 'ok': collision is None}
    if collision is not None:
        out['collision_line'] = collision_line(collision, figures)
    return out


if __name__ == '__main__':
    sys.exit(main())
