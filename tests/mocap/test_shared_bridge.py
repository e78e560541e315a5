"""A fleet's shared qtm_bridge (one QTM connection for every robot) against per-robot bridges.

Every node is its own process on the simulated QTM server of the test process: one shared bridge
(``robots: [robot_1, robot_2]``) and, as the reference, each robot's own bridge (the fleet's
per-robot mode) under ``/ref_1`` and ``/ref_2``. Each robot's messages from the shared bridge
must be byte for byte those of its own bridge (same frames, bodies, names, stamps), its PoseStamped
topics too, with diagnostics and a stats file per robot; bad fleet input is refused at start.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from harness import Graph, spin_executor_until
from scipy.spatial.transform import Rotation

from tensegrity_sim.qtm_server import QtmServer

# QTM's body order interleaves the robots (and one body no robot owns): each robot's message
# lists its bodies in QTM's order, as its own bridge does.
QTM_BODIES = ["r2_strut_1", "r1_strut_1", "r1_strut_2", "spare", "r2_strut_2", "r1_strut_3",
              "r2_strut_3"]  # fmt: skip
ROBOTS = {
    "robot_1": (["r1_strut_1", "r1_strut_2", "r1_strut_3"],
                ["r1_strut_1:strut_1", "r1_strut_2:strut_2", "r1_strut_3:strut_3"]),
    "robot_2": (["r2_strut_3", "r2_strut_1", "r2_strut_2"],
                ["r2_strut_1:strut_1", "r2_strut_2:strut_2", "r2_strut_3:strut_3"]),
}  # fmt: skip
COMMON = {"frame_id": "lab", "qos": "reliable", "time_source": "qtm_clock", "publish_poses": True,
          "reconnect_initial_delay": 0.1, "reconnect_max_delay": 0.5, "diagnostics_period": 0.5}  # fmt: skip


def truth(k: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(k)
    rotations = Rotation.random(len(QTM_BODIES), random_state=k)
    return [(rng.uniform(-2.0, 2.0, 3), rotations[i].as_matrix()) for i in range(len(QTM_BODIES))]


def params_file(path: Path, node: str, params: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}))
    return path


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_shared_bridge_publishes_each_robot_as_its_own_bridge(
    graph: Graph, rclpy_context: Any, tmp_path: Path
) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from tensegrity_msgs.msg import RigidBodyArray

    server = QtmServer(QTM_BODIES, port=0)
    server.start()
    occluded = threading.Event()  # r2_strut_2 lost meanwhile: robot_2's strut_2 untracked
    stop = threading.Event()

    def feed() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            bodies: list[Any] = list(truth(k))
            if occluded.is_set():
                bodies[QTM_BODIES.index("r2_strut_2")] = None
            server.publish_frame(k * 3333, bodies)
            time.sleep(1 / 300)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    stats = str(tmp_path / "qtm_bridge_{robot}_stats.json")
    shared_params: dict[str, Any] = {**COMMON, "port": server.port, "stats_file": stats,
                                     "robots": list(ROBOTS)}  # fmt: skip
    for robot, (bodies, rename) in ROBOTS.items():
        shared_params[robot] = {"bodies": bodies, "rename": rename}
    shared = graph.start("mocap_bridge", "qtm_bridge", name="shared_bridge",
                         params_file=params_file(tmp_path / "shared.yaml", "qtm_bridge",
                                                 shared_params))  # fmt: skip
    refs = []
    for i, (bodies, rename) in enumerate(ROBOTS.values(), 1):
        file = params_file(tmp_path / f"ref_{i}.yaml", f"/ref_{i}/qtm_bridge",
                           {**COMMON, "port": server.port, "bodies": bodies, "rename": rename})  # fmt: skip
        refs.append(graph.start("mocap_bridge", "qtm_bridge", name=f"ref_{i}_bridge",
                                params_file=file, args=["--ros-args", "-r", f"__ns:=/ref_{i}"]))  # fmt: skip
    node = rclpy.create_node("shared_bridge_probe", context=rclpy_context)
    reliable = QoSProfile(depth=10000, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)  # fmt: skip
    raw: dict[str, list[bytes]] = {}
    poses: dict[str, list[bytes]] = {}
    diags: dict[str, list[Any]] = {}
    for i, robot in enumerate(ROBOTS, 1):
        for ns in (robot, f"ref_{i}"):
            raw[ns], poses[ns] = [], []
            node.create_subscription(RigidBodyArray, f"/{ns}/mocap/rigid_bodies", raw[ns].append,
                                     reliable, raw=True)  # fmt: skip
            node.create_subscription(PoseStamped, f"/{ns}/mocap/strut_2/pose", poses[ns].append,
                                     reliable, raw=True)  # fmt: skip
        diags[robot] = []
        node.create_subscription(DiagnosticArray, f"/{robot}/diagnostics", diags[robot].append, 10)
    root_arrays: list[bytes] = []  # a shared bridge publishes nothing un-namespaced
    node.create_subscription(RigidBodyArray, "/mocap/rigid_bodies", root_arrays.append, reliable,
                             raw=True)  # fmt: skip
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)

    spin_until = partial(spin_executor_until, executor)

    try:
        assert spin_until(lambda: all(len(v) > 200 for v in raw.values()), 60.0), (
            shared.log() + refs[0].log())
        occluded.set()
        mark = len(raw["robot_2"])
        assert spin_until(lambda: len(raw["robot_2"]) > mark + 150, 20.0)
        occluded.clear()
        mark = len(raw["robot_2"])
        assert spin_until(lambda: len(raw["robot_2"]) > mark + 150
                          and all(len(d) > 3 for d in diags.values()), 20.0)  # fmt: skip
        stop.set()
        feeder.join()
        spin_until(lambda: False, 1.0)  # what is in flight arrives
    finally:
        stop.set()
        feeder.join()
    try:
        from tensegrity_qd.io.rigid_bodies import decode_rigid_body_array

        untracked = 0
        for i, robot in enumerate(ROBOTS, 1):
            by_frame = {decode_rigid_body_array(m).frame_number: m for m in raw[f"ref_{i}"]}
            mine = {decode_rigid_body_array(m).frame_number: m for m in raw[robot]}
            common = sorted(set(by_frame) & set(mine))
            assert len(common) > 400, (robot, len(common))
            for number in common:  # the very bytes its own bridge published for that frame
                assert mine[number] == by_frame[number], (robot, number)
            row = decode_rigid_body_array(mine[common[0]])
            assert [b[0] for b in row.bodies] == ["strut_1", "strut_2", "strut_3"]
            if robot == "robot_2":
                untracked = sum(not decode_rigid_body_array(mine[n]).bodies[1][1] for n in common)
            # its strut_2 PoseStamped stream: the same messages, none where that body was lost
            stamps = {mine[n][4:12] for n in common}
            ref_poses = {p for p in poses[f"ref_{i}"] if p[4:12] in stamps}
            own_poses = {p for p in poses[robot] if p[4:12] in stamps}
            assert len(own_poses) > 200 and own_poses == ref_poses, robot
            status = diags[robot][-1].status[0]
            values = {kv.key: kv.value for kv in status.values}
            assert status.name.startswith("qtm_bridge")
            assert values["state"] == "streaming" and values["robot"] == robot, values
            assert values["shared_by_robots"] == "2"
            assert {k for k in values if k.startswith("tracked_fraction/")} == {
                f"tracked_fraction/strut_{k}" for k in (1, 2, 3)}
            assert int(values["frames_published"]) > 400
        assert untracked > 100  # robot_2's strut_2 was lost, robot_1's bodies never
        assert all(decode_rigid_body_array(m).bodies[1][1] for m in raw["robot_1"])
        assert root_arrays == []
        shared.signal(signal.SIGINT)
        assert shared.process.wait(timeout=20) == 0, shared.log()
        assert "shared by 2 robots (robot_1, robot_2): one connection" in shared.log()
        for robot in ROBOTS:
            figures = json.loads(Path(stats.replace("{robot}", robot)).read_text())
            assert figures["robot"] == robot and figures["frames"] > 400, figures
            assert figures["frames_published"] >= len(raw[robot]) > 400
    finally:
        executor.shutdown()
        node.destroy_node()
        server.stop()


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_shared_bridge_refuses_bad_fleet_input(graph: Graph, tmp_path: Path) -> None:
    """A body two robots name, a robot without bodies, bodies beside robots: exit 2, named."""
    cases = {
        "twice": ({"robots": ["robot_1", "robot_2"], "robot_1": {"bodies": ["a", "b"]},
                   "robot_2": {"bodies": ["c", "a"]}},
                  "QTM body 'a' named by robots 'robot_1' and 'robot_2'"),
        "empty": ({"robots": ["robot_1", "robot_2"], "robot_1": {"bodies": ["a"]}},
                  "robot 'robot_2' of the shared bridge has no bodies"),
        "mixed": ({"robots": ["robot_1"], "robot_1": {"bodies": ["a"]}, "bodies": ["a"]},
                  "a shared bridge (robots set) takes each robot's"),
        "listed_twice": ({"robots": ["robot_1", "/robot_1"], "robot_1": {"bodies": ["a"]}},
                         "robots lists 'robot_1' twice"),
    }  # fmt: skip
    started = {}
    for name, (params, _) in cases.items():
        file = params_file(tmp_path / f"{name}.yaml", "qtm_bridge", params)
        started[name] = graph.start("mocap_bridge", "qtm_bridge", params_file=file, name=name)
    for name, (_, message) in cases.items():
        process = started[name]
        assert process.process.wait(timeout=40) == 2, process.log()
        assert message in process.log(), process.log()
