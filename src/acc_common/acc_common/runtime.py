"""Running a node as its own process: loopback DDS, executor choice, clean shutdown."""

from __future__ import annotations

import os
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.task import Future

from acc_common.config import ConfigError

EXECUTORS = ('events', 'single')


def ensure_loopback() -> None:
    """Keep DDS discovery on this host unless the user chose otherwise on purpose."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def make_executor(kind: str | None = None, context: rclpy.context.Context | None = None):
    """An executor by name: ``events`` (rclpy's EventsExecutor) or ``single``."""
    kind = kind or os.environ.get('ACC_EXECUTOR', 'events')
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'unknown executor {kind!r}; choose one of {EXECUTORS}')


def spin_until(executor, future: Future, slice_s: float = 0.2) -> None:
    """Spin until ``future`` is done or the context is shut down (Ctrl-C, SIGTERM).

    Spins in slices: rclpy 9's EventsExecutor neither returns from ``spin()`` nor from an
    unbounded ``spin_until_future_complete`` when the context is shut down (measured here), but
    a bounded call does.
    """
    while not future.done() and executor.context.ok():
        executor.spin_until_future_complete(future, timeout_sec=slice_s)


def run_node(factory: Callable[[], 'rclpy.node.Node'], args: Sequence[str] | None = None) -> int:
    """Init rclpy, build the node, spin until shutdown (Ctrl-C, SIGTERM or the node's wish).

    A node that ends by itself (the simulator, at the end of a drive) has a ``done`` future; the
    others spin until the context is shut down.  Returns the process exit code: the node's
    ``exit_code`` attribute if it has one, 0 after a clean shutdown, 2 when the node refused its
    configuration.
    """
    ensure_loopback()
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        try:
            node = factory()
        except (ConfigError, ParameterException) as err:
            print(f'[FATAL] refused configuration: {err}', file=sys.stderr)
            return 2
        executor = make_executor()
        executor.add_node(node)
        done = getattr(node, 'done', None) or Future()
        spin_until(executor, done)
        code = getattr(node, 'exit_code', 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = getattr(node, 'exit_code', 0) if node is not None else 0
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code
