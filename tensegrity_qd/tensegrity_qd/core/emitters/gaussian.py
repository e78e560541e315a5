"""The paper's emitter: a uniformly chosen elite, mutated by integer Gaussian noise."""

from __future__ import annotations

import numpy as np

from tensegrity_qd.core.archive import Archive
from tensegrity_qd.core.emitters.base import Measure, Params
from tensegrity_qd.core.variation import mutate, random_parameters

DEFAULT_SIGMA = 25.0


class GaussianEmitter:
    """Algorithm 1 of Doney et al. 2020: select a uniform random elite, mutate it slightly.

    ``sigma`` is the standard deviation of the mutation in speed units (0..255). With an empty
    archive the emitter proposes uniform random parameters (no parent).
    """

    name = "gaussian"

    def __init__(self, sigma: float = DEFAULT_SIGMA) -> None:
        """Emitter with mutation strength ``sigma`` (> 0)."""
        if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not sigma > 0:
            raise ValueError(f"gaussian emitter: sigma must be a number > 0, got {sigma!r}")
        self.sigma = float(sigma)
        self.parent_trial_id: int | None = None

    def ask(self, archive: Archive, rng: np.random.Generator) -> tuple[int, int, int]:
        """Mutation of a uniform random elite (random parameters while the archive is empty)."""
        if len(archive) == 0:
            self.parent_trial_id = None
            return random_parameters(rng)
        elite = archive.sample_elite(rng)
        self.parent_trial_id = elite.trial_id
        return mutate(elite.parameters, self.sigma, rng)

    def tell(self, parameters: Params, behavior: Measure | None, fitness: float | None,
             archive: Archive) -> None:  # fmt: skip
        """Nothing to learn: the archive is the emitter's only state."""
