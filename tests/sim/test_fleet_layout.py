"""The simulated fleet's layout (ROS-free): names, seeds, places, bad input, the fleet file."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from tensegrity_qd.lab.fleet import load_fleet
from tensegrity_sim.fleet_layout import (
    SINGLE_ADDRESSES,
    SINGLE_BLE_NAMES,
    SINGLE_BODIES,
    fleet_layout,
    main,
    robot_seed,
    write_fleet_file,
)


def test_one_robot_is_todays_lab() -> None:
    (robot,) = fleet_layout(1)
    assert robot.namespace == ""
    assert (robot.bodies, robot.ble_names, robot.addresses) == (
        SINGLE_BODIES, SINGLE_BLE_NAMES, SINGLE_ADDRESSES)  # fmt: skip
    assert robot.centre == (0.0, 0.0)
    assert robot.topic("sim/lockstep/hold") == "/sim/lockstep/hold"
    assert robot_seed(7, 1) == 7


def test_a_fleet_names_every_robot_apart() -> None:
    robots = fleet_layout(3, spacing=2.5)
    assert [r.namespace for r in robots] == ["robot_1", "robot_2", "robot_3"]
    assert robots[1].bodies == ("r2_strut_1", "r2_strut_2", "r2_strut_3")
    assert robots[2].ble_names == ("R3-Strut-1", "R3-Strut-2", "R3-Strut-3")
    assert robots[0].addresses == ("C0:FF:EE:00:01:01", "C0:FF:EE:00:01:02", "C0:FF:EE:00:01:03")
    assert [r.centre for r in robots] == [(0.0, 0.0), (2.5, 0.0), (5.0, 0.0)]
    assert robots[1].topic("/sim/faults") == "/robot_2/sim/faults"
    everything = [n for r in robots for n in (*r.bodies, *r.ble_names, *r.addresses)]
    assert len(set(everything)) == len(everything) == 27
    assert not set(everything) & {*SINGLE_BLE_NAMES, *SINGLE_ADDRESSES}


def test_robot_seeds_differ_and_repeat() -> None:
    seeds = [robot_seed(3, i) for i in range(1, 6)]
    assert seeds[0] == 3 and len(set(seeds)) == 5
    assert seeds == [robot_seed(3, i) for i in range(1, 6)]  # derived, not drawn
    assert all(0 <= s < 2**31 for s in seeds)
    assert robot_seed(4, 2) != seeds[1]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"robots": 0}, "robots must be an integer >= 1, got 0"),
    ({"robots": -2}, "robots must be an integer >= 1"),
    ({"robots": 2, "bodies": ["a", "b", "c"]}, "bodies: robots 2 needs 6 entries"),
    ({"robots": 2, "bodies": ["a", "b", "c", "d", "e", "a"]},
     "QTM body 'a' named twice (robots 1 and 2)"),
    ({"robots": 2, "ble_names": ["s1", "s2", "s3", "s4", "s3", "s6"]},
     "BLE strut name 's3' named twice (robots 1 and 2)"),
    ({"robots": 1, "bodies": ["a", "a", "c"]}, "QTM body 'a' named twice (robot 1)"),
    ({"robots": 1, "ble_names": ["s1", "s2"]}, "ble_names needs exactly 3 entries"),
    ({"robots": 1, "addresses": ["C0:FF:EE:00:00:01", "C0:FF:EE:00:00:02", "nope"]},
     "board address 'NOPE' is not AA:BB:CC:DD:EE:FF"),
    ({"robots": 2, "spacing": 0.0}, "robot_spacing must be > 0 m"),
])  # fmt: skip
def test_bad_layout_is_refused_naming_the_problem(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError) as caught:
        fleet_layout(**kwargs)
    assert message in str(caught.value)


def test_the_fleet_file_is_a_valid_fleet_of_the_labs_names(tmp_path: Path) -> None:
    robots = fleet_layout(2)
    fleet = load_fleet(write_fleet_file(tmp_path / "sub" / "fleet.yaml", robots))
    assert fleet.namespaces == ("/robot_1", "/robot_2")
    for spec, layout in zip(fleet.robots, robots, strict=True):
        assert [s.name for s in spec.struts] == ["strut_1", "strut_2", "strut_3"]
        assert tuple(s.body for s in spec.struts) == layout.bodies
        assert tuple(s.ble_name for s in spec.struts) == layout.ble_names
        assert spec.arena_centre == layout.centre
    # one robot: a fleet of one under robot_1 with today's struts and bodies
    (one,) = load_fleet(write_fleet_file(tmp_path / "one.yaml", fleet_layout(1))).robots
    assert one.namespace == "/robot_1"
    assert [s.ble_name for s in one.struts] == list(SINGLE_BLE_NAMES)


def test_the_command_writes_it_and_refuses_bad_counts(tmp_path: Path) -> None:
    main(["--robots", "4", "-o", str(tmp_path / "f.yaml")])
    data = yaml.safe_load((tmp_path / "f.yaml").read_text())
    assert [r["namespace"] for r in data["robots"]] == [f"robot_{i}" for i in (1, 2, 3, 4)]
    with pytest.raises(SystemExit):
        main(["--robots", "0", "-o", str(tmp_path / "g.yaml")])
    assert not (tmp_path / "g.yaml").exists()
