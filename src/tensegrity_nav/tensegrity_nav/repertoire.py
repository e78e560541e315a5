"""A behavioral repertoire to drive with: the elites of one arm of an experiment, ROS-free.

The repertoire is read from an experiment folder's checkpoint through ``tensegrity_qd``'s public
API (the archive of one arm, e.g. ``map_elites``). Every elite keeps its parameters
``p = (f1, f2, f3)`` and its recorded behavior ``b = (dX, dY, dPsi)`` (m, m, rad, robot frame at
trial start) over the experiment's trial duration.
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
    ) -> Repertoire:
        """Build from plain lists (tests, tools)."""
        p = np.asarray(parameters, dtype=np.int64).reshape(-1, 3)
        b = np.asarray(behaviors, dtype=np.float64).reshape(-1, 3)
        ids = np.arange(len(p)) if trial_ids is None else np.asarray(trial_ids, dtype=np.int64)
        lo, hi = (float(v) for v in lower), (float(v) for v in upper)
        return cls(p, b, ids, tuple(lo), tuple(hi), float(duration), source, arm)  # type: ignore[arg-type]

    def normalised(self, behaviors: FloatArray | None = None) -> FloatArray:
        """Behaviors scaled into [0, 1]^3 by the grid bounds (the GP's input space)."""
        b = self.behaviors if behaviors is None else behaviors
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return np.asarray((b - lo) / (hi - lo), dtype=np.float64)

    @property
    def max_step(self) -> float:
        """Largest recorded displacement of one step, m."""
        return float(np.hypot(self.behaviors[:, 0], self.behaviors[:, 1]).max())


def load_repertoire(folder: str | Path, arm: str = "map_elites") -> Repertoire:
    """Load the elites of ``arm`` from the experiment folder's checkpoint.

    Raises :class:`RepertoireError` naming the problem: no folder, no or unreadable checkpoint,
    an arm the experiment does not have (the valid names are listed), an empty archive.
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
    archive = archives[arm]
    elites = archive.elites()  # out-of-bounds elites keep their true (unclipped) behavior
    if not elites:
        raise RepertoireError(f"arm {arm!r} of experiment {path} has no elites")
    grid = archive.spec
    duration = float(experiment.config.duration)
    return Repertoire.from_elites(
        [e.parameters for e in elites],
        [(e.dx, e.dy, e.dpsi) for e in elites],
        lower=grid.lower,
        upper=grid.upper,
        duration=duration,
        trial_ids=[e.trial_id for e in elites],
        source=str(path),
        arm=arm,
    )
