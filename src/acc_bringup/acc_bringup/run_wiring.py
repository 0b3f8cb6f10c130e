"""What acc-run gives each node: its parameters and wiring, the topics a drive must carry.

Part of :class:`acc_bringup.run.Run` (a mixin: the parameters and the expected topics of one
drive); no process is started here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from acc_bringup.run_common import SILENCING, RunParts


class Wiring(RunParts):
    """The wiring part of a drive (see the module notes); ``Run`` holds the state."""

    def wiring_params(self, monitor_topics: Sequence[str]) -> dict[str, Any]:
        from acc_bringup.graph import start_condition
        args = self.args
        recorder = self._recorder_params() if self.record else {}
        sim = {'scenario': self.scenario.source, 'mode': args.mode,
               'duration_s': float(args.duration), 'command_timeout_s': args.command_timeout,
               'start_timeout_s': args.startup_timeout,
               **start_condition(extra_subscriptions=monitor_topics, nodes=self.graph,
                                 record=self.record,
                                 params={**self.node_params, 'recorder': recorder})}
        if self.scenario.faults and not args.in_process and args.mode == 'lockstep':
            # the simulator holds at each fault's time, and the fault lands in the hold
            # (Launching._follow_clock): at its sample, whatever the machine's load
            from acc_bringup.run_launch import FAULT_HOLD_S
            sim.update(hold_at_s=','.join(str(f.at_s) for f in self.scenario.faults),
                       hold_s=FAULT_HOLD_S)
        if monitor_topics:  # the live monitor is out of the loop too: keep it in step
            from acc_bringup.monitor import MONITOR_PROGRESS
            sim['sync_topics'] += f',{MONITOR_PROGRESS}'
            sim['start_ready_topics'] = ','.join(
                filter(None, [sim['start_ready_topics'], MONITOR_PROGRESS]))
        sim_time = not args.no_sim_time
        reports = (self.out / 'reports').resolve()
        params: dict[str, Any] = {}
        for spec in self.specs:
            own = {'use_sim_time': sim_time, 'report_path': str(reports / f'{spec.name}.json'),
                   'exit_with_drive': False,  # acc-run ends them, after the recorder's catch-up
                   **({'unauthenticated': True} if self.key_file is None
                      else {'key_file': str(self.key_file)})}
            if spec.name in getattr(args, 'tunable', ()):
                own['tunable'] = True
            params[spec.name] = {'ros__parameters': own}
        for name, wiring in self.wiring.items():
            if name in params:  # the recorder's only when recording
                params[name]['ros__parameters'].update(wiring)
        if args.supervisor and args.mode == 'lockstep':  # the sim waits too: no need to hurry
            params['safety_supervisor']['ros__parameters']['request_wait_s'] = min(
                2.0, args.command_timeout / 2)
        params['vehicle_sim']['ros__parameters'].update(sim, use_sim_time=False)
        if self.record:
            params['recorder']['ros__parameters'].update(
                output=str(self.out.resolve()), use_sim_time=False, sim_time_log=True,
                **recorder)
        params['run_monitor'] = {'ros__parameters': {'use_sim_time': sim_time}}
        return params

    def ros_args(self, wiring_file: Path) -> list[str]:
        out = ['--ros-args']
        for path in self.args.params:
            out += ['--params-file', str(path)]
        return out + ['--params-file', str(wiring_file)]

    def _recorder_params(self) -> dict[str, str]:
        """What the recorder records, and the topics its progress follows: all but those of
        nodes the scenario will hang (they stop, and the simulator must not wait for them)."""
        from acc_common.graph_topics import DEFAULT_TOPICS, PER_SAMPLE, SUPERVISED_TOPICS
        recorded = list(DEFAULT_TOPICS) + (list(SUPERVISED_TOPICS) if self.args.supervisor
                                           else [])
        silenced = self._outputs(self.planned_hangs)
        return {'topics': ','.join(recorded),
                'parameter_nodes': ','.join(s.name for s in self.graph),
                'progress_topics': ','.join(t for t in recorded
                                            if t in PER_SAMPLE and t not in silenced)}

    def _outputs(self, names: Sequence[str]) -> set[str]:
        out: set[str] = set()
        for spec in self.graph:
            if spec.name in names:
                out.update(spec.cls.io(self.node_params.get(spec.name, {}))[1])
        return out

    @property
    def planned_hangs(self) -> tuple[str, ...]:
        return tuple(f.node for f in self.scenario.faults if f.action == 'hang')

    def expected_topics(self, hung: Sequence[str] = ()) -> tuple[str, ...]:
        """Series topics this graph publishes at every sample (less those of ``hung`` nodes)."""
        from acc_recordings.series import SERIES_SPEC
        published = self._outputs([s.name for s in self.graph if s.name not in hung])
        return tuple(t for t in SERIES_SPEC if t in published)

    @property
    def hung(self) -> tuple[str, ...]:
        """Nodes silent since a time of the drive: hung or killed by the scenario, or dead."""
        return tuple(dict.fromkeys(f['node'] for f in self.injected
                                   if f['action'] in SILENCING))

    @property
    def silenced(self) -> list[str]:
        """Nodes that wrote no report: hung ones killed at the end, and dead ones."""
        return [*self.killed, *(n for n in self.dead if n not in self.killed)]
