"""Integration tests: trial_recorder as its own process, fed and driven from the test process."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from harness import Graph, NodeProcess, wait_until

from tensegrity_qd.io import bag_io

pytestmark = pytest.mark.integration

READY = "trial_recorder ready"


class Feeder:
    """Test-side nodes: a client of /recorder/trial and publishers of the recorded topics."""

    def __init__(self, context: Any) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, qos_profile_sensor_data

        from tensegrity_msgs.msg import MotorCommand, RigidBodyArray, TrialRecord
        from tensegrity_msgs.srv import RecordTrial

        self.context = context
        self.node = rclpy.create_node("recorder_test_client", context=context)
        self.rb_pub = self.node.create_publisher(
            RigidBodyArray, "/mocap/rigid_bodies", qos_profile_sensor_data
        )
        self.trial_pub = self.node.create_publisher(TrialRecord, "/qd/trial", QoSProfile(depth=10))
        self.cmd_pub = self.node.create_publisher(MotorCommand, "/motors/command", 10)
        self.client = self.node.create_client(RecordTrial, "/recorder/trial")
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.planner: Any = None

    def start_planner(self) -> None:
        """A node named like the planner (/map_elites), to be destroyed mid-trial."""
        import rclpy

        self.planner = rclpy.create_node("map_elites", context=self.context)

    def kill_planner(self) -> None:
        self.planner.destroy_node()
        self.planner = None

    def wait_for_recorder(self) -> None:
        assert self.client.wait_for_service(timeout_sec=15.0), "/recorder/trial not available"
        # let the recorder's subscriptions match our publishers
        assert wait_until(lambda: self.rb_pub.get_subscription_count() > 0, 10.0)
        assert wait_until(lambda: self.trial_pub.get_subscription_count() > 0, 10.0)

    def call(self, timeout: float = 10.0, **fields: Any) -> Any:
        from tensegrity_msgs.srv import RecordTrial

        future = self.client.call_async(RecordTrial.Request(**fields))
        assert wait_until(future.done, timeout), f"/recorder/trial call timed out: {fields}"
        return future.result()

    def open(self, path: Path, trial_id: int = 1, experiment_id: str = "exp_it", **kw: Any) -> Any:
        return self.call(
            command=0,
            experiment_id=experiment_id,
            trial_id=trial_id,
            bag_path=str(path),
            parameters=[10, 200, 30],
            metadata_json='{"arm": "shared", "seed": 7}',
            **kw,
        )

    def close(self, trial_id: int = 1, experiment_id: str = "exp_it", status: int = 0) -> Any:
        return self.call(command=1, experiment_id=experiment_id, trial_id=trial_id, status=status)

    def publish_frames(
        self, count: int, rate_hz: float, start: int = 0, stamped: bool = True
    ) -> None:
        from tensegrity_msgs.msg import RigidBody, RigidBodyArray

        msg = RigidBodyArray()
        msg.header.frame_id = "mocap"
        msg.bodies = [RigidBody(name=f"strut_{i + 1}", tracked=True) for i in range(3)]
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for i in range(start, start + count):
            msg.frame_number = i
            # stamped on the publisher's clock, as the bridge does (the recorder logs the stamp)
            if stamped:
                msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.bodies[0].pose.position.x = i * 0.001
            self.rb_pub.publish(msg)
            t_next += period
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def publish_record(self, trial_id: int = 1, experiment_id: str = "exp_it") -> None:
        from tensegrity_msgs.msg import TrialRecord

        rec = TrialRecord(experiment_id=experiment_id, trial_id=trial_id, protocol="paper")
        rec.parameters = [10, 200, 30]
        rec.behavior.dx, rec.behavior.dy, rec.behavior.dpsi = 0.25, -0.1, 0.5
        rec.fitness = 1.2
        self.trial_pub.publish(rec)

    def shutdown(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        if self.planner is not None:
            self.planner.destroy_node()


@pytest.fixture
def feeder(rclpy_context: Any) -> Iterator[Feeder]:
    f = Feeder(rclpy_context)
    try:
        yield f
    finally:
        f.shutdown()


def start_recorder(graph: Graph, **parameters: Any) -> NodeProcess:
    # Most tests OPEN before they publish: a short wait for the first frame (it names none).
    params = {"max_trial_seconds": 60.0, "open_timeout": 0.2, **parameters}
    proc = graph.start("tensegrity_qd", "trial_recorder", parameters=params)
    assert proc.wait_for_log(READY, 30.0), proc.log()
    return proc


def sidecar_state(path: Path) -> str:
    import json

    try:
        return str(json.loads((path / "trial.json").read_text())["state"])
    except (OSError, ValueError, KeyError):
        return ""


def wait_closed(path: Path, timeout: float = 10.0) -> bag_io.TrialBag:
    # metadata.yaml exists from OPEN on (provisional, crash safety): trial.json says when closed
    assert wait_until(lambda: sidecar_state(path) == "closed", timeout), f"{path} not closed"
    return bag_io.read_trial_bag(path)


def test_open_close_records_everything(graph: Graph, feeder: Feeder, tmp_path: Path) -> None:
    start_recorder(graph, open_timeout=10.0)
    feeder.wait_for_recorder()
    path = tmp_path / "exp" / "bags" / "trial_000001"
    feeder.publish_frames(20, 200.0, start=0)  # before OPEN: not recorded
    # OPEN answers once the bag holds its first frame, and names that frame's stamp
    answer: dict[str, Any] = {}
    opening = threading.Thread(target=lambda: answer.update(resp=feeder.open(path)))
    opening.start()
    assert wait_until(lambda: sidecar_state(path) == "recording", 10.0)
    time.sleep(0.3)
    assert "resp" not in answer, "OPEN answered before the bag had a frame"
    feeder.publish_frames(300, 300.0, start=1000)
    opening.join(10.0)
    opened = answer["resp"]
    assert opened.success, opened.message
    assert opened.bag_path == str(path)
    assert (path / "metadata.yaml").exists()
    from tensegrity_msgs.msg import MotorCommand

    feeder.cmd_pub.publish(MotorCommand(names=["strut_1"], speeds=[200]))
    # CLOSE first, the TrialRecord 0.3 s later: the recorder waits for it.
    from tensegrity_msgs.srv import RecordTrial

    future = feeder.client.call_async(
        RecordTrial.Request(command=1, experiment_id="exp_it", trial_id=1, status=0)
    )
    time.sleep(0.3)
    assert not future.done()
    feeder.publish_record()
    assert wait_until(future.done, 5.0)
    resp = future.result()
    assert resp.success, resp.message

    bag = bag_io.read_trial_bag(path)
    assert bag.metadata["experiment_id"] == "exp_it" and bag.trial_id == 1
    assert bag.parameters == [10, 200, 30]
    assert bag.metadata["arm"] == "shared" and bag.metadata["seed"] == "7"
    assert bag.status == 0 and not bag.aborted
    assert bag.metadata["trial_record_received"] == "true"
    n_rb = bag.topics["/mocap/rigid_bodies"]
    assert 285 <= n_rb <= 300, bag.topics  # best effort on localhost: (almost) nothing lost
    assert bag.topics["/qd/trial"] == 1 and bag.topics["/motors/command"] == 1
    assert resp.messages == sum(bag.topics.values())
    assert bag.trial_record is not None and bag.trial_record["behavior"]["dx"] == 0.25
    series = bag.rigid_bodies()
    assert series.frame_numbers.min() >= 1000  # nothing from before OPEN
    first = bag_io.first_frame_of(opened.message)
    assert first is not None, opened.message
    assert first * 1e-9 == pytest.approx(series.stamps[0], abs=1e-6), opened.message
    assert series.positions[0, 0, 0] == pytest.approx(series.frame_numbers[0] * 0.001)
    assert series.names == ("strut_1", "strut_2", "strut_3")
    assert 0.5 < bag.duration_s < 5.0
    # the independent reader sees the same
    assert bag_io.read_with_mcap(path) == bag.topics
    records = [m for _, _, m in bag_io.iter_with_mcap(path, ["/qd/trial"])]
    assert records[0].behavior.dpsi == pytest.approx(0.5) and records[0].trial_id == 1
    frames = [m.frame_number for _, _, m in bag_io.iter_with_mcap(path, ["/mocap/rigid_bodies"])]
    assert frames == sorted(frames) and frames[0] >= 1000
    # offered QoS of the publisher recorded (sensor data = best effort)
    from rosbags.interfaces import QosReliability
    from rosbags.rosbag2 import Reader

    with Reader(path) as reader:
        conn = next(c for c in reader.connections if c.topic == "/mocap/rigid_bodies")
        ext: Any = conn.ext
        assert ext.offered_qos_profiles[0].reliability == QosReliability.BEST_EFFORT

    # refusals: an existing path, a CLOSE with nothing open, garbage metadata
    again = feeder.open(path, trial_id=2)
    assert not again.success and "already exists" in again.message
    resp = feeder.close(trial_id=2)
    assert not resp.success and "no bag is open" in resp.message
    bad = feeder.call(
        command=0,
        experiment_id="e",
        trial_id=3,
        bag_path=str(tmp_path / "b3"),
        metadata_json="[1, 2]",
    )
    assert not bad.success and "JSON object" in bad.message
    bad = feeder.call(command=7, experiment_id="e", trial_id=3)
    assert not bad.success and "unknown command" in bad.message


def test_close_without_record_times_out(graph: Graph, feeder: Feeder, tmp_path: Path) -> None:
    start_recorder(graph, close_timeout=0.5)
    feeder.wait_for_recorder()
    path = tmp_path / "t5"
    assert feeder.open(path, trial_id=5).success
    feeder.publish_frames(30, 300.0)
    t0 = time.monotonic()
    resp = feeder.close(trial_id=5)
    waited = time.monotonic() - t0
    assert resp.success and 0.4 < waited < 3.0
    bag = bag_io.read_trial_bag(path)
    assert bag.metadata["trial_record_received"] == "false" and bag.trial_record is None
    # a CLOSE for another trial than the open one is refused and the bag stays open
    assert feeder.open(tmp_path / "t6", trial_id=6).success
    resp = feeder.close(trial_id=99)
    assert not resp.success and "trial 6" in resp.message
    assert feeder.close(trial_id=6).success


def test_planner_leaving_aborts_bag(graph: Graph, feeder: Feeder, tmp_path: Path) -> None:
    start_recorder(graph)
    feeder.start_planner()
    feeder.wait_for_recorder()
    path = tmp_path / "t7"
    assert feeder.open(path, trial_id=7).success
    feeder.publish_frames(100, 300.0)
    feeder.kill_planner()
    bag = wait_closed(path, 10.0)
    assert bag.aborted and bag.metadata["status_name"] == "aborted"
    assert "planner node /map_elites left the ROS graph" in bag.metadata["abort_reason"]
    assert bag.topics["/mocap/rigid_bodies"] >= 90
    assert bag_io.read_with_mcap(path) == bag.topics
    resp = feeder.close(trial_id=7)
    assert not resp.success and "aborted" in resp.message


def test_new_open_and_timeout_abort(graph: Graph, feeder: Feeder, tmp_path: Path) -> None:
    start_recorder(graph, max_trial_seconds=1.5)
    feeder.wait_for_recorder()
    first, second = tmp_path / "t1", tmp_path / "t2"
    assert feeder.open(first, trial_id=1).success
    feeder.publish_frames(30, 300.0)
    assert feeder.open(second, trial_id=2).success
    bag1 = bag_io.read_trial_bag(first)
    assert bag1.aborted and "new OPEN for trial 2" in bag1.metadata["abort_reason"]
    assert bag1.topics["/mocap/rigid_bodies"] >= 25
    feeder.publish_frames(30, 300.0, start=100)
    bag2 = wait_closed(second, 6.0)
    assert bag2.aborted and "max_trial_seconds" in bag2.metadata["abort_reason"]
    assert bag2.rigid_bodies().frame_numbers.min() >= 100


def test_sigterm_closes_open_bag(graph: Graph, feeder: Feeder, tmp_path: Path) -> None:
    proc = start_recorder(graph)
    feeder.wait_for_recorder()
    path = tmp_path / "t9"
    assert feeder.open(path, trial_id=9).success
    feeder.publish_frames(60, 300.0)
    proc.signal(signal.SIGTERM)
    assert wait_until(lambda: not proc.alive(), 10.0), proc.log()
    bag = bag_io.read_trial_bag(path)
    assert bag.aborted and "recorder shut down" in bag.metadata["abort_reason"]
    assert bag.topics["/mocap/rigid_bodies"] >= 55
    assert bag_io.read_with_mcap(path) == bag.topics


def test_bad_topic_spec_fails_clearly(graph: Graph, tmp_path: Path) -> None:
    params = tmp_path / "bad.yaml"
    params.write_text(
        "trial_recorder:\n  ros__parameters:\n    topics: ['/x:nonexistent_pkg/msg/Foo']\n"
    )
    proc = graph.start("tensegrity_qd", "trial_recorder", params_file=params)
    assert wait_until(lambda: not proc.alive(), 20.0)
    assert proc.process.returncode == 2
    assert "nonexistent_pkg/msg/Foo" in proc.log() and "configuration error" in proc.log()


def test_bad_compression_level_fails_clearly(graph: Graph) -> None:
    proc = graph.start("tensegrity_qd", "trial_recorder", parameters={"compression_level": 30})
    assert wait_until(lambda: not proc.alive(), 20.0)
    assert proc.process.returncode == 2
    assert "compression_level must be a zstd level 1..22, got 30" in proc.log()


def test_shipped_config_matches_defaults(graph: Graph) -> None:
    import yaml
    from ament_index_python.packages import get_package_share_directory

    from tensegrity_qd.nodes import recorder as trn

    config = Path(get_package_share_directory("tensegrity_qd")) / "config" / "trial_recorder.yaml"
    params = yaml.safe_load(config.read_text())["trial_recorder"]["ros__parameters"]
    assert params["topics"] == trn.DEFAULT_TOPICS
    assert params["best_effort_topics"] == trn.DEFAULT_BEST_EFFORT
    assert params["polled_topics"] == trn.DEFAULT_POLLED
    assert params["poll_period"] == trn.DEFAULT_POLL_PERIOD
    assert params["compression_level"] == bag_io.DEFAULT_COMPRESSION_LEVEL
    assert params["chunk_period"] == bag_io.DEFAULT_CHUNK_PERIOD
    assert params["group_by_topic"] is True
    assert params["chunk_size"] == bag_io.DEFAULT_CHUNK_SIZE
    assert params["max_rates"] == trn.DEFAULT_MAX_RATES
    proc = graph.start("tensegrity_qd", "trial_recorder", params_file=config)
    assert proc.wait_for_log(READY, 30.0), proc.log()
    assert f"{len(trn.DEFAULT_TOPICS)} topics" in proc.log()


@pytest.mark.slow
def test_sigkilled_planner_process_aborts_bag(graph: Graph, feeder: Feeder, tmp_path: Path) -> None:
    """A SIGKILLed planner leaves the graph only when its DDS lease expires (~20 s, Fast DDS)."""
    import subprocess
    import sys

    start_recorder(graph)
    code = "import rclpy; rclpy.init(); n = rclpy.create_node('map_elites'); rclpy.spin(n)"
    planner = subprocess.Popen([sys.executable, "-c", code], env=graph.env())
    try:
        feeder.wait_for_recorder()
        assert wait_until(
            lambda: ("map_elites", "/") in feeder.node.get_node_names_and_namespaces(), 15.0
        )
        path = tmp_path / "t11"
        assert feeder.open(path, trial_id=11).success
        feeder.publish_frames(300, 300.0)  # 1 s: the recorder's watchdog has seen the planner
        planner.kill()
        bag = wait_closed(path, 45.0)
        assert bag.aborted and "left the ROS graph" in bag.metadata["abort_reason"]
        assert bag_io.read_with_mcap(path) == bag.topics
    finally:
        if planner.poll() is None:
            planner.kill()
        planner.wait()


def test_use_sim_time_log_times(graph: Graph, feeder: Feeder, tmp_path: Path) -> None:
    """Under use_sim_time an unstamped message is logged at its receive time on /clock."""
    from rclpy.qos import qos_profile_system_default
    from rosgraph_msgs.msg import Clock

    clock_pub = feeder.node.create_publisher(Clock, "/clock", qos_profile_system_default)
    stop = threading.Event()

    def tick() -> None:
        t = 5000.0
        while not stop.is_set():
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = int(t), int((t % 1) * 1e9)
            clock_pub.publish(msg)
            t += 0.01
            time.sleep(0.01)

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    try:
        start_recorder(graph, use_sim_time=True)
        feeder.wait_for_recorder()
        time.sleep(0.5)
        path = tmp_path / "sim"
        assert feeder.open(path, trial_id=12).success
        feeder.publish_frames(60, 300.0, stamped=False)  # zero stamp: receive time is logged
        feeder.publish_record(trial_id=12)
        assert feeder.close(trial_id=12).success
    finally:
        stop.set()
        ticker.join()
    bag = bag_io.read_trial_bag(path)
    series = bag.rigid_bodies()
    assert 5000.0 <= series.receive_times.min() < 5100.0
    assert 5000.0 <= int(bag.metadata["opened_ns"]) * 1e-9 < 5100.0
    assert bag.trial_record is not None
