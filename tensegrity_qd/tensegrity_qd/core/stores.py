"""Archive stores of a MAP-Elites arm: what it keeps of its trials, and what it reports. ROS-free.

A store is told every OK trial of its arm (the shared phase included) and holds the arm's
*reported* archive (an :class:`~tensegrity_qd.core.archive.Archive`: the one the emitter is asked
with, Table I and the navigator use). Kinds (``ExperimentConfig.archive``):

* ``grid``: the paper's MAP-Elites archive: every trial is offered once, the fittest trial of a
  bin is its elite, however lucky.
* ``adaptive`` (adaptive sampling, Justesen et al. 2019, as UQD benchmarks it): a parameter set
  ``p`` is reported only once it has ``samples`` evaluations, at its **median** behavior, and
  competes for that bin on the median's fitness, so a challenger is judged on as many runs as
  the elite it challenges. A trial of a new ``p`` whose median so far lands in an empty bin or
  beats the bin's elite makes ``p`` a *candidate*: the store asks the scheduler to re-run the
  candidate (:meth:`Store.next_reevaluation`) before the emitter proposes anything new; a
  candidate that falls behind is dropped. Every re-run is a robot trial of the arm's budget.
* ``deep_grid`` (Flageat & Cully 2020): each bin holds a population of up to ``depth``
  single-run trials; a new trial fills a free place or replaces a random member (random
  replacement, not fitness: a lucky outlier does not stay forever); the reported elite is the
  fittest member; parents are drawn from a uniform bin, then fitness-proportionally within it
  (``Archive.sample_elite`` of the reported archive), so the population, not one lucky run,
  steers the search.

Determinism: the stores depend only on the trials told, in order (deep_grid's replacement draws
from ``default_rng([trial_id, ...])``), so a store rebuilt by replaying the records on resume is
the uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from tensegrity_qd.core.archive import AddResult, Archive, EliteEntry, GridSpec, fitness
from tensegrity_qd.core.corrected import median_behavior

Params = tuple[int, int, int]
Behavior = tuple[float, float, float]


class Store(Protocol):
    """What a scheduler needs of an arm's archive store."""

    kind: str

    @property
    def archive(self) -> Archive:
        """The reported archive."""
        ...

    def add(self, parameters: Sequence[int], dx: float, dy: float, dpsi: float,
            trial_id: int) -> AddResult:  # fmt: skip
        """Tell an OK trial of the arm."""
        ...

    def next_reevaluation(self) -> tuple[Params, int] | None:
        """Parameters (and the trial they re-run) to run before any new proposal, or None."""
        ...


def _p(parameters: Sequence[int]) -> Params:
    return (int(parameters[0]), int(parameters[1]), int(parameters[2]))


class GridStore:
    """The paper's archive: every trial offered once."""

    kind = "grid"

    def __init__(self, spec: GridSpec) -> None:
        """Empty store on ``spec``."""
        self.validate()
        self._archive = Archive(spec)

    @staticmethod
    def validate() -> None:
        """No options."""

    @property
    def archive(self) -> Archive:
        """The archive itself."""
        return self._archive

    def add(self, parameters: Sequence[int], dx: float, dy: float, dpsi: float,
            trial_id: int) -> AddResult:  # fmt: skip
        """Offer the trial to the archive."""
        return self._archive.add(parameters, dx, dy, dpsi, trial_id)

    def next_reevaluation(self) -> tuple[Params, int] | None:
        """Never: one run per proposal."""
        return None


class AdaptiveStore:
    """Adaptive sampling: ``p`` reported at the median of ``samples`` runs, candidates re-run.

    ``agree`` > 0 also asks the runs to confirm the bin: ``p`` is reported only when at least
    ``agree`` of its ``samples`` runs land in its median's bin (a set straddling a bin edge,
    reported where one lucky run put it, is what a re-run does not reproduce).
    """

    kind = "adaptive"

    def __init__(self, spec: GridSpec, samples: int = 3, agree: int = 0) -> None:
        """Store reporting ``p`` after ``samples`` (>= 2) runs, ``agree`` of them in its bin."""
        self.validate(samples, agree)
        self.spec = spec
        self.samples = samples
        self.agree = agree
        self.runs: dict[Params, list[tuple[Behavior, int]]] = {}
        self.candidates: list[Params] = []  # in the order they became candidates
        self._archive = Archive(spec)
        self._probe = Archive(spec)  # bin lookups only
        self.trials = 0
        self.unconfirmed = 0  # sets whose runs did not agree on a bin (``agree``): not reported

    @staticmethod
    def validate(samples: int = 3, agree: int = 0) -> None:
        """ValueError for a bad ``samples`` or ``agree``."""
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
            raise ValueError(f"archive 'adaptive': samples must be an integer >= 2, got {samples!r}")
        if isinstance(agree, bool) or not isinstance(agree, int) or not 0 <= agree <= samples:
            raise ValueError(f"archive 'adaptive': agree must be an integer 0..samples ({samples}), "
                             f"got {agree!r}")  # fmt: skip

    @property
    def archive(self) -> Archive:
        """Parameter sets with ``samples`` runs, each at its median behavior."""
        return self._archive

    def _promising(self, p: Params) -> bool:
        m = median_behavior([b for b, _ in self.runs[p]])
        flat, _, _ = self._probe.index(*m)
        elite = self._archive.elite(flat)
        return elite is None or fitness(*m, self.spec) > elite.fitness

    def add(self, parameters: Sequence[int], dx: float, dy: float, dpsi: float,
            trial_id: int) -> AddResult:  # fmt: skip
        """Tell a run of ``p``; ``p`` enters the archive at its ``samples``-th run if it wins."""
        p = _p(parameters)
        self.trials += 1
        runs = self.runs.setdefault(p, [])
        runs.append(((float(dx), float(dy), float(dpsi)), int(trial_id)))
        flat, bi, oob = self._probe.index(dx, dy, dpsi)
        f = fitness(dx, dy, dpsi, self.spec)
        if p in self.candidates:
            self.candidates.remove(p)
        if len(runs) < self.samples:
            if self._promising(p):
                self.candidates.append(p)
            return AddResult(flat, bi, f, False, oob)
        if len(runs) > self.samples or self._archive_has(p):
            return AddResult(flat, bi, f, False, oob)  # a re-run of a reported p: data only
        m = median_behavior([b for b, _ in runs])
        if self.agree:
            at = self._probe.index(*m)[0]
            if sum(self._probe.index(*b)[0] == at for b, _ in runs) < self.agree:
                self.unconfirmed += 1  # its runs disagree on the bin: data only
                return AddResult(flat, bi, f, False, oob)
        r = self._archive.add(p, *m, runs[0][1])
        self._archive.trials = self.trials
        return AddResult(r.bin, r.bin_index, r.fitness, r.new_elite, r.out_of_bounds, r.improved)

    def _archive_has(self, p: Params) -> bool:
        return any(e.parameters == p for e in self._archive.elites())

    def next_reevaluation(self) -> tuple[Params, int] | None:
        """The candidate closest to ``samples`` runs (earliest first), if it still promises."""
        while self.candidates:
            best = max(self.candidates, key=lambda q: len(self.runs[q]))
            if self._promising(best):
                return best, self.runs[best][0][1]
            self.candidates.remove(best)
        return None


class PopulationArchive(Archive):
    """Reported archive of a deep grid: top members, in-cell fitness-proportional selection."""

    population: dict[int, list[EliteEntry]]

    def sample_elite(self, rng: np.random.Generator) -> EliteEntry:
        """Uniform non-empty bin, then a member with probability ~ its normalised fitness."""
        bins = sorted(self.population)
        if not bins:
            raise IndexError("cannot sample an elite from an empty archive")
        members = self.population[bins[int(rng.integers(len(bins)))]]
        f = np.array([m.fitness for m in members], dtype=np.float64)
        spread = float(f.max() - f.min())
        w = (f - f.min()) / spread if spread > 0 else np.ones_like(f)
        if w.sum() <= 0:
            w = np.ones_like(f)
        return members[int(rng.choice(len(members), p=w / w.sum()))]


class DeepGridStore:
    """Deep-Grid: a population of ``depth`` single runs per bin, random replacement."""

    kind = "deep_grid"

    def __init__(self, spec: GridSpec, depth: int = 5) -> None:
        """Store with ``depth`` (>= 1) members per bin."""
        self.validate(depth)
        self.spec = spec
        self.depth = depth
        self.population: dict[int, list[EliteEntry]] = {}
        self._archive = self._build()
        self._probe = Archive(spec)
        self.trials = 0

    @staticmethod
    def validate(depth: int = 5) -> None:
        """ValueError for a bad ``depth``."""
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
            raise ValueError(f"archive 'deep_grid': depth must be an integer >= 1, got {depth!r}")

    def _build(self) -> PopulationArchive:
        a = PopulationArchive(self.spec)
        for members in self.population.values():
            top = max(members, key=lambda m: (m.fitness, -m.trial_id))
            a.add(top.parameters, top.dx, top.dy, top.dpsi, top.trial_id)
        a.population = self.population
        return a

    @property
    def archive(self) -> PopulationArchive:
        """The fittest member of every bin (``population`` holds them all)."""
        return self._archive

    def add(self, parameters: Sequence[int], dx: float, dy: float, dpsi: float,
            trial_id: int) -> AddResult:  # fmt: skip
        """Put the run into its bin's population (a free place, else a random member's)."""
        p = _p(parameters)
        self.trials += 1
        flat, bi, oob = self._probe.index(dx, dy, dpsi)
        f = fitness(dx, dy, dpsi, self.spec)
        entry = EliteEntry(flat, bi, p, float(dx), float(dy), float(dpsi), f, int(trial_id), oob)
        members = self.population.setdefault(flat, [])
        before = self._archive.elite(flat)
        evicted = None
        if len(members) < self.depth:
            members.append(entry)
        else:
            slot = int(np.random.default_rng([int(trial_id), 0xDEE9]).integers(self.depth))
            evicted, members[slot] = members[slot], entry
        if before is not None and evicted is not None and evicted.trial_id == before.trial_id:
            self._archive = self._build()  # the top left the bin: the next best is its elite
        else:  # the top stays, or the newcomer beats it (the archive replaces a less fit elite)
            self._archive.add(p, float(dx), float(dy), float(dpsi), int(trial_id))
        self._archive.trials = self.trials
        after = self._archive.elite(flat)
        new = after is not None and after.trial_id == trial_id
        return AddResult(flat, bi, f, new, oob, new and before is not None)

    def next_reevaluation(self) -> tuple[Params, int] | None:
        """Never: Deep-Grid handles noise by its populations, not by re-runs."""
        return None


ARCHIVES: dict[str, type[GridStore] | type[AdaptiveStore] | type[DeepGridStore]] = {
    "grid": GridStore,
    "adaptive": AdaptiveStore,
    "deep_grid": DeepGridStore,
}
#: emitters each archive kind can drive (None: every emitter). bop_elites keeps its own pyribs
#: archive; deep_grid's in-cell selection is the parent choice of ``gaussian`` only.
ARCHIVE_EMITTERS: dict[str, tuple[str, ...] | None] = {
    "grid": None,
    "adaptive": ("gaussian", "iso_line", "curiosity", "surrogate", "noisy_surrogate"),
    "deep_grid": ("gaussian",),
}


def check_archive(kind: str, options: Mapping[str, Any], emitter: str | None = None) -> None:
    """ValueError naming an unknown kind, an option it does not take, or an emitter it cannot drive."""
    if kind not in ARCHIVES:
        raise ValueError(f"unknown archive {kind!r}; valid archives: {sorted(ARCHIVES)}")
    allowed = ARCHIVE_EMITTERS[kind]
    if emitter is not None and allowed is not None and emitter not in allowed:
        raise ValueError(
            f"archive {kind!r} cannot be used with emitter {emitter!r}; it works with {list(allowed)}"
        )
    try:
        ARCHIVES[kind].validate(**dict(options))  # no archive built: fast, before anything moves
    except TypeError as exc:
        raise ValueError(f"archive {kind!r}: bad options {sorted(options)}: {exc}") from exc


def make_store(kind: str, spec: GridSpec, options: Mapping[str, Any] | None = None) -> Store:
    """A fresh store of ``kind`` (ValueError names a bad kind or option)."""
    factory = ARCHIVES.get(kind)
    if factory is None:
        raise ValueError(f"unknown archive {kind!r}; valid archives: {sorted(ARCHIVES)}")
    try:
        return factory(spec, **dict(options or {}))
    except TypeError as exc:
        raise ValueError(f"archive {kind!r}: bad options {sorted(options or {})}: {exc}") from exc
