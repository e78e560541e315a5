"""The `study` command: jobs, resume, local processes vs a Dask LocalCluster, report (ROS-free)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest

from tensegrity_qd.cli.study import STATUS_OK, final_archive, main
from tensegrity_qd.core import Archive, GridSpec

SMALL = ["--world", "analytic", "--protocol", "t:15+15", "--seeds", "0", "1",
         "--union-trials", "250", "--repro-k", "2", "--workers", "2"]  # fmt: skip
EMITTERS = ["--emitter", "random", "gaussian", "surrogate"]


def _trials(path: Path) -> list[list[Any]]:
    """Trials without the ask time (wall clock, differs run to run)."""
    return [t[:7] for t in json.loads(path.read_text())["trials"]]


def test_study_writes_one_file_per_job_and_a_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "s"
    assert main([str(out), *SMALL, *EMITTERS]) == 0
    md = capsys.readouterr().out
    for em in ("random", "gaussian", "surrogate"):
        for seed in (0, 1):
            arm = out / "arms" / "t" / em / f"seed{seed}.json"
            assert len(_trials(arm)) == 15
        for seed in (0, 1):  # every seed's elites re-run by default: corrected figures per seed
            assert (out / "repro" / "t" / em / f"seed{seed}_k2_n30.json").exists()
        assert f"| t | {em} | 2 |" in md
    assert len(json.loads((out / "union" / "chunk0.json").read_text())["trials"]) == 250
    # every arm of a seed starts from the same shared trials and runs on the same noise seeds
    shared = json.loads((out / "shared" / "t" / "seed0.json").read_text())["trials"]
    assert len(shared) == 15
    rows = list(csv.DictReader((out / "study.csv").open()))
    assert {r["emitter"] for r in rows} == {"random", "gaussian", "surrogate"}
    rnd = next(r for r in rows if r["emitter"] == "random")
    assert float(rnd["new_vs_random_mean"]) == pytest.approx(1.0)
    assert float(rnd["trials_mean"]) == 30
    reach = int(rnd["reachable_bins"])
    assert reach >= max(float(r["bins_final_max"]) for r in rows)
    for r in rows:  # per seed, ';'-separated: both seeds re-run
        per_seed = zip(*(r[k].split(";") for k in ("repro_good", "repro_tested", "repro_elites")), strict=True)
        assert [0 <= int(g) <= int(n) == int(e) for g, n, e in per_seed] == [True, True]
    assert f"**{reach}**" in md
    for png in ("coverage.png", "trials.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first = tmp_path / "first"  # --repro-seeds 1: the first seed's elites only
    assert main([str(first), *SMALL, "--repro-seeds", "1", "--emitter", "random"]) == 0
    assert (first / "repro" / "t" / "random" / "seed0_k2_n30.json").exists()
    assert not (first / "repro" / "t" / "random" / "seed1_k2_n30.json").exists()


def test_study_resumes_mid_arm_and_never_recomputes_a_finished_job(tmp_path: Path) -> None:
    out = tmp_path / "s"
    args = [str(out), *SMALL, "--emitter", "surrogate", "--seeds", "0", "--repro-k", "0",
            "--union-trials", "0"]  # fmt: skip
    assert main(args) == 0
    arm = out / "arms" / "t" / "surrogate" / "seed0.json"
    whole = _trials(arm)
    shared = out / "shared" / "t" / "seed0.json"
    stamp = shared.stat().st_mtime_ns
    # a study killed after 10 trials of the arm: its checkpoint holds them, the result does not exist
    data = json.loads(arm.read_text())
    arm.with_suffix(".partial.json").write_text(json.dumps({"trials": data["trials"][:10]}))
    arm.unlink()
    assert main(args) == 0
    assert _trials(arm) == whole  # the emitter was rebuilt by replaying tell: same proposals
    assert not arm.with_suffix(".partial.json").exists()
    assert shared.stat().st_mtime_ns == stamp


def test_dask_cluster_gives_the_same_results_as_local_processes(tmp_path: Path) -> None:
    distributed = pytest.importorskip("dask.distributed")
    local, remote = tmp_path / "local", tmp_path / "dask"
    args = [*SMALL, "--emitter", "random", "gaussian", "--repro-k", "0", "--union-trials", "250"]
    assert main([str(local), *args]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:  # fmt: skip
        assert main([str(remote), *args, "--dask", cluster.scheduler_address]) == 0
    files = sorted(p.relative_to(local) for p in local.glob("*/**/*.json"))
    assert len(files) == 2 + 4 + 1  # shared x2, arms x4, union x1
    for rel in files:
        assert _trials(remote / rel) == _trials(local / rel), rel


def test_bad_input_is_refused_before_anything_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "s"
    assert main([str(out), "--world", "analytic", "--emitter", "random", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown emitter(s) ['nope']" in err and "surrogate" in err
    assert not out.exists()
    assert main([str(out), "--world", "analytic", "--protocol", "t:0+5"]) == 2
    assert "N1 and N2 must be positive" in capsys.readouterr().err
    assert main([str(out), "--world", "analytic", "--seeds", "1", "1"]) == 2
    assert main([str(out), "--world", "analytic", "--threshold", "900"]) == 2
    small = ["--protocol", "t:3+2", "--emitter", "random", "--seeds", "0", "--union-trials", "0",
             "--repro-k", "0", "--workers", "1"]  # fmt: skip
    assert main([str(out), "--world", "analytic", *small]) == 0
    assert main([str(out), "--world", "analytic", "--threshold", "50", *small]) == 2
    assert "other settings" in capsys.readouterr().err


def test_study_runs_the_simulated_robot(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    out = tmp_path / "s"
    args = [str(out), "--protocol", "t:4+3", "--emitter", "random", "gaussian", "--seeds", "0",
            "--union-trials", "0", "--repro-k", "1", "--workers", "2"]  # fmt: skip
    assert main(args) == 0
    trials = json.loads((out / "arms" / "t" / "gaussian" / "seed0.json").read_text())["trials"]
    shared = json.loads((out / "shared" / "t" / "seed0.json").read_text())["trials"]
    moved = [t for t in [*shared, *trials] if t[3] == 0]
    assert moved, "no OK trial"
    assert any(abs(t[4]) + abs(t[5]) > 0.005 for t in moved)  # the robot moved


def test_noise_aware_arms_and_corrected_metrics_per_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "s"
    args = [str(out), "--world", "analytic:0.02", "--protocol", "t:10+20", "--seeds", "0", "1",
            "--union-trials", "0", "--repro-k", "3", "--repro-seeds", "2", "--workers", "2",
            "--emitter", "random", "gaussian@adaptive", "gaussian@deep_grid",
            "gaussian@adaptive:agree=2"]  # fmt: skip
    assert main(args) == 0
    rows = {r["emitter"]: r for r in csv.DictReader((out / "study.csv").open())}
    assert set(rows) == {"random", "gaussian@adaptive", "gaussian@deep_grid",
                         "gaussian@adaptive:agree=2"}
    # agree=2: every reported elite has at least 2 of its 3 runs (shared phase included) in its bin
    arm = json.loads((out / "arms" / "t" / "gaussian@adaptive:agree=2" / "seed0.json").read_text())
    runs = [*json.loads((out / "shared" / "t" / "seed0.json").read_text())["trials"], *arm["trials"]]
    grid = GridSpec(bins=(12, 12, 6))
    reported = final_archive(runs[:10], runs[10:], grid, "gaussian@adaptive:agree=2").elites()
    assert reported
    for e in reported:
        mine = [t for t in runs if tuple(t[:3]) == e.parameters and t[3] == STATUS_OK]
        assert len(mine) >= 3
        assert sum(Archive(grid).index(*t[4:7])[0] == e.bin for t in mine[:3]) >= 2
    for em, r in rows.items():
        assert float(r["trials_mean"]) == 30  # the adaptive arm's own re-runs are among its 20
        rep = json.loads((out / "repro" / "t" / em / "seed1_k3_n30.json").read_text())
        assert all(len(e[3]) == 3 for e in rep["elites"])  # every elite, each re-run's behavior
        assert 0 < float(r["corrected_bins_mean"]) <= float(r["bins_final_max"])
        assert 0 <= float(r["reproduce_share_min"]) <= 1
    adaptive = json.loads((out / "arms" / "t" / "gaussian@adaptive" / "seed0.json").read_text())
    seen = [tuple(t[:3]) for t in adaptive["trials"]]
    assert len(set(seen)) < len(seen)  # the arm re-ran parameter sets itself
    md = capsys.readouterr().out
    assert "corrected bins" in md and "Bin stay" in md and "| 6x6x3 | 108 |" in md
    # the same study re-binned on a coarser grid (no robot trial): fewer, steadier bins
    assert main([str(out), "--report-only", "--bins", "6", "6", "3"]) == 0
    coarse = {r["emitter"]: r for r in csv.DictReader((out / "grid_6x6x3" / "study.csv").open())}
    for em, r in coarse.items():  # agree=2 aside: on a coarser grid more runs agree on a bin
        if em != "gaussian@adaptive:agree=2":
            assert float(r["bins_final_mean"]) <= float(rows[em]["bins_final_mean"])
    assert main([str(out), "--bins", "6", "6", "3", *args[1:]]) == 2  # only with --report-only
    for arm, why in (("random@adaptive", "random control keeps"),
                     ("bop_elites@adaptive", "cannot be used with emitter 'bop_elites'"),
                     ("gaussian@deep", "unknown archive 'deep'"),
                     ("gaussian@adaptive:agree=two", "archive option 'agree=two' is not key=number"),
                     ("gaussian@adaptive:agree=4", "agree must be an integer 0..samples (3)"),
                     ("gaussian@adaptive:depth=2", "bad options ['depth']")):  # fmt: skip
        assert main([str(tmp_path / "bad"), "--world", "analytic", "--emitter", arm]) == 2
        assert why in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path / "bad"), "--world", "analytic:lots"])
    assert "--world must be physics, analytic or analytic:SD" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_grid_runs_the_study_on_another_grid_and_is_part_of_its_settings(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "s"
    small = ["--world", "analytic", "--protocol", "t:10+10", "--emitter", "random", "surrogate",
             "--seeds", "0", "--union-trials", "0", "--repro-k", "2", "--workers", "1"]  # fmt: skip
    assert main([str(out), *small, "--grid", "4", "4", "2"]) == 0
    md = capsys.readouterr().out
    assert "| 4x4x2 | 32 |" in md  # the bin stay on the study's own grid
    other = tmp_path / "other"  # a grid outside the bin-stay list gets its row too
    assert main([str(other), *small, "--emitter", "random", "--grid", "5", "5", "3"]) == 0
    assert "| 5x5x3 | 75 |" in capsys.readouterr().out
    stored = json.loads((out / "study.json").read_text())["settings"]["grid"]
    assert stored["bins"] == [4, 4, 2] and stored["lower"][0] == pytest.approx(-0.36)
    repro = json.loads((out / "repro" / "t" / "surrogate" / "seed0_k2_n20.json").read_text())
    bins = [e[0] for e in repro["elites"]]
    assert bins and max(bins) < 4 * 4 * 2  # the archive's bins are the 4x4x2 grid's
    # the same folder on the paper's grid is another study: refused, nothing run
    assert main([str(out), *small]) == 2
    assert "other settings" in capsys.readouterr().err
    assert main([str(out), *small, "--grid", "0", "4", "2"]) == 2
    assert "--grid needs bin counts >= 1" in capsys.readouterr().err
    assert main([str(out), "--report-only", "--grid", "4", "4", "2"]) == 2
    assert "to re-bin a report use --bins" in capsys.readouterr().err


def test_per_seed_figures_agree_with_the_report_and_the_analysis_script_prints_them(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    import importlib.util

    from tensegrity_qd.cli.study import StudySettings, summarise

    out = tmp_path / "s"
    args = [str(out), "--world", "analytic:0.02", "--protocol", "t:10+15", "--seeds", "0", "1",
            "--union-trials", "0", "--repro-k", "3", "--repro-seeds", "2", "--workers", "2",
            "--grid", "4", "4", "2", "--emitter", "random", "gaussian", "gaussian@adaptive"]  # fmt: skip
    assert main(args) == 0
    capsys.readouterr()
    settings = StudySettings.from_mapping(json.loads((out / "study.json").read_text())["settings"])
    rows, facts = summarise(out, settings)
    csv_rows = {r["emitter"]: r for r in csv.DictReader((out / "study.csv").open())}
    assert set(facts["reachable_by_seed"]) == {0, 1}
    assert max(facts["reachable_by_seed"].values()) <= facts["reachable_bins"] <= 32
    for r in rows:
        seeds = r["by_seed"]
        assert set(seeds) == {0, 1}
        for s, fig in seeds.items():
            assert fig["bins_final"] <= facts["reachable_by_seed"][s]
            assert 0 < fig["corrected_bins"] <= fig["bins_final"]  # every elite re-run: both seeds
            assert fig["checked"] == fig["reported"] == fig["bins_final"]
        mean = sum(f["corrected_bins"] for f in seeds.values()) / 2
        assert mean == pytest.approx(float(csv_rows[r["emitter"]]["corrected_bins_mean"]))
        assert max(f["bins_final"] for f in seeds.values()) == float(csv_rows[r["emitter"]]["bins_final_max"])  # fmt: skip
    path = Path(__file__).parents[1] / "benchmarks" / "uqd_seeds.py"
    spec = importlib.util.spec_from_file_location("uqd_seeds", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _, table = mod.seed_table(out, "gaussian")
    by = {(t["emitter"], t["seed"]): t for t in table}
    assert len(table) == 6
    for s in (0, 1):
        assert by[("gaussian", s)]["vs_mutation"] == pytest.approx(1.0)
        assert by[("random", s)]["vs_random"] == pytest.approx(1.0)
        a, m = by[("gaussian@adaptive", s)], by[("gaussian", s)]
        assert a["vs_mutation"] == pytest.approx(a["corrected"] / m["corrected"])
    assert mod.main([str(out), "--markdown"]) == 0
    text = capsys.readouterr().out
    assert "grid 4x4x2 (32 bins)" in text and "| t | gaussian@adaptive | 1 |" in text
    assert "gaussian@adaptive: corrected >= 1.5x mutation " in text
    assert mod.main([str(tmp_path / "none")]) == 2
