"""The one ``main`` of the tensegrity_live nodes: rclpy context, executor, exit codes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, cast

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node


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
    rclpy.init(args=args)
    node: ClosableNode | None = None
    try:
        node = make_node()
        executor = SingleThreadedExecutor()
        executor.add_node(cast(Node, node))
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f"{name}: bad parameter: {exc}", flush=True)
        raise SystemExit(2) from exc
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM arrived while the node was starting: rclpy is shut down, a clean exit
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
