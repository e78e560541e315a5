"""Curiosity-driven parent selection (Cully & Demiris 2018, "Quality and diversity optimization").

Each bin carries a curiosity score: +``reward`` when a child attributed to its elite enters the
archive (new bin or better elite), -``penalty`` when it does not. Parents are drawn with
probability proportional to ``score - min(score) + floor`` (new bins start at 0), so elites whose
offspring keep finding new behaviors are used more; the child is the paper's Gaussian mutation.

A child is attributed to the elite nearest to it in parameter space among the elites present
before it was added. That needs no memory of earlier asks, so an arm rebuilt by replaying
``tell`` over its records (resume) has exactly the scores of the uninterrupted arm.
"""

from __future__ import annotations

import numpy as np

from tensegrity_qd.core.archive import Archive
from tensegrity_qd.core.emitters.base import Measure, Params
from tensegrity_qd.core.variation import (
    check_positive,
    check_threshold,
    random_parameters,
    redraw,
    to_parameters,
)


class CuriosityEmitter:
    """Curiosity-weighted elite, Gaussian mutation of ``sigma`` speed units."""

    name = "curiosity"

    def __init__(
        self,
        sigma: float = 25.0,
        reward: float = 1.0,
        penalty: float = 0.5,
        floor: float = 0.5,
        threshold: int = 0,
    ) -> None:
        """Configure (ValueError names a bad option)."""
        self.sigma = check_positive("sigma", sigma)
        self.reward = check_positive("reward", reward)
        self.penalty = check_positive("penalty", penalty)
        self.floor = check_positive("floor", floor)
        self.threshold = check_threshold(threshold)
        self.scores: dict[int, float] = {}  # flat bin -> curiosity
        self._best: dict[int, float] = {}  # flat bin -> best fitness told so far
        self._elite_p: dict[int, tuple[int, int, int]] = {}  # flat bin -> parameters of its elite

    def weights(self, bins: list[int]) -> np.ndarray:
        """Selection probabilities of ``bins`` (shifted curiosity scores, normalised)."""
        s = np.array([self.scores.get(b, 0.0) for b in bins], dtype=np.float64)
        w = s - min(float(s.min()), 0.0) + self.floor
        out: np.ndarray = w / w.sum()
        return out

    def ask(self, archive: Archive, rng: np.random.Generator) -> tuple[int, int, int]:
        """Mutate a curiosity-weighted elite (random parameters on an empty archive)."""
        elites = archive.elites()
        if not elites:
            return random_parameters(rng, self.threshold)
        probs = self.weights([e.bin for e in elites])

        def child() -> tuple[int, int, int]:
            parent = elites[int(rng.choice(len(elites), p=probs))]
            x = np.asarray(parent.parameters, dtype=np.float64) + rng.normal(0.0, self.sigma, 3)
            return to_parameters(x)

        return redraw(child, self.threshold)

    def tell(self, parameters: Params, behavior: Measure | None, fitness: float | None,
             archive: Archive) -> None:  # fmt: skip
        """Credit (or debit) the nearest elite in parameter space; track the archive's elites."""
        if behavior is None or fitness is None:
            return  # skipped or failed: no behavior, the parent learns nothing
        flat, _, _ = archive.index(*behavior)
        # Elites this emitter was not told about (e.g. a shared phase run by another arm); the
        # child's own bin is left out: the caller may or may not have added it already.
        for e in archive.elites():
            if e.bin != flat and (e.bin not in self._best or e.fitness > self._best[e.bin]):
                self._best[e.bin] = e.fitness
                self._elite_p[e.bin] = e.parameters
        entered = flat not in self._best or fitness > self._best[flat]
        if self._elite_p:
            bins = list(self._elite_p)
            ps = np.array([self._elite_p[b] for b in bins], dtype=np.float64)
            d2 = ((ps - np.asarray(parameters, dtype=np.float64)) ** 2).sum(axis=1)
            parent = bins[int(np.argmin(d2))]
            delta = self.reward if entered else -self.penalty
            self.scores[parent] = self.scores.get(parent, 0.0) + delta
        if entered:
            self._best[flat] = float(fitness)
            self._elite_p[flat] = (int(parameters[0]), int(parameters[1]), int(parameters[2]))
