"""MAP-Elites archive: fitness, binning, replacement, out-of-bounds, queries, persistence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tensegrity_qd.core import (
    Archive,
    GridSpec,
    below_threshold,
    fitness,
    mutate,
    random_parameters,
)


def test_fitness_terms_normalised_and_clipped() -> None:
    assert fitness(0.36, 0.0, 0.0) == pytest.approx(1.0)
    assert fitness(-0.18, 0.18, -math.pi / 2) == pytest.approx(1.5)
    assert fitness(1.0, -1.0, 4.0) == pytest.approx(3.0)  # each term clipped at 1
    mean = GridSpec(fitness_mode="mean")
    assert fitness(-0.18, 0.18, -math.pi / 2, mean) == pytest.approx(0.5)
    custom = GridSpec(fitness_norm=(0.5, 0.5, math.pi))
    assert fitness(0.25, 0.0, 0.0, custom) == pytest.approx(0.5)


def _best_possible_mean(spec: GridSpec, n_bins: int) -> float:
    """Upper bound of the mean elite fitness over any n_bins distinct bins."""
    best = []
    edges = [
        np.linspace(lo, hi, b + 1)
        for lo, hi, b in zip(spec.lower, spec.upper, spec.bins, strict=True)
    ]
    far = [np.maximum(abs(e[:-1]), abs(e[1:])) for e in edges]
    for i in far[0]:
        for j in far[1]:
            for k in far[2]:
                best.append(fitness(i, j, k, spec))
    best.sort(reverse=True)
    return sum(best[:n_bins]) / n_bins


def test_table_one_rules_out_a_mean_normalised_fitness() -> None:
    """Paper Table I: 83 unique mutation behaviours with mean fitness .97, 110 total with .90.

    Even with every bin's best possible elite, a 0..1 (mean) fitness cannot reach these
    means; the 0..3 sum easily can, so the paper's fitness is the sum of the three terms.
    """
    mean = GridSpec(fitness_mode="mean")
    assert _best_possible_mean(mean, 83) < 0.97
    assert _best_possible_mean(mean, 110) < 0.90
    assert _best_possible_mean(GridSpec(), 83) > 0.97


def test_bin_index_matches_floor_rule() -> None:
    a = Archive()
    rng = np.random.default_rng(3)
    for _ in range(200):
        b = rng.uniform([-0.359, -0.359, -3.14], [0.359, 0.359, 3.14])
        flat, bi, oob = a.index(*b)
        expect = tuple(
            int(v) for v in np.floor((b - np.array(a.spec.lower)) / [0.06, 0.06, math.pi / 3])
        )
        assert bi == expect and not oob
        assert flat == (bi[0] * 12 + bi[1]) * 6 + bi[2]
        assert a.flat_index(bi) == flat


def test_add_replaces_only_when_empty_or_strictly_fitter() -> None:
    a = Archive()
    r1 = a.add((10, 20, 30), 0.01, 0.01, 0.1, trial_id=1)
    assert r1.new_elite and not r1.improved and r1.bin_index == (6, 6, 3)
    r2 = a.add((1, 2, 3), 0.005, 0.005, 0.05, trial_id=2)  # same bin, less fit
    assert r2.bin == r1.bin and not r2.new_elite
    r3 = a.add((4, 5, 6), 0.01, 0.01, 0.1, trial_id=3)  # equal fitness: kept the old one
    assert not r3.new_elite
    r4 = a.add((7, 8, 9), 0.05, 0.05, 0.2, trial_id=4)
    assert r4.new_elite and r4.improved
    e = a.elite((6, 6, 3))
    assert e is not None and e.parameters == (7, 8, 9) and e.trial_id == 4
    assert (e.dx, e.dy, e.dpsi) == (0.05, 0.05, 0.2)
    assert a.elite((0, 0, 0)) is None
    assert a.stats.elites == 1 and a.stats.trials == 4


def test_out_of_bounds_kept_in_edge_bin_and_flagged() -> None:
    a = Archive()
    r = a.add((255, 0, 0), 0.5, -0.9, 0.0, trial_id=7)
    assert r.out_of_bounds and r.new_elite and r.bin_index == (11, 0, 3)
    assert r.fitness == pytest.approx(2.0)
    e = a.elite(r.bin)
    assert e is not None and e.out_of_bounds and e.dx == 0.5  # raw behavior kept
    assert not a.add((1, 1, 1), 0.36, 0.0, math.pi, 8).out_of_bounds  # bound itself is inside


def test_nearest_and_uniform_sampling() -> None:
    a = Archive()
    a.add((1, 1, 1), 0.3, 0.0, 0.0, 1)
    a.add((2, 2, 2), -0.3, 0.0, 0.0, 2)
    a.add((3, 3, 3), 0.0, 0.0, 3.0, 3)
    near = a.nearest(0.25, 0.01, 0.0)
    assert near is not None and near.trial_id == 1
    wrapped = a.nearest(0.0, 0.0, -3.1)  # 3.0 is close to -3.1 around the circle
    assert wrapped is not None and wrapped.trial_id == 3
    rng = np.random.default_rng(0)
    counts = {1: 0, 2: 0, 3: 0}
    for _ in range(3000):
        counts[a.sample_elite(rng).trial_id] += 1
    assert all(900 < c < 1100 for c in counts.values())
    assert Archive().nearest(0, 0, 0) is None
    with pytest.raises(IndexError):
        Archive().sample_elite(rng)


def test_stats_and_round_trip() -> None:
    a = Archive()
    rng = np.random.default_rng(1)
    for t in range(300):
        bx, by, bpsi = (float(v) for v in rng.normal(0, [0.15, 0.15, 1.5]))
        a.add(random_parameters(rng), bx, by, bpsi, t)
    s = a.stats
    fs = [e.fitness for e in a.elites()]
    assert s.elites == len(fs) and s.cells == 864 and s.coverage == len(fs) / 864
    assert s.qd_score == pytest.approx(sum(fs)) and s.fitness_max == max(fs)
    assert s.fitness_mean == pytest.approx(sum(fs) / len(fs))
    b = Archive.from_dict(a.to_dict())
    assert b == a and b.stats == s
    c = a.copy()
    c.add((1, 2, 3), 0.359, 0.359, 3.1, 999)
    assert c != a and len(a) == s.elites
    assert [e.bin for e in a.elites()] == sorted(e.bin for e in a.elites())


def test_bad_input() -> None:
    a = Archive()
    with pytest.raises(ValueError, match=r"0\.\.255"):
        a.add((256, 0, 0), 0, 0, 0, 1)
    with pytest.raises(ValueError, match="3 motor speeds"):
        a.add((1, 2), 0, 0, 0, 1)
    with pytest.raises(ValueError, match="finite"):
        a.add((1, 2, 3), math.nan, 0, 0, 1)
    with pytest.raises(ValueError, match="outside the grid"):
        a.elite((12, 0, 0))
    with pytest.raises(ValueError, match="fitness_mode"):
        GridSpec(fitness_mode="max")
    with pytest.raises(ValueError, match="lower < upper"):
        GridSpec(lower=(0.1, -0.36, -3.0), upper=(0.0, 0.36, 3.0))
    with pytest.raises(ValueError, match="unknown grid key"):
        GridSpec.from_mapping({"bins": [4, 4, 2], "colour": 1})
    assert GridSpec.from_mapping(GridSpec().to_dict()) == GridSpec()


def test_coarser_grid() -> None:
    spec = GridSpec(bins=(6, 6, 3))
    a = Archive(spec)
    assert a.add((1, 1, 1), 0.35, -0.35, 3.0, 0).bin_index == (5, 0, 2)
    assert a.stats.cells == 108


def test_variation() -> None:
    rng = np.random.default_rng(5)
    ps = np.array([random_parameters(rng) for _ in range(4000)])
    assert ps.min() == 0 and ps.max() == 255 and abs(ps.mean() - 127.5) < 3
    kids = np.array([mutate((250, 5, 128), 10.0, rng) for _ in range(4000)])
    assert kids.dtype.kind == "i" and kids.min() >= 0 and kids.max() <= 255
    assert abs(np.std(kids[:, 2]) - 10.0) < 0.6 and abs(kids[:, 2].mean() - 128) < 0.6
    assert (kids[:, 0] == 255).mean() > 0.25  # clipped mass at the top
    assert below_threshold((10, 20, 30), 61) and not below_threshold((10, 20, 31), 61)
    with pytest.raises(ValueError, match="sigma"):
        mutate((1, 2, 3), 0.0, rng)
