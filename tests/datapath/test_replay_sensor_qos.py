"""A replayed trial reaches a default sensor-data subscriber (best effort, depth 5) nearly whole.

The recorder logs a stamped message at its header stamp, so a trial bag is paced as the stream
was published (one frame per log time, 300 Hz), and `replay` (which paces by log time) sends it
the same way: a subscriber with the standard sensor-data QoS gets >= 99 % of the frames. (With
receive-time log times taken from a starved clock, frames came in bursts of 13 per log time on
average and such a subscriber got 984 of 3618.)
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest
from harness import Graph, wait_until

from mocap_bridge.cdr import RigidBodyArrayEncoder
from tensegrity_qd.io import bag_io, decode_rigid_body_array

pytestmark = pytest.mark.integration
TOPIC = "/mocap/rigid_bodies"
MSGTYPE = "tensegrity_msgs/msg/RigidBodyArray"
NAMES = ["strut_1", "strut_2", "strut_3"]
FRAMES = 3000  # a 10 s trial at 300 Hz


def write_trial_bag(path: Path) -> list[int]:
    """A trial bag as the recorder writes it (log time = header stamp); the frame numbers."""
    encoder = RigidBodyArrayEncoder("mocap", NAMES)
    writer = bag_io.TrialBagWriter(path, {"experiment_id": "replay", "trial_id": "1"})
    writer.add_topic(TOPIC, MSGTYPE)
    numbers = []
    for k in range(FRAMES):
        ns = 100 * 10**9 + round(k * 1e9 / 300)
        rows = [((0.001 * k, 0.1 * i, 0.05), (0.0, 0.0, 0.0, 1.0), True, 0.0) for i in range(3)]
        raw = encoder.encode(ns // 10**9, ns % 10**9, 1000 + k, round(ns / 1e3), rows)
        writer.write(TOPIC, bag_io.header_stamp_ns(raw), raw)
        numbers.append(1000 + k)
    writer.close(0)
    return numbers


class StallWatch:
    """Times this process got no CPU for longer than ``threshold`` (a busy machine's doing)."""

    def __init__(self, threshold: float = 0.012) -> None:
        self.threshold = threshold
        self.stalls: list[tuple[float, float]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        while not self.stop.is_set():
            t = time.monotonic()
            time.sleep(0.002)
            now = time.monotonic()
            if now - t > self.threshold:
                self.stalls.append((t, now))

    def overlaps(self, a: float, b: float) -> bool:
        """True when a stall overlaps the interval [a, b]."""
        return any(s < b and e > a for s, e in self.stalls)


@pytest.mark.timeout(180)
def test_replay_reaches_a_sensor_data_subscriber(
    graph: Graph, rclpy_context: Any, tmp_path: Path
) -> None:
    """>= 99 % of the frames arrive, losses while this subscriber itself was starved aside.

    On a busy machine the subscriber's process may get no CPU for longer than its 5-deep queue
    lasts (17 ms at 300 Hz): frames lost in such a stall are the machine's, not the replay's; they
    are counted apart (the replay's own stalls lose nothing: it keeps the spacing, no burst).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    from tensegrity_msgs.msg import RigidBodyArray

    assert qos_profile_sensor_data.depth == 5  # the default a user's node subscribes with
    sent = write_trial_bag(tmp_path / "trial_00001")
    node = rclpy.create_node("sensor_data_listener", context=rclpy_context)
    received: list[tuple[int, float]] = []
    node.create_subscription(
        RigidBodyArray, TOPIC,
        lambda raw: received.append((decode_rigid_body_array(raw).frame_number, time.monotonic())),
        qos_profile_sensor_data, raw=True,
    )  # fmt: skip
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    watch = StallWatch()
    try:
        replay = graph.start("tensegrity_qd", "replay",
                             args=[str(tmp_path / "trial_00001"), "--wait-for-subscribers", "1",
                                   "--wait-topic", TOPIC, "--wait-timeout", "30"])  # fmt: skip
        assert wait_until(lambda: not replay.alive(), 90.0), replay.log()
        assert replay.process.returncode == 0, replay.log()
        wait_until(lambda: len(received) >= len(sent), 2.0)
    finally:
        watch.stop.set()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
    numbers = [n for n, _ in received]
    assert set(numbers) <= set(sent) and numbers == sorted(numbers)
    assert received, replay.log()
    # every run of missing frames, with the receive times of the frames either side of it
    arrival = dict(received)
    first, last = received[0][1], received[-1][1]
    runs: list[tuple[int, int, float, float]] = []
    for k in sorted(set(sent) - set(numbers)):
        if runs and k == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], k, runs[-1][2], runs[-1][3])
            continue
        before = arrival.get(k - 1, first)
        runs.append((k, k, before, last))
    runs = [(a, b, t0, arrival.get(b + 1, last)) for a, b, t0, _ in runs]
    starved = sum(b - a + 1 for a, b, t0, t1 in runs if watch.overlaps(t0, t1))
    lost = sum(b - a + 1 for a, b, _, _ in runs) - starved
    delivered = len(sent) - starved  # frames sent while this subscriber could take them
    assert len(numbers) + starved >= 0.99 * len(sent), (
        f"{len(numbers)} of {len(sent)} frames reached the subscriber; {lost} lost outside its "
        f"own stalls ({starved} lost while it got no CPU: {len(watch.stalls)} stalls); "
        f"missing runs {[(a, b) for a, b, _, _ in runs][:30]}\n" + replay.log()[-1500:]
    )
    assert starved <= 0.5 * len(sent), (
        f"the subscriber was starved for most of the trial ({starved})"
    )
    print(
        f"replay -> sensor-data subscriber: {len(numbers)}/{len(sent)} frames; "
        f"{starved} lost in {len(watch.stalls)} stalls of this process; {delivered} deliverable"
    )
