"""The one ``main`` of the tensegrity_qd nodes (rclpy context, signals, executor, exit codes).

SIGINT and SIGTERM never interrupt a callback: the handler only asks to stop; the executor is
spun in short steps, so a stop lands between callbacks (never inside a bag write or a service
answer), then ``on_stop`` makes the node safe (planner: cancel the drive and record the trial
aborted; recorder: close the open bag as aborted) while the executor still spins, then the node
is destroyed and the context shut down. ``ExternalShutdownException`` (another party shut the
context down) takes the same path. A bad configuration (ValueError, e.g.
:class:`tensegrity_qd.io.ConfigurationError`) prints ``<name>: configuration error: ...`` and
exits with status 2 before anything moves.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

N = TypeVar("N", bound=Node)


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
    experiment, the replay's playback). Exit status: 0, 1 when ``work`` raised, 2 for a
    configuration error or one of ``usage_errors`` raised by ``work``.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        node = make_node()
    except ValueError as exc:
        print(f"{name}: configuration error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from exc
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    executor.add_node(node)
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
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if failed:
        error = failed[0]
        if isinstance(error, usage_errors):
            print(f"{name}: {error}", file=sys.stderr, flush=True)
            raise SystemExit(2)
        raise SystemExit(1)
