"""MotorBus (the driver's bleak link layer) against the simulated struts, without ROS."""

from __future__ import annotations

import time

import pytest
from harness import wait_until

from tensegrity_driver.ble_link import LinkState, LinkTiming, MotorBus, StrutWriteError
from tensegrity_driver.strut_protocol import build_struts
from tensegrity_sim.ble_struts import StrutSpec, default_struts

pytestmark = pytest.mark.timeout(60)
NAMES = ["strut_1", "strut_2", "strut_3"]
FAST = LinkTiming(scan_timeout=0.5, connect_timeout=2.0, backoff_initial=0.1, backoff_max=0.3)


def make_bus(overrides=None, **callbacks):
    return MotorBus(build_struts(NAMES, {}, overrides or {}), FAST, **callbacks)


def test_connects_drives_with_kick_and_min_speed_and_stops_on_close(lab_factory):
    specs = default_struts()
    specs[1] = StrutSpec("TQD-Strut-2", specs[1].address, encoding="byte", terminator="\n")
    lab = lab_factory(specs).lab
    bus = make_bus(
        {
            "strut_2": {"encoding": "byte", "terminator": "\n", "write_with_response": False},
            "strut_3": {"min_effective_speed": 15, "kick_duration": 0.15, "kick_speed": 255},
        }
    )
    bus.start()
    try:
        assert wait_until(bus.all_connected, 10.0)
        for name in lab.names:
            assert lab.writes(name)[-1][1] in (b"0", b"\x00\n")  # stopped on connect
        applied = bus.start_drive([100, 50, 5])
        assert applied == [100, 50, 15]
        assert lab.speed("TQD-Strut-1") == 100
        assert wait_until(lambda: lab.speed("TQD-Strut-2") == 50, 1.0)
        assert lab.speed("TQD-Strut-3") == 255  # kick first
        assert wait_until(lambda: lab.speed("TQD-Strut-3") == 15, 1.0)
        writes = lab.writes("TQD-Strut-3")
        kick = next(w for w in writes if w[1] == b"255")  # (later 255s are keep-alives)
        target = next(w for w in writes if w[1] == b"15")
        assert all(p == b"255" for t, p in writes if kick[0] <= t < target[0])
        assert 0.12 < target[0] - kick[0] < 0.6
        assert [s.state for s in bus.status()] == [LinkState.CONNECTED] * 3
    finally:
        bus.close()
    assert [lab.speed(n) for n in lab.names] == [0, 0, 0]
    assert not any(lab.connected(n) for n in lab.names)


def test_stop_during_kick_cancels_the_kick_target(lab_factory):
    lab = lab_factory().lab
    bus = make_bus({"strut_1": {"kick_duration": 0.3}})
    bus.start()
    try:
        assert wait_until(bus.all_connected, 10.0)
        bus.start_drive([100, 100, 100])
        assert bus.stop_all() == {}
        time.sleep(0.45)
        assert lab.speed("TQD-Strut-1") == 0
    finally:
        bus.close()


def test_drop_stops_the_others_reports_and_reconnects(lab_factory):
    lab = lab_factory().lab
    lost: list[tuple[int, str]] = []
    bus = make_bus(on_link_lost=lambda i, r: lost.append((i, r)))
    bus.start()
    try:
        assert wait_until(bus.all_connected, 10.0)
        first_connects = [s.connects for s in bus.status()]
        bus.start_drive([80, 90, 100])
        lab.drop_link("TQD-Strut-2")
        assert wait_until(lambda: lab.speed("TQD-Strut-1") == 0, 1.0)
        assert wait_until(lambda: lab.speed("TQD-Strut-3") == 0, 1.0)
        assert lost and lost[0][0] == 1 and "dropped" in lost[0][1]
        assert wait_until(bus.all_connected, 5.0)
        assert lab.speed("TQD-Strut-2") == 0  # commanded to 0 on reconnect
        status = bus.status()
        assert status[1].drops == 1
        assert status[1].connects == first_connects[1] + 1
    finally:
        bus.close()


def test_missing_strut_is_reported_and_write_fails_until_it_appears(lab_factory):
    lab = lab_factory(absent=("TQD-Strut-3",)).lab
    bus = make_bus()
    bus.start()
    try:
        assert wait_until(
            lambda: "strut_3" in bus.link_summary() and "not found" in bus.link_summary(), 5.0
        )
        assert not bus.all_connected()
        with pytest.raises(StrutWriteError, match="strut_3 is not connected"):
            bus.start_drive([10, 10, 10])
        assert lab.speed("TQD-Strut-1") == 0  # the others were stopped again
        lab.set_absent("TQD-Strut-3", False)
        assert wait_until(bus.all_connected, 5.0)
    finally:
        bus.close()
