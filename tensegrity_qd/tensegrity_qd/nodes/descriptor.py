"""`behavior_descriptor` node: buffers the rigid-body stream and serves the behavior of a window.

Subscribes ``/mocap/rigid_bodies`` (tensegrity_msgs/RigidBodyArray, sensor-data QoS), keeps a
time-ordered store (:class:`tensegrity_qd.io.FrameStore`, the one frame decoder) and serves
``/behavior/compute`` (tensegrity_msgs/ComputeBehavior): ``b = (dX, dY, dPsi)`` between the
request's start and end stamps, in the robot frame at the start, with tracking quality. Each
computed behavior is also published on ``/behavior`` (tensegrity_msgs/Behavior).
"""

from __future__ import annotations

import math
import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from tensegrity_msgs.msg import Behavior, RigidBodyArray, TrialRecord
from tensegrity_msgs.srv import ComputeBehavior
from tensegrity_qd.core import FITTED, Frames, compute_behavior
from tensegrity_qd.io import FrameStore, stamp_seconds, to_stamp
from tensegrity_qd.nodes.common import run_node


class BehaviorDescriptorNode(Node):
    """Thin ROS shell around :func:`tensegrity_qd.core.descriptor.compute_behavior`."""

    def __init__(self) -> None:
        super().__init__("behavior_descriptor")
        self.body_names: list[str] = list(
            self.declare_parameter("bodies", ["strut_1", "strut_2", "strut_3"]).value
        )
        self.yaw_reference: str = self.declare_parameter("yaw_reference", "strut_1").value
        self.min_quality: float = self.declare_parameter("min_tracking_quality", 0.9).value
        buffer_seconds: float = self.declare_parameter("buffer_seconds", 120.0).value
        rate_hz: float = self.declare_parameter("expected_rate_hz", 300.0).value
        self.wait_timeout: float = self.declare_parameter("wait_timeout", 5.0).value
        self.rate_hz = float(rate_hz)
        self.min_frame_fraction: float = self.declare_parameter("min_frame_fraction", 0.1).value
        topic: str = self.declare_parameter("rigid_bodies_topic", "/mocap/rigid_bodies").value
        if self.yaw_reference != FITTED and self.yaw_reference not in self.body_names:
            raise ValueError(
                f"parameter yaw_reference={self.yaw_reference!r} is neither 'fitted' nor one of "
                f"bodies={self.body_names}"
            )
        if not 0.0 <= self.min_quality <= 1.0:
            raise ValueError(f"min_tracking_quality must be in 0..1, got {self.min_quality}")
        capacity = max(1000, int(buffer_seconds * rate_hz * 1.2))
        self.store = FrameStore(self.body_names, capacity)  # the one RigidBodyArray decoder
        self.unknown_warned: set[str] = set()
        self.create_subscription(
            RigidBodyArray,
            topic,
            self.on_frame,
            # Best effort like the sensor-data profile, but a deep queue: every frame of a burst
            # is kept (a depth of 5 lost two thirds of them on a loaded machine).
            QoSProfile(
                depth=int(self.declare_parameter("queue_depth", 2000).value),
                reliability=ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.VOLATILE,
                history=HistoryPolicy.KEEP_LAST,
            ),
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self.behavior_pub = self.create_publisher(Behavior, "/behavior", QoSProfile(depth=10))
        self.create_service(
            ComputeBehavior,
            "/behavior/compute",
            self.on_compute,
            callback_group=ReentrantCallbackGroup(),
        )
        self.get_logger().info(
            f"behavior_descriptor ready: bodies={self.body_names} yaw_reference="
            f"{self.yaw_reference} min_tracking_quality={self.min_quality} topic={topic}"
        )

    def on_frame(self, msg: RigidBodyArray) -> None:
        """Keep one mocap frame (decoded by :class:`tensegrity_qd.io.FrameStore`)."""
        for name in self.store.add(msg):
            if name not in self.unknown_warned:
                self.unknown_warned.add(name)
                self.get_logger().warning(f"ignoring unknown body '{name}' (not in bodies)")

    def window(self, start: float, end: float) -> Frames:
        """Frames of [start, end] as arrays."""
        return self.store.window(start, end)

    def on_compute(
        self, request: ComputeBehavior.Request, response: ComputeBehavior.Response
    ) -> ComputeBehavior.Response:
        """Wait (bounded) until the stream has passed `end`, then compute the behavior."""
        start = stamp_seconds(request.start)
        end = stamp_seconds(request.end)
        if not (math.isfinite(start) and math.isfinite(end)) or end <= start:
            response.success = False
            response.status = TrialRecord.STATUS_TRACKING_LOST
            response.message = f"invalid window: start {start:.3f} s, end {end:.3f} s"
            return response
        deadline = time.monotonic() + self.wait_timeout
        while time.monotonic() < deadline:
            latest = self.store.latest
            if latest is not None and latest >= end:
                break
            time.sleep(0.005)
        frames = self.window(start, end)
        oldest = self.store.oldest
        result = compute_behavior(frames, self.yaw_reference, self.body_names, self.min_quality)
        b = response.behavior
        b.dx, b.dy, b.dpsi = float(result.dx), float(result.dy), float(result.dpsi)
        b.tracking_quality = float(result.tracking_quality)
        b.frames = int(result.frames)
        b.start = to_stamp(result.start)
        b.end = to_stamp(result.end)
        ok, message = bool(result.ok), result.message
        expected = (end - start) * self.rate_hz
        if ok and self.min_frame_fraction > 0 and len(frames) < self.min_frame_fraction * expected:
            ok = False
            message = (
                f"only {len(frames)} mocap frames in the {end - start:.2f} s window, expected "
                f"about {expected:.0f} at {self.rate_hz:.0f} Hz (stream lagging or dropping)"
            )
        response.success = ok
        response.status = TrialRecord.STATUS_OK if ok else TrialRecord.STATUS_TRACKING_LOST
        if not ok and oldest is not None and oldest > start:
            message += f" (buffer starts at {oldest:.3f} s, after the window start)"
        response.message = message
        self.behavior_pub.publish(b)
        self.get_logger().info(
            f"behavior [{start:.3f}, {end:.3f}] s: dx={b.dx * 1000:.1f} mm dy={b.dy * 1000:.1f} mm "
            f"dpsi={math.degrees(b.dpsi):.1f} deg quality={b.tracking_quality:.3f} "
            f"frames={b.frames} ok={response.success} {message}"
        )
        return response


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT/SIGTERM."""
    run_node("behavior_descriptor", BehaviorDescriptorNode, args, threads=3)


if __name__ == "__main__":
    main()
