"""Running experiments: the ROS-free :class:`ExperimentRunner` and the :class:`Lab` port it drives."""

from __future__ import annotations

from tensegrity_qd.lab.fleet_runner import FleetRunner
from tensegrity_qd.lab.port import DriveResult, DriveStatus, Lab, LabStopped, Measurement
from tensegrity_qd.lab.runner import ExperimentRunner, Logger, classify

__all__ = [
    "DriveResult",
    "DriveStatus",
    "ExperimentRunner",
    "FleetRunner",
    "Lab",
    "LabStopped",
    "Logger",
    "Measurement",
    "classify",
]
