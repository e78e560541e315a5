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

import contextlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, NoReturn, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

N = TypeVar("N", bound=Node)
CALLBACK_WAIT_S = 2.0  # at stop: longest wait for callbacks still running


def install_stop_handlers() -> threading.Event:
    """SIGINT and SIGTERM set the returned event (call before ``rclpy.init``)."""
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def exit_now(code: int) -> NoReturn:
    """End the process once the node is gone: flush stdio and logging, skip the teardown.

    Only for the very end of a node's ``main``: every file the node wrote is closed by then (the
    recorder's bag in ``on_stop``, the planner's checkpoint after each trial).
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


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
    stop = install_stop_handlers()  # first: a signal from now on is a clean stop
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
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
        # Jazzy's Executor.shutdown never waits for running callbacks (it tests the flag it has
        # just set): wait here, so no service answer runs into the destroyed node ("cannot use
        # Destroyable because destruction was requested").
        tracker = getattr(executor, "_work_tracker", None)
        if tracker is not None:
            tracker.wait(CALLBACK_WAIT_S)
        node.destroy_node()
        rclpy.try_shutdown()
    code = 0
    if failed:
        code = 1
        if isinstance(failed[0], usage_errors):
            print(f"{name}: {failed[0]}", file=sys.stderr, flush=True)
            code = 2
    exit_now(code)
