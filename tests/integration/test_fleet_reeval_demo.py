"""A fleet's re-evaluation phase through the graph (issues 25 + 27), as a user runs it.

`demo --robots 2 --reeval-k 2 --reeval-budget 8` (separate processes: sim_lab with two robots,
each robot's driver, bridge, descriptor and recorder under its namespace, one planner): after
the search, the 4 fittest elites (the two arms alternating) are re-run twice each. Checked from
the bags alone: every re-run is one bag naming its robot, each elite's two re-runs on the two
robots (archive_scope shared), the elites re-run are the ones the search's bags imply, and the
report (run again, as `report EXPERIMENT`) shows the corrected figures and the re-runs per robot.
"""

from __future__ import annotations

import subprocess
from collections import Counter
from pathlib import Path

import pytest
from harness import cut_in_flight, finish_demo, resolve_executable, ros_environment, start_demo

from tensegrity_qd.core import STATUS_OK, GridSpec, archives_from_records
from tensegrity_qd.core.corrected import reeval_order
from tensegrity_qd.io import BagError, iter_experiment_bags, record_from_message_dict

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(600)]

K, BUDGET = 2, 8
FLEET = ["--robots", "2", "--n-shared", "2", "--n-arm", "2", "--duration", "2", "--cooldown", "0.5",
         "--no-live-view", "--no-recentre", "--reeval-k", str(K), "--reeval-budget", str(BUDGET)]  # fmt: skip


def test_two_robots_rerun_the_final_elites_recorded_with_their_robot(tmp_path: Path) -> None:
    results = tmp_path / "results"
    lines = finish_demo(start_demo(results, 3, "fr", FLEET), results, "fr")
    folder = results / "fr"
    bags = list(iter_experiment_bags(folder))
    assert not [b for b in bags if isinstance(b, BagError)], bags
    records, robots = [], {}
    for bag in bags:
        assert not isinstance(bag, BagError) and bag.trial_record is not None, bag
        r = record_from_message_dict(bag.trial_record)
        assert r.trial_id == bag.trial_id
        records.append(r)
        robots[r.trial_id] = bag.metadata.get("robot", "")
        assert r.robot == robots[r.trial_id]  # the message names its robot too
    assert len(records) == len(lines)  # one bag per trial, nothing lost or twice
    search = [r for r in records if r.phase != "reevaluation"]
    runs = [r for r in records if r.phase == "reevaluation"]
    assert min(r.trial_id for r in runs) > max(r.trial_id for r in search)  # after the search
    ok = [r for r in runs if r.status == STATUS_OK]
    assert len(ok) == BUDGET, [(r.trial_id, r.status, r.status_detail) for r in runs]
    # the elites re-run are the search's final elites (rebuilt from its bags), fittest first
    archives = archives_from_records(search, GridSpec(), "paper")
    plan = reeval_order(archives, K, BUDGET)
    assert Counter((r.arm, r.parameters) for r in ok) == Counter(
        (arm, e.parameters) for arm, e in plan)  # fmt: skip
    # every re-run names its elite by trial id (parent_trial_id), one of the search's with its p
    assert Counter(r.parent_trial_id for r in ok) == Counter(e.trial_id for _, e in plan)
    by_id = {r.trial_id: r for r in search}
    assert all(by_id[r.parent_trial_id].parameters == r.parameters for r in runs)  # type: ignore[index]
    for arm, e in plan[: BUDGET // K]:  # each elite's two re-runs: once on each robot
        mine = [robots[r.trial_id] for r in ok if (r.arm, r.parameters) == (arm, e.parameters)]
        assert sorted(mine) == ["robot_1", "robot_2"], (arm, e, mine)
    assert {robots[r.trial_id] for r in search if r.status == STATUS_OK} == {"robot_1", "robot_2"}
    # the report from the bags alone, as a user runs it again
    env = ros_environment(0)
    done = subprocess.run([str(resolve_executable("tensegrity_qd", "report")), str(folder)],  # noqa: PLW1510
                          capture_output=True, text=True, env=env, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    table = (folder / "report" / "table1.md").read_text()
    total = next(x for x in table.splitlines() if x.startswith("| mutation total"))
    cells = [c.strip() for c in total.split("|")]
    assert cells[-4].endswith("%") and cells[-4] != "–", total  # corrected coverage
    assert "mutation re-evaluation (" in table and "## Re-evaluation per robot" in table
    per_robot = [x for x in table.splitlines() if x.startswith(("| robot_1 |", "| robot_2 |"))]
    assert len(per_robot) == 4 and sum(int(x.split("|")[4]) for x in per_robot) == BUDGET
    assert (folder / "report" / "elites_map_elites_corrected.csv").is_file()
    print(f"{len(records)} bags: {len(search)} search + {len(runs)} re-runs "
          f"({Counter(robots[r.trial_id] for r in runs)}); {total}")


def test_a_fleet_killed_mid_reevaluation_resumes_its_reruns(tmp_path: Path) -> None:
    """The whole graph SIGKILLed with re-runs recorded and one in flight, then `demo` again:
    the re-evaluation continues where it stopped (the in-flight re-run aborted and retried),
    every re-run slot once, the earlier records unchanged, the strict report passes."""
    import json
    import os
    import signal
    import time

    results = tmp_path / "results"
    folder = results / "cut"
    first = start_demo(results, 5, "cut", FLEET)
    trials, in_flight = folder / "trials.jsonl", folder / "in_flight.json"

    def has_bag(trial_id: int) -> bool:  # its recorder has begun the trial's MCAP file
        return any((folder / "bags" / f"trial_{trial_id:05d}").glob("*.mcap"))

    def cut_now() -> bool:  # a re-run recorded and one running with its bag open
        try:
            lines = [json.loads(x) for x in trials.read_text().splitlines()]
            running = json.loads(in_flight.read_text() or "[]")
        except (OSError, ValueError):
            return False
        return any(x["phase"] == "reevaluation" for x in lines) and any(
            x["spec"]["phase"] == "reevaluation" and has_bag(x["spec"]["trial_id"])
            for x in running)  # fmt: skip

    try:
        deadline = time.monotonic() + 300
        while not cut_now() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert first.poll() is None, "the run ended before a re-run was in flight"
        assert cut_now(), (results.parent / "cut.out").read_text()[-3000:]
        os.killpg(first.pid, signal.SIGKILL)  # planner, recorders, lab: nothing told or closed
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
        first.wait(10)
    before = trials.read_text().splitlines()
    cut = cut_in_flight(folder)
    assert any(x["spec"]["phase"] == "reevaluation" for x in cut), cut
    # A trial dispatched but cut before its recorder opened a bag has none (it never drove);
    # one cut with its bag open (at least one: cut_now) has it repaired.
    bagless = [x for x in cut if not has_bag(x["spec"]["trial_id"])]
    assert len(bagless) < len(cut), cut
    lines = finish_demo(start_demo(results, 5, "cut", FLEET), results, "cut")
    assert [json.dumps(x) for x in lines[: len(before)]] == [
        json.dumps(json.loads(x)) for x in before]  # nothing recorded so far changed  # fmt: skip
    assert sorted(x["trial_id"] for x in lines) == list(range(len(lines)))
    search = 2 + 2 * 2
    done = sorted(x["slot"] for x in lines if x["status"] in (0, 1))
    assert done == list(range(search + BUDGET)), done  # every search and re-run slot once
    for item in cut:
        spec = item["spec"]
        (told,) = [x for x in lines if x["trial_id"] == spec["trial_id"]]
        assert (told["status"], told["robot"]) == (4, item["robot"])
        assert told["status_detail"].startswith("planner interrupted (resumed)")
        (retry,) = [x for x in lines if x["slot"] == spec["slot"] and x["status"] == STATUS_OK]
        assert retry["parameters"] == spec["parameters"] and retry["attempt"] > spec["attempt"]
    bags = [b for b in iter_experiment_bags(folder) if not isinstance(b, BagError)]
    assert len(bags) == len(lines) - len(bagless)  # every bag readable (cut ones repaired)
    out = (results.parent / "cut.out").read_text()
    assert f"Experiment complete ({search + BUDGET} of {search + BUDGET} budget slots)" in out, out[-3000:]
    print(f"cut with {len(before)} records and {len(cut)} in flight; resumed to {len(lines)}")
