"""Workspace foundation: ament index, executables resolved as `ros2 run` does, interfaces across processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import Graph, resolve_executable, wait_until

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = [
    "tensegrity_msgs",
    "tensegrity_driver",
    "mocap_bridge",
    "tensegrity_qd",
    "tensegrity_sim",
    "tensegrity_bringup",
    "tensegrity_live",
    "tensegrity_common",
]
EXECUTABLES = [
    ("tensegrity_driver", "motor_driver", "motor_driver"),
    ("mocap_bridge", "qtm_bridge", "qtm_bridge"),
    ("tensegrity_qd", "behavior_descriptor", "behavior_descriptor"),
    ("tensegrity_qd", "map_elites", "map_elites"),
    ("tensegrity_qd", "trial_recorder", "trial_recorder"),
    ("tensegrity_sim", "sim_lab", "sim_lab"),
    ("tensegrity_live", "live_view", "live_view"),
    ("tensegrity_live", "viz_publisher", "viz_publisher"),
]


def test_every_package_is_in_the_ament_index() -> None:
    from ament_index_python.packages import get_package_share_directory, get_packages_with_prefixes

    found = get_packages_with_prefixes()
    for package in PACKAGES:
        assert package in found, f"{package} missing from the ament index"
        share = Path(get_package_share_directory(package))
        assert (share / "package.xml").is_file()


def test_packages_use_package_format_3() -> None:
    from catkin_pkg.package import parse_package

    manifests = [
        p for p in ROOT.glob("**/package.xml") if not ({".venv", "build", "install"} & set(p.parts))
    ]
    names = {parse_package(str(m)).name: parse_package(str(m)) for m in manifests}
    assert set(PACKAGES) <= set(names)
    for package in names.values():
        assert package.package_format == 3


def test_unknown_executable_is_a_clear_error() -> None:
    from harness import ExecutableNotFoundError

    with pytest.raises(ExecutableNotFoundError, match="no executable 'nope'"):
        resolve_executable("tensegrity_qd", "nope")
    with pytest.raises(ExecutableNotFoundError, match="not in the ament index"):
        resolve_executable("no_such_package", "x")


@pytest.mark.integration
@pytest.mark.parametrize(("package", "executable", "node_name"), EXECUTABLES)
def test_executable_starts_joins_graph_and_exits_on_sigint(
    graph: Graph,
    rclpy_context: object,
    tmp_path: Path,
    package: str,
    executable: str,
    node_name: str,
) -> None:
    import rclpy
    from ament_index_python.packages import get_package_share_directory

    path = resolve_executable(package, executable)
    assert path.parent == Path(path.parents[2]) / "lib" / package
    # Each node starts from its package's YAML defaults, as `ros2 run ... --params-file` would.
    config = Path(get_package_share_directory(package)) / "config" / f"{executable}.yaml"
    assert config.is_file(), f"{package} installs no config/{executable}.yaml"
    overrides = {"results_dir": str(tmp_path / "results")} if executable == "map_elites" else {}
    node = graph.start(
        package, executable, params_file=config, parameters=overrides, env={"TQD_SMOKE_TEST": "1"}
    )
    probe = rclpy.create_node("probe", context=rclpy_context)
    try:
        joined = wait_until(
            lambda: node_name in probe.get_node_names() or not node.alive(), timeout=30.0
        )
        assert node.alive(), f"{executable} exited early:\n{node.log()}"
        assert joined and node_name in probe.get_node_names(), probe.get_node_names()
    finally:
        probe.destroy_node()
    rc = node.stop()
    assert rc == 0, f"{executable} exit code {rc} on SIGINT:\n{node.log()}"


@pytest.mark.integration
def test_message_service_and_action_cross_processes(graph: Graph, rclpy_context: object) -> None:
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.executors import SingleThreadedExecutor

    from tensegrity_msgs.action import DriveMotors
    from tensegrity_msgs.msg import RigidBodyArray
    from tensegrity_msgs.srv import ComputeBehavior

    peer_script = Path(__file__).with_name("interface_peer.py")
    log = (graph.log_dir / "peer.log").open("wb")
    process = subprocess.Popen(
        [sys.executable, str(peer_script)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=graph.env(),
        start_new_session=True,
    )
    node = rclpy.create_node("client", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        received: list[RigidBodyArray] = []
        node.create_subscription(RigidBodyArray, "/peer/rigid_bodies", received.append, 10)
        deadline = time.monotonic() + 30
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert received, "no RigidBodyArray from the peer process"
        msg = received[-1]
        assert msg.bodies[0].name == "strut_1" and msg.bodies[0].pose.position.x == 0.25
        assert msg.qtm_timestamp_us == 1000 * msg.frame_number

        client = node.create_client(ComputeBehavior, "/peer/compute")
        assert client.wait_for_service(timeout_sec=20)
        request = ComputeBehavior.Request()
        request.start.sec, request.end.sec = 3, 13
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=10)
        response = future.result()
        assert response is not None and response.success
        assert response.behavior.dx == 10.0 and response.behavior.end.sec == 13

        action = ActionClient(node, DriveMotors, "/peer/drive")
        assert action.wait_for_server(timeout_sec=20)
        feedback: list[object] = []
        goal = DriveMotors.Goal(speeds=[10, 200, 255])
        goal.duration.sec = 4
        send = action.send_goal_async(goal, feedback_callback=feedback.append)
        executor.spin_until_future_complete(send, timeout_sec=10)
        handle = send.result()
        assert handle is not None and handle.accepted
        result_future = handle.get_result_async()
        executor.spin_until_future_complete(result_future, timeout_sec=10)
        result = result_future.result().result
        assert list(result.speeds) == [10, 200, 255]
        assert result.motors_off.sec - result.motors_on.sec == 4
        assert result.status == DriveMotors.Result.STATUS_SUCCEEDED
    finally:
        executor.shutdown()
        node.destroy_node()
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, 9)
        log.close()


@pytest.mark.integration
@pytest.mark.parametrize(("package", "executable", "node_name"), EXECUTABLES)
def test_executable_exits_cleanly_on_sigterm(
    graph: Graph, rclpy_context: object, package: str, executable: str, node_name: str
) -> None:
    import signal as signals

    import rclpy

    node = graph.start(package, executable, env={"TQD_SMOKE_TEST": "1"})
    probe = rclpy.create_node("probe", context=rclpy_context)
    try:
        assert wait_until(lambda: node_name in probe.get_node_names() or not node.alive(), 30.0)
        assert node.alive(), f"{executable} exited early:\n{node.log()}"
    finally:
        probe.destroy_node()
    node.signal(signals.SIGTERM)
    assert wait_until(lambda: not node.alive(), timeout=15.0), f"{executable} ignored SIGTERM"
    assert node.process.returncode == 0, f"{executable} rc {node.process.returncode}:\n{node.log()}"
