"""ROS-free BLE link layer of the motor driver: one bleak connection per strut on an asyncio loop.

`MotorBus` runs its own asyncio loop in a background thread. A supervisor task scans for every
strut that is not connected (one scan for all of them), connects with a timeout, and retries with
exponential backoff. Writes to one strut are serialised (one in flight per strut), so the D-Bus
socket never fills. When a link drops, every other strut is commanded to 0 from inside the loop
(no ROS round trip), `on_link_lost` is called, and the supervisor reconnects; on every (re)connect
the strut is first commanded to 0 because its motor state is unknown.

Safety contract (README): while a strut's commanded speed is nonzero, its speed is written again
every `keepalive_period` (the keep-alive that feeds the firmware watchdog), so a dead driver leaves
the robot running for at most the firmware's `watchdog_timeout`. Every strut keeps two speeds: the
commanded one (the driver's intent) and the confirmed one (an acknowledged write, or the speed the
strut's telemetry reports; unknown after a drop or an unacknowledged write).

Pinning: a configured address wins. A strut configured by name is scanned for at least
`name_scan_window` seconds; two devices advertising its name refuse the connect (set the address),
and the address chosen is logged and kept for every reconnect of this session.

The public methods are thread-safe and blocking (they wait on the loop with a timeout).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import os
import threading
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from bleak import BleakClient, BleakScanner
from bleak.backends.characteristic import BleakGATTCharacteristic
from bleak.backends.device import BLEDevice
from bleak.backends.scanner import AdvertisementData

from tensegrity_driver.strut_protocol import (
    StrutConfig,
    effective_speed,
    encode_speed,
    kick_plan,
    parse_telemetry,
)

LOG = logging.getLogger("tensegrity_driver.ble_link")
TELEMETRY_GRACE_S = 0.5  # s a telemetry report may lag a new command before it contradicts it
SERVICE_UNKNOWN = "org.freedesktop.DBus.Error.ServiceUnknown"  # no such name on the bus
BUS_WAIT_LOG_PERIOD_S = 10.0  # s between two "waiting for the D-Bus system bus" lines
DEFAULT_SYSTEM_BUS = "unix:path=/var/run/dbus/system_bus_socket"
VERIFY_TIMEOUT_S = 0.5  # s the end-of-drive check waits for a strut's telemetry read
T = TypeVar("T")


def system_bus_address() -> str:
    """The D-Bus system bus BlueZ is reached on (DBUS_SYSTEM_BUS_ADDRESS, else the default)."""
    return os.environ.get("DBUS_SYSTEM_BUS_ADDRESS") or DEFAULT_SYSTEM_BUS


class LinkState(enum.IntEnum):
    """Per-strut link state (values match tensegrity_msgs/MotorState LINK_*)."""

    DISCONNECTED = 0
    CONNECTING = 1
    CONNECTED = 2


class StrutWriteError(RuntimeError):
    """A command could not be written to a strut."""


@dataclass(frozen=True)
class LinkTiming:
    """Scan/connect/write timeouts and the reconnect backoff, in seconds."""

    scan_timeout: float = 5.0
    connect_timeout: float = 5.0
    write_timeout: float = 1.0
    backoff_initial: float = 0.5
    backoff_max: float = 5.0
    keepalive_period: float = 0.1  # s between keep-alive writes while a motor runs (0 = off)
    name_scan_window: float = 1.0  # s a by-name scan keeps listening for look-alikes


class Confirmation(enum.IntEnum):
    """Where a strut's confirmed speed comes from (values match MotorState CONFIRMED_*)."""

    NONE = 0  # unknown: never confirmed, link down, or an unacknowledged write since
    ACK = 1  # the strut acknowledged the write of this speed (GATT write request)
    TELEMETRY = 2  # the strut's own telemetry reported this speed


@dataclass
class StrutStatus:
    """Snapshot of one strut's link for state/diagnostics."""

    name: str
    state: LinkState
    address: str
    speed: int  # commanded: the last speed the driver wrote (or is writing)
    writes: int
    write_errors: int
    connects: int
    drops: int
    last_error: str
    confirmed: int | None = None  # confirmed speed, None when unknown
    confirmed_by: Confirmation = Confirmation.NONE
    keepalives: int = 0


class _Link:
    def __init__(self, index: int, config: StrutConfig) -> None:
        self.index = index
        self.config = config
        self.state = LinkState.DISCONNECTED
        self.device: BLEDevice | None = None
        self.client: BleakClient | None = None
        self.command: BleakGATTCharacteristic | None = None
        self.telemetry: BleakGATTCharacteristic | None = None  # readable telemetry, if any
        self.lock = asyncio.Lock()
        self.speed = 0
        self.confirmed: int | None = None
        self.confirmed_by = Confirmation.NONE
        self.last_write = 0.0  # monotonic time of the last successful write
        self.last_sent = 0.0  # monotonic time the last write was sent (the keep-alive clock)
        self.keepalive_due = False  # a keep-alive is waiting for the link (one at a time)
        self.last_change = 0.0  # monotonic time the commanded speed last changed
        self.keepalives = 0
        self.pinned = config.address  # address in use: configured, or chosen by the first scan
        self.generation = 0
        self.writes = 0
        self.write_errors = 0
        self.connects = 0
        self.drops = 0
        self.last_error = ""


class MotorBus:
    """All strut links, served from an asyncio loop in a background thread."""

    def __init__(
        self,
        struts: Sequence[StrutConfig],
        timing: LinkTiming = LinkTiming(),
        on_state: Callable[[], None] | None = None,
        on_telemetry: Callable[[int, bytes], None] | None = None,
        on_link_lost: Callable[[int, str], None] | None = None,
        realtime_priority: int = 0,
    ) -> None:
        self.configs = list(struts)
        self.timing = timing
        self.realtime_priority = realtime_priority
        self._on_state = on_state or (lambda: None)
        self._on_telemetry = on_telemetry or (lambda i, b: None)
        self._on_link_lost = on_link_lost or (lambda i, r: None)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._links: list[_Link] = []
        self._wake: asyncio.Event | None = None
        self._closing = False
        self._started = threading.Event()
        self._supervisor: asyncio.Task[None] | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._bus_missing = False  # the last scan found no D-Bus system bus to talk to
        self._bus_wait_logged = -BUS_WAIT_LOG_PERIOD_S

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the loop thread and the connect supervisor."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="motor-bus", daemon=True)
        self._thread.start()
        if not self._started.wait(5.0):
            raise RuntimeError("motor bus loop did not start")

    def _run(self) -> None:
        if self.realtime_priority > 0:
            self._raise_priority()
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        self._links = [_Link(i, c) for i, c in enumerate(self.configs)]
        self._wake = asyncio.Event()
        self._supervisor = loop.create_task(self._supervise())
        if self.timing.keepalive_period > 0:
            self._tasks.add(loop.create_task(self._keepalive_loop()))
        loop.call_soon(self._started.set)
        try:
            loop.run_forever()
        finally:
            pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for task in pending:
                task.cancel()
            with contextlib.suppress(Exception):
                loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
                loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    def _raise_priority(self) -> None:
        """Run this loop's thread SCHED_RR at `realtime_priority` (where the OS permits it).

        The keep-alives must leave every keep-alive period however busy the host is: under the
        fair scheduler a runnable thread waited 0.5-1.0 s for a CPU on a loaded machine (2 cores,
        CPU pressure ~70 %), long enough for every strut's firmware watchdog to trip. The loop
        uses ~1 % of a core, so a real-time priority costs the rest nothing.
        """
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(self.realtime_priority))
        except (OSError, AttributeError) as exc:
            LOG.warning(
                "BLE loop stays at normal priority (SCHED_RR %d refused: %s; grant CAP_SYS_NICE "
                "or an rtprio limit): on a loaded host its keep-alives may come late",
                self.realtime_priority,
                exc,
            )
        else:
            LOG.info("BLE loop runs SCHED_RR priority %d", self.realtime_priority)

    def close(self, timeout: float = 3.0) -> None:
        """Command every connected strut to 0, disconnect all, stop the loop."""
        loop = self._loop
        if loop is None or self._thread is None:
            return
        if loop.is_running():
            with contextlib.suppress(Exception):
                self._submit(self._close(), timeout)
            loop.call_soon_threadsafe(loop.stop)
        self._thread.join(timeout)
        self._thread = None

    async def _close(self) -> None:
        with contextlib.suppress(Exception):
            await self._stop_all()
        self._closing = True
        if self._supervisor is not None:
            self._supervisor.cancel()
        for task in list(self._tasks):
            task.cancel()
        clients = [link.client for link in self._links if link.client is not None]
        for link in self._links:
            link.client = None
            link.command = None
            link.telemetry = None
            link.state = LinkState.DISCONNECTED
        await asyncio.gather(
            *(asyncio.wait_for(c.disconnect(), 2.0) for c in clients), return_exceptions=True
        )

    # ------------------------------------------------------------ thread-safe API
    def _submit(self, coro: Coroutine[Any, Any, T], timeout: float) -> T:
        loop = self._loop
        if loop is None or not loop.is_running():
            coro.close()
            raise RuntimeError("motor bus is not running")
        if threading.current_thread() is self._thread:
            coro.close()
            raise RuntimeError("blocking MotorBus call from its own loop")
        return asyncio.run_coroutine_threadsafe(coro, loop).result(timeout)

    def status(self) -> list[StrutStatus]:
        """Per-strut link snapshot (a slightly stale read is fine)."""
        return [
            StrutStatus(
                link.config.name,
                link.state,
                link.device.address if link.device is not None else link.pinned,
                link.speed,
                link.writes,
                link.write_errors,
                link.connects,
                link.drops,
                link.last_error,
                link.confirmed,
                link.confirmed_by,
                link.keepalives,
            )
            for link in self._links
        ]

    def all_connected(self) -> bool:
        """True when every strut is connected."""
        return bool(self._links) and all(link.state == LinkState.CONNECTED for link in self._links)

    def link_summary(self) -> str:
        """E.g. "strut_2: DISCONNECTED (not found in scan)"."""
        return ", ".join(
            f"{link.config.name}: {link.state.name}"
            + (f" ({link.last_error})" if link.last_error else "")
            for link in self._links
            if link.state != LinkState.CONNECTED
        )

    def start_drive(self, speeds: Sequence[int]) -> list[int]:
        """Start every motor (kick where configured); return once all acknowledged.

        Returns the speeds applied after the minimum-effective-speed mapping. Raises
        StrutWriteError (after commanding every strut to 0) when any write fails.
        """
        return self._submit(self._start_drive(list(speeds)), self.timing.write_timeout * 3)

    def command(self, speeds: Sequence[int | None]) -> list[int]:
        """Write speeds (None = leave that strut alone); no kick. Raises StrutWriteError."""
        return self._submit(self._command(list(speeds)), self.timing.write_timeout * 3)

    def stop_all(self, timeout: float | None = None) -> dict[str, str]:
        """Command 0 to every strut; return {name: reason} of those that did not acknowledge it.

        A strut that is not connected is unreachable and counts as not stopped (its firmware
        watchdog is what stops it); an empty result means every strut acknowledged its 0.
        """
        return self._submit(self._stop_all(), timeout or self.timing.write_timeout * 3)

    def verify_running(self, timeout: float = VERIFY_TIMEOUT_S) -> dict[str, str]:
        """Ask every strut that should run whether it does; return {name: reason} of those stopped.

        Reads each running strut's telemetry characteristic (where it is readable and a speed
        field is configured). The answer comes after every notification the strut sent before it,
        so a watchdog stop or reset during a drive is seen even when this host was too busy to
        handle the notifications in time. A strut without readable telemetry, or one that does
        not answer within `timeout`, is not reported (nothing confirmed either way).
        """
        try:
            return self._submit(self._verify_running(timeout), timeout + 1.0)
        except Exception as exc:  # the loop is gone or overloaded: nothing learned
            LOG.warning("running check failed: %r", exc)
            return {}

    # ------------------------------------------------------------ in-loop
    def _spawn(self, coro: Coroutine[Any, Any, Any]) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _set_state(self, link: _Link, state: LinkState) -> None:
        if link.state != state:
            link.state = state
            self._on_state()

    async def _write(self, link: _Link, speed: int, keepalive: bool = False) -> None:
        """Write one speed to one strut (serialised per strut).

        A stop (0) is always a write request where the characteristic allows one, so that it is
        acknowledged. A keep-alive re-writes the current speed and leaves the kick logic alone.
        """
        payload = encode_speed(speed, link.config.encoding, link.config.terminator)
        async with link.lock:
            client, char = link.client, link.command
            if client is None or char is None or link.state != LinkState.CONNECTED:
                link.write_errors += 1
                reason = link.last_error or "not connected"
                raise StrutWriteError(f"{link.config.name} is not connected ({reason})")
            if keepalive and link.speed != speed:
                return  # a command changed the speed meanwhile: it fed the watchdog already
            if not keepalive:
                link.generation += 1
            response = link.config.write_with_response or (
                speed == 0 and "write" in char.properties
            )
            changed = link.speed != speed
            link.speed = speed  # commanded
            if changed:
                link.last_change = time.monotonic()
            if changed or not response:
                link.confirmed, link.confirmed_by = None, Confirmation.NONE
            if changed:
                self._on_state()
            link.last_sent = time.monotonic()
            try:
                await asyncio.wait_for(
                    client.write_gatt_char(char, payload, response=response),
                    self.timing.write_timeout,
                )
            except Exception as exc:
                link.write_errors += 1
                link.last_error = f"write failed: {exc!r}"
                raise StrutWriteError(f"{link.config.name}: write failed: {exc!r}") from exc
            link.writes += 1
            link.last_write = time.monotonic()
            if keepalive:
                link.keepalives += 1
            if response and link.confirmed_by != Confirmation.TELEMETRY:
                link.confirmed, link.confirmed_by = speed, Confirmation.ACK
                if changed:
                    self._on_state()

    def _motor_stopped_by_strut(self, link: _Link) -> None:
        """The strut reports 0 while it should run (its watchdog, a reset): stop the rest."""
        reason = (
            f"{link.config.name}: the strut reports its motor stopped while commanded "
            f"{link.speed} (firmware watchdog or reset)"
        )
        LOG.error("%s; stopping every strut", reason)
        self._spawn(self._stop_all())  # the 0 also re-arms a strut stopped by its watchdog
        try:
            self._on_link_lost(link.index, reason)
        except Exception:
            LOG.exception("on_link_lost callback failed")

    async def _keepalive_loop(self) -> None:
        """Feed every running strut's firmware watchdog while its motor runs.

        A keep-alive is due `keepalive_period` after the last write was *sent*, not after it was
        acknowledged: a slow acknowledgement (a loaded host, a busy radio) must not stretch the
        gaps the strut's watchdog sees to period + round trip. A keep-alive that falls due while a
        write is in flight queues behind it (one at a time), so the strut still gets one write
        after another and never an old speed after a new one.
        """
        period = self.timing.keepalive_period
        while not self._closing:
            now = time.monotonic()
            wait = period / 2
            for link in self._links:
                if link.speed <= 0 or link.state != LinkState.CONNECTED or link.keepalive_due:
                    continue
                due = link.last_sent + period - now
                if due <= 0:
                    link.keepalive_due = True
                    self._spawn(self._keepalive(link, link.speed))
                else:
                    wait = min(wait, due)
            await asyncio.sleep(max(wait, 0.005))

    async def _keepalive(self, link: _Link, speed: int) -> None:
        try:
            await self._write(link, speed, keepalive=True)
        except StrutWriteError as exc:
            LOG.error("keep-alive failed: %s; stopping every strut", exc)
            await self._stop_all()
            try:
                self._on_link_lost(link.index, f"{link.config.name}: keep-alive failed: {exc}")
            except Exception:
                LOG.exception("on_link_lost callback failed")
        finally:
            link.keepalive_due = False

    async def _verify_running(self, timeout: float) -> dict[str, str]:
        stopped: dict[str, str] = {}

        async def check(link: _Link) -> None:
            client, char = link.client, link.telemetry
            field_index = link.config.telemetry_speed_field
            if client is None or char is None or field_index < 0 or link.speed <= 0:
                return
            commanded = link.speed
            try:
                data = await asyncio.wait_for(client.read_gatt_char(char), timeout)
            except Exception as exc:
                LOG.warning("%s: telemetry read failed: %r", link.config.name, exc)
                return
            values = parse_telemetry(bytes(data))[1]
            if field_index < len(values) and values[field_index] == 0 and link.speed == commanded:
                link.confirmed, link.confirmed_by = 0, Confirmation.TELEMETRY
                stopped[link.config.name] = (
                    f"{link.config.name}: the strut reports its motor stopped while commanded "
                    f"{commanded} (firmware watchdog or reset)"
                )

        await asyncio.gather(*(check(link) for link in self._links))
        return stopped

    async def _stop_all(self) -> dict[str, str]:
        failed: dict[str, str] = {}
        targets = []
        for link in self._links:
            if link.client is None or link.state != LinkState.CONNECTED:
                link.speed = 0  # the intent; unconfirmed: its firmware watchdog must stop it
                link.confirmed, link.confirmed_by = None, Confirmation.NONE
                failed[link.config.name] = "unreachable: " + (link.last_error or "not connected")
            else:
                targets.append(link)
        results = await asyncio.gather(
            *(self._write(link, 0) for link in targets), return_exceptions=True
        )
        for link, r in zip(targets, results, strict=True):
            if isinstance(r, BaseException):
                failed[link.config.name] = str(r)
            elif link.confirmed != 0:
                failed[link.config.name] = (
                    f"its telemetry reports speed {link.confirmed}"
                    if link.confirmed_by == Confirmation.TELEMETRY
                    else "the stop was not acknowledged"
                )
        if failed:
            LOG.error("not confirmed at 0: %s", "; ".join(f"{k}: {v}" for k, v in failed.items()))
        return failed

    async def _all_or_stop(self, writes: list[Coroutine[Any, Any, None]]) -> None:
        results = await asyncio.gather(*writes, return_exceptions=True)
        errors = [r for r in results if isinstance(r, BaseException)]
        if errors:
            await self._stop_all()
            raise StrutWriteError("; ".join(str(e) for e in errors))

    async def _start_drive(self, speeds: list[int]) -> list[int]:
        applied = [
            effective_speed(s, link.config.min_effective_speed)
            for s, link in zip(speeds, self._links, strict=True)
        ]
        plans = [
            kick_plan(link.speed, target, link.config)
            for target, link in zip(applied, self._links, strict=True)
        ]
        await self._all_or_stop(
            [self._write(link, first) for link, (first, _) in zip(self._links, plans, strict=True)]
        )
        for link, target, (_, hold) in zip(self._links, applied, plans, strict=True):
            if hold > 0:
                self._spawn(self._finish_kick(link, target, hold, link.generation))
        return applied

    async def _finish_kick(self, link: _Link, target: int, hold: float, generation: int) -> None:
        await asyncio.sleep(hold)
        if link.generation != generation:
            return  # something else (a stop, a new command) was written meanwhile
        try:
            await self._write(link, target)
        except StrutWriteError as exc:
            LOG.error("kick end failed: %s", exc)
            await self._stop_all()

    async def _command(self, speeds: list[int | None]) -> list[int]:
        writes = []
        for link, s in zip(self._links, speeds, strict=True):
            if s is not None:
                writes.append(
                    self._write(link, effective_speed(s, link.config.min_effective_speed))
                )
        await self._all_or_stop(writes)
        return [link.speed for link in self._links]

    def _on_disconnected(self, link: _Link, client: BleakClient) -> None:
        if self._closing or link.client is not client:
            return
        link.client = None
        link.command = None
        link.telemetry = None
        link.confirmed, link.confirmed_by = None, Confirmation.NONE
        link.drops += 1
        link.last_error = "link dropped"
        self._set_state(link, LinkState.DISCONNECTED)
        LOG.warning("%s: link dropped; stopping every other strut", link.config.name)
        self._spawn(self._stop_all())
        try:
            self._on_link_lost(link.index, f"{link.config.name}: BLE link dropped")
        except Exception:
            LOG.exception("on_link_lost callback failed")
        assert self._wake is not None
        self._wake.set()

    def _waiting(self, links: list[_Link], what: str, detail: str) -> None:
        """Not a scan failure: the bus or BlueZ is not up yet; said now and then (a WARNING)."""
        for link in links:
            link.last_error = f"{what} ({detail})"
        now = time.monotonic()
        if now - self._bus_wait_logged >= BUS_WAIT_LOG_PERIOD_S:
            self._bus_wait_logged = now
            LOG.warning("%s (%s); retrying", what, detail)

    async def _scan(self, links: list[_Link]) -> None:
        """One scan for all missing struts; sets link.device for those found unambiguously.

        A pinned address (configured, or chosen earlier this session) matches only that device.
        A strut looked up by name needs exactly one device with that name during the scan, which
        lasts at least `name_scan_window` so that a look-alike has the time to show up.
        """
        seen: dict[int, dict[str, BLEDevice]] = {link.index: {} for link in links}
        for link in links:
            link.device = None
        done = asyncio.Event()
        started = time.monotonic()
        by_name = any(not link.pinned for link in links)

        def complete() -> bool:
            if not all(seen[link.index] for link in links):
                return False
            return not by_name or time.monotonic() - started >= self.timing.name_scan_window

        def detected(device: BLEDevice, adv: AdvertisementData) -> None:
            name = adv.local_name or device.name
            address = device.address.upper()
            for link in links:
                if link.pinned:
                    if address == link.pinned:
                        seen[link.index][address] = device
                elif name == link.config.ble_name:
                    seen[link.index][address] = device
            if complete():
                done.set()

        async def wait_complete() -> None:
            while not complete():
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(done.wait(), 0.05)
                done.clear()

        window = max(self.timing.scan_timeout, self.timing.name_scan_window if by_name else 0.0)
        try:
            async with BleakScanner(detection_callback=detected):
                self._bus_up()
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(wait_complete(), window)
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            # No bus (yet): BlueZ's D-Bus socket is missing or nobody listens on it, e.g. the
            # simulated lab is still starting. Not a scan failure: say so, now and then.
            self._bus_missing = True
            what = f"waiting for the D-Bus system bus at {system_bus_address()}"
            self._waiting(links, what, exc.strerror or type(exc).__name__)
            return
        except Exception as exc:
            if getattr(exc, "dbus_error", "") == SERVICE_UNKNOWN:
                # The bus is up but BlueZ (org.bluez) is not on it yet: bluetoothd starting, or
                # the simulated lab registering its struts (launch starts every node at once).
                what = f"waiting for BlueZ (org.bluez) on the D-Bus system bus at {system_bus_address()}"
                self._waiting(links, what, "ServiceUnknown")
                return
            for link in links:
                link.last_error = f"scan failed: {exc!r}"
            LOG.error("scan failed: %r", exc)
            return
        for link in links:
            found = seen[link.index]
            what = link.pinned or f"named {link.config.ble_name!r}"
            if not found:
                link.last_error = f"{what}: not found in a {window:g} s scan"
            elif len(found) > 1:
                link.last_error = (
                    f"ambiguous: {len(found)} devices {what} ({', '.join(sorted(found))}); "
                    f"refusing to connect: set struts.{link.config.name}.address"
                )
                LOG.error("%s: %s", link.config.name, link.last_error)
            else:
                ((address, device),) = found.items()
                link.device = device
                if not link.pinned:
                    LOG.info(
                        "%s: %r found at %s; pinned to that address for this session",
                        link.config.name,
                        link.config.ble_name,
                        address,
                    )
                    link.pinned = address

    def _bus_up(self) -> None:
        if self._bus_missing:
            self._bus_missing = False
            LOG.info("D-Bus system bus at %s is up; scanning", system_bus_address())

    async def _connect(self, link: _Link) -> None:
        assert link.device is not None
        cfg = link.config
        telemetry: BleakGATTCharacteristic | None = None

        def on_notify(_: BleakGATTCharacteristic, data: bytearray) -> None:
            if self._closing or link.client is None:
                return
            field_index = cfg.telemetry_speed_field
            if field_index >= 0:
                values = parse_telemetry(bytes(data))[1]
                if field_index < len(values) and 0 <= values[field_index] <= 255:
                    speed = int(values[field_index])
                    # A report that disagrees with a fresh command may predate it (in flight):
                    # it counts only once the command is TELEMETRY_GRACE_S old.
                    fresh = time.monotonic() - link.last_change < TELEMETRY_GRACE_S
                    if speed != link.speed and fresh:
                        pass
                    elif (speed, Confirmation.TELEMETRY) != (link.confirmed, link.confirmed_by):
                        link.confirmed, link.confirmed_by = speed, Confirmation.TELEMETRY
                        self._on_state()
                        if speed == 0 and link.speed > 0:
                            self._motor_stopped_by_strut(link)
            try:
                self._on_telemetry(link.index, bytes(data))
            except Exception as exc:
                if not self._closing:
                    LOG.error("telemetry callback failed: %r", exc)

        client = BleakClient(
            link.device,
            disconnected_callback=lambda c: self._on_disconnected(link, c),
            timeout=self.timing.connect_timeout,
        )
        try:
            await asyncio.wait_for(client.connect(), self.timing.connect_timeout)
            char = client.services.get_characteristic(cfg.command_uuid)
            if char is None:
                raise RuntimeError(f"no command characteristic {cfg.command_uuid}")
            if cfg.telemetry_uuid:
                tel = client.services.get_characteristic(cfg.telemetry_uuid)
                if tel is not None and ("notify" in tel.properties or "indicate" in tel.properties):
                    await asyncio.wait_for(
                        client.start_notify(tel, on_notify), self.timing.connect_timeout
                    )
                if tel is not None and "read" in tel.properties:
                    telemetry = tel
        except Exception as exc:
            link.last_error = f"connect failed: {exc!r}"
            LOG.warning("%s: connect failed: %r", cfg.name, exc)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.disconnect(), 2.0)
            return
        link.client = client
        link.command = char
        link.telemetry = telemetry
        link.connects += 1
        link.last_error = ""
        link.state = LinkState.CONNECTED
        try:
            await self._write(link, 0)  # motor state unknown after (re)connect: stop it
        except StrutWriteError as exc:
            LOG.error("%s: initial stop failed: %s", cfg.name, exc)
        link.speed = 0
        LOG.info(
            "%s: connected to %s%s",
            cfg.name,
            link.device.address,
            " (configured address)" if cfg.address else f" (by name {cfg.ble_name!r})",
        )
        self._on_state()

    async def _supervise(self) -> None:
        assert self._wake is not None
        backoff = self.timing.backoff_initial
        while not self._closing:
            missing = [link for link in self._links if link.state != LinkState.CONNECTED]
            if not missing:
                backoff = self.timing.backoff_initial
                await self._wake.wait()
                self._wake.clear()
                continue
            try:
                for link in missing:
                    self._set_state(link, LinkState.CONNECTING)
                t0 = time.monotonic()
                await self._scan(missing)
                found = [link for link in missing if link.device is not None]
                await asyncio.gather(*(self._connect(link) for link in found))
                LOG.debug("scan+connect round took %.3f s", time.monotonic() - t0)
            except asyncio.CancelledError:
                raise
            except Exception:
                LOG.exception("connect round failed")
            still = [link for link in missing if link.state != LinkState.CONNECTED]
            for link in still:
                self._set_state(link, LinkState.DISCONNECTED)
            if still and self._bus_missing:  # said (rate-limited) by the scan; retry soon
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), self.timing.backoff_initial)
                self._wake.clear()
            elif still:
                LOG.warning(
                    "not connected: %s; retrying in %.1f s",
                    ", ".join(f"{lk.config.name} ({lk.last_error})" for lk in still),
                    backoff,
                )
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), backoff)
                self._wake.clear()
                backoff = min(backoff * 2.0, self.timing.backoff_max)
