"""Deterministic mode with a fleet (issue 27): the same seed gives the same fleet experiment.

Two `demo --robots 2` runs with one seed, started at the same time (each slows the other, so
which robot finishes a trial first in wall time differs between them), must give identical
records: which robot ran which slot, parameters, status, behavior to the last bit, frames; the
same re-centring decisions and steps (robot v1, walking back beyond 4 cm once the repertoire
allows: at this size each robot's decision is logged, "too thin" so far) and the same Table I.
Each robot's bags hold its own picture (viz/markers under its namespace, recorded as
/viz/markers).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import DEMO_RECORD_FIELDS, finish_demo, start_demo

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(600)]

FLEET = ["--robots", "2", "--n-shared", "4", "--n-arm", "2", "--duration", "4", "--cooldown", "0.5",
         "--no-live-view", "--arena-radius", "0.3", "--recentre-radius", "0.04",
         "--recentre-tolerance", "0.02", "--recentre-min-elites", "3", "--robot", "v1"]  # fmt: skip
STEP_FIELDS = ("step", "before_trial", "parameters", "status", "dx", "dy", "dpsi")


def lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def decisions(log: Path) -> list[str]:
    """The planner's re-centring decisions ('[robot_i] before trial N: ...'), log stamp dropped."""
    return sorted(line.split("]: ", 1)[1] for line in log.read_text().splitlines()
                  if "]: [robot_" in line and "] before trial " in line)  # fmt: skip


def test_same_seed_same_fleet_experiment(tmp_path: Path) -> None:
    results = tmp_path / "results"
    runs = [start_demo(results, 6, exp, FLEET) for exp in ("a", "b")]  # side by side
    a, b = (finish_demo(p, results, exp) for p, exp in zip(runs, ("a", "b"), strict=True))
    fields = ("robot", *DEMO_RECORD_FIELDS)
    assert [{k: r.get(k) for k in fields} for r in a] == [{k: r.get(k) for k in fields} for r in b]
    assert {r["robot"] for r in a if r["status"] == 0} == {"robot_1", "robot_2"}
    # on the lab clock every drive starts at the same time in both runs, counted from the runs'
    # first drive (when the lab began the schedules depends on the graph's start-up): before the
    # fix robot_2's first drive came 0.1 s after robot_1's in one run, with it in the other
    on = [[r["motors_on"] for r in records if r["status"] == 0] for records in (a, b)]
    rel = [[t - min(times) for t in times] for times in on]
    assert rel[1] == pytest.approx(rel[0], abs=1e-6), on
    firsts = [{r["robot"]: r for r in reversed(records)} for records in (a, b)]  # robot's first
    for first in firsts:  # the robots' first drives together (a skipped trial has none)
        assert len({r["motors_on"] for r in first.values() if r["status"] == 0}) <= 1, first
    assert sorted(r["slot"] for r in a if r["status"] in (0, 1)) == list(range(8))
    steps = [[{k: s.get(k) for k in STEP_FIELDS} for s in lines(results / e / "recentre.jsonl")]
             for e in ("a", "b")]  # fmt: skip
    assert steps[0] == steps[1]
    walks = [decisions(results / e / "logs" / "map_elites.log") for e in ("a", "b")]
    assert walks[0] and walks[0] == walks[1]
    tables = [(results / e / "report" / "table1.md").read_bytes() for e in ("a", "b")]
    assert tables[0] == tables[1]
    for e in ("a", "b"):
        for run in lines(results / e / "runs.jsonl"):
            assert run.get("starts_given_up") == 0, run
    ok = [r for r in a if r["status"] == 0]
    for r in ok:
        meta = yaml.safe_load((results / "a" / "bags" / f"trial_{r['trial_id']:05d}" /
                               "metadata.yaml").read_text())  # fmt: skip
        info = meta["rosbag2_bagfile_information"]
        counts = {t["topic_metadata"]["name"]: t["message_count"]
                  for t in info["topics_with_message_count"]}  # fmt: skip
        assert counts.get("/viz/markers", 0) > 0, (r["robot"], counts)
    print(f"{len(a)} records, {len(walks[0])} re-centring decisions and {len(steps[0])} steps "
          f"identical in both runs; robots {[r['robot'] for r in a]}; motors-on (lab s) "
          f"{on[0]} / {on[1]}")
