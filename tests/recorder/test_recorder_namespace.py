"""A fleet robot's recorder (under /robot_1, the simulated fleet's parameters): the robot's names.

The shipped sim_lab.yaml, made into a fleet's params file as `demo --robots 2` does: the
recorder subscribes its robot's ground truth best effort, its own picture (viz/markers,
viz/struts under /robot_1, where that robot's viz_publisher draws) and nothing of a robot at the
root. Before the fix the bags of a fleet had no /viz/markers: the recorder listened at the root.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Graph, share, wait_until

READY = "trial_recorder ready"


@pytest.mark.parametrize("archive_scope", ["shared", "per_robot"])
def test_a_fleet_robots_recorder_subscribes_its_own_topics(
    graph: Graph, rclpy_context: Any, tmp_path: Path, archive_scope: str
) -> None:
    """``per_robot``: its archive picture is its robot's own (``/robot_1/viz/archive_image``)."""
    import rclpy
    from rclpy.qos import ReliabilityPolicy

    from tensegrity_bringup.fleet_graph import sim_fleet_params, write_params, write_sim_fleet

    fleet_file, fleet = write_sim_fleet(2, tmp_path)
    base = yaml.safe_load(share("tensegrity_bringup", "config", "sim_lab.yaml").read_text())
    base["map_elites"]["ros__parameters"]["archive_scope"] = archive_scope
    params = write_params(tmp_path / "fleet_params.yaml", sim_fleet_params(base, fleet, fleet_file))
    image = "/robot_1/viz/archive_image" if archive_scope == "per_robot" else "/viz/archive_image"
    proc = graph.start("tensegrity_qd", "trial_recorder", args=[
        "--ros-args", "-r", "__ns:=/robot_1", "--params-file", str(params)])  # fmt: skip
    assert proc.wait_for_log(READY, 30.0), proc.log()
    node = rclpy.create_node("namespace_probe", context=rclpy_context)
    try:
        # the streams are polled from the recorder's hidden helper node (tensegrity_common.polling)
        recorder_nodes = ("trial_recorder", "_trial_recorder_polled")

        def subscribers(topic: str) -> list[Any]:
            return [i for i in node.get_subscriptions_info_by_topic(topic)
                    if i.node_name in recorder_nodes and i.node_namespace == "/robot_1"]  # fmt: skip

        def reliability(topic: str) -> list[Any]:
            return [i.qos_profile.reliability for i in subscribers(topic)]

        want = {
            "/robot_1/sim/rigid_bodies": ReliabilityPolicy.BEST_EFFORT,
            "/robot_1/sim/robot_pose": ReliabilityPolicy.BEST_EFFORT,
            "/robot_1/motors/telemetry": ReliabilityPolicy.BEST_EFFORT,
            "/robot_1/mocap/strut_1/pose": ReliabilityPolicy.BEST_EFFORT,
            "/robot_1/mocap/rigid_bodies": ReliabilityPolicy.RELIABLE,  # the sim graph's bridge
            "/robot_1/motors/state": ReliabilityPolicy.RELIABLE,
            "/robot_1/viz/markers": ReliabilityPolicy.RELIABLE,
            "/robot_1/viz/struts": ReliabilityPolicy.RELIABLE,
            image: ReliabilityPolicy.RELIABLE,  # the picture of the archive its trials go to
            "/qd/trial": ReliabilityPolicy.RELIABLE,
        }
        assert wait_until(lambda: all(reliability(t) for t in want), 30.0), {
            t: reliability(t) for t in want}  # fmt: skip
        assert {t: reliability(t) for t in want} == {t: [q] for t, q in want.items()}
        polled = {t for t in want if subscribers(t)[0].node_name == "_trial_recorder_polled"}
        assert polled == {"/robot_1/sim/rigid_bodies", "/robot_1/sim/robot_pose",
                          "/robot_1/motors/telemetry", "/robot_1/mocap/strut_1/pose",
                          "/robot_1/mocap/rigid_bodies"}  # fmt: skip
        roots = ["/viz/markers", "/viz/struts", "/sim/rigid_bodies", "/motors/state"]
        if archive_scope == "per_robot":
            roots.append("/viz/archive_image")  # no viz_publisher sends the shared one then
        for root in roots:
            assert not reliability(root), root  # nothing of a robot at the root
    finally:
        node.destroy_node()


def test_the_fleet_graph_starts_a_viz_publisher_per_robot(tmp_path: Path) -> None:
    from tensegrity_bringup.fleet_graph import fleet_nodes, sim_fleet_params, write_sim_fleet
    from tensegrity_bringup.graph import load_graph

    fleet_file, fleet = write_sim_fleet(2, tmp_path)
    nodes, _ = load_graph(share("tensegrity_bringup", "config", "sim_graph.yaml"))
    views = [(n.name, n.namespace) for n in fleet_nodes(nodes, fleet)
             if n.executable == "viz_publisher"]  # fmt: skip
    assert views == [("robot_1_viz_publisher", "robot_1"), ("robot_2_viz_publisher", "robot_2")]
    base = yaml.safe_load(share("tensegrity_bringup", "config", "sim_lab.yaml").read_text())
    params = sim_fleet_params(base, fleet, fleet_file)
    for robot, image in (("robot_1", "shared"), ("robot_2", "none")):  # one shared archive
        own = base["viz_publisher"]["ros__parameters"]
        assert params[f"/{robot}/viz_publisher"] == {
            "ros__parameters": {**own, "archive_image": image}}  # fmt: skip


def test_a_recorders_archive_image_is_shared_or_own() -> None:
    from tensegrity_qd.nodes.recorder import archive_image_spec, parse_topic_spec

    specs = [parse_topic_spec("/viz/archive_image:sensor_msgs/msg/CompressedImage"),
             parse_topic_spec("viz/markers:visualization_msgs/msg/MarkerArray")]  # fmt: skip
    assert archive_image_spec(specs, "shared") == specs
    own = archive_image_spec(specs, "own")
    assert [(s.topic, s.subscribe) for s in own] == [
        ("/viz/archive_image", "viz/archive_image"), ("/viz/markers", "viz/markers")]
    with pytest.raises(ValueError, match="archive_image must be one of"):
        archive_image_spec(specs, "per_robot")
