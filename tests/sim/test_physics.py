"""Unit tests of the ROS-free MuJoCo physics of the simulated tensegrity (short trials only)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from tensegrity_sim.model import ModelSpec, tendon_pairs
from tensegrity_sim.physics import (
    NoiseModel,
    PhysicsConfig,
    PhysicsFault,
    TensegrityPhysics,
    check_warnings,
    evaluate,
    speed_to_hz,
)

STRONG = (200, 120, 60)


@pytest.fixture(scope="module")
def physics() -> TensegrityPhysics:
    return TensegrityPhysics()


def test_topology_has_24_tendons_and_4_per_node() -> None:
    pairs = tendon_pairs()
    assert len(pairs) == 24
    counts = np.bincount(np.array(pairs).ravel(), minlength=12)
    assert counts.tolist() == [4] * 12


@pytest.mark.parametrize(
    ("speeds", "fragment"),
    [
        ((1, 2), "exactly 3"),
        ((1, 2, 3, 4), "exactly 3"),
        ((0, 0, 256), "speeds[2] = 256"),
        ((-1, 0, 0), "speeds[0] = -1"),
        ((0, 1.5, 0), "speeds[1] must be an int"),
        ((True, 0, 0), "speeds[0] must be an int"),
        ("abc", "sequence of 3 ints"),
        (7, "sequence of 3 ints"),
    ],
)
def test_bad_speeds_rejected(physics: TensegrityPhysics, speeds: object, fragment: str) -> None:
    before = physics.speeds
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        physics.set_speeds(speeds)  # type: ignore[arg-type]
    assert physics.speeds == before
    with pytest.raises(ValueError):
        evaluate(speeds, 0.1, physics=physics)  # type: ignore[arg-type]


def test_bad_seed_rejected(physics: TensegrityPhysics) -> None:
    with pytest.raises(ValueError, match="seed"):
        physics.reset(-1)


def test_speeds_accept_numpy_ints(physics: TensegrityPhysics) -> None:
    physics.reset(0)
    physics.set_speeds(np.array([10, 100, 255]))
    assert physics.speeds == (10, 100, 255)
    physics.reset(0)
    assert physics.speeds == (0, 0, 0)


def test_command_map_has_dead_zone() -> None:
    cfg = PhysicsConfig()
    assert speed_to_hz(0, cfg) == 0.0
    assert speed_to_hz(cfg.dead_zone - 1, cfg) == 0.0
    assert speed_to_hz(cfg.dead_zone, cfg) == pytest.approx(cfg.min_hz)
    assert speed_to_hz(255, cfg) == pytest.approx(cfg.max_hz)
    assert speed_to_hz(100, cfg) < speed_to_hz(200, cfg)


def test_same_seed_reproduces_bit_for_bit(physics: TensegrityPhysics) -> None:
    a = evaluate(STRONG, 1.5, seed=3, physics=physics)
    evaluate((255, 0, 90), 0.5, seed=8, physics=physics)  # an unrelated trial in between
    b = evaluate(STRONG, 1.5, seed=3, physics=physics)
    c = evaluate(STRONG, 1.5, seed=3, physics=TensegrityPhysics())  # a fresh model
    assert a.ok and b.ok and c.ok
    assert (a.dx, a.dy, a.dpsi) == (b.dx, b.dy, b.dpsi) == (c.dx, c.dy, c.dpsi)
    d = evaluate(STRONG, 1.5, seed=4, physics=physics)
    assert (d.dx, d.dy, d.dpsi) != (a.dx, a.dy, a.dpsi)


def test_no_noise_is_seed_independent(physics: TensegrityPhysics) -> None:
    quiet = NoiseModel.none()
    a = evaluate(STRONG, 0.5, seed=1, noise=quiet, physics=physics)
    b = evaluate(STRONG, 0.5, seed=2, noise=quiet, physics=physics)
    assert (a.dx, a.dy, a.dpsi) == (b.dx, b.dy, b.dpsi)
    assert physics.noise == NoiseModel()  # the trial's noise did not stick


def test_reset_restores_time_and_pose(physics: TensegrityPhysics) -> None:
    physics.noise = NoiseModel.none()
    try:
        physics.reset(0)
        c0, yaw0 = physics.robot_pose()
        physics.set_speeds(STRONG)
        physics.step(0.3)
        assert physics.time == pytest.approx(0.3)
        physics.reset(5)
        assert physics.time == 0.0
        c1, yaw1 = physics.robot_pose()
        assert np.array_equal(c0, c1) and yaw0 == yaw1
    finally:
        physics.noise = NoiseModel()


def test_step_uses_whole_timesteps(physics: TensegrityPhysics) -> None:
    physics.reset(0)
    physics.step(0.01 + 0.2 * physics.timestep)
    assert physics.time == pytest.approx(0.01)
    physics.step(0.4 * physics.timestep)  # remainders add up: 20.6 steps -> 21
    assert physics.time == pytest.approx(0.01 + physics.timestep)
    for _ in range(300):
        physics.step(1.0 / 300.0)
    assert abs(physics.time - (1.01 + 0.6 * physics.timestep)) <= 0.5 * physics.timestep + 1e-12
    with pytest.raises(ValueError, match="seconds"):
        physics.step(-1.0)


def test_zero_and_dead_zone_commands_barely_move(physics: TensegrityPhysics) -> None:
    for p in [(0, 0, 0), (30, 39, 20)]:
        o = evaluate(p, 2.0, seed=1, physics=physics)
        assert o.ok, o.message
        assert math.hypot(o.dx, o.dy) < 0.002, p
        assert abs(o.dpsi) < math.radians(1.0), p


def test_strong_command_moves(physics: TensegrityPhysics) -> None:
    o = evaluate(STRONG, 4.0, seed=0, physics=physics)
    assert o.ok, o.message
    assert o.duration == pytest.approx(4.0)
    assert math.hypot(o.dx, o.dy) > 0.03
    assert -math.pi <= o.dpsi <= math.pi


def test_evaluate_reuses_the_given_model(physics: TensegrityPhysics) -> None:
    model = physics.model
    evaluate((100, 100, 100), 0.2, physics=physics)
    assert physics.model is model
    with pytest.raises(ValueError, match="config"):
        evaluate((0, 0, 0), 0.2, physics=physics, config=PhysicsConfig(max_hz=50.0))
    with pytest.raises(ValueError, match="duration"):
        evaluate((0, 0, 0), 0.0, physics=physics)


def test_warning_counter_raises_physics_fault() -> None:
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    d = mujoco.MjData(m)
    check_warnings(d)  # clean data passes
    d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 1
    with pytest.raises(PhysicsFault, match="mjWARN_BADQACC"):
        check_warnings(d)


def test_instability_raises_and_fails_the_trial(physics: TensegrityPhysics) -> None:
    physics.reset(0)
    physics.data.qvel[0] = np.nan  # MuJoCo would silently reset; we must not
    with pytest.raises(PhysicsFault):
        physics.step(0.01)
    physics.reset(0)
    physics.data.qvel[:3] = 100.0  # a strut flying off at 170 m/s
    with pytest.raises(PhysicsFault, match=r"speed|height"):
        physics.step(0.01)
    # After a fault, reset gives a clean trial again.
    assert evaluate((0, 0, 0), 0.1, physics=physics).ok


def test_too_large_timestep_is_reported_not_garbage() -> None:
    cfg = PhysicsConfig(model=ModelSpec(timestep=0.004, integrator="Euler"))
    try:
        ph = TensegrityPhysics(cfg)
    except PhysicsFault:
        return  # already the settling failed: reported
    o = evaluate((255, 255, 255), 2.0, physics=ph)
    assert not o.ok
    assert o.message


def test_tracked_bodies_are_orthonormal_and_along_struts(physics: TensegrityPhysics) -> None:
    physics.reset(0)
    physics.set_speeds(STRONG)
    physics.step(0.2)
    bodies = physics.tracked_bodies()
    assert [b.name for b in bodies] == ["strut_1", "strut_2", "strut_3"]
    m, d = physics.model, physics.data
    for b in bodies:
        r = b.rotation
        assert r.shape == (3, 3) and b.position.shape == (3,)
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0)
        axis = d.site_xpos[m.site(f"{b.name}_b").id] - d.site_xpos[m.site(f"{b.name}_a").id]
        axis /= np.linalg.norm(axis)
        assert abs(float(np.dot(axis, r[:, 0]))) == pytest.approx(1.0, abs=1e-9)
    centroid, yaw = physics.robot_pose()
    assert np.allclose(centroid, np.mean([b.position for b in bodies], axis=0))
    r1 = bodies[0].rotation
    assert yaw == pytest.approx(math.atan2(r1[1, 0], r1[0, 0]))


def test_tracking_noise_only_affects_measurements() -> None:
    noisy = NoiseModel(tracking_noise_m=0.002, tracking_noise_rad=0.01)
    ph = TensegrityPhysics(noise=noisy)
    ph.reset(2)
    truth, _ = ph.robot_pose()
    a = ph.tracked_bodies()
    b = ph.tracked_bodies()
    assert not np.array_equal(a[0].position, b[0].position)
    assert np.linalg.norm(a[0].position - ph.data.xpos[ph.model.body("strut_1").id]) < 0.02
    assert np.allclose(a[0].rotation.T @ a[0].rotation, np.eye(3), atol=1e-9)
    assert np.array_equal(ph.robot_pose()[0], truth)
    ph.reset(2)
    assert np.array_equal(ph.tracked_bodies()[0].position, a[0].position)  # seeded


def test_noise_model_validation() -> None:
    with pytest.raises(ValueError, match="pose_jitter_m"):
        NoiseModel(pose_jitter_m=-1.0)
    assert NoiseModel.none().is_none
    assert not NoiseModel().is_none
    with pytest.raises(ValueError, match="body_names"):
        PhysicsConfig(body_names=("a", "b"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown body"):
        TensegrityPhysics(PhysicsConfig(body_names=("strut_1", "strut_2", "nope")))


def test_state_round_trip_continues_bit_for_bit() -> None:
    """get_state -> JSON -> set_state on another instance: the same future, to the bit."""
    import json

    noise = NoiseModel(tracking_noise_m=0.001)
    a = TensegrityPhysics(noise=noise, seed=3)
    a.set_speeds((200, 150, 120))
    a.step(1.0)
    a.step(1 / 300)  # mid-pattern, poses as the last step left them
    state = json.loads(json.dumps(a.get_state()))
    b = TensegrityPhysics(noise=noise, seed=99)
    b.set_state(state)

    def future(p: TensegrityPhysics) -> list[object]:
        out: list[object] = [[x.position.tolist() for x in p.tracked_bodies()]]
        p.set_speeds((0, 0, 0))
        for k in range(200):
            p.step(1 / 300)
            if k % 7 == 0:
                out.append([x.position.tolist() for x in p.tracked_bodies()])
        p.set_speeds((100, 250, 90))
        p.step(1.0)
        out += [[x.rotation.tolist() for x in p.tracked_bodies()], p.unwrapped_yaw, p.time]
        p.reset()  # the seed generator continued too
        out.append(p.robot_pose()[0].tolist())
        return out

    assert future(a) == future(b)
    with pytest.raises(ValueError, match="another noise"):
        TensegrityPhysics(seed=1).set_state(state)
