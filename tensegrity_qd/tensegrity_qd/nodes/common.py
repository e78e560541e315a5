"""The one ``main`` of the tensegrity_qd nodes (rclpy context, signals, executor, exit codes).

SIGINT and SIGTERM never interrupt a callback: the handler only asks to stop; the executor is
spun in short steps, so a stop lands between callbacks (never inside a bag write or a service
answer), then ``on_stop`` makes the node safe (planner: cancel the drive and record the trial
aborted; recorder: close the open bag as aborted) while the executor still spins, then the node
is destroyed and the context shut down. ``ExternalShutdownException`` (another party shut the
context down) takes the same path. A bad configuration (ValueError, e.g.
:class:`tensegrity_qd.io.ConfigurationError`) prints ``<name>: configuration error: ...`` and
exits with status 2 before anything moves.

The handlers are Python flags installed before ``rclpy.init`` (rclpy's own handlers are off: they
shut the context down under the node, and their guard-condition wake races the shutdown, which
can leave a spinning executor waiting forever). Once the node is destroyed and the context shut
down, the process ends with :func:`exit_now`: the interpreter's teardown of a planner's heap
(scipy, scikit-learn, pyribs modules) took 2-4 s of a 3-5 s stop, with nothing left to release.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from tensegrity_common import (
    exit_now,
    init_without_signal_handlers,
    install_stop_handlers,
    make_executor,
    shutdown_executor,
)

N = TypeVar("N", bound=Node)
CALLBACK_WAIT_S = 2.0  # at stop: longest wait for callbacks still running


def run_node(
    name: str,
    make_node: Callable[[], N],
    args: list[str] | None = None,
    threads: int = 1,
    work: Callable[[N], None] | None = None,
    on_stop: Callable[[N], None] | None = None,
    usage_errors: tuple[type[BaseException], ...] = (),
    stop_timeout: float = 30.0,
) -> None:
    """Create the node, spin it until SIGINT/SIGTERM (or until ``work`` returns), clean up.

    ``work(node)`` runs on a thread of its own while the executor spins (the planner's
    experiment, the replay's playback). Nodes in the node's ``child_nodes`` (a fleet planner's
    robot clients) spin on the same executor. Exit status: 0, 1 when ``work`` raised, 2 for a
    configuration error or one of ``usage_errors`` raised by ``work``.
    """
    stop = install_stop_handlers()  # first: a signal from now on is a clean stop
    init_without_signal_handlers(args)
    try:
        node = make_node()
    except ValueError as exc:
        print(f"{name}: configuration error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from exc
    executor = make_executor(threads)
    executor.add_node(node)
    children: list[Node] = list(getattr(node, "child_nodes", ()))  # e.g. a fleet's robot clients
    for child in children:
        executor.add_node(child)
    failed: list[BaseException] = []

    def target() -> None:
        try:
            if work is not None:
                work(node)
        except Exception as exc:
            failed.append(exc)

    worker = threading.Thread(target=target, name=f"{name}-work", daemon=True)
    if work is not None:
        worker.start()
    stopping = False
    try:
        while work is None or worker.is_alive():
            if stop.is_set() and not stopping:
                stopping = True
                if on_stop is not None:
                    on_stop(node)
                if work is None:
                    break
                deadline = time.monotonic() + stop_timeout
            if stopping and work is not None and time.monotonic() > deadline:
                node.get_logger().error(f"{name}: work did not stop within {stop_timeout:.0f} s")
                break
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        if on_stop is not None and not stopping:
            on_stop(node)
    finally:
        shutdown_executor(executor, CALLBACK_WAIT_S)  # waits for callbacks still running
        for child in children:
            child.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()
    code = 0
    if failed:
        code = 1
        if isinstance(failed[0], usage_errors):
            print(f"{name}: {failed[0]}", file=sys.stderr, flush=True)
            code = 2
    exit_now(code)
