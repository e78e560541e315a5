"""sim_lab's pacing stream: the newest mocap stamp taken when the lab checks, not per message.

`SimLabNode.poll_mocap` takes each robot's newest /mocap/rigid_bodies message from a depth-1
subscription nobody spins: its header stamp, and when it arrived (the middleware's reception
time on the monotonic clock), as the per-message callback it replaces remembered them.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace
from typing import Any

from rclpy.qos import QoSProfile, ReliabilityPolicy

from tensegrity_msgs.msg import RigidBodyArray
from tensegrity_sim.sim_lab_node import SimLabNode


def test_the_newest_stamp_and_its_arrival_are_taken(rclpy_context: Any) -> None:
    import rclpy

    graph = rclpy.create_node("bridge_like", context=rclpy_context)
    lab = rclpy.create_node("lab_like", context=rclpy_context)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = graph.create_publisher(RigidBodyArray, "mocap/rigid_bodies", reliable)
    sub = lab.create_subscription(RigidBodyArray, "mocap/rigid_bodies", lambda _m: None,
                                  QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
                                  raw=True)  # fmt: skip
    robot = SimpleNamespace(pacing=sub, mocap_stamp=math.nan, mocap_seen=0.0)
    fake = SimpleNamespace(robots=[robot, SimpleNamespace(pacing=None)])
    try:
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        SimLabNode.poll_mocap(fake)  # type: ignore[arg-type]
        assert math.isnan(robot.mocap_stamp) and robot.mocap_seen == 0.0  # nothing yet

        for k in range(1, 6):  # frames at 12.0 + k/300 s
            msg = RigidBodyArray()
            msg.header.stamp.sec, msg.header.stamp.nanosec = 12, round(k / 300 * 1e9)
            pub.publish(msg)
            time.sleep(0.01)
        sent = time.monotonic()
        time.sleep(0.4)  # arrived 0.4 s before the lab looks
        SimLabNode.poll_mocap(fake)  # type: ignore[arg-type]
        assert robot.mocap_stamp == 12 + round(5 / 300 * 1e9) * 1e-9  # the newest, exactly
        assert sent - 0.1 <= robot.mocap_seen <= sent + 0.05, (robot.mocap_seen - sent)

        seen = robot.mocap_seen
        SimLabNode.poll_mocap(fake)  # type: ignore[arg-type]
        assert robot.mocap_seen == seen  # nothing new: a quiet stream stays quiet
    finally:
        lab.destroy_node()
        graph.destroy_node()
