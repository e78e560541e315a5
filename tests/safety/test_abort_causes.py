"""Every aborted trial names the part that failed, in its record and its bag (real processes).

Each node of a running `demo` is killed with SIGKILL mid-drive (and, last, the demo itself is
interrupted): the trial that was running is recorded aborted with the component and how it ended,
and the bag's metadata carries the same abort cause.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from pathlib import Path

import psutil
import pytest
import yaml
from harness import Graph, start_lab, wait_until
from safety.test_supervisor import Demo, demo_env

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

# node killed -> the start of the abort cause its trial must carry
CASES = {
    "motor_driver": "driver: motor_driver was killed by SIGKILL",
    "qtm_bridge": "mocap bridge: qtm_bridge was killed by SIGKILL",
    "behavior_descriptor": "descriptor: behavior_descriptor was killed by SIGKILL",
    "trial_recorder": "recorder: trial_recorder was killed by SIGKILL",
    "sim_lab": "simulated lab: sim_lab was killed by SIGKILL",
    "demo (SIGINT)": "planner interrupted (SIGINT/SIGTERM",
}


def node_pid(demo: Demo, executable: str) -> int:
    """PID of the graph process running `executable`."""
    for pid in demo.graph_pids():
        with contextlib.suppress(psutil.NoSuchProcess):
            cmdline = psutil.Process(pid).cmdline()
            if any(part.endswith(f"/{executable}") for part in cmdline[:2]):
                return pid
    raise AssertionError(f"no {executable} process under the demo: {demo.text()[-3000:]}")


@pytest.mark.parametrize("victim", list(CASES))
def test_an_aborted_trial_names_the_part_that_failed(tmp_path: Path, victim: str) -> None:
    results = tmp_path / "results"
    # Real time, 6 s drives: a kill 2 s after the first trial's line lands mid-drive.
    demo = Demo(["--n-shared", "4", "--n-arm", "2", "--duration", "6", "--cooldown", "0.5",
                 "--rtf", "1", "--no-live-view", "--results", str(results),
                 "--experiment-id", "abort-1"], demo_env())  # fmt: skip
    try:
        assert wait_until(lambda: "[1/" in demo.text(), 200.0), demo.text()
        time.sleep(2.0)
        if victim.startswith("demo"):
            demo.process.send_signal(signal.SIGINT)
        else:
            os.kill(node_pid(demo, victim), signal.SIGKILL)
        demo.process.wait(120)
        demo._reader.join(5)
    finally:
        demo.kill_all()
    assert demo.process.returncode != 0, demo.text()
    exp = results / "abort-1"
    records = [json.loads(line) for line in (exp / "trials.jsonl").read_text().splitlines()]
    last = records[-1]
    print(f"{victim}: trial {last['trial_id']} status {last['status']} "
          f"detail {last['status_detail']!r}")  # fmt: skip
    if victim == "sim_lab" and last["status"] == 3:
        # The lab's death drops the struts' BLE links: the driver may fault the drive before the
        # supervisor stops the planner; that cause names the driver and its link failure.
        assert last["status_detail"].startswith("driver: strut_"), last["status_detail"]
        return
    assert last["status"] == 4, records  # aborted
    assert last["status_detail"].startswith(CASES[victim]), last["status_detail"]
    assert "while waiting for the" in last["status_detail"]
    bag = exp / "bags" / f"trial_{last['trial_id']:05d}"
    if "(while waiting for the cooldown)" in last["status_detail"] and not bag.exists():
        # The kill landed in the cooldown before the next trial's OPEN: that trial never
        # started (no bag, no drive); its record names the cause all the same.
        assert not last.get("motors_on"), last
        return
    if victim != "trial_recorder":  # a dead recorder cannot write the cause into its bag
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())
        custom = meta["rosbag2_bagfile_information"]["custom_data"]
        assert custom["status_name"] == "aborted", custom
        assert custom["abort_reason"] == last["status_detail"], custom


def test_the_supervisor_report_names_the_component(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tensegrity_qd.nodes.graph_lab import STOP_REPORT_ENV, supervisor_report

    report = tmp_path / "stop.json"
    monkeypatch.setenv(STOP_REPORT_ENV, str(report))
    assert supervisor_report() == ""  # no node exited
    report.write_text(json.dumps({"node": "behavior_descriptor", "code": 1,
                                  "how": "exited with code 1",
                                  "detail": "ValueError: bad window"}))  # fmt: skip
    assert supervisor_report() == (
        "descriptor: behavior_descriptor exited with code 1 (ValueError: bad window)"
    )
    report.write_text("{not json")
    assert supervisor_report() == ""


def test_without_a_supervisor_the_planner_names_a_dead_driver(graph: Graph, tmp_path: Path) -> None:
    """Nodes started by hand (no supervisor to tell): the planner sees the driver go silent."""
    from integration.test_paper_experiment import start_planner, write_params

    results = tmp_path / "results"
    params, bus = write_params(tmp_path, results, "alone", duration=8.0, n_shared=3, n_arm=1)
    overrides = yaml.safe_load(params.read_text())
    overrides["sim_lab"]["ros__parameters"]["real_time_factor"] = 1.0  # 8 s drives, wall time
    params.write_text(yaml.safe_dump(overrides))
    start_lab(graph, params, bus)
    planner = start_planner(graph, params)
    driver = next(n for n in graph.nodes if n.name.endswith("motor_driver"))
    assert wait_until(lambda: "[1/" in planner.log(), 200.0), planner.log()[-3000:]
    time.sleep(2.0)  # mid-drive of trial 1
    os.kill(driver.pid, signal.SIGKILL)
    assert wait_until(lambda: not planner.alive(), 60.0), planner.log()[-3000:]
    records = [json.loads(x) for x in (results / "alone" / "trials.jsonl").read_text().splitlines()]
    last = records[-1]
    print(f"no supervisor: trial {last['trial_id']} status {last['status']} "
          f"detail {last['status_detail']!r}; planner exit {planner.process.returncode}")  # fmt: skip
    assert last["status"] == 4 and last["status_detail"].startswith("driver: "), last
    assert planner.process.returncode == 1, planner.log()[-3000:]  # a part failed: not clean
    assert "experiment stopped: driver: " in planner.log()


def test_a_fleets_shared_bridge_death_aborts_every_robots_trial(tmp_path: Path) -> None:
    """`demo --robots 2` (one shared qtm_bridge): its SIGKILL mid-drive stops the graph, and the
    trial in flight on every robot is recorded aborted naming the bridge (a robot's own bridge's
    death would abort that robot's trial only: tests/integration/test_fleet_planner.py)."""
    results = tmp_path / "results"
    demo = Demo(["--robots", "2", "--n-shared", "4", "--n-arm", "2", "--duration", "6",
                 "--cooldown", "0.5", "--rtf", "1", "--no-live-view", "--results", str(results),
                 "--experiment-id", "abort-shared"], demo_env())  # fmt: skip
    try:
        assert wait_until(lambda: "[2/" in demo.text(), 240.0), demo.text()
        time.sleep(2.0)
        bridges = []
        for pid in demo.graph_pids():
            with contextlib.suppress(psutil.NoSuchProcess):
                if any(part.endswith("/qtm_bridge") for part in psutil.Process(pid).cmdline()[:2]):
                    bridges.append(pid)
        assert len(bridges) == 1, demo.text()[-3000:]  # one bridge for both robots
        os.kill(bridges[0], signal.SIGKILL)
        demo.process.wait(120)
        demo._reader.join(5)
    finally:
        demo.kill_all()
    assert demo.process.returncode != 0, demo.text()
    records = [json.loads(line) for line in
               (results / "abort-shared" / "trials.jsonl").read_text().splitlines()]  # fmt: skip
    last = {r["robot"]: r for r in records}  # each robot's last record
    assert set(last) == {"robot_1", "robot_2"}, records
    for robot, record in last.items():
        assert record["status"] == 4, (robot, records)  # aborted, on every robot
        assert record["status_detail"].startswith(CASES["qtm_bridge"]), record["status_detail"]
