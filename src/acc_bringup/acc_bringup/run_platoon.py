"""``acc-run --platoon N``: a lead and N followers, each car's stack under ``/car<i>``.

One simulator (``platoon_vehicles``), per car acc_outer, adaptive_inner and rls_monitor in that
car's namespace, and one recorder taking every car into one MCAP file (``OUT/OUT_0.mcap``, as
acc-run records one vehicle), in lockstep; a process per node (default) or all on one executor
(``--in-process``).  The summary gives each car's figures and the amplification down the
string; ``metrics.json`` holds them.  The verdict is never ``ok`` with a collision, a node that
died or exited with an error, or a message lost between a writer and the recording.

With ``--supervisor`` each car has the safety supervisor on its command path (the simulator
takes car i's command from ``/car<i>/safety_supervisor``).  ``--params`` files give every car's
copy of a node the same parameters.  Not yet with a platoon: ``--mode realtime``, scenario
faults.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from acc_bringup.run_common import (EXIT_COLLISION, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK,
                                     EXIT_USAGE)
from acc_common import machine


def refusal(args: Any) -> str | None:
    """Why ``args`` cannot drive a platoon (None: they can)."""
    if not 1 <= args.platoon <= 100:
        return '--platoon must be 1..100'
    if args.mode != 'lockstep':
        return '--platoon runs in lockstep only'
    if getattr(args, 'live', None) is not None:
        return '--live serves one vehicle\'s graph, not a platoon yet'
    return None


def _base_params(args: Any) -> dict[str, dict]:
    """Per node name, the parameters of the ``--params`` files."""
    from acc_common.shipped import merged_parameters
    from acc_common.shipped import shipped_params
    return merged_parameters([shipped_params(p) for p in args.params])


def run_platoon(args: Any) -> int:
    """Drive, record and summarise a platoon; the exit code of acc-run."""
    from acc_common.config import ConfigError
    from vehicle_sim.platoon import load_platoon
    why = refusal(args)
    if why:
        print(f'acc-run: {why}', file=sys.stderr)
        return EXIT_USAGE
    try:
        scenario = load_platoon(args.scenario, args.platoon)
        args.base_params = _base_params(args)
    except ConfigError as err:
        print(f'acc-run: {err}', file=sys.stderr)
        return EXIT_USAGE
    if scenario.faults:
        print('acc-run: --platoon with scenario faults (hang, kill) is not built yet',
              file=sys.stderr)
        return EXIT_USAGE
    out = args.out or Path('runs') / f'{scenario.name}-{time.strftime("%Y%m%d-%H%M%S")}'
    out = Path(out)
    record = not args.no_record
    bag = out
    if record and (out / f'{out.name}_0.mcap').exists():
        print(f'acc-run: {out} holds a recording already: choose another --out',
              file=sys.stderr)
        return EXIT_USAGE
    out.mkdir(parents=True, exist_ok=True)
    if not args.quiet:
        print(f'acc-run: platoon of {args.platoon} on {args.scenario!r}, '
              f'{"in one process" if args.in_process else "a process per node"}'
              f'{", recorded" if record else ""}', flush=True)
    from acc_common.bus import own_domain
    try:
        with own_domain(getattr(args, 'domain', None), str(out)) as lease:  # a bus of its own
            if not args.quiet:
                print(f'acc-run: ROS domain {lease.domain} (join it: {lease.join_hint()})',
                      flush=True)
            if args.in_process:
                result = _in_process(args, bag if record else None)
            else:
                result = _processes(args, out, bag if record else None)
                samples = int(result['stats'].get('samples_published', 1))
                result['sim_time_s'] = (samples - 1) * scenario.dt_s
    except ConfigError as err:
        print(f'acc-run: {err}', file=sys.stderr)
        return EXIT_USAGE
    result['ros_domain_id'] = lease.domain
    return _conclude(args, out, result)


def _in_process(args: Any, bag: Path | None) -> dict[str, Any]:
    from acc_bringup.platoon_graph import drive_platoon
    before = machine.snapshot()
    result = drive_platoon(args.platoon, args.scenario, float(args.duration), record=bag,
                           executor_kind=args.executor, supervised=args.supervisor,
                           params=args.base_params)
    result['machine'] = machine.during(before, machine.snapshot())
    result['errors'] = [f'vehicle_sim: {result["error"]}'] if result['error'] else []
    if result.get('recorder_error'):
        result['errors'].append(f'recorder: {result["recorder_error"]}')
    result['published_by_node'] = None
    return result


@contextlib.contextmanager
def _interruptible():
    """SIGINT and SIGTERM end a platoon's drive as they end acc-run's of one vehicle: the
    signal's name is appended to the list this yields, the drive stops where it is, the nodes
    are stopped and the summary says so (exit 130).  Before, a process per node ended in
    rclpy's ExternalShutdownException and a traceback.  (A platoon in one process is not
    covered: its EventsExecutor does not return to Python while the drive keeps it busy, so
    a Python handler would run only at the drive's end.)"""
    import signal
    interrupted: list[str] = []

    def note(signum: int, frame: Any) -> None:
        interrupted.append(signal.Signals(signum).name)
    previous = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield interrupted
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _node_params(args: Any, out: Path, bag: Path | None) -> dict[str, Any]:
    """One parameters file for every process: the simulator by its name, each car's nodes by
    their fully qualified names (``/car1/acc_outer``)."""
    from acc_bringup.graph import (graph_nodes, platoon_node_params, platoon_recorder_params,
                                   platoon_sim_params, platoon_start_condition)
    n = args.platoon
    reports = (out / 'reports').resolve()
    car_params = platoon_node_params(args.supervisor, args.base_params)
    wiring = platoon_start_condition(
        n, record=bag is not None, nodes=graph_nodes(args.supervisor),
        params={**car_params, 'recorder': platoon_recorder_params(n, args.supervisor)})
    params: dict[str, Any] = {'vehicle_sim': {'ros__parameters': {
        **wiring, 'scenario': str(Path(args.scenario).resolve()) if Path(
            args.scenario).is_file() else args.scenario, 'duration_s': float(args.duration),
        'command_timeout_s': float(args.command_timeout),
        'start_timeout_s': float(args.startup_timeout),
        'report_path': str(reports / 'vehicle_sim.json'),
        **platoon_sim_params(args.supervisor, args.base_params)}}}
    for i in range(1, n + 1):
        for name, own in car_params.items():
            params[f'/car{i}/{name}'] = {'ros__parameters': {
                **own, 'report_path': str(reports / f'car{i}.{name}.json'),
                'exit_with_drive': False}}  # acc-run ends them
    return params


def _processes(args: Any, out: Path, bag: Path | None) -> dict[str, Any]:
    """A process per node; the recorder in this process (as acc-run records one vehicle)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.task import Future

    from acc_bringup.graph import REGISTRY, platoon_recorder_params, platoon_stack
    from acc_common.runtime import clean_stale_shm, ensure_loopback, make_executor
    ensure_loopback()
    clean_stale_shm()
    from acc_common.trust import drive_key
    key_file, _ = drive_key(out)  # the drive's key, for every node (acc_common.trust)
    params = _node_params(args, out, bag)
    for own in params.values():
        own['ros__parameters']['key_file'] = str(key_file)
    params_file = out / 'params.yaml'
    params_file.write_text(yaml.dump(params, Dumper=_PlainDumper, sort_keys=False))
    logs = out / 'logs'
    logs.mkdir(exist_ok=True)
    cores = None  # what the machine did (acc_common.machine), once the drive is over
    for stale in (out / 'reports').glob('*.json'):
        stale.unlink()
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)  # _interruptible's
    stack = contextlib.ExitStack()
    interrupted = stack.enter_context(_interruptible())
    executor = make_executor(args.executor)
    recorder = None
    if bag is not None:
        recorder = REGISTRY['recorder'].cls(parameter_overrides=[
            Parameter(k, value=v) for k, v in {
                **platoon_recorder_params(args.platoon, args.supervisor),
                'output': str(bag), 'key_file': str(key_file)}.items()])
        recorder.lock_parameters()
        executor.add_node(recorder)
    procs: dict[str, subprocess.Popen] = {}
    handles = []
    errors: list[str] = []
    never: Future = Future()
    try:
        launches: list[tuple[str, str, list[str]]] = [
            ('vehicle_sim', REGISTRY['vehicle_sim'].module, [])]
        launches += [(f'car{i}.{spec.name}', spec.module, ['-r', f'__ns:=/car{i}'])
                     for i in range(1, args.platoon + 1)
                     for spec in platoon_stack(args.supervisor)]
        for label, module, extra in launches:
            handle = open(logs / f'{label}.log', 'w', encoding='utf-8')
            handles.append(handle)
            procs[label] = subprocess.Popen(
                [sys.executable, '-m', module, '--ros-args', '--params-file', str(params_file),
                 *extra], stdout=handle, stderr=subprocess.STDOUT,
                env={**os.environ, 'PYTHONFAULTHANDLER': '1'}, start_new_session=True)
        sim = procs['vehicle_sim']
        # the cores from the start of every process to the drive's end (acc_common.machine)
        before = machine.snapshot(p.pid for p in procs.values())
        while sim.poll() is None and not interrupted:
            executor.spin_until_future_complete(never, timeout_sec=0.05)
            dead = [k for k, p in procs.items() if p.poll() is not None and k != 'vehicle_sim']
            if dead:
                errors += [f'{k} died (exit code {procs[k].returncode})' for k in dead]
                break
        cores = machine.during(before, machine.snapshot(p.pid for p in procs.values()))
        if interrupted:
            errors.append(f'interrupted by {interrupted[0]}')
        _stop(procs)
        published = _published(out / 'reports')
        if recorder is not None:  # everything published is in before the file is closed
            recorder.catch_up(lambda: published,
                              lambda: executor.spin_until_future_complete(never,
                                                                          timeout_sec=0.05))
            from vehicle_sim.platoon import load_platoon
            driven = load_platoon(args.scenario, args.platoon)
            try:  # what was driven, as acc-run stores it for one vehicle
                recorder.store_scenario(driven.source, driven.name,
                                        float(args.duration) or driven.duration_s, args.platoon)
            except OSError as err:
                errors.append(f'could not store the scenario in the recording: {err}')
    finally:
        _stop(procs)
        for handle in handles:
            handle.close()
        if recorder is not None:
            recorder.destroy_node()
        executor.shutdown()
        rclpy.shutdown()
        stack.close()
    from acc_bringup.run_launch import teardown_hung, teardown_warning
    report = _read(out / 'reports' / 'vehicle_sim.json')
    warnings: list[str] = []
    for label, proc in procs.items():
        if label == 'vehicle_sim':
            if proc.returncode not in (EXIT_OK, EXIT_COLLISION):
                errors.append(f'vehicle_sim exited with code {proc.returncode}: '
                              f'{report.get("error")}')
        elif teardown_hung(proc.returncode, (logs / f'{label}.log').read_text(errors='replace'),
                           out / 'reports' / f'{label}.json'):
            warnings.append(teardown_warning(label, logs / f'{label}.log'))
        elif proc.returncode not in (0, None):
            errors.append(f'{label} exited with code {proc.returncode}')
    series: list[dict[str, np.ndarray]] = []
    recorded: dict[str, int] = {}
    if recorder is not None:
        recorded = {t: r.count for t, r in recorder.writer.topics.items()}
        if recorder.error:
            errors.append(f'recorder: {recorder.error}')
        else:
            from acc_recordings.platoon_recording import series_of_recording
            from acc_recordings.recording import RecordingReadError
            try:
                series = series_of_recording(recorder.writer.path)
            except RecordingReadError as err:  # nothing driven: the errors above say why
                errors.append(f'the recording holds no drive: {err}')
    from acc_bringup.platoon_graph import faults_and_changes
    reports = [(path.stem, _read(path)) for path in sorted((out / 'reports').glob('*.json'))]
    if recorder is not None:
        reports.append(('recorder', recorder.report_extra()))
    faults, changes = faults_and_changes(reports)  # what each node dropped, was asked to change
    stats = report.get('stats', {})
    return {'code': sims_code(procs['vehicle_sim'].returncode), 'error': report.get('error'),
            'stats': stats, 'collision': report.get('collision'), 'series': series,
            'wall_time_s': report.get('wall_time_s'), 'recorded': recorded,
            'recording': str(recorder.writer.path) if recorder is not None else None,
            'errors': errors, 'warnings': warnings, 'published_by_node': published,
            'faults': faults, 'parameter_changes': changes, 'machine': cores,
            'interrupted': bool(interrupted)}


class _PlainDumper(yaml.SafeDumper):
    """No anchors and aliases: rcl's parameter file parser does not take them (every car's
    copy of a node shares its parameter lists)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _finite(value: float) -> float | None:
    """A ratio to a car ahead whose speed never varied is no figure (inf or nan): None."""
    return float(value) if np.isfinite(value) else None


def _ratio(value: float | None) -> str:
    return 'n/a (the car ahead kept its speed)' if value is None else f'{value:.3f}'


def sims_code(code: int | None) -> int:
    return EXIT_FAILED if code is None else code


def _stop(procs: dict[str, subprocess.Popen]) -> None:
    """SIGINT every node still running, then SIGKILL what did not stop in 10 s."""
    import signal
    alive = [p for p in procs.values() if p.poll() is None]
    for proc in alive:
        proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 10.0
    for proc in alive:
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _read(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return {}


def _published(reports: Path) -> Counter:
    """Messages published per topic by every node, from their reports (/diagnostics left out:
    every node writes it)."""
    total: Counter = Counter()
    for path in reports.glob('*.json'):
        total.update(_read(path).get('published', {}))
    total.pop('/diagnostics', None)
    return total


def _conclude(args: Any, out: Path, result: dict[str, Any]) -> int:
    """Print the summary, write metrics.json, return the exit code."""
    from acc_studies.platoon import (amplification, amplification_figure, predicted_for,
                                     space_time_figure)
    from acc_recordings.platoon_recording import string_of
    errors = list(result.get('errors', []))
    series = result['series']
    cars: list[dict[str, Any]] = []
    lost: dict[str, int] = {}
    published = result.get('published_by_node') or {}
    recorded = result.get('recorded') or {}
    for topic, count in published.items():
        if recorded and recorded.get(topic, 0) < count:
            lost[topic] = count - recorded.get(topic, 0)
    if lost:
        errors.append(f'{sum(lost.values())} messages published but not recorded: {lost}')
    if series and len(series) != args.platoon:
        errors.append(f'{len(series)} cars in the recording, {args.platoon} driven')
    ratios: list[float] = []
    if series and len(series) == args.platoon:
        drive = string_of({'series': series})
        measured = amplification(drive)
        predicted = predicted_for(drive)  # the section 3.2 model, driven by this lead
        ratios = [float(r) for r in measured.speed_l2]
        for i, one in enumerate(series):
            cars.append({'car': f'car{i + 1}', 'min_gap_m': float(np.nanmin(one['gap'])),
                         'max_speed_difference_mps': float(np.nanmax(np.abs(
                             one['v_ego'] - one['v_lead']))),
                         'speed_error_l2_ratio': _finite(ratios[i]),
                         'predicted_speed_error_l2_ratio': _finite(predicted.speed_l2[i]),
                         'samples': int(len(one['t']))})
        space_time_figure(drive, f'platoon of {args.platoon} ({args.scenario})',
                          out / 'platoon_space_time.png')
        amplification_figure(measured, predicted, f'platoon of {args.platoon}: measured and '
                             'predicted', out / 'platoon_amplification.png')
    elif not errors:
        errors.append('no series to summarise (not recorded: use the recording, or '
                      'python -m acc_bringup.platoon_graph for live figures)')
    collision = result.get('collision')
    if result.get('error') and not any('vehicle_sim' in e for e in errors):
        errors.append(f'vehicle_sim: {result["error"]}')
    from acc_bringup.run_summary import alarm_errors, parameter_change_errors
    faults = result.get('faults', {})
    changes = result.get('parameter_changes', {})
    errors += alarm_errors(faults) + parameter_change_errors(changes)  # never a plain ok
    verdict = 'COLLISION' if collision else ('FAILED' if errors else 'ok')
    wall = result.get('wall_time_s')
    metrics = {'vehicles': args.platoon, 'scenario': args.scenario, 'cars': cars,
               'collision': collision, 'errors': errors,
               'warnings': result.get('warnings', []), 'result': verdict,
               'wall_time_s': wall, 'stats': result.get('stats', {}),
               'recording': result.get('recording'), 'recorded': recorded, 'lost': lost,
               'ros_domain_id': result.get('ros_domain_id'), 'input_faults': faults,
               'parameter_changes': changes, 'machine': result.get('machine')}
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=1))
    print(f'acc-run: platoon of {args.platoon} on {args.scenario!r}, '
          f'{"in one process" if args.in_process else "a process per node"}, lockstep')
    if wall:
        sim_s = result.get('sim_time_s') or 0.0
        print(f'  wall time               {wall:.3f} s for {sim_s:.2f} s sim '
              f'({sim_s / wall:.2f}x real time)')
    if result.get('machine'):
        print(f'  machine                 {machine.summary_line(result["machine"])}')
    for car in cars:
        print(f'  {car["car"]:<6} min gap {car["min_gap_m"]:8.2f} m, speed-error L2 ratio to '
              f'the car ahead {_ratio(car["speed_error_l2_ratio"])} (predicted '
              f'{_ratio(car["predicted_speed_error_l2_ratio"])})')
    if recorded:
        print(f'  recorded                {sum(recorded.values())} messages '
              f'({sum(lost.values())} lost) in {result.get("recording")}')
    if collision:
        print(f'  COLLISION               {collision}')
    for warning in result.get('warnings', []):
        print(f'  WARNING: {warning}')
    for error in errors:
        print(f'  ERROR: {error}')
    print(f'  result                  {verdict}')
    if collision:
        return EXIT_COLLISION
    if result.get('interrupted'):
        return EXIT_INTERRUPTED
    return EXIT_FAILED if errors else EXIT_OK
