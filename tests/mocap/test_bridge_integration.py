"""qtm_bridge as its own process against the simulated QTM server in the test process."""

from __future__ import annotations

import math
import threading
import time
from functools import partial
from typing import Any

import numpy as np
import pytest
from harness import Graph, spin_executor_until
from scipy.spatial.transform import Rotation

from mocap_bridge.conversion import quaternion_angle
from tensegrity_sim.qtm_server import QtmServer

BODIES = ["strut_1", "strut_2", "strut_3"]


def truth(k: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(k)
    rotations = Rotation.random(3, random_state=k)
    return [(rng.uniform(-2.0, 2.0, 3), rotations[i].as_matrix()) for i in range(3)]


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_bridge_publishes_ground_truth_and_reconnects(graph: Graph, rclpy_context: Any) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    from tensegrity_msgs.msg import RigidBodyArray

    server = QtmServer(BODIES, port=0)
    server.start()
    ground: dict[int, list[tuple[np.ndarray, np.ndarray] | None]] = {}
    occluded = threading.Event()
    stop = threading.Event()

    fed: list[float] = []  # wall time of every frame fed (the feeder's own rate under load)

    def feed() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            fed.append(time.monotonic())
            bodies: list[tuple[np.ndarray, np.ndarray] | None] = list(truth(k))
            if occluded.is_set():
                bodies[1] = None
            ground[server.publish_frame(k * 3333, bodies)] = bodies
            time.sleep(1 / 300)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    bridge = graph.start(
        "mocap_bridge",
        "qtm_bridge",
        parameters={
            "port": server.port,
            "frame_id": "lab",
            "reconnect_initial_delay": 0.1,
            "reconnect_max_delay": 0.5,
            "stall_timeout": 0.5,
            "first_frame_timeout": 0.5,
            "diagnostics_period": 0.5,
        },
    )
    node = rclpy.create_node("mocap_probe", context=rclpy_context)
    arrays: list[Any] = []
    poses: list[Any] = []
    diags: list[Any] = []
    node.create_subscription(
        RigidBodyArray, "/mocap/rigid_bodies", arrays.append, qos_profile_sensor_data
    )
    node.create_subscription(
        PoseStamped, "/mocap/strut_2/pose", poses.append, qos_profile_sensor_data
    )
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)

    spin_until = partial(spin_executor_until, executor)

    try:
        assert spin_until(lambda: len(arrays) > 150, 30.0), bridge.log()
        occluded.set()
        mark = len(arrays)
        assert spin_until(lambda: len(arrays) > mark + 100, 10.0)
        occluded.clear()
        mark2 = len(arrays)
        assert spin_until(lambda: len(arrays) > mark2 + 60 and len(diags) > 2, 10.0)

        # Every message equals the ground truth of its frame; lost bodies are tracked=false/NaN.
        stamps_untracked = set()
        for msg in arrays:
            assert msg.header.frame_id == "lab"
            assert [b.name for b in msg.bodies] == BODIES
            expected = ground[msg.frame_number]
            assert msg.qtm_timestamp_us > 0
            for body, gt in zip(msg.bodies, expected, strict=True):
                if gt is None:
                    assert not body.tracked and math.isnan(body.pose.position.x)
                    stamps_untracked.add((msg.header.stamp.sec, msg.header.stamp.nanosec))
                    continue
                assert body.tracked
                p = body.pose.position
                assert np.allclose([p.x, p.y, p.z], gt[0], atol=1e-4, rtol=0)
                o = body.pose.orientation
                q = (o.x, o.y, o.z, o.w)
                assert quaternion_angle(q, Rotation.from_matrix(gt[1]).as_quat()) < 1e-4
        assert len(stamps_untracked) > 50
        # No PoseStamped for strut_2 in frames where it was lost; the others equal the array.
        assert poses
        assert all(
            (m.header.stamp.sec, m.header.stamp.nanosec) not in stamps_untracked for m in poses
        )
        assert all(m.header.frame_id == "lab" for m in poses)
        # Camera time mapped onto the ROS clock: stamps advance with the 3.333 ms frame spacing.
        a, b = arrays[10], arrays[40]
        dt = (b.header.stamp.sec - a.header.stamp.sec) + (
            b.header.stamp.nanosec - a.header.stamp.nanosec
        ) * 1e-9
        assert dt == pytest.approx((b.qtm_timestamp_us - a.qtm_timestamp_us) * 1e-6, abs=1e-6)
        status = diags[-1].status[0]
        values = {kv.key: kv.value for kv in status.values}
        assert values["state"] == "streaming"
        # the stream's rate as fed: 300 Hz nominal, less on a loaded machine (94 Hz seen in CI)
        recent = [t for t in fed if t > fed[-1] - 2.0]
        fed_hz = len(recent) / max(recent[-1] - recent[0], 1e-3)
        assert fed_hz / 3 < float(values["rate_hz"]) < fed_hz * 3, (values["rate_hz"], fed_hz)
        assert values["frames_dropped"] == "0"
        assert "tracked_fraction/strut_2" in values

        # QTM restart: the bridge reports it, publishes nothing meanwhile, then streams again.
        server.stop()
        assert spin_until(
            lambda: any(d.status[0].level == DiagnosticStatus.ERROR for d in diags[-3:]), 5.0
        )
        time.sleep(0.3)
        spin_until(lambda: False, 0.3)  # take what was sent before QTM went away (a backlog)
        count = len(arrays)
        spin_until(lambda: False, 0.5)
        assert len(arrays) == count  # never stale poses while QTM is away
        server.start()
        assert spin_until(lambda: len(arrays) > count + 50, 15.0), bridge.log()
        assert bridge.alive()
        assert "QTM closed the connection" in bridge.log() or "cannot connect" in bridge.log()
    finally:
        stop.set()
        feeder.join()
        executor.shutdown()
        node.destroy_node()
        server.stop()
    assert bridge.stop() == 0


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_bridge_started_before_qtm_logs_no_error_but_a_dead_qtm_does(graph: Graph) -> None:
    """QTM listening after the bridge is a clean start (no ERROR); QTM never listening is one."""
    import signal

    from tensegrity_bringup.demo import free_port

    port = free_port()
    early = graph.start(
        "mocap_bridge", "qtm_bridge",
        parameters={"port": port, "reconnect_initial_delay": 0.1, "reconnect_max_delay": 0.3,
                    "startup_grace": 30.0},
    )  # fmt: skip
    dead = graph.start(
        "mocap_bridge", "qtm_bridge",
        parameters={"port": free_port(), "reconnect_initial_delay": 0.1,
                    "reconnect_max_delay": 0.3, "startup_grace": 1.0},
        args=["--ros-args", "-r", "__node:=qtm_bridge_dead"], name="qtm_bridge_dead",
    )  # fmt: skip
    assert early.wait_for_log("waiting up to 30 s for QTM", timeout=30)
    with QtmServer(BODIES, port=port) as server:
        stop = threading.Event()

        def feed() -> None:
            k = 0
            while not stop.is_set():
                k += 1
                server.publish_frame(k * 3333, truth(k))
                time.sleep(1 / 300)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        try:
            assert early.wait_for_log("streaming 6d", timeout=30), early.log()
        finally:
            stop.set()
            feeder.join()
        early.signal(signal.SIGTERM)  # rclpy's own SIGTERM handler: a clean exit
        assert early.process.wait(timeout=15) == 0, early.log()
    assert "ERROR" not in early.log(), early.log()
    assert dead.wait_for_log("ERROR", timeout=30), dead.log()
