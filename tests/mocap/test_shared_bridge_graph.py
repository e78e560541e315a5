"""The fleet graph's mocap bridge: one shared qtm_bridge (the default) or one per robot.

ROS-free: the params file and the node list ``demo --robots N`` and ``sim_lab.launch.py
robots:=N`` build from the fleet file.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from harness import share


def _base() -> dict:
    return dict(yaml.safe_load(share("tensegrity_bringup", "config", "sim_lab.yaml").read_text()))


def test_shared_bridge_params_are_each_robots_own_bridge(tmp_path: Path) -> None:
    from tensegrity_bringup.fleet_graph import sim_fleet_params, write_sim_fleet

    fleet_file, fleet = write_sim_fleet(3, tmp_path)
    base = _base()
    per_robot = {"qtm_bridge": {"stats_file": "/logs/qtm_bridge_{robot}_stats.json"},
                 "motor_driver": {"stats_file": "/logs/motor_driver_{robot}_stats.json"}}  # fmt: skip
    own = sim_fleet_params(base, fleet, fleet_file, per_robot)  # per robot (the function's default)
    shared = sim_fleet_params(base, fleet, fleet_file, per_robot, bridge="shared")
    assert all(f"/robot_{i}/qtm_bridge" in own for i in (1, 2, 3))
    assert "qtm_bridge" not in own
    assert not any(k.endswith("/qtm_bridge") for k in shared)  # no robot has a bridge of its own
    params = shared["qtm_bridge"]["ros__parameters"]
    assert params["robots"] == ["robot_1", "robot_2", "robot_3"]
    for i in (1, 2, 3):  # each robot's bodies and names: those its own bridge gets
        mine = own[f"/robot_{i}/qtm_bridge"]["ros__parameters"]
        assert params[f"robot_{i}"] == {"bodies": mine["bodies"], "rename": mine["rename"]}
        assert mine["bodies"] == [f"r{i}_strut_{k}" for k in (1, 2, 3)]
        # everything else of a robot's bridge is the shared one's (port, rate, QoS, clock)
        rest = {k: v for k, v in mine.items() if k not in ("bodies", "rename", "stats_file")}
        assert {k: params[k] for k in rest} == rest
        assert shared[f"/robot_{i}/motor_driver"] == own[f"/robot_{i}/motor_driver"]
    assert "bodies" not in params and "rename" not in params
    assert params["stats_file"] == "/logs/qtm_bridge_{robot}_stats.json"  # the bridge expands it
    assert {k: v for k, v in shared.items() if k != "qtm_bridge"} == {
        k: v for k, v in own.items() if not k.endswith("/qtm_bridge")}


def test_a_robot_with_bridge_parameters_of_its_own_needs_its_own_bridge(tmp_path: Path) -> None:
    from tensegrity_bringup.fleet_graph import shared_bridge_params
    from tensegrity_qd.lab.fleet import FleetError, parse_fleet

    fleet = parse_fleet({"robots": [
        {"namespace": "robot_1", "struts": [{"name": "strut_1", "ble_name": "A", "body": "a"}]},
        {"namespace": "robot_2", "struts": [{"name": "strut_1", "ble_name": "B", "body": "b"}],
         "parameters": {"qtm_bridge": {"port": 22224}}},
    ]})  # fmt: skip
    with pytest.raises(FleetError, match=r"robot /robot_2: qtm_bridge parameters \['port'\]"):
        shared_bridge_params(_base(), fleet)
    del tmp_path


def test_the_fleet_graph_starts_one_bridge_at_the_root_when_shared(tmp_path: Path) -> None:
    from tensegrity_bringup.fleet_graph import fleet_nodes, write_sim_fleet
    from tensegrity_bringup.graph import load_graph

    _, fleet = write_sim_fleet(2, tmp_path)
    nodes, _ = load_graph(share("tensegrity_bringup", "config", "sim_graph.yaml"))
    shared = fleet_nodes(nodes, fleet, bridge="shared")
    per_robot = fleet_nodes(nodes, fleet, bridge="per_robot")
    assert [(n.name, n.namespace) for n in shared if n.executable == "qtm_bridge"] == [
        ("qtm_bridge", "")]  # fmt: skip
    assert [(n.name, n.namespace) for n in per_robot if n.executable == "qtm_bridge"] == [
        ("robot_1_qtm_bridge", "robot_1"), ("robot_2_qtm_bridge", "robot_2")]  # fmt: skip
    others = [(n.name, n.namespace) for n in shared if n.executable != "qtm_bridge"]
    assert others == [(n.name, n.namespace) for n in per_robot if n.executable != "qtm_bridge"]
    with pytest.raises(ValueError, match="mocap bridge must be one of shared, per_robot"):
        fleet_nodes(nodes, fleet, bridge="both")


def test_demo_flag_mocap_bridge() -> None:
    from tensegrity_bringup.demo import parse_args

    assert parse_args(["--no-live-view", "--robots", "2"]).mocap_bridge == "shared"
    args = parse_args(["--no-live-view", "--robots", "2", "--mocap-bridge", "per_robot"])
    assert args.mocap_bridge == "per_robot"
    with pytest.raises(SystemExit):
        parse_args(["--no-live-view", "--robots", "2", "--mocap-bridge", "one"])
