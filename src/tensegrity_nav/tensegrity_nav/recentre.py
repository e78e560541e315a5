"""Re-centring: the planner walks the robot back from the arena's edge before a trial, ROS-free.

The paper's "minimal human intervention": instead of a person carrying the robot back into the
tracked volume, the experiment's planner (``tensegrity_qd.lab.ExperimentRunner``) asks
:meth:`Recentring.walk_back` before every robot trial. When the pose is farther than
``edge_radius`` from the arena's centre, it drives the robot towards the centre with the
repertoire built so far (every arm's elites), through the navigator core
(:class:`~tensegrity_nav.episode.Navigator`, :func:`~tensegrity_nav.episode.run_episode`:
the same beam-search planner and closed loop as ``navigate``), until it is within ``tolerance``
of the centre or ``max_steps`` steps are spent. The runner records those steps (bags, marked
re-centring; not trials of any arm, no archive update, no budget slot).

Too thin to walk back (defined here): fewer than ``min_elites`` elites, the centre out of reach in
``max_steps`` steps of the longest elite, or no first step (of the planned sequences) predicted to
bring the robot ``min_progress`` (at most a quarter of its distance) closer to the centre. Then nothing moves: the trial runs from where the robot is,
and if it leaves the arena the lab assistant carries it back (a human intervention, counted).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from tensegrity_nav.episode import (
    GoalError,
    NavigationGoal,
    Navigator,
    NavStatus,
    StepOutcome,
    run_episode,
)
from tensegrity_nav.planning import Arena, PlannerSettings, Pose2D
from tensegrity_nav.repertoire import Repertoire

Behavior = tuple[float, float, float]  # dX, dY (m), dPsi (rad), robot frame at the step's start


@dataclass(frozen=True)
class RecentringSettings:
    """When and how far to walk back (m); validated on construction (ValueError names it)."""

    arena_radius: float = 1.0  # the tracked volume / arena (the simulated lab's arena_radius)
    centre_x: float = 0.0
    centre_y: float = 0.0
    edge_radius: float = 0.7  # walk back when the pose is farther than this from the centre
    tolerance: float = 0.25  # ... until it is this close to the centre
    max_steps: int = 6  # step budget of one walk
    min_elites: int = 5  # fewer: too thin to walk back
    min_progress: float = 0.05  # the first step must be predicted to gain this much (at most
    # a quarter of the distance to the centre)

    def __post_init__(self) -> None:
        for name in ("arena_radius", "centre_x", "centre_y", "edge_radius", "tolerance",
                     "min_progress"):  # fmt: skip
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"recentre {name} must be finite, got {getattr(self, name)!r}")
        if self.arena_radius <= 0:
            raise ValueError(f"arena_radius must be > 0 m, got {self.arena_radius!r}")
        if not 0 < self.edge_radius < self.arena_radius:
            raise ValueError(
                f"recentre_radius must be in (0, arena_radius={self.arena_radius:g}) m, "
                f"got {self.edge_radius!r}"
            )
        if not 0 < self.tolerance < self.edge_radius:
            raise ValueError(
                f"recentre_tolerance must be in (0, recentre_radius={self.edge_radius:g}) m, "
                f"got {self.tolerance!r}"
            )
        if self.max_steps < 1:
            raise ValueError(f"recentre_max_steps must be >= 1, got {self.max_steps!r}")
        if self.min_elites < 1:
            raise ValueError(f"recentre_min_elites must be >= 1, got {self.min_elites!r}")
        if self.min_progress < 0:
            raise ValueError(f"recentre_min_progress must be >= 0 m, got {self.min_progress!r}")

    @property
    def arena(self) -> Arena:
        """The navigator's arena (its edge margin: what lies beyond the edge radius)."""
        margin = min(0.15, self.arena_radius - self.edge_radius)
        return Arena(self.arena_radius, self.centre_x, self.centre_y, margin)

    def distance(self, x: float, y: float) -> float:
        """Distance of (x, y) from the centre, m."""
        return math.hypot(x - self.centre_x, y - self.centre_y)


class StepPort(Protocol):
    """What the runner offers: the settled pose before the next drive, and one recorded step."""

    def pose(self) -> tuple[float, float, float] | None:
        """(x, y, yaw) in the mocap frame (m, rad) before the next drive; None: not tracked."""
        ...

    def step(self, parameters: tuple[int, int, int], duration: float) -> Behavior | str:
        """Run one re-centring step; its measured behavior, or why it failed."""
        ...


@dataclass(frozen=True)
class WalkResult:
    """What :meth:`Recentring.walk_back` did (``steps`` 0: nothing moved)."""

    needed: bool
    steps: int = 0
    reached: bool = False
    start_radius: float = math.nan  # m from the centre before / after
    end_radius: float = math.nan
    message: str = ""


class _Robot:
    """The episode's Robot port over the runner's :class:`StepPort`."""

    def __init__(self, port: StepPort) -> None:
        self.port = port

    def pose(self) -> Pose2D | None:
        p = self.port.pose()
        return None if p is None else Pose2D(*p)

    def execute(self, step: int, parameters: tuple[int, int, int], duration: float) -> StepOutcome:
        out = self.port.step(parameters, duration)
        if isinstance(out, str):
            failure = NavStatus.TRACKING_LOST if "tracking" in out else NavStatus.DRIVER_FAULT
            return StepOutcome(failure, message=out)
        return StepOutcome(None, out)


class Recentring:
    """The re-centring policy over the navigator core (see the module docstring)."""

    def __init__(
        self, settings: RecentringSettings | None = None, planner: PlannerSettings | None = None
    ) -> None:
        self.settings = settings or RecentringSettings()
        self.planner = planner or PlannerSettings()

    def needed(self, x: float, y: float) -> bool:
        """Whether a pose at (x, y) is near the edge (beyond ``edge_radius``)."""
        return self.settings.distance(x, y) > self.settings.edge_radius

    def walk_back(
        self,
        port: StepPort,
        parameters: Sequence[tuple[int, int, int]],
        behaviors: Sequence[Behavior],
        duration: float,
        lower: Sequence[float] = (-0.36, -0.36, -math.pi),
        upper: Sequence[float] = (0.36, 0.36, math.pi),
    ) -> WalkResult:
        """Walk the robot back towards the centre if it is near the edge (see module docstring).

        ``parameters``/``behaviors``: the repertoire built so far (elites, ``duration`` s each).
        """
        s = self.settings
        pose = port.pose()
        if pose is None:
            return WalkResult(False, message="no tracked pose before the trial: not re-centred")
        r0 = s.distance(pose[0], pose[1])
        if r0 <= s.edge_radius:
            return WalkResult(False, start_radius=r0, end_radius=r0)
        thin = f"robot {r0:.2f} m from the centre but the repertoire is too thin to walk back"
        if len(parameters) < s.min_elites:
            return WalkResult(True, 0, False, r0, r0,
                              f"{thin} ({len(parameters)} elites < {s.min_elites})")  # fmt: skip
        repertoire = Repertoire.from_elites(parameters, behaviors, lower=lower, upper=upper,
                                            duration=duration)  # fmt: skip
        navigator = Navigator(repertoire, adapt=False, arena=s.arena, planner=self.planner)
        goal = NavigationGoal(s.centre_x, s.centre_y, s.tolerance, s.max_steps)
        start = Pose2D(*pose)
        try:
            navigator.check_goal(goal, start)
        except GoalError as exc:
            return WalkResult(True, 0, False, r0, r0, f"{thin}: {exc}")
        first = navigator.choose(goal, start)
        gain = min(s.min_progress, 0.25 * r0)
        if first.distance_after > r0 - gain:
            return WalkResult(True, 0, False, r0, r0,
                              f"{thin}: no elite is predicted to bring it {gain:.2f} m closer "
                              f"(best: {first.distance_after:.2f} m from the centre)")  # fmt: skip
        result = run_episode(navigator, _Robot(port), goal)
        final = result.final or start
        r1 = s.distance(final.x, final.y)
        reached = result.status == NavStatus.REACHED
        return WalkResult(True, len(result.steps), reached, r0, r1,
                          f"re-centred {r0:.2f} -> {r1:.2f} m from the centre in "
                          f"{len(result.steps)} steps ({result.message})")  # fmt: skip
