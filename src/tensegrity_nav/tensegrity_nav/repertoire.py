"""A behavioral repertoire to drive with: the elites of one arm of an experiment, ROS-free.

The repertoire is read from an experiment folder's checkpoint through ``tensegrity_qd``'s public
API (the archive of one arm, e.g. ``map_elites``). Every elite keeps its parameters
``p = (f1, f2, f3)`` and its recorded behavior ``b = (dX, dY, dPsi)`` (m, m, rad, robot frame at
trial start) over the experiment's trial duration.

``corrected=True`` loads the arm's *corrected* repertoire instead (the experiment ran a
re-evaluation phase, ``reeval_k``): every re-run elite at the median of its re-runs. Where
repeat data exists (re-runs, or repeated runs of the same parameters during the search) each
elite also carries its ``spread`` (standard deviation of dX, dY, dPsi over its runs), which the
planner counts as uncertainty of the step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
CHECKPOINT = "checkpoint.json"


class RepertoireError(ValueError):
    """The repertoire cannot be used: missing folder or checkpoint, unknown arm, no elites."""


@dataclass(frozen=True)
class Repertoire:
    """Elites of one archive: parameters (N, 3) ints, behaviors (N, 3) in m, m, rad.

    ``lower``/``upper`` are the grid bounds of the behavior space (the descriptor's normaliser),
    ``duration`` the trial duration (s) the behaviors were recorded over.
    """

    parameters: NDArray[np.int64]
    behaviors: FloatArray
    trial_ids: NDArray[np.int64]
    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    duration: float
    source: str = ""
    arm: str = ""
    spread: FloatArray | None = None  # (N, 3) sd of each elite's runs, where repeat data exists

    def __post_init__(self) -> None:
        n = len(self.parameters)
        if n == 0:
            raise RepertoireError(f"repertoire {self.source or '(in memory)'} has no elites")
        if self.parameters.shape != (n, 3) or self.behaviors.shape != (n, 3):
            msg = (
                f"repertoire needs (N, 3) parameters and behaviors, got "
                f"{self.parameters.shape} and {self.behaviors.shape}"
            )
            raise RepertoireError(msg)
        if not np.all(np.isfinite(self.behaviors)):
            raise RepertoireError("repertoire behaviors must be finite")
        if self.spread is not None and (self.spread.shape != (n, 3) or not np.all(np.isfinite(self.spread))):  # fmt: skip
            raise RepertoireError(f"repertoire spread must be (N, 3) finite, got {self.spread.shape}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise RepertoireError(f"repertoire duration must be > 0 s, got {self.duration!r}")

    def __len__(self) -> int:
        return len(self.parameters)

    @classmethod
    def from_elites(
        cls,
        parameters: Sequence[Sequence[int]],
        behaviors: Sequence[Sequence[float]],
        *,
        lower: Sequence[float] = (-0.36, -0.36, -math.pi),
        upper: Sequence[float] = (0.36, 0.36, math.pi),
        duration: float = 10.0,
        trial_ids: Sequence[int] | None = None,
        source: str = "",
        arm: str = "",
        spread: Sequence[Sequence[float]] | None = None,
    ) -> Repertoire:
        """Build from plain lists (tests, tools)."""
        p = np.asarray(parameters, dtype=np.int64).reshape(-1, 3)
        b = np.asarray(behaviors, dtype=np.float64).reshape(-1, 3)
        ids = np.arange(len(p)) if trial_ids is None else np.asarray(trial_ids, dtype=np.int64)
        lo, hi = (float(v) for v in lower), (float(v) for v in upper)
        sd = None if spread is None else np.asarray(spread, dtype=np.float64).reshape(-1, 3)
        return cls(p, b, ids, tuple(lo), tuple(hi), float(duration), source, arm, sd)  # type: ignore[arg-type]

    def normalised(self, behaviors: FloatArray | None = None) -> FloatArray:
        """Behaviors scaled into [0, 1]^3 by the grid bounds (the GP's input space)."""
        b = self.behaviors if behaviors is None else behaviors
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return np.asarray((b - lo) / (hi - lo), dtype=np.float64)

    @property
    def max_step(self) -> float:
        """Largest recorded displacement of one step, m."""
        return float(np.hypot(self.behaviors[:, 0], self.behaviors[:, 1]).max())


def _spreads(runs: Sequence[Sequence[tuple[float, float, float]]]) -> FloatArray | None:
    """Per elite sd of (dX, dY, dPsi) over its runs; elites with one run get the median spread."""
    out = np.full((len(runs), 3), np.nan)
    for i, r in enumerate(runs):
        if len(r) >= 2:
            b = np.asarray(r, dtype=np.float64)
            rel = np.angle(np.exp(1j * (b[:, 2] - b[0, 2])))
            out[i] = (b[:, 0].std(), b[:, 1].std(), rel.std())
    known = ~np.isnan(out[:, 0])
    if not known.any():
        return None
    out[~known] = np.median(out[known], axis=0)
    return out


def load_repertoire(folder: str | Path, arm: str = "map_elites", corrected: bool = False) -> Repertoire:  # fmt: skip
    """Load the elites of ``arm`` from the experiment folder's checkpoint.

    ``corrected``: the corrected repertoire (needs the experiment's re-evaluation phase).
    Raises :class:`RepertoireError` naming the problem: no folder, no or unreadable checkpoint,
    an arm the experiment does not have (the valid names are listed), an empty archive, no
    re-runs for a corrected repertoire.
    """
    from tensegrity_qd.core import Experiment
    from tensegrity_qd.io import CheckpointError, load_scheduler

    path = Path(folder)
    if not path.is_dir():
        raise RepertoireError(f"experiment folder {path} does not exist")
    checkpoint = path / CHECKPOINT
    if not checkpoint.is_file():
        raise RepertoireError(f"experiment folder {path} has no {CHECKPOINT}")
    try:
        experiment = load_scheduler(checkpoint)
    except CheckpointError as exc:
        raise RepertoireError(str(exc)) from exc
    if not isinstance(experiment, Experiment) or not experiment.archives:
        raise RepertoireError(f"experiment {path} has no archives (not a MAP-Elites experiment)")
    archives = experiment.archives
    if arm not in archives:
        raise RepertoireError(
            f"experiment {path} has no arm {arm!r}; its arms are {sorted(archives)}"
        )
    from tensegrity_qd.core import PHASE_REEVAL, STATUS_OK
    from tensegrity_qd.core.corrected import (
        correct,
        median_behavior,
        reruns_by_parameters,
        reruns_of,
    )

    archive = archives[arm]
    records = [r for r in experiment.records if r.status == STATUS_OK]
    reruns = reruns_by_parameters(
        (r.parameters, (r.dx, r.dy, r.dpsi))
        for r in records
        if r.phase == PHASE_REEVAL and r.arm == arm
    )
    if corrected:
        if not reruns:
            raise RepertoireError(
                f"arm {arm!r} of experiment {path} has no re-evaluation trials: a corrected "
                "repertoire needs an experiment run with reeval_k >= 1"
            )
        own = reruns_of(r for r in records if r.phase == PHASE_REEVAL and r.arm == arm)
        checks = [c for c in correct(archive, *own).checks if c.runs]  # each elite's own re-runs
        elites = [c.elite for c in checks]
        behaviors = [median_behavior(c.runs) for c in checks]
        runs = [list(c.runs) for c in checks]
    else:
        elites = archive.elites()  # out-of-bounds elites keep their true (unclipped) behavior
        behaviors = [(e.dx, e.dy, e.dpsi) for e in elites]
        search: dict[tuple[int, int, int], list[tuple[float, float, float]]] = {}
        for r in records:  # repeat data of the search (e.g. an adaptive archive's re-runs)
            if r.phase != PHASE_REEVAL and r.arm in (arm, "shared"):
                search.setdefault(r.parameters, []).append((r.dx, r.dy, r.dpsi))
        runs = [search.get(e.parameters, []) + list(reruns.get(e.parameters, [])) for e in elites]  # type: ignore[arg-type]
    if not elites:
        raise RepertoireError(f"arm {arm!r} of experiment {path} has no elites")
    grid = archive.spec
    duration = float(experiment.config.duration)
    spread = _spreads(runs)
    return Repertoire.from_elites(
        [e.parameters for e in elites],
        behaviors,
        lower=grid.lower,
        upper=grid.upper,
        duration=duration,
        trial_ids=[e.trial_id for e in elites],
        source=str(path) + (" (corrected)" if corrected else ""),
        arm=arm,
        spread=None if spread is None else spread.tolist(),
    )
