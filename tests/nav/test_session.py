"""A run's goals and damage (make navigate, navigate.launch.py), ROS-free."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tensegrity_nav.episode import Navigator
from tensegrity_nav.repertoire import load_repertoire
from tensegrity_nav.session import (
    SessionError,
    check_goals,
    parse_damage,
    parse_goal,
    random_goals,
)

FIXTURE = Path(__file__).parent / "fixtures" / "repertoire"
SHIPPED = Path(__file__).resolve().parents[2] / "src" / "tensegrity_nav" / "repertoire"


@pytest.fixture(scope="module")
def navigator() -> Navigator:
    return Navigator(load_repertoire(FIXTURE))


def test_the_shipped_default_repertoire_is_the_test_fixture() -> None:
    assert (SHIPPED / "checkpoint.json").read_bytes() == (FIXTURE / "checkpoint.json").read_bytes()


def test_the_fixture_repertoire_is_the_default_robots() -> None:
    """Its trials re-run on the default robot give the recorded behaviors (bench_navigation.py
    --make-fixture: trial k is evaluate(p, 10 s, seed=k) on the robot's own noise)."""
    import json

    from tensegrity_sim.physics import TensegrityPhysics, evaluate
    from tensegrity_sim.robots import DEFAULT_ROBOT, load_robot

    robot = load_robot(DEFAULT_ROBOT)
    physics = TensegrityPhysics(robot.config, robot.noise, 0)
    records = json.loads((FIXTURE / "checkpoint.json").read_text())["records"]
    ok = [r for r in records if r["status"] == 0][:3]
    assert len(ok) == 3
    for r in ok:
        o = evaluate(tuple(r["parameters"]), r["duration"], seed=r["trial_id"], physics=physics)
        assert (o.dx, o.dy, o.dpsi) == pytest.approx((r["dx"], r["dy"], r["dpsi"]), abs=1e-9), r


def test_goals_parse_and_bad_ones_name_the_problem() -> None:
    assert parse_goal("0.3,-0.2") == (0.3, -0.2)
    for text, why in [("0.3", "expected x,y"), ("a,b", "numbers expected"),
                      ("nan,0", "finite"), ("1,2,3", "expected x,y")]:  # fmt: skip
        with pytest.raises(SessionError, match=why):
            parse_goal(text)


def test_goal_checks_are_the_navigators_from_the_expected_start(navigator: Navigator) -> None:
    check_goals(navigator, [(0.3, 0.1), (0.2, 0.4)], 0.1, 10)
    with pytest.raises(SessionError, match=r"goal 2 \(1.5, 0\): .*outside the arena"):
        check_goals(navigator, [(0.3, 0.1), (1.5, 0.0)], 0.1, 10)
    # 0.9 m in 2 steps of at most ~0.38 m: out of reach (from the start pose at the origin)
    with pytest.raises(SessionError, match=r"goal 1 .*out of reach in 2 steps"):
        check_goals(navigator, [(0.9, 0.0)], 0.1, 2)
    # the second goal is checked from the first target, not from the origin
    with pytest.raises(SessionError, match=r"goal 2 .*out of reach"):
        check_goals(navigator, [(0.7, 0.0), (-0.7, 0.0)], 0.1, 2)
    with pytest.raises(SessionError, match="no goals"):
        check_goals(navigator, [], 0.1, 10)


def test_damage_specs_agree_with_the_simulated_robots_ranges() -> None:
    from tensegrity_sim.physics import Damage

    spec = parse_damage(["motor_gains=1,0.5,1", "floor_friction=0.6"], 1)
    assert spec.parameters() == {"motor_gains": [1.0, 0.5, 1.0], "floor_friction": 0.6}
    assert spec.before_goal == 1 and not spec.empty
    assert spec.describe() == "motor_gains=1,0.5,1 floor_friction=0.6"
    Damage(spec.motor_gains or (1.0, 1.0, 1.0), spec.floor_friction or 1.0)  # accepted there too
    assert parse_damage([], 0).empty
    for items, why in [(["speed=3"], "KEY one of motor_gains, floor_friction"),
                       (["motor_gains"], "KEY=VALUE"),
                       (["motor_gains=1,1"], "needs 3 values"),
                       (["motor_gains=1,1.5,1"], r"motor_gains\[1\] must be a fraction"),
                       (["floor_friction=9"], "floor_friction must be a factor in 0.05..5"),
                       (["floor_friction=x"], "numbers expected")]:  # fmt: skip
        with pytest.raises(SessionError, match=why):
            parse_damage(items, 0)
    for gains, friction in [((1.0, 1.5, 1.0), 1.0), ((1.0, 1.0, 1.0), 9.0)]:
        with pytest.raises(ValueError):  # the simulator refuses what parse_damage refuses
            Damage(gains, friction)


def test_random_goals_are_reachable_inside_the_arena_and_seeded(navigator: Navigator) -> None:
    goals = random_goals(8, 3, navigator)
    assert goals == random_goals(8, 3, navigator) != random_goals(8, 4, navigator)
    x, y = 0.0, 0.0
    for gx, gy in goals:
        assert 0.3 - 1e-3 <= math.hypot(gx - x, gy - y) <= 0.6 + 1e-3
        assert math.hypot(gx, gy) <= navigator.arena.radius - navigator.arena.margin - 0.1 + 1e-3
        x, y = gx, gy
    check_goals(navigator, goals, 0.1, 10)
