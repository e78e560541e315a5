"""The paper's experiment through the whole graph: every node its own process, on the simulated lab."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Graph, free_port, share, start_lab, wait_until


def write_params(tmp_path: Path, results: Path, exp_id: str, **planner: Any) -> tuple[Path, Path]:
    port = free_port()
    bus = tmp_path / "bus"
    overrides = {
        "sim_lab": {"ros__parameters": {
            "real_time_factor": 6.0, "qtm_port": port, "dbus_socket": str(bus), "seed": 3}},
        "qtm_bridge": {"ros__parameters": {"port": port}},
        "map_elites": {"ros__parameters": {
            "protocol": "paper", "n_shared": 2, "n_arm": 2, "duration": 3.0, "cooldown": 0.5,
            "threshold": 100, "seed": 1, "results_dir": str(results), "experiment_id": exp_id,
            **planner}},
    }  # fmt: skip
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(overrides))
    return path, bus


def start_planner(graph: Graph, params: Path, name: str = "map_elites") -> Any:
    base = share("tensegrity_bringup", "config", "sim_lab.yaml")
    return graph.start("tensegrity_qd", "map_elites", name=name, args=[
        "--ros-args", "--params-file", str(base), "--params-file", str(params)])  # fmt: skip


def load_records(exp_dir: Path) -> list[dict[str, Any]]:
    return json.loads((exp_dir / "checkpoint.json").read_text())["records"]


@pytest.mark.integration
@pytest.mark.slow
def test_paper_experiment_end_to_end(graph: Graph, tmp_path: Path) -> None:
    from tensegrity_qd.analysis import table_one
    from tensegrity_qd.cli.report import main as report_main
    from tensegrity_qd.core import Experiment, GridSpec, TrialRecordData, archives_from_records
    from tensegrity_qd.io import read_trial_bag, read_with_mcap, records_from_bags

    results = tmp_path / "results"
    params, bus = write_params(tmp_path, results, "e2e")
    start_lab(graph, params, bus)
    planner = start_planner(graph, params)
    assert wait_until(lambda: not planner.alive(), timeout=420), "experiment did not finish"
    assert planner.process.returncode == 0, planner.log()[-3000:]

    exp_dir = results / "e2e"
    records = [TrialRecordData.from_mapping(r) for r in load_records(exp_dir)]
    assert [r.trial_id for r in records] == list(range(len(records)))
    slots = {r.slot for r in records}
    assert slots == set(range(6)), "2 shared + 2 mutation + 2 random budget slots"
    ok = [r for r in records if r.status == 0]
    assert ok, "no trial measured a behavior"

    # One bag per trial, read back by rosbags and by the independent mcap reader.
    bags = sorted((exp_dir / "bags").iterdir())
    assert [b.name for b in bags] == [f"trial_{r.trial_id:05d}" for r in records]
    for record in records:
        bag = read_trial_bag(exp_dir / "bags" / f"trial_{record.trial_id:05d}")
        assert bag.trial_record is not None and int(bag.trial_record["trial_id"]) == record.trial_id
        mcap_counts = read_with_mcap(bag.path)
        assert mcap_counts.get("/qd/trial", 0) >= 1
        if record.status == 0:
            series = bag.rigid_bodies()
            assert len(series) > 100, f"trial {record.trial_id}: only {len(series)} mocap frames"
            assert mcap_counts["/mocap/rigid_bodies"] == bag.topics["/mocap/rigid_bodies"]
            assert abs(bag.trial_record["behavior"]["dx"] - record.dx) < 1e-9

    # The archive equals what the trial records imply.
    state = json.loads((exp_dir / "checkpoint.json").read_text())
    restored = Experiment.from_dict(state)  # raises if stored archives differ from the records
    rebuilt = archives_from_records(records, GridSpec(), "paper")
    assert set(rebuilt) == {"map_elites", "random"}
    for arm, archive in rebuilt.items():
        assert archive == restored.archives[arm]
        expected_bins = {r.bin for r in ok if r.arm in (arm, "shared")}
        assert {e.bin for e in archive.elites()} == expected_bins

    # Report from the bags alone; Table I matches the records.
    from_bags, _ = records_from_bags(exp_dir)
    assert [r.trial_id for r in from_bags] == [r.trial_id for r in records]
    report_main([str(exp_dir), "--out", str(tmp_path / "report")])
    for name in ("table1.md", "table1.csv", "coverage.png", "fig5_map_elites.png",
                 "fig6_random.png"):  # fmt: skip
        assert (tmp_path / "report" / name).stat().st_size > 0
    rows_records = table_one(records, GridSpec(), "paper")
    rows_bags = table_one(from_bags, GridSpec(), "paper")
    assert rows_records == rows_bags
    from tensegrity_qd.analysis import read_table_csv

    csv_rows = read_table_csv(tmp_path / "report" / "table1.csv")
    assert len(csv_rows) == len(rows_records)
    for row, csv_row in zip(rows_records, csv_rows, strict=True):
        assert int(csv_row["unique_behaviors"]) == row.unique_behaviors
        assert int(csv_row["trials"]) == row.trials


@pytest.mark.integration
@pytest.mark.slow
def test_planner_sigkill_resumes_without_losing_or_duplicating(
    graph: Graph, tmp_path: Path
) -> None:
    from tensegrity_qd.io import read_trial_bag

    results = tmp_path / "results"
    # 12 s trials: 2 s of wall time at 6x, so the SIGKILL 0.5 s after a bag opens lands inside the
    # trial (4 s trials took 0.67 s on the default robot paper2020, whose 1 ms step keeps up with
    # 6x, and the kill sometimes fell between two trials: no open bag to abort).
    params, bus = write_params(tmp_path, results, "crash", duration=12.0)
    start_lab(graph, params, bus)
    planner = start_planner(graph, params)
    exp_dir = results / "crash"

    def mid_trial() -> bool:
        done = (
            (exp_dir / "trials.jsonl").read_text().count("\n")
            if (exp_dir / "trials.jsonl").exists()
            else 0
        )
        return done >= 1 and (exp_dir / "bags" / f"trial_{done:05d}").exists()

    assert wait_until(mid_trial, timeout=240), planner.log()[-3000:]
    time.sleep(0.5)
    planner.signal(signal.SIGKILL)
    planner.process.wait(timeout=10)
    interrupted = (exp_dir / "trials.jsonl").read_text().count("\n")
    bag_dir = exp_dir / "bags" / f"trial_{interrupted:05d}"
    # The recorder notices the planner is gone and closes the bag, marked aborted.
    assert wait_until(lambda: _bag_status(bag_dir) == 4, timeout=30), _bag_status(bag_dir)

    again = start_planner(graph, params, name="map_elites_resumed")
    assert wait_until(lambda: not again.alive(), timeout=420), "resumed experiment did not finish"
    assert again.process.returncode == 0, again.log()[-3000:]
    assert "recording it as aborted" in again.log()
    records = load_records(exp_dir)
    assert [r["trial_id"] for r in records] == list(range(len(records)))
    assert records[interrupted]["status"] == 4
    assert {r["experiment_id"] for r in records} == {"crash"}
    consumed = [r["slot"] for r in records if r["status"] in (0, 1)]
    assert sorted(consumed) == list(range(6)), "every budget slot done exactly once"
    bag = read_trial_bag(bag_dir)
    assert bag.aborted


def _bag_status(bag_dir: Path) -> int | None:
    from tensegrity_qd.io import BagError, read_trial_bag

    try:
        return read_trial_bag(bag_dir).status
    except BagError:
        return None


@pytest.mark.integration
@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ({"protocol": "bogus"}, "unknown protocol 'bogus'"),
        ({"n_arm": 0}, "n_arm"),
        ({"results_dir": "/proc/no_such_dir"}, "not writable"),
        ({"no_such_key": 3}, "unknown parameter(s) ['no_such_key']"),
    ],
)
def test_bad_planner_input_is_refused_before_any_motor_turns(
    graph: Graph, tmp_path: Path, parameters: dict[str, Any], message: str
) -> None:
    params = {"results_dir": str(tmp_path / "r"), "experiment_id": "bad", **parameters}
    node = graph.start("tensegrity_qd", "map_elites", parameters=params)
    assert wait_until(lambda: not node.alive(), timeout=30)
    assert node.process.returncode == 2
    assert message in node.log(), node.log()
    assert "configuration error" in node.log()
