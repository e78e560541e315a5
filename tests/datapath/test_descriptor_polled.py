"""A descriptor that polls its stream (poll_period, the default) gives what one on callbacks gives.

Two behavior_descriptor processes, one polled every 50 ms and one with a callback per wake-up
(poll_period 0), get the same 300 Hz RigidBodyArray stream (reliable, like the sim graph): every
behavior field of a window is equal, and a compute asked before the stream reached its end is
answered by the polled one once the frames arrive (the wait_poll_period path).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import pytest
from harness import Graph, wait_until

pytestmark = pytest.mark.integration

RATE = 300.0
NAMES = ("strut_1", "strut_2", "strut_3")


def frame(i: int) -> bytes:
    """Frame i of a robot moving 0.1 m/s along x while turning 0.2 rad/s (float32 values)."""
    from mocap_bridge.cdr import RigidBodyArrayEncoder

    t = i / RATE
    yaw = 0.2 * t
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    bodies = []
    for k in range(3):
        angle = yaw + 2.0944 * k
        position = (0.1 * t + 0.05 * math.cos(angle), 0.05 * math.sin(angle), 0.1)
        bodies.append((position, q, True, 0.0))
    stamp_ns = 100_000_000_000 + round(t * 1e9)
    return RigidBodyArrayEncoder("mocap", NAMES).encode(
        stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000, i + 1, round(t * 1e6), bodies)


def test_polled_and_callback_descriptors_give_the_same_behavior(
    graph: Graph, rclpy_context: Any
) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from tensegrity_msgs.msg import RigidBodyArray
    from tensegrity_msgs.srv import ComputeBehavior

    modes = {"polled": 0.05, "callback": 0.0}
    procs = {ns: graph.start("tensegrity_qd", "behavior_descriptor",
                             args=["--ros-args", "-r", f"__ns:=/{ns}"],
                             parameters={"poll_period": period, "reliable": True,
                                         "queue_depth": 5000})
             for ns, period in modes.items()}  # fmt: skip
    for proc in procs.values():
        assert proc.wait_for_log("behavior_descriptor ready", 30.0), proc.log()
    assert "polled every 0.05 s" in procs["polled"].log()
    assert "a callback per wake-up" in procs["callback"].log()
    node = rclpy.create_node("descriptor_probe", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)  # fmt: skip
        pubs = {ns: node.create_publisher(RigidBodyArray, f"/{ns}/mocap/rigid_bodies", qos)
                for ns in modes}  # fmt: skip
        clients = {ns: node.create_client(ComputeBehavior, f"/{ns}/behavior/compute")
                   for ns in modes}  # fmt: skip
        assert wait_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 20.0)
        assert all(c.wait_for_service(timeout_sec=20.0) for c in clients.values())

        def publish(first: int, last: int) -> None:
            start = time.monotonic()
            for i in range(first, last):
                raw = frame(i)
                for pub in pubs.values():
                    pub.publish(raw)
                ahead = start + (i - first + 1) / RATE - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)

        def ask(start: float, end: float) -> dict[str, Any]:
            futures = {}
            for ns, client in clients.items():
                req = ComputeBehavior.Request()
                req.start.sec, req.start.nanosec = int(start), round((start % 1) * 1e9)
                req.end.sec, req.end.nanosec = int(end), round((end % 1) * 1e9)
                futures[ns] = client.call_async(req)
            return futures

        publish(0, 900)  # 3 s of stream: 100.0 .. 102.997 s
        futures = ask(100.5, 102.5)
        assert wait_until(lambda: all(f.done() for f in futures.values()), 15.0)
        got = {ns: f.result() for ns, f in futures.items()}
        for ns, response in got.items():
            assert response.success, (ns, response.message)
        a, b = got["polled"].behavior, got["callback"].behavior
        assert a.frames == b.frames == 601  # 100.5 .. 102.5 s at 300 Hz, both bounds included
        assert (a.dx, a.dy, a.dpsi, a.tracking_quality, a.dropped_frames, a.stream_rate_hz) == (
            b.dx, b.dy, b.dpsi, b.tracking_quality, b.dropped_frames, b.stream_rate_hz)
        assert abs(a.dpsi - 0.4) < 1e-3 and abs(math.hypot(a.dx, a.dy) - 0.2) < 0.05

        # asked before the stream reached the end: answered once the frames are in
        futures = ask(103.0, 104.0)
        time.sleep(0.3)
        assert not any(f.done() for f in futures.values())
        publish(900, 1350)  # up to 104.497 s
        assert wait_until(lambda: all(f.done() for f in futures.values()), 15.0)
        late = {ns: f.result() for ns, f in futures.items()}
        assert late["polled"].success and late["callback"].success, late
        assert late["polled"].behavior.frames == late["callback"].behavior.frames == 301
        assert late["polled"].behavior.dpsi == late["callback"].behavior.dpsi
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
