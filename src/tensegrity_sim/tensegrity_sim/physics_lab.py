"""A ROS-free :class:`tensegrity_qd.lab.Lab` over the MuJoCo physics (studies, soak, benchmarks).

Each trial is one :func:`tensegrity_sim.physics.evaluate` call seeded by ``seed + trial_id`` (a
resumed experiment measures exactly what an uninterrupted one would), on a simulated clock that
advances by the trial's duration and by every cooldown; nothing sleeps in real time. The
behavior is the physics' exact one (m, m, rad), every frame tracked; a physics fault (MuJoCo
instability) is reported as a lab fault of that trial, so the runner records it SIM_FAULT.
Bags are not written (``open_recording``/``close_recording`` only count the calls).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tensegrity_qd.core import TrialSpec
from tensegrity_qd.lab import DriveResult, DriveStatus, Measurement
from tensegrity_sim.physics import NoiseModel, PhysicsConfig, TensegrityPhysics, evaluate
from tensegrity_sim.robots import DEFAULT_ROBOT, load_robot

FRAME_RATE = 300.0  # Hz of the simulated QTM stream: the frame count a real trial would have


@dataclass
class PhysicsLab:
    """The simulated robot without ROS: drive = one physics trial, clock = simulated seconds."""

    seed: int = 0
    noise: NoiseModel | None = None  # None: the robot's own noise model
    config: PhysicsConfig | None = None  # None: the robot's
    robot: str = DEFAULT_ROBOT  # a name of tensegrity_sim.robots or a robot .json
    physics: TensegrityPhysics | None = None
    clock: float = 0.0
    opened: list[int] = field(default_factory=list)
    closed: list[tuple[int, int]] = field(default_factory=list)
    _last: tuple[float, float, Measurement, str] | None = None

    def now(self) -> float:
        """Simulated seconds since the lab started."""
        return self.clock

    def sleep(self, seconds: float) -> None:
        """Advance the simulated clock."""
        self.clock += max(0.0, seconds)

    def open_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> None:
        """No bag: remember the trial."""
        self.opened.append(spec.trial_id)

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        """No bag: remember the trial and its status."""
        self.closed.append((spec.trial_id, int(status)))

    def drive(self, spec: TrialSpec) -> DriveResult:
        """Run one physics trial of ``spec``; the clock advances by its duration."""
        on = self.clock
        noise, config = self.noise, self.config
        if self.physics is None and (noise is None or config is None):
            robot = load_robot(self.robot)
            noise = robot.noise if noise is None else noise
            config = robot.config if config is None else config
        out = evaluate(spec.parameters, spec.duration, seed=self.seed + spec.trial_id,
                       noise=noise, config=config, physics=self.physics)  # fmt: skip
        self.clock += spec.duration
        frames = round(spec.duration * FRAME_RATE) + 1
        m = Measurement(ok=out.ok, dx=out.dx, dy=out.dy, dpsi=out.dpsi,
                        tracking_quality=1.0 if out.ok else 0.0, frames=frames if out.ok else 0,
                        first_frame=on, last_frame=self.clock, message=out.message)  # fmt: skip
        self._last = (on, self.clock, m, "" if out.ok else f"physics: {out.message}")
        return DriveResult(DriveStatus.SUCCEEDED, on, self.clock)

    def measure(self, start: float, end: float) -> Measurement:
        """The behavior of the trial that ran between ``start`` and ``end``."""
        if self._last is None or (self._last[0], self._last[1]) != (start, end):
            return Measurement(ok=False, message=f"no trial ran in {start:.3f} .. {end:.3f} s")
        return self._last[2]

    def faults(self, start: float, end: float) -> list[str]:
        """The physics fault of the trial in the window, if any."""
        if self._last is None or not self._last[3] or not start <= self._last[0] <= end:
            return []
        return [self._last[3]]
