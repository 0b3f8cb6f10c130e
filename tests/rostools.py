"""Helpers of the node tests: a private rclpy context per test, and waiting on conditions."""

from __future__ import annotations

import contextlib
import time
from typing import Callable, Iterator

import rclpy
from rclpy.context import Context

from rclpy.parameter import Parameter

from acc_common.runtime import make_executor

#: A node built by a test's own harness, which publishes unsigned: the node is told so (a node
#: without a key_file runs unauthenticated only when told, acc_common.trust)
UNAUTHENTICATED = Parameter('unauthenticated', value=True)


@contextlib.contextmanager
def ros_context(executor: str = 'single', args: list[str] | None = None) -> Iterator[tuple]:
    """``(context, executor)`` of a fresh rclpy context, shut down on exit."""
    ctx = Context()
    rclpy.init(context=ctx, args=args)
    ex = make_executor(executor, context=ctx)
    try:
        yield ctx, ex
    finally:
        ex.shutdown()
        ctx.try_shutdown()


def spin_until(executor, condition: Callable[[], bool], timeout_s: float) -> bool:
    """Spin until ``condition()`` holds or ``timeout_s`` of wall time passed; returns it."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True


class Outsider:
    """An rclpy node in a context of its own, spun on a thread of its own: a process on the
    same domain that is not part of the graph.  Build the node's endpoints between
    ``__init__`` and :meth:`start`; :meth:`close` stops and destroys it all."""

    def __init__(self, name: str) -> None:
        import threading
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = make_executor('single', context=self.ctx)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)

    def start(self) -> None:
        self.executor.add_node(self.node)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()
