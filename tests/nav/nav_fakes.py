"""Kinematic stand-ins for navigation unit tests: a repertoire on a ring and a rigid robot."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from tensegrity_nav.episode import NavStatus, StepOutcome
from tensegrity_nav.planning import Pose2D
from tensegrity_nav.repertoire import Repertoire


def ring_repertoire(radii: tuple[float, ...] = (0.05, 0.12, 0.25), n_dir: int = 12) -> Repertoire:
    """Elites moving straight in ``n_dir`` directions at each radius, no yaw change."""
    params, behaviors = [], []
    for r in radii:
        for k in range(n_dir):
            a = 2 * math.pi * k / n_dir
            params.append((len(params) % 256, 100, 100))
            behaviors.append((r * math.cos(a), r * math.sin(a), 0.0))
    return Repertoire.from_elites(params, behaviors, source="ring")


class KinematicRobot:
    """Executes elites exactly as ``truth(index, recorded) -> behavior`` says (robot frame)."""

    def __init__(
        self,
        repertoire: Repertoire,
        truth: Callable[[int, np.ndarray], tuple[float, float, float]] | None = None,
        start: Pose2D | None = None,
        fail_at: int | None = None,
    ) -> None:
        self.repertoire = repertoire
        self.truth = truth or (lambda i, b: (float(b[0]), float(b[1]), float(b[2])))
        self.current: Pose2D | None = start or Pose2D(0.0, 0.0, 0.0)
        self.fail_at = fail_at
        self.executed: list[tuple[int, int, int]] = []

    def pose(self) -> Pose2D | None:
        return self.current

    def execute(self, step: int, parameters: tuple[int, int, int], duration: float) -> StepOutcome:
        if self.fail_at is not None and step == self.fail_at:
            return StepOutcome(NavStatus.DRIVER_FAULT, message="strut link dropped")
        self.executed.append(parameters)
        rows = np.flatnonzero((self.repertoire.parameters == np.asarray(parameters)).all(axis=1))
        i = int(rows[0])
        b = self.truth(i, self.repertoire.behaviors[i])
        assert self.current is not None
        p = self.current
        c, s = math.cos(p.psi), math.sin(p.psi)
        self.current = Pose2D(p.x + c * b[0] - s * b[1], p.y + s * b[0] + c * b[1], p.psi + b[2])
        return StepOutcome(None, b)
