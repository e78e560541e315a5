"""What the navigation view draws, ROS-free: target, plan, predicted vs measured steps, path.

The navigator publishes these on ``/viz/navigation`` (visualization_msgs/MarkerArray, the mocap
frame, REP 103) after it planned a step and again after it measured it; the trial recorder
keeps them in the step's bag. Namespaces (one colour each):

* ``nav_target``: the target (sphere) and its tolerance circle; ``nav_arena``: the arena edge;
* ``nav_plan``: the planned sequence from the current pose (predicted poses, line strip);
* ``nav_recorded``: the current step's displacement as the repertoire recorded it (grey arrow);
* ``nav_predicted``: the GP-corrected prediction the planner used (blue arrow);
* ``nav_measured``: what the robot did (green arrow, after the step);
* ``nav_path``: the measured poses of the episode so far; ``nav_label``: a text line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from tensegrity_live.markers import (
    ARROW,
    DELETEALL,
    LINE_STRIP,
    SPHERE,
    TEXT_VIEW_FACING,
    MarkerSpec,
    Rgba,
)

TARGET: Rgba = (0.95, 0.2, 0.6, 1.0)
ARENA: Rgba = (0.6, 0.6, 0.6, 0.6)
PLAN: Rgba = (0.3, 0.8, 1.0, 0.9)
RECORDED: Rgba = (0.6, 0.6, 0.6, 0.9)
PREDICTED: Rgba = (0.25, 0.45, 0.95, 1.0)
MEASURED: Rgba = (0.2, 0.85, 0.3, 1.0)
PATH: Rgba = (1.0, 0.6, 0.1, 1.0)
Z = 0.01  # m above the floor
Pose = tuple[float, float, float]  # x, y (m), yaw (rad)


def circle(x: float, y: float, r: float, n: int = 48) -> list[tuple[float, float, float]]:
    """Closed polygon of a circle on the floor."""
    return [
        (x + r * math.cos(2 * math.pi * k / n), y + r * math.sin(2 * math.pi * k / n), Z)
        for k in range(n + 1)
    ]


def world_end(pose: Pose, step: Sequence[float]) -> tuple[float, float]:
    """End point of a robot-frame displacement (dX, dY) from ``pose``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[0] + c * step[0] - s * step[1], pose[1] + s * step[0] + c * step[1]


@dataclass
class NavigationView:
    """State of the navigation picture of one episode."""

    target: tuple[float, float] = (0.0, 0.0)
    tolerance: float = 0.1
    arena: tuple[float, float, float] = (0.0, 0.0, 1.0)  # centre x, y, radius (m)
    path: list[Pose] = field(default_factory=list)
    plan: list[Pose] = field(default_factory=list)
    pose: Pose | None = None  # at the start of the current step
    recorded: tuple[float, float] | None = None
    predicted: tuple[float, float] | None = None
    measured: tuple[float, float] | None = None
    label: str = ""

    def start(self, target: tuple[float, float], tolerance: float, pose: Pose | None) -> None:
        """A new episode."""
        self.target, self.tolerance = target, tolerance
        self.path = [] if pose is None else [pose]
        self.plan, self.pose = [], pose
        self.recorded = self.predicted = self.measured = None
        self.label = ""

    def planned(self, pose: Pose, plan: Sequence[Pose], recorded: Sequence[float],
                predicted: Sequence[float], label: str) -> None:  # fmt: skip
        """The step about to run: from ``pose``, the planned poses, its two displacements."""
        self.pose = pose
        if not self.path:
            self.path = [pose]
        self.plan = [pose, *plan]
        self.recorded = (float(recorded[0]), float(recorded[1]))
        self.predicted = (float(predicted[0]), float(predicted[1]))
        self.measured = None
        self.label = label

    def stepped(self, measured: Sequence[float], after: Pose, label: str) -> None:
        """The step ran: its measured displacement, the pose after it."""
        self.measured = (float(measured[0]), float(measured[1]))
        self.path.append(after)
        self.label = label

    def markers(self) -> list[MarkerSpec]:
        """The whole picture (a DELETEALL first: each message replaces the previous one)."""
        out = [MarkerSpec("nav", 0, SPHERE, action=DELETEALL)]
        tx, ty = self.target
        out.append(MarkerSpec("nav_target", 0, SPHERE, (tx, ty, Z), scale=(0.04, 0.04, 0.04),
                              colour=TARGET))  # fmt: skip
        out.append(MarkerSpec("nav_target", 1, LINE_STRIP, scale=(0.006, 0.0, 0.0), colour=TARGET,
                              points=circle(tx, ty, self.tolerance)))  # fmt: skip
        cx, cy, r = self.arena
        out.append(MarkerSpec("nav_arena", 0, LINE_STRIP, scale=(0.004, 0.0, 0.0), colour=ARENA,
                              points=circle(cx, cy, r, 96)))  # fmt: skip
        if len(self.plan) >= 2:
            out.append(MarkerSpec("nav_plan", 0, LINE_STRIP, scale=(0.005, 0.0, 0.0), colour=PLAN,
                                  points=[(p[0], p[1], Z) for p in self.plan]))  # fmt: skip
        if len(self.path) >= 2:
            out.append(MarkerSpec("nav_path", 0, LINE_STRIP, scale=(0.008, 0.0, 0.0), colour=PATH,
                                  points=[(p[0], p[1], Z) for p in self.path]))  # fmt: skip
        if self.pose is not None:
            for ns, step, colour in (("nav_recorded", self.recorded, RECORDED),
                                     ("nav_predicted", self.predicted, PREDICTED),
                                     ("nav_measured", self.measured, MEASURED)):  # fmt: skip
                if step is None:
                    continue
                end = world_end(self.pose, step)
                out.append(MarkerSpec(ns, 0, ARROW, scale=(0.012, 0.025, 0.03), colour=colour,
                                      points=[(self.pose[0], self.pose[1], 2 * Z),
                                              (end[0], end[1], 2 * Z)]))  # fmt: skip
        if self.label:
            out.append(MarkerSpec("nav_label", 0, TEXT_VIEW_FACING, (tx, ty, 0.15),
                                  scale=(0.0, 0.0, 0.05), colour=(1.0, 1.0, 1.0, 1.0),
                                  text=self.label))  # fmt: skip
        return out
