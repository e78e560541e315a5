"""ROS-free navigation core: repertoire loading, planning, GP adaptation, the episode loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from nav.nav_fakes import KinematicRobot, ring_repertoire

from tensegrity_nav.adaptation import BehaviorModel, GpSettings
from tensegrity_nav.episode import NavigationGoal, Navigator, NavStatus, run_episode
from tensegrity_nav.planning import (
    Arena,
    PlannerSettings,
    Pose2D,
    plan,
    steps_lower_bound,
    world_step,
)
from tensegrity_nav.repertoire import Repertoire, RepertoireError, load_repertoire
from tensegrity_qd.core import STATUS_OK, Experiment, ExperimentConfig, TrialOutcome
from tensegrity_qd.io import save_experiment


# ------------------------------------------------------------------------------ repertoire
def _experiment_folder(tmp_path: Path, trials: int) -> Path:
    """A real experiment checkpoint written by the project's scheduler (paper protocol)."""
    exp = Experiment(ExperimentConfig(protocol="paper", n_shared=4, n_arm=3, seed=3), "t")
    rng = np.random.default_rng(0)
    for _ in range(trials):
        spec = exp.ask()
        assert spec is not None
        if spec.skip:
            exp.tell(exp.skipped_outcome(spec))
            continue
        dx, dy = rng.uniform(-0.3, 0.3, 2)
        exp.tell(TrialOutcome(spec.trial_id, STATUS_OK, float(dx), float(dy), 0.5, 1.0, "", 100))
    folder = tmp_path / "exp"
    folder.mkdir()
    save_experiment(folder / "checkpoint.json", exp)
    return folder


def test_load_repertoire_from_checkpoint(tmp_path: Path) -> None:
    folder = _experiment_folder(tmp_path, 10)
    rep = load_repertoire(folder, "map_elites")
    assert len(rep) >= 1
    assert rep.parameters.shape == (len(rep), 3)
    assert rep.duration == 10.0
    assert rep.lower == (-0.36, -0.36, -math.pi)
    assert np.allclose(rep.behaviors[:, 2], 0.5)
    assert rep.normalised().min() >= 0 and rep.normalised().max() <= 1


def test_load_repertoire_errors(tmp_path: Path) -> None:
    with pytest.raises(RepertoireError, match="does not exist"):
        load_repertoire(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RepertoireError, match=r"no checkpoint\.json"):
        load_repertoire(tmp_path / "empty")
    (tmp_path / "empty" / "checkpoint.json").write_text("{trunc")
    with pytest.raises(RepertoireError, match="corrupt"):
        load_repertoire(tmp_path / "empty")
    folder = _experiment_folder(tmp_path, 10)
    with pytest.raises(RepertoireError, match=r"no arm 'cma'.*\['map_elites', 'random'\]"):
        load_repertoire(folder, "cma")


def test_empty_arm_is_refused(tmp_path: Path) -> None:
    folder = _experiment_folder(tmp_path, 0)
    with pytest.raises(RepertoireError, match="has no elites"):
        load_repertoire(folder, "random")
    with pytest.raises(RepertoireError, match="no elites"):
        Repertoire.from_elites([], [])


# ------------------------------------------------------------------------------ planning
def test_world_step_rotates_by_current_yaw() -> None:
    b = np.array([[0.1, 0.0, 0.3]])
    x, y, psi = world_step(np.array([1.0]), np.array([2.0]), np.array([math.pi / 2]), b)
    assert x[0] == pytest.approx(1.0) and y[0] == pytest.approx(2.1)
    assert psi[0] == pytest.approx(math.pi / 2 + 0.3)


def test_plan_uses_yaw_and_picks_reaching_elite() -> None:
    rep = ring_repertoire()
    zeros = np.zeros_like(rep.behaviors)
    arena = Arena()
    # Target 0.25 m ahead in the world's +y; robot faces +y (yaw pi/2): the elite is "forward".
    p = plan(Pose2D(0, 0, math.pi / 2), (0.0, 0.25), rep.behaviors, zeros, arena)
    assert p.predicted[0] == pytest.approx(0.25) and p.predicted[1] == pytest.approx(0.0, abs=1e-12)
    assert p.distance_after == pytest.approx(0.0, abs=1e-9)
    # Facing +x, the same target needs the elite moving to the robot's left.
    p = plan(Pose2D(0, 0, 0.0), (0.0, 0.25), rep.behaviors, zeros, arena)
    assert p.predicted[1] == pytest.approx(0.25)


def test_horizon_finds_two_step_sequences() -> None:
    rep = ring_repertoire(radii=(0.25,), n_dir=4)  # only 0.25 m moves along the axes
    zeros = np.zeros_like(rep.behaviors)
    target = (0.25, 0.25)
    one = plan(Pose2D(0, 0, 0), target, rep.behaviors, zeros, Arena(), PlannerSettings(horizon=1))
    two = plan(Pose2D(0, 0, 0), target, rep.behaviors, zeros, Arena(), PlannerSettings(horizon=2))
    assert len(two.sequence) == 2 and two.cost < one.cost
    assert two.cost == pytest.approx(2 * PlannerSettings().step_cost, abs=1e-9)


def test_arena_edge_is_avoided_beyond_the_targets_own_depth() -> None:
    rep = Repertoire.from_elites([(1, 1, 1), (2, 2, 2)], [(0.3, 0.0, 0.0), (0.0, 0.26, 0.0)])
    zeros = np.zeros_like(rep.behaviors)
    arena = Arena(radius=1.0, margin=0.2)
    start = Pose2D(0.7, 0.0, 0.0)
    # Target (0.88, 0.05), 8 cm into the margin: +x ends nearest (0.13 m) but at the edge (1, 0).
    assert plan(start, (0.88, 0.05), rep.behaviors, zeros, arena).elite == 1
    # without the edge the +x elite is the better one
    assert plan(start, (0.88, 0.05), rep.behaviors, zeros, Arena(radius=5.0)).elite == 0
    # A target as deep in the margin as the step's end is approached: +x ends 2 cm from it ...
    assert plan(start, (0.98, 0.0), rep.behaviors, zeros, arena).elite == 0
    # ... which the planner penalising the whole margin did not do (it ended short near the edge)
    whole = PlannerSettings(edge_from_target=False)
    assert plan(start, (0.98, 0.0), rep.behaviors, zeros, arena, whole).elite == 1


def test_uncertainty_is_penalised() -> None:
    rep = Repertoire.from_elites([(1, 1, 1), (2, 2, 2)], [(0.2, 0.0, 0.0), (0.21, 0.0, 0.0)])
    std = np.array([[0.0, 0.0, 0.0], [0.2, 0.2, 0.0]])
    p = plan(Pose2D(0, 0, 0), (0.21, 0.0), rep.behaviors, std, Arena())
    assert p.elite == 0


def test_steps_lower_bound() -> None:
    assert steps_lower_bound(0.55, 0.1, 0.3) == 2
    assert steps_lower_bound(0.05, 0.1, 0.3) == 0
    assert steps_lower_bound(0.4, 0.1, 0.3) == 1


# ------------------------------------------------------------------------------ adaptation
def test_gp_learns_the_difference_near_observed_elites() -> None:
    rep = ring_repertoire()
    model = BehaviorModel(rep, adapt=True)
    mean0, std0 = model.predict()
    assert np.array_equal(mean0, rep.behaviors)
    i = 30  # radius 0.25, direction 6 (pointing -x)
    measured = rep.behaviors[i] * 0.4
    for _ in range(3):
        model.observe(i, measured)
    mean, std = model.predict()
    assert np.linalg.norm(mean[i, :2] - measured[:2]) < 0.02
    assert std[i, 0] < 0.5 * std0[i, 0]
    far = 24  # radius 0.25, direction 0 (+x): the opposite corner of descriptor space
    assert np.linalg.norm(mean[far] - rep.behaviors[far]) < 0.01
    model.reset()
    assert np.array_equal(model.predict()[0], rep.behaviors)


def test_gp_off_keeps_the_repertoire() -> None:
    rep = ring_repertoire()
    model = BehaviorModel(rep, adapt=False)
    model.observe(3, (0.0, 0.0, 0.0))
    mean, std = model.predict()
    assert np.array_equal(mean, rep.behaviors) and not std.any()
    with pytest.raises(ValueError, match="3 finite"):
        model.observe(3, (math.nan, 0.0, 0.0))
    with pytest.raises(IndexError):
        model.observe(len(rep), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="length_scale"):
        GpSettings(length_scale=0.0)


def test_gp_wraps_yaw_differences() -> None:
    rep = Repertoire.from_elites([(1, 1, 1)], [(0.1, 0.0, 3.1)])
    model = BehaviorModel(rep, settings=GpSettings(noise_std=(0.01, 0.01, 0.01)))
    for _ in range(5):
        model.observe(0, (0.1, 0.0, -3.1))  # 0.083 rad further, across the +-pi seam
    mean, _ = model.predict()
    assert abs(math.remainder(mean[0, 2] - (-3.1), 2 * math.pi)) < 0.02


# ------------------------------------------------------------------------------ episodes
def test_episode_reaches_target_and_reports_steps() -> None:
    rep = ring_repertoire()
    nav = Navigator(rep, adapt=False)
    robot = KinematicRobot(rep, start=Pose2D(0.0, 0.0, 0.7))
    seen = []
    result = run_episode(nav, robot, NavigationGoal(0.5, -0.3, 0.05, 10), on_step=seen.append)
    assert result.status == NavStatus.REACHED, result.message
    assert result.final_error <= 0.05
    assert len(result.steps) == len(seen) >= steps_lower_bound(math.hypot(0.5, 0.3), 0.05, 0.25)
    assert seen[-1].pose_after == result.final


@pytest.mark.parametrize(
    ("goal", "reason"),
    [
        (NavigationGoal(1.5, 0.0), "outside the arena"),
        (NavigationGoal(0.9, 0.0, 0.1, 2), "out of reach in 2 steps"),
        (NavigationGoal(0.3, 0.0, -1.0), "tolerance"),
        (NavigationGoal(math.nan, 0.0), "finite"),
        (NavigationGoal(0.3, 0.0, 0.1, 0), "max_steps"),
    ],
)
def test_bad_goals_are_rejected_before_anything_moves(goal: NavigationGoal, reason: str) -> None:
    rep = ring_repertoire()
    robot = KinematicRobot(rep)
    result = run_episode(Navigator(rep), robot, goal)
    assert result.status == NavStatus.REJECTED
    assert reason in result.message
    assert robot.executed == []


def test_lost_tracking_at_start_is_rejected() -> None:
    rep = ring_repertoire()
    robot = KinematicRobot(rep)
    robot.current = None
    result = run_episode(Navigator(rep), robot, NavigationGoal(0.3, 0.0))
    assert result.status == NavStatus.REJECTED and "tracking lost" in result.message


def test_cancel_and_driver_fault_end_the_episode() -> None:
    rep = ring_repertoire()
    robot = KinematicRobot(rep)
    calls = iter([False, True])
    result = run_episode(
        Navigator(rep), robot, NavigationGoal(0.6, 0.0), canceled=lambda: next(calls)
    )
    assert result.status == NavStatus.CANCELED and len(robot.executed) == 1
    robot = KinematicRobot(rep, fail_at=1)
    result = run_episode(Navigator(rep), robot, NavigationGoal(0.6, 0.0))
    assert result.status == NavStatus.DRIVER_FAULT and "link dropped" in result.message
    assert len(result.steps) == 1


def test_budget_spent() -> None:
    rep = ring_repertoire()
    robot = KinematicRobot(rep, truth=lambda i, b: (0.0, 0.0, 0.0))  # the robot no longer moves
    result = run_episode(Navigator(rep, adapt=False), robot, NavigationGoal(0.5, 0.0, 0.05, 4))
    assert result.status == NavStatus.BUDGET_SPENT and len(result.steps) == 4
    assert "budget of 4 spent" in result.message


def test_adaptation_recovers_from_damage() -> None:
    """A damaged robot that veers: its forward moves turn by 60 degrees and halve."""
    rep = ring_repertoire(radii=(0.06, 0.12, 0.2), n_dir=16)

    def damaged(i: int, b: np.ndarray) -> tuple[float, float, float]:
        if b[0] > 0.01:  # every elite with a forward component is hurt
            c, s = math.cos(1.0), math.sin(1.0)
            return (0.5 * (c * b[0] - s * b[1]), 0.5 * (s * b[0] + c * b[1]), 0.0)
        return (float(b[0]), float(b[1]), 0.0)

    rng = np.random.default_rng(4)
    targets = [(0.6 * math.cos(a), 0.6 * math.sin(a)) for a in rng.uniform(-1.2, 1.2, 8)]
    reached = {}
    for adapt in (False, True):
        nav = Navigator(rep, adapt=adapt)
        ok = 0
        for tx, ty in targets:
            robot = KinematicRobot(rep, truth=damaged)
            r = run_episode(nav, robot, NavigationGoal(tx, ty, 0.05, 12))
            ok += r.status == NavStatus.REACHED
        reached[adapt] = ok
    assert reached[True] >= 7
    assert reached[True] > reached[False]
