"""`behavior_descriptor` node: buffers the rigid-body stream and serves the behavior of a window.

Subscribes ``/mocap/rigid_bodies`` (tensegrity_msgs/RigidBodyArray) as raw CDR and decodes it
with the one decoder offline tools use (:class:`tensegrity_qd.io.FrameStore`), keeps a
time-ordered store and serves ``/behavior/compute`` (tensegrity_msgs/ComputeBehavior): ``b = (dX, dY, dPsi)``
between the request's start and end stamps, in the robot frame at the start, with tracking
quality and frame accounting: frames counted against the QTM frame numbers (gaps = drops) and the
rate of the stream actually received (a divided stream is expected at its own rate). A window
holding fewer than ``min_frame_fraction`` of its expected frames fails. Each computed behavior is
also published on ``/behavior`` (tensegrity_msgs/Behavior).

One thread: frames wait in the middleware's queue and a steady timer takes them all every
``poll_period`` (20 Hz: no wake-up per frame, see :mod:`tensegrity_common.polling`), every
``wait_poll_period`` while a compute waits for the stream to pass its ``end``; ``poll_period`` 0
takes them with a callback per wake-up as before. The service is a coroutine that yields to the
executor while the stream catches up with ``end``. The frames, their order and the behaviors are
the same either way.
"""

from __future__ import annotations

import math
import time

from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from tensegrity_common import PolledSubscription, answer_coroutines
from tensegrity_msgs.msg import Behavior, RigidBodyArray, TrialRecord
from tensegrity_msgs.srv import ComputeBehavior
from tensegrity_qd.core import FITTED, compute_behavior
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
        self.min_frame_fraction: float = self.declare_parameter("min_frame_fraction", 0.9).value
        topic: str = self.declare_parameter("rigid_bodies_topic", "mocap/rigid_bodies").value
        reliable = bool(self.declare_parameter("reliable", False).value)
        self.drain_limit = int(self.declare_parameter("drain_limit", 500).value)
        # s, steady clock; 0: a callback per executor wake-up (every frame at real time)
        self.poll_period = float(self.declare_parameter("poll_period", 0.05).value)
        self.wait_poll_period = float(self.declare_parameter("wait_poll_period", 0.002).value)
        if self.yaw_reference != FITTED and self.yaw_reference not in self.body_names:
            raise ValueError(
                f"parameter yaw_reference={self.yaw_reference!r} is neither 'fitted' nor one of "
                f"bodies={self.body_names}"
            )
        if not 0.0 <= self.min_quality <= 1.0:
            raise ValueError(f"min_tracking_quality must be in 0..1, got {self.min_quality}")
        if not 0.0 <= self.min_frame_fraction <= 1.0:
            raise ValueError(f"min_frame_fraction must be in 0..1, got {self.min_frame_fraction}")
        if self.poll_period < 0 or (self.poll_period > 0 and not self.wait_poll_period > 0):
            raise ValueError(f"poll_period must be >= 0 and wait_poll_period > 0, got "
                             f"{self.poll_period} and {self.wait_poll_period}")  # fmt: skip
        # capacity from the camera rate: the largest stream a divided one can be
        # the one RigidBodyArray decoder
        self.store = FrameStore(self.body_names, max(1000, int(buffer_seconds * rate_hz * 1.2)))
        self.warned: set[str] = set()
        self.receiving = False  # a mocap frame has arrived
        self.waiters: list[tuple[float, Future]] = []  # (end stamp, future) of pending computes
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        # One thread runs everything, but a compute waiting for the stream must not block the
        # frames it waits for, nor its timeout timer: every entity in one reentrant group.
        self.group = ReentrantCallbackGroup()
        # Best effort like the sensor-data profile (or reliable, when the bridge offers it), with a
        # deep queue: every frame of a burst is kept.
        qos = QoSProfile(
            depth=int(self.declare_parameter("queue_depth", 2000).value),
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE,
            history=HistoryPolicy.KEEP_LAST,
        )
        self.polled: PolledSubscription | None = None
        if self.poll_period > 0:  # the queue (queue_depth frames) holds many poll periods
            self.polled = PolledSubscription(self, RigidBodyArray, topic, qos, role="mocap")
            self.create_timer(self.poll_period, self.poll, callback_group=self.group,
                              clock=self.steady)  # fmt: skip
        else:
            self.subscription = self.create_subscription(
                RigidBodyArray, topic, self.on_frame, qos, raw=True, callback_group=self.group
            )
        self.behavior_pub = self.create_publisher(Behavior, "behavior", QoSProfile(depth=10))
        answer_coroutines(self, self.create_service(
            ComputeBehavior, "behavior/compute", self.on_compute, callback_group=self.group
        ))  # fmt: skip
        self.get_logger().info(
            f"behavior_descriptor ready: bodies={self.body_names} yaw_reference="
            f"{self.yaw_reference} min_tracking_quality={self.min_quality} "
            f"min_frame_fraction={self.min_frame_fraction} topic={topic} "
            f"({'reliable' if reliable else 'best effort'}, "
            f"{f'polled every {self.poll_period:g} s' if self.polled else 'a callback per wake-up'})"
        )

    def poll(self) -> None:
        """Store every frame queued since the last poll (the timers' callback)."""
        if self.polled is None:
            return
        try:
            taken = self.polled.drain(self.add)
        except Exception:  # subscription or context gone at shutdown
            return
        if taken:
            self.received()

    def on_frame(self, raw: bytes) -> None:
        """Store this frame and whatever else is queued (``poll_period`` 0: one wake-up a burst)."""
        self.add(raw)
        handle = self.subscription.handle
        try:
            with handle:
                for _ in range(self.drain_limit):
                    taken = handle.take_message(RigidBodyArray, True)
                    if taken is None:
                        break
                    self.add(taken[0])
        except Exception:  # subscription destroyed at shutdown
            return
        self.received()

    def received(self) -> None:
        """After new frames: the first one is logged, computes waiting for them go on."""
        latest = self.store.latest
        if not self.receiving and latest is not None:
            self.receiving = True  # once: a user (or a test) sees the stream arrive
            self.get_logger().info(f"first mocap frame received (stamp {latest:.3f} s)")
        if self.waiters and latest is not None:
            for end, future in self.waiters:
                if latest >= end and not future.done():
                    future.set_result(True)

    def add(self, raw: bytes) -> None:
        """Decode and store one frame (malformed ones logged once per kind)."""
        try:
            unknown = self.store.add(raw)
        except ValueError as exc:
            if "malformed" not in self.warned:
                self.warned.add("malformed")
                self.get_logger().warning(f"ignoring a malformed mocap frame: {exc}")
            return
        for name in unknown:
            if name not in self.warned:
                self.warned.add(name)
                self.get_logger().warning(f"ignoring unknown body '{name}' (not in bodies)")

    async def wait_for_stream(self, end: float) -> None:
        """Until the stream passed `end` or `wait_timeout` (steady clock) elapsed."""
        self.poll()  # what is queued already
        latest = self.store.latest
        if latest is not None and latest >= end:
            return
        future = Future()
        entry = (end, future)
        self.waiters.append(entry)
        timer = self.create_timer(
            self.wait_timeout,
            lambda: future.done() or future.set_result(False),
            callback_group=self.group,
            clock=self.steady,
        )
        timers = [timer]
        if self.polled is not None:  # the frames up to `end` as soon as they are queued
            timers.append(self.create_timer(self.wait_poll_period, self.poll,
                                            callback_group=self.group, clock=self.steady))  # fmt: skip
        try:
            await future
        finally:
            for t in timers:
                self.destroy_timer(t)
            self.waiters.remove(entry)

    async def on_compute(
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
        await self.wait_for_stream(end)
        t0 = time.perf_counter()
        frames, acct = self.store.accounted_window(start, end)
        oldest = self.store.oldest
        result = compute_behavior(frames, self.yaw_reference, self.body_names, self.min_quality)
        b = response.behavior
        b.dx, b.dy, b.dpsi = float(result.dx), float(result.dy), float(result.dpsi)
        b.tracking_quality = float(result.tracking_quality)
        b.frames = int(result.frames)
        b.dropped_frames = int(acct.dropped)
        b.stream_rate_hz = float(acct.stream_rate_hz)
        b.start = to_stamp(result.start)
        b.end = to_stamp(result.end)
        ok, message = bool(result.ok), result.message
        if ok and acct.fraction < self.min_frame_fraction:
            ok = False
            message = (
                f"only {acct.frames} mocap frames in the {end - start:.2f} s window, expected "
                f"about {acct.expected:.0f} at {acct.stream_rate_hz:.1f} Hz "
                f"({acct.dropped} dropped by QTM frame number; stream lagging or dropping)"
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
            f"frames={b.frames} dropped={b.dropped_frames} rate={b.stream_rate_hz:.1f} Hz "
            f"ok={response.success} ({(time.perf_counter() - t0) * 1e3:.1f} ms) {message}"
        )
        return response


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT/SIGTERM (one thread: see the module docstring)."""
    run_node("behavior_descriptor", BehaviorDescriptorNode, args, threads=1)


if __name__ == "__main__":
    main()
