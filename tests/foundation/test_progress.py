"""The demo's progress bar counts budget slots (retries beside), so it ends at 100 %."""

from __future__ import annotations

import json
from pathlib import Path

from tensegrity_bringup.progress import retries, slots_done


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
