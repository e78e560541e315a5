"""The simulated BLE struts through bleak's real BlueZ backend (no ROS)."""

from __future__ import annotations

import asyncio
import time

import pytest
from bleak import BleakClient, BleakScanner

from tensegrity_sim.ble_struts import COMMAND_UUID, TELEMETRY_UUID, StrutSpec, default_struts

pytestmark = pytest.mark.timeout(60)


def test_scan_finds_all_three_struts(lab_factory):
    rec = lab_factory()

    async def scan():
        return await BleakScanner.discover(timeout=1.0)

    devices = asyncio.run(scan())
    found = {d.name: d.address for d in devices}
    assert found == {s.name: s.address for s in rec.specs}


def test_connect_write_both_types_read_and_notify(lab_factory):
    rec = lab_factory()
    lab = rec.lab

    async def run():
        dev = await BleakScanner.find_device_by_name("TQD-Strut-2", timeout=3.0)
        assert dev is not None
        async with BleakClient(dev) as client:
            assert lab.connected("TQD-Strut-2")
            got: list[bytes] = []
            await client.start_notify(TELEMETRY_UUID, lambda _c, d: got.append(bytes(d)))
            await client.write_gatt_char(COMMAND_UUID, b"150", response=True)
            assert lab.speed("TQD-Strut-2") == 150
            await client.write_gatt_char(COMMAND_UUID, b"42", response=False)
            await asyncio.sleep(0.05)
            assert lab.speed("TQD-Strut-2") == 42
            assert bytes(await client.read_gatt_char(COMMAND_UUID)) == b"42"
            lab.notify_telemetry("TQD-Strut-2", "hello,1")
            await asyncio.sleep(0.35)  # + periodic "speed,rpm" telemetry every 100 ms
            return got

    got = asyncio.run(run())
    assert b"hello,1" in got
    assert b"42,1680" in got
    assert rec.calls == [(1, 150), (1, 42), (1, 0)]  # the contract: motor off with the link
    assert [p for _, p in lab.writes("TQD-Strut-2")] == [b"150", b"42"]
    assert not lab.connected("TQD-Strut-2")


def test_byte_encoding_terminator_and_malformed_and_ignored_writes(lab_factory):
    specs = [StrutSpec("TQD-B", "C0:FF:EE:00:00:0B", encoding="byte", terminator="\n")]
    rec = lab_factory(specs)
    lab = rec.lab

    async def run():
        dev = await BleakScanner.find_device_by_address("C0:FF:EE:00:00:0B", timeout=3.0)
        assert dev is not None
        async with BleakClient(dev) as client:
            await client.write_gatt_char(COMMAND_UUID, b"\xc8\n", response=True)
            assert lab.speed("TQD-B") == 200
            await client.write_gatt_char(COMMAND_UUID, b"\xc8", response=True)  # no terminator
            await client.write_gatt_char(COMMAND_UUID, b"12\n", response=True)  # two bytes
            assert lab.speed("TQD-B") == 200
            lab.set_ignore_writes("TQD-B", True)
            await client.write_gatt_char(COMMAND_UUID, b"\x05\n", response=True)
            assert lab.speed("TQD-B") == 200

    asyncio.run(run())
    assert lab.malformed("TQD-B") == 2
    assert len(lab.writes("TQD-B")) == 4
    assert rec.calls == [(0, 200), (0, 0)]  # 0: the link went down


def test_peripheral_drop_reaches_disconnected_callback_and_reconnects(lab_factory):
    rec = lab_factory()
    lab = rec.lab

    async def run():
        dev = await BleakScanner.find_device_by_name("TQD-Strut-1", timeout=3.0)
        dropped = asyncio.Event()
        client = BleakClient(dev, disconnected_callback=lambda _c: dropped.set())
        await client.connect()
        t0 = time.monotonic()
        lab.drop_link("TQD-Strut-1")
        await asyncio.wait_for(dropped.wait(), 2.0)
        latency = time.monotonic() - t0
        assert not client.is_connected
        await client.connect()
        await client.write_gatt_char(COMMAND_UUID, b"9", response=True)
        await client.disconnect()
        return latency

    latency = asyncio.run(run())
    assert latency < 0.5
    assert (0, 9) in rec.calls  # the write after the reconnect reached the motor
    assert lab.speed("TQD-Strut-1") == 0  # and the disconnect stopped it


def test_absent_strut_is_not_found_until_present(lab_factory):
    lab = lab_factory(absent=("TQD-Strut-3",)).lab

    async def find():
        return await BleakScanner.find_device_by_name("TQD-Strut-3", timeout=0.7)

    assert asyncio.run(find()) is None
    lab.set_absent("TQD-Strut-3", False)
    dev = asyncio.run(find())
    assert dev is not None
    assert dev.address == default_struts()[2].address
