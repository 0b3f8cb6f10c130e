"""What the parts of acc-run share: exit codes, the fault vocabulary, a node's process setup."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import argparse
    from collections import Counter
    from pathlib import Path
    from typing import Sequence

    from acc_bringup.graph import NodeSpec
    from vehicle_sim.scenario import Scenario

from vehicle_sim import ending

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: vehicle_sim's exit code when the drive ended in a collision.
EXIT_COLLISION = ending.EXIT_COLLISION
#: Fault actions after which a node publishes nothing more.
SILENCING = ('hang', 'kill', 'died')
#: The controllers on the supervised command path: the supervisor answers for them if they die.
CONTROLLERS = ('acc_outer', 'adaptive_inner')


class RunParts:
    """The base of the parts of :class:`acc_bringup.run.Run`: the state of a drive they share
    (set by ``Run.__init__`` and during the drive), and the methods each part takes from
    another, declared here with their types so the type checker follows every use (it once
    saw through a ``__getattr__`` to ``Any``)."""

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
    sim_collision: dict | None
    sim_stats: dict[str, Any]
    recorded: dict[str, int] | None
    recorder_error: str | None
    sim_ended: str | None
    live_served: dict[str, int] | None  # --live: what the live view served per topic
    node_latency: dict[str, dict]      # each node's latency per output topic (its report)

    if TYPE_CHECKING:  # the methods one part takes from another (defined in that part)
        def _conclude(self) -> int: ...
        def _count_published(self, node: str, counts: dict[str, int]) -> None: ...
        def _note_faults(self, node: str, faults: dict[str, int]) -> None: ...
        def _note_sim_end(self, collision: dict | None, stats: dict) -> None: ...
        def _published_counts(self, folder: Path, exclude: str) -> Counter: ...
        def _read_reports(self, folder: Path) -> None: ...
        def _outputs(self, names: Sequence[str]) -> set[str]: ...
        def expected_topics(self, hung: Sequence[str] = ()) -> tuple[str, ...]: ...
        @property
        def planned_hangs(self) -> tuple[str, ...]: ...
        @property
        def hung(self) -> tuple[str, ...]: ...
        @property
        def silenced(self) -> list[str]: ...
