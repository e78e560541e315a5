"""Repeatability-study scheduler: counts, determinism, interleaving, retries, resume, config."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from repeatability.rep_fakes import run, toy_robot

from tensegrity_qd.core import (
    ARM_REPEAT,
    PHASE_REPEAT,
    STATUS_ABORTED,
    STATUS_OK,
    STATUS_TRACKING_LOST,
    Experiment,
    ExperimentConfig,
    RepeatabilityConfig,
    RepeatabilityStudy,
    TrialOutcome,
    below_threshold,
    make_config,
    new_scheduler,
    scheduler_from_dict,
)
from tensegrity_qd.io import CheckpointError, load_scheduler, save_experiment


def small(**kw: object) -> RepeatabilityConfig:
    base: dict[str, object] = {"n_sets": 4, "repeats": 3, "durations": [5.0, 10.0], "seed": 7}
    base.update(kw)
    return RepeatabilityConfig.from_mapping(base)


def test_paper_defaults_and_counts() -> None:
    c = RepeatabilityConfig()
    assert (c.n_sets, c.repeats, c.durations) == (15, 10, (5.0, 10.0, 15.0))
    assert c.total_slots == 15 * 10 * 3 == 450  # 15 sets x 30 runs
    assert len(set(c.parameter_sets)) == 15
    assert not any(below_threshold(p, c.threshold) for p in c.parameter_sets)
    study = RepeatabilityStudy(small(), "t")
    records = run(study, toy_robot())
    assert study.done and study.ask() is None
    assert len(records) == 4 * 3 * 2 == study.config.total_slots == study.slots_done
    counts = Counter((r.parameters, r.duration) for r in records)
    assert set(counts.values()) == {3}, "every set repeated R times at every length"
    assert {r.parameters for r in records} == set(study.config.parameter_sets)
    assert {(r.phase, r.arm, r.protocol) for r in records} == {
        (PHASE_REPEAT, ARM_REPEAT, "repeatability")
    }
    assert list(study.archives) == [ARM_REPEAT]
    assert study.archives[ARM_REPEAT].stats.trials == len(records)


def test_spec_carries_its_own_length_and_record_keeps_it() -> None:
    study = RepeatabilityStudy(small(durations=[2, 4, 8]), "t")
    seen = set()
    while (spec := study.ask()) is not None:
        assert spec.duration in (2.0, 4.0, 8.0) and not spec.skip
        record = study.tell(toy_robot({2.0: (0.01, 0.1), 4.0: (0.01, 0.1), 8.0: (0.01, 0.1)})(spec))
        assert record.duration == spec.duration
        seen.add(spec.duration)
    assert seen == {2.0, 4.0, 8.0}


def test_deterministic_in_seed_and_ask_is_idempotent() -> None:
    a, b = RepeatabilityStudy(small(), "a"), RepeatabilityStudy(small(), "b")
    assert a.run_order() == b.run_order()
    assert a.ask() == a.ask()
    other = RepeatabilityStudy(small(seed=8), "c")
    assert other.config.parameter_sets != a.config.parameter_sets
    assert other.run_order() != a.run_order()
    # given sets: the order still depends on the seed only
    sets = [[200, 10, 50], [30, 220, 90], [120, 120, 120]]
    g1 = RepeatabilityStudy(small(parameter_sets=sets), "g")
    g2 = RepeatabilityStudy(small(parameter_sets=sets), "g")
    assert g1.config.n_sets == 3 and g1.run_order() == g2.run_order()


def test_interleaved_blocks_avoid_drift_bias() -> None:
    c = small(n_sets=5, repeats=4, durations=[5, 10, 15])
    study = RepeatabilityStudy(c, "t")
    plan = study.run_order()
    block = c.block_size
    assert block == 15
    combos = {(p, d) for p in c.parameter_sets for d in c.durations}
    orders = []
    for k in range(c.repeats):
        chunk = plan[k * block : (k + 1) * block]
        assert set(chunk) == combos and len(chunk) == block, (
            "each block runs every combination once"
        )
        orders.append(chunk)
    assert len({tuple(o) for o in orders}) == c.repeats, "every block has its own random order"
    # not grouped: the repeats of one combination are spread over the whole study
    first = plan[0]
    positions = [i for i, x in enumerate(plan) if x == first]
    assert max(positions) - min(positions) >= 2 * block
    # drift balance: the mean position in the run order of every combination is near the middle
    middle = (len(plan) - 1) / 2
    for combo in combos:
        pos = [i for i, x in enumerate(plan) if x == combo]
        assert abs(sum(pos) / len(pos) - middle) < block


def test_failed_trials_are_retried_aborts_do_not_count() -> None:
    study = RepeatabilityStudy(small(max_retries=1), "t")
    spec = study.ask()
    assert spec is not None
    r0 = study.tell(TrialOutcome(spec.trial_id, STATUS_TRACKING_LOST, 0.1, 0, 0, 0.5))
    retry = study.ask()
    assert retry is not None and retry.trial_id == 1 and retry.attempt == 1
    assert (retry.parameters, retry.duration, retry.slot) == (spec.parameters, spec.duration, 0)
    study.tell(TrialOutcome(retry.trial_id, STATUS_ABORTED))
    again = study.ask()
    assert again is not None and again.slot == 0 and again.attempt == 2
    study.tell(TrialOutcome(again.trial_id, STATUS_TRACKING_LOST))  # retry limit reached
    nxt = study.ask()
    assert nxt is not None and nxt.slot == 1
    assert r0.status == STATUS_TRACKING_LOST and len(study.archives[ARM_REPEAT]) == 0
    with pytest.raises(ValueError, match="pending"):
        study.tell(TrialOutcome(99, STATUS_OK))
    with pytest.raises(ValueError, match="not below threshold but told as skipped"):
        study.tell(study.skipped_outcome(nxt))


def test_resume_equals_uninterrupted(tmp_path: Path) -> None:
    evaluate = toy_robot()
    full = RepeatabilityStudy(small(), "x")
    run(full, evaluate)
    p = tmp_path / "checkpoint.json"
    study = RepeatabilityStudy(small(), "x")
    save_experiment(p, study)
    trials = 0
    while True:
        loaded = load_scheduler(p)  # planner dies after every trial: all memory lost
        assert isinstance(loaded, RepeatabilityStudy)
        spec = loaded.ask()
        if spec is None:
            break
        if trials == 5:  # crash between ask (checkpointed pending) and tell
            save_experiment(p, loaded)
            loaded = load_scheduler(p)  # type: ignore[assignment]
            assert isinstance(loaded, RepeatabilityStudy) and loaded.pending == spec
        loaded.tell(evaluate(spec))
        save_experiment(p, loaded)
        trials += 1
    final = load_scheduler(p)
    assert isinstance(final, RepeatabilityStudy) and final.done
    assert final.records == full.records and final.archives == full.archives
    assert json.loads(p.read_text())["format"] == "tensegrity_qd.repeatability/1"


def test_state_round_trip_and_tampering_detected() -> None:
    study = RepeatabilityStudy(small(), "x")
    run(study, toy_robot(), max_trials=7)
    study.ask()
    d = study.to_dict()
    back = RepeatabilityStudy.from_dict(json.loads(json.dumps(d)))
    assert back.to_dict() == d and back.pending == study.pending
    d["records"][2]["dx"] += 0.5
    with pytest.raises(ValueError, match="stored archives differ"):
        RepeatabilityStudy.from_dict(d)
    with pytest.raises(ValueError, match="format"):
        RepeatabilityStudy.from_dict({**study.to_dict(), "format": "nope"})


def test_checkpoint_dispatch_by_format(tmp_path: Path) -> None:
    exp = new_scheduler(ExperimentConfig(n_shared=2, n_arm=2), "e")
    rep = new_scheduler(small(), "r")
    assert isinstance(exp, Experiment) and isinstance(rep, RepeatabilityStudy)
    assert isinstance(scheduler_from_dict(exp.to_dict()), Experiment)
    assert isinstance(scheduler_from_dict(rep.to_dict()), RepeatabilityStudy)
    bad = tmp_path / "c.json"
    bad.write_text('{"format": "tensegrity_qd.repeatability/1"}')
    with pytest.raises(CheckpointError, match="invalid"):
        load_scheduler(bad)


def test_make_config_from_planner_parameters() -> None:
    values: dict[str, object] = {
        "protocol": "repeatability", "n_shared": 100, "n_arm": 400, "sigma": 25.0,
        "threshold": 100, "duration": 10.0, "cooldown": 2.0, "seed": 3,
        "interleave_arms": True, "max_retries": 2, "n_sets": 2, "repeats": 2,
        "durations": [2, 4], "parameter_sets": None,
    }  # fmt: skip
    c = make_config(values)
    assert isinstance(c, RepeatabilityConfig)
    assert (c.n_sets, c.repeats, c.durations, c.cooldown) == (2, 2, (2.0, 4.0), 2.0)
    flat = make_config({**values, "parameter_sets": [200, 10, 50, 30, 220, 90, 100, 100, 100]})
    assert isinstance(flat, RepeatabilityConfig)
    assert flat.parameter_sets == ((200, 10, 50), (30, 220, 90), (100, 100, 100))
    assert flat.n_sets == 3
    paper = make_config({**values, "protocol": "paper"})
    assert isinstance(paper, ExperimentConfig) and paper.n_arm == 400
    # the frozen config names the random sets, and reloads equal
    assert RepeatabilityConfig.from_mapping(c.to_dict()) == c


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"parameter_sets": [[10, 10, 10]]}, "below the threshold"),
        ({"parameter_sets": [[200, 1, 1], [200, 1, 1]]}, "distinct"),
        ({"parameter_sets": [[200, 1]]}, "3 integer speeds"),
        ({"parameter_sets": [200, 1, 1, 5]}, "multiple of 3"),
        ({"parameter_sets": [[300, 1, 1]]}, "0..255"),
        ({"durations": []}, "durations"),
        ({"durations": [5, -1]}, "durations"),
        ({"durations": [5, 5]}, "distinct"),
        ({"repeats": 1}, "repeats"),
        ({"n_sets": 0}, "n_sets"),
        ({"threshold": 765, "n_sets": 2}, "cannot draw 2 distinct"),
        ({"bogus": 1}, "unknown repeatability config key"),
        ({"protocol": "paper"}, "protocol must be 'repeatability'"),
    ],
)
def test_bad_config_is_refused_with_a_clear_message(kw: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        small(**kw)
