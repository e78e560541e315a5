"""A fleet's re-evaluation phase (issues 25 + 27): k re-runs of every final elite on N robots.

ROS-free: the dispatcher (which robot re-runs which elite, per archive scope; retries, a robot
lost, a resume mid-phase) and the fleet runner over fake labs (records, bags, a stalled
per_robot phase stopped and resumed).
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path

import pytest
from qd.qd_fakes import small
from qd.test_fleet_dispatch import drive
from qd.test_fleet_runner import SlowLab
from qd.test_runner import config

from tensegrity_qd.analysis.report import corrected_archives, fleet_sections, rerun_rows
from tensegrity_qd.core import (
    STATUS_ABORTED,
    STATUS_OK,
    STATUS_SKIPPED,
    STATUS_TRACKING_LOST,
    Experiment,
    Scheduler,
    TrialSpec,
)
from tensegrity_qd.core.archive import Archive
from tensegrity_qd.core.schedulers.fleet import FleetDispatcher
from tensegrity_qd.io import load_scheduler
from tensegrity_qd.lab import FleetRunner

REEVAL = "reevaluation"
K = 2


def elites_of(d: FleetDispatcher) -> dict[str, dict[str, Archive]]:
    """Robot ("" : the shared archive) -> the final archive of every arm its re-runs check."""
    if d.archive_scope == "per_robot":
        return {robot: own.archives for robot, own in d.own.items()}
    return {"": d.scheduler.archives}


@pytest.mark.parametrize("order", ["fifo", "lifo"])
@pytest.mark.parametrize("scope", ["shared", "per_robot"])
def test_every_final_elite_is_rerun_k_times_after_the_search(scope: str, order: str) -> None:
    d = FleetDispatcher(Experiment(small(reeval_k=K), "e"), ["robot_1", "robot_2"], scope)
    drive(d, [], order=order, fail=frozenset({57}))
    records = d.scheduler.records
    search = small().total_slots
    first_rerun = next(i for i, r in enumerate(records) if r.phase == REEVAL)
    assert all(r.phase != REEVAL for r in records[:first_rerun])
    assert sorted(r.slot for r in records[:first_rerun] if r.status == STATUS_OK
                  or r.status == STATUS_SKIPPED) == list(range(search))  # the search ended first  # fmt: skip
    runs = [r for r in records if r.phase == REEVAL]
    assert runs and all(r.phase == REEVAL for r in records[first_rerun:])
    by_id = {r.trial_id: r for r in records}
    expected = 0
    for robot, archives in elites_of(d).items():
        for arm, archive in archives.items():
            for e in archive.elites():
                mine = [r for r in runs if r.parent_trial_id == e.trial_id and r.arm == arm
                        and r.status == STATUS_OK]  # fmt: skip
                assert len(mine) == K, (robot, arm, e.trial_id, mine)
                assert all(r.parameters == e.parameters for r in mine)
                if scope == "per_robot":  # its own elite, re-run on it alone
                    assert by_id[e.trial_id].robot == robot
                    assert {r.robot for r in mine} == {robot}
                else:  # the shared repertoire: each elite's re-runs on both robots
                    assert {r.robot for r in mine} == {"robot_1", "robot_2"}, (e.trial_id, mine)
                expected += K
    # every re-run counts against the budget: the slots after the search, each consumed once
    done = [r.slot for r in runs if r.status == STATUS_OK]
    assert sorted(done) == list(range(search, search + expected))
    assert d.total_slots == d.scheduler.total_slots == search + expected
    assert any(r.status == STATUS_TRACKING_LOST for r in runs)  # trial 57: failed, retried
    # the report's corrected archives (from the records alone) cover every re-run elite
    corrected = corrected_archives(records, small().grid, "paper")
    if scope == "shared":
        assert all(c.complete and c.k == K for c in corrected.values())
    # per robot, from what the bags hold (no parent trial id): hits in the elite's bin
    bagged = [dataclasses.replace(r, parent_trial_id=None) for r in records]
    rows = rerun_rows(bagged, small().grid, archive_scope=scope)
    assert {r.robot for r in rows} == {"robot_1", "robot_2"}
    assert sum(r.reruns for r in rows) == len(runs)
    assert sum(r.measured for r in rows) == expected
    hits: Counter[tuple[str, str]] = Counter()
    for r in runs:
        elite = by_id[r.parent_trial_id]  # type: ignore[index]
        hits[(r.robot, r.arm)] += r.status == STATUS_OK and r.bin == elite.bin
    assert {(x.robot, x.arm): x.hits for x in rows} == dict(hits)
    assert 0 < sum(hits.values()) < expected  # the toy robot's noise: some land elsewhere


def test_per_robot_budget_is_shared_evenly_between_the_robots() -> None:
    budget = 12  # 6 elites x 2 re-runs, of many more
    d = FleetDispatcher(Experiment(small(reeval_k=K, reeval_budget=budget), "e"),
                        ["robot_1", "robot_2"], "per_robot")  # fmt: skip
    drive(d, [])
    runs = [r for r in d.scheduler.records if r.phase == REEVAL]
    assert len(runs) == budget
    assert Counter(r.robot for r in runs) == {"robot_1": 6, "robot_2": 6}
    for robot, own in d.own.items():  # each robot's fittest elites first
        best = sorted(own.archives["map_elites"].elites(), key=lambda e: -e.fitness)[:2]
        rerun = {r.parent_trial_id for r in runs if r.robot == robot and r.arm == "map_elites"}
        assert {e.trial_id for e in best} <= rerun


def test_a_robot_lost_mid_reevaluation() -> None:
    """shared: its re-run is retried by another robot; per_robot: it waits for that robot."""
    search = small().total_slots
    for scope in ("shared", "per_robot"):
        d = FleetDispatcher(Experiment(small(reeval_k=K), "e"), ["robot_1", "robot_2"], scope)
        running: list[TrialSpec] = []
        while not any(s.phase == REEVAL and d.in_flight[s.trial_id][0] == "robot_2"
                      for s in running):  # fmt: skip
            drive(d, running, 1)
        spec = next(s for s in running if d.in_flight[s.trial_id][0] == "robot_2")
        assert spec.slot >= search
        aborted = d.lose("robot_2", "driver: gone")
        assert aborted is not None and aborted.status == STATUS_ABORTED and aborted.phase == REEVAL
        running.remove(spec)
        drive(d, running)
        records = d.scheduler.records
        if scope == "shared":
            assert d.done
            retry = [r for r in records if r.slot == spec.slot and r.status == STATUS_OK]
            assert len(retry) == 1 and retry[0].robot == "robot_1" and retry[0].attempt == 1
            assert retry[0].parameters == spec.parameters
            continue
        assert not d.done and d.stalled() == ["robot_2"]  # its own elites wait for it
        assert not d.ask(["robot_1"])
        d.join("robot_2")
        assert d.stalled() == []
        drive(d, running)
        assert d.done
        retry = [r for r in records if r.slot == spec.slot and r.status == STATUS_OK]
        assert len(retry) == 1 and retry[0].robot == "robot_2" and retry[0].attempt == 1


@pytest.mark.parametrize("scope", ["shared", "per_robot"])
@pytest.mark.parametrize("cut", [48, 52, 70])  # before the barrier, at it, mid-phase
def test_a_resumed_fleet_continues_its_reevaluation_where_it_stopped(scope: str, cut: int) -> None:
    """From the checkpoint (its re-evaluation plan included) and the trials in flight: the very
    records of the uninterrupted run to the end."""
    robots = ["robot_1", "robot_2", "robot_3"]
    fail = frozenset({51, 66})
    d = FleetDispatcher(Experiment(small(reeval_k=K), "e"), robots, scope)
    running: list[TrialSpec] = []
    drive(d, running, cut, fail)
    assert running and not d.done
    state = json.loads(json.dumps(d.scheduler.to_dict()))
    assert ("reeval_plan" in state) and ((state["reeval_plan"] is None) == (not d.reeval_open))
    saved = Scheduler.from_dict(state)
    in_flight = [(d.in_flight[s.trial_id][0], s) for s in running]
    r = FleetDispatcher(saved, robots, scope, in_flight)
    assert (r.next_slot, r.next_trial_id, r.consumed, r.retries, r.reran, r.total_slots) == (
        d.next_slot, d.next_trial_id, d.consumed, d.retries, d.reran, d.total_slots)
    rest = drive(d, list(running), None, fail)
    resumed = drive(r, list(running), None, fail)
    assert [x.to_dict() for x in resumed] == [x.to_dict() for x in rest]
    assert d.done and r.done and any(x.phase == REEVAL for x in resumed)


def test_a_tampered_reevaluation_plan_is_refused() -> None:
    d = FleetDispatcher(Experiment(small(reeval_k=K), "e"), ["robot_1", "robot_2"], "per_robot")
    drive(d, [], 60)
    state = json.loads(json.dumps(d.scheduler.to_dict()))
    plan = state["reeval_plan"]
    assert plan and {row[2] for row in plan} == {"robot_1", "robot_2"}
    state["reeval_plan"] = [[arm, e, "robot_1"] for arm, e, _ in plan]  # every re-run on robot_1
    with pytest.raises(ValueError, match="re-evaluation plan differs"):
        FleetDispatcher(Scheduler.from_dict(state), ["robot_1", "robot_2"], "per_robot")
    state["reeval_plan"] = [["map_elites", 10_000, ""]]
    with pytest.raises(ValueError, match="names trial 10000, which is no OK record"):
        Scheduler.from_dict(state)


def test_fleet_runner_records_every_rerun_once_with_its_robot(tmp_path: Path) -> None:
    cfg = config(n_shared=4, n_arm=6, threshold=0, reeval_k=K)
    labs = {"robot_1": SlowLab(), "robot_2": SlowLab()}
    runner = FleetRunner(labs, cfg, tmp_path, "exp", report=False, archive_scope="shared")
    assert runner.run()
    exp = runner.experiment
    lines = [json.loads(x) for x in (tmp_path / "exp" / "trials.jsonl").read_text().splitlines()]
    runs = [x for x in lines if x["phase"] == REEVAL]
    elites = sum(len(a) for a in exp.archives.values())
    assert len(runs) == K * elites and sorted(x["trial_id"] for x in lines) == list(range(len(lines)))
    assert Counter((x["parent_trial_id"], x["arm"]) for x in runs) == Counter(
        {(e.trial_id, arm): K for arm, a in exp.archives.items() for e in a.elites()})
    for robot, lab in labs.items():  # each re-run's bag opened by its robot, naming it
        opened = {c[1][0]: c[1][2] for c in lab.calls if c[0] == "open"}
        mine = [x["trial_id"] for x in runs if x["robot"] == robot]
        assert mine and all(opened[t]["robot"] == robot and opened[t]["phase"] == REEVAL
                            for t in mine)  # fmt: skip
    assert load_scheduler(tmp_path / "exp" / "checkpoint.json").total_slots == exp.total_slots
    text = fleet_sections(exp.records, cfg.grid, "paper", archive_scope="shared")
    assert "## Re-evaluation per robot" in text and "| robot_1 | mutation |" in text


def test_a_per_robot_phase_waiting_for_a_lost_robot_stops_then_resumes(tmp_path: Path) -> None:
    """robot_2 lost in the re-evaluation, no joining: the run stops naming it (its re-runs are
    its own); run again with it, every re-run is recorded once, on the elite's robot."""
    cfg = config(n_shared=4, n_arm=6, threshold=0, reeval_k=K)
    lab2 = SlowLab(die_at_drive=12)  # its search trials done, in its re-runs
    first = FleetRunner({"robot_1": SlowLab(), "robot_2": lab2}, cfg, tmp_path, "exp",
                        report=False, archive_scope="per_robot")  # fmt: skip
    assert not first.run()
    assert first.stop_cause.startswith("the re-evaluation waits for robot(s) robot_2 (robot_2: ")
    assert "run the experiment again with it" in first.stop_cause
    before = [r for r in first.experiment.records if r.phase == REEVAL]
    assert any(r.robot == "robot_2" and r.status == STATUS_ABORTED for r in before)
    again = FleetRunner({"robot_1": SlowLab(), "robot_2": SlowLab()}, cfg, tmp_path, "exp",
                        report=False, archive_scope="per_robot")  # fmt: skip
    assert again.run()
    records = again.experiment.records
    by_id = {r.trial_id: r for r in records}
    runs = [r for r in records if r.phase == REEVAL and r.status == STATUS_OK]
    assert len(runs) == K * sum(len(a) for o in again.dispatcher.own.values()
                                for a in o.archives.values())  # fmt: skip
    assert all(by_id[r.parent_trial_id].robot == r.robot for r in runs)  # type: ignore[index]
    assert Counter(r.slot for r in runs) == Counter(set(r.slot for r in runs))  # each slot once
    assert [r.to_dict() for r in records[:len(first.experiment.records)]] == [
        r.to_dict() for r in first.experiment.records]  # nothing recorded before changed


@pytest.mark.parametrize("scope", ["shared", "per_robot"])
def test_deterministic_rounds_run_the_reevaluation_the_same_whatever_robot_is_slow(
    tmp_path: Path, scope: str
) -> None:
    """On the lab's schedule (rounds), the re-runs too follow from the seed alone: the same
    records with either robot the slow one; per_robot rounds give each robot its own re-runs."""
    from qd.test_fleet_runner import ScheduledLab

    def records(folder: Path, walls: dict[str, float]) -> list[dict[str, object]]:
        labs = {robot: ScheduledLab(wall=wall) for robot, wall in walls.items()}
        runner = FleetRunner(labs, config(n_shared=4, n_arm=4, threshold=0, reeval_k=K),
                             folder, "exp", report=False, lab_schedule=True,
                             archive_scope=scope)  # fmt: skip
        assert runner.run()
        keys = ("trial_id", "slot", "robot", "phase", "arm", "parameters", "parent_trial_id")
        return [{k: getattr(r, k) for k in keys} for r in runner.experiment.records]

    a = records(tmp_path / "a", {"robot_1": 0.02, "robot_2": 0.001})
    b = records(tmp_path / "b", {"robot_1": 0.001, "robot_2": 0.02})
    assert a == b
    runs = [x for x in a if x["phase"] == REEVAL]
    assert runs and {x["robot"] for x in runs} == {"robot_1", "robot_2"}
    if scope == "per_robot":
        robot_of = {x["trial_id"]: x["robot"] for x in a}
        assert all(robot_of[x["parent_trial_id"]] == x["robot"] for x in runs)
