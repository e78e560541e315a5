"""The planner drives several robots at once (issue 27): a 2-robot experiment; 3 robots of which
one's motor driver or mocap bridge is SIGKILLed mid-trial; a robot joining late and again after
its driver restarts (allow_join). Each robot's nodes run under /robot_i against a simulated lab
of its own (fleet_lab.py), on the wall clock; the planner at the root."""

from __future__ import annotations

import json
import signal
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Graph, NodeProcess, wait_until
from integration.fleet_lab import FleetLab

pytestmark = [pytest.mark.integration, pytest.mark.slow]

OK, SKIPPED, ABORTED = 0, 1, 4
SHORT = {"duration": 1.5, "cooldown": 0.3, "threshold": 60, "seed": 4}


def bag_metadata(exp: Path, trial_id: int) -> dict[str, Any]:
    meta = yaml.safe_load((exp / "bags" / f"trial_{trial_id:05d}" / "metadata.yaml").read_text())
    return dict(meta["rosbag2_bagfile_information"])


def check_every_slot_once(records: list[dict[str, Any]], slots: int) -> None:
    assert sorted(r["trial_id"] for r in records) == list(range(len(records)))  # none lost/twice
    done = sorted(r["slot"] for r in records if r["status"] in (OK, SKIPPED))
    assert done == list(range(slots)), done  # every budget slot exactly once


def finished_records(planner: NodeProcess, lab: FleetLab, exp_id: str, slots: int) -> list[dict[str, Any]]:
    """Wait for the planner to end; assert it exited 0 and ran every slot once; its records."""
    assert wait_until(lambda: not planner.alive(), timeout=400), "experiment did not finish"
    assert planner.process.returncode == 0, planner.log()[-3000:]
    records = lab.records(exp_id)
    check_every_slot_once(records, slots)
    return records


def the_aborted_trial(records: list[dict[str, Any]], robot: str, cause: str) -> dict[str, Any]:
    """The one ABORTED record: run by ``robot``, its detail starting 'robot ROBOT lost: CAUSE:'."""
    (aborted,) = [r for r in records if r["status"] == ABORTED]
    assert aborted["robot"] == robot
    assert aborted["status_detail"].startswith(f"robot {robot} lost: {cause}:"), aborted["status_detail"]
    return aborted


def robot_records(context: Any, robots: list[str], got: dict[str, set[int]]) -> Any:
    """Collect the trial ids each robot's own ``/robot_i/qd/trial`` carries into ``got``."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile

    from tensegrity_msgs.msg import TrialRecord

    node = rclpy.create_node("fleet_record_probe", context=context)
    latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    for robot in robots:
        got[robot] = set()
        node.create_subscription(TrialRecord, f"/{robot}/qd/trial",
                                 lambda m, r=robot: got[r].add(int(m.trial_id)), latched)  # fmt: skip
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    return executor


def test_two_robots_run_one_experiment(graph: Graph, rclpy_context: Any, tmp_path: Path) -> None:
    lab = FleetLab(graph, tmp_path, 2)
    lab.start_robots()
    own: dict[str, set[int]] = {}
    probe = robot_records(rclpy_context, ["robot_1", "robot_2"], own)
    planner = lab.start_planner(n_shared=4, n_arm=3, experiment_id="fleet2", **SHORT)
    assert wait_until(lambda: not planner.alive(), timeout=400), "experiment did not finish"
    probe.shutdown()
    assert planner.process.returncode == 0, planner.log()[-3000:]
    records = lab.records("fleet2")
    check_every_slot_once(records, 4 + 2 * 3)
    by_robot: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_robot.setdefault(r["robot"], []).append(r)
    assert set(by_robot) == {"robot_1", "robot_2"}
    exp = lab.results / "fleet2"
    # each robot's records (and only its) also on its own qd/trial: its archive's picture
    assert own == {robot: {r["trial_id"] for r in rs} for robot, rs in by_robot.items()}, own
    for robot, rs in by_robot.items():
        ran = [r for r in rs if r["status"] == OK]
        assert ran, (robot, [(r["status"], r["status_detail"]) for r in rs])
        for r in ran:  # each trial's bag is its robot's: written by its recorder, named so
            assert r["frames"] > 20
            meta = bag_metadata(exp, r["trial_id"])
            assert meta["custom_data"]["robot"] == robot
            topics = {t["topic_metadata"]["name"]: t["message_count"]
                      for t in meta["topics_with_message_count"]}  # fmt: skip
            assert topics.get("/mocap/rigid_bodies", 0) > 20 and "/motors/state" in topics
        arms = Counter(r["arm"] for r in rs if r["arm"] != "shared" and r["status"] in (OK, SKIPPED))
        assert abs(arms["map_elites"] - arms["random"]) <= 1, (robot, arms)
    # at once: some trial of robot_1 overlaps one of robot_2 on the (shared) wall clock
    windows = {robot: [(r["motors_on"], r["motors_off"]) for r in rs if r["status"] == OK]
               for robot, rs in by_robot.items()}  # fmt: skip
    assert any(a0 < b1 and b0 < a1 for a0, a1 in windows["robot_1"] for b0, b1 in windows["robot_2"])
    log = planner.log()
    assert "Table I, robot robot_1" in log and "Table I, robot robot_2" in log

    from tensegrity_qd.cli.report import main as report_main

    report_main([str(exp), "--out", str(tmp_path / "all")])  # from the bags alone; strict
    table = (tmp_path / "all" / "table1.md").read_text()
    assert "## Table I, robot robot_1" in table and "## Table I, robot robot_2" in table
    for robot, rs in by_robot.items():  # one robot's Table I: its own trials
        report_main([str(exp), "--robot", robot, "--out", str(tmp_path / robot)])
        table = (tmp_path / robot / "table1.md").read_text()
        assert f"Robot {robot} only: its own {len(rs)} trials" in table


def watch_motors(context: Any, topic: str, driving: threading.Event,
                 stamps: list[float] | None = None) -> Any:  # fmt: skip
    """Set ``driving`` while the robot's driver reports a drive holding the motors.

    ``stamps``: each such report's stamp (the driver's ROS clock) is appended.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from tensegrity_msgs.msg import MotorState

    node = rclpy.create_node("fleet_kill_probe", context=context)
    def on_state(m: Any) -> None:
        if m.driving and any(m.speeds):
            if stamps is not None:
                stamps.append(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
            driving.set()

    node.create_subscription(MotorState, topic, on_state, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    return executor


@pytest.mark.parametrize(("node", "part"), [("motor_driver", "driver"), ("qtm_bridge", "mocap bridge")])
def test_a_robot_killed_mid_trial_is_retried_on_another(
    graph: Graph, tmp_path: Path, rclpy_context: Any, node: str, part: str
) -> None:
    lab = FleetLab(graph, tmp_path, 3)
    lab.start_robots()
    planner = lab.start_planner(n_shared=6, n_arm=4, experiment_id="fleet3",
                                **{**SHORT, "duration": 3.0})  # fmt: skip
    driving, stamps = threading.Event(), []
    executor = watch_motors(rclpy_context, "/robot_2/motors/state", driving, stamps)
    try:
        assert wait_until(lambda: (lab.results / "fleet3" / "trials.jsonl").exists()
                          and len(lab.records("fleet3")) >= 2, timeout=300), planner.log()[-3000:]  # fmt: skip
        driving.clear()
        assert driving.wait(60), "robot_2 never drove"
        time.sleep(0.5)  # mid-trial
        killed = lab.nodes["/robot_2"][node]
        killed.process.send_signal(signal.SIGKILL)
        killed_at = stamps[-1]  # robot_2's last driving state before the kill (its clock)
    finally:
        executor.shutdown()
    records = finished_records(planner, lab, "fleet3", 6 + 2 * 4)
    aborted = the_aborted_trial(records, "robot_2", part)
    assert aborted["motors_on"] is None or aborted["motors_on"] < killed_at  # began before it
    (retry,) = [r for r in records if r["slot"] == aborted["slot"] and r["status"] == OK]
    assert retry["robot"] in ("robot_1", "robot_3") and retry["attempt"] == 1
    assert retry["parameters"] == aborted["parameters"]
    after = [r for r in records if r["trial_id"] > aborted["trial_id"]]
    assert after and all(r["robot"] != "robot_2" for r in after)  # the others went on
    assert {r["robot"] for r in after} == {"robot_1", "robot_3"}
    assert "robot robot_2 lost" in planner.log()


def test_a_robot_that_never_comes_up_is_named_before_any_drive(graph: Graph, tmp_path: Path) -> None:
    lab = FleetLab(graph, tmp_path, 2)
    lab.start_robots([1])  # robot_2's lab and nodes never start
    planner = lab.start_planner(n_shared=2, n_arm=1, experiment_id="absent", server_timeout=15.0,
                                **SHORT)  # fmt: skip
    assert wait_until(lambda: not planner.alive(), timeout=120), "planner did not give up"
    assert planner.process.returncode == 1
    log = planner.log()
    assert "robot robot_2 (/robot_2) did not come up: no /motors/drive action server" in log, log
    assert "robot robot_1 (/robot_1) did not come up" not in log  # robot_1 came up
    assert "no motor was driven" in log
    trials = lab.results / "absent" / "trials.jsonl"
    assert not trials.exists() or trials.read_text() == ""  # nothing ran
    driver = lab.nodes["/robot_1"]["motor_driver"].log()
    assert "connected to" in driver and " ended: " not in driver  # up, and never drove


def fleet_events(exp: Path) -> list[tuple[str, str]]:
    """The experiment's robots.jsonl as (event, robot)."""
    lines = [json.loads(x) for x in (exp / "robots.jsonl").read_text().splitlines()]
    return [(x["event"], x["robot"]) for x in lines]


def test_a_robot_joins_late_and_again_after_its_driver_restarts(
    graph: Graph, tmp_path: Path, rclpy_context: Any
) -> None:
    """allow_join: robot_2's nodes start mid-run (it joins), its driver is SIGKILLed mid-trial
    (its trial retried elsewhere) and restarted (it joins again); every slot once. Per-robot
    archives (archive_scope per_robot): each robot's parents are its own trials, its Table I
    from its bags is its own archive's."""
    lab = FleetLab(graph, tmp_path, 2)
    lab.start_robots([1])
    assert lab.nodes["/robot_1"]["motor_driver"].wait_for_log("connected to", timeout=120)
    planner = lab.start_planner(n_shared=4, n_arm=8, experiment_id="join", allow_join=True,
                                archive_scope="per_robot", server_timeout=20.0, **SHORT)  # fmt: skip
    exp = lab.results / "join"
    driving = threading.Event()
    executor = watch_motors(rclpy_context, "/robot_2/motors/state", driving)
    try:
        assert wait_until(lambda: (exp / "trials.jsonl").exists() and len(lab.records("join")) >= 2,
                          timeout=300), planner.log()[-3000:]  # fmt: skip
        log = planner.log()
        assert "robot robot_2 (/robot_2) did not come up" in log and "(allow_join)" in log, log
        lab.start_robots([2])  # robot_2's lab and nodes come up mid-run
        assert planner.wait_for_log("robot robot_2 joined", timeout=180), planner.log()[-3000:]
        assert wait_until(lambda: any(r["robot"] == "robot_2" and r["status"] == OK
                                      for r in lab.records("join")), timeout=180)  # fmt: skip
        driving.clear()
        assert driving.wait(120), "robot_2 never drove after joining"
        time.sleep(0.5)  # mid-trial
        lab.nodes["/robot_2"]["motor_driver"].process.send_signal(signal.SIGKILL)
        assert planner.wait_for_log("robot robot_2 lost", timeout=120), planner.log()[-3000:]
        lab.start_node(2, "tensegrity_driver", "motor_driver")  # the driver restarted
        assert wait_until(lambda: planner.log().count("robot robot_2 joined") >= 2 or not planner.alive(),
                          timeout=180), planner.log()[-3000:]  # fmt: skip
    finally:
        executor.shutdown()
    records = finished_records(planner, lab, "join", 4 + 2 * 8)
    assert fleet_events(exp) == [("up", "robot_1"), ("absent", "robot_2"), ("joined", "robot_2"),
                                 ("lost", "robot_2"), ("joined", "robot_2")]  # fmt: skip
    aborted = the_aborted_trial(records, "robot_2", "driver")
    assert len([r for r in records if r["slot"] == aborted["slot"] and r["status"] == OK]) == 1
    mine = [r for r in records if r["robot"] == "robot_2" and r["status"] == OK]
    assert [r for r in mine if r["trial_id"] < aborted["trial_id"]]  # ran after joining ...
    assert [r for r in mine if r["trial_id"] > aborted["trial_id"]]  # ... and after rejoining
    first_joined = json.loads((exp / "robots.jsonl").read_text().splitlines()[2])
    assert first_joined["records"] >= 2
    assert min(r["trial_id"] for r in records if r["robot"] == "robot_2") >= first_joined["records"]
    by_id = {r["trial_id"]: r for r in records}
    for robot in ("robot_1", "robot_2"):  # per_robot: every mutation parent is the robot's own
        parents = [r["parent_trial_id"] for r in records if r["robot"] == robot
                   and r["arm"] == "map_elites" and r["parent_trial_id"] is not None]  # fmt: skip
        assert all(by_id[p]["robot"] == robot for p in parents), (robot, parents)
        assert parents or robot == "robot_2", robot  # robot_1 ran mutation trials from its own
    assert "Table I (every robot's trials pooled" in planner.log()
    assert "Table I, robot robot_2 (its own archive)" in planner.log()

    from tensegrity_qd.cli.report import main as report_main

    report_main([str(exp), "--out", str(tmp_path / "all")])  # from the bags alone; strict
    table = (tmp_path / "all" / "table1.md").read_text()
    assert "## Table I, robot robot_2 (its own archive, " in table, table
