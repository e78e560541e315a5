"""A run of several navigation goals (``make navigate``, ``navigate.launch.py``), ROS-free.

The goals, the damage applied part-way and their checks before anything moves: every goal is
checked with the navigator's own :meth:`~tensegrity_nav.episode.Navigator.check_goal` from where
the robot is expected to be (the lab's start pose for the first goal, the previous target for the
next), a damage spec against the simulated robot's ranges (``tensegrity_sim.physics.Damage``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tensegrity_nav.episode import GoalError, NavigationGoal, Navigator
from tensegrity_nav.planning import Pose2D

DAMAGE_KEYS = ("motor_gains", "floor_friction")
MIN_FRICTION, MAX_FRICTION = 0.05, 5.0  # tensegrity_sim.physics.Damage's ranges


class SessionError(ValueError):
    """A goal list or damage spec that cannot run; the message names the problem."""


@dataclass(frozen=True)
class DamageSpec:
    """Damage of the simulated robot applied before goal number ``before_goal`` (0-based)."""

    motor_gains: tuple[float, float, float] | None = None
    floor_friction: float | None = None
    before_goal: int = 0

    @property
    def empty(self) -> bool:
        """Whether nothing is changed."""
        return self.motor_gains is None and self.floor_friction is None

    def parameters(self) -> dict[str, list[float] | float]:
        """The sim_lab parameters that apply it."""
        out: dict[str, list[float] | float] = {}
        if self.motor_gains is not None:
            out["motor_gains"] = list(self.motor_gains)
        if self.floor_friction is not None:
            out["floor_friction"] = self.floor_friction
        return out

    def describe(self) -> str:
        """E.g. ``motor_gains=1,0.5,1 floor_friction=0.6``."""
        return " ".join(
            f"{k}={','.join(f'{x:g}' for x in v) if isinstance(v, list) else f'{v:g}'}"
            for k, v in self.parameters().items()
        )


def _floats(text: str, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise SessionError(f"{what}: numbers expected, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise SessionError(f"{what}: finite numbers expected, got {text!r}")
    return values


def parse_goal(text: str) -> tuple[float, float]:
    """``"x,y"`` in metres (mocap frame) to a target."""
    values = _floats(text, f"goal {text!r}")
    if len(values) != 2:
        raise SessionError(f"goal {text!r}: expected x,y in metres, e.g. 0.3,-0.2")
    return values[0], values[1]


def check_damage(motor_gains: list[float] | None, floor_friction: float | None) -> None:
    """Raise SessionError unless the values are a damage the simulated robot accepts."""
    if motor_gains is not None:
        if len(motor_gains) != 3:
            raise SessionError(f"motor_gains needs 3 values (one per motor), got {motor_gains}")
        for k, g in enumerate(motor_gains):
            if not (math.isfinite(g) and 0.0 <= g <= 1.0):
                raise SessionError(f"motor_gains[{k}] must be a fraction in 0..1, got {g:g}")
    if floor_friction is not None and not (
        math.isfinite(floor_friction) and MIN_FRICTION <= floor_friction <= MAX_FRICTION
    ):
        raise SessionError(
            f"floor_friction must be a factor in {MIN_FRICTION:g}..{MAX_FRICTION:g}, "
            f"got {floor_friction:g}"
        )


def parse_damage(items: list[str], before_goal: int) -> DamageSpec:
    """``["motor_gains=1,0.5,1", "floor_friction=0.6"]`` to a checked :class:`DamageSpec`."""
    gains: list[float] | None = None
    friction: float | None = None
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in DAMAGE_KEYS:
            raise SessionError(
                f"damage {item!r}: expected KEY=VALUE with KEY one of {', '.join(DAMAGE_KEYS)} "
                "(e.g. motor_gains=1,0.5,1 or floor_friction=0.6)"
            )
        if key == "motor_gains":
            gains = _floats(value, "motor_gains")
        else:
            (friction,) = _floats(value, "floor_friction")[:1]
    check_damage(gains, friction)
    if before_goal < 0:
        raise SessionError(f"damage before goal {before_goal + 1}: goals count from 1")
    return DamageSpec(
        None if gains is None else (gains[0], gains[1], gains[2]), friction, before_goal
    )


def random_goals(
    n: int,
    seed: int,
    navigator: Navigator,
    start: tuple[float, float] = (0.0, 0.0),
    distance: tuple[float, float] = (0.3, 0.6),
    edge_clearance: float = 0.1,
) -> list[tuple[float, float]]:
    """``n`` targets, each ``distance`` m from the previous one (the first from ``start``).

    Every target lies at least the arena's edge margin plus ``edge_clearance`` inside its edge.
    """
    if n < 1:
        raise SessionError(f"--random-goals needs at least 1 goal, got {n}")
    arena = navigator.arena
    limit = arena.radius - arena.margin - edge_clearance
    rng = np.random.default_rng(seed)
    goals: list[tuple[float, float]] = []
    x, y = start
    while len(goals) < n:
        for _ in range(1000):
            r = rng.uniform(*distance)
            a = rng.uniform(-math.pi, math.pi)
            gx, gy = x + r * math.cos(a), y + r * math.sin(a)
            if float(arena.radius_of(gx, gy)) <= limit:
                break
        else:  # pragma: no cover - an arena too small for the distances
            raise SessionError(f"no target {distance} m away fits inside the arena")
        goals.append((round(gx, 3), round(gy, 3)))
        x, y = gx, gy
    return goals


def check_goals(
    navigator: Navigator,
    goals: list[tuple[float, float]],
    tolerance: float,
    max_steps: int,
    start: tuple[float, float] = (0.0, 0.0),
) -> None:
    """Check every goal as the navigator will (its check_goal), from the expected start pose.

    The robot is expected at ``start`` before the first goal and at the previous target before
    each next one (it ends within the tolerance of it when reached).
    """
    if not goals:
        raise SessionError("no goals given")
    x, y = start
    for k, (gx, gy) in enumerate(goals):
        goal = NavigationGoal(gx, gy, tolerance, max_steps)
        try:
            navigator.check_goal(goal, Pose2D(x, y, 0.0))
        except GoalError as exc:
            raise SessionError(f"goal {k + 1} ({gx:g}, {gy:g}): {exc}") from None
        x, y = gx, gy
