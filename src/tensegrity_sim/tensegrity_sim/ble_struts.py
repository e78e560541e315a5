"""Simulated BLE motor struts: a BlueZ-compatible D-Bus object tree that bleak's real BlueZ backend uses.

One asyncio loop in a background thread owns one dbus-fast connection to the (private) system bus,
owns the name `org.bluez` and exports:

- `/org/bluez/hci0` org.bluez.Adapter1 (central role, discovery methods);
- per strut `/org/bluez/hci0/dev_XX_..` org.bluez.Device1 (Connect/Disconnect);
- while connected, `<dev>/service000a` GattService1 with two characteristics:
  `char000b` (command: write, write-without-response, read) and
  `char000d` (telemetry: notify, read).

The firmware emulation decodes each command write ("ascii" decimal text or a single "byte", with an
optional terminator), ignores malformed payloads (logged, speed unchanged) and reports every decoded
speed through `on_speed(strut_index, speed)` from the lab's thread. Fault injection: absent struts,
peripheral-side link drops, ignored writes. Telemetry "speed,rpm" is notified periodically to
subscribed centrals. All public methods are thread-safe.

The strut safety contract (README, "Strut safety contract") is implemented here as a lab's
firmware must implement it: every valid command write (a repeated speed is the keep-alive) feeds a
watchdog, and the motor stops when no valid command arrived for `watchdog_timeout` seconds
(0 = a firmware without the watchdog); after such a stop the strut ignores nonzero commands until
it receives a 0 (re-arm), so a driver that hung and resumes never restarts a motor by a late
keep-alive; the motor stops when the link drops; when the central that
connected goes away (its D-Bus connection closes: the driver process died), the strut drops the
link, stops, and advertises again so a restarted driver can reclaim it.
"""

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any

from dbus_fast import BusType, DBusError, Message, MessageType, Variant
from dbus_fast.aio import MessageBus
from dbus_fast.annotations import (
    DBusBool,
    DBusBytes,
    DBusDict,
    DBusInt16,
    DBusObjectPath,
    DBusSignature,
    DBusStr,
    DBusUInt16,
)
from dbus_fast.constants import PropertyAccess
from dbus_fast.service import ServiceInterface, dbus_method, dbus_property

LOG = logging.getLogger(__name__)

# Defaults shared with tensegrity_driver.strut_protocol (a test checks they agree).
SERVICE_UUID = "7e5a0001-3c1b-4f6e-9a51-0d1a2b3c4d5e"
COMMAND_UUID = "7e5a0002-3c1b-4f6e-9a51-0d1a2b3c4d5e"
TELEMETRY_UUID = "7e5a0003-3c1b-4f6e-9a51-0d1a2b3c4d5e"

ADAPTER_PATH = "/org/bluez/hci0"
BLUEZ_NAME = "org.bluez"
MTU = 247
ADVERTISE_PERIOD_S = 0.1
WATCHDOG_TIMEOUT_S = 0.5  # the contract's default: motor off 0.5 s after the last valid command
WATCHDOG_POLL_S = 0.02
TELEMETRY_PERIOD_S = 0.1
RPM_PER_UNIT = 40.0  # telemetry rpm reported for a command unit (emulation only)

DBusStrList = Annotated[list[str], DBusSignature("as")]
DBusManufacturerData = Annotated[dict[int, Variant], DBusSignature("a{qv}")]


@dataclass(frozen=True)
class StrutSpec:
    """One simulated motor strut (a BLE peripheral)."""

    name: str
    address: str
    service_uuid: str = SERVICE_UUID
    command_uuid: str = COMMAND_UUID
    telemetry_uuid: str = TELEMETRY_UUID
    encoding: str = "ascii"
    terminator: str = ""
    watchdog_timeout: float = WATCHDOG_TIMEOUT_S  # s; 0 = firmware without the watchdog

    def __post_init__(self) -> None:
        if self.encoding not in ("ascii", "byte"):
            raise ValueError(f"strut {self.name!r}: encoding must be 'ascii' or 'byte'")
        if not (0.0 <= self.watchdog_timeout < 3600.0):
            raise ValueError(f"strut {self.name!r}: watchdog_timeout must be in [0, 3600) s")
        parts = self.address.split(":")
        if len(parts) != 6 or not all(len(p) == 2 for p in parts):
            raise ValueError(f"strut {self.name!r}: bad BLE address {self.address!r}")
        int(self.address.replace(":", ""), 16)


def default_struts(count: int = 3) -> list[StrutSpec]:
    """The lab's default struts: "TQD-Strut-1".. at C0:FF:EE:00:00:01..."""
    return [StrutSpec(f"TQD-Strut-{i}", f"C0:FF:EE:00:00:{i:02X}") for i in range(1, count + 1)]


def decode_command(payload: bytes, encoding: str, terminator: str = "") -> int | None:
    """Firmware emulation: the speed 0..255 a payload encodes, or None if it is malformed."""
    data = payload
    term = terminator.encode()
    if term:
        if not data.endswith(term):
            return None
        data = data[: -len(term)]
    if encoding == "byte":
        return data[0] if len(data) == 1 else None
    if not data or len(data) > 3 or not data.isdigit():
        return None
    value = int(data)
    return value if value <= 255 else None


def telemetry_text(speed: int) -> bytes:
    """Firmware emulation: the telemetry payload "speed,rpm" of a motor at `speed`."""
    return f"{speed},{speed * RPM_PER_UNIT:.0f}".encode()


class _Adapter(ServiceInterface):
    def __init__(self, lab: "BleStrutLab") -> None:
        super().__init__("org.bluez.Adapter1")
        self._lab = lab
        self.discovering = False

    @dbus_property(access=PropertyAccess.READ)
    def Address(self) -> DBusStr:  # noqa: N802
        return "00:AA:01:00:00:01"

    @dbus_property(access=PropertyAccess.READ)
    def AddressType(self) -> DBusStr:  # noqa: N802
        return "public"

    @dbus_property(access=PropertyAccess.READ)
    def Name(self) -> DBusStr:  # noqa: N802
        return "tqd-sim"

    @dbus_property(access=PropertyAccess.READ)
    def Alias(self) -> DBusStr:  # noqa: N802
        return "tqd-sim"

    @dbus_property(access=PropertyAccess.READ)
    def Powered(self) -> DBusBool:  # noqa: N802
        return True

    @dbus_property(access=PropertyAccess.READ)
    def Discoverable(self) -> DBusBool:  # noqa: N802
        return False

    @dbus_property(access=PropertyAccess.READ)
    def Pairable(self) -> DBusBool:  # noqa: N802
        return False

    @dbus_property(access=PropertyAccess.READ)
    def Discovering(self) -> DBusBool:  # noqa: N802
        return self.discovering

    @dbus_property(access=PropertyAccess.READ)
    def Roles(self) -> DBusStrList:  # noqa: N802
        return ["central", "peripheral"]

    @dbus_property(access=PropertyAccess.READ)
    def UUIDs(self) -> DBusStrList:  # noqa: N802
        return []

    @dbus_method()
    def SetDiscoveryFilter(self, properties: DBusDict) -> None:  # noqa: N802
        del properties

    @dbus_method()
    def GetDiscoveryFilters(self) -> DBusStrList:  # noqa: N802
        return ["UUIDs", "RSSI", "Transport", "DuplicateData"]

    @dbus_method()
    def StartDiscovery(self) -> None:  # noqa: N802
        self._lab._scanners += 1
        if not self.discovering:
            self.discovering = True
            self.emit_properties_changed({"Discovering": True})
        self._lab._advertise_now()

    @dbus_method()
    def StopDiscovery(self) -> None:  # noqa: N802
        self._lab._scanners = max(0, self._lab._scanners - 1)
        if self._lab._scanners == 0 and self.discovering:
            self.discovering = False
            self.emit_properties_changed({"Discovering": False})

    @dbus_method()
    def RemoveDevice(self, device: DBusObjectPath) -> None:  # noqa: N802
        del device


class _Device(ServiceInterface):
    def __init__(self, lab: "BleStrutLab", strut: "_Strut") -> None:
        super().__init__("org.bluez.Device1")
        self._lab = lab
        self._strut = strut
        self.connected = False
        self.services_resolved = False
        self.rssi = -60

    @dbus_property(access=PropertyAccess.READ)
    def Address(self) -> DBusStr:  # noqa: N802
        return self._strut.spec.address.upper()

    @dbus_property(access=PropertyAccess.READ)
    def AddressType(self) -> DBusStr:  # noqa: N802
        return "public"

    @dbus_property(access=PropertyAccess.READ)
    def Name(self) -> DBusStr:  # noqa: N802
        return self._strut.spec.name

    @dbus_property(access=PropertyAccess.READ)
    def Alias(self) -> DBusStr:  # noqa: N802
        return self._strut.spec.name

    @dbus_property(access=PropertyAccess.READ)
    def Adapter(self) -> DBusObjectPath:  # noqa: N802
        return ADAPTER_PATH

    @dbus_property(access=PropertyAccess.READ)
    def Connected(self) -> DBusBool:  # noqa: N802
        return self.connected

    @dbus_property(access=PropertyAccess.READ)
    def ServicesResolved(self) -> DBusBool:  # noqa: N802
        return self.services_resolved

    @dbus_property(access=PropertyAccess.READ)
    def Paired(self) -> DBusBool:  # noqa: N802
        return False

    @dbus_property(access=PropertyAccess.READ)
    def Bonded(self) -> DBusBool:  # noqa: N802
        return False

    @dbus_property(access=PropertyAccess.READ)
    def Trusted(self) -> DBusBool:  # noqa: N802
        return False

    @dbus_property(access=PropertyAccess.READ)
    def Blocked(self) -> DBusBool:  # noqa: N802
        return False

    @dbus_property(access=PropertyAccess.READ)
    def LegacyPairing(self) -> DBusBool:  # noqa: N802
        return False

    @dbus_property(access=PropertyAccess.READ)
    def RSSI(self) -> DBusInt16:  # noqa: N802
        return self.rssi

    @dbus_property(access=PropertyAccess.READ)
    def UUIDs(self) -> DBusStrList:  # noqa: N802
        return [self._strut.spec.service_uuid]

    @dbus_property(access=PropertyAccess.READ)
    def ManufacturerData(self) -> DBusManufacturerData:  # noqa: N802
        return {0xFFFF: Variant("ay", b"TQD")}

    @dbus_property(access=PropertyAccess.READ)
    def ServiceData(self) -> DBusDict:  # noqa: N802
        return {}

    @dbus_method()
    def Connect(self) -> None:  # noqa: N802
        strut = self._strut
        if strut.absent:
            raise DBusError("org.bluez.Error.Failed", "le-connection-abort-by-local")
        if not self.connected:
            self._lab._connect(strut)

    @dbus_method()
    def Disconnect(self) -> None:  # noqa: N802
        self._lab._disconnect(self._strut)

    @dbus_method()
    def Pair(self) -> None:  # noqa: N802
        raise DBusError("org.bluez.Error.NotSupported", "pairing not supported")

    @dbus_method()
    def CancelPairing(self) -> None:  # noqa: N802
        pass


class _GattService(ServiceInterface):
    def __init__(self, uuid: str, device_path: str) -> None:
        super().__init__("org.bluez.GattService1")
        self._uuid = uuid
        self._device_path = device_path

    @dbus_property(access=PropertyAccess.READ)
    def UUID(self) -> DBusStr:  # noqa: N802
        return self._uuid

    @dbus_property(access=PropertyAccess.READ)
    def Device(self) -> DBusObjectPath:  # noqa: N802
        return self._device_path

    @dbus_property(access=PropertyAccess.READ)
    def Primary(self) -> DBusBool:  # noqa: N802
        return True

    @dbus_property(access=PropertyAccess.READ)
    def Handle(self) -> DBusUInt16:  # noqa: N802
        return 0x000A


class _GattCharacteristic(ServiceInterface):
    def __init__(
        self,
        strut: "_Strut",
        uuid: str,
        service_path: str,
        flags: list[str],
        handle: int,
        on_write: Callable[[bytes], None] | None,
    ) -> None:
        super().__init__("org.bluez.GattCharacteristic1")
        self._strut = strut
        self._uuid = uuid
        self._service_path = service_path
        self._flags = flags
        self._handle = handle
        self._on_write = on_write
        self.notifying = False
        self.value = b""

    @dbus_property(access=PropertyAccess.READ)
    def UUID(self) -> DBusStr:  # noqa: N802
        return self._uuid

    @dbus_property(access=PropertyAccess.READ)
    def Service(self) -> DBusObjectPath:  # noqa: N802
        return self._service_path

    @dbus_property(access=PropertyAccess.READ)
    def Flags(self) -> DBusStrList:  # noqa: N802
        return self._flags

    @dbus_property(access=PropertyAccess.READ)
    def MTU(self) -> DBusUInt16:  # noqa: N802
        return MTU

    @dbus_property(access=PropertyAccess.READ)
    def Handle(self) -> DBusUInt16:  # noqa: N802
        return self._handle

    @dbus_property(access=PropertyAccess.READ)
    def Notifying(self) -> DBusBool:  # noqa: N802
        return self.notifying

    @dbus_property(access=PropertyAccess.READ)
    def Value(self) -> DBusBytes:  # noqa: N802
        return self.value

    @dbus_method()
    def ReadValue(self, options: DBusDict) -> DBusBytes:  # noqa: N802
        del options
        return self.value

    @dbus_method()
    def WriteValue(self, value: DBusBytes, options: DBusDict) -> None:  # noqa: N802
        if self._on_write is None:
            raise DBusError("org.bluez.Error.NotPermitted", "write not permitted")
        del options
        self._on_write(bytes(value))

    @dbus_method()
    def StartNotify(self) -> None:  # noqa: N802
        if "notify" not in self._flags:
            raise DBusError("org.bluez.Error.NotSupported", "notify not supported")
        if not self.notifying:
            self.notifying = True
            self.emit_properties_changed({"Notifying": True})

    @dbus_method()
    def StopNotify(self) -> None:  # noqa: N802
        if self.notifying:
            self.notifying = False
            self.emit_properties_changed({"Notifying": False})

    def notify(self, value: bytes) -> None:
        """Send a notification (PropertiesChanged of Value) when subscribed."""
        self.value = value
        if self.notifying:
            self.emit_properties_changed({"Value": value})


@dataclass
class _Strut:
    index: int
    spec: StrutSpec
    device_path: str
    device: _Device | None = None
    service: _GattService | None = None
    command: _GattCharacteristic | None = None
    telemetry: _GattCharacteristic | None = None
    absent: bool = False
    exported: bool = False
    ignore_writes: bool = False
    speed: int = 0
    writes: list[tuple[float, bytes]] = field(default_factory=list)
    malformed: int = 0
    last_command: float = 0.0  # monotonic time of the last valid command (watchdog feed)
    central: str = ""  # D-Bus unique name of the connected central ("" when none)
    watchdog_trips: int = 0
    tripped: bool = False  # stopped by the watchdog: nonzero commands ignored until a 0
    ignored_after_trip: int = 0
    central_losses: int = 0

    @property
    def service_path(self) -> str:
        return f"{self.device_path}/service000a"

    @property
    def command_path(self) -> str:
        return f"{self.service_path}/char000b"

    @property
    def telemetry_path(self) -> str:
        return f"{self.service_path}/char000d"


class BleStrutLab:
    """The simulated struts on a D-Bus bus, served from an asyncio loop in a background thread."""

    def __init__(
        self,
        struts: Sequence[StrutSpec],
        bus_address: str,
        on_speed: Callable[[int, int], None],
        telemetry_period: float = TELEMETRY_PERIOD_S,
    ) -> None:
        addresses = [s.address.upper() for s in struts]
        if len(set(addresses)) != len(addresses):
            raise ValueError(f"duplicate strut addresses: {addresses}")
        self._struts = [
            _Strut(i, spec, f"{ADAPTER_PATH}/dev_{spec.address.upper().replace(':', '_')}")
            for i, spec in enumerate(struts)
        ]
        # Look-alikes (two devices advertising one name) are allowed: the API takes a name (the
        # first strut with it) or an address.
        self._by_name: dict[str, _Strut] = {}
        for strut in self._struts:
            self._by_name.setdefault(strut.spec.name, strut)
            self._by_name[strut.spec.address.upper()] = strut
        self._by_path = {s.device_path: s for s in self._struts}
        self._bus_address = bus_address
        self._on_speed = on_speed
        self._telemetry_period = telemetry_period
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._bus: MessageBus | None = None
        self._adapter: _Adapter | None = None
        self._scanners = 0
        self._ready = threading.Event()
        self._stopped: asyncio.Event | None = None
        self._error: BaseException | None = None

    # ---------------------------------------------------------------- lifecycle
    def start(self, timeout: float = 10.0) -> None:
        """Connect to the bus, export the tree, own `org.bluez`; return once served."""
        if self._thread is not None:
            return
        self._ready.clear()
        self._thread = threading.Thread(target=self._run, name="ble-strut-lab", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout) or self._error is not None:
            err = self._error
            self.stop()
            raise RuntimeError(f"BLE strut lab did not start on {self._bus_address}: {err}")

    def stop(self) -> None:
        """Drop every link, release the bus and join the thread."""
        loop, thread = self._loop, self._thread
        if loop is not None and self._stopped is not None and loop.is_running():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._stopped.set)
        if thread is not None:
            thread.join(timeout=5.0)
        self._thread = None
        self._loop = None

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:
            self._error = exc
            LOG.exception("BLE strut lab failed")
        finally:
            self._ready.set()
            with contextlib.suppress(Exception):
                loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    async def _main(self) -> None:
        self._stopped = asyncio.Event()
        bus = await MessageBus(bus_address=self._bus_address, bus_type=BusType.SYSTEM).connect()
        self._bus = bus
        self._adapter = _Adapter(self)
        bus.export(ADAPTER_PATH, self._adapter)
        for strut in self._struts:
            strut.device = _Device(self, strut)
            if not strut.absent:
                self._export_device(strut)
        bus.add_message_handler(self._on_message)
        await bus.call(
            Message(
                destination="org.freedesktop.DBus",
                path="/org/freedesktop/DBus",
                interface="org.freedesktop.DBus",
                member="AddMatch",
                signature="s",
                body=[
                    "type='signal',sender='org.freedesktop.DBus',"
                    "interface='org.freedesktop.DBus',member='NameOwnerChanged'"
                ],
            )
        )
        await bus.request_name(BLUEZ_NAME)
        tasks = [
            asyncio.create_task(self._advertise_loop()),
            asyncio.create_task(self._telemetry_loop()),
            asyncio.create_task(self._watchdog_loop()),
        ]
        self._ready.set()
        stop_task = asyncio.create_task(self._stopped.wait())
        lost_task = asyncio.create_task(bus.wait_for_disconnect())  # type: ignore[no-untyped-call]
        await asyncio.wait([stop_task, lost_task], return_when=asyncio.FIRST_COMPLETED)
        if lost_task.done() and not stop_task.done():
            LOG.error("BLE strut lab lost its D-Bus connection: %s", lost_task.exception())
        for task in [*tasks, stop_task, lost_task]:
            task.cancel()
        for strut in self._struts:
            with contextlib.suppress(Exception):
                self._disconnect(strut)
        with contextlib.suppress(Exception):
            bus.disconnect()

    # ---------------------------------------------------------------- in-loop helpers
    def _export_device(self, strut: "_Strut") -> None:
        assert self._bus is not None and strut.device is not None
        if not strut.exported:
            self._bus.export(strut.device_path, strut.device)
            strut.exported = True

    def _unexport_device(self, strut: "_Strut") -> None:
        assert self._bus is not None
        if strut.exported:
            self._bus.unexport(strut.device_path)
            strut.exported = False

    def _connect(self, strut: "_Strut") -> None:
        assert self._bus is not None and strut.device is not None
        spec = strut.spec
        strut.service = _GattService(spec.service_uuid, strut.device_path)
        strut.command = _GattCharacteristic(
            strut,
            spec.command_uuid,
            strut.service_path,
            ["read", "write", "write-without-response"],
            0x000B,
            lambda payload: self._on_write(strut, payload),
        )
        strut.command.value = str(strut.speed).encode()
        strut.telemetry = _GattCharacteristic(
            strut, spec.telemetry_uuid, strut.service_path, ["read", "notify"], 0x000D, None
        )
        self._bus.export(strut.service_path, strut.service)
        self._bus.export(strut.command_path, strut.command)
        self._bus.export(strut.telemetry_path, strut.telemetry)
        strut.device.connected = True
        strut.device.emit_properties_changed({"Connected": True})
        strut.device.services_resolved = True
        strut.device.emit_properties_changed({"ServicesResolved": True})

    def _disconnect(self, strut: "_Strut") -> None:
        device = strut.device
        if device is None or self._bus is None:
            return
        if device.services_resolved:
            device.services_resolved = False
            device.emit_properties_changed({"ServicesResolved": False})
        if device.connected:
            device.connected = False
            device.emit_properties_changed({"Connected": False})
        for path in (strut.telemetry_path, strut.command_path, strut.service_path):
            self._bus.unexport(path)
        strut.service = strut.command = strut.telemetry = None
        strut.central = ""
        strut.tripped = False  # a new central starts from 0 anyway
        self._set_speed(strut, 0, "link dropped")  # contract: the motor stops with the link

    def _set_speed(self, strut: "_Strut", speed: int, reason: str = "") -> None:
        with self._lock:
            changed = strut.speed != speed
            strut.speed = speed
        if strut.command is not None:
            strut.command.value = str(speed).encode()
        if strut.telemetry is not None:  # a read returns the motor's state now
            strut.telemetry.value = telemetry_text(speed)
        if changed and reason:
            LOG.warning("strut %s: motor stopped (%s)", strut.spec.name, reason)
        try:
            self._on_speed(strut.index, speed)
        except Exception:
            LOG.exception("on_speed callback failed")

    def _on_message(self, msg: Message) -> bool:
        """Track which central connected each strut, and notice when it goes away."""
        if (
            msg.message_type == MessageType.METHOD_CALL
            and msg.interface == "org.bluez.Device1"
            and msg.member == "Connect"
        ):
            strut = self._by_path.get(msg.path or "")
            if strut is not None and msg.sender and not (strut.device and strut.device.connected):
                strut.central = msg.sender
        elif (
            msg.message_type == MessageType.SIGNAL
            and msg.member == "NameOwnerChanged"
            and msg.sender == "org.freedesktop.DBus"
        ):
            name, _old, new = msg.body
            if not new:
                for strut in self._struts:
                    if strut.central and strut.central == name:
                        LOG.warning(
                            "strut %s: central %s went away; dropping the link, advertising again",
                            strut.spec.name,
                            name,
                        )
                        strut.central_losses += 1
                        self._disconnect(strut)
        return False

    def _on_write(self, strut: "_Strut", payload: bytes) -> None:
        now = time.monotonic()
        with self._lock:
            strut.writes.append((now, payload))
        if strut.ignore_writes:
            return
        speed = decode_command(payload, strut.spec.encoding, strut.spec.terminator)
        if speed is None:
            strut.malformed += 1
            LOG.warning("strut %s: malformed command %r ignored", strut.spec.name, payload)
            return
        strut.last_command = now  # a valid command (a repeated speed too) feeds the watchdog
        if strut.tripped:
            if speed != 0:
                strut.ignored_after_trip += 1
                if strut.ignored_after_trip == 1:
                    LOG.warning(
                        "strut %s: ignoring speed %d after a watchdog stop until a 0 re-arms it",
                        strut.spec.name,
                        speed,
                    )
                return
            strut.tripped = False
            strut.ignored_after_trip = 0
        self._set_speed(strut, speed)

    def _starved(self, strut: "_Strut", now: float) -> bool:
        timeout = strut.spec.watchdog_timeout
        return timeout > 0 and strut.speed > 0 and now - strut.last_command > timeout

    async def _watchdog_loop(self) -> None:
        while True:
            await asyncio.sleep(WATCHDOG_POLL_S)
            if not any(self._starved(strut, time.monotonic()) for strut in self._struts):
                continue
            # Before a stop, read what reached the bus meanwhile: a real strut's MCU sees a
            # command when it arrives; this emulation shares its process (and the GIL) with the
            # physics and may have been held up while the keep-alive waited in its socket.
            for _ in range(3):
                await asyncio.sleep(0)
            now = time.monotonic()
            for strut in self._struts:
                if self._starved(strut, now):
                    strut.watchdog_trips += 1
                    strut.tripped = True
                    self._set_speed(
                        strut, 0, f"watchdog: no command for {now - strut.last_command:.2f} s"
                    )

    def _advertise_now(self) -> None:
        for strut in self._struts:
            if strut.exported and strut.device is not None and not strut.device.connected:
                dev = strut.device
                dev.rssi = -60 if dev.rssi != -60 else -61
                dev.emit_properties_changed({"RSSI": dev.rssi})

    async def _advertise_loop(self) -> None:
        while True:
            await asyncio.sleep(ADVERTISE_PERIOD_S)
            if self._adapter is not None and self._adapter.discovering:
                self._advertise_now()

    async def _telemetry_loop(self) -> None:
        if self._telemetry_period <= 0:
            return
        while True:
            await asyncio.sleep(self._telemetry_period)
            for strut in self._struts:
                tel = strut.telemetry
                if tel is not None and tel.notifying:
                    tel.notify(telemetry_text(strut.speed))

    # ---------------------------------------------------------------- thread-safe API
    def _strut(self, name: str) -> _Strut:
        """A strut by BLE name (the first with that name) or by address."""
        try:
            return self._by_name.get(name) or self._by_name[name.upper()]
        except KeyError:
            raise KeyError(f"no simulated strut named {name!r}") from None

    def _call(self, fn: Callable[[], Any], timeout: float = 5.0) -> Any:
        loop = self._loop
        if loop is None or not loop.is_running():
            raise RuntimeError("BLE strut lab is not running")
        if threading.current_thread() is self._thread:
            return fn()

        async def run() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), loop).result(timeout)

    def set_absent(self, name: str, absent: bool) -> None:
        """Absent: not advertised, cannot connect (drops the link if connected)."""
        strut = self._strut(name)
        strut.absent = absent
        if self._loop is None:
            return

        def apply() -> None:
            if absent:
                self._disconnect(strut)
                self._unexport_device(strut)
            else:
                self._export_device(strut)

        self._call(apply)

    def drop_link(self, name: str) -> None:
        """Peripheral-side disconnect (bleak sees its disconnected_callback)."""
        strut = self._strut(name)
        self._call(lambda: self._disconnect(strut))

    def set_ignore_writes(self, name: str, ignore: bool) -> None:
        """Writes are acknowledged but not applied."""
        self._strut(name).ignore_writes = ignore

    def notify_telemetry(self, name: str, text: str) -> None:
        """Send one telemetry notification, if a central subscribed."""
        strut = self._strut(name)

        def send() -> None:
            if strut.telemetry is not None:
                strut.telemetry.notify(text.encode())

        self._call(send)

    def writes(self, name: str) -> list[tuple[float, bytes]]:
        """Raw payloads received so far: (monotonic time, bytes)."""
        strut = self._strut(name)
        with self._lock:
            return list(strut.writes)

    def clear_writes(self, name: str | None = None) -> None:
        """Forget the write log (of one strut or all)."""
        with self._lock:
            for strut in self._struts if name is None else [self._strut(name)]:
                strut.writes.clear()

    def speed(self, name: str) -> int:
        """Current motor speed (last decoded command; 0 after a watchdog trip or link drop)."""
        strut = self._strut(name)
        with self._lock:
            return strut.speed

    def connected(self, name: str) -> bool:
        """True while a central holds the strut's link."""
        dev = self._strut(name).device
        return bool(dev is not None and dev.connected)

    def malformed(self, name: str) -> int:
        """How many malformed command payloads the firmware ignored."""
        return self._strut(name).malformed

    def watchdog_trips(self, name: str) -> int:
        """How often the watchdog stopped this strut's motor."""
        return self._strut(name).watchdog_trips

    def central_losses(self, name: str) -> int:
        """How often this strut's central went away while connected."""
        return self._strut(name).central_losses

    @property
    def names(self) -> list[str]:
        """BLE names in index order."""
        return [s.spec.name for s in self._struts]
