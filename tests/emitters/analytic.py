"""Cheap analytic p -> b worlds and a tiny MAP-Elites loop for the emitter tests (ROS-free)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from tensegrity_qd.cli.study import analytic_behavior
from tensegrity_qd.core import Archive, Emitter
from tensegrity_qd.core.variation import random_parameters

Behave = Callable[[Sequence[int], int], tuple[float, float, float] | None]


def smooth(p: Sequence[int], seed: int) -> tuple[float, float, float]:
    """The study's analytic world without noise (stalls below 40, many-to-one)."""
    b = analytic_behavior(p, seed, noise=0.0)
    assert b is not None
    return b


def rich_corner(p: Sequence[int], seed: int) -> tuple[float, float, float]:
    """Two regions: f1 <= 200 gives one of 16 coarse behaviors (found quickly, then exhausted);
    f1 > 200 (21 % of random parameters) is a rich, smooth region with many bins.

    Uniform parent selection keeps mutating the exhausted region's many elites; an emitter that
    prefers parents whose children enter the archive spends more of its trials in the rich one.
    """
    del seed
    u = np.asarray(p, dtype=np.float64) / 255
    if p[0] <= 200:
        i, j = min(int(p[1]) // 64, 3), min(int(p[2]) // 64, 3)
        return (-0.33 + 0.06 * i, -0.33 + 0.06 * j, -3.0)
    g = (u[0] - 200 / 255) / (55 / 255)
    return (0.34 * math.sin(7 * u[1]) * g, 0.34 * math.cos(9 * u[2]) * g, math.pi * math.sin(5 * u[1] + 3 * u[2]) * 0.95)  # fmt: skip


def run(
    emitter: Emitter | None, behave: Behave, n1: int, n2: int, seed: int, threshold: int = 0
) -> tuple[Archive, list[tuple[int, int, int]]]:
    """Shared random phase (told to the emitter), then ``n2`` proposals; (archive, proposals)."""
    archive = Archive()
    asked: list[tuple[int, int, int]] = []
    for k in range(n1 + n2):
        rng = np.random.default_rng([seed, k])
        if k < n1 or emitter is None:
            p = random_parameters(rng)
        else:
            p = emitter.ask(archive, rng)
            asked.append(p)
        if sum(p) < threshold:
            if emitter is not None:
                emitter.tell(p, None, None, archive)
            continue
        b = behave(p, k)
        if b is None:
            if emitter is not None:
                emitter.tell(p, None, None, archive)
            continue
        r = archive.add(p, *b, k)
        if emitter is not None:
            emitter.tell(p, b, r.fitness, archive)
    return archive, asked
