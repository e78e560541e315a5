"""The strut safety contract and honest link state, without ROS: simulated struts + MotorBus."""

from __future__ import annotations

import asyncio
import time

import pytest
from harness import wait_until

from tensegrity_driver.ble_link import Confirmation, LinkState, LinkTiming, MotorBus
from tensegrity_driver.strut_protocol import build_struts
from tensegrity_sim.ble_struts import COMMAND_UUID, StrutSpec, default_struts

pytestmark = pytest.mark.timeout(60)
NAMES = ["strut_1", "strut_2", "strut_3"]
FAST = LinkTiming(
    scan_timeout=0.8,
    connect_timeout=2.0,
    backoff_initial=0.1,
    backoff_max=0.3,
    name_scan_window=0.5,
)


def make_bus(overrides=None, timing=FAST):
    return MotorBus(build_struts(NAMES, {}, overrides or {}), timing)


def test_firmware_watchdog_stops_a_motor_without_keepalives(lab_factory):
    from bleak import BleakClient, BleakScanner

    rec = lab_factory([StrutSpec("TQD-W", "C0:FF:EE:00:00:0A", watchdog_timeout=0.5)])
    lab = rec.lab

    async def run() -> tuple[float, float]:
        dev = await BleakScanner.find_device_by_name("TQD-W", timeout=3.0)
        assert dev is not None
        async with BleakClient(dev) as client:
            # Keep-alives (the same speed again) hold the motor for 3 timeouts ...
            await client.write_gatt_char(COMMAND_UUID, b"120", response=True)
            for _ in range(15):
                await asyncio.sleep(0.1)
                await client.write_gatt_char(COMMAND_UUID, b"120", response=True)
            held = lab.speed("TQD-W")
            # ... and their absence stops it after the timeout.
            t0 = time.monotonic()
            while lab.speed("TQD-W") != 0 and time.monotonic() - t0 < 3.0:
                await asyncio.sleep(0.01)
            return held, time.monotonic() - t0

    held, stopped_after = asyncio.run(run())
    assert held == 120
    assert lab.watchdog_trips("TQD-W") == 1
    assert 0.4 < stopped_after < 0.5 + 0.3, stopped_after
    assert rec.calls[-1] == (0, 0)


def test_keepalives_hold_a_drive_and_stop_with_the_bus(lab_factory):
    lab = lab_factory().lab
    bus = make_bus()
    bus.start()
    try:
        assert wait_until(bus.all_connected, 10.0)
        bus.start_drive([100, 110, 120])
        time.sleep(1.6)  # > 3 watchdog timeouts
        assert [lab.speed(n) for n in lab.names] == [100, 110, 120]
        assert all(lab.watchdog_trips(n) == 0 for n in lab.names)
        status = bus.status()
        assert all(s.keepalives >= 5 for s in status), [s.keepalives for s in status]
        # confirmed: acknowledged writes, then the struts' own telemetry
        assert [s.confirmed for s in status] == [100, 110, 120]
        assert {s.confirmed_by for s in status} <= {Confirmation.ACK, Confirmation.TELEMETRY}
        assert bus.stop_all() == {}
        time.sleep(0.3)
        assert all(s.keepalives == k.keepalives for s, k in zip(bus.status(), status, strict=True))
    finally:
        bus.close()
    assert [lab.speed(n) for n in lab.names] == [0, 0, 0]


def test_stop_with_an_unreachable_strut_names_it(lab_factory):
    lab_factory(absent=("TQD-Strut-3",))
    bus = make_bus()
    bus.start()
    try:
        assert wait_until(
            lambda: [s.state for s in bus.status()][:2] == [LinkState.CONNECTED] * 2, 10.0
        )
        failed = bus.stop_all()
        assert list(failed) == ["strut_3"]
        assert "unreachable" in failed["strut_3"] and "not found" in failed["strut_3"]
        assert [s.confirmed for s in bus.status()][:2] == [0, 0]
        assert bus.status()[2].confirmed is None
    finally:
        bus.close()


def test_a_strut_whose_telemetry_contradicts_the_drive_stops_it(lab_factory):
    """Acknowledged but not applied (the strut's own report says 0): a fault, all stopped."""
    lab = lab_factory().lab
    lost: list[tuple[int, str]] = []
    bus = MotorBus(build_struts(NAMES, {}, {}), FAST, on_link_lost=lambda i, r: lost.append((i, r)))
    bus.start()
    try:
        assert wait_until(bus.all_connected, 10.0)
        lab.set_ignore_writes("TQD-Strut-2", True)  # acknowledged, not applied (motor stays 0)
        bus.start_drive([50, 60, 70])
        assert [s.confirmed for s in bus.status()] == [50, 60, 70]  # the acknowledgements
        assert wait_until(lambda: bool(lost), 3.0)
        assert lost[0][0] == 1 and "reports its motor stopped while commanded 60" in lost[0][1]
        assert wait_until(lambda: [lab.speed(n) for n in lab.names] == [0, 0, 0], 2.0)
        s = bus.status()
        assert [x.speed for x in s] == [0, 0, 0]
        assert s[1].confirmed == 0  # the stop was acknowledged (and the motor never ran)
    finally:
        lab.set_ignore_writes("TQD-Strut-2", False)
        bus.close()


def test_look_alike_is_refused_by_name_and_an_address_pins_the_strut(lab_factory):
    specs = default_struts()
    look_alike = StrutSpec("TQD-Strut-2", "C0:FF:EE:00:00:22")
    lab = lab_factory([*specs, look_alike]).lab
    bus = make_bus()
    bus.start()
    try:
        assert wait_until(
            lambda: (
                "ambiguous" in bus.status()[1].last_error
                and [s.state for s in bus.status()][::2] == [LinkState.CONNECTED] * 2
            ),
            10.0,
        ), bus.link_summary()
        error = bus.status()[1].last_error
        assert "C0:FF:EE:00:00:02" in error and "C0:FF:EE:00:00:22" in error
        assert "struts.strut_2.address" in error
        assert not lab.connected("TQD-Strut-2") and not lab.connected("C0:FF:EE:00:00:22")
        assert not bus.all_connected()
    finally:
        bus.close()
    pinned = make_bus({"strut_2": {"address": "C0:FF:EE:00:00:22"}})
    pinned.start()
    try:
        assert wait_until(pinned.all_connected, 10.0), pinned.link_summary()
        assert pinned.status()[1].address == "C0:FF:EE:00:00:22"
        assert lab.connected("C0:FF:EE:00:00:22") and not lab.connected("C0:FF:EE:00:00:02")
        pinned.command([None, 33, None])
        assert lab.speed("C0:FF:EE:00:00:22") == 33 and lab.speed("C0:FF:EE:00:00:02") == 0
    finally:
        pinned.close()


def test_by_name_the_chosen_address_is_kept_for_reconnects(lab_factory, caplog):
    lab = lab_factory().lab
    bus = make_bus()
    bus.start()
    try:
        with caplog.at_level("INFO", logger="tensegrity_driver.ble_link"):
            assert wait_until(bus.all_connected, 10.0)
        assert "found at C0:FF:EE:00:00:02; pinned" in caplog.text
        lab.set_absent("TQD-Strut-2", True)
        assert wait_until(lambda: not bus.all_connected(), 3.0)
        assert "C0:FF:EE:00:00:02" in bus.status()[1].address
        lab.set_absent("TQD-Strut-2", False)
        assert wait_until(bus.all_connected, 10.0)
    finally:
        bus.close()


def test_a_missing_system_bus_is_waited_for_quietly_then_used(tmp_path, monkeypatch, caplog):
    """Before the simulated lab's bus exists: one clear "waiting" line, no scan-failure noise."""
    import logging
    import shutil

    from tensegrity_sim.ble_struts import BleStrutLab
    from tensegrity_sim.dbus_bus import DbusDaemon

    if shutil.which("dbus-daemon") is None:
        pytest.skip("dbus-daemon missing (apt-get install dbus)")
    sock = tmp_path / "bus.sock"
    address = f"unix:path={sock}"
    monkeypatch.setenv("DBUS_SYSTEM_BUS_ADDRESS", address)
    caplog.set_level(logging.INFO, logger="tensegrity_driver.ble_link")
    bus = make_bus()
    bus.start()
    daemon = lab = None
    try:
        assert wait_until(lambda: "waiting for the D-Bus system bus" in bus.link_summary(), 5.0)
        time.sleep(1.5)  # several retries (backoff 0.1 s) while the bus is missing
        warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
        waiting = [m for m in warnings if "waiting for the D-Bus system bus" in m]
        assert len(waiting) == 1, warnings  # rate-limited: one line, not one per retry
        assert address in waiting[0], waiting
        assert not [m for m in warnings if "scan failed" in m or "not connected" in m], warnings
        assert f"strut_1: DISCONNECTED (waiting for the D-Bus system bus at {address}" in (
            bus.link_summary()
        )
        daemon = DbusDaemon(sock)
        daemon.start()
        lab = BleStrutLab(default_struts(), address, lambda i, s: None)
        lab.start()
        assert wait_until(bus.all_connected, 15.0), bus.link_summary()
        assert any("is up" in r.getMessage() for r in caplog.records), caplog.text
    finally:
        bus.close()
        if lab is not None:
            lab.stop()
        if daemon is not None:
            daemon.stop()
