"""The process shell every Tensegrity QD node shares: stop flag, executor, short-step spin, exit.

SIGINT and SIGTERM only set a Python flag (:func:`install_stop_handlers`, before ``rclpy.init``
with ``SignalHandlerOptions.NO``): rclpy's own handlers wake the executor and shut the context
down one after the other, and an executor woken between the two waits forever (1 in 60 bare
rclpy spins hung here), and they shut the context down before a node has made its hardware safe.
:func:`spin_until_stopped` spins in steps of :data:`SPIN_STEP_S`, so a stop lands between
callbacks, at any moment, start-up included.

:func:`make_executor` gives rclpy's ``EventsExecutor`` (C++, in the Jazzy wheel as
``rclpy.experimental.events_executor``) for a single-threaded node: measured here it costs a
third of the CPU of ``SingleThreadedExecutor`` per message (a 1 kHz subscriber: 121 vs 351 us per
message), which is most of what a node of the accelerated graph spends. ``TQD_EXECUTOR=single``
in the environment selects ``SingleThreadedExecutor`` instead (to compare, or to rule the
experimental executor out when chasing a problem). A node whose callbacks block (the motor
driver's drive runs for the whole trial inside its action callback) asks for threads and gets a
``MultiThreadedExecutor``; what would wake that one often (``/clock`` under use_sim_time, timers)
goes to a :class:`SideSpinner` (a hidden helper node on the ``EventsExecutor``, its own thread;
:func:`relay_sim_clock` moves the node's ``/clock`` there): the ``MultiThreadedExecutor``
rebuilds its wait set in Python on every wake, and woken by every ``/clock`` it cost the motor
driver most of its CPU.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import os
import signal
import struct
import sys
import threading
from collections.abc import Callable
from typing import Any, NoReturn

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import ClockType
from rclpy.context import Context
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.service import Service
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg

SPIN_STEP_S = 0.1  # the longest a stop request waits to be seen
EXECUTOR_ENV = "TQD_EXECUTOR"  # "events" (default) or "single"
EXECUTOR_KINDS = ("events", "single")


def helper_node(owner: Node, role: str) -> Node:
    """A helper node in ``owner``'s process, named so that no remapping makes it collide.

    ``ros2 launch``'s ``name=`` (``--ros-args -r __node:=NAME``) renames every node of a process,
    so a helper created with a plain name would carry its owner's name (two ``/viz_publisher`` in
    ``ros2 node list``, rcl's "Publisher already registered" for rosout). The helper ignores the
    process's global arguments and is named ``_<owner>_<role>`` after the owner's actual name in
    its namespace: hidden (a leading ``_``: ``ros2 node list`` shows it with ``--all`` only),
    without parameter services or rosout (it only holds subscriptions).
    """
    return rclpy.create_node(
        f"_{owner.get_name()}_{role}",
        namespace=owner.get_namespace(),
        context=owner.context,
        use_global_arguments=False,
        start_parameter_services=False,
        enable_rosout=False,
    )


class SideSpinner:
    """A hidden helper node of ``owner`` (:func:`helper_node`) spun on a thread of its own.

    Its executor is :func:`make_executor`'s single-threaded one (``EventsExecutor`` by default:
    a message or a timer costs C++ dispatch and its Python callback, no wait-set rebuild), so a
    node that needs a ``MultiThreadedExecutor`` for a blocking callback can put what wakes often
    here: ``/clock`` (:func:`relay_sim_clock`) and periodic timers. The callbacks run on this
    thread, concurrently with the owner's: they must be thread-safe.

    A callback that raises ends the thread (logged on ``owner``'s logger, kept in :attr:`error`)
    and :meth:`ok` turns false: pass it as ``running`` to :func:`spin_until_stopped`, so the
    owner stops as it would have had the callback raised in its own executor (the relayed clock
    would otherwise stand still, and a drive waiting on it with it).
    """

    def __init__(self, owner: Node, role: str) -> None:
        self.node = helper_node(owner, role)
        self.executor = make_executor(context=owner.context)
        self.executor.add_node(self.node)
        self.error: BaseException | None = None
        self._logger = owner.get_logger()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=f"{role}-spin", daemon=True)

    def start(self) -> None:
        """Start spinning (once the helper's entities exist)."""
        self._thread.start()

    def ok(self) -> bool:
        """False once a callback of the helper raised (the thread has ended)."""
        return self.error is None

    def _spin(self) -> None:
        while not self._stop.is_set() and self.node.context.ok():
            try:
                self.executor.spin_once(timeout_sec=1.0)  # close() wakes it
            except (ExternalShutdownException, ShutdownException):
                return
            except Exception as exc:  # a callback raised: the owner must see it
                if self._stop.is_set() or not self.node.context.ok():
                    return  # at shutdown: nothing left to run
                self.error = exc
                self._logger.error(f"{self.node.get_name()} failed, its callbacks stopped: {exc!r}")
                return

    def close(self, timeout_sec: float = 2.0) -> None:
        """Stop the thread (after the callback it runs, if any), the executor and the node."""
        self._stop.set()
        with contextlib.suppress(Exception):  # the context may be gone already
            self.executor.wake()
        if self._thread.is_alive():
            self._thread.join(timeout_sec)
        shutdown_executor(self.executor, timeout_sec)
        with contextlib.suppress(Exception):  # the context may be gone already
            self.node.destroy_node()


CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)  # rclpy TimeSource's
_CLOCK_CDR = struct.Struct("<iI")  # rosgraph_msgs/Clock after the CDR header (little endian)
_CLOCK_CDR_BE = struct.Struct(">iI")  # ... from a big-endian writer (header 00 00)


def relay_sim_clock(owner: Node, relay: Node) -> None:
    """Drive ``owner``'s ROS clock from a ``/clock`` subscription of ``relay`` instead of its own.

    The same as rclpy's ``TimeSource`` (same topic, same QoS, each message handed to the node's
    ``TimeSource``: every clock attached to it set, their jump callbacks called, the time kept
    for a clock attached later), with the subscription on ``relay`` (a :class:`SideSpinner`'s
    node): ``owner``'s executor is no longer woken by ``/clock``. ``use_sim_time`` stays
    ``owner``'s parameter (read now, and followed when set at run time).
    """
    # rclpy keeps the node's TimeSource private; detached, it still turns its clocks' sim time
    # on and off with use_sim_time (its parameter callback stays) but subscribes nothing.
    time_source = owner._time_source
    time_source.detach_node()
    subscription: list[Any] = []

    def on_clock(raw: bytes) -> None:
        # TimeSource.clock_callback on the serialized message (CDR: 4-byte encapsulation
        # header, int32 sec, uint32 nanosec): no message object built per /clock
        sec, nanosec = (_CLOCK_CDR if raw[1] & 1 else _CLOCK_CDR_BE).unpack_from(raw, 4)
        now = Time(seconds=sec, nanoseconds=nanosec, clock_type=ClockType.ROS_TIME)
        time_source._last_time_set = now  # for a clock attached later, as rclpy keeps it
        for clock in time_source._associated_clocks:
            clock.set_ros_time_override(now)

    def follow(active: bool) -> None:
        if active and not subscription:
            subscription.append(
                relay.create_subscription(ClockMsg, "/clock", on_clock, CLOCK_QOS, raw=True)
            )
        elif not active and subscription:
            relay.destroy_subscription(subscription.pop())

    def on_parameters(parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == "use_sim_time" and parameter.type_ == Parameter.Type.BOOL:
                follow(bool(parameter.value))
        return SetParametersResult(successful=True)

    follow(bool(owner.get_parameter("use_sim_time").value))
    owner.add_on_set_parameters_callback(on_parameters)


def install_stop_handlers() -> threading.Event:
    """SIGINT and SIGTERM set the returned event (call before ``rclpy.init``)."""
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def executor_kind(env: dict[str, str] | None = None) -> str:
    """The single-threaded executor this process uses (``TQD_EXECUTOR``, default ``events``)."""
    kind = (os.environ if env is None else env).get(EXECUTOR_ENV, "events").strip() or "events"
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"{EXECUTOR_ENV}={kind!r}: expected one of {', '.join(EXECUTOR_KINDS)}")
    return kind


def make_executor(
    threads: int = 1, context: Context | None = None, events: bool = True
) -> Executor:
    """An executor for one node: ``MultiThreadedExecutor`` when ``threads > 1``, else events.

    ``events=False``: a node with guard conditions (the Jazzy ``EventsExecutor`` refuses them)
    gets ``SingleThreadedExecutor``.
    """
    if threads > 1:
        return MultiThreadedExecutor(num_threads=threads, context=context)
    if not events or executor_kind() == "single":
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental.events_executor import EventsExecutor

    return EventsExecutor(context=context)


def answer_coroutines(node: Node, service: Service) -> Service:
    """Let ``service``'s coroutine callback answer under every executor; returns ``service``.

    rclpy's Python executors await a coroutine service callback and send what it returns; the
    Jazzy ``EventsExecutor`` sends the callback's return value as it is (a coroutine: refused with
    ``TypeError`` and the request never answered). This wraps the service's ``send_response``:
    a coroutine is awaited in a task of the node's executor and its result sent then, so the
    callback may wait (for the stream, for a record) while the executor goes on spinning.
    """
    send = Service.send_response

    def send_response(result: Any, header: Any) -> None:
        if not inspect.iscoroutine(result):
            send(service, result, header)
            return

        async def finish() -> None:
            send(service, await result, header)

        executor = node.executor
        if executor is None:  # not spinning: nothing could await it
            result.close()
            raise RuntimeError(f"{service.srv_name}: a coroutine answer needs the node spinning")
        executor.create_task(finish)

    service.send_response = send_response  # type: ignore[method-assign]
    return service


def spin_until_stopped(
    executor: Executor,
    stop: threading.Event,
    running: Callable[[], bool] | None = None,
    step: float = SPIN_STEP_S,
) -> None:
    """Spin in ``step`` slices until ``stop`` is set (or ``running()`` turns false)."""
    while not stop.is_set() and (running is None or running()):
        executor.spin_once(timeout_sec=step)


def shutdown_executor(executor: Executor, timeout_sec: float = 2.0) -> None:
    """Shut the executor down, waiting up to ``timeout_sec`` for callbacks still running.

    Jazzy's ``Executor.shutdown`` never waits for running callbacks of a multi-threaded
    executor (it tests the flag it has just set): its work tracker is waited on here, so no
    service answer runs into a destroyed node.
    """
    executor.shutdown(timeout_sec=timeout_sec)
    tracker = getattr(executor, "_work_tracker", None)
    if tracker is not None:
        tracker.wait(timeout_sec)


def exit_now(code: int) -> NoReturn:
    """End the process once the node is gone: flush stdio and logging, skip the teardown.

    Only for the very end of a node's ``main``, when every file it wrote is closed: the
    interpreter's teardown of a heavy heap (scipy, scikit-learn, matplotlib) took seconds of a
    node's stop, with nothing left to release.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def init_without_signal_handlers(args: list[str] | None = None) -> None:
    """``rclpy.init`` with rclpy's signal handlers off (the stop flag replaces them)."""
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
