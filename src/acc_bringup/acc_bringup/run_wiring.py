"""What acc-run gives each node: its parameters and wiring, the topics a drive must carry.

Plain functions over one drive's state (:class:`acc_bringup.run_common.RunParts`): the
parameters and the expected topics of one drive; no process is started here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from acc_bringup.run_common import FAULT_HOLD_S, SILENCING, RunParts


def wiring_params(run: RunParts, monitor_topics: Sequence[str]) -> dict[str, Any]:
    from acc_bringup.graph import start_condition
    args = run.args
    recorder = _recorder_params(run) if run.record else {}
    sim = {'scenario': run.scenario.source, 'mode': args.mode,
           'duration_s': float(args.duration), 'command_timeout_s': args.command_timeout,
           'start_timeout_s': args.startup_timeout,
           **start_condition(extra_subscriptions=monitor_topics, nodes=run.graph,
                             record=run.record,
                             params={**run.node_params, 'recorder': recorder})}
    if run.scenario.faults and not args.in_process and args.mode == 'lockstep':
        # the simulator holds at each fault's time, and the fault lands in the hold
        # (run_launch._follow_clock): at its sample, whatever the machine's load
        sim.update(hold_at_s=','.join(str(f.at_s) for f in run.scenario.faults),
                   hold_s=FAULT_HOLD_S)
    if monitor_topics:  # the live monitor is out of the loop too: keep it in step
        from acc_bringup.monitor import MONITOR_PROGRESS
        sim['sync_topics'] += f',{MONITOR_PROGRESS}'
        sim['start_ready_topics'] = ','.join(
            filter(None, [sim['start_ready_topics'], MONITOR_PROGRESS]))
    sim_time = not args.no_sim_time
    reports = (run.out / 'reports').resolve()
    params: dict[str, Any] = {}
    for spec in run.specs:
        own = {'use_sim_time': sim_time, 'report_path': str(reports / f'{spec.name}.json'),
               'exit_with_drive': False,  # acc-run ends them, after the recorder's catch-up
               **({'unauthenticated': True} if run.key_file is None
                  else {'key_file': str(run.key_file)})}
        if spec.name in getattr(args, 'tunable', ()):
            own['tunable'] = True
        params[spec.name] = {'ros__parameters': own}
    for name, wiring in run.wiring.items():
        if name in params:  # the recorder's only when recording
            params[name]['ros__parameters'].update(wiring)
    if args.supervisor and args.mode == 'lockstep':  # the sim waits too: no need to hurry
        params['safety_supervisor']['ros__parameters']['request_wait_s'] = min(
            2.0, args.command_timeout / 2)
    params['vehicle_sim']['ros__parameters'].update(sim, use_sim_time=False)
    if run.record:
        params['recorder']['ros__parameters'].update(
            output=str(run.out.resolve()), use_sim_time=False, sim_time_log=True,
            **recorder)
    params['run_monitor'] = {'ros__parameters': {'use_sim_time': sim_time}}
    return params


def ros_args(run: RunParts, wiring_file: Path) -> list[str]:
    out = ['--ros-args']
    for path in run.args.params:
        out += ['--params-file', str(path)]
    return out + ['--params-file', str(wiring_file)]


def _recorder_params(run: RunParts) -> dict[str, str]:
    """What the recorder records, and the topics its progress follows: all but those of
    nodes the scenario will hang (they stop, and the simulator must not wait for them)."""
    from acc_common.graph_topics import DEFAULT_TOPICS, PER_SAMPLE, SUPERVISED_TOPICS
    recorded = list(DEFAULT_TOPICS) + (list(SUPERVISED_TOPICS) if run.args.supervisor
                                       else [])
    silenced = outputs_of(run, planned_hangs(run))
    return {'topics': ','.join(recorded),
            'parameter_nodes': ','.join(s.name for s in run.graph),
            'progress_topics': ','.join(t for t in recorded
                                        if t in PER_SAMPLE and t not in silenced)}


def outputs_of(run: RunParts, names: Sequence[str]) -> set[str]:
    out: set[str] = set()
    for spec in run.graph:
        if spec.name in names:
            out.update(spec.cls.io(run.node_params.get(spec.name, {}))[1])
    return out


def planned_hangs(run: RunParts) -> tuple[str, ...]:
    return tuple(f.node for f in run.scenario.faults if f.action == 'hang')


def expected_topics(run: RunParts, hung: Sequence[str] = ()) -> tuple[str, ...]:
    """Series topics this graph publishes at every sample (less those of ``hung`` nodes)."""
    from acc_recordings.series import SERIES_SPEC
    published = outputs_of(run, [s.name for s in run.graph if s.name not in hung])
    return tuple(t for t in SERIES_SPEC if t in published)


def hung_nodes(run: RunParts) -> tuple[str, ...]:
    """Nodes silent since a time of the drive: hung or killed by the scenario, or dead."""
    return tuple(dict.fromkeys(f['node'] for f in run.injected
                               if f['action'] in SILENCING))


def silenced_nodes(run: RunParts) -> list[str]:
    """Nodes that wrote no report: hung ones killed at the end, and dead ones."""
    return [*run.killed, *(n for n in run.dead if n not in run.killed)]
