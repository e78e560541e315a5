"""The navigator through the whole graph on the simulated lab, every node its own process.

The repertoire is a checked-in fixture (tests/nav/fixtures/repertoire/checkpoint.json): the
project's own scheduler (tensegrity_qd's paper protocol, seed 0) after its 100 shared random
trials on the simulated robot, as `tests/benchmarks/bench_navigation.py --make-fixture` writes it.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Graph, free_port, share, start_lab, wait_until

FIXTURE = Path(__file__).parent / "fixtures" / "repertoire"
def write_params(tmp_path: Path, results: Path, **navigator: Any) -> tuple[Path, Path]:
    port = free_port()
    bus = tmp_path / "bus"
    overrides = {
        "sim_lab": {"ros__parameters": {
            "real_time_factor": 4.0, "qtm_port": port, "dbus_socket": str(bus), "seed": 5,
            "robot": "paper2020"}},  # the fixture's robot (pinned: the default may change)
        "qtm_bridge": {"ros__parameters": {"port": port}},
        "trial_recorder": {"ros__parameters": {"planner_node": "/navigator"}},
        "navigator": {"ros__parameters": {
            "use_sim_time": True, "experiment_dir": str(FIXTURE), "arm": "map_elites",
            "results_dir": str(results), "cooldown": 1.0, "max_steps": 8, **navigator}},
    }  # fmt: skip
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(overrides))
    return path, bus


def start_navigator(graph: Graph, params: Path, *extra: str) -> Any:
    """`ros2 run tensegrity_nav navigator` with the shipped YAML, then the test's overrides."""
    base = share("tensegrity_nav", "config", "navigator.yaml")
    return graph.start("tensegrity_nav", "navigator", args=[
        "--ros-args", "--params-file", str(base), "--params-file", str(params), *extra])  # fmt: skip


class Client:
    """Test-side rclpy node: Navigate action client, motor state, sim_lab parameters."""

    def __init__(self, context: Any) -> None:
        from rclpy.action import ActionClient
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile

        from tensegrity_msgs.action import Navigate
        from tensegrity_msgs.msg import MotorState

        self.node = Node("nav_test_client", context=context)
        self.nav = ActionClient(self.node, Navigate, "/navigate")
        self.states: list[Any] = []
        self.feedback: list[Any] = []
        self.node.create_subscription(
            MotorState, "/motors/state", self.states.append, QoSProfile(depth=50)
        )
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()

    def spin_until(self, future: Any, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        assert future.done(), f"no answer within {timeout} s"
        return future.result()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def send(self, x: float, y: float, **kw: Any) -> Any:
        from tensegrity_msgs.action import Navigate

        goal = Navigate.Goal(x=x, y=y, **kw)
        future = self.nav.send_goal_async(goal, feedback_callback=self.feedback.append)
        return self.spin_until(future, 30.0)

    def result(self, handle: Any, timeout: float) -> Any:
        return self.spin_until(handle.get_result_async(), timeout).result

    def set_lab(self, **values: Any) -> Any:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        cli = self.node.create_client(SetParameters, "/sim_lab/set_parameters")
        assert cli.wait_for_service(timeout_sec=20)
        req = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        )
        return self.spin_until(cli.call_async(req), 20.0).results[0]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.mark.integration
@pytest.mark.slow
def test_navigation_through_the_graph(graph: Graph, tmp_path: Path, rclpy_context: Any) -> None:
    from tensegrity_msgs.action import Navigate
    from tensegrity_nav.report import read_episodes, write_report

    results = tmp_path / "results"
    params, bus = write_params(tmp_path, results)
    start_lab(graph, params, bus)
    navigator = start_navigator(graph, params)
    assert navigator.wait_for_log("navigator ready", timeout=60), navigator.log()[-3000:]
    client = Client(rclpy_context)
    try:
        assert client.nav.wait_for_server(timeout_sec=30)
        # -- bad goal: outside the arena -> rejected with the reason, nothing moves
        handle = client.send(1.6, 0.0)
        assert handle.accepted
        bad = client.result(handle, 120)
        assert bad.status == Navigate.Result.STATUS_REJECTED, bad.message
        assert "outside the arena" in bad.message and bad.steps == 0
        assert not any(any(s.speeds) for s in client.states)
        # out of reach in the step budget
        bad = client.result(client.send(0.75, 0.0, max_steps=1), 60)
        assert bad.status == Navigate.Result.STATUS_REJECTED and "out of reach" in bad.message

        # -- one goal reached within tolerance; a second goal meanwhile is rejected
        handle = client.send(0.25, 0.25, tolerance=0.1)
        assert handle.accepted
        client.spin_for(1.0)
        other = client.send(0.0, 0.3)
        assert not other.accepted, "a goal while another runs must be rejected"
        res = client.result(handle, 600)
        assert res.status == Navigate.Result.STATUS_REACHED, (res.message, navigator.log()[-3000:])
        assert res.final_error <= 0.1 and res.steps >= 1
        assert len(client.feedback) == res.steps
        last = client.feedback[-1].feedback
        assert math.isclose(last.distance_left, res.final_error, abs_tol=0.02)
        assert len(last.predicted) == 3 and len(last.measured) == 3

        # -- the episode's bags read back (rosbags + the independent mcap reader)
        episode_dir = results / res.episode_id
        bags = sorted(episode_dir.iterdir())
        assert [b.name for b in bags] == [f"step_{k:03d}" for k in range(res.steps)]
        from mcap.reader import make_reader

        for bag in bags:
            (mcap_file,) = bag.glob("*.mcap")
            with mcap_file.open("rb") as f:
                summary = make_reader(f).get_summary()
            assert summary is not None
            topics = {c.topic for c in summary.channels.values()}
            assert {"/mocap/rigid_bodies", "/qd/trial"} <= topics
        episodes, problems = read_episodes([results])
        assert not problems
        (episode,) = [e for e in episodes if e.episode_id == res.episode_id]
        assert episode.reached and len(episode.steps) == res.steps
        assert abs(episode.final_error - res.final_error) < 0.02  # bags agree with the action
        for step, fb in zip(episode.steps, client.feedback, strict=True):
            assert step.measured is not None
            assert math.dist(step.measured[:2], list(fb.feedback.measured)[:2]) < 0.005
            assert math.dist(step.predicted[:2], list(fb.feedback.predicted)[:2]) < 1e-9
        write_report([results], tmp_path / "report")
        assert (tmp_path / "report" / f"{res.episode_id}.png").stat().st_size > 0
        assert "reached" in (tmp_path / "report" / "summary.md").read_text()

        # -- damage at runtime: a bad value is refused, a good one applied
        bad_param = client.set_lab(motor_gains=[1.0, 2.0, 1.0])
        assert not bad_param.successful and "motor_gains[1]" in bad_param.reason
        assert client.set_lab(motor_gains=[1.0, 0.3, 1.0], floor_friction=0.8).successful

        # -- cancel during a step: the motors stop at once
        client.feedback.clear()
        handle = client.send(-0.35, -0.3, tolerance=0.05)
        assert wait_until(
            lambda: (client.spin_for(0.05), any(any(s.speeds) for s in client.states[-3:]))[1],
            timeout=120,
        ), "the motors never started"
        cancel_sent = time.monotonic()
        client.spin_until(handle.cancel_goal_async(), 10.0)
        assert wait_until(
            lambda: (client.spin_for(0.05), bool(client.states) and not any(client.states[-1].speeds)
                     and not client.states[-1].driving)[1],
            timeout=10,
        ), "motors still running after cancel"  # fmt: skip
        stopped_after = time.monotonic() - cancel_sent
        res = client.result(handle, 60)
        assert res.status == Navigate.Result.STATUS_CANCELED, res.message
        assert stopped_after < 5.0
    finally:
        client.close()


@pytest.mark.integration
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"experiment_dir": "/nonexistent/exp"}, "does not exist"),
        ({"arm": "cma_me"}, "no arm 'cma_me'"),
        ({"experiment_dir": ""}, "experiment_dir is required"),
    ],
)
def test_bad_repertoire_stops_the_navigator_before_anything(
    graph: Graph, tmp_path: Path, override: dict[str, Any], message: str
) -> None:
    params, _ = write_params(tmp_path, tmp_path / "r", **override)
    navigator = start_navigator(graph, params)
    assert wait_until(lambda: not navigator.alive(), timeout=60), navigator.log()
    assert navigator.process.returncode == 2
    assert message in navigator.log()
    assert not (tmp_path / "r").exists()


@pytest.mark.integration
@pytest.mark.slow
def test_an_assistant_reset_is_counted_as_a_human_intervention(
    graph: Graph, tmp_path: Path, rclpy_context: Any
) -> None:
    """The simulated lab's assistant carries the robot back (a person would): counted in the bags."""
    from tensegrity_qd.io import read_trial_bag

    results = tmp_path / "results"
    params, bus = write_params(tmp_path, results, cooldown=2.5, max_steps=2)
    spec = yaml.safe_load(params.read_text())
    spec["sim_lab"]["ros__parameters"]["arena_radius"] = 0.12  # the first step leaves it
    params.write_text(yaml.safe_dump(spec))
    start_lab(graph, params, bus)
    navigator = start_navigator(graph, params)
    assert navigator.wait_for_log("navigator ready", timeout=60), navigator.log()[-3000:]
    client = Client(rclpy_context)
    try:
        assert client.nav.wait_for_server(timeout_sec=30)
        res = client.result(client.send(0.3, 0.1, tolerance=0.02), 600)
    finally:
        client.close()
    assert res.steps == 2, res.message
    counts = [read_trial_bag(results / res.episode_id / f"step_{k:03d}").metadata
              ["human_interventions"] for k in range(2)]  # fmt: skip
    assert counts == ["0", "1"], counts  # the reset after step 0, before step 1's bag opened
    assert "human intervention 1: lab assistant: robot at" in navigator.log()
