"""`sim_lab`'s /clock pacing, seen by a subscriber in another process.

Flat out, /clock goes out at most every `clock_wall_period` of wall time (each message wakes every
node on sim time); in real time it goes out every `clock_period` of sim time, as before.
"""

from __future__ import annotations

import itertools
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from harness import Graph

from tensegrity_bringup.demo import free_port

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(shutil.which("dbus-daemon") is None, reason="needs dbus-daemon (dbus)"),
]


def clock_messages(graph: Graph, rclpy_context: Any, rtf: float, seconds: float) -> list[Any]:
    """(wall receive time, sim time) of every /clock message over `seconds` of wall time."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    folder = Path(tempfile.mkdtemp(prefix="tqd_clock_", dir="/tmp"))
    lab = graph.start("tensegrity_sim", "sim_lab", name=f"sim_lab_{rtf:g}", parameters={
        "qtm_port": free_port(), "dbus_socket": str(folder / "bus.sock"), "noise": "none",
        "real_time_factor": rtf, "clock_period": 0.02, "clock_wall_period": 0.025,
        "max_mocap_lag": 0.0})  # fmt: skip
    got: list[tuple[float, float]] = []
    node = rclpy.create_node(f"clock_probe_{round(rtf)}", context=rclpy_context)
    node.create_subscription(
        Clock, "/clock",
        lambda m: got.append((time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9)),
        QoSProfile(depth=100),
    )  # fmt: skip
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    stop = threading.Event()

    def spin_until_stopped() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spin = threading.Thread(target=spin_until_stopped)
    spin.start()
    try:
        assert lab.wait_for_log("sim_lab ready", 30.0), lab.log()
        deadline = time.monotonic() + 30.0
        while len(got) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got, "no /clock message"
        start = len(got)
        time.sleep(seconds)
        return got[start:]
    finally:
        stop.set()
        spin.join()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        graph.stop_all()
        shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.timeout(120)
def test_flat_out_clock_is_paced_in_wall_time(graph: Graph, rclpy_context: Any) -> None:
    got = clock_messages(graph, rclpy_context, 0.0, 3.0)
    wall = [b[0] - a[0] for a, b in itertools.pairwise(got)]
    sim = [b[1] - a[1] for a, b in itertools.pairwise(got)]
    speed = (got[-1][1] - got[0][1]) / (got[-1][0] - got[0][0])
    print(f"flat out: {len(got)} /clock messages, {speed:.1f}x real time, wall gap median "
          f"{1000 * statistics.median(wall):.1f} ms, sim step median "
          f"{1000 * statistics.median(sim):.1f} ms")  # fmt: skip
    assert speed > 2.0, "the lab did not run faster than real time: nothing to pace"
    # at most one message per 25 ms of wall time (receive times jitter around the send times)
    assert len(got) <= 3.0 / 0.025 * 1.2 + 2, len(got)
    assert statistics.median(wall) >= 0.8 * 0.025, wall
    # so each message covers more than one clock_period of sim time
    assert statistics.median(sim) > 0.02 * 1.5, sim


@pytest.mark.timeout(120)
def test_real_time_clock_steps_every_clock_period(graph: Graph, rclpy_context: Any) -> None:
    got = clock_messages(graph, rclpy_context, 1.0, 2.0)
    sim = [b[1] - a[1] for a, b in itertools.pairwise(got)]
    print(f"real time: {len(got)} /clock messages, sim step median "
          f"{1000 * statistics.median(sim):.2f} ms, max {1000 * max(sim):.2f} ms")  # fmt: skip
    assert statistics.median(sim) == pytest.approx(0.02, abs=0.004), sim
    assert len(got) >= 2.0 / 0.02 * 0.8, len(got)
