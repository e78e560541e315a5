"""Variation operators of the paper on integer motor speeds ``p = (f1, f2, f3)`` in 0..255."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

P_MIN = 0
P_MAX = 255
MAX_REDRAWS = 20  # redraws of a child below the skip threshold before giving up


def to_parameters(x: Sequence[float] | np.ndarray) -> tuple[int, int, int]:
    """Round and clip a real vector to integer motor speeds ``p`` in 0..255."""
    v = np.clip(np.rint(np.asarray(x, dtype=np.float64)), P_MIN, P_MAX).astype(int)
    if v.shape != (3,):
        raise ValueError(f"parameters must have 3 entries, got shape {v.shape}")
    return (int(v[0]), int(v[1]), int(v[2]))


def redraw(make: Callable[[], tuple[int, int, int]], threshold: int) -> tuple[int, int, int]:
    """``make()`` again (up to MAX_REDRAWS draws) while its speed sum is below ``threshold``.

    A child below the threshold would be skipped by the protocol (no robot time, but a budget
    slot), so emitters redraw it; the last draw is kept if none clears the threshold.
    """
    p = make()
    for _ in range(MAX_REDRAWS - 1):
        if sum(p) >= threshold:
            break
        p = make()
    return p


def random_parameters(rng: np.random.Generator, threshold: int = 0) -> tuple[int, int, int]:
    """Three speeds drawn uniformly from 0..255 (inclusive), redrawn while below ``threshold``."""
    return redraw(lambda: to_parameters(rng.integers(P_MIN, P_MAX + 1, size=3)), threshold)


def check_threshold(threshold: int) -> int:
    """Validate a skip threshold (sum of the 3 speeds, 0..765)."""
    if isinstance(threshold, bool) or not isinstance(threshold, (int, np.integer)):
        raise ValueError(f"threshold must be an integer 0..765, got {threshold!r}")
    if not 0 <= int(threshold) <= 3 * P_MAX:
        raise ValueError(f"threshold must be an integer 0..765, got {threshold!r}")
    return int(threshold)


def check_positive(name: str, value: float) -> float:
    """Validate a positive finite number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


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
