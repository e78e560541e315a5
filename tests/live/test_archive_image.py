"""One archive image per archive: a fleet sends no copies, per-robot archives are told apart.

viz_publisher's ``archive_image`` (``shared``: ``/viz/archive_image`` from ``/qd/trial``; ``own``:
the robot's ``/robot_i/viz/archive_image`` from its records on ``/robot_i/qd/trial``; ``none``),
set per robot from the planner's ``archive_scope`` by the fleet's params, and the layout's image
panels. Before the fix every robot's viz_publisher sent the same ``/viz/archive_image``.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Graph, share, wait_until


def test_archive_image_topics_of_each_mode() -> None:
    from tensegrity_live.heatmap import archive_image_topics

    assert archive_image_topics("shared") == ("/viz/archive_image", "/qd/trial")
    assert archive_image_topics("own") == ("viz/archive_image", "qd/trial")
    assert archive_image_topics("none") is None
    with pytest.raises(ValueError, match="archive_image must be one of"):
        archive_image_topics("per_robot")


@pytest.mark.parametrize(("scope", "images"), [
    ("shared", {"robot_1": "shared", "robot_2": "none", "robot_3": "none"}),
    ("per_robot", {"robot_1": "own", "robot_2": "own", "robot_3": "own"}),
])  # fmt: skip
def test_the_fleet_params_give_one_image_per_archive(
    scope: str, images: dict[str, str], tmp_path: Path
) -> None:
    from tensegrity_bringup.fleet_graph import archive_images, sim_fleet_params, write_sim_fleet

    fleet_file, fleet = write_sim_fleet(3, tmp_path)
    base = yaml.safe_load(share("tensegrity_bringup", "config", "sim_lab.yaml").read_text())
    base["map_elites"]["ros__parameters"]["archive_scope"] = scope
    params = sim_fleet_params(base, fleet, fleet_file)
    got = {r: params[f"/{r}/viz_publisher"]["ros__parameters"]["archive_image"] for r in images}
    assert got == images
    assert archive_images(scope, list(images)) == images
    with pytest.raises(ValueError, match="archive_scope"):
        archive_images("each", ["robot_1"])


def test_the_layout_shows_each_robots_archive_with_per_robot_archives() -> None:
    from tensegrity_live import layout

    shared = layout.build_layout(["robot_1", "robot_2"])
    assert shared["configById"][layout.IMAGE]["imageMode"]["imageTopic"] == "/viz/archive_image"
    per = layout.build_layout(["robot_1", "robot_2"], "per_robot")
    config = per["configById"]
    assert layout.IMAGE not in config
    for robot in ("robot_1", "robot_2"):
        panel = f"{layout.IMAGE}_{robot}"
        assert config[panel]["imageMode"]["imageTopic"] == f"/{robot}/viz/archive_image"
        assert panel in layout.panel_ids(per["layout"], config)  # placed in the mosaic, shown
    with pytest.raises(ValueError, match="needs the fleet's robots"):
        layout.build_layout([], "per_robot")
    with pytest.raises(ValueError, match="archive_scope"):
        layout.build_layout(["robot_1"], "each")


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_each_viz_publisher_draws_only_its_archive(graph: Graph, rclpy_context: Any) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from sensor_msgs.msg import CompressedImage

    from tensegrity_msgs.msg import TrialRecord

    modes = {"robot_1": "own", "robot_2": "none", "robot_3": "shared"}
    views = {r: graph.start("tensegrity_live", "viz_publisher", parameters={"archive_image": m},
                            args=["--ros-args", "-r", f"__ns:=/{r}"], name=f"viz_{r}")
             for r, m in modes.items()}  # fmt: skip
    for view in views.values():
        assert view.wait_for_log("viz_publisher:", 60.0), view.log()
    assert "no archive image (archive_image none)" in views["robot_2"].log()
    node = rclpy.create_node("archive_probe", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    stamps: dict[str, set[int]] = {"/robot_1/viz/archive_image": set(), "/viz/archive_image": set(),
                                   "/robot_2/viz/archive_image": set()}  # fmt: skip
    lock = threading.Lock()

    def keep(topic: str) -> Any:
        def on_image(msg: Any) -> None:
            with lock:
                stamps[topic].add(int(msg.header.stamp.sec))
        return on_image

    for topic in stamps:
        node.create_subscription(CompressedImage, topic, keep(topic), 10)
    latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    own_pub = node.create_publisher(TrialRecord, "/robot_1/qd/trial", latched)
    shared_pub = node.create_publisher(TrialRecord, "/qd/trial", latched)
    for pub, sec in ((own_pub, 1234), (shared_pub, 5678)):
        msg = TrialRecord()
        msg.header.stamp.sec = sec
        msg.experiment_id, msg.protocol, msg.phase, msg.arm = "x", "paper", "mutation", "map_elites"
        msg.trial_id, msg.status, msg.fitness, msg.bin_index = 0, 0, 1.5, [3, 4, 2]
        pub.publish(msg)

    def both() -> bool:
        executor.spin_once(timeout_sec=0.05)
        with lock:
            return 1234 in stamps["/robot_1/viz/archive_image"] and (
                5678 in stamps["/viz/archive_image"])

    try:
        assert wait_until(both, 60.0), stamps
        end = time.monotonic() + 2.0  # a re-send or two more: still no other archive's record
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert 5678 not in stamps["/robot_1/viz/archive_image"], stamps  # not the shared records
        assert 1234 not in stamps["/viz/archive_image"], stamps  # not robot_1's own
        assert not stamps["/robot_2/viz/archive_image"], stamps
        publishers = {t: node.count_publishers(t) for t in stamps}
        assert publishers == {"/robot_1/viz/archive_image": 1, "/viz/archive_image": 1,
                              "/robot_2/viz/archive_image": 0}, publishers  # fmt: skip
    finally:
        executor.shutdown()
        node.destroy_node()
