"""Damage of the simulated robot (tensegrity_sim.physics.Damage): weak/dead motors, floor friction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tensegrity_sim.physics import (
    Damage,
    NoiseModel,
    PhysicsConfig,
    TensegrityPhysics,
    evaluate,
    speed_to_hz,
)


@pytest.fixture(scope="module")
def physics() -> TensegrityPhysics:
    return TensegrityPhysics(PhysicsConfig(), NoiseModel.none(), 0)


def test_damage_is_validated() -> None:
    with pytest.raises(ValueError, match=r"motor_gains\[1\] must be a fraction in 0..1"):
        Damage(motor_gains=(1.0, 1.5, 1.0))
    with pytest.raises(ValueError, match="needs 3 values"):
        Damage(motor_gains=(1.0, 1.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="floor_friction"):
        Damage(floor_friction=0.0)
    assert Damage().intact and Damage().describe() == "intact"
    assert Damage((1.0, 0.0, 0.5), 0.6).describe() == (
        "motor 2 at 0.00 (dead), motor 3 at 0.50, floor friction x0.60"
    )


def test_weak_motor_scales_rotor_speed_and_stalls(physics: TensegrityPhysics) -> None:
    cfg = physics.config
    physics.reset(0)
    physics.set_speeds((255, 255, 100))
    full = np.abs(physics.data.ctrl[:3]).copy()
    physics.damage = Damage(motor_gains=(1.0, 0.5, 0.5))  # applied at once, mid-trial
    weak = np.abs(physics.data.ctrl[:3])
    assert weak[0] == pytest.approx(full[0])
    assert weak[1] == pytest.approx(0.5 * full[1])
    # motor 3 at command 100 would spin below the stall frequency at half speed: it stalls
    assert 0.5 * speed_to_hz(100, cfg) < cfg.min_hz and weak[2] == 0.0
    physics.reset(1)  # the damage is the robot's: it survives a reset
    physics.set_speeds((255, 255, 255))
    assert abs(physics.data.ctrl[1]) == pytest.approx(0.5 * 2 * math.pi * cfg.max_hz)
    physics.damage = Damage()


def test_dead_motor_is_the_same_as_a_stopped_one(physics: TensegrityPhysics) -> None:
    physics.damage = Damage(motor_gains=(1.0, 0.0, 1.0))
    try:
        dead = evaluate((200, 220, 180), 2.0, seed=3, physics=physics)
    finally:
        physics.damage = Damage()
    stopped = evaluate((200, 0, 180), 2.0, seed=3, physics=physics)
    intact = evaluate((200, 220, 180), 2.0, seed=3, physics=physics)
    assert (dead.dx, dead.dy, dead.dpsi) == (stopped.dx, stopped.dy, stopped.dpsi)
    assert math.hypot(intact.dx - dead.dx, intact.dy - dead.dy) > 0.005


def test_floor_friction_changes_the_gait(physics: TensegrityPhysics) -> None:
    base = physics.model.geom_friction[:, 0].copy()
    physics.damage = Damage(floor_friction=0.5)
    try:
        struts = [physics.model.geom(f"strut_{k}_geom").id for k in range(1, 7)]
        assert np.allclose(physics.model.geom_friction[struts, 0], 0.5 * base[struts])
        physics.reset(2)  # still applied after a reset
        assert np.allclose(physics.model.geom_friction[struts, 0], 0.5 * base[struts])
        slippery = evaluate((255, 255, 0), 3.0, seed=4, physics=physics)
    finally:
        physics.damage = Damage()
    normal = evaluate((255, 255, 0), 3.0, seed=4, physics=physics)
    assert np.allclose(physics.model.geom_friction[:, 0], base)
    assert slippery.ok and normal.ok
    assert math.hypot(slippery.dx - normal.dx, slippery.dy - normal.dy) > 0.005
