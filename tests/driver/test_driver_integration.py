"""motor_driver as a process against the simulated struts through bleak's real BlueZ backend."""

from __future__ import annotations

import itertools
import re
import signal
import threading
import time
from pathlib import Path

import pytest
from driver.ros_client import DriverClient, Result, stamp_s
from harness import wait_until

from tensegrity_sim.ble_struts import StrutSpec, default_struts

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

FAST_LINKS = {
    "scan_timeout": 1.0,
    "connect_timeout": 3.0,
    "reconnect_backoff_initial": 0.2,
    "reconnect_backoff_max": 0.5,
}
BLE_NAMES = ["TQD-Strut-1", "TQD-Strut-2", "TQD-Strut-3"]


CONFIG = Path(__file__).resolve().parents[2] / "tensegrity_driver" / "config" / "motor_driver.yaml"


def start_driver(graph, dbus_address, params_file=None, **parameters):
    return graph.start(
        "tensegrity_driver",
        "motor_driver",
        params_file=params_file,
        parameters={**FAST_LINKS, **parameters},
        env={"DBUS_SYSTEM_BUS_ADDRESS": dbus_address},
    )


@pytest.fixture
def client(rclpy_context):
    c = DriverClient(rclpy_context)
    yield c
    c.close()


def first_nonzero_and_last_stop(writes, zero):
    on = next(t for t, p in writes if p != zero)
    off = next(t for t, p in writes if p == zero and t > on)
    return on, off


def test_drive_reaches_every_strut_encoded_and_stops_on_time(
    graph, dbus_address, lab_factory, client
):
    specs = default_struts()
    specs[1] = StrutSpec(specs[1].name, specs[1].address, encoding="byte", terminator="\n")
    lab = lab_factory(specs).lab
    driver = start_driver(
        graph,
        dbus_address,
        **{
            "struts.strut_2.encoding": "byte",
            "struts.strut_2.terminator": "\\n",
            "struts.strut_3.write_with_response": False,
        },
    )
    assert client.wait_connected(), driver.log()
    lab.clear_writes()
    result = client.drive([120, 60, 200], 1.0)
    assert result.status == Result.STATUS_SUCCEEDED, result.message
    assert list(result.speeds) == [120, 60, 200]
    held = stamp_s(result.motors_off) - stamp_s(result.motors_on)
    assert 1.0 <= held < 1.5  # generous: a busy machine delays the stop
    expected = {
        "TQD-Strut-1": (b"120", b"0"),
        "TQD-Strut-2": (b"<\n", b"\x00\n"),
        "TQD-Strut-3": (b"200", b"0"),
    }
    for name, (on_payload, zero) in expected.items():
        writes = lab.writes(name)
        assert writes[0][1] == on_payload
        assert writes[-1][1] == zero
        on, off = first_nonzero_and_last_stop(writes, zero)
        assert 0.95 < off - on < 1.5, (name, off - on)
        assert lab.speed(name) == 0
    assert len(client.feedback) >= 5
    assert client.feedback[-1].feedback.remaining < 0.2

    # Bad goals: rejected with a reason, nothing written to any strut.
    lab.clear_writes()
    for speeds, seconds, reason in [
        ([1, 2], 1.0, "expected 3 speeds"),
        ([1, 2, 3], -1.0, "positive"),
        ([1, 2, 3], 0.0, "positive"),
        ([1, 2, 3], 1e5, "exceeds max_drive_duration"),
    ]:
        bad = client.drive(speeds, seconds)
        assert bad.status == Result.STATUS_REJECTED
        assert reason in bad.message
    assert all(lab.writes(n) == [] for n in BLE_NAMES)

    # A second drive while one runs is rejected; the first one completes.
    first = client.send([10, 10, 10], 0.6)
    assert client.wait_for(lambda: lab.speed("TQD-Strut-1") == 10, 2.0)
    second = client.drive([50, 50, 50], 1.0)
    assert second.status == Result.STATUS_REJECTED
    assert "already running" in second.message
    assert client.result(first).status == Result.STATUS_SUCCEEDED
    assert all(p != b"50" for n in BLE_NAMES for _, p in lab.writes(n))

    # Manual driving, telemetry, the stop service and diagnostics.
    client.command([30, 40, 50])
    assert client.wait_for(lambda: lab.speed("TQD-Strut-3") == 50, 3.0)
    assert lab.speed("TQD-Strut-2") == 40
    client.command([99], names=["strut_1"])
    assert client.wait_for(lambda: lab.speed("TQD-Strut-1") == 99, 3.0)
    client.command([300 % 256, 1, 2, 3])  # wrong count: ignored
    assert client.wait_for(
        lambda: any(
            t.name == "strut_3" and list(t.values) == [50.0, 2000.0] for t in client.telemetry
        ),
        3.0,
    )
    response = client.stop()
    assert response.success, response.message
    assert [lab.speed(n) for n in BLE_NAMES] == [0, 0, 0]
    assert client.wait_for(lambda: list(client.last_state().speeds) == [0, 0, 0], 2.0)
    assert client.wait_for(lambda: len(client.diagnostics) > 0, 3.0)
    statuses = client.diagnostics[-1].status
    assert [s.name for s in statuses] == [f"motor_driver: strut_{i}" for i in (1, 2, 3)]
    assert all(s.level in (b"\x00", 0) for s in statuses)  # OK (byte in rclpy)


def test_drive_on_sim_time(graph, dbus_address, lab_factory, client, rclpy_context):
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    lab = lab_factory().lab
    start_driver(graph, dbus_address, use_sim_time=True)
    pub = client.node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
    stop = threading.Event()

    def tick():  # 10x real time: +50 ms of sim time every 5 ms
        t = 100.0
        while not stop.is_set():
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = int(t), round((t % 1) * 1e9)
            pub.publish(msg)
            t += 0.05
            time.sleep(0.005)

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    try:
        assert client.wait_connected()
        time.sleep(0.3)
        lab.clear_writes()
        t0 = time.monotonic()
        result = client.drive([77, 88, 99], 3.0)
        wall = time.monotonic() - t0
    finally:
        stop.set()
        ticker.join()
    assert result.status == Result.STATUS_SUCCEEDED, result.message
    assert stamp_s(result.motors_on) > 100.0  # sim stamps
    held = stamp_s(result.motors_off) - stamp_s(result.motors_on)
    # The stop can land late in WALL time while this process (BLE lab, /clock ticker, client) is
    # busy, and at 10x every late wall second is 10 sim-s. What matters here: the hold runs on the
    # sim clock (a wall-clock hold would take >= 3 s of wall time), so the held sim time can be no
    # more than the sim time that passed during the call.
    assert 3.0 <= held <= 10.0 * wall + 0.5
    # 3 s of sim time at 10x (0.3 s + a busy machine); a hold on the wall clock cannot end before
    # 3.0 s of wall time. (CI rehearsal: 2.925 s when the loaded machine starved the ticker.)
    assert wall < 3.0
    on, off = first_nonzero_and_last_stop(lab.writes("TQD-Strut-1"), b"0")
    assert 0.15 < off - on < 1.5
    assert [lab.speed(n) for n in BLE_NAMES] == [0, 0, 0]


def max_gap(writes, t0, t1):
    """Longest wall time between two writes a strut received within [t0, t1]."""
    times = [t0] + [t for t, _ in writes if t0 <= t <= t1] + [t1]
    return max(b - a for a, b in itertools.pairwise(times))


def link_pid(driver):
    """The pid of the driver's BLE link process (bus_process.py), from the driver's log."""
    assert wait_until(lambda: "BLE links served by process" in driver.log(), 10.0), driver.log()
    return int(re.search(r"BLE links served by process (\d+)", driver.log()).group(1))


def test_keepalives_go_on_while_the_node_process_does_not_run(
    graph, dbus_address, lab_factory, client
):
    """The measured fault: the node's process got no CPU for 0.4-0.7 s on a loaded host, and with
    it the keep-alives stopped (same process, one GIL), so every strut's watchdog tripped. Here the
    node is frozen for 0.7 s (longer than the 0.5 s watchdog) mid-drive: its link process keeps
    feeding the watchdogs, nothing trips, the drive succeeds."""
    lab = lab_factory().lab
    driver = start_driver(graph, dbus_address)  # link_lease_timeout 3 s
    assert client.wait_connected(), driver.log()
    assert link_pid(driver) != driver.pid
    lab.clear_writes()
    handle = client.send([150, 160, 170], 2.5)
    assert client.wait_for(lambda: all(lab.speed(n) > 0 for n in BLE_NAMES), 3.0)
    time.sleep(0.4)
    t_stop = time.monotonic()
    driver.signal(signal.SIGSTOP)
    try:
        time.sleep(0.7)
    finally:
        driver.signal(signal.SIGCONT)
    t_cont = time.monotonic()
    result = client.result(handle)
    gaps = {n: max_gap(lab.writes(n), t_stop, t_cont) for n in BLE_NAMES}
    print(f"node frozen {t_cont - t_stop:.2f} s: longest gap between keep-alives {gaps}")
    assert result.status == Result.STATUS_SUCCEEDED, result.message
    assert [lab.watchdog_trips(n) for n in BLE_NAMES] == [0, 0, 0]
    assert all(gap < 0.45 for gap in gaps.values()), gaps  # cadence 0.1 s, watchdog 0.5 s
    assert [lab.speed(n) for n in BLE_NAMES] == [0, 0, 0]


def test_cancel_stops_every_motor(graph, dbus_address, lab_factory, client):
    lab = lab_factory().lab
    start_driver(graph, dbus_address, params_file=CONFIG)  # the shipped YAML loads
    assert client.wait_connected()
    handle = client.send([200, 200, 200], 10.0)
    assert client.wait_for(lambda: all(lab.speed(n) == 200 for n in BLE_NAMES), 2.0)
    t0 = time.monotonic()
    client.cancel(handle)
    result = client.result(handle)
    assert time.monotonic() - t0 < 1.0
    assert result.status == Result.STATUS_CANCELED
    assert [lab.speed(n) for n in BLE_NAMES] == [0, 0, 0]
    assert stamp_s(result.motors_off) - stamp_s(result.motors_on) < 2.0


def test_sigterm_mid_drive_leaves_every_strut_at_zero(graph, dbus_address, lab_factory, client):
    lab = lab_factory().lab
    driver = start_driver(graph, dbus_address)
    assert client.wait_connected()
    client.send([150, 160, 170], 10.0)
    assert client.wait_for(lambda: all(lab.speed(n) > 0 for n in BLE_NAMES), 2.0)
    driver.signal(signal.SIGTERM)
    assert wait_until(lambda: not driver.alive(), 10.0), driver.log()
    assert [lab.speed(n) for n in BLE_NAMES] == [0, 0, 0]
    assert all(lab.writes(n)[-1][1] == b"0" for n in BLE_NAMES)
    assert "all struts commanded to 0" in driver.log()
    assert "Traceback" not in driver.log()


def test_link_drop_mid_drive_aborts_stops_others_and_reconnects(
    graph, dbus_address, lab_factory, client
):
    lab = lab_factory().lab
    start_driver(graph, dbus_address)
    assert client.wait_connected()
    handle = client.send([90, 100, 110], 10.0)
    assert client.wait_for(lambda: all(lab.speed(n) > 0 for n in BLE_NAMES), 2.0)
    t0 = time.monotonic()
    lab.drop_link("TQD-Strut-2")
    result = client.result(handle)
    assert time.monotonic() - t0 < 1.0
    assert result.status == Result.STATUS_DRIVER_FAULT
    assert "strut_2" in result.message
    assert lab.speed("TQD-Strut-1") == 0
    assert lab.speed("TQD-Strut-3") == 0
    assert client.wait_for(lambda: lab.connected("TQD-Strut-2"), 5.0)
    assert client.wait_connected(5.0)
    again = client.drive([5, 6, 7], 0.3)
    assert again.status == Result.STATUS_SUCCEEDED, again.message
    assert [lab.speed(n) for n in BLE_NAMES] == [0, 0, 0]


def test_missing_strut_is_reported_and_blocks_drives_until_it_connects(
    graph, dbus_address, lab_factory, client
):
    lab = lab_factory(absent=("TQD-Strut-3",)).lab
    start_driver(graph, dbus_address)

    def reported():
        s = client.last_state()
        return s is not None and list(s.link_states)[:2] == [2, 2] and not s.all_connected

    assert client.wait_for(reported, 15.0)
    assert client.wait_for(
        lambda: any(
            st.name == "motor_driver: strut_3" and "not found" in st.message
            for d in client.diagnostics
            for st in d.status
        ),
        5.0,
    )
    # /motors/stop cannot confirm strut_3: it fails and names it; the state says "unknown".
    response = client.stop()
    assert not response.success
    assert "strut_3" in response.message and "unreachable" in response.message
    assert "strut_1" not in response.message and "strut_2" not in response.message
    state = client.last_state()
    assert list(state.confirmed_speeds) == [0, 0, -1]
    assert state.confirmed_by[2] == 0 and state.firmware_watchdog
    before = {n: len(lab.writes(n)) for n in BLE_NAMES}
    result = client.drive([10, 20, 30], 1.0)
    assert result.status == Result.STATUS_REJECTED
    assert "strut_3" in result.message
    assert {n: len(lab.writes(n)) for n in BLE_NAMES} == before
    lab.set_absent("TQD-Strut-3", False)
    assert client.wait_connected(10.0)
    assert client.drive([10, 20, 30], 0.2).status == Result.STATUS_SUCCEEDED
    response = client.stop()
    assert response.success, response.message
    assert "acknowledged" in response.message


def test_state_goes_out_on_every_change_and_unchanged_only_at_the_heartbeat(
    graph, dbus_address, lab_factory, client
):
    """/motors/state: a change at once, an unchanged state about every state_heartbeat (1 s).

    At 10 Hz every tick (the old behaviour, state_heartbeat 0) 3 s idle were ~30 messages.
    """
    lab_factory(default_struts())
    driver = start_driver(graph, dbus_address)
    assert client.wait_connected(), driver.log()
    time.sleep(1.5)  # connect-time changes settle
    before = len(client.states)
    time.sleep(3.0)
    idle = client.states[before:]
    assert 2 <= len(idle) <= 5, [(stamp_s(s.header.stamp), list(s.speeds)) for s in idle]
    assert all(list(s.speeds) == [0, 0, 0] and s.all_connected for s in idle)
    sent = time.monotonic()
    client.command([30, 40, 50])
    assert client.wait_for(
        lambda: list(client.last_state().speeds) == [30, 40, 50], 0.8
    ), "a change waited for the heartbeat"
    assert time.monotonic() - sent < 0.8
    assert client.stop().success
    assert client.wait_for(lambda: list(client.last_state().speeds) == [0, 0, 0], 0.8)
