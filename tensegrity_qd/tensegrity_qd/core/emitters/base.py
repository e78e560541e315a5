"""The emitter interface (pyribs-style ask/tell) that every MAP-Elites arm composes."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from tensegrity_qd.core.archive import Archive

Params = tuple[int, int, int]  # p = (f1, f2, f3), integer speeds 0..255
Measure = tuple[float, float, float]  # b = (dX, dY, dPsi) in m, m, rad


@runtime_checkable
class Emitter(Protocol):
    """Proposes integer parameters ``p = (f1, f2, f3)`` for one MAP-Elites arm.

    One arm owns one emitter. ``rng`` is the arm's, passed in so a resumed experiment asks
    exactly what an uninterrupted one would. Model-based emitters rebuild themselves on resume
    by replaying ``tell`` over the arm's records in order, so no emitter state is serialised.
    Skipped-by-threshold proposals are told with ``behavior`` None, as are failed trials.
    An emitter may set ``parent_trial_id`` (the elite it mutated) after ``ask``; the scheduler
    records it when present.
    """

    name: str

    def ask(self, archive: Archive, rng: np.random.Generator) -> tuple[int, int, int]:
        """Next parameters to try."""
        ...

    def tell(self, parameters: Params, behavior: Measure | None, fitness: float | None,
             archive: Archive) -> None:  # fmt: skip
        """Result of a proposal (``behavior``/``fitness`` None: failed or skipped trial)."""
        ...
