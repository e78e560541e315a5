"""The one stamp helper: builtin_interfaces/Time (message, dict or nanoseconds) <-> seconds."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

NS = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a builtin_interfaces/Time given as a message or a decoded dict."""
    if isinstance(stamp, Mapping):
        return int(stamp.get("sec", 0)) * NS + int(stamp.get("nanosec", 0))
    return int(stamp.sec) * NS + int(stamp.nanosec)


def stamp_seconds(stamp: Any) -> float:
    """Seconds of a builtin_interfaces/Time (message or dict)."""
    if isinstance(stamp, Mapping):
        return float(stamp.get("sec", 0)) + float(stamp.get("nanosec", 0)) * 1e-9
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def stamp_seconds_or_nan(stamp: Any) -> float:
    """Seconds of a stamp; NaN for a missing or zero stamp (a field that was never set)."""
    if stamp is None or stamp_ns(stamp) == 0:
        return math.nan
    return stamp_seconds(stamp)


def to_stamp(seconds: float) -> Any:
    """Seconds to builtin_interfaces/Time (NaN or negative: the zero stamp, "not set")."""
    from builtin_interfaces.msg import Time

    if not math.isfinite(seconds) or seconds < 0:
        return Time()
    sec, nanosec = divmod(round(seconds * NS), NS)
    return Time(sec=int(sec), nanosec=int(nanosec))
