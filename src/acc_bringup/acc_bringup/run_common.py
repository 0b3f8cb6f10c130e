"""What the parts of acc-run share: exit codes, the fault vocabulary, a node's process setup."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import argparse
    from pathlib import Path

    from acc_bringup.graph import NodeSpec
    from vehicle_sim.scenario import Scenario

from vehicle_sim import ending

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: vehicle_sim's exit code when the drive ended in a collision.
EXIT_COLLISION = ending.EXIT_COLLISION
#: Fault actions after which a node publishes nothing more.
SILENCING = ('hang', 'kill', 'died')
#: With a process per node in lockstep the simulator holds for this wall time at each fault's
#: time (vehicle_sim hold_at_s), once that sample is answered, and acc-run lands the fault in
#: the hold (run_launch.FAULT_SIGNAL_AFTER_S) [s].
FAULT_HOLD_S = 0.5
#: The controllers on the supervised command path: the supervisor answers for them if they die.
CONTROLLERS = ('acc_outer', 'adaptive_inner')


class RunParts:
    """The state of one drive, explicit: what ``Run.__init__`` sets and what the drive and its
    reports fill in.  acc-run's parts are plain functions over it (``run_wiring``: what each
    node is given; ``run_launch``: starting, watching, stopping the graph; ``run_summary``:
    reports, recording, verdict, summary), so the type checker follows every use of every
    field (mixins sharing state through a ``__getattr__`` once hid them from it)."""

    # -- what the drive is (Run.__init__) -----------------------------------------------------
    args: argparse.Namespace
    scenario: Scenario
    out: Path
    record: bool
    graph: tuple[NodeSpec, ...]        # the drive's nodes
    specs: tuple[NodeSpec, ...]        # and the recorder, when recording
    wiring: dict[str, dict[str, Any]]  # the supervised graph's own parameters
    node_params: dict[str, dict[str, Any]]
    n_messages: int                    # per-sample messages expected of each topic
    key_file: Path | None
    message_key: Any                   # acc_common.trust.MessageKey, or None unauthenticated
    lease: Any                         # acc_common.bus's lease of the drive's domain
    # -- what happens during it -----------------------------------------------------------------
    pending_faults: list[Any]          # the scenario's faults not yet injected
    injected: list[dict[str, Any]]
    monitor: Any                       # acc_bringup.monitor.RunMonitor, once running
    interrupted: bool
    killed: list[str]
    dead: dict[str, dict[str, Any]]
    node_exit: dict[str, int | None]
    # -- what the nodes and the simulator said --------------------------------------------------
    published_by: dict[str, dict[str, int]]
    faults: dict[str, dict[str, int]]
    parameter_changes: dict[str, dict[str, list]]
    errors: list[str]
    warnings: list[str]
    wall_time_s: float | None
    machine: dict[str, Any] | None     # the cores during the drive: its own, others', stolen
    sim_collision: dict | None
    sim_stats: dict[str, Any]
    recorded: dict[str, int] | None
    recorder_error: str | None
    sim_ended: str | None
    live_served: dict[str, int] | None  # --live: what the live view served per topic
    node_latency: dict[str, dict]      # each node's latency per output topic (its report)
    metrics: dict[str, Any]            # the summary (metrics.json), once concluded
    series_data: dict[str, Any]        # the drive's series, once concluded
    _clock_sub: Any                    # in one process: the monitor's /clock subscription
    _close_fault_follower: Any         # with a process per node: stops the fault thread
