"""Corrected repertoires (Uncertain QD, Flageat & Cully 2023): what an archive keeps on re-runs.

A noisy robot puts a single lucky trial into a bin it will not repeat. The *corrected* archive
re-runs every reported elite ``k`` times and keeps each one where the **median** of its re-runs
lands (median dX, dY; the circular median of dPsi), with the fitness of that median behavior;
two elites whose medians share a bin keep the fitter. Its coverage and QD score are the
*corrected* coverage and QD score; an elite *reproduces* when at least half of its re-runs land
in the bin it was reported in (the ``study`` command's reproducible bins). ROS-free.

A re-run names the elite it re-runs (its record's ``parent_trial_id``, in the bags too): it
counts for that elite alone. Re-runs that name none (bags recorded before the message had the
field) are grouped by parameters ``p``: such a re-run of ``p`` tells about every elite holding
``p`` (the same parameters are the same behavior distribution; ambiguous only when two elites
share parameters).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from tensegrity_qd.core.archive import Archive, EliteEntry
from tensegrity_qd.core.records import Status, TrialRecordData

Behavior = tuple[float, float, float]
Params = tuple[int, int, int]


def circular_median(angles: Sequence[float] | np.ndarray) -> float:
    """Median of angles (rad) around their circular mean, wrapped to [-pi, pi]."""
    a = np.asarray(angles, dtype=np.float64)
    if a.size == 0:
        raise ValueError("circular_median of no angles")
    centre = math.atan2(float(np.sin(a).sum()), float(np.cos(a).sum()))
    rel = np.remainder(a - centre + math.pi, 2 * math.pi) - math.pi
    m = centre + float(np.median(rel))
    return math.atan2(math.sin(m), math.cos(m))


def median_behavior(runs: Sequence[Behavior]) -> Behavior:
    """Median dX, median dY, circular median dPsi of re-runs (ValueError for none)."""
    if not runs:
        raise ValueError("median_behavior of no runs")
    b = np.asarray(runs, dtype=np.float64).reshape(-1, 3)
    return (float(np.median(b[:, 0])), float(np.median(b[:, 1])), circular_median(b[:, 2]))


@dataclass(frozen=True)
class EliteCheck:
    """One reported elite and its re-runs."""

    elite: EliteEntry
    runs: tuple[Behavior, ...]  # behaviors of its OK re-runs
    failed: int  # re-runs without a behavior (a lab fault: retried, not evidence)
    hits: int  # re-runs that landed in the elite's reported bin
    median_bin: int  # flat bin of the median behavior, -1 without OK re-runs

    @property
    def attempts(self) -> int:
        """Re-runs with a behavior."""
        return len(self.runs)

    @property
    def reproduces(self) -> bool:
        """At least half of the re-runs landed in the reported bin."""
        return self.attempts > 0 and self.hits >= self.attempts / 2


@dataclass(frozen=True)
class Corrected:
    """The corrected archive of one reported archive, with its checks."""

    archive: Archive  # elites kept where their median lands
    checks: tuple[EliteCheck, ...]  # every reported elite with its re-runs (checked ones first)
    k: int  # re-runs per elite (the most OK re-runs any elite got)

    @property
    def reported(self) -> int:
        """Elites of the reported archive."""
        return len(self.checks)

    @property
    def checked(self) -> int:
        """Reported elites with at least one re-run that has a behavior."""
        return sum(1 for c in self.checks if c.attempts > 0)

    @property
    def reproducible(self) -> int:
        """Reported elites that reproduce their bin."""
        return sum(1 for c in self.checks if c.reproduces)

    @property
    def reproduce_share(self) -> float:
        """Reproducible share of the checked elites (NaN when none was checked)."""
        return self.reproducible / self.checked if self.checked else math.nan

    @property
    def complete(self) -> bool:
        """Every reported elite was re-run."""
        return self.checked == self.reported

    @property
    def coverage(self) -> float:
        """Corrected coverage (share of the grid's bins)."""
        return len(self.archive) / self.archive.spec.cells

    @property
    def qd_score(self) -> float:
        """Corrected QD score (sum of the corrected elites' fitness)."""
        return self.archive.stats.qd_score


def correct(
    archive: Archive, reruns: Mapping[Params, Sequence[Behavior | None]],
    by_elite: Mapping[int, Sequence[Behavior | None]] | None = None,
) -> Corrected:  # fmt: skip
    """Corrected archive of ``archive`` from the re-runs of its elites.

    ``reruns[p]``: the behavior of every re-run of ``p`` that names no elite (None for a failed
    re-run: a lab fault, retried by the scheduler, so it neither counts for nor against the
    elite); ``by_elite[trial id]``: the re-runs of the elite found by that trial (its own
    only). An elite without a re-run that has a behavior is not in the corrected archive
    (nothing says it repeats).
    """
    corrected = Archive(archive.spec)
    checks = []
    k = 0
    named = by_elite or {}
    for e in archive.elites():
        runs_all = [*named.get(e.trial_id, ()), *reruns.get(e.parameters, ())]
        runs = tuple(b for b in runs_all if b is not None)
        k = max(k, len(runs))
        hits = sum(1 for b in runs if archive.index(*b)[0] == e.bin)
        median_bin = -1
        if runs:
            m = median_behavior(runs)
            median_bin = corrected.add(e.parameters, *m, e.trial_id).bin
        checks.append(EliteCheck(e, runs, len(runs_all) - len(runs), hits, median_bin))
    checks.sort(key=lambda c: (c.attempts == 0, c.elite.bin))
    return Corrected(corrected, tuple(checks), k)


def _chosen(archives: Mapping[str, Archive]) -> list[tuple[str, EliteEntry]]:
    """Every elite of every arm, fittest first per arm, arms alternating elite by elite."""
    per_arm = [sorted(a.elites(), key=lambda e: (-e.fitness, e.bin)) for a in archives.values()]
    names = list(archives)
    chosen: list[tuple[str, EliteEntry]] = []
    for i in range(max((len(es) for es in per_arm), default=0)):
        chosen += [(names[j], es[i]) for j, es in enumerate(per_arm) if i < len(es)]
    return chosen


def reeval_order(archives: Mapping[str, Archive], k: int, budget: int = 0) -> list[tuple[str, EliteEntry]]:  # fmt: skip
    """The re-evaluation phase's trials: ``k`` re-runs of every elite of every arm.

    Round ``r`` visits every chosen elite once (drift of the robot affects all elites alike),
    arms alternating elite by elite. ``budget`` > 0 keeps the first ``budget // k`` elites in
    that alternation, fittest first per arm (every chosen elite gets all ``k`` re-runs).
    """
    if k < 1:
        raise ValueError(f"re-evaluation needs k >= 1 re-runs per elite, got {k}")
    chosen = _chosen(archives)
    if budget > 0:
        chosen = chosen[: budget // k]
    return [item for _ in range(k) for item in chosen]


def reeval_order_by_robot(
    archives: Mapping[str, Mapping[str, Archive]], k: int, budget: int = 0
) -> list[tuple[str, EliteEntry, str]]:
    """A fleet's re-evaluation with one archive per robot: (arm, elite, robot) of every re-run.

    Each robot's elites are chosen as :func:`reeval_order` chooses one archive's; robots
    alternate elite by elite (in the order of ``archives``), so ``budget`` > 0 (the first
    ``budget // k`` elites) shares the re-runs evenly among the robots; then ``k`` rounds.
    """
    if k < 1:
        raise ValueError(f"re-evaluation needs k >= 1 re-runs per elite, got {k}")
    per_robot = [[(arm, e, robot) for arm, e in _chosen(a)] for robot, a in archives.items()]
    chosen: list[tuple[str, EliteEntry, str]] = []
    for i in range(max((len(es) for es in per_robot), default=0)):
        chosen += [es[i] for es in per_robot if i < len(es)]
    if budget > 0:
        chosen = chosen[: budget // k]
    return [item for _ in range(k) for item in chosen]


def reruns_by_parameters(trials: Iterable[tuple[Params, Behavior | None]]) -> dict[Params, list[Behavior | None]]:  # fmt: skip
    """Group (parameters, behavior or None) re-run trials by parameters, in order."""
    out: dict[Params, list[Behavior | None]] = {}
    for p, b in trials:
        out.setdefault((int(p[0]), int(p[1]), int(p[2])), []).append(b)
    return out


def reruns_of(
    runs: Iterable[TrialRecordData],
) -> tuple[dict[Params, list[Behavior | None]], dict[int, list[Behavior | None]]]:
    """Re-run records' behaviors (None: not OK) for :func:`correct`: unnamed ones, by elite.

    A re-run names its elite by ``parent_trial_id``; one that names none (a bag recorded before
    the field) is grouped by its parameters.
    """
    by_elite: dict[int, list[Behavior | None]] = {}
    unnamed: list[tuple[Params, Behavior | None]] = []
    for r in runs:
        b = (r.dx, r.dy, r.dpsi) if r.status == Status.OK else None
        if r.parent_trial_id is not None:
            by_elite.setdefault(r.parent_trial_id, []).append(b)
        else:
            unnamed.append((r.parameters, b))
    return reruns_by_parameters(unnamed), by_elite
