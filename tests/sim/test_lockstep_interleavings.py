"""The lab's lockstep against a driver on a loaded machine (issue 27): interleavings made on purpose.

A test node speaks the driver's hold protocol (tensegrity_driver/sim_lockstep.py) to the real
`sim_lab`, one robot and a fleet's robot_1 (robot_2 without a schedule runs on), on a schedule
(rest 0.5 s): after each drive's end it
sends the next drive's hold-now stamped with that motors-off (as a driver whose /clock has not
moved on yet), once 60 ms after the release (the lab ran on meanwhile) and once right behind it
(both reach the lab while it holds at the end). Every drive must be confirmed at exactly one rest
after the previous motors-off, and the lab confirms hold-nows only (no confirmation a driver could
take for its next hold-now). Before the fix the first drive after a quick hand-off started 0.04-0.14
s after the motors-off, or the lab kept holding and confirmed nothing. With 2 robots the lab once
held only robot_1's world at its start (robot_2's ran on), so the hold-now 60 ms late started it
later on the lab clock (gaps [0.68, 0.5]); now the whole lab holds at any robot's scheduled start.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import threading
import time
from pathlib import Path

import pytest
from harness import Graph, reserve_domain_id, wait_until
from sim.sim_clients import free_port

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(shutil.which("dbus-daemon") is None, reason="needs dbus-daemon (dbus)"),
]

REST_S = 0.5
DRIVE_NS = 1_000_000_000  # 1 s drives: a whole number of frames


@pytest.mark.timeout(180)
@pytest.mark.parametrize("robots", [1, 2])
def test_a_quick_hand_off_starts_one_rest_after_the_end(robots: int, tmp_path: Path) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from tensegrity_bringup.graph import dds_environment
    from tensegrity_common import HELD_TOPIC, HOLD_TOPIC, LOCKSTEP_QOS, REST_TOPIC, robot_topic

    ns = "robot_1" if robots > 1 else ""
    (tmp_path / "logs").mkdir()
    with reserve_domain_id() as domain:
        graph = Graph(domain, tmp_path / "logs")
        os.environ.update(dds_environment(os.environ))
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        try:
            lab = graph.start("tensegrity_sim", "sim_lab", parameters={
                "robots": robots, "qtm_port": free_port(), "dbus_socket": str(tmp_path / "bus"),
                "noise": "none", "seed": 0, "real_time_factor": 0.0, "max_mocap_lag": 0.0})  # fmt: skip
            assert lab.wait_for_log("sim_lab ready", 60.0), lab.log()
            node = rclpy.create_node("loaded_driver", context=context)
            held: list[int] = []
            clock = [0]
            cond = threading.Condition()

            def ns_of(msg: Clock) -> int:
                return int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec)

            def on_held(msg: Clock) -> None:
                with cond:
                    held.append(ns_of(msg))
                    cond.notify_all()

            def on_clock(msg: Clock) -> None:
                with cond:
                    clock[0] = max(clock[0], ns_of(msg))
                    cond.notify_all()

            hold = node.create_publisher(Clock, robot_topic(HOLD_TOPIC, ns), LOCKSTEP_QOS)
            rest = node.create_publisher(Float64, robot_topic(REST_TOPIC, ns), LOCKSTEP_QOS)
            node.create_subscription(Clock, robot_topic(HELD_TOPIC, ns), on_held, LOCKSTEP_QOS)
            node.create_subscription(Clock, "/clock", on_clock, 10)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)

            def spin() -> None:
                with contextlib.suppress(Exception):  # ends at the context's shutdown
                    executor.spin()

            threading.Thread(target=spin, daemon=True).start()
            assert wait_until(lambda: bool(hold.get_subscription_count()
                                           and rest.get_subscription_count()), 60.0)  # fmt: skip

            def send(stamp_ns: int) -> None:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
                hold.publish(msg)

            def confirmed(count: int) -> int:
                with cond:
                    assert cond.wait_for(lambda: len(held) > count, 30.0), (held, lab.log())
                    return held[count]

            rest.publish(Float64(data=REST_S))
            assert lab.wait_for_log("deterministic schedule from", 30.0), lab.log()
            starts: list[int] = []
            ends: list[int] = []
            send(max(1, clock[0]))  # the first drive: hold now, at the schedule's first start
            for hand_off in ("after 60 ms", "together", None):
                starts.append(confirmed(len(starts)))
                end = starts[-1] + DRIVE_NS
                send(end)
                with cond:
                    assert cond.wait_for(lambda e=end: clock[0] >= e, 30.0), lab.log()  # type: ignore[misc]
                ends.append(end)
                time.sleep(0.1)  # a confirmation of the end hold, if the lab sent one, is here
                send(0)  # motors off: release
                if hand_off is None:
                    break
                if hand_off == "after 60 ms":
                    time.sleep(0.06)
                send(end)  # the next drive's hold-now, the driver's clock still at the motors-off
            with cond:
                confirmations = list(held)
        finally:
            context.try_shutdown()
            graph.stop_all()
    gaps = [(s - e) / 1e9 for e, s in zip(ends, starts[1:], strict=False)]
    print(f"robots {robots}: drives confirmed at {[s / 1e9 for s in starts]} s, each "
          f"{gaps} s after the previous motors-off (rest {REST_S} s)")
    assert len(starts) == 3 and len(gaps) == 2
    assert gaps == [pytest.approx(REST_S, abs=1e-6)] * 2, gaps
    assert confirmations == starts, "the lab confirmed something other than the hold-nows"
