"""The live view of every robot (issue 27): two namespaced robots in one Foxglove scene.

Synthetic mocap of /robot_1 and /robot_2 (published here at up to 200 Hz, the robots 1 m apart), one
viz_publisher per robot under its namespace, live_view, and the reference npm client: every
robot's markers, mocap and REP 105 body frame reach the client, each from its own robot, the
namespaced mocap decimated like the root one; live_layout --robots puts both in the 3-D scene.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest
from harness import Graph, free_port
from live.test_live_view_integration import JsClient, clients, number  # noqa: F401 (fixture)

ROBOTS = {"robot_1": (0.5, 0.2), "robot_2": (-0.5, -0.3)}  # centroid x, y (m)
OFFSETS = [(0.05, 0.0, 0.1), (-0.04, 0.03, 0.12), (0.0, -0.05, 0.08)]  # struts around it
TOPICS = [f"/{r}/{t}" for r in ROBOTS for t in ("mocap/rigid_bodies", "viz/markers",
                                                 "viz/base_link")]  # fmt: skip


def test_fleet_layout_puts_every_robot_in_the_scene() -> None:
    from tensegrity_live import layout

    data = layout.build_layout(["robot_1", "/robot_2"])
    for panel in (layout.THREE_D, layout.NAV_3D):
        topics = data["configById"][panel]["topics"]
        for robot in ROBOTS:
            for topic in ("viz/markers", "viz/struts", "viz/base_link"):
                assert topics[f"/{robot}/{topic}"]["visible"], (panel, robot, topic)
        assert "/viz/markers" not in topics  # no robot at the root in a fleet
    assert data["configById"][layout.THREE_D]["scene"]["transforms"]["showLabel"]
    for bad, message in [(["robot_1", "robot_1"], "listed twice"), (["robot 1"], "namespace")]:
        with pytest.raises(ValueError, match=message):
            layout.build_layout(bad)


@pytest.mark.integration
def test_npm_client_sees_every_robot(
    graph: Graph,
    rclpy_context: Any,
    tmp_path: Path,
    clients: list[JsClient],  # noqa: F811
) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    from tensegrity_msgs.msg import RigidBody, RigidBodyArray

    port = free_port()
    live = graph.start("tensegrity_live", "live_view", parameters={
        "port": port, "discovery_period": 0.5})  # fmt: skip
    for robot in ROBOTS:
        graph.start("tensegrity_live", "viz_publisher", args=["--ros-args", "-r",
                    f"__ns:=/{robot}"], name=f"viz_{robot}")  # fmt: skip
    url = f"ws://127.0.0.1:{port}"
    assert live.wait_for_log(f"live view: {url}", timeout=60), live.log()

    node = rclpy.create_node("fleet_mocap", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    pubs = {
        r: node.create_publisher(
            RigidBodyArray, f"/{r}/mocap/rigid_bodies", qos_profile_sensor_data
        )
        for r in ROBOTS
    }
    sent = [0]

    def publish() -> None:
        for _ in range(4):  # 4 frames per 20 ms tick: 200 Hz nominal, far above the 30 Hz cap
            publish_frame()

    def publish_frame() -> None:
        sent[0] += 1
        for robot, (x, y) in ROBOTS.items():
            msg = RigidBodyArray()
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.header.frame_id = "mocap"
            msg.frame_number = sent[0]
            for i, (dx, dy, z) in enumerate(OFFSETS):
                body = RigidBody(name=f"strut_{i + 1}", tracked=True)
                body.pose.position.x, body.pose.position.y, body.pose.position.z = x + dx, y + dy, z
                body.pose.orientation.w = 1.0
                msg.bodies.append(body)
            pubs[robot].publish(msg)

    node.create_timer(0.02, publish)
    client = JsClient(url, TOPICS, tmp_path / "fleet.jsonl")
    clients.append(client)

    def counts() -> dict[str, int]:
        out = dict.fromkeys(TOPICS, 0)
        for e in client.events():
            if e["event"] == "message" and e["topic"] in out:
                out[e["topic"]] += 1
        return out

    started = time.monotonic()
    try:
        deadline = started + 120
        while time.monotonic() < deadline and min(counts().values()) < 20:
            executor.spin_once(timeout_sec=0.02)
        elapsed = time.monotonic() - started
        published_hz = sent[0] / elapsed
    finally:
        executor.shutdown()
        node.destroy_node()
    client.stop()
    assert min(counts().values()) >= 20, (counts(), live.log()[-3000:])
    events = client.events()
    for robot in ROBOTS:
        assert f"robot /{robot}: its topics are served" in live.log(), live.log()
    assert "/viz/markers" not in {e["topic"] for e in events if e["event"] == "advertise"}

    for robot, (x, y) in ROBOTS.items():
        got = [e for e in events if e["event"] == "message"]
        # struts drawn at this robot's poses (and not the other's)
        struts = [
            k
            for e in got
            if e["topic"] == f"/{robot}/viz/markers"
            for k in e["message"]["markers"]
            if k["ns"] == "struts"
        ]
        assert len(struts) >= 20
        for k in struts:
            i = int(k["id"])
            p = k["pose"]["position"]
            dx, dy, z = OFFSETS[i]
            assert (number(p["x"]), number(p["y"]), number(p["z"])) == pytest.approx(
                (x + dx, y + dy, z)
            ), (robot, k)
            assert k["header"]["frame_id"] == "mocap"
        # its body frame: REP 105 name in its namespace, at the struts' centroid, in mocap
        frames = [e["message"] for e in got if e["topic"] == f"/{robot}/viz/base_link"]
        cx = x + sum(o[0] for o in OFFSETS) / 3
        cy = y + sum(o[1] for o in OFFSETS) / 3
        for f in frames:
            assert f["child_frame_id"] == f"{robot}/base_link"
            assert f["header"]["frame_id"] == "mocap"
            t = f["transform"]["translation"]
            assert math.hypot(number(t["x"]) - cx, number(t["y"]) - cy) < 1e-9, (robot, t)
        # its mocap, sampled for viewing like the root stream (cap 30 Hz)
        stamps = sorted(int(e["t"]) for e in got if e["topic"] == f"/{robot}/mocap/rigid_bodies")
        rate = (len(stamps) - 1) / max((stamps[-1] - stamps[0]) / 1000.0, 1e-9)
        assert rate <= 33.0, (robot, rate)
        frames_seen = {
            tuple(
                round(number(b["pose"]["position"]["x"]) - dx, 9)
                for b, (dx, _, _) in zip(e["message"]["bodies"], OFFSETS, strict=True)
            )
            for e in got
            if e["topic"] == f"/{robot}/mocap/rigid_bodies"
        }
        assert frames_seen == {(x, x, x)}, (robot, frames_seen)
    assert published_hz > 45.0, f"mocap published at only {published_hz:.0f} Hz: no decimation seen"
    assert live.alive() and all(n.alive() for n in graph.nodes), graph.logs()[-3000:]
