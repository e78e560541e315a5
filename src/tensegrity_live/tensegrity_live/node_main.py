"""The one ``main`` of the tensegrity_live nodes: rclpy context, signals, executor, exit codes.

SIGINT/SIGTERM set a Python flag that a short-step spin checks (rclpy's own handlers are off:
they wake the executor and shut the context down one after the other, and an executor woken
between the two can wait forever), so the node stops within ``SPIN_STEP_S`` at any moment,
start-up included.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any, Protocol, cast

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

SPIN_STEP_S = 0.1  # the longest a stop request waits to be seen


class ClosableNode(Protocol):
    """A node with helper resources (a sampler node, a server) released by ``close``."""

    def close(self) -> None:
        """Release what the node holds besides itself."""
        ...

    def destroy_node(self) -> None:
        """Destroy the ROS node."""
        ...


def run(name: str, make_node: Callable[[], ClosableNode], args: list[str] | None = None) -> None:
    """Create the node and spin it until SIGINT/SIGTERM; a bad parameter exits with status 2."""
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node: ClosableNode | None = None
    executor = SingleThreadedExecutor()
    try:
        node = make_node()
        executor.add_node(cast(Node, node))
        while not stop.is_set():
            executor.spin_once(timeout_sec=SPIN_STEP_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f"{name}: configuration error: {exc}", flush=True)
        raise SystemExit(2) from exc
    finally:
        executor.shutdown()
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    # Nothing is left to release: skip the interpreter's teardown of the rendering modules (most
    # of viz_publisher's 1 s stop after a demo); stdio and logging are flushed first.
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
