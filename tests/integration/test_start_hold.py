"""The deterministic hold at a scheduled start waits for a live planner, gives up on a dead one.

A planner paused (SIGSTOP) longer than the lab's `rest_timeout` is still in the ROS graph: the lab
holds the physics at the scheduled start until it is resumed (SIGCONT) and drives, no start is
given up, and the trial records equal those of an unpaused run with the same seed. A planner
killed (SIGKILL) leaves the graph: the lab gives that start up `rest_timeout` after it is gone,
counts it (stats_file, runs.jsonl in a demo) and runs on, so a dead planner cannot freeze the lab.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import (
    Graph,
    demo_fields,
    finish_demo,
    free_port,
    share,
    start_demo,
    start_lab,
    wait_until,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

REST_TIMEOUT = 2.0  # wall s (shortened from 20)
PAUSE = 8.0  # wall s the planner is stopped: 4 rest_timeouts
SMALL = ["--n-shared", "3", "--n-arm", "2", "--duration", "2", "--cooldown", "0.5",
         "--no-live-view", "--rest-timeout", str(REST_TIMEOUT)]  # fmt: skip


def child_named(parent: int, name: str) -> int | None:
    """PID of a child process of ``parent`` whose executable is ``name`` (None if none)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and any(Path(a.decode(errors="replace")).name == name for a in argv[:2]):
            return int(entry.name)
    return None


def ok_trials(path: Path) -> int:
    if not path.exists():
        return 0
    return sum(1 for line in path.read_text().splitlines() if json.loads(line)["status"] == 0)


def test_a_paused_planner_is_waited_for_and_the_run_stays_exact(tmp_path: Path) -> None:
    results = tmp_path / "results"
    plain, paused = start_demo(results, 2, "plain", SMALL), start_demo(results, 2, "paused", SMALL)
    trials = results / "paused" / "trials.jsonl"
    assert wait_until(lambda: ok_trials(trials) >= 1 or paused.poll() is not None, 300)
    planner = child_named(paused.pid, "map_elites")
    assert planner is not None and paused.poll() is None, "no planner to pause"
    os.kill(planner, signal.SIGSTOP)
    try:
        stopped_at = len(trials.read_text().splitlines())
        time.sleep(PAUSE)
        assert len(trials.read_text().splitlines()) == stopped_at, "the planner was not stopped"
    finally:
        os.kill(planner, signal.SIGCONT)
    b, a = finish_demo(paused, results, "paused"), finish_demo(plain, results, "plain")
    assert len(a) >= 7 and stopped_at < len(b), (stopped_at, a)
    assert demo_fields(b) == demo_fields(a)
    runs = [json.loads(line) for line in (results / "paused" / "runs.jsonl").read_text().splitlines()]
    lab = runs[-1]["lab"]
    assert runs[-1]["starts_given_up"] == 0 and lab["start_gave_up"] == 0
    # the lab held one start through the pause (a give-up would have ended it at 2 s)
    assert lab["pauses"]["start hold"]["longest_s"] > PAUSE - 2.0, lab["pauses"]
    log = (results / "paused" / "logs" / "sim_lab.log").read_text()
    assert "the planner is in the ROS graph, the lab waits" in log
    assert "no drive began" not in log
    notes = (results / "paused" / "report" / "table1.md").read_text()
    assert "no scheduled start given up in 1 run" in notes and "NOT exact" not in notes


@pytest.mark.slow
def test_a_killed_planner_is_given_up_after_rest_timeout(graph: Graph, tmp_path: Path) -> None:
    port, bus, stats = free_port(), tmp_path / "bus", tmp_path / "sim_lab_stats.json"
    overrides: dict[str, Any] = {
        "sim_lab": {"ros__parameters": {"real_time_factor": 0.0, "qtm_port": port,
                                        "dbus_socket": str(bus), "seed": 3,
                                        "rest_timeout": REST_TIMEOUT, "stats_file": str(stats)}},
        "qtm_bridge": {"ros__parameters": {"port": port}},
        "map_elites": {"ros__parameters": {
            "protocol": "paper", "n_shared": 20, "n_arm": 2, "duration": 2.0, "cooldown": 0.5,
            "threshold": 100, "seed": 1, "results_dir": str(tmp_path / "results"),
            "experiment_id": "killed"}},
    }  # fmt: skip
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(overrides))
    start_lab(graph, params, bus)
    lab = graph.nodes[0]
    planner = graph.start("tensegrity_qd", "map_elites", args=[
        "--ros-args", "--params-file", str(share("tensegrity_bringup", "config", "sim_lab.yaml")),
        "--params-file", str(params)])  # fmt: skip
    trials = tmp_path / "results" / "killed" / "trials.jsonl"
    assert wait_until(lambda: ok_trials(trials) >= 1, 240), planner.log()[-3000:]
    assert "deterministic schedule from" in lab.log()
    planner.signal(signal.SIGKILL)
    killed = time.monotonic()
    planner.process.wait(10)
    assert lab.wait_for_log("has been out of the ROS graph", timeout=120), lab.log()[-3000:]
    gave_up = time.monotonic() - killed
    assert gave_up > REST_TIMEOUT, gave_up
    assert "NOT exact" in lab.log() and lab.alive()
    assert lab.stop() == 0
    figures = json.loads(stats.read_text())
    assert figures["start_gave_up"] == 1, figures
    print(f"killed planner: start given up {gave_up:.1f} s after the SIGKILL")
