"""`navigate` (`make navigate`) as a user runs it: checks before anything starts, a short run
watched by the reference Foxglove client, Ctrl-C.

The run uses the shipped default repertoire (the 100-trial fixture, tests/nav/fixtures) on the
simulated robot it was recorded on (``--robot paper2020``, pinned: the default robot may change);
one goal keeps it short.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import psutil
import pytest
from harness import free_port, resolve_executable, ros_environment, wait_until

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "live"))
from test_live_view_integration import JsClient, node_binary

NAV_TOPIC = "/viz/navigation"


def navigate_env() -> dict[str, str]:
    env = ros_environment(0)
    env.pop("ROS_DOMAIN_ID")  # navigate reserves its own domain, as for a user
    return env


class Navigate:
    """`navigate` in its own session, output captured."""

    def __init__(self, args: list[str]) -> None:
        exe = resolve_executable("tensegrity_bringup", "navigate")
        self.process = subprocess.Popen([str(exe), *args], stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, env=navigate_env(),
                                        start_new_session=True)  # fmt: skip
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for raw in iter(self.process.stdout.readline, b""):
            self.output.append(raw.decode(errors="replace"))

    def text(self) -> str:
        return "".join(self.output)

    def wait(self, timeout: float) -> int:
        code = self.process.wait(timeout)
        self._reader.join(5)
        return code

    def kill_all(self) -> None:
        with contextlib.suppress(psutil.NoSuchProcess):
            for child in psutil.Process(self.process.pid).children(recursive=True):
                with contextlib.suppress(psutil.NoSuchProcess):
                    child.kill()
        with contextlib.suppress(ProcessLookupError):
            self.process.kill()
        self.process.wait(10)


@pytest.mark.parametrize(
    ("flags", "reason"),
    [
        (["--repertoire", "/nonexistent/exp"], "does not exist"),
        (["--arm", "cma_me"], "no arm 'cma_me'"),
        (["--goals", "1.5,0"], "goal 1 (1.5, 0): target (1.500, 0.000) m is outside the arena"),
        (["--goals", "0.3,0", "0.9,0", "--max-steps", "1"], "goal 2 (0.9, 0): target is 0.600 m "
                                                            "away: out of reach in 1 steps"),
        (["--goals", "0.3"], "expected x,y"),
        (["--damage", "speed=2"], "KEY one of motor_gains, floor_friction"),
        (["--damage", "motor_gains=1,0.5"], "motor_gains needs 3 values"),
        (["--damage-before", "2"], "--damage-before needs --damage"),
        (["--robot", "no_such_robot"], "--robot no_such_robot:"),
    ],
)
def test_bad_input_is_refused_before_anything_starts(
    tmp_path: Path, flags: list[str], reason: str
) -> None:
    exe = resolve_executable("tensegrity_bringup", "navigate")
    run = subprocess.run([str(exe), "--results", str(tmp_path / "r"), *flags], check=False,
                         env=navigate_env(),
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 2, run.stdout + run.stderr
    assert reason in run.stderr
    assert not (tmp_path / "r").exists()  # nothing started, nothing written


@pytest.mark.integration
@pytest.mark.slow
def test_navigate_reaches_its_goal_and_reports_while_the_live_view_shows_it(
    tmp_path: Path,
) -> None:
    from tensegrity_nav.report import read_episodes
    from tensegrity_qd.io.bag_io import iter_with_mcap

    node_binary()
    port = free_port()
    results = tmp_path / "results"
    client = JsClient(f"ws://127.0.0.1:{port}", [NAV_TOPIC, "/qd/trial"], tmp_path / "c.jsonl")
    nav = Navigate(["--goals", "0.3,0.1", "--results", str(results), "--run-id", "t",
                    "--live-view-port", str(port), "--seed", "0", "--robot", "paper2020"])  # fmt: skip
    try:
        code = nav.wait(420)
    finally:
        if nav.process.poll() is None:
            nav.kill_all()
        client.stop()
    out = nav.text()
    assert code == 0, out[-4000:]
    assert "goal 1/1: (+0.300, +0.100) m" in out
    assert "episode 1/1 reached" in out, out[-3000:]
    assert "goal 1 step 1: elite" in out  # each step printed as it ends
    assert "navigate: done in" in out and "1 of 1 goals reached" in out
    run = results / "t"
    assert "| reached |" in (run / "report" / "summary.md").read_text()
    (episode,) = read_episodes([run])[0]
    assert episode.reached and episode.target == (0.3, 0.1)

    # the bags hold the navigation picture; the reference client received the same picture
    recorded: list[Any] = []
    for step in episode.steps:
        recorded += [m for _, _, m in iter_with_mcap(Path(step.bag), [NAV_TOPIC])]
    assert recorded, "no /viz/navigation in the step bags"
    from tensegrity_qd.io import read_trial_bag

    for step in episode.steps:  # the lab assistant never had to carry the robot back
        assert read_trial_bag(Path(step.bag)).metadata["human_interventions"] == "0"
    namespaces = {m.ns for array in recorded for m in array.markers}
    assert {"nav_target", "nav_plan", "nav_predicted", "nav_recorded", "nav_measured",
            "nav_path"} <= namespaces  # fmt: skip
    events = client.events()
    assert not [e for e in events if e["event"] in ("schema_error", "decode_error", "error")
                and "ECONNREFUSED" not in str(e.get("error"))]  # (retries until the server is up)  # fmt: skip
    got = [e["message"] for e in events if e["event"] == "message" and e["topic"] == NAV_TOPIC]
    assert got, (events[:20], client.stderr.read_text())
    target = [m for array in got for m in array["markers"] if m["ns"] == "nav_target"
              and int(m["type"]) == 2]  # fmt: skip
    assert target and all(
        (float(m["pose"]["position"]["x"]), float(m["pose"]["position"]["y"])) == (0.3, 0.1)
        for m in target
    )
    assert any(m["ns"] == "nav_measured" for array in got for m in array["markers"])


@pytest.mark.integration
@pytest.mark.slow
def test_ctrl_c_stops_the_motors_keeps_the_episode_and_exits_130(tmp_path: Path) -> None:
    results = tmp_path / "results"
    nav = Navigate(["--goals", "0.5,-0.3", "--tolerance", "0.05", "--results", str(results),
                    "--run-id", "i", "--no-live-view", "--robot", "paper2020"])  # fmt: skip
    try:
        assert wait_until(lambda: "goal 1 step 1: elite" in nav.text(), 300), nav.text()[-3000:]
        children = {c.pid for c in psutil.Process(nav.process.pid).children(recursive=True)}
        os.killpg(nav.process.pid, signal.SIGINT)  # Ctrl-C in the terminal: the process group
        code = nav.wait(120)
    finally:
        if nav.process.poll() is None:
            nav.kill_all()
    out = nav.text()
    assert code == 130, out[-3000:]
    assert "every node stopped (motors at 0, bag closed)" in out
    logs = results / "i" / "logs"
    assert "all struts commanded to 0 and acknowledged" in (logs / "motor_driver.log").read_text()
    assert wait_until(lambda: not any(psutil.pid_exists(p) and psutil.Process(p).status()
                                      != psutil.STATUS_ZOMBIE for p in children), 10)  # fmt: skip
    from tensegrity_nav.report import read_episodes

    episodes, problems = read_episodes([results / "i"])
    assert len(episodes) == 1 and len(episodes[0].steps) >= 1  # the episode so far is kept
    assert not problems
