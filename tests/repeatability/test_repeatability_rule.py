"""The repeatability recommendation is monotone in bin size and carries its uncertainty (pure)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from tensegrity_qd.analysis.repeatability import (
    PAPER_MIN_REPEATS,
    PAPER_MIN_SETS,
    RepeatOutcome,
    coarser_or_equal,
    lower_confidence_bound,
    study,
)

GRIDS = ((6, 6, 3), (12, 12, 6), (24, 24, 12), (36, 36, 18))


def repeats(centre: tuple[float, float, float], std: tuple[float, float, float], n: int,
            p: tuple[int, int, int], rng: np.random.Generator, duration: float = 10.0) -> list[RepeatOutcome]:  # fmt: skip
    return [RepeatOutcome(p, duration, centre[0] + rng.normal(0, std[0]),
                          centre[1] + rng.normal(0, std[1]), centre[2] + rng.normal(0, std[2]))
            for _ in range(n)]  # fmt: skip


def test_a_fine_grid_never_passes_where_a_coarser_one_fails() -> None:
    # The case: repeats sit inside one 2 cm bin of the 36x36x18 grid but straddle an edge
    # of the 3 cm 24x24x12 grid (x = 3 cm is a 24-grid edge and a 36-grid bin centre), so the
    # fine grid *measures* more repeatable than the coarser one.
    rng = np.random.default_rng(0)
    outs = []
    for k in range(6):
        # y and psi away from every candidate's edges (y = -35 cm + 12 cm k, psi = 10 deg)
        outs += repeats((0.03, -0.35 + 0.12 * k, math.radians(10)), (0.003, 0.001, 0.01), 10, (100 + k, 100, 100), rng)  # fmt: skip
    res = study(outs, GRIDS, target=0.5)
    assert res.same_bin[(10.0, (36, 36, 18))] > 0.8 > 0.6 > res.same_bin[(10.0, (24, 24, 12))]
    # the old rule (finest measured >= target) recommended the 2 cm grid; the monotone one cannot
    assert res.recommended_bins != (36, 36, 18)
    assert res.monotone[(10.0, (36, 36, 18))] <= res.monotone[(10.0, (24, 24, 12))]
    assert res.recommended_bins == (12, 12, 6) and res.meets_target


def test_monotone_values_and_accepted_grids_are_downward_closed() -> None:
    rng = np.random.default_rng(3)
    for trial in range(5):
        outs = []
        for k in range(5):
            c = (*rng.uniform(-0.3, 0.3, 2), float(rng.uniform(-3, 3)))
            s = (*rng.uniform(0.002, 0.05, 2), float(rng.uniform(0.02, 0.5)))
            outs += repeats(c, s, 10, (100 + k, 120, 140), rng, 5.0)
            outs += repeats(c, tuple(2 * v for v in s), 10, (100 + k, 120, 140), rng, 10.0)
        grids = ((4, 4, 2), (6, 6, 3), (8, 8, 4), (12, 12, 6), (16, 16, 8), (24, 24, 12), (36, 36, 18))  # fmt: skip
        res = study(outs, grids, target=0.5)
        for d in (5.0, 10.0):
            for a, b in itertools.product(grids, grids):
                if coarser_or_equal(a, b):
                    assert res.monotone[(d, a)] >= res.monotone[(d, b)], (trial, d, a, b)
            accepted = {b for b in grids if res.monotone[(d, b)] >= 0.5}
            for a, b in itertools.product(grids, grids):
                if b in accepted and coarser_or_equal(a, b):
                    assert a in accepted
            for b in grids:  # the bound never exceeds the measurement or the prediction
                assert res.monotone[(d, b)] <= res.same_bin[(d, b)] + 1e-12
                assert res.monotone[(d, b)] <= res.predicted[(d, b)] + 1e-12


def test_a_small_study_carries_wide_bounds_and_is_flagged() -> None:
    rng = np.random.default_rng(1)
    # 2 sets x 3 repeats, every repeat in the same bin: measured 1.0, but that is little evidence
    small = []
    for k in range(2):
        small += repeats((0.03 + 0.06 * k, 0.03, math.radians(10)), (0.002, 0.002, 0.01), 3, (120 + k, 100, 100), rng)  # fmt: skip
    res = study(small, GRIDS, target=0.8)
    b = (12, 12, 6)
    assert res.same_bin[(10.0, b)] == 1.0
    assert res.lower_bound[(10.0, b)] < 0.8  # 2 independent pairs cannot show 0.8 at 95 %
    assert res.underpowered and res.min_repeats == 3 and res.sets == {10.0: 2}
    assert not res.meets_target
    # the same spreads measured at the paper's study size are not flagged and do pass
    big = []
    for k in range(PAPER_MIN_SETS):
        big += repeats((0.01 + 0.12 * k - 0.24, 0.01, math.radians(10)), (0.001, 0.001, 0.005), PAPER_MIN_REPEATS, (120 + k, 100, 100), rng)  # fmt: skip
    res2 = study(big, GRIDS, target=0.8)
    assert not res2.underpowered and res2.meets_target
    assert res2.recommended_bins == (36, 36, 18)


def test_lower_confidence_bound() -> None:
    assert lower_confidence_bound([0.5, 0.5, 0.5], 1000) == pytest.approx(0.5 - 1.6449 * math.sqrt(0.25 / 1000))  # fmt: skip
    # fewer pairs, wider; more spread between sets, wider; never above the mean, never below 0
    assert lower_confidence_bound([1.0, 1.0], 4) < lower_confidence_bound([1.0, 1.0], 40) < 1.0
    assert lower_confidence_bound([0.2, 0.8], 100) < lower_confidence_bound([0.5, 0.5], 100)
    assert lower_confidence_bound([0.0, 0.0], 10) == 0.0
    assert lower_confidence_bound([1.0] * 5, 25) == pytest.approx(1 - 3 / 25, abs=3e-3)  # rule of 3
    with pytest.raises(ValueError, match="confidence"):
        lower_confidence_bound([0.5], 10, 0.5)
    with pytest.raises(ValueError, match="at least one set"):
        lower_confidence_bound([], 10)
