"""A child process's lifetime bound to its parent's (no ROS: the sweep's pool workers use it
too)."""

from __future__ import annotations

import signal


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
