"""Snapshots of the simulated lab at each drive's end, so a resumed experiment continues exactly.

A sim-only artifact (a real lab has nothing to restore: its robot simply stays where it stopped).
In deterministic mode the lab writes one JSON file per drive that reached its end, into
``<experiment>/sim_state/end_<frame>.json``: the physics (:meth:`TensegrityPhysics.get_state`:
MuJoCo state, noise draws, every generator), the QTM server's generator, the lab loop's schedule
(frames to the next scheduled start, rest, owed physics steps, how long the robot has been
quiet), the lab assistant's reset count, and the frame phase the physics' step pattern and the
divided mocap streams depend on. A resumed lab (``resume_after``: the motors-off time of the last
drive the checkpoint records) loads the matching file and applies it when the planner's schedule
begins, on a frame of the same phase, instead of putting the robot back at its start pose: the
trials after the resume are those of an uninterrupted run, to the bit. ROS-free.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

SCHEMA = "tensegrity_qd/sim_lab_state/1"
FILE = re.compile(r"^end_(\d{10})\.json$")


@dataclass
class LabSnapshot:
    """The lab at the top of its loop on the first frame after a drive's end (motors off)."""

    end_time: float  # lab s of the drive's end (its motors-off stamp)
    frame: int  # lab frame number the snapshot was taken at
    frequency: float  # camera frames per s
    phase_period: int  # frames: the pattern of physics steps and streamed frames repeats so
    owed: int  # physics steps owed (not taken yet)
    applied: list[int]  # motor commands the physics runs
    quiet_frames: int | None  # frames the motors have been off (None: running)
    rest: float  # the planner's rest between drives (s)
    start_in: int | None  # frames to the next scheduled drive start (None: none)
    seed: int
    reset_seed: int  # seed of the lab assistant's last reset
    interventions: int  # lab assistant resets so far
    qtm_rng: dict[str, Any]
    physics: dict[str, Any]
    schema: str = SCHEMA

    @property
    def phase(self) -> int:
        """The frame's place in the repeating pattern."""
        return self.frame % self.phase_period


def phase_period(frequency: float, timestep: float, divisors: tuple[int, ...]) -> int:
    """Frames after which the physics' steps per frame and every divided stream repeat.

    The lab steps ``round((n + 1) / f / dt) - round(n / f / dt)`` times into frame ``n + 1``
    (1/300 s frames of 2 ms steps: 2, 2, 1, ...): its period is the denominator of ``1/(f dt)``.
    """
    ratio = Fraction(1.0 / (frequency * timestep)).limit_denominator(10_000)
    period = ratio.denominator
    for d in divisors:
        period = math.lcm(period, max(1, int(d)))
    return period


def snapshot_path(state_dir: Path, frame: int) -> Path:
    """The file of the snapshot taken at ``frame``."""
    return state_dir / f"end_{frame:010d}.json"


def save(state_dir: Path, snapshot: LabSnapshot, keep: int = 10) -> Path:
    """Write ``snapshot`` atomically; keep only the newest ``keep`` files (0: all)."""
    state_dir.mkdir(parents=True, exist_ok=True)
    path = snapshot_path(state_dir, snapshot.frame)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(asdict(snapshot)))
    os.replace(tmp, path)
    if keep > 0:
        for old in sorted(frames(state_dir))[:-keep]:
            snapshot_path(state_dir, old).unlink(missing_ok=True)
    return path


def frames(state_dir: Path) -> list[int]:
    """Frame numbers of the snapshots in ``state_dir``."""
    if not state_dir.is_dir():
        return []
    return [int(m.group(1)) for p in state_dir.iterdir() if (m := FILE.match(p.name))]


def load(path: Path) -> LabSnapshot:
    """Read a snapshot (ValueError names a file that is not one)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read the lab snapshot {path}: {exc}") from exc
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise ValueError(f"{path} is not a simulated-lab snapshot ({SCHEMA})")
    try:
        return LabSnapshot(**data)
    except TypeError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def find(state_dir: Path, end_time: float) -> LabSnapshot:
    """The snapshot of the drive that ended at ``end_time`` (lab s); FileNotFoundError if none.

    The newest one within half a frame of it (a later run on the same folder continues the lab
    clock, so times do not repeat).
    """
    for frame in sorted(frames(state_dir), reverse=True):
        path = snapshot_path(state_dir, frame)
        try:
            snapshot = load(path)
        except ValueError:
            continue
        if abs(snapshot.end_time - end_time) <= 0.5 / snapshot.frequency:
            return snapshot
    raise FileNotFoundError(
        f"no simulated-lab snapshot of the drive that ended at t={end_time:.3f} s in {state_dir}"
    )
