"""Integration: replay a trial bag into a live behavior_descriptor running on sim time."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import pytest
from harness import Graph, wait_until
from offline.synth import make_experiment

from tensegrity_qd.io import collect_bags

pytestmark = pytest.mark.integration
RATE = "0.25"


class Probe:
    """Test-side node: /clock subscriber and /behavior/compute client."""

    def __init__(self, context: Any) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        from tensegrity_msgs.srv import ComputeBehavior

        self.node = rclpy.create_node("replay_probe", context=context)
        self.clock_ns: list[int] = []
        self.node.create_subscription(
            Clock, "/clock",
            lambda m: self.clock_ns.append(m.clock.sec * 10**9 + m.clock.nanosec),
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
        )  # fmt: skip
        self.client = self.node.create_client(ComputeBehavior, "/behavior/compute")
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def compute(self, record: dict[str, Any]) -> Any:
        from tensegrity_msgs.srv import ComputeBehavior

        assert self.client.wait_for_service(timeout_sec=15.0), "/behavior/compute not available"
        req = ComputeBehavior.Request()
        req.start.sec, req.start.nanosec = (
            record["motors_on"]["sec"],
            record["motors_on"]["nanosec"],
        )
        req.end.sec, req.end.nanosec = record["motors_off"]["sec"], record["motors_off"]["nanosec"]
        future = self.client.call_async(req)
        assert wait_until(future.done, 15.0), "/behavior/compute timed out"
        return future.result()

    def shutdown(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()


def test_replayed_trial_gives_the_recorded_behavior(
    graph: Graph, rclpy_context: Any, tmp_path: Path
) -> None:
    # The descriptor subscribes with sensor-data QoS (depth 5): on a loaded machine it loses
    # frames above a few tens of Hz, live and in replay alike, so the replay runs slowly here.
    exp = make_experiment(tmp_path / "exp", n_shared=2, n_arm=1, duration=1.0, rate_hz=50.0,
                          lose_trial=None)  # fmt: skip
    bags, problems = collect_bags([exp])
    assert not problems
    bag = next(b for b in bags if b.trial_record and b.trial_record["status"] == 0)
    record = bag.trial_record
    assert record is not None
    desc = graph.start(
        "tensegrity_qd",
        "behavior_descriptor",
        parameters={"use_sim_time": True, "expected_rate_hz": 50.0},
    )
    assert desc.wait_for_log("behavior_descriptor ready", 30.0), desc.log()
    probe = Probe(rclpy_context)
    try:
        replay = graph.start("tensegrity_qd", "replay",
                             args=[str(bag.path), "--rate", RATE, "--wait-for-subscribers", "1",
                                   "--wait-timeout", "20"])  # fmt: skip
        publishers: set[int] = set()

        def watch() -> bool:
            publishers.add(probe.node.count_publishers("/mocap/rigid_bodies"))
            return not replay.alive()

        assert wait_until(watch, 40.0), replay.log()
        assert replay.process.returncode == 0, replay.log()
        assert "replay done" in replay.log()
        response = probe.compute(record)
        live = record["behavior"]
        got = response.behavior
        assert response.success, response.message
        assert max(publishers) <= 1, f"another publisher on the test domain: {publishers}"
        assert got.frames >= 0.8 * live["frames"], (got.frames, live["frames"])
        assert abs(got.dx - live["dx"]) < 1e-3 and abs(got.dy - live["dy"]) < 1e-3
        assert abs(math.degrees(got.dpsi - live["dpsi"])) < 0.1
        # /clock followed the recording's log times, ending at its last message
        last_log = max(t for _, _, t, _ in bag.raw_messages())
        assert wait_until(lambda: bool(probe.clock_ns) and probe.clock_ns[-1] == last_log, 5.0), (
            probe.clock_ns[-3:], last_log)  # fmt: skip
        assert all(a <= b for a, b in zip(probe.clock_ns, probe.clock_ns[1:], strict=False))
        assert probe.clock_ns[0] >= bag.start_ns
    finally:
        probe.shutdown()


def test_replay_bad_input_is_a_clear_error(graph: Graph, tmp_path: Path) -> None:
    proc = graph.start("tensegrity_qd", "replay", args=[str(tmp_path / "missing"), "--delay", "0"])
    assert wait_until(lambda: not proc.alive(), 20.0)
    assert proc.process.returncode == 2
    log = proc.log()
    assert "does not exist" in log and "no readable trial bag" in log
    proc = graph.start("tensegrity_qd", "replay", args=[str(tmp_path), "--rate", "0"])
    assert wait_until(lambda: not proc.alive(), 20.0)
    assert proc.process.returncode == 2 and "rate must be > 0" in proc.log()
