"""A driver killed or frozen mid-drive: the robot stops, a new driver reclaims the struts
(sim_lab + motor_driver as processes, bleak's real BlueZ backend).

The driver is two processes: the node and its BLE link process (bus_process.py, which sends the
keep-alives). Both dead or frozen: the struts' firmware watchdog stops the robot. The node alone
dead or frozen: the link process stops every strut itself (at once, or after link_lease_timeout).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from driver.ros_client import DriverClient, Result
from harness import Graph, NodeProcess, wait_until
from sim.sim_clients import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

WATCHDOG_TIMEOUT = 0.5
FAST_LINKS = {
    "scan_timeout": 1.0,
    "connect_timeout": 3.0,
    "reconnect_backoff_initial": 0.2,
    "reconnect_backoff_max": 0.5,
    "name_scan_window": 0.5,
    "firmware_watchdog": True,
    "watchdog_timeout": WATCHDOG_TIMEOUT,
    "keepalive_period": 0.1,
}


class PoseWatch:
    """/sim/robot_pose with the wall time each message arrived."""

    def __init__(self, context: Any) -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.node = rclpy.create_node("pose_watch", context=context)
        self.samples: list[tuple[float, float, float, float]] = []  # (wall, x, y, yaw)
        self.lock = threading.Lock()
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(PoseStamped, "/sim/robot_pose", self._on_pose, qos)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:
            return

    def _on_pose(self, msg: Any) -> None:
        o = msg.pose.orientation
        yaw = math.atan2(2 * (o.w * o.z + o.x * o.y), 1 - 2 * (o.y * o.y + o.z * o.z))
        with self.lock:
            self.samples.append((time.monotonic(), msg.pose.position.x, msg.pose.position.y, yaw))

    def between(self, t0: float, t1: float) -> list[tuple[float, float, float, float]]:
        with self.lock:
            return [s for s in self.samples if t0 <= s[0] <= t1]

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def moved(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Displacement (m) plus yaw change (as 0.1 m per rad) between two samples."""
    dyaw = abs(math.remainder(b[3] - a[3], math.tau))
    return math.hypot(b[1] - a[1], b[2] - a[2]) + 0.1 * dyaw


def last_motion(samples: list[tuple[float, float, float, float]], eps: float) -> float:
    """Wall time of the last sample that still moved more than `eps` from its predecessor."""
    t = samples[0][0]
    for prev, cur in itertools.pairwise(samples):
        if moved(prev, cur) > eps:
            t = cur[0]
    return t


@pytest.fixture
def lab_graph(graph: Graph) -> Iterator[tuple[Graph, str, NodeProcess]]:
    folder = Path(tempfile.mkdtemp(prefix="tqd_crash_", dir="/tmp"))
    sock = folder / "bus.sock"
    lab = graph.start(
        "tensegrity_sim",
        "sim_lab",
        parameters={
            "qtm_port": free_port(),
            "dbus_socket": str(sock),
            "noise": "none",
            # The robot is this test's motion sensor: the settling allowances below (~0.3 s
            # after the motors stop) were measured on v1; the default robot, paper2020, coasts
            # 0.43-0.69 s (ROS-free, 220/200/180 for 2 s then off, seeds 0-3), so pin v1.
            "robot": "v1",
            "real_time_factor": 1.0,
            "ground_truth_divisor": 3,  # 100 Hz of /sim/robot_pose
            "ble_watchdog_timeout": WATCHDOG_TIMEOUT,
        },
    )
    assert lab.wait_for_log("sim_lab ready", 30.0), lab.log()
    try:
        yield graph, f"unix:path={sock}", lab
    finally:
        graph.stop_all()
        shutil.rmtree(folder, ignore_errors=True)


def link_pid(driver: NodeProcess) -> int:
    """The pid of the driver's BLE link process, from the driver's log."""
    assert wait_until(lambda: "BLE links served by process" in driver.log(), 10.0), driver.log()
    found = re.search(r"BLE links served by process (\d+)", driver.log())
    assert found is not None
    return int(found.group(1))


def alive(pid: int) -> bool:
    """True while `pid` runs (a zombie counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def signal_driver(driver: NodeProcess, link: int, sig: signal.Signals) -> None:
    """Signal the whole driver: the node and its link process.

    The link process first (else it sees its node die or stall and stops the struts itself, the
    subject of other tests); SIGCONT wakes the node first, so that the link process hears it.
    """
    for pid in (driver.pid, link) if sig == signal.SIGCONT else (link, driver.pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


def start_driver(graph: Graph, bus: str) -> NodeProcess:
    return graph.start(
        "tensegrity_driver",
        "motor_driver",
        parameters=FAST_LINKS,
        env={"DBUS_SYSTEM_BUS_ADDRESS": bus},
    )


def start_long_drive(client: DriverClient, running: float) -> tuple[Any, float]:
    """Send a 30 s drive at [220, 200, 180]; (goal handle, send time) once it ran `running` s."""
    handle = client.send([220, 200, 180], 30.0)
    t_on = time.monotonic()
    assert wait_until(lambda: time.monotonic() - t_on > running, 5.0)
    return handle, t_on


def test_sigkill_of_the_driver_mid_drive_stops_the_robot_and_a_new_driver_reclaims_it(
    lab_graph, rclpy_context
):
    graph, bus, lab = lab_graph
    watch = PoseWatch(rclpy_context)
    client = DriverClient(rclpy_context)
    try:
        driver = start_driver(graph, bus)
        assert client.wait_connected(30.0), driver.log()
        assert "firmware watchdog declared" in driver.log()
        link = link_pid(driver)
        _, t_on = start_long_drive(client, 2.5)
        running = watch.between(t_on + 1.0, t_on + 2.5)
        assert len(running) > 20, len(running)
        assert moved(running[0], running[-1]) > 0.005, "the drive did not move the robot"

        t_kill = time.monotonic()
        signal_driver(driver, link, signal.SIGKILL)  # the whole driver, e.g. its host lost power
        assert wait_until(lambda: not driver.alive() and not alive(link), 5.0)
        time.sleep(3.0)
        after = watch.between(t_kill - 0.2, t_kill + 3.0)
        assert len(after) > 50, len(after)
        # Motion while the motors run: > 0.5 mm per 10 ms sample at these speeds; still: none.
        stop_time = last_motion(after, eps=2e-5) - t_kill
        tail = watch.between(t_kill + WATCHDOG_TIMEOUT + 0.2, t_kill + 3.0)
        drift = moved(tail[0], tail[-1])
        print(
            f"robot stopped {stop_time:.3f} s after the SIGKILL "
            f"(watchdog_timeout {WATCHDOG_TIMEOUT} s); drift afterwards {drift * 1e3:.3f} mm"
        )
        assert stop_time < WATCHDOG_TIMEOUT + 0.2, stop_time
        assert drift < 1e-4
        # The process's D-Bus connections closed: the struts dropped the link (the watchdog
        # covers a host that keeps the link up: see the SIGSTOP test).
        assert wait_until(lambda: "went away" in lab.log(), 2.0), lab.log()[-3000:]

        # A restarted driver finds the struts advertised again, and drives.
        client.states.clear()
        again = start_driver(graph, bus)
        assert client.wait_connected(30.0), again.log()
        t0 = time.monotonic()
        result = client.drive([200, 200, 200], 1.5)
        assert result.status == Result.STATUS_SUCCEEDED, result.message
        drive = watch.between(t0 + 0.3, t0 + 1.5)
        assert moved(drive[0], drive[-1]) > 0.002, "the reclaimed struts did not move the robot"
        assert client.wait_for(lambda: list(client.last_state().confirmed_speeds) == [0, 0, 0], 3.0)
    finally:
        client.close()
        watch.close()


def test_a_hung_driver_is_stopped_by_the_watchdog_and_cannot_restart_the_motors(
    lab_graph, rclpy_context
):
    """SIGSTOP: the driver's links stay up but its keep-alives stop."""
    graph, bus, lab = lab_graph
    watch = PoseWatch(rclpy_context)
    client = DriverClient(rclpy_context)
    try:
        driver = start_driver(graph, bus)
        assert client.wait_connected(30.0), driver.log()
        link = link_pid(driver)
        handle, _ = start_long_drive(client, 2.0)
        t_stop = time.monotonic()
        signal_driver(driver, link, signal.SIGSTOP)
        try:
            time.sleep(2.5)
            after = watch.between(t_stop - 0.2, t_stop + 2.5)
            stop_time = last_motion(after, eps=2e-5) - t_stop
            print(f"hung driver: robot stopped {stop_time:.3f} s after SIGSTOP")
            # The last keep-alive left <= 0.1 s before SIGSTOP, the watchdog fires 0.5 s later,
            # and the robot itself settles in about 0.3 s after its motors stop (measured).
            assert stop_time < WATCHDOG_TIMEOUT + 0.6, stop_time
            assert "watchdog: no command" in lab.log(), lab.log()[-3000:]
        finally:
            signal_driver(driver, link, signal.SIGCONT)
        # The driver wakes up: its late keep-alives must not restart anything, and it notices.
        result = client.result(handle, timeout=20.0)
        assert result.status == Result.STATUS_DRIVER_FAULT, result.message
        assert "reports its motor stopped" in result.message
        t_cont = time.monotonic()
        time.sleep(1.5)
        later = watch.between(t_cont, t_cont + 1.5)
        assert moved(later[0], later[-1]) < 1e-4, "a motor restarted after the watchdog stop"
        # Re-armed by the driver's stop: the next drive runs.
        assert client.wait_connected(10.0)
        assert client.drive([200, 200, 200], 1.0).status == Result.STATUS_SUCCEEDED
    finally:
        client.close()
        watch.close()


def test_a_driver_hung_across_the_end_of_a_drive_reports_the_stopped_struts(
    lab_graph, rclpy_context
):
    """SIGSTOP from mid-drive to past its end: the watchdog stops the struts while the driver is
    frozen; when it wakes the drive is over on the clock, yet it must not report success."""
    graph, bus, lab = lab_graph
    client = DriverClient(rclpy_context)
    try:
        driver = start_driver(graph, bus)
        assert client.wait_connected(30.0), driver.log()
        link = link_pid(driver)
        handle = client.send([220, 200, 180], 2.0)
        assert client.wait_for(lambda: client.last_state().driving, 5.0)
        time.sleep(0.8)
        signal_driver(driver, link, signal.SIGSTOP)
        try:
            time.sleep(2.5)  # the watchdog trips 0.5 s in; the drive's end passes at ~1.2 s
            assert "watchdog: no command" in lab.log(), lab.log()[-3000:]
        finally:
            signal_driver(driver, link, signal.SIGCONT)
        result = client.result(handle, timeout=20.0)
        print(f"drive result {result.status}: {result.message}")
        assert result.status == Result.STATUS_DRIVER_FAULT, result.message
        for name in ("strut_1", "strut_2", "strut_3"):
            assert f"{name}: the strut reports its motor stopped" in result.message, result.message
        # The driver's stop re-armed the struts: the next drive runs and succeeds.
        assert client.wait_connected(10.0)
        assert client.drive([200, 200, 200], 1.0).status == Result.STATUS_SUCCEEDED
    finally:
        client.close()


def test_a_killed_node_has_its_link_process_stop_every_strut_at_once(lab_graph, rclpy_context):
    """SIGKILL of the node alone: its link process sees the pipe close, commands every strut to 0
    (acknowledged, no watchdog needed) and exits; a new driver drives."""
    graph, bus, lab = lab_graph
    watch = PoseWatch(rclpy_context)
    client = DriverClient(rclpy_context)
    try:
        driver = start_driver(graph, bus)
        assert client.wait_connected(30.0), driver.log()
        link = link_pid(driver)
        start_long_drive(client, 2.0)
        t_kill = time.monotonic()
        os.kill(driver.pid, signal.SIGKILL)
        assert wait_until(lambda: not alive(link), 5.0), "the link process outlived its node"
        time.sleep(1.5)
        after = watch.between(t_kill - 0.2, t_kill + 1.5)
        stop_time = last_motion(after, eps=2e-5) - t_kill
        print(f"node killed: robot stopped {stop_time:.3f} s after the SIGKILL")
        assert stop_time < WATCHDOG_TIMEOUT, stop_time  # the robot settles ~0.3 s after its stop
        assert "the node's process is gone: stopping every strut" in driver.log(), driver.log()
        assert "watchdog: no command" not in lab.log(), lab.log()[-3000:]
        client.states.clear()
        again = start_driver(graph, bus)
        assert client.wait_connected(30.0), again.log()
        assert client.drive([200, 200, 200], 1.0).status == Result.STATUS_SUCCEEDED
    finally:
        client.close()
        watch.close()


def test_a_frozen_node_has_its_link_process_stop_every_strut_after_the_lease(
    lab_graph, rclpy_context
):
    """SIGSTOP of the node alone: the link process stops every strut after link_lease_timeout
    (3 s) and says why; the node, woken, fails the drive with that cause."""
    graph, bus, lab = lab_graph
    watch = PoseWatch(rclpy_context)
    client = DriverClient(rclpy_context)
    try:
        driver = start_driver(graph, bus)
        assert client.wait_connected(30.0), driver.log()
        handle, _ = start_long_drive(client, 1.5)
        t_stop = time.monotonic()
        driver.signal(signal.SIGSTOP)
        try:
            time.sleep(4.5)
            after = watch.between(t_stop - 0.2, t_stop + 4.5)
            stop_time = last_motion(after, eps=2e-5) - t_stop
            print(f"frozen node: robot stopped {stop_time:.3f} s after SIGSTOP")
            assert 2.8 < stop_time < 3.0 + 0.8, stop_time  # lease 3 s, robot settles ~0.3 s
            assert "watchdog: no command" not in lab.log(), lab.log()[-3000:]
        finally:
            driver.signal(signal.SIGCONT)
        result = client.result(handle, timeout=20.0)
        assert result.status == Result.STATUS_DRIVER_FAULT, result.message
        assert "did not answer its BLE link process" in result.message, result.message
        assert client.wait_connected(10.0)
        assert client.drive([200, 200, 200], 1.0).status == Result.STATUS_SUCCEEDED
    finally:
        client.close()
        watch.close()
