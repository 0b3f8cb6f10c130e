"""Helpers of the node tests: a private rclpy context per test, and waiting on conditions."""

from __future__ import annotations

import contextlib
import time
from typing import Callable, Iterator

import rclpy
from rclpy.context import Context

from acc_common.runtime import make_executor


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
