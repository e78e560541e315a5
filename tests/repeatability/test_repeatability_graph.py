"""The repeatability study through the whole graph on the simulated lab, report from its bags."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from harness import Graph, free_port, start_lab, wait_until
from integration.test_paper_experiment import start_planner


def write_params(tmp_path: Path, results: Path, exp_id: str) -> tuple[Path, Path]:
    port = free_port()
    bus = tmp_path / "bus"
    overrides = {
        "sim_lab": {"ros__parameters": {
            "real_time_factor": 6.0, "qtm_port": port, "dbus_socket": str(bus), "seed": 3}},
        "qtm_bridge": {"ros__parameters": {"port": port}},
        "map_elites": {"ros__parameters": {
            "protocol": "repeatability", "n_sets": 2, "repeats": 2, "durations": [2, 4],
            "cooldown": 0.5, "threshold": 100, "seed": 5, "results_dir": str(results),
            "experiment_id": exp_id}},
    }  # fmt: skip
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(overrides))
    return path, bus


@pytest.mark.integration
@pytest.mark.slow
def test_repeatability_study_through_the_graph(graph: Graph, tmp_path: Path) -> None:
    from tensegrity_qd.analysis import analyse, read_csv
    from tensegrity_qd.cli.repeatability_report import main
    from tensegrity_qd.core import RepeatabilityStudy, TrialRecordData
    from tensegrity_qd.io import read_trial_bag

    results = tmp_path / "results"
    params, bus = write_params(tmp_path, results, "rep")
    start_lab(graph, params, bus)
    planner = start_planner(graph, params)
    assert wait_until(lambda: not planner.alive(), timeout=300), "study did not finish"
    assert planner.process.returncode == 0, planner.log()[-3000:]
    exp_dir = results / "rep"

    state = json.loads((exp_dir / "checkpoint.json").read_text())
    study = RepeatabilityStudy.from_dict(state)
    assert study.done and study.config.total_slots == 2 * 2 * 2
    records = study.records
    assert {(r.phase, r.arm, r.protocol) for r in records} == {
        ("repeat", "repeatability", "repeatability")
    }
    ok = [r for r in records if r.status == 0]
    assert len(ok) == 8, [(r.trial_id, r.status, r.status_detail) for r in records]
    assert sorted((r.parameters, r.duration) for r in ok) == sorted(
        (p, d) for p in study.config.parameter_sets for d in (2.0, 4.0) for _ in range(2)
    )
    # the motors ran for each trial's own length (ROS clock; a loaded host may add a little)
    for r in ok:
        held = r.motors_off - r.motors_on
        assert r.duration - 0.05 <= held < r.duration + 1.5, (r.trial_id, r.duration, held)

    # one bag per trial holding its TrialRecord, with the trial's length
    for r in records:
        bag = read_trial_bag(exp_dir / "bags" / f"trial_{r.trial_id:05d}")
        assert bag.trial_record is not None
        assert float(bag.trial_record["duration"]) == r.duration
        if r.status == 0:
            assert len(bag.rigid_bodies()) > 100

    # the planner wrote the report at the end where `report` puts it; rebuilt from the bags alone
    assert (exp_dir / "repeatability" / "repeatability.md").is_file(), planner.log()[-2000:]
    assert not (exp_dir / "report").exists()
    assert "Recommended:" in planner.log()
    out = tmp_path / "from_bags"
    main([str(exp_dir), "--out", str(out)])
    md = (out / "repeatability.md").read_text()
    assert "Recommended:" in md and (out / "repeatability.png").stat().st_size > 10_000
    spreads = read_csv(out / "spreads.csv")
    assert len(spreads) == 2 * 2 and {int(s["n"]) for s in spreads} == {2}
    rec = json.loads((out / "recommendation.json").read_text())
    from_bags = analyse(TrialRecordData.from_mapping(r.to_dict()) for r in records)
    assert tuple(rec["bins"]) == from_bags.result.recommended_bins
    assert rec["duration"] == from_bags.result.recommended_duration
    # the recommendation follows from the same-bin table's monotone confidence bound (the
    # rule: the finest grid whose bound reaches the target; else none reaches it)
    same = read_csv(out / "same_bin.csv")
    reach = [r for r in same if float(r["same_bin_monotone"]) >= rec["target"]]
    assert rec["underpowered"]  # 2 sets x 2 repeats: fewer than the paper's 5 x 10
    if rec["meets_target"]:
        finest = max(int(r["bins_x"]) * int(r["bins_y"]) * int(r["bins_psi"]) for r in reach)
        assert rec["bins"][0] * rec["bins"][1] * rec["bins"][2] == finest
    else:
        assert not reach
    print(md)
