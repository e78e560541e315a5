"""Every node stops promptly and cleanly on SIGINT/SIGTERM, the motors first (real processes).

Bounds are generous for a busy machine (5 s per node, where a quiet one takes well under 1 s);
what must never appear is a traceback or shutdown noise in any node's log.
"""

from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from driver.ros_client import DriverClient
from harness import Graph, wait_until
from safety.test_driver_crash import FAST_LINKS, PoseWatch, last_motion, moved
from safety.test_supervisor import Demo, demo_env
from sim.sim_clients import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

STOP_BOUND_S = 5.0
#: lines no node may print while it stops (each was seen before: tracebacks, rclpy's
#: "cannot use Destroyable" task exceptions, logging after the context went, a lost bus)
NOISE = (
    "Traceback",
    "never retrieved",
    "Destroyable",
    "Failed to publish log message to rosout",
    "EOFError",
    "lost its D-Bus connection",
    "did not stop in",
)
SIGNALS = pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])


@SIGNALS
def test_a_signalled_driver_stops_the_motors_first_and_exits_cleanly(
    graph: Graph, tmp_path: Path, rclpy_context: object, sig: signal.Signals
) -> None:
    sock = tmp_path / "bus.sock"
    # No strut watchdog: only the driver's own final stop can halt the robot.
    lab = graph.start("tensegrity_sim", "sim_lab", parameters={
        "qtm_port": free_port(), "dbus_socket": str(sock), "noise": "none",
        "ground_truth_divisor": 3, "ble_watchdog_timeout": 0.0})  # fmt: skip
    assert lab.wait_for_log("sim_lab ready", 30.0), lab.log()
    params = {**FAST_LINKS, "firmware_watchdog": False}
    driver = graph.start("tensegrity_driver", "motor_driver", parameters=params,
                         env={"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={sock}"})  # fmt: skip
    watch = PoseWatch(rclpy_context)
    client = DriverClient(rclpy_context)
    try:
        assert client.wait_connected(30.0), driver.log()
        handle = client.send([220, 200, 180], 60.0)
        result_future = client.result_async(handle)  # asked before the stop, as a planner does
        t_on = time.monotonic()
        assert wait_until(lambda: time.monotonic() - t_on > 2.0, 5.0)
        running = watch.between(t_on + 0.5, t_on + 2.0)
        assert len(running) > 10 and moved(running[0], running[-1]) > 0.005, "no motion"

        t_sig = time.monotonic()
        driver.signal(sig)
        try:
            driver.process.wait(timeout=STOP_BOUND_S)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"driver still up {STOP_BOUND_S} s after {sig.name}") from None
        exit_s = time.monotonic() - t_sig
        assert wait_until(result_future.done, 5.0), "the drive's result never arrived"
        result = result_future.result().result
        time.sleep(1.5)
        after = watch.between(t_sig - 0.2, t_sig + 1.5)
        stop_s = last_motion(after, eps=2e-5) - t_sig
        tail = watch.between(t_sig + 1.0, t_sig + 1.5)
        print(f"{sig.name}: driver exited after {exit_s:.2f} s, robot still after {stop_s:.2f} s, "
              f"drive result {result.status} {result.message!r}")  # fmt: skip
        log = driver.log()
        assert driver.process.returncode == 0, log
        assert "all struts commanded to 0 and acknowledged" in log, log
        assert "shutdown" in result.message, result.message  # the drive ended, not left hanging
        assert stop_s < STOP_BOUND_S and moved(tail[0], tail[-1]) < 1e-4, "robot kept moving"
        for noise in NOISE:
            assert noise not in log, f"{noise!r} in the driver's log:\n{log}"
    finally:
        client.close()
        watch.close()


def last_run(text: str) -> str:
    """The newest run's section of a node log (logs keep every run)."""
    return text[text.rfind("===== run ") :]


@SIGNALS
def test_every_node_of_the_demo_stops_promptly_and_cleanly(
    tmp_path: Path, sig: signal.Signals
) -> None:
    results = tmp_path / "results"
    demo = Demo(["--n-shared", "3", "--n-arm", "2", "--duration", "4", "--cooldown", "0.5",
                 "--live-view-port", str(free_port()), "--results", str(results),
                 "--experiment-id", "stop-1"], demo_env())  # fmt: skip
    try:
        assert wait_until(lambda: "[1/" in demo.text(), 200.0), demo.text()
        time.sleep(1.0)  # mid-drive of the next trial
        demo.process.send_signal(sig)
        demo.process.wait(120)
        demo._reader.join(5)
    finally:
        demo.kill_all()
    assert demo.process.returncode == 128 + sig, demo.text()
    logs = results / "stop-1" / "logs"
    stops: dict[str, float] = {}
    for path in sorted(logs.glob("*.log")):
        text = last_run(path.read_text(errors="replace"))
        found = re.search(r"\[graph\] \S+ stopped in ([0-9.]+) s", text)
        stops[path.stem] = float(found.group(1)) if found else 0.0
        for noise in NOISE:
            assert noise not in text, f"{noise!r} in {path.name}:\n{text[-4000:]}"
    print(f"{sig.name}: stop time per node (s): "
          + ", ".join(f"{n} {s:.2f}" for n, s in stops.items()))  # fmt: skip
    expected = {"sim_lab", "motor_driver", "qtm_bridge", "behavior_descriptor",
                "trial_recorder", "viz_publisher", "live_view", "map_elites"}  # fmt: skip
    assert expected <= set(stops), sorted(stops)
    slow = {n: s for n, s in stops.items() if s > STOP_BOUND_S}
    assert not slow, slow
    driver_log = last_run((logs / "motor_driver.log").read_text())
    assert "all struts commanded to 0 and acknowledged" in driver_log, driver_log[-3000:]
