"""Variation operators of the paper on integer motor speeds ``p = (f1, f2, f3)`` in 0..255."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

P_MIN = 0
P_MAX = 255


def random_parameters(rng: np.random.Generator) -> tuple[int, int, int]:
    """Three speeds drawn uniformly from 0..255 (inclusive)."""
    v = rng.integers(P_MIN, P_MAX + 1, size=3)
    return (int(v[0]), int(v[1]), int(v[2]))


def mutate(parent: Sequence[int], sigma: float, rng: np.random.Generator) -> tuple[int, int, int]:
    """Gaussian mutation: ``p + N(0, sigma^2)`` per speed (speed units), rounded, clipped."""
    if len(parent) != 3:
        raise ValueError(f"parent must hold 3 speeds, got {parent!r}")
    if not sigma > 0:
        raise ValueError(f"mutation sigma must be positive, got {sigma!r}")
    child = np.rint(np.asarray(parent, dtype=np.float64) + rng.normal(0.0, sigma, size=3))
    c = np.clip(child, P_MIN, P_MAX).astype(int)
    return (int(c[0]), int(c[1]), int(c[2]))


def below_threshold(p: Sequence[int], threshold: int) -> bool:
    """Tell whether ``f1 + f2 + f3 < threshold`` (the trial is skipped: robot assumed still)."""
    return sum(int(v) for v in p) < threshold
