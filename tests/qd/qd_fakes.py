"""Shared fakes of the QD core tests: a toy robot and a small experiment config."""

from __future__ import annotations

import math

import numpy as np

from tensegrity_qd.core import STATUS_OK, ExperimentConfig, TrialOutcome, TrialSpec


def fake_robot(spec: TrialSpec) -> TrialOutcome:
    """Deterministic behaviour of p (plus trial-seeded noise), like a toy robot."""
    f1, f2, f3 = spec.parameters
    rng = np.random.default_rng(spec.trial_id)
    dx = (f1 - f2) / 255 * 0.3 + rng.normal(0, 0.01)
    dy = (f3 - 128) / 128 * 0.25 + rng.normal(0, 0.01)
    dpsi = ((f1 * 7 + f2 * 3 + f3) % 360 - 180) / 180 * math.pi * 0.9
    return TrialOutcome(spec.trial_id, STATUS_OK, dx, dy, dpsi, 0.99, frames=3000)


def small(**kw: object) -> ExperimentConfig:
    base: dict[str, object] = {"protocol": "paper", "n_shared": 10, "n_arm": 20, "seed": 4}
    base.update(kw)
    return ExperimentConfig.from_mapping(base)
