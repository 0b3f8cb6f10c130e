"""What acc-run concludes from a drive: the nodes' reports, the recording, the verdict, the
summary it prints and keeps in ``metrics.json``.

Plain functions over one drive's state (:class:`acc_bringup.run_common.RunParts`); they use
run_wiring's.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path
from typing import Any, Sequence


from acc_common.graph_topics import PER_SAMPLE
from acc_common.machine import summary_line as machine_summary_line
from acc_common.runtime import TRANSPORTS
from vehicle_sim import ending

from acc_bringup import run_wiring
from acc_bringup.run_common import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, SILENCING,
                                     RunParts)


def alarm_errors(faults: dict[str, dict[str, int]]) -> list[str]:
    """The verdict's line for the alarms among the nodes' counted input faults (untrusted,
    conflicting, future or malformed input): an attack or a broken graph, never ok."""
    from acc_common.node_tools import ALARMS
    alarms = {node: {k: v for k, v in kinds.items() if k in ALARMS and v}
              for node, kinds in faults.items()}
    alarms = {node: kinds for node, kinds in alarms.items() if kinds}
    if not alarms:
        return []
    return [f'ATTACK or broken graph: untrusted, conflicting, future or malformed input '
            f'dropped: {alarms}']


def parameter_change_errors(changes: dict[str, dict[str, list]]) -> list[str]:
    """Parameter changes from outside: refused ones are an attack (or a mistake) on the drive,
    taken ones (``--tunable``) make it another drive than its files say; either way it is not
    a plain ok, and the line names what was tried."""
    def listed(kind: str) -> str:
        items = [(node, c) for node, one in changes.items() for c in one.get(kind, [])]
        text = '; '.join(f'{node} {c["name"]}={c["value"]} at t = {c["t_s"]:.2f} s'
                         for node, c in items[:6])
        return text + (f' (and {len(items) - 6} more)' if len(items) > 6 else '')
    errors = []
    if any(c.get('refused') for c in changes.values()):
        errors.append('ATTACK: parameter changes from outside refused (the parameters are '
                      f'locked while the drive runs): {listed("refused")}')
    if any(c.get('tuned') for c in changes.values()):
        errors.append(f'TUNED while driving (--tunable): {listed("tuned")}')
    return errors


def _judge_real_time(run: RunParts, stats: dict, metrics: dict) -> None:
    """In real time a sample without its own command gets the last one again (zero-order
    hold): a few are the price of real time, a stall is a failure."""
    applied = max(1, stats.get('commands_applied', 0))
    late, stall = stats.get('late_commands', 0), stats.get('longest_stall_s', 0.0)
    wall = stats.get('longest_stall_wall_s', stall)
    metrics['real_time'] = {'late_commands': late, 'late_share': late / applied,
                            'deadline_misses': late,
                            'longest_stall_s': stall, 'longest_stall_wall_s': wall}
    p99 = stats.get('latency_p99_ms')
    if p99 is not None and p99 * 1e-3 > run.args.max_latency:
        run.errors.append(f'real time: the latency from a state sample to its command '
                           f'reached {p99:.1f} ms at the 99th percentile (--max-latency '
                           f'{run.args.max_latency * 1e3:g} ms)')
    if wall > run.args.max_stall:
        run.errors.append(f'real time: the vehicle went {wall:.2f} s ({stall:.2f} s of sim '
                           f'time) without a fresh command (--max-stall {run.args.max_stall} '
                           's of wall time)')
    if late / applied > run.args.max_late_share:
        run.errors.append(f'real time: {late} of {applied} samples got no command of their '
                           f'own ({late / applied:.1%} > --max-late-share '
                           f'{run.args.max_late_share:.0%})')


def note_sim_end(run: RunParts, collision: dict | None, stats: dict) -> None:
    """The simulator's word on how the drive ended: a collision ends it early, so fewer
    samples are expected than the scenario has."""
    if collision is not None:
        run.sim_collision = dict(collision)
        published = stats.get('samples_published')
        if published:
            run.n_messages = int(published)


def _judge_parameter_changes(run: RunParts, metrics: dict) -> None:
    metrics['parameter_changes'] = run.parameter_changes
    run.errors += parameter_change_errors(run.parameter_changes)


def note_faults(run: RunParts, node: str, faults: dict[str, int]) -> None:
    bad = {k: v for k, v in faults.items() if v}
    if bad:
        run.faults[node] = bad


def _reports(run: RunParts, folder: Path, exclude: str = ''):
    """``(node name, report)`` of every node that wrote its report at shutdown."""
    for spec in run.specs:
        path = folder / f'{spec.name}.json'
        if spec.name != exclude and path.is_file():
            yield spec.name, json.loads(path.read_text())


def published_counts(run: RunParts, folder: Path, exclude: str) -> Counter:
    counts: Counter = Counter()
    for _, report in _reports(run, folder, exclude):
        counts.update(report['published'])
    return counts


def read_reports(run: RunParts, folder: Path) -> None:
    """Publication counts each node wrote at shutdown (and the recorder's counts)."""
    reports = dict(_reports(run, folder))
    for spec in run.specs:
        if spec.name not in reports and spec.name not in run_wiring.silenced_nodes(run):
            text = f'{spec.name} wrote no report ({folder / spec.name}.json)'
            (run.warnings if spec.name in run_wiring.hung_nodes(run) else run.errors).append(text)
    sim = reports.get('vehicle_sim')
    code = run.node_exit.get('vehicle_sim')
    run.sim_ended = ending.ENDED_BY_CODE.get(code) if code is not None else None
    if sim is not None:
        run.sim_ended = sim.get('ended') or run.sim_ended
        if sim.get('wall_time_s'):  # first to last sample, measured by the simulator
            run.wall_time_s = float(sim['wall_time_s'])
        note_sim_end(run, sim.get('collision'), sim.get('stats', {}))
        run.sim_stats = dict(sim.get('stats', {}))
    for name, report in reports.items():
        note_faults(run, name, report.get('faults', {}))
        if report.get('latency'):
            run.node_latency[name] = report['latency']
        if report.get('parameters'):
            run.parameter_changes[name] = report['parameters']
        count_published(run, name, report['published'])
        if name == 'recorder':
            run.recorded = report['recorded']
            run.recorder_error = report.get('error')


def count_published(run: RunParts, node: str, counts: dict[str, int]) -> None:
    run.published_by[node] = dict(counts)


def published_total(run: RunParts) -> Counter:
    """Messages published per topic, summed over the nodes that reported."""
    total: Counter = Counter()
    for counts in run.published_by.values():
        total.update(counts)
    return total


def _series(run: RunParts) -> tuple[dict, dict[str, int]]:
    import numpy as np

    from acc_recordings.series import SERIES_SPEC
    """The drive's series and message counts per topic: from the recording if any."""
    from acc_recordings.analyze import load_series
    from acc_recordings.recording import RecordingReadError
    if not run.record:
        return run.monitor.series(), {t: run.monitor.counts[t] for t in run.monitor.topics}
    try:  # the same reading as acc-analyze: the two agree by construction
        series = load_series(run.out)
    except RecordingReadError as err:
        # no file at all after an error that stopped the drive before it began (a refused
        # configuration): that error says why, a second one would only repeat it
        if not (run.errors and not any(run.out.glob('*.mcap'))):
            run.errors.append(f'recording unreadable: {err}')
        return run.monitor.series(), {}
    counts = {t: int(np.count_nonzero(np.isfinite(series[next(iter(fields))])))
              for t, fields in SERIES_SPEC.items()}
    return series, counts


def conclude(run: RunParts) -> int:
    from acc_studies.closed_loop import collision_of
    from acc_studies.metrics import (rls_change_times, safety_metrics, summary_metrics,
                                     write_trajectory)
    from vehicle_sim.preventability import collision_line, judge
    series, counts = _series(run)
    expected = run_wiring.expected_topics(run, run_wiring.hung_nodes(run))
    counts = {t: c for t, c in counts.items() if t in expected}
    short = {t: run.n_messages - c for t, c in counts.items() if c < run.n_messages}
    if short and not run.errors and not run.interrupted:
        run.errors.append(f'messages missing: {short}')
    sim_time = (run.n_messages - 1) * run.scenario.dt_s  # shorter after a collision
    recording = _recording_summary(run)
    metrics: dict[str, Any] = {
        'scenario': run.scenario.name,
        'mode': 'in-process' if run.args.in_process else 'multi-process',
        'time_mode': run.args.mode,
        'executor': run.args.executor,
        # between processes: UDP on 127.0.0.1 or shared memory (acc_common.runtime)
        'dds_transport': os.environ.get('ACC_DDS_TRANSPORT', TRANSPORTS[0]),
        'samples': len(series['t']),
        'sim_time_s': sim_time,
        'wall_time_s': run.wall_time_s,
        'real_time_factor': sim_time / run.wall_time_s if run.wall_time_s else None,
        # the machine's cores during the drive: the drive's processes, others, the host's steal
        'machine': run.machine,
        'messages_per_topic': counts,
        'recording': recording,
        'node_exit_codes': run.node_exit,
        'input_faults': run.faults,
        'supervised': run.args.supervisor,
        'injected_faults': run.injected,
        'errors': run.errors,
        'warnings': run.warnings,
        'ok': not run.errors,
    }
    if run.live_served is not None:  # --live: what Foxglove was served
        metrics['live'] = {'port': run.args.live, 'served': run.live_served}
    if len(series['t']) >= 2:
        metrics.update(summary_metrics(series))
        metrics['safety'] = safety_metrics(series)
        metrics['rls_changes_at_s'] = rls_change_times(series)
    latency = {k: v for k, v in (run.sim_stats or {}).items() if k.startswith('latency_')}
    if latency:  # from a state's publication to the command that answers it (wall time)
        metrics['latency'] = latency
    if run.node_latency:  # each node: from an input's arrival to its output (wall time)
        metrics['latency_per_node'] = run.node_latency
    if run.args.mode == 'realtime' and run.sim_stats:
        _judge_real_time(run, run.sim_stats, metrics)
    monitor = getattr(run, 'monitor', None)
    if monitor is not None:  # acc-run's own subscriptions (the series without a recording)
        note_faults(run, 'run_monitor', {'foreign_writer': sum(monitor.untrusted.values()),
                                          'malformed': sum(monitor.malformed.values())})
    run.errors += alarm_errors(run.faults)  # the drive is not the one asked for
    _judge_parameter_changes(run, metrics)
    metrics['authenticated'] = not run.args.unauthenticated
    lease = getattr(run, 'lease', None)
    if lease is not None:
        metrics['ros_domain_id'] = lease.domain
    if run.args.unauthenticated:
        run.warnings.append('UNAUTHENTICATED (--unauthenticated): no message was signed or '
                             'verified; writers were judged by their node names alone')
    collision = (collision_of(series) if len(series['t']) else None) or run.sim_collision
    figures = judge(run.scenario)
    metrics['collision'] = collision
    metrics.update(figures)
    if collision is not None:
        run.errors.append(collision_line(collision, figures))
    stuck = metrics.get('safety', {}).get('stuck_s', 0.0)
    if collision is None and metrics.get('safety', {}).get('stuck'):
        run.errors.append(f'STUCK: at rest for {stuck:.2f} s while the lead drove away and '
                           'the ACC asked to go, with no safety reason')
    metrics['errors'] = run.errors
    metrics['ok'] = not run.errors
    run.metrics, run.series_data = metrics, series
    out = run.out
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
        if len(series['t']) >= 2:
            write_trajectory(series, out / 'trajectory.csv')
    except OSError as err:  # a full disk or a vanished directory: say so, never a traceback
        run.errors.append(f'could not write the summary to {out}: {err.strerror or err}')
        metrics['ok'] = False
    _print_summary(run, metrics)
    if run.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if not run.errors else EXIT_FAILED


def _recording_summary(run: RunParts) -> dict[str, Any] | None:
    """Published against recorded, per recorded topic; lost messages are errors.

    A node killed at the end of the drive (hung by the scenario) wrote no counts, so its
    topics are checked another way: a per-sample topic must hold every sample from the
    start up to the hang with no gap (see :meth:`_gaps_before_hang`), and /diagnostics is
    compared node by node (each node's statuses carry its name) for the nodes that did
    report.
    """
    from acc_common.graph_topics import derived_source
    from acc_common.topics import DIAGNOSTICS
    if not run.record:
        return None
    if run.recorder_error:
        run.errors.append(f'recorder: {run.recorder_error}')
    recorded = run.recorded or {}
    path = run.out / f'{run.out.name}_0.mcap'
    # counts at the source unknown for these (every node publishes /diagnostics)
    silenced = run_wiring.silenced_nodes(run)
    unknown = run_wiring.outputs_of(run, silenced) | ({DIAGNOSTICS} if silenced else set())
    # /parameter_events is published by rclpy itself: recorded, but not counted at the source.
    topics_: dict[str, dict[str, Any]] = {
        t: {'published': published_total(run).get(t), 'recorded': recorded.get(t, 0)}
               for t in sorted(set(recorded) | {t for t in published_total(run)
                                                if t != '/recorder/progress'})}
    # the derived standard topics are rebuilt by the recorder, one per state message it
    # recorded (the simulator publishes them only while someone else subscribes)
    for topic, entry in topics_.items():
        source = derived_source(topic)
        if source is not None:
            entry.update(published=None, rebuilt_from=source,
                         expected=recorded.get(source, 0))
    lost: dict[str, int] = {}
    extra: dict[str, int] = {}
    per_sample = sorted(unknown & set(topics_) - {DIAGNOSTICS})
    gaps = _gaps_before_hang(run, path, per_sample) if path.is_file() and per_sample else {}
    for topic, entry in topics_.items():
        if topic in unknown and topic == DIAGNOSTICS and path.is_file():
            entry.update(_diagnostics_by_node(run, path))
        elif topic in unknown:
            entry['published'] = None
            if topic in gaps:
                entry['gaps_before_hang'] = gaps[topic]
                if gaps[topic]:
                    lost[topic] = gaps[topic]
        sent, kept = entry['published'], entry['recorded']
        if sent is None and 'rebuilt_from' in entry and topic not in unknown:
            sent = entry['expected']
        if sent is not None and kept is not None and sent > kept:
            lost[topic] = sent - kept
        elif sent is not None and kept is not None and sent < kept:
            extra[topic] = kept - sent
    if lost and not run.interrupted:
        run.errors.append(f'recording lost messages: {lost}')
    if extra:  # more than the graph's writers sent: somebody wrote under a trusted name
        run.errors.append(f'ATTACK: more messages recorded than the graph published, '
                           f'written under its nodes\' names (forged): {extra}')
    return {'path': str(path), 'topics': topics_,
            'published': sum(c['published'] or 0 for c in topics_.values()),
            'recorded': sum(c['recorded'] for c in topics_.values()
                            if c['published'] is not None),
            'lost': sum(lost.values())}


def _diagnostics_by_node(run: RunParts, path: Path) -> dict[str, Any]:
    """/diagnostics of the nodes that reported, published against recorded, node by node
    (the recorded statuses of killed nodes are listed, but cannot be checked)."""
    from acc_recordings.recording import diagnostics_by_node
    from acc_common.topics import DIAGNOSTICS
    found = diagnostics_by_node(path)
    reporting = {n: c[DIAGNOSTICS] for n, c in run.published_by.items() if DIAGNOSTICS in c}
    return {'published': sum(reporting.values()),
            'recorded': sum(found.get(n, 0) for n in reporting),
            'recorded_from_killed': {n: found.get(n, 0) for n in run_wiring.silenced_nodes(run)}}


def _gaps_before_hang(run: RunParts, path: Path, topics_: Sequence[str]) -> dict[str, int]:
    """Samples missing from each of ``topics_`` (of a node killed after its hang): every
    sample before the hang must be there, and none after the first that is not.  The
    recording keeps each message's own stamp as its publish time, so these are compared
    with the samples the simulator published (its /vehicle_sim/state: /clock comes only
    every few samples; the recording is read once for all of them)."""
    import numpy as np

    from acc_recordings.recording import read_recording
    from acc_common.topics import VEHICLE_STATE
    none = np.zeros(0, np.int64)
    channels = read_recording(path, {*topics_, VEHICLE_STATE}, columns=dict.fromkeys(
        (*topics_, VEHICLE_STATE), ()))
    samples = channels[VEHICLE_STATE].publish_ns if VEHICLE_STATE in channels else none
    hang_s = min(f['injected_at_sim_s'] for f in run.injected
                 if f['action'] in SILENCING)
    # the last sample before the hang was in progress when the node was stopped: it may
    # have published some of its outputs and not the others (seen: the torque request of
    # 14.99 s out, its state not), so it is not asked for
    before = samples < round(hang_s * 1e9) - run.scenario.dt_ns
    gaps = {}
    for topic in topics_:
        stamps = channels[topic].publish_ns if topic in channels else none
        present = np.isin(samples, stamps)
        gaps[topic] = int(np.count_nonzero(before & ~present))
        late = int(np.count_nonzero(present & (np.cumsum(~present) > 0)))
        stray = int(np.count_nonzero(~np.isin(stamps, samples)))
        if late or stray:
            run.errors.append(f'{topic}: {late} samples recorded after one that is '
                               f'missing, {stray} at no sample, although its node hung at '
                               f'{hang_s:.2f} s')
    return gaps


def _print_summary(run: RunParts, m: dict[str, Any]) -> None:
    lines = [f'acc-run: scenario {m["scenario"]!r}, {m["mode"]}, {m["time_mode"]}, '
             f'executor {m["executor"]}']
    safety = m.get('safety')
    if 'min_gap_m' in m:
        true = (safety or {}).get('min_true_gap_m')
        lines += [f'  minimum gap             {m["min_gap_m"]:.3f} m'
                  + (f' measured, {true:.3f} m true' if true is not None else ''),
                  f'  max tracking error      {m["max_tracking_error_mps"]:.3f} m/s',
                  f'  final b_hat             {m["final_b_hat"]:.6e}']
    if m.get('rls_changes_at_s'):
        at = m['rls_changes_at_s']
        lines.append(f'  estimator               {len(at)} change(s) detected, at '
                     + ', '.join(f'{t:.2f}' for t in at[:5]) + (' ...' if len(at) > 5 else '')
                     + ' s: re-estimated from the onset')
    if m['wall_time_s']:
        lines.append(f'  wall time               {m["wall_time_s"]:.3f} s for '
                     f'{m["sim_time_s"]:.2f} s sim ({m["real_time_factor"]:.1f}x real time)')
    if m.get('machine'):
        lines.append(f'  machine                 {machine_summary_line(m["machine"])}')
    lines.append(f'  samples                 {m["samples"]} (expected {run.n_messages})')
    if safety and 'friction_min' in safety:
        lo, hi = safety['friction_min'], safety['friction_max']
        lines.append(f'  road                    friction {lo:.2f}'
                     + (f'-{hi:.2f}' if hi != lo else '')
                     + f'; tyres at its limit {safety["friction_limited_s"]:.2f} s '
                     '(ABS or traction control)')
    if safety:
        lines.append(f'  min TTC                 {safety["min_ttc_s"]:.2f} s; peak jerk '
                     f'{safety["peak_jerk_mps3"]:.2f} m/s^3 outside emergency braking')
        if m['supervised']:
            lines.append('  supervisor              full braking '
                         f'{safety["override_s"]:.2f} s, partial '
                         f'{safety["partial_s"]:.2f} s, fallback '
                         f'{safety["fallback_s"]:.2f} s, fault {safety["fault_s"]:.2f} s, '
                         f'{safety["transitions"]} transitions; warning '
                         f'{safety["warning_s"]:.2f} s, take-over request '
                         f'{safety["takeover_s"]:.2f} s')
    if m.get('preventable') is not None:
        margin = m['reference_margin_m']
        lines.append('  preventable             ' + (
            f'yes: the reference (AEB model) stops with {margin:.2f} m to spare'
            if m['preventable'] else 'no: the reference (AEB model) collides too'))
    lat = m.get('latency') or {}
    if lat.get('latency_samples'):
        lines.append(f'  latency                 state to command p50 '
                     f'{lat["latency_p50_ms"]:.2f} ms, p99 {lat["latency_p99_ms"]:.2f} ms, '
                     f'max {lat["latency_max_ms"]:.2f} ms ({lat["latency_samples"]} samples, '
                     'wall time)')
    per_node = []
    for node, by_topic in (m.get('latency_per_node') or {}).items():
        outputs = {t: f for t, f in by_topic.items() if t in PER_SAMPLE}
        if outputs:  # its busiest per-sample output
            topic, f = max(outputs.items(), key=lambda item: item[1]['samples'])
            per_node.append(f'{node} {f["p50_ms"]:.2f}/{f["p99_ms"]:.2f}/'
                            f'{f["max_ms"]:.2f}')
    if per_node:
        lines.append('  latency per node        ' + ', '.join(per_node)
                     + ' ms (input to output, p50/p99/max)')
    rt = m.get('real_time')
    if rt:
        lines.append(f'  real time               {rt["late_commands"]} samples held the last '
                     f'command ({rt["late_share"]:.1%}), longest stall '
                     f'{rt["longest_stall_wall_s"]:.2f} s wall ({rt["longest_stall_s"]:.2f} s '
                     'sim)')
    for fault in m['injected_faults']:
        lines.append(f'  fault injected          {fault["node"]} {fault["action"]} at '
                     f'{fault["injected_at_sim_s"]:.2f} s sim')
    rec = m.get('recording')
    if rec:
        lines.append(f'  recorded                {rec["recorded"]} of {rec["published"]} '
                     f'messages published ({rec["lost"]} lost) in {rec["path"]}')
    live = m.get('live')
    if live:
        lines.append(f'  live view               {sum(live["served"].values())} messages on '
                     f'{len(live["served"])} channels served on ws://127.0.0.1:{live["port"]}')
    lines.append(f'  output                  {run.out}')
    for node, faults in m['input_faults'].items():
        lines.append(f'  WARNING: {node} counted input faults {faults} (safe outputs were '
                     'sent: the drive is not the nominal one)')
    for warning in m['warnings']:
        lines.append(f'  WARNING: {warning}')
    for err in m['errors']:
        lines.append(f'  ERROR: {err}')
    lines.append('  result                  ' + ('ok' if m['ok'] else 'FAILED'))
    print('\n'.join(lines), flush=True)
