"""The ``Lab`` port: what the experiment runner needs from a robot lab (real, simulated, physics).

The planner node implements it over the ROS graph (drive action, behavior service, recorder
service, ROS clock); :class:`tensegrity_sim.physics_lab.PhysicsLab` implements it over the MuJoCo
physics without ROS; unit tests implement it with a scripted fake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any, Protocol

from tensegrity_qd.core import TrialSpec

#: lab components by the node that implements each in the ROS graph (abort causes name them)
COMPONENTS = {
    "motor_driver": "driver",
    "qtm_bridge": "mocap bridge",
    "behavior_descriptor": "descriptor",
    "trial_recorder": "recorder",
    "sim_lab": "simulated lab",
    "map_elites": "planner",
}
PLANNER_INTERRUPTED = "planner interrupted (SIGINT/SIGTERM; every other part was up)"


class LabStopped(Exception):
    """The lab stopped while busy; the runner records the trial aborted with ``cause``.

    ``cause`` names the component that failed and why ("driver: motor_driver exited, killed by
    SIGKILL"), or the planner's own interruption (:data:`PLANNER_INTERRUPTED`).
    """

    def __init__(self, cause: str = PLANNER_INTERRUPTED) -> None:
        super().__init__(cause)
        self.cause = cause


class DriveStatus(IntEnum):
    """How a drive ended (values of tensegrity_msgs/DriveMotors.Result.STATUS_*)."""

    SUCCEEDED = 0
    CANCELED = 1
    DRIVER_FAULT = 2
    REJECTED = 3


@dataclass(frozen=True)
class DriveResult:
    """The driver's report of one drive: status and the actual on/off stamps (lab clock, s)."""

    status: DriveStatus
    motors_on: float = math.nan
    motors_off: float = math.nan
    message: str = ""


@dataclass(frozen=True)
class Measurement:
    """The behavior descriptor's answer for a window (m, m, rad; first/last frame used, s)."""

    ok: bool
    dx: float = 0.0
    dy: float = 0.0
    dpsi: float = 0.0
    tracking_quality: float = 0.0
    frames: int = 0
    first_frame: float = math.nan
    last_frame: float = math.nan
    message: str = ""
    dropped_frames: int = 0  # mocap frames missing in the window (QTM frame-number gaps)


class Lab(Protocol):
    """A robot lab as the runner sees it. Blocking calls raise :class:`LabStopped` on shutdown."""

    def now(self) -> float:
        """Lab clock, seconds (the ROS clock: sim time under use_sim_time)."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` on the lab clock."""
        ...

    def open_recording(
        self, spec: TrialSpec, path: Path, metadata: dict[str, str]
    ) -> float | None:
        """Start the trial's bag at ``path`` (may wait for the previous bag to close).

        Returns the lab-clock stamp of the first mocap frame the bag holds when the recorder
        names it (None: unknown): the behavior window starts there at the earliest.
        """
        ...

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        """Close the trial's bag with its status and abort cause (may return before it closes)."""
        ...

    def drive(self, spec: TrialSpec) -> DriveResult:
        """Run the motors at ``spec.parameters`` for ``spec.duration`` s, then stop them."""
        ...

    def measure(self, start: float, end: float) -> Measurement:
        """Behavior of the robot between two lab-clock stamps."""
        ...

    def faults(self, start: float, end: float) -> list[str]:
        """Faults the lab reported in a window (the simulated lab's injected ones)."""
        ...


class PoseLab(Protocol):
    """A lab that tracks the robot's pose (the graph's mocap; re-centring needs it)."""

    def pose_at(self, t: float) -> tuple[float, float, float] | None:
        """(x, y, yaw) of the first fully tracked mocap frame stamped at or after ``t``.

        Waits for it (lab clock); None when none comes (tracking lost).
        """
        ...


class Recentring(Protocol):
    """Walks the robot back from the arena's edge (:class:`tensegrity_nav.recentre.Recentring`)."""

    def walk_back(
        self,
        port: Any,
        parameters: list[tuple[int, int, int]],
        behaviors: list[tuple[float, float, float]],
        duration: float,
        lower: tuple[float, ...],
        upper: tuple[float, ...],
    ) -> Any:
        """Walk back through ``port`` (pose(), step()) if near the edge; a result with .message."""
        ...
