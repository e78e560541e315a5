"""Emitters: where MAP-Elites proposals come from (the paper's is ``gaussian``).

Add an emitter by writing a class that satisfies :class:`Emitter` and registering its factory
in :data:`EMITTERS`; the schedulers and the planner node pick it by name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tensegrity_qd.core.emitters.base import Emitter
from tensegrity_qd.core.emitters.bop_elites import BOPElitesEmitter
from tensegrity_qd.core.emitters.curiosity import CuriosityEmitter
from tensegrity_qd.core.emitters.gaussian import GaussianEmitter
from tensegrity_qd.core.emitters.iso_line import IsoLineEmitter
from tensegrity_qd.core.emitters.surrogate import SurrogateEmitter

EMITTERS: dict[str, Callable[..., Emitter]] = {
    "gaussian": GaussianEmitter,
    "iso_line": IsoLineEmitter,
    "curiosity": CuriosityEmitter,
    "surrogate": SurrogateEmitter,
    "bop_elites": BOPElitesEmitter,
}


def make_emitter(name: str, **options: Any) -> Emitter:
    """The emitter registered as ``name`` built with ``options`` (ValueError names the problem)."""
    factory = EMITTERS.get(name)
    if factory is None:
        raise ValueError(f"unknown emitter {name!r}; valid emitters: {sorted(EMITTERS)}")
    try:
        return factory(**options)
    except TypeError as exc:
        raise ValueError(f"emitter {name!r}: bad options {sorted(options)}: {exc}") from exc


__all__ = [
    "EMITTERS",
    "BOPElitesEmitter",
    "CuriosityEmitter",
    "Emitter",
    "GaussianEmitter",
    "IsoLineEmitter",
    "SurrogateEmitter",
    "make_emitter",
]
