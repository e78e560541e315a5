"""The BLE link in a process of its own: keep-alives that the ROS node's load cannot hold up.

`MotorBusProcess` has `MotorBus`'s API; the `MotorBus` (bleak, its asyncio loop, the keep-alives)
runs in a child process started with `python -m tensegrity_driver.bus_process`, in a session of
its own, its loop thread at a real-time priority (`realtime_priority`, SCHED_RR). Why (measured
on a loaded 2-core host, CPU pressure ~70 %): in the node's process the BLE loop shares the GIL
with the rclpy executor (MultiThreadedExecutor: Python work on several threads for every /clock
message); its loop stalled up to 0.65 s, no keep-alive left and every strut's firmware watchdog
stopped its motor at once. Made real-time there, it still stalled 0.65 s: the executor's thread
waited 628 ms for a CPU while holding the GIL. In a child at normal priority the loop, runnable,
still waited up to 1.0 s for a CPU; in a child at SCHED_RR no stall exceeded 0.1 s in 300 drives.

Safety: the child commands every strut to 0 and exits when the node's process dies (its end of
the pipe closes), and stops every running strut when the node stops talking to it for
`lease_timeout` wall seconds (a hung or frozen node; the node pings every `PING_PERIOD_S`), which
it reports as a link loss. The lease is 3 s by default: a node alive but starved of CPU went
silent for 1.01 s under load (the drive itself goes on unharmed meanwhile: its end is on the
clock, the keep-alives are here); a hung node leaves the motors running at most that long. When the child itself dies or hangs, its keep-alives stop and the
struts' firmware watchdog stops the motors (the strut safety contract); the node sees a dead
child at once (its pipe closes) and fails the drive; a hung one fails its calls (time-outs), so
the drive's final stop is not confirmed and the drive fails too.

Messages (pickled over a socketpair): node -> child ("config", ...) once, ("call", id, method,
args), ("ping",), ("close",); child -> node ("ready"|"state", statuses) (a change),
("status", statuses) (checked every STATE_PERIOD_S, sent when it differs from the last sent:
at once for a link's state or speed, at most every COUNTERS_PERIOD_S when only counters moved),
("telemetry", index, bytes), ("lost", index, reason), ("reply", id, ok, value), and
("batch", [messages]): what the child's sender found queued together, in order, in one send
(the struts' telemetry arrives together). One pipe each way keeps a state update ahead of the
reply that follows it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any

from tensegrity_driver.ble_link import (
    VERIFY_TIMEOUT_S,
    LinkState,
    LinkTiming,
    MotorBus,
    StrutStatus,
    StrutWriteError,
)
from tensegrity_driver.strut_protocol import StrutConfig

LOG = logging.getLogger("tensegrity_driver.bus_process")
PING_PERIOD_S = 0.1  # s between two pings of the node (the child's lease)
STATE_PERIOD_S = 0.1  # s between two status snapshots the child checks (sent when changed)
COUNTERS_PERIOD_S = 1.0  # s: a snapshot whose only news is counters goes out at most this often
SEND_BATCH = 64  # messages the child's sender puts into one send at most
START_TIMEOUT_S = 20.0  # s the child may take to import bleak and start its loop
IPC_MARGIN_S = 2.0  # s a call may take on top of the bus's own timeout (a loaded machine)
SELF_STALL_S = 0.25  # s between two turns of the child's own loop that mean it did not run
TELEMETRY_BACKLOG = 1000  # telemetry messages the child queues for a node that does not read


DEFAULT_TIMING = LinkTiming()


class BusProcessError(RuntimeError):
    """The BLE link process is gone or did not answer."""


class MotorBusProcess:
    """`MotorBus` served from a child process (same public API, thread-safe, blocking)."""

    def __init__(
        self,
        struts: Sequence[StrutConfig],
        timing: LinkTiming = DEFAULT_TIMING,
        on_state: Callable[[], None] | None = None,
        on_telemetry: Callable[[int, bytes], None] | None = None,
        on_link_lost: Callable[[int, str], None] | None = None,
        lease_timeout: float = 3.0,
        realtime_priority: int = 10,
    ) -> None:
        if lease_timeout <= PING_PERIOD_S:
            raise ValueError(f"lease_timeout must be > {PING_PERIOD_S} s, got {lease_timeout}")
        self.configs = list(struts)
        self.timing = timing
        self.lease_timeout = lease_timeout
        self.realtime_priority = realtime_priority
        self._on_state = on_state or (lambda: None)
        self._on_telemetry = on_telemetry or (lambda i, b: None)
        self._on_link_lost = on_link_lost or (lambda i, r: None)
        self._status = [
            StrutStatus(c.name, LinkState.DISCONNECTED, c.address, 0, 0, 0, 0, 0, "starting")
            for c in self.configs
        ]
        self._process: subprocess.Popen[bytes] | None = None
        self._conn: Connection | None = None
        self._send_lock = threading.Lock()
        self._pending: dict[int, Future[Any]] = {}
        self._pending_lock = threading.Lock()
        self._next_id = 0
        self._ready = threading.Event()
        self._closed = threading.Event()
        self._closing = False  # close() asked the child to exit
        self._gone = ""  # why the child is gone ("" while it runs)
        self._threads: list[threading.Thread] = []

    @property
    def pid(self) -> int | None:
        """The child's process id (None before start)."""
        return None if self._process is None else self._process.pid

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the child and its bus; return once its loop runs."""
        if self._process is not None:
            return
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)  # as this process finds us
        self._process = subprocess.Popen(
            [sys.executable, "-m", "tensegrity_driver.bus_process", str(theirs.fileno())],
            pass_fds=(theirs.fileno(),),
            env=env,
            start_new_session=True,  # its own scheduling group, and no terminal signals
        )
        theirs.close()
        self._conn = Connection(ours.detach())
        self._send(
            ("config", self.configs, self.timing, self.lease_timeout, self.realtime_priority)
        )
        for target, name in ((self._read, "bus-proc-read"), (self._ping, "bus-proc-ping")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        if not self._ready.wait(START_TIMEOUT_S) or self._gone:
            self.close()
            raise BusProcessError(f"BLE link process did not start: {self._gone or 'timeout'}")
        LOG.info("BLE link process pid %d", self._process.pid)

    def close(self, timeout: float = 3.0) -> None:
        """Ask the child to stop every strut, disconnect and exit; kill it if it does not."""
        process = self._process
        if process is None or self._closed.is_set():
            return
        self._closing = True  # from now on the child's exit is the one asked for, not a loss
        with contextlib.suppress(Exception):
            self._send(("close",))
        try:
            process.wait(timeout + 2.0)
        except subprocess.TimeoutExpired:
            LOG.error("BLE link process did not exit; killing it")
            process.kill()
            process.wait(2.0)
        self._closed.set()
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()
        for thread in self._threads:
            thread.join(1.0)

    # ------------------------------------------------------------ node side of the pipe
    def _send(self, msg: tuple[Any, ...]) -> None:
        conn = self._conn
        if conn is None:
            raise BusProcessError("BLE link process is not running")
        with self._send_lock:
            conn.send(msg)

    def _ping(self) -> None:
        while not self._closed.wait(PING_PERIOD_S):
            try:
                self._send(("ping",))
            except Exception:
                return

    def _read(self) -> None:
        conn = self._conn
        assert conn is not None
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            for one in msg[1] if msg[0] == "batch" else (msg,):
                self._handle(one)
        self._child_gone()

    def _handle(self, msg: tuple[Any, ...]) -> None:
        """One message of the child (on the reader thread)."""
        kind = msg[0]
        try:
            if kind in ("ready", "state", "status"):
                self._status = msg[1]
                if kind == "ready":
                    self._ready.set()
                if kind != "status":  # a change (a "status" only refreshes the counters)
                    self._on_state()
            elif kind == "telemetry":
                self._on_telemetry(msg[1], msg[2])
            elif kind == "lost":
                self._on_link_lost(msg[1], msg[2])
            elif kind == "reply":
                with self._pending_lock:
                    future = self._pending.pop(msg[1], None)
                if future is not None:
                    if msg[2]:
                        future.set_result(msg[3])
                    else:
                        future.set_exception(msg[3])
        except Exception:
            LOG.exception("BLE link process message %r failed", kind)

    def _child_gone(self) -> None:
        code = None if self._process is None else self._process.poll()
        self._gone = "exited" if code is None else f"exited with code {code}"
        self._ready.set()  # a start() waiting for it learns it is gone
        error = BusProcessError(f"BLE link process {self._gone}")
        with self._pending_lock:
            pending, self._pending = self._pending, {}
        for future in pending.values():
            future.set_exception(error)
        self._status = [
            replace(s, state=LinkState.DISCONNECTED, confirmed=None, last_error=str(error))
            for s in self._status
        ]
        if self._closing:
            self._closed.set()
        elif not self._closed.is_set():
            self._closed.set()
            LOG.error("%s: its struts' firmware watchdog stops them", error)
            self._on_state()
            try:
                self._on_link_lost(-1, f"{error} (the struts' firmware watchdog stops them)")
            except Exception:
                LOG.exception("on_link_lost callback failed")

    def _call(self, method: str, timeout: float, *args: Any) -> Any:
        if self._closed.is_set():
            raise BusProcessError(f"BLE link process {self._gone or 'closed'}")
        future: Future[Any] = Future()
        with self._pending_lock:
            self._next_id += 1
            call_id = self._next_id
            self._pending[call_id] = future
        try:
            self._send(("call", call_id, method, args))
            return future.result(timeout + IPC_MARGIN_S)
        finally:
            with self._pending_lock:
                self._pending.pop(call_id, None)

    # ------------------------------------------------------------ MotorBus API
    def status(self) -> list[StrutStatus]:
        """Per-strut link snapshot (the child's, STATE_PERIOD_S late at most; counters 1 s)."""
        return list(self._status)

    def all_connected(self) -> bool:
        """True when every strut is connected."""
        status = self._status
        return bool(status) and all(s.state == LinkState.CONNECTED for s in status)

    def link_summary(self) -> str:
        """E.g. "strut_2: DISCONNECTED (not found in scan)"."""
        return ", ".join(
            f"{s.name}: {s.state.name}" + (f" ({s.last_error})" if s.last_error else "")
            for s in self._status
            if s.state != LinkState.CONNECTED
        )

    def _write_call(self, method: str, speeds: list[Any]) -> list[int]:
        try:
            result: list[int] = self._call(method, self.timing.write_timeout * 3, speeds)
        except StrutWriteError:
            raise
        except Exception as exc:  # the child is gone or did not answer: nothing was confirmed
            raise StrutWriteError(f"{method} not confirmed: {exc!r}") from exc
        return result

    def start_drive(self, speeds: Sequence[int]) -> list[int]:
        """See `MotorBus.start_drive`."""
        return self._write_call("start_drive", list(speeds))

    def command(self, speeds: Sequence[int | None]) -> list[int]:
        """See `MotorBus.command`."""
        return self._write_call("command", list(speeds))

    def stop_all(self, timeout: float | None = None) -> dict[str, str]:
        """See `MotorBus.stop_all`; every strut counts as not stopped when the child is gone."""
        wait = timeout or self.timing.write_timeout * 3
        try:
            result: dict[str, str] = self._call("stop_all", wait, wait)
        except Exception as exc:
            return {c.name: f"stop not confirmed: {exc!r}" for c in self.configs}
        return result

    def verify_running(self, timeout: float = VERIFY_TIMEOUT_S) -> dict[str, str]:
        """See `MotorBus.verify_running` (nothing learned when the child does not answer)."""
        try:
            result: dict[str, str] = self._call("verify_running", timeout + 1.0, timeout)
        except Exception as exc:
            LOG.warning("running check failed: %r", exc)
            return {}
        return result


# ---------------------------------------------------------------- the child
class _Child:
    """The child's side: one MotorBus, a reader of the node's messages, one sender."""

    METHODS = ("start_drive", "command", "stop_all", "verify_running")

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self.out: queue.Queue[tuple[Any, ...] | None] = queue.Queue()
        self.telemetry_queued = 0
        self.bus: MotorBus | None = None
        self.last_heard = time.monotonic()
        self.lease_stopped = False
        self.sent: list[StrutStatus] = []  # the last snapshot posted to the node
        self.sent_at = -COUNTERS_PERIOD_S

    def post(self, msg: tuple[Any, ...]) -> None:
        """Queue a message for the node (never blocks the BLE loop)."""
        if msg[0] in ("ready", "state", "status"):
            self.sent, self.sent_at = msg[1], time.monotonic()  # the node's snapshot, next
        if msg[0] == "telemetry":
            if self.telemetry_queued >= TELEMETRY_BACKLOG:
                return  # the node does not read: telemetry is the one thing worth dropping
            self.telemetry_queued += 1
        self.out.put(msg)

    def sender(self) -> None:
        """Send the queued messages in order; what is queued together goes in one send."""
        done = False
        while not done:
            batch: list[tuple[Any, ...]] = []
            msg = self.out.get()
            while msg is not None:
                batch.append(msg)
                if len(batch) >= SEND_BATCH:
                    break
                try:
                    msg = self.out.get_nowait()
                except queue.Empty:
                    break
            done = msg is None
            self.telemetry_queued -= sum(1 for m in batch if m[0] == "telemetry")
            if batch:
                try:
                    self.conn.send(batch[0] if len(batch) == 1 else ("batch", batch))
                except OSError:
                    return

    def post_state(self, kind: str = "state") -> None:
        if self.bus is not None:
            self.post((kind, self.bus.status()))

    def serve(self, call_id: int, method: str, args: tuple[Any, ...]) -> None:
        bus = self.bus
        assert bus is not None and method in self.METHODS
        try:
            value = getattr(bus, method)(*args)
        except Exception as exc:
            err = (
                exc if isinstance(exc, (StrutWriteError, RuntimeError)) else RuntimeError(repr(exc))
            )
            self.post(("reply", call_id, False, err))
        else:
            self.post(("reply", call_id, True, value))

    def run(self) -> int:
        kind, configs, timing, lease, priority = self.conn.recv()
        assert kind == "config"
        threading.Thread(target=self.sender, name="bus-proc-send", daemon=True).start()
        bus = MotorBus(
            configs,
            timing,
            on_state=self.post_state,
            on_telemetry=lambda i, data: self.post(("telemetry", i, data)),
            on_link_lost=lambda i, reason: self.post(("lost", i, reason)),
            realtime_priority=priority,
        )
        self.bus = bus
        bus.start()
        self.post(("ready", bus.status()))
        pool = ThreadPoolExecutor(4, thread_name_prefix="bus-proc-call")
        last_state = last_turn = time.monotonic()
        reason = "closed by the node"
        try:
            while True:
                if self.conn.poll(STATE_PERIOD_S / 2):
                    try:
                        msg = self.conn.recv()
                    except (EOFError, OSError):
                        reason = "the node's process is gone"
                        break
                    self.last_heard = time.monotonic()
                    self.lease_stopped = False
                    if msg[0] == "close":
                        break
                    if msg[0] == "call":
                        pool.submit(self.serve, msg[1], msg[2], msg[3])
                now = time.monotonic()
                if now - last_turn > SELF_STALL_S:
                    # This process did not run either (frozen with its node, or a host that ran
                    # nobody): the node's silence is no evidence; its lease starts again.
                    self.last_heard = now
                last_turn = now
                silent = now - self.last_heard
                running = any(s.speed > 0 for s in bus.status())
                if silent > lease and running and not self.lease_stopped:
                    self.lease_stopped = True
                    self.lease_expired(silent)
                if now - last_state >= STATE_PERIOD_S:
                    last_state = now
                    status = bus.status()
                    if status != self.sent and (
                        not same_but_counters(status, self.sent)
                        or now - self.sent_at >= COUNTERS_PERIOD_S
                    ):
                        self.post(("status", status))
        finally:
            if reason != "closed by the node":
                LOG.error("%s: stopping every strut", reason)
            bus.close()
            pool.shutdown(wait=False, cancel_futures=True)
            self.post_state()
            self.out.put(None)
        return 0

    def lease_expired(self, silent: float) -> None:
        assert self.bus is not None
        reason = (
            f"the driver node did not answer its BLE link process for {silent:.2f} s "
            "(hung or starved of CPU): every strut commanded to 0"
        )
        LOG.error("%s", reason)
        failed = self.bus.stop_all()
        if failed:
            reason += f"; NOT confirmed at 0: {failed}"
        self.post(("lost", -1, reason))


def same_but_counters(a: Sequence[StrutStatus], b: Sequence[StrutStatus]) -> bool:
    """True when two snapshots differ at most in their counters (writes, keep-alives, ...)."""
    def rest(s: StrutStatus) -> tuple[Any, ...]:
        return (s.name, s.state, s.address, s.speed, s.last_error, s.confirmed, s.confirmed_by)

    return len(a) == len(b) and all(rest(x) == rest(y) for x, y in zip(a, b, strict=True))


def child_main(argv: list[str]) -> int:
    """Entry point of the child: `python -m tensegrity_driver.bus_process FD`."""
    logging.basicConfig(
        level=logging.INFO, format="[%(levelname)s] [%(created).9f] [%(name)s]: %(message)s"
    )
    return _Child(Connection(int(argv[0]))).run()


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1:]))
