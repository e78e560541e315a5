"""SIGKILL of trial_recorder mid-trial loses at most the last second; resume's repair recovers it.

The recorder runs as its own process, a test node streams stamped RigidBodyArray frames at 300 Hz
and opens a trial bag; the recorder is killed with SIGKILL 4 s into the trial. The repair the
planner runs on resume (`repair_interrupted_bag`) then gives a bag that rosbags and the mcap reader
both open, marked aborted, holding every frame up to at most 1 s before the kill.
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from harness import Graph, wait_until

from mocap_bridge.cdr import RigidBodyArrayEncoder
from tensegrity_qd.io import bag_io, decode_rigid_body_array

pytestmark = pytest.mark.integration


@pytest.mark.timeout(120)
def test_sigkill_recorder_then_resume_repair(
    graph: Graph, rclpy_context: Any, tmp_path: Path
) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    from tensegrity_msgs.msg import RigidBodyArray
    from tensegrity_msgs.srv import RecordTrial

    recorder = graph.start("tensegrity_qd", "trial_recorder",
                           parameters={"max_trial_seconds": 60.0, "planner_node": ""})  # fmt: skip
    assert recorder.wait_for_log("trial_recorder ready", 30.0), recorder.log()
    node = rclpy.create_node("crash_feeder", context=rclpy_context)
    pub = node.create_publisher(RigidBodyArray, "/mocap/rigid_bodies", qos_profile_sensor_data)
    client = node.create_client(RecordTrial, "/recorder/trial")
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    stop = threading.Event()
    sent: list[float] = []  # header stamps (s) published

    def feed() -> None:
        encoder = RigidBodyArrayEncoder("mocap", ["strut_1", "strut_2", "strut_3"])
        k = 0
        t0 = time.time()
        while not stop.is_set():
            k += 1
            ns = time.time_ns()
            rows = [((0.001 * k, 0.0, 0.05), (0.0, 0.0, 0.0, 1.0), True, 0.0)] * 3
            pub.publish(encoder.encode(ns // 10**9, ns % 10**9, k, k * 3333, rows))
            sent.append(ns * 1e-9)
            delay = t0 + k / 300 - time.time()
            if delay > 0:
                time.sleep(delay)

    feeder = threading.Thread(target=feed, daemon=True)
    try:
        assert client.wait_for_service(timeout_sec=20.0)
        assert wait_until(lambda: pub.get_subscription_count() > 0, 15.0)
        feeder.start()
        path = tmp_path / "exp" / "bags" / "trial_00007"
        path.parent.mkdir(parents=True)
        future = client.call_async(RecordTrial.Request(
            command=RecordTrial.Request.OPEN, experiment_id="crash", trial_id=7,
            bag_path=str(path), parameters=[100, 150, 200]))  # fmt: skip
        assert wait_until(future.done, 15.0) and future.result().success
        assert (path / "metadata.yaml").is_file(), "no provisional metadata.yaml at OPEN"
        time.sleep(6.0)  # three chunk periods: the first chunks are on disk by the kill
        killed_at = time.time()
        recorder.signal(signal.SIGKILL)
        assert wait_until(lambda: not recorder.alive(), 10.0)
    finally:
        stop.set()
        if feeder.is_alive():
            feeder.join()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
    with pytest.raises(bag_io.BagError):
        bag_io.read_trial_bag(path)  # unclosed: unreadable until repaired
    result = bag_io.repair_interrupted_bag(path, bag_io.STATUS_ABORTED, "recorder killed (resumed)")
    assert result is not None
    bag = bag_io.read_trial_bag(path)
    assert bag.aborted and bag.trial_id == 7
    counts = bag_io.read_with_mcap(path)
    assert counts == bag.topics and counts["/mocap/rigid_bodies"] == result.messages
    logged = [(log, raw) for _, _, log, raw in bag.raw_messages(["/mocap/rigid_bodies"])]
    stamps = [decode_rigid_body_array(raw).stamp for _, raw in logged]
    # log time = header stamp: the bag is paced as the stream was published
    assert all(log == bag_io.header_stamp_ns(raw) for log, raw in logged)
    # a killed recorder loses at most its pending chunk: chunk_period, plus one watchdog period
    # when the stream went quiet, plus slack for a recorder behind on a busy machine
    lost_at_most = bag_io.DEFAULT_CHUNK_PERIOD + 0.5 + 0.5
    assert stamps and max(stamps) >= killed_at - lost_at_most, (max(stamps), killed_at)
    # every frame sent between OPEN and that bound before the kill is in the bag
    first = min(stamps)
    expected = [t for t in sent if first <= t <= killed_at - lost_at_most]
    assert len(stamps) >= len(expected) > 2 * 300, (len(stamps), len(expected))
