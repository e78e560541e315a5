"""`calibrate`: bad input is refused by name, a fit converges or is refused, lab figures from bags."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tensegrity_qd.cli.calibrate import (
    PAPER_TARGETS,
    Targets,
    converged,
    load_targets,
    main,
    table_of_seed,
    targets_from_experiment,
)
from tensegrity_sim.robots import load_robot

# 0.5 s trials, 10 + 10 random: a whole calibration in a few CPU seconds
TINY = {"format": "tensegrity_qd.calibration_targets/1", "source": "tiny", "threshold": 100,
        "duration": 0.5, "phase1": {"trials": 10, "unique": 3, "mean_fitness": 0.03},
        "random": {"trials": 10, "new_unique": 2, "mean_fitness": 0.03},
        "repeatability": {"bins": [12, 12, 6], "duration": 0.5, "same_bin": 0.1}}  # fmt: skip
FAST = ["--screen", "1", "--rounds", "1", "--per-round", "1", "--confirm", "1", "--workers", "1",
        "--repeat-sets", "2", "--repeats", "2", "--param", "dead_zone=40:120", "max_hz=60:80"]  # fmt: skip


def write(tmp_path: Path, d: dict, name: str = "t.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def test_paper_targets_are_the_papers_figures() -> None:
    t = load_targets(None)
    assert (t.n1, t.unique1, t.fit1, t.n2, t.new2, t.fit2) == (100, 27, 0.32, 400, 44, 0.36)
    assert t.repeat_bins == (12, 12, 6) and t.repeat_duration == 10.0


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"phase1": {"trials": 100, "mean_fitness": 0.3}}, "missing figure phase1.unique"),
        ({"phase1": {"trials": 100, "unique": 127, "mean_fitness": 0.3}}, "impossible"),
        ({"phase1": {"trials": 100, "unique": 27, "mean_fitness": 3.5}}, "fitness is 0..3"),
        ({"random": {"trials": 400, "new_unique": 900, "mean_fitness": 0.3}}, "random.new_unique"),
        ({"random": {"trials": 400, "mean_fitness": 0.3}}, "missing figure random.new_unique"),
        ({"repeatability": {"bins": [12, 12], "duration": 10, "same_bin": 0.5}}, "3 positive"),
        ({"repeatability": {"bins": [12, 12, 6], "duration": 10, "same_bin": 1.5}}, "same_bin"),
        ({"phase1": {"trials": 100, "unique": "many", "mean_fitness": 0.3}}, "must be a number"),
        ({"bogus": 1}, "unknown keys"),
    ],
)
def test_bad_targets_are_refused_by_name(tmp_path: Path, change: dict, match: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    with pytest.raises(ValueError, match=match):
        Targets.from_mapping({**PAPER_TARGETS, **change})
    path = write(tmp_path, {**PAPER_TARGETS, **change})
    assert main([str(tmp_path / "out"), "--targets", str(path), *FAST]) == 2
    assert match.split(maxsplit=1)[0] in capsys.readouterr().err
    assert not (tmp_path / "out" / "candidates").exists()  # nothing ran


def test_bad_parameters_are_refused_before_anything_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    for args, match in (
        (["--param", "dead_zone=0:300"], "outside its physical range"),
        (["--param", "warp=0:1"], "unknown robot parameter"),
        (["--param", "max_hz=70:40"], "LOW must be below HIGH"),
        (["--fix", "rotor_mass=1.0"], "outside its physical range"),
        (["--param", "dead_zone=40:120", "--fix", "dead_zone=50"], "both searched and fixed"),
        (["--base", "nope"], "unknown robot"),
        (["--targets", str(tmp_path / "missing.json")], "missing.json"),
    ):
        assert main([str(tmp_path / "out"), *args]) == 2
        assert match in capsys.readouterr().err
    assert not (tmp_path / "out" / "candidates").exists()


def test_a_fit_converges_writes_the_model_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out, model = tmp_path / "cal", tmp_path / "robots" / "lab7.json"
    args = [str(out), "--targets", str(write(tmp_path, TINY)), *FAST, "--name", "lab7",
            "--write-model", str(model)]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "**Converged**" in text and "phase 1 (10 random): unique behaviors" in text
    robot = load_robot(str(model))
    assert robot.name == "lab7" and robot.fit["targets"]["phase1"]["unique"] == 3
    assert 40 <= robot.config.dead_zone <= 120
    files = sorted((out / "candidates").glob("*.json"))
    assert len(files) == 3  # screen 1 + round 1 + confirm 1
    stamps = [f.stat().st_mtime_ns for f in files]
    assert main(args) == 0  # resumed: nothing re-measured, same fit
    assert [f.stat().st_mtime_ns for f in files] == stamps
    assert capsys.readouterr().out == text
    # other settings in the same folder are refused
    assert main([*args, "--repeats", "3"]) == 2
    assert "other settings" in capsys.readouterr().err
    # the built-in robot is never replaced
    assert main([str(tmp_path / "c2"), "--targets", str(write(tmp_path, TINY)), *FAST,
                 "--name", "v1", "--write-model", str(tmp_path / "v1.json")]) != 0  # fmt: skip
    assert not (tmp_path / "v1.json").exists()


def test_a_fit_that_does_not_converge_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    hopeless = {**TINY, "phase1": {"trials": 10, "unique": 10, "mean_fitness": 2.9}}
    model = tmp_path / "m.json"
    rc = main([str(tmp_path / "cal"), "--targets", str(write(tmp_path, hopeless)), *FAST,
               "--write-model", str(model)])  # fmt: skip
    assert rc == 3
    err = capsys.readouterr().err
    assert "did NOT converge" in err and "fit1" in err and "no robot file written" in err
    assert not model.exists()


def test_converged_names_every_figure_out_of_tolerance() -> None:
    t = Targets.from_mapping(PAPER_TARGETS)
    good = {"unique1": 28, "fit1": 0.33, "new2": 40, "fit2": 0.37, "same_bin": 0.6, "faults": 0}
    assert converged(good, t) == (True, [])
    ok, why = converged({**good, "unique1": 60, "same_bin": 0.3}, t)
    assert not ok and len(why) == 2 and why[0].startswith("unique1") and why[1].startswith("same_bin")  # fmt: skip
    assert converged({**good, "same_bin": 0.95}, t)[0]  # more repeatable than asked is fine
    ok, why = converged({k: v for k, v in good.items() if k != "new2"}, t)
    assert why == ["new2 not measured"]


def test_table_of_seed() -> None:
    ok, skip = 0, 1
    shared = [[200, 200, 200, ok, 0.07, 0.0, 0.0, 0], [10, 10, 10, skip, 0, 0, 0, 0],
              [200, 100, 50, ok, -0.07, 0.0, 0.0, 0]]  # fmt: skip
    rnd = [[100, 100, 100, ok, 0.07, 0.0, 0.0, 0]]  # a filled bin: no new
    mut = [[201, 200, 200, ok, 0.2, 0.2, 0.0, 0], [202, 200, 200, ok, 0.21, 0.2, 0.0, 0]]
    t = table_of_seed(shared, rnd, mut)
    assert t["phase1_unique"] == 2 and t["random_new"] == 0 and t["mutation_new"] == 1
    assert t["mutation_total"] == 3 and t["random_total"] == 2
    assert t["phase1_fit_all"] == pytest.approx(0.07 / 0.36)
    assert t["mutation_fit_unique"] == pytest.approx(0.41 / 0.36)
    assert t["ratio"] == 1.0  # new / max(random new, 1)


def test_targets_from_an_experiments_bags(tmp_path: Path) -> None:
    from offline.synth import make_experiment

    from tensegrity_qd.analysis.report import table_one
    from tensegrity_qd.io.messages import records_from_bags

    folder = make_experiment(tmp_path / "exp", n_shared=12, n_arm=10, lose_trial=None)
    t = targets_from_experiment(folder)
    rows = table_one(records_from_bags(folder)[0])
    assert (t.n1, t.unique1) == (rows[0].trials, rows[0].unique_behaviors) == (12, t.unique1)
    assert t.fit1 == pytest.approx(rows[0].mean_fitness_all, abs=1e-4)
    rnd = next(r for r in rows if r.arm == "random" and "total" not in r.label)
    assert (t.n2, t.new2) == (rnd.trials, rnd.unique_behaviors)
    assert t.repeat_bins == (12, 12, 6)  # the paper's repeatability conclusion unless told
    with pytest.raises(ValueError, match="no readable trial bag"):
        (tmp_path / "empty").mkdir()
        targets_from_experiment(tmp_path / "empty")
