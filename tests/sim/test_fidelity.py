"""Fast mode stands for full rate and real time.

1. The same trial measured at 300 Hz and with the accelerated graph's divided stream
   (FrequencyDivisor:FAST_MOCAP_DIVISOR, 10 Hz): one simulated lab (seeded), the motor driver,
   and two bridge + descriptor pairs as separate processes: one pair streams AllFrames (300 Hz,
   real-time mode's stream), the other the divided stream. One drive of a parameter set; both
   descriptors compute the behavior of the same motors-on/off window. They must agree within
   2 mm and 0.5 deg, and the divided descriptor must see its stream's rate with no drops.
2. Real time (1x, 300 Hz), flat out (divided stream) and real time with a divided stream (a
   fleet's `--mocap-divisor`): in each, a drive is exactly as long in the physics as stamped (the
   driver's lockstep) and the graph measures what the physics alone gives for that drive.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest
from harness import Graph

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "driver"))

from ros_client import DriverClient

from tensegrity_bringup.demo import FAST_MOCAP_DIVISOR, free_port

FAST_RATE = f"FrequencyDivisor:{FAST_MOCAP_DIVISOR}"  # the accelerated graph's stream
RT_DIVISOR = 10  # a real-time fleet's divided stream (demo --rtf 1 --mocap-divisor 10: 30 Hz)

pytestmark = pytest.mark.integration

SETS = [(240, 180, 130), (80, 230, 150)]  # both move the default robot > 5 cm in 10 s


def start_pair(graph: Graph, label: str, port: int, stream_rate: str) -> None:
    """A bridge + descriptor pair on /<label>/...; returns once the bridge streams from QTM."""
    topic = f"/{label}/mocap/rigid_bodies"
    bridge = graph.start(
        "mocap_bridge",
        "qtm_bridge",
        name=f"bridge_{label}",
        parameters={
            "port": port,
            "stream_rate": stream_rate,
            "use_sim_time": True,
            "publish_poses": False,
            "time_source": "qtm_clock",  # as the sim graph runs it (sim_lab.yaml)
            "qos": "reliable",
        },
        args=["--ros-args", "-r", f"__node:=bridge_{label}", "-r", f"__ns:=/{label}"],
    )
    descriptor = graph.start("tensegrity_qd", "behavior_descriptor", name=f"descriptor_{label}",
                # as deep as the sim graph's (sim_lab.yaml): a reader starved by a busy machine
                # keeps the whole backlog of a 300 Hz trial instead of losing its start
                parameters={"use_sim_time": True, "rigid_bodies_topic": topic, "reliable": True,
                            "queue_depth": 10000},
                args=["--ros-args", "-r", f"__node:=descriptor_{label}",
                      "-r", f"/behavior/compute:=/{label}/behavior/compute",
                      "-r", f"/behavior:=/{label}/behavior"])  # fmt: skip
    # A bridge still connecting when the drive starts would give its descriptor a window it
    # holds only the end of (seen under load): drive only once it streams.
    assert bridge.wait_for_log("streaming", 60.0), bridge.log()
    # and its descriptor receives that stream (frames before DDS matched the two are lost)
    assert descriptor.wait_for_log("first mocap frame received", 60.0), descriptor.log()


def wait_matched(node: Any, topic: str, timeout: float = 30.0) -> None:
    """Until the bridge's publisher and the descriptor's subscription on `topic` are discovered.

    Frames published before DDS matched the two are lost to the descriptor (volatile): a drive
    started then gives it a window it holds only the end of (seen: buffer 3 s late).
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if node.count_publishers(topic) >= 1 and node.count_subscribers(topic) >= 1:
            time.sleep(1.0)  # the test sees them; the pair's own match follows within moments
            return
        time.sleep(0.05)
    raise AssertionError(f"no publisher and subscriber discovered on {topic} in {timeout:.0f} s")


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
    # with the lockstep, as the accelerated graph runs it (sim_lab.yaml): motors-on and
    # motors-off land on frames the divided stream carries, so both windows hold the same ends
    graph.start("tensegrity_driver", "motor_driver",
                parameters={"use_sim_time": True, "sim_lockstep": True},
                env={"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={sock}"})  # fmt: skip
    start_pair(graph, "full", port, "AllFrames")
    start_pair(graph, "fast", port, FAST_RATE)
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
        for key in clients:
            wait_matched(node, f"/{key}/mocap/rigid_bodies")
        for speeds in SETS:
            for attempt in range(3):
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
                # A descriptor whose stream was not matched yet holds only the end of the window
                # (its own clear error): both measure the same drive again.
                late = [k for k, r in got.items() if "after the window start" in r.message]
                if not late or attempt == 2:
                    break
                print(f"{late}: stream not matched at the drive's start; driving again")
            for key, response in got.items():
                assert response.success, (key, response.message)
            full, fast = got["full"].behavior, got["fast"].behavior
            on, off = stamp_s(result.motors_on), stamp_s(result.motors_off)
            for b in (full, fast):  # the first and last frames are the motors-on/off instants
                assert stamp_s(b.start) == pytest.approx(on, abs=1e-6), (on, b)
                assert stamp_s(b.end) == pytest.approx(off, abs=1e-6), (off, b)
            assert math.hypot(full.dx, full.dy) > 0.01, "the robot barely moved: no test"
            assert abs(full.dx - fast.dx) <= 0.002 and abs(full.dy - fast.dy) <= 0.002, (
                speeds, full, fast)  # fmt: skip
            assert abs(math.degrees(full.dpsi - fast.dpsi)) <= 0.5, (speeds, full, fast)
            assert fast.stream_rate_hz == pytest.approx(300.0 / FAST_MOCAP_DIVISOR, rel=0.01)
            assert full.stream_rate_hz == pytest.approx(300.0, rel=0.01)
            assert fast.dropped_frames == 0 and full.dropped_frames == 0
            assert fast.frames == pytest.approx(full.frames / FAST_MOCAP_DIVISOR, abs=3)
    finally:
        driver.close()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()


DRIVER_FAULT = 2  # DriveMotors.Result.STATUS_DRIVER_FAULT


def measure_once(
    graph: Graph, rclpy_context: Any, fast: bool, speeds: list[int], divisor: int | None = None
) -> tuple[float, float, Any] | None:
    """One lab (seed 3, no noise) + driver + bridge + descriptor; one drive: on, off, behavior.

    ``divisor``: the stream's frequency divisor (default: the mode's, 30 fast, 1 real time).

    None when the drive ended in a driver fault (a strut's watchdog stopped it): the planner
    retries such a trial; here the robot has moved, so only a fresh lab starts from rest again.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from tensegrity_msgs.srv import ComputeBehavior

    label = ("fast" if fast else "rt") + ("" if divisor is None else f"_d{divisor}")
    stream = (FAST_RATE if fast else "AllFrames") if divisor is None else (
        f"FrequencyDivisor:{divisor}")  # fmt: skip
    folder = Path(tempfile.mkdtemp(prefix=f"tqd_fid_{label}_", dir="/tmp"))
    sock = folder / "bus.sock"
    port = free_port()
    # Fast: as fast as the graph keeps up, a divided stream (the demo's accelerated mode). Real
    # time: 1x, every 300 Hz frame (a real-time run's stream). Both with the driver's lockstep,
    # as the sim graph runs it (sim_lab.yaml).
    lab = graph.start("tensegrity_sim", "sim_lab", name=f"sim_lab_{label}", parameters={
        "qtm_port": port, "dbus_socket": str(sock), "seed": 3, "noise": "none",
        "real_time_factor": 0.0 if fast else 1.0, "max_mocap_lag": 0.25})  # fmt: skip
    assert lab.wait_for_log("sim_lab ready", 30.0), lab.log()
    graph.start("tensegrity_driver", "motor_driver", name=f"driver_{label}",
                parameters={"use_sim_time": True, "sim_lockstep": True},
                env={"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={sock}"})  # fmt: skip
    start_pair(graph, label, port, stream)
    driver = DriverClient(rclpy_context, f"fidelity_client_{label}")
    node = rclpy.create_node(f"fidelity_probe_{label}", context=rclpy_context)
    client = node.create_client(ComputeBehavior, f"/{label}/behavior/compute")
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        assert driver.wait_connected(60.0), graph.logs()
        assert client.wait_for_service(timeout_sec=30.0)
        wait_matched(node, f"/{label}/mocap/rigid_bodies")
        result = driver.drive(speeds, 4.0, timeout=60.0)
        if result.status == DRIVER_FAULT and "watchdog" in result.message:
            print(f"{label}: driver fault, retried with a fresh lab: {result.message}")
            return None
        assert result.status == 0, result.message
        on, off = stamp_s(result.motors_on), stamp_s(result.motors_off)
        future = client.call_async(
            ComputeBehavior.Request(start=result.motors_on, end=result.motors_off)
        )
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.done() and future.result().success, f"{label}: {future.result()}"
        return on, off, future.result().behavior
    finally:
        driver.close()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        graph.stop_all()


def stamp_s(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def physics_behavior(on: float, speeds: list[int], start: float, end: float, rate: float) -> Any:
    """The behavior the physics alone gives for a drive from ``on`` (ROS-free reference).

    The lab's robot (seed 3, no noise) at rest until ``on``, then ``speeds``; frames at ``rate``
    from ``start`` to ``end`` (the frames the descriptor used) through the same descriptor core.
    """
    import numpy as np

    from tensegrity_qd.core.descriptor import Frames, compute_behavior
    from tensegrity_sim.physics import NoiseModel, TensegrityPhysics
    from tensegrity_sim.robots import load_robot

    robot = load_robot()  # the lab's robot: sim_lab's default
    physics = TensegrityPhysics(robot.physics_config(body_names=("strut_1", "strut_2", "strut_3")),
                                NoiseModel.none(), 3)  # fmt: skip
    physics.step(on)
    physics.set_speeds(speeds)
    now = on
    stamps, positions, rotations = [], [], []
    for k in range(round((end - start) * rate) + 1):
        t = start + k / rate
        physics.step(max(0.0, t - now))  # the first frame's stamp may sit < 1 us before `on`
        now = max(now, t)
        bodies = physics.tracked_bodies()
        stamps.append(t)
        positions.append([b.position for b in bodies])
        rotations.append([b.rotation for b in bodies])
    frames = Frames(np.array(stamps), np.array(positions), np.array(rotations),
                    np.ones((len(stamps), 3), dtype=bool))  # fmt: skip
    return compute_behavior(frames)


@pytest.mark.timeout(300)
def test_fast_mode_measures_what_real_time_measures(graph: Graph, rclpy_context: Any) -> None:
    """Real time (1x, 300 Hz or divided) and fast mode (flat out, divided): each trial is the physics'.

    Flat out, the physics runs ahead of the graph; the driver's lockstep holds it at motors-on
    and motors-off, so a drive is exactly as long in the physics as stamped (4.000 s) and the
    behavior the graph measures is the one the physics alone gives for a drive started at that
    motors-on time (ROS-free reference, same seed, no noise): the same to 0.01 mm and 0.01 deg in
    both modes. (Until the sim graph's bridge stamped frames with their camera time, its offset
    anchored at the first frame could be a whole streamed frame early, 20 ms at divisor 6: every
    stamp looked exact, yet the window held the frames one period later, 0.1-3.6 mm off; see
    closing note 6.) (Comparing one real-time trial with one
    fast trial directly says nothing at the 2 mm level: the robot is chaotic in its start time,
    a start 1/300 s later moves a 4 s trial by 14 mm and 8 deg here, so two runs agree only when
    they start on the same physics step.)
    """
    speeds = [240, 180, 130]  # 57 mm in 4 s on the default robot (60 stalls: its dead zone is 119)
    # real time 300 Hz, flat out 10 Hz, and real time with a divided stream (30 Hz: a fleet's
    # `--mocap-divisor 10`, a third of the cost of 300 Hz per robot)
    for fast, divisor in ((False, None), (True, None), (False, RT_DIVISOR)):
        rate = 300.0 / (divisor or (FAST_MOCAP_DIVISOR if fast else 1))
        matched = False
        for _ in range(3):  # a driver fault is retried, as the planner does
            measured = measure_once(graph, rclpy_context, fast=fast, speeds=speeds,
                                    divisor=divisor)  # fmt: skip
            if measured is None:
                continue
            on, off, got = measured
            assert off - on == pytest.approx(4.0, abs=1e-6), (fast, on, off)
            # the lab's holds land on frames the stream carries: the behavior's first and last
            # frames are the motors-on and motors-off instants themselves, at any stream divisor
            assert stamp_s(got.start) == pytest.approx(on, abs=1e-6), (fast, got, on)
            assert stamp_s(got.end) == pytest.approx(off, abs=1e-6), (fast, got, off)
            assert math.hypot(got.dx, got.dy) > 0.01, "the robot barely moved: no test"
            assert got.stream_rate_hz == pytest.approx(rate, rel=0.01)
            ref = physics_behavior(on, speeds, stamp_s(got.start), stamp_s(got.end), rate)
            err_mm = 1000 * max(abs(got.dx - ref.dx), abs(got.dy - ref.dy))
            err_deg = abs(math.degrees(got.dpsi - ref.dpsi))
            print(f"{'fast' if fast else 'rt'} at {rate:g} Hz: graph vs physics {err_mm:.2f} mm, "
                  f"{err_deg:.2f} deg")  # fmt: skip
            assert err_mm <= 0.01 and err_deg <= 0.01, (fast, got, ref)
            matched = True
            break
        assert matched, "every drive ended in a driver fault"
