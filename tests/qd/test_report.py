"""Report: Table I recomputed by hand, figures written, rebuilds on other grids."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest
from qd.qd_fakes import fake_robot, small

from tensegrity_qd.analysis import (
    coverage_curves,
    read_table_csv,
    rebuild_archives,
    rebuild_records,
    table_one,
    write_report,
)
from tensegrity_qd.core import (
    STATUS_DRIVER_FAULT,
    STATUS_OK,
    STATUS_SKIPPED,
    STATUS_TRACKING_LOST,
    Experiment,
    GridSpec,
    TrialRecordData,
    fitness,
    run_outcomes,
)

# (trial, phase, arm, status, behaviour)
SYNTH = [
    (0, "shared_random", "shared", STATUS_OK, (0.09, 0.0, 0.0)),
    (1, "shared_random", "shared", STATUS_OK, (0.095, 0.0, 0.0)),  # same bin, fitter
    (2, "shared_random", "shared", STATUS_SKIPPED, (0.0, 0.0, 0.0)),
    (3, "shared_random", "shared", STATUS_OK, (0.0, -0.18, 0.0)),
    (4, "mutation", "map_elites", STATUS_OK, (0.2, 0.0, 0.0)),  # new bin
    (5, "random_control", "random", STATUS_OK, (0.09, 0.0, 1.0)),  # replaces t1's bin
    (6, "mutation", "map_elites", STATUS_TRACKING_LOST, (0.3, 0.3, 0.3)),
    (7, "random_control", "random", STATUS_OK, (0.3, 0.3, -3.0)),  # new bin
    (8, "mutation", "map_elites", STATUS_OK, (0.0, -0.17, 0.0)),  # t3's bin, less fit
    (9, "random_control", "random", STATUS_DRIVER_FAULT, (0.0, 0.0, 0.0)),
]


def synth_records() -> list[dict[str, object]]:
    out = []
    for t, phase, arm, status, b in SYNTH:
        out.append(
            {
                "experiment_id": "s",
                "trial_id": t,
                "protocol": "paper",
                "phase": phase,
                "arm": arm,
                "parameters": [t, t, t],
                "duration": 10.0,
                "status": status,
                "dx": b[0],
                "dy": b[1],
                "dpsi": b[2],
                "fitness": fitness(*b) if status == STATUS_OK else None,
            }
        )
    return out


def f(t: int) -> float:
    return fitness(*SYNTH[t][4])


def test_table_one_by_hand() -> None:
    rows = {r.label: r for r in table_one(synth_records())}
    assert list(rows) == [
        "phase 1 (4)",
        "mutation (3)",
        "random (3)",
        "mutation total (7)",
        "random total (7)",
    ]
    p1 = rows["phase 1 (4)"]
    assert (p1.trials, p1.measured, p1.skipped, p1.failed, p1.unique_behaviors) == (4, 3, 1, 0, 2)
    assert p1.mean_fitness_unique == pytest.approx((f(1) + f(3)) / 2)
    assert p1.mean_fitness_all == pytest.approx((f(0) + f(1) + f(3)) / 3)
    me = rows["mutation (3)"]
    assert (me.trials, me.measured, me.failed, me.unique_behaviors) == (3, 2, 1, 1)
    assert me.mean_fitness_unique == pytest.approx(f(4))
    assert me.mean_fitness_all == pytest.approx((f(4) + f(8)) / 2)
    rnd = rows["random (3)"]
    assert rnd.unique_behaviors == 1 and rnd.mean_fitness_unique == pytest.approx(f(7))
    assert rnd.mean_fitness_all == pytest.approx((f(5) + f(7)) / 2)
    met = rows["mutation total (7)"]
    assert met.unique_behaviors == 3 and met.coverage == pytest.approx(3 / 864)
    assert met.mean_fitness_unique == pytest.approx((f(1) + f(3) + f(4)) / 3)
    assert met.mean_fitness_all == pytest.approx((f(0) + f(1) + f(3) + f(4) + f(8)) / 5)
    rt = rows["random total (7)"]
    assert rt.unique_behaviors == 3
    assert rt.mean_fitness_unique == pytest.approx((f(5) + f(3) + f(7)) / 3)
    assert rt.mean_fitness_all == pytest.approx((f(0) + f(1) + f(3) + f(5) + f(7)) / 5)
    # the paper's own consistency: phase + arm unique = total unique
    assert p1.unique_behaviors + me.unique_behaviors == met.unique_behaviors


def test_write_report_files_and_csv(tmp_path: Path) -> None:
    paths = write_report(synth_records(), tmp_path / "report")
    assert paths.table_md.read_text().count("\n| ") >= 6
    assert "| phase 1 (4) | 4 | 3 | 1 | 0 | 2 |" in paths.table_md.read_text()
    csv_rows = read_table_csv(paths.table_csv)
    rows = table_one(synth_records())
    assert [c["label"] for c in csv_rows] == [r.label for r in rows]
    for c, r in zip(csv_rows, rows, strict=True):
        assert int(c["unique_behaviors"]) == r.unique_behaviors
        assert float(c["mean_fitness_all"]) == pytest.approx(r.mean_fitness_all)
    pngs = [*paths.fig5.values(), *paths.fig6.values(), paths.coverage]
    assert len(pngs) == 5
    for p in pngs:
        assert p is not None and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(paths.elites_csv) == {"map_elites", "random"}
    assert len(paths.elites_csv["random"].read_text().splitlines()) == 1 + 3


def test_empty_arm_rows_are_nan_and_report_still_written(tmp_path: Path) -> None:
    recs = [r for r in synth_records() if r["phase"] == "shared_random"]
    rows = table_one(recs)
    assert math.isnan(rows[1].mean_fitness_unique) and rows[1].trials == 0
    paths = write_report(recs, tmp_path, figures=False)
    assert "–" in paths.table_md.read_text() and paths.coverage is None


def test_rebuild_matches_live_archive_and_coarser_grid_is_consistent(tmp_path: Path) -> None:
    exp = Experiment(small(n_shared=20, n_arm=40), "r")
    recs = run_outcomes(exp, fake_robot)
    dicts = [r.to_dict() for r in recs]
    assert rebuild_archives(dicts) == exp.archives
    assert rebuild_records(dicts) == recs
    assert [r.trial_id for r in recs if r.new_elite] == [
        r.trial_id for r in rebuild_records(recs) if r.new_elite
    ]
    coarse = GridSpec(bins=(4, 4, 2))
    arch = rebuild_archives(recs, coarse)
    for arm, a in arch.items():
        fine = exp.archives[arm]
        assert 0 < len(a) <= len(fine)
        fed = [
            r for r in recs if r.status == STATUS_OK and r.arm in ("shared", arm)
        ]  # every elite is the best record mapping into its coarse bin
        for e in a.elites():
            inside = [r for r in fed if a.index(r.dx, r.dy, r.dpsi)[0] == e.bin]
            assert e.fitness == pytest.approx(max(fitness(r.dx, r.dy, r.dpsi) for r in inside))
    mean = GridSpec(fitness_mode="mean")
    rows_sum, rows_mean = table_one(recs), table_one(recs, mean)
    for row_s, row_m in zip(rows_sum, rows_mean, strict=True):
        assert row_m.mean_fitness_all == pytest.approx(row_s.mean_fitness_all / 3)
    curves = coverage_curves(recs)
    for arm, (xs, ys) in curves.items():
        assert xs[-1] == 20 + 40 and ys[-1] == pytest.approx(len(exp.archives[arm]) / 864)
        assert all(b >= a for a, b in itertools.pairwise(ys))


def test_records_accepted_as_dataclasses_or_dicts() -> None:
    recs = [TrialRecordData.from_mapping(d) for d in synth_records()]
    assert table_one(recs) == table_one(synth_records())
    with pytest.raises(ValueError, match="unknown protocol"):
        table_one(recs, protocol="nope")
