"""One robot of a fleet under its namespace (/robot_2), parameters from a fleet file: the lab
bring-up (lab.yaml through ``fleet_params``, wall clock) against a simulated lab whose struts and
BLE struts carry robot 2's names. Every robot name resolves under /robot_2, nothing of the robot
stays at the root, and the bags read like one robot's."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml
from harness import Graph, free_port, share, wait_until

from tensegrity_qd.lab.fleet import fleet_params, params_yaml, parse_fleet

NS = "/robot_2"


def topic_names(domain_id: int) -> dict[str, list[str]]:
    """{topic: types} of the ROS graph, seen from a probe node in this test's domain."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node("fleet_probe", context=context)
        time.sleep(2.0)  # discovery
        return dict(node.get_topic_names_and_types())
    finally:
        rclpy.shutdown(context=context)


@pytest.mark.integration
@pytest.mark.slow
def test_a_namespaced_robot_runs_an_experiment(graph: Graph, tmp_path: Path) -> None:
    from tensegrity_bringup.graph import load_graph

    fleet = parse_fleet({"robots": [{
        "namespace": "robot_2",
        "struts": [{"name": f"strut_{i}", "ble_name": f"R2-Strut-{i}", "body": f"strut_{i}"}
                   for i in (1, 2, 3)],
        "parameters": {"trial_recorder": {"planner_node": f"{NS}/map_elites"},
                       "behavior_descriptor": {"wait_timeout": 20.0}},
    }]})  # fmt: skip
    port, bus, results = free_port(), tmp_path / "bus", tmp_path / "results"
    base = yaml.safe_load(share("tensegrity_bringup", "config", "lab.yaml").read_text())
    base["qtm_bridge"]["ros__parameters"].update(host="127.0.0.1", port=port)
    params = fleet_params(base, fleet)
    planner = dict(params.pop("map_elites")["ros__parameters"])
    planner.update(n_shared=2, n_arm=1, duration=1.5, cooldown=0.3, threshold=60, seed=4,
                   results_dir=str(results), experiment_id="robot_2")  # fmt: skip
    params[f"{NS}/map_elites"] = {"ros__parameters": planner}
    (tmp_path / "fleet.yaml").write_text(params_yaml(params))
    sim = {"sim_lab": {"ros__parameters": {
        "real_time_factor": 1.0, "qtm_port": port, "dbus_socket": str(bus), "seed": 2,
        "ble_names": [s.ble_name for s in fleet.robots[0].struts]}}}  # fmt: skip
    (tmp_path / "sim.yaml").write_text(yaml.safe_dump(sim))
    graph.start("tensegrity_sim", "sim_lab", args=[
        "--ros-args", "--params-file", str(share("tensegrity_bringup", "config", "sim_lab.yaml")),
        "--params-file", str(tmp_path / "sim.yaml")])  # fmt: skip
    assert wait_until(bus.exists, timeout=60), "simulated lab's D-Bus did not come up"

    nodes, _ = load_graph(share("tensegrity_bringup", "config", "lab_graph.yaml"))
    procs = {}
    t0 = time.time()
    for node in nodes:
        if node.name in ("viz_publisher", "live_view"):
            continue  # the experiment's, not the robot's
        env = {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={bus}"} if node.name == "motor_driver" else None
        procs[node.name] = graph.start(node.package, node.executable, env=env, args=[
            "--ros-args", "-r", f"__ns:={NS}", "--params-file", str(tmp_path / "fleet.yaml")])  # fmt: skip
    robot_topics = [f"{NS}/{name}" for name in (
        "mocap/rigid_bodies", "motors/state", "motors/command", "behavior", "diagnostics",
        "motors/drive/_action/status", "mocap/strut_1/pose")]  # fmt: skip
    seen: dict[str, list[str]] = {}

    def robot_up() -> bool:
        seen.clear()
        seen.update(topic_names(graph.domain_id))
        return all(t in seen for t in robot_topics)

    assert wait_until(robot_up, timeout=90), sorted(set(robot_topics) - set(seen))
    topics = dict(seen)
    for name in ("/motors/state", "/motors/command", "/behavior", "/diagnostics"):
        assert name not in topics, name  # nothing of the robot left at the root

    planner_proc = procs["map_elites"]
    assert wait_until(lambda: not planner_proc.alive(), timeout=240), "experiment did not finish"
    assert planner_proc.process.returncode == 0, planner_proc.log()[-3000:]
    exp = results / "robot_2"
    records = [json.loads(x) for x in (exp / "trials.jsonl").read_text().splitlines()]
    assert len({r["slot"] for r in records}) == 2 + 2 * 1
    ok = [r for r in records if r["status"] == 0]
    assert ok, [(r["status"], r["status_detail"]) for r in records]
    for r in ok:
        assert t0 <= r["motors_on"] < r["motors_off"] and r["frames"] > 100
        meta = yaml.safe_load((exp / "bags" / f"trial_{r['trial_id']:05d}" / "metadata.yaml").read_text())
        info = meta["rosbag2_bagfile_information"]
        bag_topics = {t["topic_metadata"]["name"] for t in info["topics_with_message_count"]}
        # the robot's view: as with no namespace, so every bag reader reads it
        assert {"/mocap/rigid_bodies", "/motors/state", "/qd/trial"} <= bag_topics, bag_topics
        assert info["custom_data"]["planner_node"] == f"{NS}/map_elites"
