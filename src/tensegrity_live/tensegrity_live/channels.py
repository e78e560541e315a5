"""Which topics the live view serves and how often, ROS-free.

* :class:`TopicFilter`: allow / deny lists of shell-style patterns (``/mocap/*``).
* :func:`parse_rate_limits`: ``"/pattern:HZ"`` items (the 300 Hz mocap stream is decimated for
  viewing; the recorder never is, it subscribes on its own).
* :class:`RateLimiter`: at most ``max_hz`` messages per second of a monotonic clock.
* :func:`robot_namespaces`: the robots of a fleet, from their namespaced mocap topics.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass


def _check_patterns(name: str, patterns: Iterable[str]) -> tuple[str, ...]:
    out = tuple(str(p).strip() for p in patterns if str(p).strip())
    for pattern in out:
        if not pattern.startswith(("/", "*", "?", "[")):
            raise ValueError(f"{name}: pattern {pattern!r} must start with '/' (or a wildcard)")
    return out


@dataclass(frozen=True)
class TopicFilter:
    """Allow / deny patterns; an empty allow list allows every topic, deny wins."""

    allow: tuple[str, ...] = ()
    deny: tuple[str, ...] = ()

    @classmethod
    def from_lists(cls, allow: Iterable[str], deny: Iterable[str]) -> TopicFilter:
        """Validated filter (ValueError naming a bad pattern)."""
        return cls(_check_patterns("allow_topics", allow), _check_patterns("deny_topics", deny))

    def accepts(self, topic: str) -> bool:
        """True when ``topic`` is to be served."""
        if any(fnmatch.fnmatchcase(topic, p) for p in self.deny):
            return False
        return not self.allow or any(fnmatch.fnmatchcase(topic, p) for p in self.allow)


def parse_rate_limits(items: Sequence[str]) -> dict[str, float]:
    """``["/mocap/rigid_bodies:30", "/sim/*:10"]`` → pattern → Hz (ValueError naming the item)."""
    out: dict[str, float] = {}
    for item in items:
        text = str(item).strip()
        if not text:
            continue
        pattern, sep, hz_text = text.rpartition(":")
        try:
            hz = float(hz_text)
        except ValueError:
            hz = math.nan
        if not sep or not pattern or not math.isfinite(hz) or hz <= 0:
            raise ValueError(f"rate_limits item {text!r} is not '/topic_pattern:HZ' with HZ > 0")
        _check_patterns("rate_limits", [pattern])
        out[pattern] = hz
    return out


def rate_for(topic: str, limits: Mapping[str, float], default_hz: float = 0.0) -> float:
    """The cap of ``topic``: its exact entry, else the first matching pattern, else default.

    0 means uncapped.
    """
    if topic in limits:
        return limits[topic]
    for pattern, hz in limits.items():
        if fnmatch.fnmatchcase(topic, pattern):
            return hz
    return default_hz


ROBOT_TOPIC = "mocap/rigid_bodies"


def robot_namespaces(topics: Iterable[str], robot_topic: str = ROBOT_TOPIC) -> list[str]:
    """Namespaces that hold a robot: ``/robot_1/mocap/rigid_bodies`` → ``robot_1``.

    A robot with no namespace (``/mocap/rigid_bodies``) is not listed; nested namespaces are
    kept whole (``/lab_a/robot_1/...`` → ``lab_a/robot_1``). Sorted, each once.
    """
    suffix = "/" + robot_topic.strip("/")
    out = set()
    for topic in topics:
        if topic.endswith(suffix):
            namespace = topic[: -len(suffix)].strip("/")
            if namespace:
                out.add(namespace)
    return sorted(out)


class RateLimiter:
    """Admit at most ``max_hz`` events per second (``max_hz`` <= 0: admit all).

    After an admitted event the next one passes ``1 / max_hz`` later at the earliest, so a faster
    stream is decimated to at most ``max_hz`` and a slower one passes untouched.
    """

    def __init__(self, max_hz: float) -> None:
        if not math.isfinite(max_hz):
            raise ValueError(f"max_hz must be finite, got {max_hz}")
        self.max_hz = max_hz
        self.period = 1.0 / max_hz if max_hz > 0 else 0.0
        self._next = -math.inf
        self.admitted = 0
        self.dropped = 0

    def allow(self, now: float) -> bool:
        """True if an event at ``now`` (seconds, monotonic) may pass."""
        if self.period == 0.0:
            self.admitted += 1
            return True
        if now + 1e-12 < self._next:
            self.dropped += 1
            return False
        self._next = now + self.period
        self.admitted += 1
        return True
