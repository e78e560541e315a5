"""Corrected archives, the re-evaluation phase, noise-aware stores and their bad input (ROS-free)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from qd.qd_fakes import fake_robot, small

from tensegrity_qd.analysis import table_one, write_report
from tensegrity_qd.analysis.report import corrected_archives
from tensegrity_qd.core import (
    STATUS_DRIVER_FAULT,
    STATUS_OK,
    Archive,
    Experiment,
    GridSpec,
    Scheduler,
    TrialOutcome,
    TrialSpec,
    archives_from_records,
    run_outcomes,
)
from tensegrity_qd.core.corrected import circular_median, correct, median_behavior, reeval_order
from tensegrity_qd.core.stores import AdaptiveStore, DeepGridStore, check_archive

GRID = GridSpec(bins=(4, 4, 2), lower=(-0.2, -0.2, -math.pi), upper=(0.2, 0.2, math.pi))


def test_median_behavior_takes_the_circular_median_of_dpsi() -> None:
    assert circular_median([3.1, -3.1, 3.0]) == pytest.approx(3.1)  # around pi, not near 0
    assert median_behavior([(0.0, 1.0, 0.1), (2.0, 0.0, 0.2), (1.0, 5.0, 0.3)]) == pytest.approx(
        (1.0, 1.0, 0.2)
    )
    with pytest.raises(ValueError, match="no runs"):
        median_behavior([])


def test_correct_keeps_each_elite_where_its_median_lands() -> None:
    a = Archive(GRID)
    a.add((10, 10, 200), 0.15, 0.15, 0.5, 0)  # a lucky run: its re-runs land elsewhere
    a.add((200, 10, 10), -0.15, -0.15, 0.5, 1)  # reproduces
    a.add((100, 100, 100), 0.15, -0.15, 0.5, 2)  # never re-run
    reruns = {
        (10, 10, 200): [(0.02, 0.02, 0.5), (0.03, 0.01, 0.5), None],
        (200, 10, 10): [(-0.15, -0.14, 0.5), (-0.16, -0.15, 0.4), (0.05, 0.05, 0.5)],
    }
    c = correct(a, reruns)
    assert (c.reported, c.checked, c.reproducible, c.k) == (3, 2, 1, 3)
    assert sorted(ch.failed for ch in c.checks) == [0, 0, 1]
    assert c.reproduce_share == pytest.approx(0.5)
    assert not c.complete
    bins = {e.parameters: e.bin for e in c.archive.elites()}
    assert bins[(10, 10, 200)] == a.index(0.025, 0.015, 0.5)[0]  # moved to its median's bin
    assert bins[(200, 10, 10)] == a.elite(a.index(-0.15, -0.15, 0.5)[0]).bin  # type: ignore[union-attr]
    assert (100, 100, 100) not in bins  # nothing says it repeats
    assert c.coverage == pytest.approx(2 / GRID.cells)
    assert c.qd_score == pytest.approx(sum(e.fitness for e in c.archive.elites()))


def test_reeval_order_rounds_over_every_elite_and_keeps_the_budget() -> None:
    a, b = Archive(GRID), Archive(GRID)
    a.add((10, 10, 200), 0.15, 0.15, 0.5, 0)
    a.add((200, 10, 10), -0.05, -0.05, 0.5, 1)
    b.add((100, 100, 100), 0.15, -0.15, 0.5, 2)
    order = reeval_order({"m": a, "r": b}, 2)
    assert [(arm, e.trial_id) for arm, e in order] == [("m", 0), ("r", 2), ("m", 1)] * 2
    assert [(arm, e.trial_id) for arm, e in reeval_order({"m": a, "r": b}, 2, budget=5)] == [
        ("m", 0), ("r", 2)] * 2  # fmt: skip
    with pytest.raises(ValueError, match="k >= 1"):
        reeval_order({"m": a}, 0)


def test_reevaluation_phase_is_trials_like_any_other_and_resumes_mid_phase() -> None:
    exp = Experiment(small(reeval_k=2), "exp")
    recs = run_outcomes(exp, fake_robot)
    search = [r for r in recs if r.phase != "reevaluation"]
    runs = [r for r in recs if r.phase == "reevaluation"]
    elites = {arm: len(a) for arm, a in exp.archives.items()}
    assert len(search) == 50 and len(runs) == 2 * sum(elites.values())
    assert exp.done and exp.total_slots == len(recs) and exp.ask() is None
    # re-runs check the final archive: they feed none, and name the elite they re-run
    assert archives_from_records(search, exp.config.grid) == exp.archives
    by_id = {r.trial_id: r for r in recs}
    for r in runs:
        elite = by_id[r.parent_trial_id]  # type: ignore[index]
        assert r.parameters == elite.parameters and not r.new_elite and r.bin >= 0
    # killed mid-phase: a restored scheduler continues exactly where the run stopped
    part = Experiment(small(reeval_k=2), "exp")
    run_outcomes(part, fake_robot, max_trials=len(recs) - 7)
    resumed = Scheduler.from_dict(json.loads(json.dumps(part.to_dict())))
    run_outcomes(resumed, fake_robot)
    assert [r.to_dict() for r in resumed.records] == [r.to_dict() for r in recs]


def test_failed_reruns_are_retried_and_the_report_shows_corrected_beside_raw(tmp_path: Path) -> None:  # fmt: skip
    faults = {60, 61}

    def robot(spec: TrialSpec) -> TrialOutcome:
        if spec.trial_id in faults:
            return TrialOutcome(spec.trial_id, STATUS_DRIVER_FAULT, status_detail="link")
        return fake_robot(spec)

    exp = Experiment(small(reeval_k=3), "exp")
    recs = run_outcomes(exp, robot)
    assert recs[60].phase == "reevaluation" and recs[62].parameters == recs[60].parameters
    corrected = corrected_archives(recs, exp.config.grid, "paper")
    assert set(corrected) == {"map_elites", "random"}
    for c in corrected.values():
        assert c.complete and c.k == 3 and 0 <= c.reproducible <= c.checked
    rows = {r.label.split(" (")[0]: r for r in table_one(recs, exp.config.grid)}
    total = rows["mutation total"]
    assert total.trials == 30  # the search's trials; the re-runs have their own row
    assert total.corrected_coverage == pytest.approx(corrected["map_elites"].coverage)
    assert total.corrected_qd == pytest.approx(corrected["map_elites"].qd_score)
    assert total.reproduce == pytest.approx(corrected["map_elites"].reproduce_share)
    assert total.qd_score == pytest.approx(exp.archives["map_elites"].stats.qd_score)
    reeval = rows["mutation re-evaluation"]
    assert reeval.trials == sum(1 for r in recs if r.phase == "reevaluation" and r.arm == "map_elites")
    paths = write_report(recs, tmp_path, exp.config.grid, "paper")
    md = paths.table_md.read_text()
    assert "corrected coverage" in md and "re-evaluation" in md
    assert paths.elites_csv["map_elites_corrected"].read_text().count("\n") == len(exp.archives["map_elites"]) + 1  # fmt: skip
    assert paths.coverage is not None and paths.coverage.read_bytes()[:4] == b"\x89PNG"


def test_bad_reevaluation_and_archive_input_is_refused_before_the_start() -> None:
    with pytest.raises(ValueError, match="reeval_k must be >= 1"):
        small(reeval_k=-1)
    with pytest.raises(ValueError, match="needs reeval_k >= 1"):
        small(reeval_budget=10)
    with pytest.raises(ValueError, match="cannot re-run one elite reeval_k = 5"):
        small(reeval_k=5, reeval_budget=4)
    with pytest.raises(ValueError, match=r"larger than what is left of max_trials 60 .* \(10\)"):
        small(reeval_k=2, reeval_budget=20, max_trials=60)
    with pytest.raises(ValueError, match="smaller than the search's 50"):
        small(max_trials=40)
    assert small(reeval_k=2, max_trials=60).reeval_budget == 10  # what is left
    with pytest.raises(ValueError, match="cannot be used with emitter 'curiosity'"):
        small(archive="deep_grid", emitter="curiosity")
    with pytest.raises(ValueError, match="cannot be used with emitter 'bop_elites'"):
        small(archive="adaptive", emitter="bop_elites")
    with pytest.raises(ValueError, match=r"archive 'adaptive': bad options \['depth'\]"):
        small(archive="adaptive", archive_options={"depth": 3})
    with pytest.raises(ValueError, match="samples must be an integer >= 2"):
        small(archive="adaptive", archive_options={"samples": 1})
    with pytest.raises(ValueError, match="unknown archive 'deep'"):
        check_archive("deep", {})


def test_adaptive_store_reports_a_parameter_set_at_the_median_of_its_runs() -> None:
    s = AdaptiveStore(GRID, samples=3)
    p = (10, 10, 200)
    s.add(p, 0.15, 0.15, 0.5, 0)  # lucky first run in an empty bin: a candidate
    assert len(s.archive) == 0 and s.next_reevaluation() == (p, 0)
    s.add(p, 0.02, 0.02, 0.5, 1)
    s.add(p, 0.03, 0.01, 0.5, 2)
    assert s.next_reevaluation() is None
    (e,) = s.archive.elites()
    assert e.parameters == p and (e.dx, e.dy) == pytest.approx((0.03, 0.02)) and e.trial_id == 0
    # a weaker newcomer in that bin is dropped after one run; a stronger one is re-run
    s.add((11, 11, 200), 0.01, 0.01, 0.1, 3)
    assert s.next_reevaluation() is None
    s.add((12, 12, 200), 0.045, 0.045, 1.0, 4)
    assert s.next_reevaluation() == ((12, 12, 200), 4)


def test_adaptive_store_with_agree_reports_only_sets_whose_runs_confirm_the_bin() -> None:
    s = AdaptiveStore(GRID, samples=3, agree=2)
    straddler, steady = (10, 10, 200), (20, 20, 200)
    for i, (dx, dy) in enumerate(((0.15, 0.15), (0.02, 0.02), (0.15, -0.15))):
        s.add(straddler, dx, dy, 0.5, i)  # three runs, three bins: the median's bin has one
    for i, (dx, dy) in enumerate(((0.15, 0.15), (0.16, 0.14), (0.02, 0.02)), start=3):
        s.add(steady, dx, dy, 0.5, i)  # two of three in one bin: confirmed
    (e,) = s.archive.elites()
    assert e.parameters == steady and s.unconfirmed == 1
    assert s.next_reevaluation() is None  # a rejected set is not re-run again
    s.add(straddler, 0.15, 0.15, 0.5, 6)
    assert len(s.archive) == 1  # nor reported by a later run
    plain = AdaptiveStore(GRID, samples=3)  # agree 0: the median's bin, whatever the runs say
    for i, (dx, dy) in enumerate(((0.15, 0.15), (0.02, 0.02), (0.15, -0.15))):
        plain.add(straddler, dx, dy, 0.5, i)
    assert [e.parameters for e in plain.archive.elites()] == [straddler]
    for bad in (-1, 4, True):
        with pytest.raises(ValueError, match=r"agree must be an integer 0..samples \(3\)"):
            check_archive("adaptive", {"samples": 3, "agree": bad})


def test_adaptive_arm_asks_for_the_reruns_it_needs_through_the_scheduler() -> None:
    exp = Experiment(small(archive="adaptive", archive_options={"samples": 2}), "exp")
    recs = run_outcomes(exp, fake_robot)
    assert len(recs) == 50  # the re-runs are budget slots of the arm: nothing extra
    counts: dict[tuple[int, int, int], int] = {}
    for r in recs:
        if r.arm in ("shared", "map_elites") and r.status == STATUS_OK:
            counts[r.parameters] = counts.get(r.parameters, 0) + 1
    assert all(counts[e.parameters] >= 2 for e in exp.archives["map_elites"].elites())
    assert any(r.arm == "map_elites" and r.parent_trial_id is not None and
               recs[r.parent_trial_id].parameters == r.parameters for r in recs)  # fmt: skip
    assert archives_from_records(recs, exp.config.grid, archive="adaptive",
                                 archive_options={"samples": 2}) == exp.archives  # fmt: skip
    restored = Scheduler.from_dict(json.loads(json.dumps(exp.to_dict())))
    assert restored.archives == exp.archives


def test_deep_grid_keeps_a_population_and_selects_within_the_cell() -> None:
    s = DeepGridStore(GRID, depth=3)
    for i in range(3):
        s.add((10 + i, 10, 10), 0.01 + 0.01 * i, 0.01, 0.1, i)
    picks = {s.archive.sample_elite(np.random.default_rng(i)).trial_id for i in range(40)}
    assert picks == {1, 2}  # fitness-proportional in the cell (normalised: the worst gets 0)
    r = s.add((30, 30, 30), 0.005, 0.005, 0.1, 3)  # full: replaces a random member, even a fit one
    members = s.archive.population[r.bin]
    assert len(members) == 3 and any(m.trial_id == 3 for m in members)
    (top,) = s.archive.elites()
    assert top.fitness == max(m.fitness for m in members)
    exp = Experiment(small(archive="deep_grid"), "exp")
    run_outcomes(exp, fake_robot)
    assert Scheduler.from_dict(json.loads(json.dumps(exp.to_dict()))).archives == exp.archives
