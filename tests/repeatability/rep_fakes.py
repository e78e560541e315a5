"""Shared fakes of the repeatability tests: a toy robot whose repeat noise depends on the length."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from tensegrity_qd.core import (
    STATUS_OK,
    RepeatabilityStudy,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
)

# Repeat noise (std of dX = std of dY in m, std of dPsi in rad) per trial length.
NOISE: dict[float, tuple[float, float]] = {
    5.0: (0.02, math.radians(6.0)),
    10.0: (0.008, math.radians(2.5)),
    15.0: (0.015, math.radians(5.0)),
}


Evaluate = Callable[[TrialSpec], TrialOutcome]


def toy_robot(noise: Mapping[float, tuple[float, float]] = NOISE, seed: int = 0) -> Evaluate:
    """evaluate(spec) -> TrialOutcome: a mean behavior per (p, length) plus Gaussian noise."""

    def evaluate(spec: TrialSpec) -> TrialOutcome:
        f1, f2, f3 = spec.parameters
        scale = spec.duration / 10.0
        mean_dx = (f1 - f2) / 255 * 0.3 * scale
        mean_dy = (f3 - 128) / 128 * 0.25 * scale
        mean_psi = ((f1 * 7 + f2 * 3 + f3) % 300 - 150) / 180 * math.pi * 0.9
        sd, sa = noise[spec.duration]
        rng = np.random.default_rng([seed, spec.trial_id])
        dx, dy = rng.normal([mean_dx, mean_dy], sd)
        dpsi = math.remainder(mean_psi + rng.normal(0, sa), math.tau)
        return TrialOutcome(spec.trial_id, STATUS_OK, float(dx), float(dy), dpsi, 0.99, frames=3000)

    return evaluate


def run(
    study: RepeatabilityStudy, evaluate: Evaluate, max_trials: int | None = None
) -> list[TrialRecordData]:
    """Drive a study to the end (or max_trials) with evaluate(spec)."""
    out: list[TrialRecordData] = []
    while max_trials is None or len(out) < max_trials:
        spec = study.ask()
        if spec is None:
            break
        out.append(study.tell(study.skipped_outcome(spec) if spec.skip else evaluate(spec)))
    return out
