"""The real-lab bring-up (lab_graph.yaml + lab.yaml, wall clock, no sim_lab) against the simulated
lab's QTM server and BLE D-Bus, running in real time: the shipped files work as a lab edits them."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml
from harness import Graph, free_port, share, wait_until


@pytest.mark.integration
@pytest.mark.slow
def test_lab_bringup_runs_a_paper_experiment_in_real_time(graph: Graph, tmp_path: Path) -> None:
    from tensegrity_bringup.graph import load_graph

    lab_yaml = share("tensegrity_bringup", "config", "lab.yaml")
    frozen = yaml.safe_load(lab_yaml.read_text())
    assert all(p["ros__parameters"]["use_sim_time"] is False for p in frozen.values())
    nodes, _ = load_graph(share("tensegrity_bringup", "config", "lab_graph.yaml"))
    assert "sim_lab" not in {n.name for n in nodes} and nodes[-1].name == "map_elites"

    port, bus, results = free_port(), tmp_path / "bus", tmp_path / "results"
    sim = {"sim_lab": {"ros__parameters": {"real_time_factor": 1.0, "qtm_port": port,
                                           "dbus_socket": str(bus), "seed": 2}}}  # fmt: skip
    lab = {  # what a lab edits: the QTM host/port and where results go (+ a short protocol)
        "qtm_bridge": {"ros__parameters": {"host": "127.0.0.1", "port": port}},
        "live_view": {"ros__parameters": {"port": free_port()}},
        # a loaded test machine lets the real-time sim lag: wait longer for the stream
        "behavior_descriptor": {"ros__parameters": {"wait_timeout": 20.0}},
        "map_elites": {"ros__parameters": {
            "n_shared": 2, "n_arm": 1, "duration": 1.5, "cooldown": 0.3, "threshold": 60,
            "seed": 4, "results_dir": str(results), "experiment_id": "lab"}},
    }  # fmt: skip
    (tmp_path / "sim.yaml").write_text(yaml.safe_dump(sim))
    (tmp_path / "lab.yaml").write_text(yaml.safe_dump(lab))
    sim_args = ["--ros-args", "--params-file", str(share("tensegrity_bringup", "config", "sim_lab.yaml")),
                "--params-file", str(tmp_path / "sim.yaml")]  # fmt: skip
    graph.start("tensegrity_sim", "sim_lab", args=sim_args)
    assert wait_until(bus.exists, timeout=60), "simulated lab's D-Bus did not come up"
    t0 = time.time()
    procs = {}
    for node in nodes:
        env = {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={bus}"} if node.name == "motor_driver" else None
        procs[node.name] = graph.start(node.package, node.executable, env=env, args=[
            "--ros-args", "--params-file", str(lab_yaml), "--params-file", str(tmp_path / "lab.yaml")])  # fmt: skip
    planner = procs["map_elites"]
    assert wait_until(lambda: not planner.alive(), timeout=240), "experiment did not finish"
    t1 = time.time()
    assert planner.process.returncode == 0, planner.log()[-3000:]
    exp = results / "lab"
    records = [json.loads(x) for x in (exp / "trials.jsonl").read_text().splitlines()]
    assert len({r["slot"] for r in records}) == 2 + 2 * 1
    robot = [r for r in records if r["status"] != 1]
    statuses = [(r["status"], r["status_detail"]) for r in robot]
    assert {s for s, _ in statuses} <= {0, 2}, statuses  # driver and bridge worked every time
    ok = [r for r in robot if r["status"] == 0]
    assert ok, statuses  # behaviors measured from the QTM stream on the wall clock
    for r in robot:  # wall clock (use_sim_time false), real time: the motors ran ~ the duration
        assert t0 <= r["motors_on"] < r["motors_off"] <= t1
        assert 1.4 <= r["motors_off"] - r["motors_on"] < 3.0
        assert (exp / "bags" / f"trial_{r['trial_id']:05d}" / "metadata.yaml").is_file()
    for r in ok:
        assert r["motors_on"] - 0.05 <= r["first_frame"] < r["last_frame"] <= r["motors_off"] + 0.05
        assert r["frames"] > 100
    config = json.loads((exp / "config.json").read_text())
    assert config["planner"]["use_sim_time"] is False
    assert (exp / "report" / "table1.md").is_file()
