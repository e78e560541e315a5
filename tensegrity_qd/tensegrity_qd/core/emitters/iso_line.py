"""Iso-line variation (Vassiliades & Mouret 2018, "Discovering the elite hypervolume").

A child is ``x_i + sigma_iso * N(0, I) + sigma_line * N(0, 1) * (x_j - x_i)`` for two elites
``x_i``, ``x_j`` chosen uniformly: elites of a MAP-Elites archive tend to lie in a correlated
"elite hypervolume", so moving along the line between two of them explores it faster than an
isotropic step. This is pyribs' ``IsoLineEmitter`` operator on integer motor speeds; the random
numbers come from the arm's ``rng`` so a resumed arm proposes exactly what it would have.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tensegrity_qd.core.archive import Archive

P_MIN = 0
P_MAX = 255
MAX_REDRAWS = 20  # redraws of a child below the skip threshold before giving up


def to_parameters(x: Sequence[float] | np.ndarray) -> tuple[int, int, int]:
    """Round and clip a real vector to integer motor speeds ``p`` in 0..255."""
    v = np.clip(np.rint(np.asarray(x, dtype=np.float64)), P_MIN, P_MAX).astype(int)
    if v.shape != (3,):
        raise ValueError(f"parameters must have 3 entries, got shape {v.shape}")
    return (int(v[0]), int(v[1]), int(v[2]))


def random_parameters(rng: np.random.Generator, threshold: int = 0) -> tuple[int, int, int]:
    """Uniform speeds 0..255, redrawn (up to MAX_REDRAWS times) while below ``threshold``."""
    p = to_parameters(rng.integers(P_MIN, P_MAX + 1, size=3))
    for _ in range(MAX_REDRAWS):
        if sum(p) >= threshold:
            break
        p = to_parameters(rng.integers(P_MIN, P_MAX + 1, size=3))
    return p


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


class IsoLineEmitter:
    """Iso+line variation of two uniformly chosen elites (random parameters on an empty archive).

    ``iso_sigma`` and ``line_sigma`` are in speed units and in units of the parent distance.
    ``threshold``: children whose speed sum is below it would be skipped by the protocol (no
    robot time, but a budget slot), so they are redrawn.
    """

    name = "iso_line"

    def __init__(
        self, iso_sigma: float = 10.0, line_sigma: float = 0.2, threshold: int = 0
    ) -> None:
        """Configure the variation (ValueError names a bad option)."""
        self.iso_sigma = check_positive("iso_sigma", iso_sigma)
        self.line_sigma = check_positive("line_sigma", line_sigma)
        self.threshold = check_threshold(threshold)

    def ask(self, archive: Archive, rng: np.random.Generator) -> tuple[int, int, int]:
        """Child of two elites; random parameters while the archive is empty."""
        elites = archive.elites()
        if not elites:
            return random_parameters(rng, self.threshold)
        child = (0, 0, 0)
        for _ in range(MAX_REDRAWS):
            i, j = rng.integers(len(elites), size=2)
            xi = np.asarray(elites[int(i)].parameters, dtype=np.float64)
            xj = np.asarray(elites[int(j)].parameters, dtype=np.float64)
            x = (
                xi
                + self.iso_sigma * rng.normal(size=3)
                + self.line_sigma * rng.normal() * (xj - xi)
            )
            child = to_parameters(x)
            if sum(child) >= self.threshold:
                break
        return child

    def tell(
        self,
        parameters: tuple[int, int, int],
        behavior: tuple[float, float, float] | None,
        fitness: float | None,
        archive: Archive,
    ) -> None:
        """Stateless: the archive is the whole state."""
        del parameters, behavior, fitness, archive
