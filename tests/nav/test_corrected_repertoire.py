"""The navigator's corrected repertoire: medians of the re-runs, per-elite spread as uncertainty."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tensegrity_nav.adaptation import BehaviorModel
from tensegrity_nav.repertoire import RepertoireError, load_repertoire
from tensegrity_qd.core import (
    STATUS_OK,
    Experiment,
    ExperimentConfig,
    TrialOutcome,
    TrialSpec,
    run_outcomes,
)
from tensegrity_qd.core.corrected import median_behavior
from tensegrity_qd.io import save_experiment


def _folder(tmp_path: Path, reeval_k: int) -> tuple[Path, Experiment]:
    """A checkpoint of a small paper experiment on a noisy toy robot, re-evaluated k times."""
    exp = Experiment(ExperimentConfig(n_shared=6, n_arm=6, seed=2, reeval_k=reeval_k), "t")

    def robot(s: TrialSpec) -> TrialOutcome:
        rng = np.random.default_rng([s.trial_id, 9])
        f1, f2, f3 = s.parameters
        dx = (f1 - f2) / 255 * 0.3 + rng.normal(0, 0.03)
        dy = (f3 - 128) / 128 * 0.25 + rng.normal(0, 0.03)
        dpsi = 0.3 + rng.normal(0, 0.2)
        return TrialOutcome(s.trial_id, STATUS_OK, dx, dy, dpsi, 1.0, "", 100)

    run_outcomes(exp, robot)
    folder = tmp_path / f"exp{reeval_k}"
    folder.mkdir()
    save_experiment(folder / "checkpoint.json", exp)
    return folder, exp


def test_corrected_repertoire_holds_each_elite_at_its_median_with_its_spread(tmp_path: Path) -> None:  # fmt: skip
    folder, exp = _folder(tmp_path, 3)
    raw = load_repertoire(folder)
    rep = load_repertoire(folder, corrected=True)
    assert rep.spread is not None and rep.spread.shape == (len(rep), 3)
    assert len(rep) == len(raw) == len(exp.archives["map_elites"])
    runs = {}
    for r in exp.records:
        if r.phase == "reevaluation" and r.arm == "map_elites":
            runs.setdefault(r.parameters, []).append((r.dx, r.dy, r.dpsi))
    for p, b, sd in zip(rep.parameters, rep.behaviors, rep.spread, strict=True):
        mine = runs[tuple(int(v) for v in p)]
        assert len(mine) == 3
        assert b == pytest.approx(median_behavior(mine))
        assert sd[0] == pytest.approx(np.std([m[0] for m in mine]))
    # the raw repertoire keeps the recorded behaviors, with the spread of its runs and re-runs
    assert raw.spread is not None and raw.spread.shape == rep.spread.shape
    assert not np.allclose(np.sort(raw.behaviors, 0), np.sort(rep.behaviors, 0))
    # the planner's uncertainty of a step: the elite's spread (no adaptation), prior + spread
    _, std = BehaviorModel(rep, adapt=False).predict()
    assert np.allclose(std, rep.spread)
    plain = load_repertoire(_folder(tmp_path, 0)[0])
    assert plain.spread is None  # no repeat data at all
    _, std_raw = BehaviorModel(plain, adapt=False).predict()
    assert np.allclose(std_raw, 0.0)
    _, std_adapt = BehaviorModel(rep, adapt=True).predict()
    assert np.all(std_adapt >= rep.spread) and not math.isnan(float(std_adapt.sum()))


def test_corrected_repertoire_needs_reruns(tmp_path: Path) -> None:
    folder, _ = _folder(tmp_path, 0)
    with pytest.raises(RepertoireError, match=r"no re-evaluation trials.*reeval_k >= 1"):
        load_repertoire(folder, corrected=True)
