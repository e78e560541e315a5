"""The one ``main`` of the tensegrity_live nodes: rclpy context, signals, executor, exit codes.

The stop flag, executor and short-step spin are tensegrity_common's (see there), so the node
stops within ``SPIN_STEP_S`` of SIGINT/SIGTERM at any moment, start-up included.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, cast

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from tensegrity_common import (
    exit_now,
    init_without_signal_handlers,
    install_stop_handlers,
    make_executor,
    spin_until_stopped,
)


class ClosableNode(Protocol):
    """A node with helper resources (a sampler node, a server) released by ``close``."""

    def close(self) -> None:
        """Release what the node holds besides itself."""
        ...

    def destroy_node(self) -> None:
        """Destroy the ROS node."""
        ...


def run(
    name: str,
    make_node: Callable[[], ClosableNode],
    args: list[str] | None = None,
    events: bool = True,
) -> None:
    """Create the node and spin it until SIGINT/SIGTERM; a bad parameter exits with status 2.

    ``events=False``: ``SingleThreadedExecutor`` (a node with guard conditions).
    """
    stop = install_stop_handlers()
    init_without_signal_handlers(args)
    node: ClosableNode | None = None
    executor = make_executor(events=events)
    try:
        node = make_node()
        executor.add_node(cast(Node, node))
        spin_until_stopped(executor, stop)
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
    exit_now(0)
