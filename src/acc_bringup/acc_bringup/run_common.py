"""What the parts of acc-run share: exit codes, the fault vocabulary, a node's process setup."""

from __future__ import annotations

import signal
from typing import TYPE_CHECKING, Any

from vehicle_sim import ending

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: vehicle_sim's exit code when the drive ended in a collision.
EXIT_COLLISION = ending.EXIT_COLLISION
#: Fault actions after which a node publishes nothing more.
SILENCING = ('hang', 'kill', 'died')
#: The controllers on the supervised command path: the supervisor answers for them if they die.
CONTROLLERS = ('acc_outer', 'adaptive_inner')


def die_with_parent(parent_pid: int | None = None) -> None:
    """In a node's process, before it runs: SIGTERM when acc-run dies, however it dies (Linux
    ``PR_SET_PDEATHSIG``), so that no node outlives a killed acc-run and drives on.  With
    ``parent_pid``, also when the parent is gone already (it died while this process was
    still starting, before the death signal was asked for: a sweep's pool worker)."""
    import ctypes
    import os
    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    if parent_pid is not None and os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGTERM)


class RunParts:
    """The base of the parts of :class:`acc_bringup.run.Run`: the state they share (set by
    ``Run.__init__``), declared for the type checker."""

    errors: list[str]
    warnings: list[str]
    wall_time_s: float | None
    sim_collision: dict | None
    recorded: dict[str, int] | None
    recorder_error: str | None
    sim_ended: str | None

    if TYPE_CHECKING:  # the rest of the drive's state and the other parts' methods
        def __getattr__(self, name: str) -> Any: ...
