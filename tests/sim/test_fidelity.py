"""Fast mode stands for full rate: the same trial measured at 300 Hz and at FrequencyDivisor:3.

One simulated lab (seeded), the motor driver, and two bridge + descriptor pairs as separate
processes: one pair streams AllFrames (300 Hz, real-time mode's stream), the other
FrequencyDivisor:3 (100 Hz, the accelerated graph's default). One drive of a parameter set; both
descriptors compute the behavior of the same motors-on/off window. They must agree within 2 mm and
0.5 deg, and the divided descriptor must see a 100 Hz stream with no drops.
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest
from harness import Graph

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "driver"))

from ros_client import DriverClient

from tensegrity_bringup.demo import free_port

pytestmark = pytest.mark.integration

SETS = [(200, 120, 60), (80, 230, 150)]


def start_pair(graph: Graph, label: str, port: int, stream_rate: str) -> None:
    topic = f"/{label}/mocap/rigid_bodies"
    graph.start(
        "mocap_bridge",
        "qtm_bridge",
        name=f"bridge_{label}",
        parameters={
            "port": port,
            "stream_rate": stream_rate,
            "use_sim_time": True,
            "publish_poses": False,
            "max_clock_drift": 30.0,
            "qos": "reliable",
        },
        args=["--ros-args", "-r", f"__node:=bridge_{label}", "-r", f"__ns:=/{label}"],
    )
    graph.start("tensegrity_qd", "behavior_descriptor", name=f"descriptor_{label}",
                parameters={"use_sim_time": True, "rigid_bodies_topic": topic, "reliable": True},
                args=["--ros-args", "-r", f"__node:=descriptor_{label}",
                      "-r", f"/behavior/compute:=/{label}/behavior/compute",
                      "-r", f"/behavior:=/{label}/behavior"])  # fmt: skip


@pytest.mark.timeout(240)
def test_divided_stream_gives_the_full_rate_behavior(
    graph: Graph, rclpy_context: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from tensegrity_msgs.srv import ComputeBehavior

    folder = Path(tempfile.mkdtemp(prefix="tqd_fid_", dir="/tmp"))
    sock = folder / "bus.sock"
    port = free_port()
    lab = graph.start("tensegrity_sim", "sim_lab", parameters={
        "qtm_port": port, "dbus_socket": str(sock), "seed": 3, "real_time_factor": 2.0,
        "max_mocap_lag": 0.0})  # fmt: skip
    assert lab.wait_for_log("sim_lab ready", 30.0), lab.log()
    monkeypatch.setenv("DBUS_SYSTEM_BUS_ADDRESS", f"unix:path={sock}")
    graph.start("tensegrity_driver", "motor_driver", parameters={"use_sim_time": True},
                env={"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={sock}"})  # fmt: skip
    start_pair(graph, "full", port, "AllFrames")
    start_pair(graph, "fast", port, "FrequencyDivisor:3")
    driver = DriverClient(rclpy_context, "fidelity_client")
    node = rclpy.create_node("fidelity_probe", context=rclpy_context)
    clients = {k: node.create_client(ComputeBehavior, f"/{k}/behavior/compute")
               for k in ("full", "fast")}  # fmt: skip
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        assert driver.wait_connected(60.0), graph.logs()
        for client in clients.values():
            assert client.wait_for_service(timeout_sec=30.0)
        for speeds in SETS:
            result = driver.drive(list(speeds), 10.0, timeout=60.0)
            assert result.status == 0, result.message
            got = {}
            for key, client in clients.items():
                future = client.call_async(
                    ComputeBehavior.Request(start=result.motors_on, end=result.motors_off)
                )
                executor.spin_until_future_complete(future, timeout_sec=30.0)
                assert future.done(), f"{key} descriptor did not answer"
                got[key] = future.result()
                assert got[key].success, (key, got[key].message)
            full, fast = got["full"].behavior, got["fast"].behavior
            assert math.hypot(full.dx, full.dy) > 0.01, "the robot barely moved: no test"
            assert abs(full.dx - fast.dx) <= 0.002 and abs(full.dy - fast.dy) <= 0.002, (
                speeds, full, fast)  # fmt: skip
            assert abs(math.degrees(full.dpsi - fast.dpsi)) <= 0.5, (speeds, full, fast)
            assert fast.stream_rate_hz == pytest.approx(100.0, rel=0.01)
            assert full.stream_rate_hz == pytest.approx(300.0, rel=0.01)
            assert fast.dropped_frames == 0 and full.dropped_frames == 0
            assert fast.frames == pytest.approx(full.frames / 3, abs=3)
    finally:
        driver.close()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()


def measure_once(graph: Graph, rclpy_context: Any, fast: bool, speeds: list[int]) -> Any:
    """One lab (seed 3) + driver + bridge + descriptor; one drive; its behavior."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from tensegrity_msgs.srv import ComputeBehavior

    label = "fast" if fast else "rt"
    folder = Path(tempfile.mkdtemp(prefix=f"tqd_fid_{label}_", dir="/tmp"))
    sock = folder / "bus.sock"
    port = free_port()
    # Fast: as fast as the graph keeps up, a divided stream, the driver in lockstep (the demo's
    # accelerated mode). Real time: 1x, every 300 Hz frame (a real-time run's stream).
    lab = graph.start("tensegrity_sim", "sim_lab", name=f"sim_lab_{label}", parameters={
        "qtm_port": port, "dbus_socket": str(sock), "seed": 3,
        "real_time_factor": 0.0 if fast else 1.0, "max_mocap_lag": 0.25})  # fmt: skip
    assert lab.wait_for_log("sim_lab ready", 30.0), lab.log()
    graph.start("tensegrity_driver", "motor_driver", name=f"driver_{label}",
                parameters={"use_sim_time": True, "sim_lockstep": fast},
                env={"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={sock}"})  # fmt: skip
    start_pair(graph, label, port, "FrequencyDivisor:3" if fast else "AllFrames")
    driver = DriverClient(rclpy_context, f"fidelity_client_{label}")
    node = rclpy.create_node(f"fidelity_probe_{label}", context=rclpy_context)
    client = node.create_client(ComputeBehavior, f"/{label}/behavior/compute")
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        assert driver.wait_connected(60.0), graph.logs()
        assert client.wait_for_service(timeout_sec=30.0)
        result = driver.drive(speeds, 4.0, timeout=60.0)
        assert result.status == 0, result.message
        held = stamp_s(result.motors_off) - stamp_s(result.motors_on)
        future = client.call_async(
            ComputeBehavior.Request(start=result.motors_on, end=result.motors_off)
        )
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.done() and future.result().success, f"{label}: {future.result()}"
        return held, future.result().behavior
    finally:
        driver.close()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        graph.stop_all()


def stamp_s(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


@pytest.mark.timeout(300)
def test_fast_mode_gives_the_real_time_behavior(
    graph: Graph, rclpy_context: Any
) -> None:
    """The same seed and parameter set, at 1x with 300 Hz and flat out with 100 Hz + lockstep.

    Flat out, the physics runs ahead of the graph; the lockstep holds it within one /clock
    period of what the driver has acted on, so the drive is as long in physics as in real time
    and the behaviors agree within 2 mm and 0.5 deg.
    """
    speeds = [200, 120, 60]
    held_rt, rt = measure_once(graph, rclpy_context, fast=False, speeds=speeds)
    held_fast, fast = measure_once(graph, rclpy_context, fast=True, speeds=speeds)
    assert math.hypot(rt.dx, rt.dy) > 0.01, "the robot barely moved: no test"
    assert held_fast == pytest.approx(4.0, abs=0.025), held_fast  # one /clock period
    assert held_rt == pytest.approx(4.0, abs=0.025), held_rt
    assert abs(rt.dx - fast.dx) <= 0.002 and abs(rt.dy - fast.dy) <= 0.002, (rt, fast)
    assert abs(math.degrees(rt.dpsi - fast.dpsi)) <= 0.5, (rt, fast)
