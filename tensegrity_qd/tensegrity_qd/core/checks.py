"""Validation of config fields: ValueError naming the field and the bad value."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from tensegrity_qd.core.archive import GridSpec


def integer(name: str, v: Any, minimum: int) -> int:
    """``v`` as an int >= ``minimum`` (ValueError naming ``name`` otherwise)."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < minimum:
        kind = {0: "a non-negative integer", 1: "a positive integer"}.get(
            minimum, f"an integer >= {minimum}"
        )
        raise ValueError(f"{name} must be {kind}, got {v!r}")
    return int(v)


def number(name: str, v: Any, minimum: float, strict: bool) -> float:
    """``v`` as a finite float > (strict) or >= ``minimum``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    if (strict and float(v) <= minimum) or (not strict and float(v) < minimum):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {minimum}, got {v!r}")
    return float(v)


def threshold(v: Any) -> int:
    """Speed-sum threshold 0..765."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= 765:
        raise ValueError(f"threshold must be an integer 0..765 (sum of 3 speeds), got {v!r}")
    return int(v)


def grid(v: Any) -> GridSpec:
    """A GridSpec, or one built from a mapping."""
    if isinstance(v, Mapping):
        return GridSpec.from_mapping(v)
    if not isinstance(v, GridSpec):
        raise ValueError(f"grid must be a GridSpec or a mapping, got {v!r}")
    return v


def keys(kind: str, d: Mapping[str, Any], known: Iterable[str]) -> None:
    """ValueError naming unknown keys of a config mapping."""
    known = set(known)
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"unknown {kind} config key(s): {unknown}; known: {sorted(known)}")
