"""One navigation episode, ROS-free: validate the goal, then plan, execute, measure, adapt, repeat.

:class:`Navigator` owns the repertoire, the behavior model (GP correction, or the plain
repertoire when adaptation is off) and the planner. :func:`run_episode` drives it through a
:class:`Robot` port: the ``navigator`` node implements the port with the driver action, the
descriptor service and mocap; the benchmark implements it on the physics. Both run this loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import numpy as np

from tensegrity_nav.adaptation import BehaviorModel, GpSettings
from tensegrity_nav.planning import Arena, Plan, PlannerSettings, Pose2D, plan, steps_lower_bound
from tensegrity_nav.repertoire import Repertoire


class NavStatus(IntEnum):
    """Episode outcome (the values of tensegrity_msgs/action/Navigate's STATUS_* constants)."""

    REACHED = 0
    BUDGET_SPENT = 1
    TRACKING_LOST = 2
    DRIVER_FAULT = 3
    CANCELED = 4
    REJECTED = 5


STATUS_NAMES = {s: s.name.lower().replace("_", " ") for s in NavStatus}


class GoalError(ValueError):
    """The goal is refused before anything moves; the message names the reason."""


@dataclass(frozen=True)
class NavigationGoal:
    """Target (m, mocap frame), tolerance (m), step budget and step duration (s; 0 = repertoire's)."""

    x: float
    y: float
    tolerance: float = 0.10
    max_steps: int = 10
    duration: float = 0.0


@dataclass(frozen=True)
class StepOutcome:
    """What the robot did in one step: ``ok`` and the measured behavior (robot frame at start)."""

    failure: NavStatus | None = None  # None: executed and measured; else why the episode ends
    behavior: tuple[float, float, float] = (0.0, 0.0, 0.0)
    message: str = ""
    motors_on: float = math.nan  # s, the robot's clock
    motors_off: float = math.nan


class Robot(Protocol):
    """Port to the robot: a pose from tracking, and one step of given parameters."""

    def pose(self) -> Pose2D | None:
        """Current measured pose (None: tracking lost)."""
        ...

    def execute(self, step: int, parameters: tuple[int, int, int], duration: float) -> StepOutcome:
        """Run ``parameters`` for ``duration`` s, stop, measure the behavior."""
        ...


@dataclass(frozen=True)
class StepRecord:
    """One executed step of an episode (feedback of the action, a line of the report)."""

    step: int
    elite: int
    parameters: tuple[int, int, int]
    predicted: tuple[float, float, float]
    predicted_std: tuple[float, float, float]
    measured: tuple[float, float, float]
    pose_before: Pose2D
    pose_after: Pose2D
    distance: float  # to the target after the step, m


@dataclass
class EpisodeResult:
    """Outcome of one episode."""

    status: NavStatus
    message: str
    start: Pose2D | None
    final: Pose2D | None
    goal: NavigationGoal
    steps: list[StepRecord] = field(default_factory=list)

    @property
    def final_error(self) -> float:
        """Distance of the last measured pose to the target, m (NaN without a pose)."""
        if self.final is None:
            return math.nan
        return self.final.distance_to(self.goal.x, self.goal.y)


class Navigator:
    """Repertoire + behavior model + planner for a sequence of goals (the model persists)."""

    def __init__(
        self,
        repertoire: Repertoire,
        *,
        adapt: bool = True,
        arena: Arena | None = None,
        planner: PlannerSettings | None = None,
        gp: GpSettings | None = None,
    ) -> None:
        self.repertoire = repertoire
        self.arena = arena or Arena()
        self.planner = planner or PlannerSettings()
        self.model = BehaviorModel(repertoire, adapt=adapt, settings=gp)

    @property
    def adapt(self) -> bool:
        """Whether measured steps correct the predictions."""
        return self.model.adapt

    def scale(self, goal: NavigationGoal) -> float:
        """Prediction scale of a step duration (linear in the duration, first order)."""
        return 1.0 if goal.duration <= 0 else goal.duration / self.repertoire.duration

    def step_duration(self, goal: NavigationGoal) -> float:
        """Seconds per step of ``goal``."""
        return self.repertoire.duration if goal.duration <= 0 else goal.duration

    def check_goal(self, goal: NavigationGoal, start: Pose2D | None) -> None:
        """Raise :class:`GoalError` naming the problem if the goal cannot be attempted."""
        for name in ("x", "y", "tolerance", "duration"):
            v = getattr(goal, name)
            if not math.isfinite(v):
                raise GoalError(f"goal {name} must be finite, got {v!r}")
        if goal.tolerance <= 0:
            raise GoalError(f"tolerance must be > 0 m, got {goal.tolerance!r}")
        if goal.max_steps < 1:
            raise GoalError(f"max_steps must be >= 1, got {goal.max_steps!r}")
        if goal.duration < 0 or goal.duration > 120:
            raise GoalError(
                f"step duration must be 0 (repertoire's) or 0..120 s, got {goal.duration!r}"
            )
        if not self.arena.contains(goal.x, goal.y):
            r = float(self.arena.radius_of(goal.x, goal.y))
            raise GoalError(
                f"target ({goal.x:.3f}, {goal.y:.3f}) m is outside the arena: {r:.3f} m from its "
                f"centre, radius {self.arena.radius:.3f} m"
            )
        if start is None:
            raise GoalError("no tracked pose of the robot: tracking lost before the start")
        distance = start.distance_to(goal.x, goal.y)
        reach = self.repertoire.max_step * self.scale(goal)
        need = steps_lower_bound(distance, goal.tolerance, reach)
        if need > goal.max_steps:
            raise GoalError(
                f"target is {distance:.3f} m away: out of reach in {goal.max_steps} steps (the "
                f"longest elite moves {reach:.3f} m per step, at least {need} steps needed)"
            )

    def choose(self, goal: NavigationGoal, pose: Pose2D) -> Plan:
        """The elite to execute from ``pose``."""
        mean, std = self.model.predict()
        return plan(pose, (goal.x, goal.y), mean, std, self.arena, self.planner, self.scale(goal))

    def observe(
        self, elite: int, measured: tuple[float, float, float], goal: NavigationGoal
    ) -> None:
        """Feed one measured step to the model (scaled back to the repertoire's duration)."""
        s = self.scale(goal)
        self.model.observe(elite, np.asarray(measured) / s)


def run_episode(
    navigator: Navigator,
    robot: Robot,
    goal: NavigationGoal,
    *,
    on_step: Callable[[StepRecord], None] | None = None,
    on_plan: Callable[[int, Pose2D, Plan], None] | None = None,
    canceled: Callable[[], bool] | None = None,
) -> EpisodeResult:
    """Drive ``robot`` to ``goal``; a bad goal gives REJECTED before any step runs.

    ``on_plan(step, pose, plan)`` runs before each step executes, ``on_step(record)`` after it
    was measured; ``canceled()`` is polled before each step.
    """
    start = robot.pose()
    try:
        navigator.check_goal(goal, start)
    except GoalError as exc:
        return EpisodeResult(NavStatus.REJECTED, str(exc), start, start, goal)
    assert start is not None
    result = EpisodeResult(NavStatus.BUDGET_SPENT, "", start, start, goal)
    pose = start
    duration = navigator.step_duration(goal)
    for step in range(goal.max_steps):
        if pose.distance_to(goal.x, goal.y) <= goal.tolerance:
            break
        if canceled is not None and canceled():
            result.status, result.message = NavStatus.CANCELED, "canceled before step"
            return result
        chosen = navigator.choose(goal, pose)
        params = tuple(int(v) for v in navigator.repertoire.parameters[chosen.elite])
        if on_plan is not None:
            on_plan(step, pose, chosen)
        outcome = robot.execute(step, (params[0], params[1], params[2]), duration)
        if outcome.failure is not None:
            result.status, result.message = outcome.failure, outcome.message
            result.final = robot.pose() or pose
            return result
        after = robot.pose()
        if after is None:
            result.status = NavStatus.TRACKING_LOST
            result.message = f"tracking lost after step {step}"
            return result
        navigator.observe(chosen.elite, outcome.behavior, goal)
        record = StepRecord(
            step=step,
            elite=chosen.elite,
            parameters=(params[0], params[1], params[2]),
            predicted=chosen.predicted,
            predicted_std=chosen.predicted_std,
            measured=outcome.behavior,
            pose_before=pose,
            pose_after=after,
            distance=after.distance_to(goal.x, goal.y),
        )
        result.steps.append(record)
        result.final = after
        if on_step is not None:
            on_step(record)
        pose = after
    if pose.distance_to(goal.x, goal.y) <= goal.tolerance:
        result.status = NavStatus.REACHED
        result.message = f"reached in {len(result.steps)} steps"
    else:
        result.status = NavStatus.BUDGET_SPENT
        result.message = (
            f"step budget of {goal.max_steps} spent, {pose.distance_to(goal.x, goal.y):.3f} m left"
        )
    return result
