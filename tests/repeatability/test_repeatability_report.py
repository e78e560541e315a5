"""Repeatability report: the recommendation follows from the measured spreads; files and CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from repeatability.rep_fakes import NOISE, run, toy_robot

from tensegrity_qd.analysis import (
    DEFAULT_CANDIDATES,
    analyse,
    pair_same_bin_1d,
    parse_bins,
    read_csv,
    write_study_report,
)
from tensegrity_qd.cli.repeatability_report import main
from tensegrity_qd.core import (
    STATUS_TRACKING_LOST,
    GridSpec,
    RepeatabilityConfig,
    RepeatabilityStudy,
    TrialRecordData,
)

TARGET = 0.5


def cells(b: tuple[int, int, int]) -> int:
    return b[0] * b[1] * b[2]


def study_records(noise: dict[float, tuple[float, float]] = NOISE, sets: int = 20,
                  repeats: int = 10, seed: int = 0) -> list[TrialRecordData]:  # fmt: skip
    config = RepeatabilityConfig(n_sets=sets, repeats=repeats, durations=tuple(noise), seed=seed)
    return run(RepeatabilityStudy(config, "synthetic"), toy_robot(noise, seed))


def finest_reaching(
    probs: dict[tuple[float, tuple[int, int, int]], float], target: float
) -> tuple[int, int, int] | None:
    ok = [b for (_, b), p in probs.items() if p >= target]
    return max(ok, key=cells) if ok else None


def test_pair_same_bin_formula_matches_monte_carlo() -> None:
    rng = np.random.default_rng(1)
    for std, width in ((0.01, 0.06), (0.02, 0.03), (0.05, 0.2)):
        offset = rng.uniform(0, width, 200_000)
        a = offset + rng.normal(0, std, offset.size)
        b = offset + rng.normal(0, std, offset.size)
        mc = float(np.mean(np.floor(a / width) == np.floor(b / width)))
        assert pair_same_bin_1d(std, width) == pytest.approx(mc, abs=0.005)
    assert pair_same_bin_1d(0.0, 0.06) == 1.0
    assert pair_same_bin_1d(1e-6, 0.06) == pytest.approx(1.0, abs=1e-4)
    assert pair_same_bin_1d(10.0, 0.06) < 0.01


def test_measured_spreads_recover_the_noise() -> None:
    rep = analyse(study_records(), GridSpec(), DEFAULT_CANDIDATES, TARGET)
    for s in rep.lengths:
        sd, sa = NOISE[s.duration]
        assert s.sets == 20 and s.repeats == 200
        assert s.mean_std_dx == pytest.approx(sd, rel=0.15)
        assert s.mean_std_dy == pytest.approx(sd, rel=0.15)
        assert s.mean_std_dpsi == pytest.approx(sa, rel=0.15)


def test_recommendation_follows_from_the_measured_spreads() -> None:
    rep = analyse(study_records(), GridSpec(), DEFAULT_CANDIDATES, TARGET)
    res = rep.result
    # the rule: the finest candidate grid whose monotone bound (confidence bound and spread
    # prediction, over it and every coarser grid) reaches the target; its measured value does too
    assert res.meets_target and not res.underpowered
    assert res.recommended_bins == finest_reaching(res.monotone, TARGET)
    assert res.same_bin[(res.recommended_duration, res.recommended_bins)] >= TARGET
    assert res.monotone[(res.recommended_duration, res.recommended_bins)] >= TARGET
    # ... at the least noisy length (10 s has the smallest spread here)
    quietest = min(rep.lengths, key=lambda s: s.mean_std_dx).duration
    assert res.recommended_duration == quietest == 10.0
    # the probabilities follow from the spreads: the prediction from the measured stds agrees
    # (up to where the 20 set means happen to fall relative to the bin edges)
    errors = [abs(rep.predicted[k] - p) for k, p in res.same_bin.items()]
    assert np.mean(errors) < 0.06 and max(errors) < 0.15, errors
    # ... so the spreads alone give the same recommendation, or (bounds) one step coarser
    alone = finest_reaching(rep.predicted, TARGET)
    assert alone is not None and cells(alone) >= cells(res.recommended_bins)
    # a coarser nested grid is never less repeatable
    for d in NOISE:
        grids = sorted({b for _, b in res.same_bin}, key=cells)
        ps = [res.same_bin[(d, b)] for b in grids if 36 % b[0] == 0 and b[0] % 6 == 0]
        assert ps == sorted(ps, reverse=True)


def test_recommendation_changes_when_the_spreads_change() -> None:
    base = analyse(study_records(), GridSpec(), DEFAULT_CANDIDATES, TARGET).result
    noisier = {d: (3 * sd, 3 * sa) for d, (sd, sa) in NOISE.items()}
    coarse = analyse(study_records(noisier), GridSpec(), DEFAULT_CANDIDATES, TARGET).result
    assert cells(coarse.recommended_bins) < cells(base.recommended_bins)
    assert coarse.recommended_bins == finest_reaching(coarse.monotone, TARGET)
    # a quieter short trial wins the length
    quiet5 = {**NOISE, 5.0: (0.002, math.radians(1.0))}
    fine = analyse(study_records(quiet5), GridSpec(), DEFAULT_CANDIDATES, TARGET).result
    assert fine.recommended_duration == 5.0
    assert cells(fine.recommended_bins) > cells(base.recommended_bins)
    # a stricter target asks for coarser bins
    strict = analyse(study_records(), GridSpec(), DEFAULT_CANDIDATES, 0.9).result
    assert cells(strict.recommended_bins) < cells(base.recommended_bins)


def test_failed_trials_and_thin_groups_are_left_out() -> None:
    records = study_records(sets=3, repeats=2)
    first = records[0]
    failed = TrialRecordData(**{**first.__dict__, "status": STATUS_TRACKING_LOST, "trial_id": 999})
    # drop one OK repeat of the first group: it is left with 1 and cannot give a spread
    kept = [r for r in records if r.trial_id != first.trial_id] + [failed]
    rep = analyse(kept)
    assert rep.trials_other == 1 and rep.trials_ok == len(records) - 1
    assert rep.still == 0
    second = kept[1]
    frozen = TrialRecordData(**{**second.__dict__, "dx": 0.0, "dy": 0.001, "dpsi": 0.0})
    assert analyse([frozen if r is second else r for r in kept]).still == 1
    assert rep.dropped == [(first.parameters, first.duration, 1)]
    assert (first.parameters, first.duration) not in {(r.parameters, r.duration)
                                                      for r in rep.result.spreads}  # fmt: skip
    with pytest.raises(ValueError, match="no \\(set, length\\) with at least 2 OK repeats"):
        analyse(records[:1])


def test_report_files_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    records = study_records(sets=4, repeats=4)
    rep, paths = write_study_report(records, tmp_path / "out")
    md = paths.markdown.read_text()
    assert "Recommended:" in md and "same bin" in md
    assert paths.figure.stat().st_size > 10_000
    spreads = read_csv(paths.spreads_csv)
    assert len(spreads) == 4 * 3
    same = read_csv(paths.same_bin_csv)
    assert len(same) == len(DEFAULT_CANDIDATES) * 3
    chosen = [r for r in same if r["recommended"] == "1"]
    assert len(chosen) == 1
    rec = json.loads(paths.recommendation.read_text())
    assert tuple(rec["bins"]) == rep.result.recommended_bins
    assert (int(chosen[0]["bins_x"]), float(chosen[0]["duration_s"])) == (
        rec["bins"][0], rec["duration"])  # fmt: skip
    # CLI from a planner checkpoint
    exp = tmp_path / "exp"
    exp.mkdir()
    (exp / "checkpoint.json").write_text(json.dumps({"records": [r.to_dict() for r in records]}))
    # (a bare record list, no scheduler state: completeness unknown, which the strict report
    # refuses after writing everything; --allow-incomplete accepts it)
    with pytest.raises(SystemExit) as strict:
        main([str(exp), "--from-records", "--bins", "6x6x3,12x12x6", "--target", "0.6"])
    assert strict.value.code == 3
    assert "completeness unknown" in capsys.readouterr().err
    main([str(exp), "--from-records", "--bins", "6x6x3,12x12x6", "--target", "0.6",
          "--allow-incomplete"])  # fmt: skip
    printed = capsys.readouterr().out
    assert "Recommended:" in printed and (exp / "repeatability" / "repeatability.png").exists()
    rec2 = json.loads((exp / "repeatability" / "recommendation.json").read_text())
    assert rec2["target"] == 0.6 and rec2["bins"] in ([6, 6, 3], [12, 12, 6])
    with pytest.raises(SystemExit) as exc:
        main([str(exp), "--from-records", "--bins", "12x12"])
    assert exc.value.code == 2
    assert "bad grid '12x12'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path / "nowhere")])
    assert "no bags/ folder" in capsys.readouterr().err


def test_parse_bins() -> None:
    assert parse_bins("12x12x6, 24X24x12") == ((12, 12, 6), (24, 24, 12))
    with pytest.raises(ValueError, match="bad grid"):
        parse_bins("0x1x1")
