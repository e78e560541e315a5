"""Named robots: v1 stays bit-identical, robot files are validated, new physics terms act."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from tensegrity_sim.physics import (
    NoiseModel,
    PhysicsConfig,
    TensegrityPhysics,
    evaluate,
    speed_to_hz,
)
from tensegrity_sim.robots import (
    BUILTIN,
    DEFAULT_ROBOT,
    PARAMETERS,
    Robot,
    build,
    load_robot,
    robot_from_dict,
    robot_names,
    robot_to_dict,
)


def test_v1_is_the_code_defaults_bit_identical() -> None:
    r = load_robot(BUILTIN)
    assert r.config == PhysicsConfig() and r.noise == NoiseModel()
    # an empty parameter set and v1's own values rebuild exactly the same config
    assert build({}) == (PhysicsConfig(), NoiseModel())
    assert build(r.parameters()) == (PhysicsConfig(), NoiseModel())
    a = evaluate((200, 90, 160), 1.0, seed=3, config=r.config, noise=r.noise)
    b = evaluate((200, 90, 160), 1.0, seed=3)
    assert (a.dx, a.dy, a.dpsi) == (b.dx, b.dy, b.dpsi)


def test_shipped_robots_load_and_differ_from_v1() -> None:
    names = robot_names()
    assert names[0] == BUILTIN
    for name in names[1:]:
        r = load_robot(name)
        assert r.name == name and r.parameters() != load_robot(BUILTIN).parameters()
        assert r.fit.get("targets"), f"robot {name} has no record of what it was fitted to"


def test_the_default_robot_is_the_calibrated_one_everywhere() -> None:
    """paper2020 is the default of the physics, sim_lab's shipped YAML files and study; v1 by name."""
    import yaml

    from tensegrity_qd.cli import study

    assert DEFAULT_ROBOT == "paper2020" and load_robot().name == DEFAULT_ROBOT
    assert load_robot(BUILTIN).name == BUILTIN  # still selectable by name
    assert study.DEFAULT_ROBOT == DEFAULT_ROBOT == study.StudySettings().robot
    assert study.parser().parse_args(["out"]).robot == DEFAULT_ROBOT
    root = Path(__file__).resolve().parents[2] / "src"
    for yml in (root / "tensegrity_sim/config/sim_lab.yaml", root / "tensegrity_bringup/config/sim_lab.yaml"):
        assert yaml.safe_load(yml.read_text())["sim_lab"]["ros__parameters"]["robot"] == DEFAULT_ROBOT, yml
    # a study folder written before robots had names was run on v1, and resumes as v1
    legacy = study.StudySettings(robot=BUILTIN)
    assert "robot" not in legacy.to_dict() and study.StudySettings.from_mapping(legacy.to_dict()) == legacy


def test_robot_files_are_validated(tmp_path: Path) -> None:
    good = {"format": "tensegrity_sim.robot/1", "name": "lab7", "parameters": {"dead_zone": 150}}
    assert robot_from_dict(good).config.dead_zone == 150
    cases = [
        ({**good, "format": "x"}, "format"),
        ({**good, "name": "7 lab"}, "identifier"),
        ({**good, "parameters": {"dead_zone": 300}}, "physical range"),
        ({**good, "parameters": {"rotor_mass": -1.0}}, "physical range"),
        ({**good, "parameters": {"dead_zone": 150.5}}, "integer"),
        ({**good, "parameters": {"warp_drive": 1}}, "unknown robot parameter"),
        ({**good, "parameters": {"min_hz": 70.0, "max_hz": 40.0}}, "exceeds max_hz"),
        ({**good, "colour": "red"}, "unknown keys"),
    ]
    for d, match in cases:
        with pytest.raises(ValueError, match=match):
            robot_from_dict(d)
    with pytest.raises(ValueError, match="unknown robot 'nope'"):
        load_robot("nope")
    with pytest.raises(ValueError, match="does not exist"):
        load_robot(str(tmp_path / "missing.json"))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read"):
        load_robot(str(bad))
    # round trip through a file
    path = tmp_path / "lab7.json"
    config, noise = build({"dead_zone": 150, "motor_gain_2": 0.8, "pose_jitter_m": 0.01})
    path.write_text(json.dumps(robot_to_dict(Robot("lab7", config, noise))))
    back = load_robot(str(path))
    assert back.config == config and back.noise == noise


def test_speed_curve_gains_and_supply_sag() -> None:
    lin = PhysicsConfig(dead_zone=100, min_hz=20.0, max_hz=60.0)
    curved = dataclasses.replace(lin, speed_curve=2.0)
    assert speed_to_hz(99, curved) == 0.0
    assert speed_to_hz(255, curved) == speed_to_hz(255, lin) == 60.0
    mid = 100 + (255 - 100) // 2
    assert speed_to_hz(mid, curved) < speed_to_hz(mid, lin)
    ph = TensegrityPhysics(dataclasses.replace(lin, motor_gains=(1.0, 0.5, 1.0), supply_sag=0.1),
                           NoiseModel.none())  # fmt: skip
    ph.set_speeds((255, 255, 0))
    w = [abs(float(v)) / (2 * 3.141592653589793) for v in ph.data.ctrl]
    assert w[0] == pytest.approx(60.0 * 0.9) and w[1] == pytest.approx(30.0 * 0.9) and w[2] == 0.0
    for field, value in (("speed_curve", 9.0), ("motor_gains", (1.0, 1.0)), ("supply_sag", 0.9)):
        with pytest.raises(ValueError, match=field):
            dataclasses.replace(lin, **{field: value})


def test_every_parameter_has_a_sane_range() -> None:
    v1 = load_robot(BUILTIN).parameters()
    for name, p in PARAMETERS.items():
        assert p.low < p.high, name
        assert p.low <= v1[name] <= p.high, f"v1's {name} = {v1[name]} outside {p.low}..{p.high}"
