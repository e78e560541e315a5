"""Short-horizon planning over the repertoire's elites towards a target, ROS-free.

A behavior ``b = (dX, dY, dPsi)`` is expressed in the robot's frame at the start of the step, so
from the pose ``(x, y, psi)`` (mocap frame, REP 103: m, rad, yaw counter-clockwise from x) elite
``i`` is predicted to end at ``(x, y) + Rz(psi) (dX_i, dY_i)`` with yaw ``psi + dPsi_i``.
:func:`plan` searches sequences of up to ``horizon`` elites with a beam search and returns the
first elite of the best sequence; the navigator executes it, measures the pose again and plans
again (closed loop, as Reset-free Trial and Error does with MCTS).

Cost of a sequence of ``k`` steps: distance left to the target after it, plus ``step_cost`` per
step (fewer steps win when both reach), plus, summed over its steps, ``edge_weight`` times how far
a predicted position lies inside the arena's edge margin (or beyond the edge) and
``uncertainty_weight`` times the predicted positional standard deviation of the step. With
``edge_from_target`` (default) a position is penalised only for lying deeper in the margin than
the target itself: a target near the edge is approached as boldly as one in the middle (with the
whole margin penalised, near-edge targets ended 13-14 cm short of a 10 cm tolerance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Pose2D:
    """Planar pose in the mocap frame: x, y (m) and yaw psi (rad)."""

    x: float
    y: float
    psi: float

    def distance_to(self, x: float, y: float) -> float:
        """Euclidean distance to (x, y), m."""
        return math.hypot(x - self.x, y - self.y)


@dataclass(frozen=True)
class Arena:
    """Circular arena (m) in the mocap frame: the robot must stay inside ``radius`` of the centre."""

    radius: float = 1.0
    centre_x: float = 0.0
    centre_y: float = 0.0
    margin: float = 0.15  # m inside the edge where the planner starts to penalise positions

    def __post_init__(self) -> None:
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"arena radius must be > 0 m, got {self.radius!r}")
        if not (math.isfinite(self.margin) and 0 <= self.margin < self.radius):
            raise ValueError(f"arena margin must be in [0, radius), got {self.margin!r}")

    def radius_of(self, x: FloatArray | float, y: FloatArray | float) -> FloatArray:
        """Distance of points from the centre, m."""
        return np.asarray(np.hypot(np.asarray(x) - self.centre_x, np.asarray(y) - self.centre_y))

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) lies inside the arena."""
        return bool(self.radius_of(x, y) <= self.radius)

    def intrusion(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """How far points lie inside the edge margin or beyond the edge, m (0 in the free zone)."""
        return np.maximum(self.radius_of(x, y) - (self.radius - self.margin), 0.0)


@dataclass(frozen=True)
class PlannerSettings:
    """Beam-search settings (costs in metres)."""

    horizon: int = 2
    beam: int = 24
    step_cost: float = 0.03
    edge_weight: float = 4.0
    uncertainty_weight: float = 0.5
    edge_from_target: bool = True  # no edge penalty up to the target's own depth in the margin

    def __post_init__(self) -> None:
        if not 1 <= self.horizon <= 4:
            raise ValueError(f"horizon must be 1..4 steps, got {self.horizon!r}")
        if self.beam < 1:
            raise ValueError(f"beam must be >= 1, got {self.beam!r}")
        for name in ("step_cost", "edge_weight", "uncertainty_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class Plan:
    """The elite to execute now and the sequence it starts."""

    elite: int  # index into the repertoire
    sequence: tuple[int, ...]
    predicted: tuple[float, float, float]  # behavior of the first step, robot frame (m, m, rad)
    predicted_std: tuple[float, float, float]
    predicted_pose: Pose2D  # pose after the first step, mocap frame
    cost: float  # of the whole sequence, m
    distance_after: float  # predicted distance to the target after the first step, m


def world_step(
    pose_x: FloatArray, pose_y: FloatArray, psi: FloatArray, b: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """End poses of behaviors ``b`` (M, 3) from poses (M,) each: rotate by the current yaw."""
    c, s = np.cos(psi), np.sin(psi)
    x = pose_x + c * b[..., 0] - s * b[..., 1]
    y = pose_y + s * b[..., 0] + c * b[..., 1]
    return x, y, psi + b[..., 2]


def plan(
    pose: Pose2D,
    target: tuple[float, float],
    mean: FloatArray,
    std: FloatArray,
    arena: Arena,
    settings: PlannerSettings = PlannerSettings(),
    scale: float = 1.0,
) -> Plan:
    """Best first elite of a sequence of up to ``settings.horizon`` steps towards ``target``.

    ``mean``/``std`` are the predicted behaviors of the N elites (N, 3); ``scale`` multiplies
    the predicted displacement and yaw change (step duration / repertoire duration).
    """
    n = len(mean)
    if n == 0:
        raise ValueError("cannot plan with an empty repertoire")
    tx, ty = float(target[0]), float(target[1])
    b = np.asarray(mean, dtype=np.float64) * scale
    pos_sd = np.hypot(std[:, 0], std[:, 1]) * scale
    allowance = float(arena.intrusion(np.array(tx), np.array(ty))) if settings.edge_from_target else 0.0
    best_cost = np.full(n, np.inf)
    best_path: list[tuple[int, ...]] = [(i,) for i in range(n)]
    # Frontier: poses, accumulated penalty, the elites of the sequence so far.
    fx = np.array([pose.x])
    fy = np.array([pose.y])
    fpsi = np.array([pose.psi])
    fpen = np.zeros(1)
    fpath = np.zeros((1, 0), dtype=np.int64)
    first_pose: tuple[FloatArray, FloatArray, FloatArray] | None = None
    for depth in range(1, settings.horizon + 1):
        m = len(fx)
        x, y, psi = world_step(fx[:, None], fy[:, None], fpsi[:, None], b[None, :, :])
        pen = (
            fpen[:, None]
            + settings.edge_weight * np.maximum(arena.intrusion(x, y) - allowance, 0.0)
            + settings.uncertainty_weight * pos_sd[None, :]
        )
        cost = np.hypot(x - tx, y - ty) + settings.step_cost * depth + pen
        if depth == 1:
            first_pose = (x[0], y[0], psi[0])
        paths = np.concatenate(
            [np.repeat(fpath, n, axis=0), np.tile(np.arange(n), m)[:, None]], axis=1
        )
        flat_cost = cost.ravel()
        first = paths[:, 0]
        order = np.lexsort((flat_cost, first))
        lead = order[np.r_[True, first[order][1:] != first[order][:-1]]]  # best node per first
        better = lead[flat_cost[lead] < best_cost[first[lead]]]
        for k in better:
            best_cost[first[k]] = flat_cost[k]
            best_path[int(first[k])] = tuple(int(v) for v in paths[k])
        if depth == settings.horizon:
            break
        keep = np.argsort(flat_cost, kind="stable")[: settings.beam]
        fx, fy, fpsi = x.ravel()[keep], y.ravel()[keep], psi.ravel()[keep]
        fpen, fpath = pen.ravel()[keep], paths[keep]
    assert first_pose is not None
    elite = int(np.argmin(best_cost))
    sequence = best_path[elite]
    ex, ey, epsi = (float(v[elite]) for v in first_pose)
    return Plan(
        elite=elite,
        sequence=sequence,
        predicted=(float(b[elite, 0]), float(b[elite, 1]), float(b[elite, 2])),
        predicted_std=tuple(float(v) * scale for v in std[elite]),  # type: ignore[arg-type]
        predicted_pose=Pose2D(ex, ey, epsi),
        cost=float(best_cost[elite]),
        distance_after=math.hypot(ex - tx, ey - ty),
    )


def steps_lower_bound(distance: float, tolerance: float, max_step: float) -> int:
    """Fewest steps that can cover ``distance`` to within ``tolerance`` (straight line)."""
    if max_step <= 0:
        return 0 if distance <= tolerance else 10**9
    return max(0, math.ceil((distance - tolerance) / max_step - 1e-9))


def sequence_poses(
    pose: Pose2D, sequence: tuple[int, ...], mean: FloatArray, scale: float = 1.0
) -> list[Pose2D]:
    """Predicted poses after each step of ``sequence`` (elite indices) from ``pose``."""
    out = []
    x, y, psi = np.array(pose.x), np.array(pose.y), np.array(pose.psi)
    for elite in sequence:
        x, y, psi = world_step(x, y, psi, np.asarray(mean[elite], dtype=np.float64) * scale)
        out.append(Pose2D(float(x), float(y), float(psi)))
    return out
