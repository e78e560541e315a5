"""Repeatability study: spreads, same-bin probabilities, and a recommendation that follows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tensegrity_qd.analysis import (
    RepeatOutcome,
    circular_std,
    same_bin_probability,
    study,
    study_markdown,
)
from tensegrity_qd.core import Archive, GridSpec

NOISE = {5.0: 0.05, 10.0: 0.004, 15.0: 0.03}  # metres (and the same in radians x 10)


def synthetic(seed: int = 0, sets: int = 8, runs: int = 12) -> list[RepeatOutcome]:
    rng = np.random.default_rng(seed)
    out = []
    for s in range(sets):
        p = (s * 30, 255 - s * 30, 100)
        centre = rng.uniform(-0.25, 0.25, 2)
        yaw = rng.uniform(-2.5, 2.5)
        for d, sd in NOISE.items():
            for _ in range(runs):
                dx, dy = centre * d / 10 + rng.normal(0, sd, 2)
                out.append(RepeatOutcome(p, d, float(dx), float(dy), yaw + rng.normal(0, 10 * sd)))
    return out


def test_spreads_match_generating_noise() -> None:
    res = study(synthetic(runs=30))
    by_d: dict[float, list[float]] = {}
    for r in res.spreads:
        assert r.n == 30
        by_d.setdefault(r.duration, []).append(r.std_dx)
    for d, sd in NOISE.items():
        assert np.mean(by_d[d]) == pytest.approx(sd, rel=0.2)
    assert circular_std([3.1, -3.1]) == pytest.approx(math.pi - 3.1, abs=1e-4)  # wraps around pi


def test_recommendation_follows_from_spreads() -> None:
    res = study(synthetic(), target=0.5)
    # a nested coarser grid is at least as repeatable as a finer one, for every trial length
    for d in NOISE:
        ps = [res.same_bin[(d, b)] for b in ((6, 6, 3), (12, 12, 6), (24, 24, 12))]
        assert ps == sorted(ps, reverse=True)
    # the least noisy length (10 s) wins; the grid is the finest meeting the target
    assert res.recommended_duration == 10.0 and res.meets_target
    rb = res.recommended_bins
    assert res.same_bin[(10.0, rb)] >= 0.5
    finer = [b for (d, b), p in res.same_bin.items() if b[0] * b[1] * b[2] > rb[0] * rb[1] * rb[2]]
    assert all(res.same_bin[(d, b)] < 0.5 for d in NOISE for b in finer)
    assert "Recommended:" in study_markdown(res)
    # more noise at 10 s (the best length) forces a coarser recommendation
    rng = np.random.default_rng(9)
    noisy = [
        RepeatOutcome(o.parameters, o.duration, o.dx + rng.normal(0, 0.02), o.dy, o.dpsi)
        if o.duration == 10.0 else o
        for o in synthetic()
    ]  # fmt: skip
    coarse = study(noisy, target=0.5).recommended_bins
    assert coarse[0] * coarse[1] * coarse[2] < rb[0] * rb[1] * rb[2]


def test_same_bin_probability_pairs() -> None:
    a = Archive(GridSpec(bins=(12, 12, 6)))
    p = (1, 2, 3)
    reps = [RepeatOutcome(p, 10.0, 0.01, 0.01, 0.1)] * 3 + [RepeatOutcome(p, 10.0, 0.2, 0, 0)]
    assert same_bin_probability(reps, a) == pytest.approx(3 / 6)
    with pytest.raises(ValueError, match="at least 2"):
        same_bin_probability(reps[:1], a)
    with pytest.raises(ValueError, match="target"):
        study(reps, target=0.0)
    unreachable = study(
        [RepeatOutcome(p, 5.0, 0.3 * (-1) ** i, 0, math.pi * i / 3) for i in range(4)]
    )
    assert not unreachable.meets_target
