"""A platoon on the bus in one process: one simulator (``platoon_vehicles``) and a stack per car
under ``/car<i>`` (acc_outer, adaptive_inner, rls_monitor), in lockstep, with a monitor per car.

``python -m acc_bringup.platoon_graph --vehicles 10`` drives the ``platoon_dip`` scenario (a
lead's 2 m/s speed dip) as a string of ten and prints each car's figures and the measured
amplification down the string (speed error L2 ratios,
:func:`acc_bringup.platoon.amplification`), with a space-time plot when ``--out`` is given.
The simulator's platoon and the wiring are those of ``vehicle_sim.platoon`` and
``acc_bringup.graph.platoon_start_condition``.  Not recorded yet: ``acc-run --platoon`` (MCAP,
a process per node) is still to come.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np


def drive_platoon(vehicles: int, scenario: str = 'platoon_dip', duration_s: float = 0.0,
                  executor_kind: str = 'events', context: Any = None,
                  extra_nodes: Callable[[Any], Sequence[Any]] | None = None,
                  timeout_s: float = 3600.0) -> dict[str, Any]:
    """Drive the platoon; returns ``{'code', 'error', 'stats', 'series': [per car], 'topics',
    'published', 'wall_time_s'}`` (``wall_time_s`` the simulator's, from ``t_0``).

    ``context``: an initialised rclpy context to use (default: a new one, shut down after);
    ``extra_nodes(context)``: more nodes to spin with the graph (a test's intruder).
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from acc_bringup.graph import NODES, platoon_start_condition, platoon_trusted_writers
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
        wiring = platoon_start_condition(vehicles,
                                         extra_subscriptions=RunMonitor.WATCHED_TOPICS)
        sim_params = {**wiring, 'scenario': scenario, 'duration_s': float(duration_s)}
        sim = NODES[0].cls(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in sim_params.items()])
        nodes.append(sim)
        monitors = []
        for i in range(1, vehicles + 1):
            ns_args = ['--ros-args', '-r', f'__ns:=/car{i}']
            for spec in NODES[1:]:
                nodes.append(spec.cls(context=context, cli_args=ns_args, parameter_overrides=[
                    Parameter('trusted_writers',
                              value=platoon_trusted_writers(spec.cls.io({})[0]))]))
            monitors.append(RunMonitor(context=context, cli_args=ns_args,
                                       trusted=platoon_trusted_writers(
                                           RunMonitor.WATCHED_TOPICS)))
        nodes += monitors
        nodes += list(extra_nodes(context)) if extra_nodes is not None else []
        for node in nodes:
            executor.add_node(node)
        samples = sim.scenario.sample_count + 1
        deadline = time.monotonic() + timeout_s
        while not (sim.done.done() and all(m.has_all(samples) for m in monitors)):
            if time.monotonic() > deadline or (sim.done.done() and sim.exit_code not in (0, 3)):
                break
            executor.spin_once(timeout_sec=0.05)
        return {'code': sim.exit_code, 'error': sim.error, 'stats': dict(sim.stats),
                'collision': sim.collision, 'series': [m.series() for m in monitors],
                'topics': {name for name, _ in sim.get_topic_names_and_types()},
                'published': dict(sim.published), 'wall_time_s': sim.wall_time_s,
                'sim_time_s': sim.world.t, 'scenario': sim.scenario}
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        if own:
            context.try_shutdown()


def string_of(result: dict[str, Any], reference_mps: float | None = None) -> Any:
    """The drive as an :class:`acc_bringup.platoon.StringDrive` (lead, then car 1..N)."""
    from acc_bringup.platoon import StringDrive
    from acc_outer.policy import OuterConfig
    series = result['series']
    cfg = OuterConfig()
    size = min(len(s['t']) for s in series)
    speeds = np.column_stack([series[0]['v_lead'][:size]]
                             + [s['v_ego'][:size] for s in series])
    gaps = np.column_stack([s['gap'][:size] for s in series])
    spacing = gaps - (cfg.standstill_gap_m + cfg.time_headway_s * speeds[:, 1:])
    return StringDrive(series[0]['t'][:size], speeds, gaps, spacing, np.any(gaps <= 0, axis=0))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m acc_bringup.platoon_graph', description=(
        'Drive a platoon on the bus in one process: one simulator, a namespaced stack per car '
        '(/car1 ...), in lockstep; print each car\'s figures and the amplification.'))
    parser.add_argument('--vehicles', type=int, default=3, help='followers (1..100)')
    parser.add_argument('--scenario', default='platoon_dip',
                        help='scenario name or file (default platoon_dip: a lead speed dip)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='sim seconds (default: the scenario\'s)')
    parser.add_argument('--out', type=Path, help='folder for the space-time plot')
    args = parser.parse_args(argv)
    if not 1 <= args.vehicles <= 100:
        print('platoon_graph: --vehicles must be 1..100', file=sys.stderr)
        return 2
    from acc_bringup.platoon import amplification, space_time_figure
    from acc_common.config import ConfigError
    try:
        result = drive_platoon(args.vehicles, args.scenario, args.duration)
    except ConfigError as err:
        print(f'platoon_graph: {err}', file=sys.stderr)
        return 2
    if result['error']:
        print(f'platoon_graph: the drive failed: {result["error"]}', file=sys.stderr)
        return 1
    drive = string_of(result)
    wall = result['wall_time_s'] or float('nan')
    print(f'platoon of {args.vehicles} on {args.scenario!r}: {result["sim_time_s"]:.2f} s sim in '
          f'{wall:.2f} s wall ({result["sim_time_s"] / wall:.2f}x real time), '
          f'{result["stats"]["commands_applied"]} samples, every car in lockstep')
    amp = amplification(drive)  # speed errors against the lead's first speed
    print('car  min gap [m]  max |v - v_lead| [m/s]  speed-error L2 ratio to the car ahead '
          f'(errors against {drive.speed_mps[0, 0]:g} m/s)')
    for i, series in enumerate(result['series']):
        print(f'{i + 1:>3}  {np.nanmin(series["gap"]):11.2f}  '
              f'{np.nanmax(np.abs(series["v_ego"] - series["v_lead"])):22.3f}  '
              f'{amp.speed_l2[i]:.3f}')
    if result['collision']:
        print(f'COLLISION: {result["collision"]}')
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        space_time_figure(drive, f'platoon of {args.vehicles} on the bus ({args.scenario})',
                          args.out / 'platoon_space_time.png')
        print(f'space-time plot: {args.out / "platoon_space_time.png"}')
    return 3 if result['collision'] else 0


if __name__ == '__main__':
    raise SystemExit(main())
