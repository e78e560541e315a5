"""Re-centring through the graph: the planner walks the robot back from the arena's edge.

A `demo` (robot v1: its steps are known to move it) on a small arena (0.25 m; the simulated lab's assistant carries the robot back from
beyond it) with re-centring beyond 0.1 m: the robot soon stands near the edge before a trial, and
the planner drives it back with the repertoire so far. Checked from the files a user gets: the
re-centring steps' own bags (marked, with their TrialRecord), recentre.jsonl, trials.jsonl and
the checkpoint hold trials only (no archive update, no budget slot), and Table I's notes count
the re-centring time and every human intervention.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from harness import resolve_executable, ros_environment

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

ARGS = ["--n-shared", "6", "--n-arm", "4", "--duration", "4", "--cooldown", "0.5",
        "--arena-radius", "0.25", "--recentre-radius", "0.1", "--recentre-tolerance", "0.05",
        "--recentre-min-elites", "3", "--robot", "v1", "--no-live-view", "--seed", "2"]  # fmt: skip


def test_the_planner_walks_the_robot_back_from_the_edge(tmp_path: Path) -> None:
    from tensegrity_qd.core import archives_from_records
    from tensegrity_qd.io import iter_experiment_bags, load_scheduler, record_from_message_dict

    results = tmp_path / "results"
    env = ros_environment(0)
    env.pop("ROS_DOMAIN_ID")  # demo reserves its own domain, as for a user
    exe = resolve_executable("tensegrity_bringup", "demo")
    run = subprocess.run([str(exe), *ARGS, "--results", str(results), "--experiment-id", "rc"],
                         capture_output=True, text=True, env=env, timeout=540, check=False)  # fmt: skip
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-4000:]
    folder = results / "rc"
    walked = [json.loads(line) for line in (folder / "recentre.jsonl").read_text().splitlines()]
    assert walked, out[-3000:]
    # the steps' bags: marked re-centring, each with its TrialRecord (phase recentre, no bin)
    bags = list(iter_experiment_bags(folder / "recentre"))
    assert len(bags) == len(walked)
    for bag, step in zip(bags, walked, strict=True):
        assert not isinstance(bag, Exception), bag
        assert bag.metadata["kind"] == "recentre" and bag.metadata["phase"] == "recentre"
        assert bag.metadata["before_trial"] == str(step["before_trial"])
        assert bag.topics.get("/mocap/rigid_bodies", 0) > 0, bag.topics
        r = record_from_message_dict(bag.trial_record or {})
        assert (r.phase, r.trial_id, r.bin) == ("recentre", step["step"], -1)
        assert r.dx == pytest.approx(step["dx"]) and r.motors_off > r.motors_on
    # not trials: the records and the archives are the trials' alone
    trials = [json.loads(line) for line in (folder / "trials.jsonl").read_text().splitlines()]
    assert all(t["phase"] != "recentre" for t in trials)
    exp = load_scheduler(folder / "checkpoint.json")
    assert exp.slots_done == exp.total_slots == 14 and len(exp.records) == len(trials)
    rebuilt = archives_from_records(exp.records, exp.config.grid, exp.config.protocol)
    for arm, archive in exp.archives.items():
        assert sorted((e.bin, e.trial_id) for e in archive.elites()) == sorted(
            (e.bin, e.trial_id) for e in rebuilt[arm].elites())
    trial_bags = [b for b in iter_experiment_bags(folder) if not isinstance(b, Exception)]
    assert len(trial_bags) == len(trials)
    # Table I's notes: re-centring time and the human interventions (counted, whatever they are)
    notes = (folder / "report" / "table1.md").read_text()
    assert f"Re-centring: {len(walked)} steps" in notes, notes
    assert "Human interventions: " in notes and "not recorded" not in notes, notes
    lab_log = "\n".join(p.read_text(errors="replace") for p in (folder / "logs").glob("sim_lab*"))
    resets = lab_log.count("carried back to the start")
    counted = int(notes.split("Human interventions: ")[1].split(" ")[0])
    # every reset up to the last trial's start (one in the last trial may come after it)
    assert resets - 1 <= counted <= resets, (resets, notes)
    assert "re-centred" in out, out[-3000:]
