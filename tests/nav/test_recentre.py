"""Re-centring without ROS: the policy over the navigator core, and the runner recording its steps."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tensegrity_nav.recentre import Recentring, RecentringSettings
from tensegrity_qd.analysis.audit import recentring_note
from tensegrity_qd.core import STATUS_OK, ExperimentConfig, TrialSpec, archives_from_records
from tensegrity_qd.lab import DriveResult, DriveStatus, ExperimentRunner, Measurement

# eight elites: a step of 0.2 m in each of eight directions (robot frame), no turn
RING = [(0.2 * math.cos(k * math.pi / 4), 0.2 * math.sin(k * math.pi / 4), 0.0) for k in range(8)]
PARAMS = [(10 * k + 1, 2, 3) for k in range(8)]


@dataclass
class PlanarRobot:
    """A robot that moves exactly as its step's behavior says, rotated by its yaw."""

    x: float
    y: float
    psi: float = 0.0
    table: dict[tuple[int, int, int], tuple[float, float, float]] = field(default_factory=dict)
    steps: list[tuple[int, int, int]] = field(default_factory=list)
    fail: str = ""

    def move(self, b: tuple[float, float, float]) -> None:
        c, s = math.cos(self.psi), math.sin(self.psi)
        self.x, self.y = self.x + c * b[0] - s * b[1], self.y + s * b[0] + c * b[1]
        self.psi += b[2]

    def pose(self) -> tuple[float, float, float] | None:
        return (self.x, self.y, self.psi)

    def step(self, parameters: tuple[int, int, int], duration: float) -> Any:
        self.steps.append(parameters)
        if self.fail:
            return self.fail
        b = self.table[parameters]
        self.move(b)
        return b


def test_far_from_the_edge_nothing_moves() -> None:
    robot = PlanarRobot(0.3, -0.4, table=dict(zip(PARAMS, RING, strict=True)))
    result = Recentring().walk_back(robot, PARAMS, RING, 10.0)
    assert not result.needed and robot.steps == [] and result.start_radius == pytest.approx(0.5)


def test_near_the_edge_it_walks_back_within_the_tolerance() -> None:
    robot = PlanarRobot(0.62, -0.55, psi=1.0, table=dict(zip(PARAMS, RING, strict=True)))
    result = Recentring().walk_back(robot, PARAMS, RING, 10.0)
    assert result.needed and result.reached, result
    assert 2 <= result.steps <= 6 and len(robot.steps) == result.steps
    assert math.hypot(robot.x, robot.y) <= 0.25 and result.end_radius <= 0.25
    assert "re-centred" in result.message


@pytest.mark.parametrize(
    ("params", "behaviors", "why"),
    [
        (PARAMS[:3], RING[:3], "3 elites < 5"),
        # every elite moves away from the centre (the robot faces away, all steps go forwards)
        ([(1, 1, k) for k in range(6)], [(0.2, 0.01 * k, 0.0) for k in range(6)],
         "no elite is predicted"),
        # the centre is out of reach in 6 steps of 3 cm
        ([(1, 1, k) for k in range(6)], [(0.03 * math.cos(k), 0.03 * math.sin(k), 0.0)
                                         for k in range(6)], "out of reach"),
    ],
)  # fmt: skip
def test_too_thin_to_walk_back_nothing_moves(
    params: list[tuple[int, int, int]], behaviors: list[tuple[float, float, float]], why: str
) -> None:
    robot = PlanarRobot(0.8, 0.0, table=dict(zip(params, behaviors, strict=True)))
    result = Recentring().walk_back(robot, params, behaviors, 10.0)
    assert result.needed and result.steps == 0 and robot.steps == []
    assert "too thin" in result.message and why in result.message, result.message


def test_a_failed_step_ends_the_walk() -> None:
    robot = PlanarRobot(0.8, 0.0, table=dict(zip(PARAMS, RING, strict=True)),
                        fail="tracking lost: occluded")  # fmt: skip
    result = Recentring().walk_back(robot, PARAMS, RING, 10.0)
    assert result.steps == 0 and len(robot.steps) == 1 and not result.reached
    assert "tracking lost" in result.message


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [({"edge_radius": 1.0}, "recentre_radius"), ({"tolerance": 0.8}, "recentre_tolerance"),
     ({"max_steps": 0}, "recentre_max_steps"), ({"min_elites": 0}, "recentre_min_elites"),
     ({"arena_radius": -1.0}, "arena_radius")],
)  # fmt: skip
def test_bad_settings_are_refused_by_name(kwargs: dict[str, Any], text: str) -> None:
    with pytest.raises(ValueError, match=text):
        RecentringSettings(**kwargs)


# -- through the runner ---------------------------------------------------------------------------
def behavior_of(p: tuple[int, int, int]) -> tuple[float, float, float]:
    """Toy robot: every parameter set moves 0.15..0.3 m in its own direction."""
    angle = (p[0] * 7 + p[1] * 13 + p[2] * 3) % 360
    size = 0.15 + (p[0] % 16) / 100
    return (size * math.cos(math.radians(angle)), size * math.sin(math.radians(angle)),
            ((p[2] % 60) - 30) / 180 * math.pi)  # fmt: skip


@dataclass
class PosedLab:
    """A fake lab whose robot keeps its pose from drive to drive (pose_at: the current pose)."""

    robot: PlanarRobot
    clock: float = 0.0
    opened: list[tuple[int, str, dict[str, str]]] = field(default_factory=list)
    closed: list[tuple[int, int]] = field(default_factory=list)
    drives: list[tuple[str, tuple[int, int, int]]] = field(default_factory=list)
    radii: list[float] = field(default_factory=list)  # before every drive

    def now(self) -> float:
        return self.clock

    def sleep(self, seconds: float) -> None:
        self.clock += seconds

    def open_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> None:
        self.opened.append((spec.trial_id, str(path), metadata))

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        self.closed.append((spec.trial_id, int(status)))

    def drive(self, spec: TrialSpec) -> DriveResult:
        self.drives.append((spec.phase, spec.parameters))
        self.radii.append(math.hypot(self.robot.x, self.robot.y))
        on = self.clock
        self.clock += spec.duration
        self._b = behavior_of(spec.parameters)
        self.robot.move(self._b)
        return DriveResult(DriveStatus.SUCCEEDED, on, self.clock)

    def measure(self, start: float, end: float) -> Measurement:
        dx, dy, dpsi = self._b
        return Measurement(True, dx, dy, dpsi, 1.0, 100, start, end)

    def faults(self, start: float, end: float) -> list[str]:
        return []

    def pose_at(self, t: float) -> tuple[float, float, float] | None:
        return self.robot.pose()


def run(tmp_path: Path, recentre: bool) -> tuple[ExperimentRunner, PosedLab]:
    lab = PosedLab(PlanarRobot(0.0, 0.0))
    config = ExperimentConfig(protocol="paper", n_shared=10, n_arm=15, duration=10.0,
                              cooldown=2.0, seed=3, threshold=0)  # fmt: skip
    runner = ExperimentRunner(lab, config, tmp_path / ("on" if recentre else "off"), "exp",
                              report=False, recentring=Recentring() if recentre else None)  # fmt: skip
    assert runner.run()
    return runner, lab


def test_the_runner_records_recentring_steps_that_are_not_trials(tmp_path: Path) -> None:
    runner, lab = run(tmp_path, recentre=True)
    exp = runner.experiment
    steps = [line for line in (runner.folder.path / "recentre.jsonl").read_text().splitlines()]
    walked = [json.loads(s) for s in steps]
    assert walked and len(walked) == sum(1 for phase, _ in lab.drives if phase == "recentre")
    # not trials: no budget slot, no record, no archive update (the archives are the trials')
    assert len(exp.records) == exp.total_slots == 40
    assert all(r.phase != "recentre" for r in exp.records)
    rebuilt = archives_from_records(exp.records, exp.config.grid, exp.config.protocol)
    for arm, archive in exp.archives.items():
        assert sorted((e.bin, e.trial_id) for e in archive.elites()) == sorted(
            (e.bin, e.trial_id) for e in rebuilt[arm].elites())
    # their own bags, marked, each closed with its status; trial bags are untouched
    recentre_bags = [(i, path, m) for i, path, m in lab.opened if m.get("phase") == "recentre"]
    assert len(recentre_bags) == len(walked)
    assert all("/recentre/step_" in path and m["kind"] == "recentre" for _, path, m in recentre_bags)
    assert [m["before_trial"] for _, _, m in recentre_bags] == [str(w["before_trial"]) for w in walked]
    assert all(line["status"] == STATUS_OK for line in walked)
    # every walk started beyond the edge radius; no trial started beyond the arena
    trial_radii = [r for (phase, _), r in zip(lab.drives, lab.radii, strict=True) if phase != "recentre"]
    assert max(trial_radii) <= 1.0, trial_radii
    note = recentring_note(walked, exp.records)
    share = 100 * len(walked) / (len(walked) + len(exp.records))
    assert f"{len(walked)} steps" in note and f"{share:.1f} %" in note, note


def test_off_the_robot_wanders_beyond_the_edge(tmp_path: Path) -> None:
    runner, lab = run(tmp_path, recentre=False)
    assert not (runner.folder.path / "recentre.jsonl").exists()
    assert all(phase != "recentre" for phase, _ in lab.drives)
    assert max(lab.radii) > 1.0  # the toy robot leaves the arena without re-centring
    assert "none recorded" in recentring_note(None, runner.experiment.records)
