"""The driver's side of the lockstep: a hold the lab did not confirm is counted, never hidden.

In-process rclpy (one context, a test-unique domain): a SimLockstep with no lab answering, then
with a minimal lab that confirms every hold-now as the simulated lab does (HELD carries the time
asked). The counts go to the driver's ``stats_file`` that the demo sums into ``runs.jsonl``.
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture
def ros(domain_id: int) -> Iterator[Any]:
    """An rclpy context on this test's domain, spun in a thread; yields (context, executor)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from tensegrity_bringup.graph import dds_environment

    os.environ.update(dds_environment(os.environ))
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=context)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield context, executor
    finally:
        stop.set()
        thread.join(2.0)
        executor.shutdown()
        rclpy.shutdown(context=context)


def test_write_stats_is_whole_json_and_replaces(tmp_path: Path) -> None:
    from tensegrity_driver.sim_lockstep import write_stats

    path = tmp_path / "logs" / "motor_driver_stats.json"
    write_stats(path, {"holds_unconfirmed": 0})
    write_stats(path, {"holds_unconfirmed": 2})
    assert json.loads(path.read_text()) == {"holds_unconfirmed": 2}
    assert [p.name for p in path.parent.iterdir()] == ["motor_driver_stats.json"]  # no temp left


def test_an_unconfirmed_hold_is_counted_and_a_confirmed_one_is_not(ros: Any) -> None:
    import rclpy
    from rosgraph_msgs.msg import Clock

    from tensegrity_common import HELD_TOPIC, HOLD_TOPIC, LOCKSTEP_QOS
    from tensegrity_driver.sim_lockstep import SimLockstep

    context, executor = ros
    driver = rclpy.create_node("lockstep_driver", context=context)
    executor.add_node(driver)
    lockstep = SimLockstep(driver, timeout=0.3)
    assert lockstep.stats()["holds_unconfirmed"] == 0
    # no lab: each hold-now times out, is reported False and counted
    assert lockstep.hold_now() is False
    assert lockstep.hold_now() is False
    assert lockstep.stats() == {"holds_confirmed": 0, "holds_unconfirmed": 2, "timeout_s": 0.3}

    # a lab that confirms every hold-now (a time > 0) with the time asked
    lab = rclpy.create_node("lockstep_lab", context=context)
    held_pub = lab.create_publisher(Clock, HELD_TOPIC, LOCKSTEP_QOS)
    lab.create_subscription(Clock, HOLD_TOPIC,
                            lambda m: held_pub.publish(m) if m.clock.sec or m.clock.nanosec
                            else None, LOCKSTEP_QOS)  # fmt: skip
    executor.add_node(lab)
    lockstep.timeout = 5.0
    confirmed = False
    for _ in range(20):  # the first hold-nows may go out before discovery matched the two
        if lockstep.hold_now():
            confirmed = True
            break
    assert confirmed, lockstep.stats()
    unconfirmed_before = lockstep.holds_unconfirmed
    assert lockstep.hold_now() is True
    assert lockstep.holds_confirmed == 2
    assert lockstep.holds_unconfirmed == unconfirmed_before  # a confirmed hold adds none
