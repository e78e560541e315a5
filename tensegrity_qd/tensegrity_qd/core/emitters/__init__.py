"""Emitters: where MAP-Elites proposals come from (the paper's is ``gaussian``).

Add an emitter by writing a class that satisfies :class:`Emitter` and registering its factory
in :data:`EMITTERS`; the schedulers and the planner node pick it by name.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from tensegrity_qd.core.emitters.base import Emitter
from tensegrity_qd.core.emitters.curiosity import CuriosityEmitter
from tensegrity_qd.core.emitters.gaussian import GaussianEmitter
from tensegrity_qd.core.emitters.iso_line import IsoLineEmitter

if TYPE_CHECKING:
    from tensegrity_qd.core.emitters.bop_elites import BOPElitesEmitter
    from tensegrity_qd.core.emitters.surrogate import SurrogateEmitter

# Emitters whose libraries take seconds to import (scikit-learn, pyribs + pandas) load on first
# use, so every node and command that imports tensegrity_qd.core stays fast to start.
_LAZY = {
    "SurrogateEmitter": "tensegrity_qd.core.emitters.surrogate",
    "BOPElitesEmitter": "tensegrity_qd.core.emitters.bop_elites",
}


def __getattr__(name: str) -> Any:
    """Import a heavy emitter class on first access (PEP 562)."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _lazy(class_name: str) -> Callable[..., Emitter]:
    def factory(**options: Any) -> Emitter:
        cls: Callable[..., Emitter] = __getattr__(class_name)
        return cls(**options)

    factory.__doc__ = f"Build a {class_name} (imported on first use)."
    return factory


def _noisy(**options: Any) -> Emitter:
    """Build the noise-aware SurrogateEmitter (aims at bins a re-run lands in too)."""
    if "reproducible" in options:
        raise TypeError("noisy_surrogate is the surrogate with reproducible=true; do not pass it")
    cls: Callable[..., Emitter] = __getattr__("SurrogateEmitter")
    return cls(reproducible=True, **options)


EMITTERS: dict[str, Callable[..., Emitter]] = {
    "gaussian": GaussianEmitter,
    "iso_line": IsoLineEmitter,
    "curiosity": CuriosityEmitter,
    "surrogate": _lazy("SurrogateEmitter"),
    "noisy_surrogate": _noisy,
    "bop_elites": _lazy("BOPElitesEmitter"),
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
