"""The demo's progress bar counts budget slots (retries beside), so it ends at 100 %."""

from __future__ import annotations

import json
from pathlib import Path

from tensegrity_bringup.progress import arm_stats, reeval_trials, retries, slots_done


def rec(slot: int, status: int, attempt: int = 0) -> dict[str, object]:
    return {"slot": slot, "status": status, "attempt": attempt, "arm": "shared"}


def test_slots_count_a_retried_slot_once() -> None:
    # slot 1 failed twice (tracking lost = 2), then OK; slot 2 skipped; slot 3 failed (pending)
    records = [rec(0, 0), rec(1, 2), rec(1, 2, 1), rec(1, 0, 2), rec(2, 1), rec(3, 2)]
    assert slots_done(records) == 3
    assert retries(records) == 2
    # a slot given up after its retries counts once the next slot started
    assert slots_done([*records, rec(4, 0)]) == 5


def test_checkpoint_counter_is_exact(tmp_path: Path) -> None:
    checkpoint = tmp_path / "checkpoint.json"
    records = [rec(0, 0), rec(1, 2), rec(1, 2, 1)]
    assert slots_done(records, checkpoint) == 1  # no checkpoint: the records alone
    checkpoint.write_text(json.dumps({"slot": 2}))  # slot 1 given up after its retries
    assert slots_done(records, checkpoint) == 2
    checkpoint.write_text("{not json")
    assert slots_done(records, checkpoint) == 1


def elite(slot: int, arm: str, bin_: int, phase: str = "mutation") -> dict[str, object]:
    return {"slot": slot, "status": 0, "arm": arm, "bin": bin_, "fitness": 0.5, "phase": phase}


def test_the_bar_counts_k_reruns_of_every_elite(tmp_path: Path) -> None:
    # shared bins 1, 2 feed both arms; map_elites adds bin 3; random re-finds bin 2
    records = [elite(0, "shared", 1), elite(1, "shared", 2), elite(2, "map_elites", 3),
               elite(3, "random", 2)]  # fmt: skip
    assert reeval_trials(records, 0) == 0
    assert reeval_trials(records, 2) == 2 * (3 + 2)  # 3 elites + 2 elites, k = 2
    # re-runs fill no bin: the total does not grow during the re-evaluation
    assert reeval_trials([*records, elite(4, "map_elites", 9, "reevaluation")], 2) == 10
    assert reeval_trials(records, 2, budget=7) == 2 * 3  # budget // k elites
    checkpoint = tmp_path / "checkpoint.json"
    checkpoint.write_text(json.dumps({"slot": 4, "reeval_plan": [["map_elites", 2, "r"]] * 4}))
    assert reeval_trials(records, 2, checkpoint=checkpoint) == 4  # a fleet's fixed plan
    checkpoint.write_text(json.dumps({"slot": 4, "reeval_plan": None, "archives": {
        "map_elites": {"elites": [{}, {}]}, "random": {"elites": [{}]}}}))  # fmt: skip
    assert reeval_trials(records, 2, checkpoint=checkpoint) == 6  # the planner's own archives
    checkpoint.write_text("{not json")
    assert reeval_trials(records, 2, checkpoint=checkpoint) == 10  # the records' bins
    assert arm_stats([*records, elite(4, "map_elites", 9, "reevaluation")])["map_elites"][0] == (
        3 / 864)  # re-runs are not coverage
