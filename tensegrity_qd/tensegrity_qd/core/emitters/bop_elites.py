"""BOP-Elites (Kent & Branke 2023) through pyribs' ``BayesianOptimizationEmitter``.

pyribs models the objective and the 3 measures with one scikit-learn GP (Matern kernel) and
asks for the point of highest Expected Joint Improvement of Elites (EJIE), found by pattern
search (pymoo) from the best of >= 10,000 Sobol samples. Each ask costs seconds (reported by
the ``study`` command as ask time per trial), fine beside a 14 s robot trial. pymoo is an
optional dependency of pyribs: without it this emitter raises ImportError at construction.

Glue: pyribs emits floats; they are rounded to integer speeds here. The emitter's GridArchive
mirrors the arm's archive at every ask (the same elites, so EJIE sees what the arm holds).
Trials told with no behavior (skipped below the threshold, or failed) are given to the GP as a
still robot (objective 0, measures 0): otherwise it would keep proposing them. Elites of the
arm's archive it was never told about (a shared first phase) are added to the GP data too. Tells are
buffered and given to pyribs in one batch before the next ask (one GP fit; a resume replaying
an arm's records costs one fit, and the fit does not depend on how the tells were batched
because sklearn re-optimises from the initial kernel). The Sobol stream is re-seeded from the
arm's ``rng`` at every ask so proposals depend on the arm's random numbers only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from ribs.archives import GridArchive
from scipy.stats.qmc import Sobol

from tensegrity_qd.core.archive import Archive
from tensegrity_qd.core.emitters.base import Measure, Params
from tensegrity_qd.core.variation import P_MAX, check_threshold, random_parameters, to_parameters


class BOPElitesEmitter:
    """pyribs' BayesianOptimizationEmitter (BOP-Elites) on integer speeds."""

    name = "bop_elites"

    def __init__(
        self,
        search_nrestarts: int = 5,
        entropy_ejie: bool = False,
        threshold: int = 0,
        seed: int = 0,
    ) -> None:
        """Configure (ValueError names a bad option; ImportError without pymoo)."""
        if isinstance(search_nrestarts, bool) or not isinstance(search_nrestarts, int):
            raise ValueError(f"search_nrestarts must be an integer >= 1, got {search_nrestarts!r}")
        if search_nrestarts < 1:
            raise ValueError(f"search_nrestarts must be an integer >= 1, got {search_nrestarts!r}")
        if not isinstance(entropy_ejie, bool):
            raise ValueError(f"entropy_ejie must be a bool, got {entropy_ejie!r}")
        try:
            import pymoo  # type: ignore[import-untyped]  # noqa: F401
        except ImportError as exc:
            raise ImportError(
                "emitter 'bop_elites' needs pymoo (pyribs' optional dependency): pip install pymoo"
            ) from exc
        self.search_nrestarts = search_nrestarts
        self.entropy_ejie = entropy_ejie
        self.threshold = check_threshold(threshold)
        self.seed = int(seed)
        self._mirror: GridArchive | None = None
        self._bop: Any = None
        self._pending: list[tuple[tuple[int, int, int], float, tuple[float, float, float]]] = []
        self._known: set[tuple[int, int, int, float, float, float]] = set()

    def _adopt_elites(self, archive: Archive) -> None:
        """Give the GP the archive's elites it was not told about (e.g. a shared first phase)."""
        for e in archive.elites():
            key = (*e.parameters, e.dx, e.dy, e.dpsi)
            if key not in self._known:
                self._known.add(key)
                self._pending.append((e.parameters, e.fitness, (e.dx, e.dy, e.dpsi)))

    def _ensure(self, archive: Archive) -> tuple[GridArchive, Any]:
        if self._bop is None or self._mirror is None:
            from ribs.emitters import BayesianOptimizationEmitter

            spec = archive.spec
            self._mirror = GridArchive(
                solution_dim=3,
                dims=spec.bins,
                ranges=list(zip(spec.lower, spec.upper, strict=True)),
                seed=self.seed,
            )
            self._bop = BayesianOptimizationEmitter(
                self._mirror,
                bounds=[(0.0, float(P_MAX))] * 3,
                search_nrestarts=self.search_nrestarts,
                entropy_ejie=self.entropy_ejie,
                min_obj=0.0,
                num_initial_samples=1,
                batch_size=1,
                seed=self.seed,
            )
        return self._mirror, self._bop

    def _sync(self, archive: Archive) -> None:
        """Mirror the arm's elites, then hand buffered trials to pyribs (one GP fit)."""
        mirror, bop = self._ensure(archive)
        mirror.clear()
        elites = archive.elites()
        if elites:
            mirror.add(
                np.array([e.parameters for e in elites], dtype=np.float64),
                np.array([e.fitness for e in elites]),
                np.array([[e.dx, e.dy, e.dpsi] for e in elites]),
            )
        if self._pending:
            n = len(self._pending)
            bop.tell(
                np.array([p for p, _, _ in self._pending], dtype=np.float64),
                np.array([f for _, f, _ in self._pending]),
                np.array([b for _, _, b in self._pending]),
                {"status": np.zeros(n, dtype=np.int32), "value": np.zeros(n)},
            )
            self._pending = []

    @property
    def data_size(self) -> int:
        """Trials the GP knows (told, including the buffered ones)."""
        known = 0 if self._bop is None else int(self._bop.num_evals)
        return known + len(self._pending)

    def ask(self, archive: Archive, rng: np.random.Generator) -> tuple[int, int, int]:
        """Highest-EJIE speeds (random parameters until the GP has 2 trials)."""
        self._adopt_elites(archive)
        if self.data_size < 2:
            return random_parameters(rng, self.threshold)
        self._sync(archive)
        self._bop._sobol = Sobol(d=3, scramble=True, seed=int(rng.integers(2**31 - 1)))
        x = np.asarray(self._bop.ask(), dtype=np.float64)[0]
        return to_parameters(x)

    def tell(self, parameters: Params, behavior: Measure | None, fitness: float | None,
             archive: Archive) -> None:  # fmt: skip
        """Buffer a trial for the GP (no behavior: a still robot)."""
        del archive
        p = (int(parameters[0]), int(parameters[1]), int(parameters[2]))
        if behavior is None or fitness is None:
            self._pending.append((p, 0.0, (0.0, 0.0, 0.0)))
        else:
            b = (float(behavior[0]), float(behavior[1]), float(behavior[2]))
            self._pending.append((p, float(fitness), b))
            self._known.add((*p, *b))
