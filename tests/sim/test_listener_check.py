"""sim_lab's ground truth is built only while someone listens (`ListenerCheck`).

The check asks the middleware at most once per period; a subscriber that appears is seen at the
next check; a count that cannot be taken (shutdown) counts as listened (publish as before).
"""

from __future__ import annotations

import time
from typing import Any

from std_msgs.msg import String

from tensegrity_sim.sim_lab_node import ListenerCheck


def test_asks_once_per_period_and_follows_the_count() -> None:
    counts = [0, 0, 2, 0]
    asked: list[int] = []

    def count() -> int:
        asked.append(1)
        return counts[len(asked) - 1]

    check = ListenerCheck(count, period=0.25)
    assert check(100.0) is False and len(asked) == 1
    assert check(100.2) is False and len(asked) == 1  # within the period: not asked again
    assert check(100.25) is False and len(asked) == 2
    assert check(100.6) is True and len(asked) == 3  # a subscriber appeared
    assert check(100.7) is True and len(asked) == 3
    assert check(101.0) is False and len(asked) == 4  # and left


def test_a_failing_count_counts_as_listened() -> None:
    def count() -> int:
        raise RuntimeError("context shut down")

    assert ListenerCheck(count)(0.0) is True


def test_a_real_publisher_is_listened_once_a_subscriber_is_discovered(rclpy_context: Any) -> None:
    import rclpy

    node = rclpy.create_node("truth_like", context=rclpy_context)
    other = rclpy.create_node("viewer_like", context=rclpy_context)
    try:
        pub = node.create_publisher(String, "listener_check_topic", 10)
        check = ListenerCheck(pub.get_subscription_count, period=0.0)
        assert check(time.monotonic()) is False
        other.create_subscription(String, "listener_check_topic", lambda _m: None, 10)
        deadline = time.monotonic() + 10.0
        while not check(time.monotonic()) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert check(time.monotonic()) is True
    finally:
        node.destroy_node()
        other.destroy_node()
