"""Atomic checkpoints: round trip, corrupt files, crash-and-resume equivalence."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from qd.qd_fakes import fake_robot, small

from tensegrity_qd.core import Experiment, run_outcomes
from tensegrity_qd.io import (
    CheckpointError,
    load_json,
    load_scheduler,
    save_experiment,
    save_json_atomic,
)


def test_round_trip_and_no_temp_files(tmp_path: Path) -> None:
    p = tmp_path / "ck.json"
    save_json_atomic(p, {"a": [1, 2.5, None]})
    save_json_atomic(p, {"a": 2})
    assert load_json(p) == {"a": 2}
    assert sorted(os.listdir(tmp_path)) == ["ck.json"]


def test_corrupt_missing_empty(tmp_path: Path) -> None:
    p = tmp_path / "ck.json"
    with pytest.raises(CheckpointError, match="does not exist"):
        load_json(p)
    p.write_text("")
    with pytest.raises(CheckpointError, match="is empty"):
        load_json(p)
    exp = Experiment(small())
    run_outcomes(exp, fake_robot, max_trials=5)
    save_experiment(p, exp)
    text = p.read_text()
    p.write_text(text[: len(text) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_scheduler(p)
    p.write_text("[1, 2]")
    with pytest.raises(CheckpointError, match="not a JSON object"):
        load_scheduler(p)
    d = json.loads(text)
    d["records"][2]["trial_id"] = 7
    p.write_text(json.dumps(d))
    with pytest.raises(CheckpointError, match="invalid"):
        load_scheduler(p)
    with pytest.raises(CheckpointError, match="serialise"):
        save_json_atomic(tmp_path / "x.json", {"v": float("nan")})


def test_unwritable_folder(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="cannot write checkpoint"):
        save_json_atomic(tmp_path / "missing" / "ck.json", {})


def test_crash_after_any_trial_resumes_identically(tmp_path: Path) -> None:
    full = Experiment(small(), "x")
    run_outcomes(full, fake_robot)
    p = tmp_path / "experiment.json"
    exp = Experiment(small(), "x")
    crashes = {4, 17, 30}
    trials = 0
    while True:
        spec = exp.ask()
        if spec is None:
            break
        outcome = exp.skipped_outcome(spec) if spec.skip else fake_robot(spec)
        exp.tell(outcome)
        save_experiment(p, exp)  # after every trial
        trials += 1
        if trials in crashes:  # planner dies: all in-memory state is lost
            del exp
            exp = load_scheduler(p)
    assert [r.trial_id for r in exp.records] == list(range(50))
    assert exp.records == full.records and exp.archives == full.archives
