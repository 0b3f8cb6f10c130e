"""The report of a sweep: figures a person reads (``report.md``) and plots they look at.

* ``pass_fail.png``: every drive over the two parameters of the spec's ``plot``: passes,
  failures (preventable, without the margin) and unavoidable collisions;
* ``histograms.png``: the smallest gap and the smallest time to collision of the drives;
* ``worst.png``: the worst preventable drives again, as series (gap, speeds, supervisor mode).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _columns(table) -> dict[str, np.ndarray]:
    data = table.to_pydict() if hasattr(table, 'to_pydict') else table
    return {k: np.asarray(v) for k, v in data.items()}


def summarise(spec, table) -> dict:
    c = _columns(table)
    verdict = c['verdict']
    preventable = c['preventable'] == 1.0
    collided = c['collision'].astype(bool)
    order = np.argsort(np.where(preventable, c['min_gap_m'], np.inf), kind='stable')
    worst = int(order[0]) if len(order) else None
    out = {'drives': int(len(verdict)), 'preventable': int(np.count_nonzero(preventable)),
           'not_preventable': int(np.count_nonzero(~preventable)),
           'collisions': int(np.count_nonzero(collided)),
           'preventable_collisions': int(np.count_nonzero(collided & preventable)),
           'fail': int(np.count_nonzero(verdict == 'fail')),
           'stuck': int(np.count_nonzero(c['stuck'])) if 'stuck' in c else 0,
           'unavoidable': int(np.count_nonzero(verdict == 'unavoidable')),
           'undecided': int(np.count_nonzero(verdict == 'undecided')),
           'extended': int(np.count_nonzero(c['end_t_s'] > spec.horizon_s + 1.5 * float(
               spec.base.get('dt_s', 0.01))))
           if 'end_t_s' in c else 0,
           'longest_end_s': float(np.nanmax(c['end_t_s'])) if 'end_t_s' in c and len(
               verdict) else math.nan,
           'worst_drive': int(c['drive'][worst]) if worst is not None else None,
           'worst_min_gap_m': float(c['min_gap_m'][worst]) if worst is not None else math.nan,
           'worst_parameters': ({d.name: float(c[d.name][worst]) for d in spec.dimensions}
                                if worst is not None else {}),
           'min_gap_quantiles_m': {f'p{q}': float(np.nanpercentile(
               c['min_gap_m'][preventable], q)) for q in (0, 1, 5, 50)}
           if np.any(preventable) else {},
           'min_ttc_s': float(np.nanmin(c['min_ttc_s'])) if len(verdict) else math.nan,
           **_tightest(c, preventable),
           'peak_jerk_mps3': float(np.nanmax(c['peak_jerk_mps3'])) if len(verdict) else 0.0,
           'override_share': float(np.mean(c['override_s'] > 0)) if len(verdict) else 0.0,
           **_stages(c)}
    return out


def _stages(c: dict) -> dict:
    """The staged response's figures: how often each stage acted, how often it was not
    needed (the comfort reference kept 2 m), how long the warning came before full braking."""
    if 'needless_emergency' not in c or not len(c['needless_emergency']):
        return {}
    full = c['override_s'] > 0
    lead = c['first_full_s'] - c['first_warning_s']
    warned = full & np.isfinite(lead)
    comfort = c.get('comfort_violation_s', np.zeros(len(full)))
    return {'partial_share': float(np.mean(c['partial_s'] > 0)),
            'comfort_violation_drives': int(np.count_nonzero(comfort > 0)),
            'comfort_violation_max_s': float(np.max(comfort)) if len(comfort) else 0.0,
            'warning_share': float(np.mean(c['warning_s'] > 0)),
            'needless_emergency_share': float(np.mean(c['needless_emergency'])),
            'needless_partial_share': float(np.mean(c['needless_partial'])),
            'warning_lead_p50_s': float(np.median(lead[warned])) if np.any(warned) else math.nan,
            'warning_lead_min_s': float(np.min(lead[warned])) if np.any(warned) else math.nan,
            'full_unwarned': int(np.count_nonzero(full & ~np.isfinite(c['first_warning_s'])))}


def _tightest(c: dict, preventable: np.ndarray, share: float = 0.01) -> dict:
    """The preventable drives physics barely allowed (the smallest reference margins, the
    tightest ``share`` of them): how close the stack came there."""
    margin = np.where(preventable, c['reference_margin_m'], np.inf)
    count = max(1, int(round(share * np.count_nonzero(preventable))))
    if not np.any(preventable):
        return {'tight_drives': 0}
    rows = np.argsort(margin, kind='stable')[:count]
    return {'tight_drives': int(count),
            'tight_reference_margin_max_m': float(np.max(c['reference_margin_m'][rows])),
            'tight_min_gap_m': float(np.min(c['min_gap_m'][rows]))}


def write_report(spec, table, out: Path, counts: dict, failures: list, plots: bool = True
                 ) -> dict:
    summary = summarise(spec, table)
    figures = []
    if plots and summary['drives']:
        figures = [_pass_fail(spec, table, out), _histograms(table, out),
                   _worst(spec, table, out)]
    lines = [f'# Sweep `{spec.name}`', '',
             f'Family `{spec.family}` on `{spec.base_name}`, '
             f'{summary["drives"]} drives ({spec.method} sampling, seed {spec.seed}), stack '
             f'{" ".join("--params " + p for p in spec.params) or "(defaults)"}'
             f'{" --supervisor" if spec.supervisor else ""}; a drive fails when the reference '
             f'driver avoids a collision and the stack does not keep {spec.min_gap_m} m.', '',
             '| figure | value |', '|---|---|',
             f'| drives | {summary["drives"]} |',
             f'| preventable (the reference stops in time) | {summary["preventable"]} |',
             f'| collisions among the preventable (target 0) | '
             f'{summary["preventable_collisions"]} |',
             f'| failures (preventable and below {spec.min_gap_m} m, or stuck) | '
             f'{summary["fail"]} |',
             f'| unavoidable collisions (the reference collides too) | '
             f'{summary["unavoidable"]} |',
             f'| stuck (at rest > 3 s while the lead drove away and the ACC asked to go; '
             f'failures) | {summary["stuck"]} |',
             f'| drives past the {spec.horizon_s:g} s horizon (mid-approach there; each ends '
             f'once it is not, at most at {spec.longest_s:g} s), the latest end | '
             f'{summary["extended"]}, {summary["longest_end_s"]:.2f} s |',
             f'| undecided (still mid-approach at {spec.longest_s:g} s; never a pass) | '
             f'{summary["undecided"]} |',
             f'| worst preventable drive | {summary["worst_drive"]}: min gap '
             f'{summary["worst_min_gap_m"]:.2f} m |',
             '| its parameters | ' + ', '.join(f'{k} = {v:.4g}' for k, v in
                                               summary['worst_parameters'].items()) + ' |',
             '| min gap of the preventable, p0/p1/p5/p50 [m] | '
             + ' / '.join(f'{v:.2f}' for v in summary['min_gap_quantiles_m'].values()) + ' |',
             f'| the tightest preventable drives (reference margin <= '
             f'{summary.get("tight_reference_margin_max_m", math.nan):.2f} m, '
             f'{summary["tight_drives"]} drives): the stack\'s smallest gap | '
             f'{summary.get("tight_min_gap_m", math.nan):.2f} m |',
             f'| smallest TTC [s] | {summary["min_ttc_s"]:.2f} |',
             f'| drives with emergency (full) braking | {100 * summary["override_share"]:.1f} % |',
             *([f'| ... of them needless (comfort braking within ISO 15622 from the hazard '
                f'keeps 2 m) | {100 * summary["needless_emergency_share"]:.1f} % of all drives |',
                f'| drives with partial braking (needless) | '
                f'{100 * summary["partial_share"]:.1f} % '
                f'({100 * summary["needless_partial_share"]:.1f} %) |',
                f'| drives with a forward-collision warning | '
                f'{100 * summary["warning_share"]:.1f} % |',
                f'| warning before full braking, median / least [s] | '
                f'{summary["warning_lead_p50_s"]:.2f} / {summary["warning_lead_min_s"]:.2f} '
                f'({summary["full_unwarned"]} full brakings unwarned) |',
                f'| drives with a comfort violation outside the interventions (ISO 15622 '
                f'deceleration, acceleration or 1-s jerk; target 0), longest | '
                f'{summary["comfort_violation_drives"]}, {summary["comfort_violation_max_s"]:.2f} '
                f's |']
               if 'needless_emergency_share' in summary else []),
             f'| wall time | {counts.get("wall_s", math.nan):.1f} s for {counts.get("run", 0)} '
             f'drives run ({counts.get("resumed", 0)} resumed) |', '']
    ranges = ', '.join(f'`{d.name}` ' + (f'[{d.lo:g}, {d.hi:g}]' if d.kind in ('range',
                                                                             'integers')
                                         else f'{list(d.values)}' if d.kind == 'values'
                                         else f'N({d.mean:g}, {d.std:g})')
                       for d in spec.dimensions)
    lines += [f'Swept: {ranges}.' + (f' Fixed: {spec.fixed}.' if spec.fixed else ''), '']
    for path in figures:
        lines += [f'![{path.stem}]({path.name})', '']
    if failures:
        lines += ['## Failures (worst first)', '']
        from acc_studies.sweep_spec import replay_command
        lines += [f'- `{p}`: `{replay_command(spec, p)}`' for p in failures[:20]]
        if len(failures) > 20:
            lines.append(f'- ... {len(failures) - 20} more in `failures/`')
        lines.append('')
    lines += _unavoidable(spec, table)
    (out / 'report.md').write_text('\n'.join(lines), encoding='utf-8')
    return {'summary': summary, 'figures': figures}


def _unavoidable(spec, table, count: int = 20) -> list[str]:
    """The drives the reference cannot save (not preventable), listed with what the stack did
    there (its collisions first, the fastest first) and their parameters: physics, not a
    failure of the stack, and a person should see which."""
    c = _columns(table)
    rows = np.flatnonzero(c['preventable'] == 0.0)
    if not len(rows):
        return []
    speed = np.nan_to_num(c['collision_speed_mps'][rows], nan=-1.0)
    rows = rows[np.lexsort((c['min_gap_m'][rows], -speed))]
    names = [d.name for d in spec.dimensions]
    lines = ['## Drives the reference cannot save (not preventable)', '',
             f'{len(rows)} drives; the reference collides in each. What the stack did there '
             '(its collisions first, the fastest first; `unavoidable` in `results.parquet`):',
             '', '| drive | the stack | reference margin [m] | ' + ' | '.join(names) + ' |',
             '|---|---|---|' + '---|' * len(names)]
    for i in rows[:count]:
        outcome = (f'collision at {c["collision_speed_mps"][i]:.2f} m/s'
                   if c['collision'][i] else f'stopped, min gap {c["min_gap_m"][i]:.2f} m')
        lines.append(f'| {int(c["drive"][i])} | {outcome} | {c["reference_margin_m"][i]:.2f} | '
                     + ' | '.join(f'{c[n][i]:.4g}' for n in names) + ' |')
    if len(rows) > count:
        lines.append(f'\n... and {len(rows) - count} more (`preventable == 0` in '
                     '`results.parquet`).')
    return lines + ['']


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(plt, fig, path: Path) -> Path:
    """Write a figure of the report and free it."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _pass_fail(spec, table, out: Path) -> Path:
    plt = _pyplot()
    c = _columns(table)
    x, y = (c[name] for name in spec.plot)
    fig, ax = plt.subplots(figsize=(7, 5))
    passed = c['verdict'] == 'pass'
    if np.any(passed):
        dots = ax.scatter(x[passed], y[passed], c=c['min_gap_m'][passed], s=10,
                          cmap='viridis', label='pass (colour: smallest gap)')
        fig.colorbar(dots, ax=ax, label='smallest true gap [m]')
    for verdict, style in (('unavoidable', dict(c='0.4', s=22, marker='x',
                                                label='unavoidable collision')),
                           ('fail', dict(c='tab:red', s=40, marker='o', edgecolors='k',
                                         label='FAIL (preventable)'))):
        mask = c['verdict'] == verdict
        if np.any(mask):
            ax.scatter(x[mask], y[mask], **style)
    ax.set_xlabel(spec.plot[0])
    ax.set_ylabel(spec.plot[1])
    ax.set_title(f'{spec.name}: {len(x)} drives')
    ax.legend(loc='best', fontsize=8)
    ax.grid(alpha=0.3)
    return _save(plt, fig, out / 'pass_fail.png')


def _histograms(table, out: Path) -> Path:
    plt = _pyplot()
    c = _columns(table)
    preventable = c['preventable'] == 1.0
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.hist([c['min_gap_m'][preventable], c['min_gap_m'][~preventable]], bins=40,
           stacked=True, label=['preventable', 'not preventable'],
           color=['tab:blue', '0.6'])
    a.set_xlabel('smallest true gap [m]')
    a.set_ylabel('drives')
    a.legend(fontsize=8)
    ttc = np.clip(c['min_ttc_s'], 0.0, 20.0)
    b.hist(ttc[np.isfinite(ttc)], bins=40, color='tab:orange')
    b.set_xlabel('smallest time to collision [s] (clipped at 20)')
    for ax in (a, b):
        ax.grid(alpha=0.3)
    return _save(plt, fig, out / 'histograms.png')


def _worst(spec, table, out: Path, count: int = 3) -> Path:
    """The worst preventable drives again, single, whole series (the same core loop)."""
    from acc_studies.closed_loop import simulate
    from acc_studies.sweep_spec import row_values, stack_configs
    from safety_supervisor.supervisor import Mode
    from vehicle_sim.families import member_dict
    from vehicle_sim.scenario import scenario_from_dict
    plt = _pyplot()
    c = _columns(table)
    score = np.where(c['preventable'] == 1.0, c['min_gap_m'], np.inf)
    rows = [int(i) for i in np.argsort(score, kind='stable')[:count] if np.isfinite(score[i])]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    configs = stack_configs(spec)
    for i in rows:
        duration = spec.member_duration_s(float(c['end_t_s'][i]) if 'end_t_s' in c else None)
        scenario = scenario_from_dict(member_dict(spec.family, spec.base,
                                                  row_values(spec, c, i), 0, duration))
        s = simulate(scenario, configs)
        label = f'drive {int(c["drive"][i])}: min gap {c["min_gap_m"][i]:.2f} m'
        axes[0].plot(s['t'], s['gap_true'], label=label)
        line, = axes[1].plot(s['t'], s['v_ego'], label=f'ego ({int(c["drive"][i])})')
        axes[1].plot(s['t'], s['v_lead'], '--', color=line.get_color(), alpha=0.6)
        axes[2].plot(s['t'], s['sup_mode'], color=line.get_color())
    axes[0].set_ylabel('true gap [m]')
    axes[0].legend(fontsize=8)
    axes[1].set_ylabel('speed [m/s] (lead dashed)')
    axes[2].set_yticks([int(m) for m in Mode], [m.name for m in Mode])
    axes[2].set_ylabel('supervisor')
    axes[2].set_xlabel('t [s]')
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f'{spec.name}: the {len(rows)} worst preventable drives')
    return _save(plt, fig, out / 'worst.png')
