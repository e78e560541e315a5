"""The :class:`~tensegrity_nav.episode.Robot` port on the simulated robot's physics, ROS-free.

Reset-free like the lab: the robot stays where each step left it. A step runs the motors for the
step's duration, stops them, measures the behavior exactly as the descriptor defines it (centroid
of the 3 tracked struts, yaw of the reference strut ``strut_1``, robot frame at the step's start)
and lets the robot settle for ``cooldown`` seconds. Needs the ``tensegrity_sim`` package.
"""

from __future__ import annotations

import math

from tensegrity_nav.episode import NavStatus, StepOutcome
from tensegrity_nav.planning import Pose2D
from tensegrity_sim.physics import PhysicsFault, TensegrityPhysics


class PhysicsRobot:
    """Navigation port over one :class:`TensegrityPhysics` (ground-truth tracking)."""

    def __init__(self, physics: TensegrityPhysics, cooldown: float = 2.0) -> None:
        self.physics = physics
        self.cooldown = cooldown
        self.steps = 0

    def pose(self) -> Pose2D | None:
        """Centroid of the tracked struts (m) and reference-strut yaw (rad), mocap frame."""
        centroid, yaw = self.physics.robot_pose()
        return Pose2D(float(centroid[0]), float(centroid[1]), float(yaw))

    def execute(self, step: int, parameters: tuple[int, int, int], duration: float) -> StepOutcome:
        """Run one step; a physics fault ends the episode as a driver fault (motors stopped)."""
        ph = self.physics
        c0, _ = ph.robot_pose()
        psi0 = ph.unwrapped_yaw
        t0 = ph.time
        try:
            ph.set_speeds(parameters)
            ph.step(duration)
            ph.set_speeds((0, 0, 0))
            c1, _ = ph.robot_pose()
            psi1 = ph.unwrapped_yaw
            t1 = ph.time
            ph.step(self.cooldown)
        except PhysicsFault as exc:
            ph.set_speeds((0, 0, 0))
            return StepOutcome(NavStatus.DRIVER_FAULT, message=f"physics fault: {exc}")
        self.steps += 1
        c, s = math.cos(psi0), math.sin(psi0)
        ddx, ddy = float(c1[0] - c0[0]), float(c1[1] - c0[1])
        dpsi = math.remainder(psi1 - psi0, 2.0 * math.pi)
        return StepOutcome(
            None, (c * ddx + s * ddy, -s * ddx + c * ddy, dpsi), motors_on=t0, motors_off=t1
        )
