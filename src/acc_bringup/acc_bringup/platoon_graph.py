"""A platoon on the bus in one process: one simulator (``platoon_vehicles``) and a stack per car
under ``/car<i>`` (acc_outer, adaptive_inner, rls_monitor), in lockstep, with a monitor per car.

``python -m acc_bringup.platoon_graph --vehicles 10`` drives the ``platoon_dip`` scenario (a
lead's 2 m/s speed dip) as a string of ten and prints each car's figures and the measured
amplification down the string (speed error L2 ratios,
:func:`acc_studies.platoon.amplification`), with a space-time plot when ``--out`` is given;
``--record`` records every car into one MCAP file (``OUT/bag``), and ``--analyze BAG`` reads a
platoon's recording back to the same figures.
The simulator's platoon and the wiring are those of ``vehicle_sim.platoon`` and
``acc_bringup.graph.platoon_start_condition``.  ``acc-run --platoon`` (a process per node) is
still to come.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence



def drive_platoon(vehicles: int, scenario: str = 'platoon_dip', duration_s: float = 0.0,
                  executor_kind: str = 'events', context: Any = None,
                  extra_nodes: Callable[[Any], Sequence[Any]] | None = None,
                  timeout_s: float = 3600.0, record: Path | None = None,
                  monitors: bool | None = None, supervised: bool = False,
                  params: dict[str, dict] | None = None) -> dict[str, Any]:
    """Drive the platoon; returns ``{'code', 'error', 'stats', 'series': [per car], 'topics',
    'published', 'wall_time_s'}`` (``wall_time_s`` the simulator's, from ``t_0``).

    ``context``: an initialised rclpy context to use (default: a new one, shut down after);
    ``extra_nodes(context)``: more nodes to spin with the graph (a test's intruder).
    ``record``: a bag directory to record every car into (MCAP, as acc-run records one vehicle;
    the simulator keeps the recorder in step); the result then has ``'recorded'`` (messages per
    channel) and ``'recording'`` (the MCAP file).  ``monitors``: a live monitor per car that
    assembles its series (default: only when not recording; a recorded drive's series are read
    back from the file, as acc-run does).  ``supervised``: the safety supervisor on each car's
    command path; ``params``: per node name, parameters every car's copy gets (e.g. the shipped
    ``supervised`` file's; see :func:`acc_bringup.graph.platoon_node_params`).
    """
    watch = record is None if monitors is None else monitors
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from acc_bringup.graph import (NODES, RECORDER, graph_nodes, platoon_node_params,
                                   platoon_recorder_params, platoon_sim_params, platoon_stack,
                                   platoon_start_condition, platoon_trusted_writers)
    from acc_bringup.monitor import RunMonitor
    from acc_common.runtime import ensure_loopback, make_executor
    from vehicle_sim.platoon import load_platoon
    load_platoon(scenario, vehicles)  # a bad scenario or size: ConfigError before any node
    own = context is None
    if own:
        ensure_loopback()
        context = Context()
        rclpy.init(context=context, args=[])
    executor = make_executor(executor_kind, context=context)
    nodes: list[Any] = []
    try:
        from acc_common.trust import drive_key
        key_file, key = drive_key()
        car_params = {name: {**own, 'key_file': str(key_file)} for name, own in
                      platoon_node_params(supervised, params).items()}
        recorder_params = {**platoon_recorder_params(vehicles, supervised),
                           'key_file': str(key_file)}
        wiring = platoon_start_condition(
            vehicles, record=record is not None, nodes=graph_nodes(supervised),
            params={**car_params, 'recorder': recorder_params},
            extra_subscriptions=RunMonitor.WATCHED_TOPICS if watch else ())
        sim_params = {**wiring, 'scenario': scenario, 'duration_s': float(duration_s),
                      **platoon_sim_params(supervised, params), 'key_file': str(key_file)}
        sim = NODES[0].cls(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in sim_params.items()])
        nodes.append(sim)
        watchers: list[Any] = []  # the live monitor of each car
        for i in range(1, vehicles + 1):
            ns_args = ['--ros-args', '-r', f'__ns:=/car{i}']
            for spec in platoon_stack(supervised):
                nodes.append(spec.cls(context=context, cli_args=ns_args, parameter_overrides=[
                    Parameter(k, value=v) for k, v in car_params[spec.name].items()]))
            if watch:
                watchers.append(RunMonitor(context=context, cli_args=ns_args,
                                           trusted=platoon_trusted_writers(
                                               RunMonitor.WATCHED_TOPICS), message_key=key))
        nodes += watchers
        recorder = None
        if record is not None:
            recorder = RECORDER.cls(context=context, parameter_overrides=[
                Parameter(k, value=v) for k, v in {
                    **recorder_params, 'output': str(record)}.items()])
            nodes.append(recorder)
        for node in nodes:  # all built: from now on no parameter changes from outside
            lock = getattr(node, 'lock_parameters', None)
            if lock is not None:
                lock()
        nodes += list(extra_nodes(context)) if extra_nodes is not None else []
        for node in nodes:
            executor.add_node(node)
        samples = sim.scenario.sample_count + 1
        deadline = time.monotonic() + timeout_s
        # the drive in the executor's own loop (as acc-run's), not one Python turn per event
        while not sim.done.done() and time.monotonic() < deadline:
            executor.spin_until_future_complete(sim.done, timeout_sec=0.2)
        while not (sim.done.done() and all(m.has_all(samples) for m in watchers)):
            if time.monotonic() > deadline or (sim.done.done() and sim.exit_code not in (0, 3)):
                break
            executor.spin_once(timeout_sec=0.05)
        recorded: dict[str, int] = {}
        if recorder is not None:  # everything published is in before the file is closed
            from acc_bringup.recorder import published_by
            recorder.catch_up(lambda: published_by(n for n in nodes if n is not recorder),
                              lambda: executor.spin_once(timeout_sec=0.05), timeout_s=30.0)
            recorder_name = recorder.get_fully_qualified_name()
            try:  # what was driven, as acc-run stores it for one vehicle
                recorder.store_scenario(sim.scenario.source, sim.scenario.name,
                                        duration_s or sim.scenario.duration_s, vehicles)
            except OSError as err:
                recorder.error = recorder.error or f'could not store the scenario: {err}'
            recorder.destroy_node()  # finalizes the file
            nodes.remove(recorder)
            recorded = {t: r.count for t, r in recorder.writer.topics.items()}
        # what each node counted; a live monitor's untrusted messages are foreign writers, as
        # acc-run's own monitor's are
        reports = [(n.get_fully_qualified_name(), n.report_extra()) for n in nodes
                   if n not in watchers and hasattr(n, 'report_extra')]
        if recorder is not None:
            reports.append((recorder_name, recorder.report_extra()))
        reports += [(f'{m.get_fully_qualified_name()} (monitor)', {'faults': {
            'foreign_writer': sum(m.untrusted.values()),
            'malformed': sum(m.malformed.values())}}) for m in watchers]
        faults, changes = faults_and_changes(reports)
        series = [m.series() for m in watchers]
        if not watch and recorder is not None and recorder.error is None:
            from acc_recordings.platoon_recording import series_of_recording
            series = series_of_recording(recorder.writer.path)
        return {'code': sim.exit_code, 'error': sim.error, 'stats': dict(sim.stats),
                'collision': sim.collision, 'series': series,
                'topics': {name for name, _ in sim.get_topic_names_and_types()},
                'published': dict(sim.published), 'wall_time_s': sim.wall_time_s,
                'sim_time_s': sim.world.t, 'scenario': sim.scenario, 'recorded': recorded,
                'recording': str(recorder.writer.path) if recorder is not None else None,
                'recorder_error': recorder.error if recorder is not None else None,
                'faults': faults, 'parameter_changes': changes}
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        if own:
            context.try_shutdown()


def faults_and_changes(reports: Iterable[tuple[str, dict]]) -> tuple[dict, dict]:
    """Per node: the input faults it counted and the parameter changes it refused or took,
    from ``(name, report)`` pairs (a node's ``report_extra()`` or its JSON report)."""
    faults: dict[str, dict[str, int]] = {}
    changes: dict[str, dict[str, list]] = {}
    for name, report in reports:
        if report.get('faults'):
            faults[name] = dict(report['faults'])
        if report.get('parameters'):
            changes[name] = report['parameters']
    return faults, changes


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m acc_bringup.platoon_graph', description=(
        'Drive a platoon on the bus in one process: one simulator, a namespaced stack per car '
        '(/car1 ...), in lockstep; print each car\'s figures and the amplification; or read '
        'them back from a platoon\'s recording (--analyze).'))
    parser.add_argument('--vehicles', type=int, default=3, help='followers (1..100)')
    parser.add_argument('--scenario', default='platoon_dip',
                        help='scenario name or file (default platoon_dip: a lead speed dip)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='sim seconds (default: the scenario\'s)')
    parser.add_argument('--out', type=Path, help='folder for the space-time plot (and the '
                        'recording, with --record)')
    parser.add_argument('--record', action='store_true',
                        help='record every car to OUT/bag (MCAP), as acc-run records a drive')
    parser.add_argument('--analyze', type=Path, metavar='RECORDING',
                        help='no drive: the figures of a platoon\'s recording (bag folder or '
                        '.mcap)')
    args = parser.parse_args(argv)
    if not 1 <= args.vehicles <= 100:
        print('platoon_graph: --vehicles must be 1..100', file=sys.stderr)
        return 2
    if args.record and args.out is None:
        print('platoon_graph: --record needs --out', file=sys.stderr)
        return 2
    from acc_common.config import ConfigError
    from acc_recordings.platoon_recording import analyze, report
    if args.analyze is not None:
        return analyze(args.analyze, args.out, 'platoon_graph')
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    bag = args.out / 'bag' if args.record else None
    if bag is not None and bag.exists():
        print(f'platoon_graph: {bag} exists: choose another --out', file=sys.stderr)
        return 2
    try:
        result = drive_platoon(args.vehicles, args.scenario, args.duration, record=bag)
    except ConfigError as err:
        print(f'platoon_graph: {err}', file=sys.stderr)
        return 2
    if result['error'] or result.get('recorder_error'):
        print(f'platoon_graph: the drive failed: {result["error"] or ""}'
              f'{result.get("recorder_error") or ""}', file=sys.stderr)
        return 1
    wall = result['wall_time_s'] or float('nan')
    print(f'platoon of {args.vehicles} on {args.scenario!r}: {result["sim_time_s"]:.2f} s '
          f'sim in {wall:.2f} s wall ({result["sim_time_s"] / wall:.2f}x real time), '
          f'{result["stats"]["commands_applied"]} samples, every car in lockstep')
    if bag is not None:
        print(f'recorded {sum(result["recorded"].values())} messages in '
              f'{result["recording"]}')
    return report(result, args.out)


if __name__ == '__main__':
    raise SystemExit(main())
