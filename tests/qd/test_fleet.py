"""The fleet file: its checks (a clear error naming the problem) and each robot's parameters."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from tensegrity_qd.lab.fleet import FleetError, fleet_params, load_fleet, params_yaml, parse_fleet


def robot(ns: str, prefix: str, ble: str = "") -> dict[str, Any]:
    """A three-strut robot whose boards and QTM bodies carry ``prefix``."""
    return {"namespace": ns,
            "struts": [{"name": f"strut_{i}", "ble_name": f"{ble or prefix}-Strut-{i}",
                        "body": f"{prefix}_strut_{i}"} for i in (1, 2, 3)]}  # fmt: skip


def two() -> dict[str, Any]:
    return {"robots": [robot("robot_1", "r1"), robot("/robot_2", "r2")]}


def test_a_valid_fleet_parses_in_file_order() -> None:
    fleet = parse_fleet(two())
    assert fleet.namespaces == ("/robot_1", "/robot_2")
    assert [r.name for r in fleet.robots] == ["robot_1", "robot_2"]
    assert [s.body for s in fleet.robots[1].struts] == ["r2_strut_1", "r2_strut_2", "r2_strut_3"]
    assert fleet.robots[0].node("motor_driver") == "/robot_1/motor_driver"


def test_arena_centre_is_optional_per_robot() -> None:
    data = two()
    data["robots"][1]["arena_centre"] = [3, -0.5]
    fleet = parse_fleet(data)
    assert [r.arena_centre for r in fleet.robots] == [(0.0, 0.0), (3.0, -0.5)]


def test_address_wins_and_is_normalised() -> None:
    data = two()
    data["robots"][0]["struts"][2] = {"name": "strut_3", "address": "aa:bb:cc:dd:ee:03",
                                      "body": "r1_strut_3"}  # fmt: skip
    strut = parse_fleet(data).robots[0].struts[2]
    assert (strut.address, strut.ble_name, strut.board) == ("AA:BB:CC:DD:EE:03", "", "AA:BB:CC:DD:EE:03")


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda d: d["robots"][1].update(namespace="robot_1"),
     "robots 1 and 2 both use namespace /robot_1"),
    (lambda d: d["robots"][1]["struts"][0].update(body="r1_strut_2"),
     "QTM body 'r1_strut_2' named twice: /robot_1 strut_2 and /robot_2 strut_1"),
    (lambda d: d["robots"][1]["struts"][2].update(ble_name="r1-Strut-3"),
     "strut BLE name 'r1-Strut-3' named twice: /robot_1 strut_3 and /robot_2 strut_3"),
    (lambda d: [s.update(address="AA:BB:CC:DD:EE:01") for s in (d["robots"][0]["struts"][0],
                                                               d["robots"][1]["struts"][1])],
     "strut address 'AA:BB:CC:DD:EE:01' named twice: /robot_1 strut_1 and /robot_2 strut_2"),
    (lambda d: d["robots"][0]["struts"][1].update(name="strut_1"),
     "robot /robot_1: strut 'strut_1' named twice"),
    (lambda d: d["robots"][0].update(namespace="2robots"), "is not a valid ROS namespace"),
    (lambda d: d["robots"][0].update(namespace=""), "namespace must be a non-empty ROS name"),
    (lambda d: d["robots"][0]["struts"][0].pop("ble_name"), "needs a ble_name or an address"),
    (lambda d: d["robots"][0]["struts"][0].update(address="AA:BB"), "'AA:BB' is not AA:BB:CC"),
    (lambda d: d["robots"][1]["struts"].pop(), "2 struts, but /robot_1 has 3"),
    (lambda d: d["robots"][0].update(color="red"), "unknown key 'color'"),
    (lambda d: d["robots"][0].update(parameters={"motor_driver": {"struts": {}}}),
     "motor_driver.struts: set by the robot's struts list"),
    (lambda d: d["robots"][0].update(parameters={"map_elites": {"seed": 1}}),
     "unknown key 'map_elites'"),
    (lambda d: d.update(robots=[]), "'robots' must be a non-empty list"),
    (lambda d: d["robots"][1].update(arena_centre=[3.0]), "arena_centre must be [x, y] in m"),
    (lambda d: d["robots"][1].update(arena_centre=["a", 0]), "arena_centre must be [x, y] in m"),
])  # fmt: skip
def test_bad_fleet_is_refused_naming_the_problem(mutate: Any, message: str) -> None:
    data = two()
    mutate(data)
    with pytest.raises(FleetError) as caught:
        parse_fleet(data)
    assert message in str(caught.value)


def test_fleet_params_put_each_robot_under_its_namespace() -> None:
    base = {"motor_driver": {"ros__parameters": {"use_sim_time": False, "scan_timeout": 5.0}},
            "qtm_bridge": {"ros__parameters": {"host": "127.0.0.1", "bodies": ["strut_1"]}},
            "behavior_descriptor": {"ros__parameters": {"yaw_reference": "strut_1"}},
            "map_elites": {"ros__parameters": {"seed": 3}}}  # fmt: skip
    data = two()
    data["robots"][1]["parameters"] = {"behavior_descriptor": {"min_tracking_quality": 0.8}}
    before = copy.deepcopy(base)
    params = fleet_params(base, parse_fleet(data))
    assert base == before  # the base is not changed
    assert params["map_elites"] == base["map_elites"]  # the experiment's nodes as they are
    assert "motor_driver" not in params  # only namespaced robot nodes
    driver = params["/robot_2/motor_driver"]["ros__parameters"]
    assert driver["scan_timeout"] == 5.0 and driver["strut_names"] == ["strut_1", "strut_2", "strut_3"]
    assert driver["struts"]["strut_2"] == {"ble_name": "r2-Strut-2", "address": ""}
    bridge = params["/robot_1/qtm_bridge"]["ros__parameters"]
    assert bridge["host"] == "127.0.0.1"
    assert bridge["bodies"] == ["r1_strut_1", "r1_strut_2", "r1_strut_3"]
    assert bridge["rename"] == ["r1_strut_1:strut_1", "r1_strut_2:strut_2", "r1_strut_3:strut_3"]
    assert params["/robot_1/behavior_descriptor"]["ros__parameters"]["bodies"] == [
        "strut_1", "strut_2", "strut_3"]  # fmt: skip
    assert "min_tracking_quality" not in params["/robot_1/behavior_descriptor"]["ros__parameters"]
    assert params["/robot_2/behavior_descriptor"]["ros__parameters"]["min_tracking_quality"] == 0.8
    assert params["/robot_2/trial_recorder"]["ros__parameters"]["service"] == "recorder/trial"


def test_yaw_reference_outside_the_struts_is_refused() -> None:
    base = {"behavior_descriptor": {"ros__parameters": {"yaw_reference": "strut_9"}}}
    with pytest.raises(FleetError, match="yaw_reference 'strut_9' is none of its struts"):
        fleet_params(base, parse_fleet(two()))


def test_load_fleet_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "fleet.yaml"
    path.write_text(yaml.safe_dump(two()))
    assert load_fleet(path).namespaces == ("/robot_1", "/robot_2")
    path.write_text("robots: [{namespace: a}, {namespace: a}]")
    with pytest.raises(FleetError, match=r"fleet file '.*fleet.yaml': robot /a: 'struts'"):
        load_fleet(path)
    with pytest.raises(FleetError, match="cannot read it"):
        load_fleet(tmp_path / "missing.yaml")


def test_params_yaml_has_no_aliases() -> None:
    """rcl's params parser refuses YAML aliases ("Will not support aliasing")."""
    base = {"motor_driver": {"ros__parameters": {}}}
    params = fleet_params(base, parse_fleet(two()))
    shared = ["a"]
    params["x"] = {"ros__parameters": {"p": shared, "q": shared}}
    text = params_yaml(params)
    assert "&" not in text and "*" not in text
    assert yaml.safe_load(text) == params


def test_fleet_command_checks_and_writes_params(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tensegrity_qd.cli.fleet import main

    fleet, base, out = tmp_path / "fleet.yaml", tmp_path / "lab.yaml", tmp_path / "out.yaml"
    fleet.write_text(yaml.safe_dump(two()))
    base.write_text(yaml.safe_dump({"qtm_bridge": {"ros__parameters": {"port": 22223}},
                                    "map_elites": {"ros__parameters": {"seed": 1}}}))  # fmt: skip
    main([str(fleet), "--params", str(base), "-o", str(out)])
    assert "/robot_2: strut_1=r2-Strut-1 (QTM r2_strut_1)" in capsys.readouterr().out
    written = yaml.safe_load(out.read_text())
    assert written["/robot_2/qtm_bridge"]["ros__parameters"]["port"] == 22223
    assert written["map_elites"] == {"ros__parameters": {"seed": 1}}
    bad = two()
    bad["robots"][1]["namespace"] = "robot_1"
    fleet.write_text(yaml.safe_dump(bad))
    with pytest.raises(SystemExit) as stopped:
        main([str(fleet)])
    assert stopped.value.code == 2
    assert "both use namespace /robot_1" in capsys.readouterr().err
