"""SideSpinner + relay_sim_clock: a MultiThreadedExecutor node whose /clock runs on a helper.

The motor driver's /clock, state and diagnostics timers run on a hidden helper node spun by the
EventsExecutor (tensegrity_common.node_shell): its own node must keep exactly rclpy's sim-time
behaviour (the clock follows /clock, jump callbacks fire, use_sim_time set at run time is
followed) without subscribing /clock itself.
"""

from __future__ import annotations

import threading
import time

from harness import wait_until


def test_relayed_clock_follows_clock_and_use_sim_time(rclpy_context):
    import rclpy
    from rclpy.clock import JumpThreshold
    from rclpy.duration import Duration
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock as ClockMsg

    from tensegrity_common import SideSpinner, relay_sim_clock

    owner = rclpy.create_node(
        "owner", context=rclpy_context,
        parameter_overrides=[Parameter("use_sim_time", value=True)],
    )  # fmt: skip
    side = SideSpinner(owner, "clock")
    relay_sim_clock(owner, side.node)
    ticks: list[int] = []
    side.node.create_timer(0.05, lambda: ticks.append(1))
    side.start()
    executor = MultiThreadedExecutor(num_threads=2, context=rclpy_context)
    executor.add_node(owner)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    peer = rclpy.create_node("clock_peer", context=rclpy_context)
    pub = peer.create_publisher(ClockMsg, "/clock", QoSProfile(depth=10))
    jumps: list[int] = []
    clock = owner.get_clock()
    threshold = JumpThreshold(
        min_forward=Duration(nanoseconds=1), min_backward=None, on_clock_change=True
    )

    def publish(t: float) -> None:
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = int(t), round((t % 1) * 1e9)
        pub.publish(msg)

    try:
        # rclpy's TimeSource subscribes /clock on the node itself; relayed, only the helper does
        assert "/clock" not in [s.topic_name for s in owner.subscriptions]
        assert [s.topic_name for s in side.node.subscriptions] == ["/clock"]
        assert side.node.get_name() == "_owner_clock"
        with clock.create_jump_callback(threshold, post_callback=lambda _: jumps.append(1)):
            assert wait_until(
                lambda: (publish(42.5), clock.now().nanoseconds == 42_500_000_000)[1], 10.0
            )
            assert jumps, "no jump callback for a /clock step"
        assert owner.get_clock().ros_time_is_active
        assert wait_until(lambda: len(ticks) >= 5, 5.0), ticks  # the helper's timers run
        # use_sim_time off at run time: system time again, and the helper unsubscribes
        owner.set_parameters([Parameter("use_sim_time", value=False)])
        assert list(side.node.subscriptions) == []
        assert abs(clock.now().nanoseconds * 1e-9 - time.time()) < 5.0
        # and on again: /clock followed again
        owner.set_parameters([Parameter("use_sim_time", value=True)])
        assert [s.topic_name for s in side.node.subscriptions] == ["/clock"]
        assert wait_until(
            lambda: (publish(77.25), clock.now().nanoseconds == 77_250_000_000)[1], 10.0
        )
    finally:
        stop.set()
        spinner.join(5.0)
        side.close()
        executor.shutdown(2.0)
        peer.destroy_node()
        owner.destroy_node()
    assert not spinner.is_alive()


def test_a_raising_helper_callback_stops_the_owner(rclpy_context):
    """A helper callback that raises ends the helper's thread and turns ``ok()`` false, so the
    owner's ``spin_until_stopped(running=side.ok)`` returns (the driver then stops its motors)."""
    import rclpy

    from tensegrity_common import SideSpinner, make_executor, spin_until_stopped

    owner = rclpy.create_node("owner_fails", context=rclpy_context)
    side = SideSpinner(owner, "clock")
    calls: list[int] = []

    def boom() -> None:
        calls.append(1)
        raise ValueError("timer callback failed")

    side.node.create_timer(0.05, boom)
    executor = make_executor(context=rclpy_context)
    executor.add_node(owner)
    stop = threading.Event()
    try:
        assert side.ok() and side.error is None
        side.start()
        t0 = time.monotonic()
        spin_until_stopped(executor, stop, running=side.ok, step=0.05)
        assert time.monotonic() - t0 < 5.0
        assert not stop.is_set()  # it ended because the helper failed
        assert not side.ok()
        assert isinstance(side.error, ValueError) and "timer callback failed" in str(side.error)
        assert len(calls) == 1  # the thread ended with the first failure
        time.sleep(0.2)
        assert len(calls) == 1
    finally:
        side.close()
        executor.shutdown(2.0)
        owner.destroy_node()
