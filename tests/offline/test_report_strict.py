"""Strict `report`: every unusable trial listed with its cause; non-zero exit for a hole or an
unfinished budget unless allowed (synthetic experiment folders, no ROS)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from offline.synth import make_experiment, run_trial

from tensegrity_qd.analysis.audit import audit_trials
from tensegrity_qd.cli.report import STRICT_FAILED
from tensegrity_qd.cli.report import main as report_main
from tensegrity_qd.core import Experiment, ExperimentConfig, Status, TrialOutcome, TrialRecordData
from tensegrity_qd.io import save_experiment


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # trial 2 loses tracking; the scheduler retries its slot as trial 3
    return make_experiment(tmp_path_factory.mktemp("strict") / "synthetic-paper-s3")


def copy_of(experiment: Path, dest: Path) -> Path:
    shutil.copytree(experiment, dest)
    shutil.rmtree(dest / "report")
    return dest


def record(trial_id: int, slot: int, status: Status, detail: str = "") -> TrialRecordData:
    return TrialRecordData("e", trial_id, "paper", "shared_random", "shared", (200, 200, 200),
                           10.0, int(status), detail, slot=slot, fitness=math.nan)  # fmt: skip


def test_a_complete_experiment_passes_and_notes_the_retried_trial(
    experiment: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = copy_of(experiment, tmp_path / "exp")
    report_main([str(folder)])  # no SystemExit: complete, and the lost trial was made good
    out = capsys.readouterr().out
    table = (folder / "report" / "table1.md").read_text()
    for text in (out, table):
        assert "complete (18 of 18 budget slots)" in text
        assert "trial 2 (slot 2): tracking lost: quality 0.320" in text
        assert "retried as trial 3" in text
        # synthetic bags carry no intervention count: said so, not reported as 0
        assert "Human interventions: not recorded" in text


def test_human_interventions_are_summed_over_planner_sessions() -> None:
    from tensegrity_qd.analysis.audit import human_interventions, interventions_note

    def meta(*counts: int | None) -> list[dict[str, str]]:
        return [{} if c is None else {"human_interventions": str(c)} for c in counts]

    assert human_interventions(meta(0, 0, 1, 1, 3)) == 3
    assert human_interventions(meta(0, 2, 0, 1)) == 3  # resumed: the new session counts from 0
    assert human_interventions(meta(None, 0, 0)) == 0
    assert human_interventions(meta(None, None)) is None
    assert "Human interventions: 3 (the robot carried back" in interventions_note(3)
    assert "not recorded" in interventions_note(None)


def test_lost_and_unreadable_bags_fail_the_strict_report_with_their_causes(
    experiment: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = copy_of(experiment, tmp_path / "damaged")
    shutil.rmtree(folder / "bags" / "trial_00005")  # recording missing
    mcap = folder / "bags" / "trial_00007" / "trial_00007.mcap"
    mcap.write_bytes(mcap.read_bytes()[:200])  # truncated: unreadable
    with pytest.raises(SystemExit) as exc:
        report_main([str(folder)])
    assert exc.value.code == STRICT_FAILED
    captured = capsys.readouterr()
    assert "strict check failed" in captured.err and "2 unusable trial(s)" in captured.err
    assert "trial 5 (slot" in captured.err and "recording missing" in captured.err
    assert "trial 7 (slot" in captured.err and "bag unreadable" in captured.err
    # the report is written all the same, the causes in Table I's notes
    notes = (folder / "report" / "table1.md").read_text()
    assert "recording missing" in notes and "bag unreadable" in notes
    assert "tracking lost" in notes
    report_main([str(folder), "--allow-unusable"])  # accepted: exit 0, still listed
    assert "recording missing" in capsys.readouterr().out


def unfinished_experiment(folder: Path, trials: int) -> tuple[Path, int]:
    """A paper experiment interrupted after `trials` trials: the next one aborted, as at Ctrl-C."""
    cfg = ExperimentConfig.from_mapping({"protocol": "paper", "n_shared": 6, "n_arm": 6, "seed": 3,
                                         "duration": 1.0, "cooldown": 0.0, "threshold": 100})  # fmt: skip
    exp = Experiment(cfg, folder.name)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"experiment_id": folder.name,
                                                    "config": cfg.to_dict(), "planner": {}}))  # fmt: skip
    clock = 5_000_000_000
    for _ in range(trials):
        spec = exp.ask()
        assert spec is not None
        _, clock = run_trial(folder, exp, spec, clock, 50.0, False)
    spec = exp.ask()
    assert spec is not None
    exp.tell(TrialOutcome(spec.trial_id, int(Status.ABORTED), status_detail="planner stopped"))
    save_experiment(folder / "checkpoint.json", exp)
    return folder, spec.trial_id


def test_an_unfinished_experiment_fails_unless_allowed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder, aborted = unfinished_experiment(tmp_path / "unfinished", 4)
    with pytest.raises(SystemExit) as exc:
        report_main([str(folder)])
    assert exc.value.code == STRICT_FAILED
    err = capsys.readouterr().err
    assert "incomplete: 4 of 18 budget slots done" in err
    assert f"trial {aborted} (slot 4): aborted: planner stopped" in err
    with pytest.raises(SystemExit):  # the aborted trial is still a hole
        report_main([str(folder), "--allow-incomplete"])
    capsys.readouterr()
    report_main([str(folder), "--allow-incomplete", "--allow-unusable"])
    out = capsys.readouterr().out
    assert "incomplete: 4 of 18" in out and "aborted: planner stopped" in out


def test_audit_rules() -> None:
    planned = [
        record(0, 0, Status.OK),
        record(1, 1, Status.ABORTED, "descriptor died"),
        record(2, 1, Status.OK),  # slot 1 retried
        record(3, 2, Status.DRIVER_FAULT, "strut_2 link lost"),
        record(4, 2, Status.TRACKING_LOST, "tracking lost: quality 0.1"),  # slot 2 given up
        record(5, 3, Status.SKIPPED),  # below the threshold: by design, usable
        record(6, 4, Status.OK),
    ]
    bags: dict[int, TrialRecordData | None] = {r.trial_id: r for r in planned}
    bags[6] = None  # a bag without its trial record
    bags[9] = None  # a stray bag, unknown to the checkpoint
    audit = audit_trials(planned, bags, {"trial_00042": "truncated"}, True, 5, 5)
    lines = [u.text() for u in audit.unusable]
    assert lines == [
        "trial 1 (slot 1): aborted: descriptor died; retried as trial 2",
        "trial 3 (slot 2): driver fault: strut_2 link lost",
        "trial 4 (slot 2): tracking lost: quality 0.1",
        "trial 6 (slot 4): no trial record in its bag",
        "trial 9: no trial record in its bag",
        "trial_00042: bag unreadable: truncated",
    ]
    assert audit.complete
    assert [u.name for u in audit.holes] == ["trial 3", "trial 4", "trial 6", "trial 9",
                                             "trial_00042"]  # fmt: skip
    assert audit.problems(allow_unusable=True, allow_incomplete=False) == []
    # without bags recorded, a missing bag is no loss; without a checkpoint, completeness unknown
    unrecorded = audit_trials(planned[:1], {}, {}, recorded=False)
    assert unrecorded.unusable == [] and not unrecorded.complete
    assert "unknown" in unrecorded.problems(False, False)[0]


def study_folder(folder: Path, trials: int | None = None, lose: int | None = None) -> Path:
    """A repeatability study's folder with bags: `trials` run (all: None); trial `lose` loses
    tracking and, with no retries, its slot is given up."""
    from tensegrity_qd.core import RepeatabilityConfig, RepeatabilityStudy

    cfg = RepeatabilityConfig.from_mapping({"n_sets": 2, "repeats": 3, "durations": [1.0],
                                            "seed": 5, "max_retries": 0})  # fmt: skip
    study = RepeatabilityStudy(cfg, folder.name)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"experiment_id": folder.name,
                                                    "config": cfg.to_dict(), "planner": {}}))  # fmt: skip
    clock = 5_000_000_000
    while (trials is None or len(study.records) < trials) and (spec := study.ask()) is not None:
        _, clock = run_trial(folder, study, spec, clock, 50.0, spec.trial_id == lose)  # type: ignore[arg-type]
    save_experiment(folder / "checkpoint.json", study)
    return folder


def test_the_repeatability_report_is_strict_too(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tensegrity_qd.cli.repeatability_report import main as study_main

    clean = study_folder(tmp_path / "clean")
    report_main([str(clean)])  # dispatches to the study's report; complete and clean: exit 0
    out = capsys.readouterr().out
    assert "Recommended:" in out and "complete (6 of 6 budget slots)" in out, out
    assert "Every trial was usable." in (clean / "repeatability" / "repeatability.md").read_text()

    holed = study_folder(tmp_path / "holed", lose=2)
    for run_report in (report_main, study_main):
        with pytest.raises(SystemExit) as exc:
            run_report([str(holed)])
        assert exc.value.code == STRICT_FAILED
        err = capsys.readouterr().err
        assert "strict check failed" in err and "1 unusable trial(s)" in err, err
        assert "trial 2 (slot 2): tracking lost" in err, err
    md = (holed / "repeatability" / "repeatability.md").read_text()
    assert "Recommended:" in md and "trial 2 (slot 2): tracking lost" in md
    report_main([str(holed), "--allow-unusable"])  # accepted (still listed)
    assert "tracking lost" in capsys.readouterr().out
    study_main([str(holed), "--from-records", "--allow-unusable"])  # from the checkpoint too
    capsys.readouterr()

    unfinished = study_folder(tmp_path / "unfinished", trials=4)
    with pytest.raises(SystemExit) as exc:
        report_main([str(unfinished)])
    assert exc.value.code == STRICT_FAILED
    assert "incomplete: 4 of 6 budget slots done" in capsys.readouterr().err
    report_main([str(unfinished), "--allow-incomplete"])
    assert "incomplete: 4 of 6" in capsys.readouterr().out
