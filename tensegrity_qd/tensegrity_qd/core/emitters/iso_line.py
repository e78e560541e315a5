"""Iso-line variation (Vassiliades & Mouret 2018, "Discovering the elite hypervolume").

A child is ``x_i + sigma_iso * N(0, I) + sigma_line * N(0, 1) * (x_j - x_i)`` for two elites
``x_i``, ``x_j`` chosen uniformly: elites of a MAP-Elites archive tend to lie in a correlated
"elite hypervolume", so moving along the line between two of them explores it faster than an
isotropic step. This is pyribs' ``IsoLineEmitter`` operator on integer motor speeds; the random
numbers come from the arm's ``rng`` so a resumed arm proposes exactly what it would have.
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

        def child() -> tuple[int, int, int]:
            i, j = rng.integers(len(elites), size=2)
            xi = np.asarray(elites[int(i)].parameters, dtype=np.float64)
            xj = np.asarray(elites[int(j)].parameters, dtype=np.float64)
            iso = self.iso_sigma * rng.normal(size=3)
            return to_parameters(xi + iso + self.line_sigma * rng.normal() * (xj - xi))

        return redraw(child, self.threshold)

    def tell(self, parameters: Params, behavior: Measure | None, fitness: float | None,
             archive: Archive) -> None:  # fmt: skip
        """Stateless: the archive is the whole state."""
        del parameters, behavior, fitness, archive
