"""The simulated fleet's graph (``demo --robots N``, ``sim_lab.launch.py robots:=N``), ROS-free.

One ``sim_lab`` hosts N robots (``robots: N``; ``tensegrity_sim.fleet_layout`` names them: robot
``i`` is namespace ``robot_i``, BLE struts ``R{i}-Strut-{k}``, QTM bodies ``r{i}_strut_{k}``, its
arena at ``((i - 1) * 3 m, 0)``). Its fleet file is written from that same layout, so every
robot's nodes (driver, bridge, descriptor, recorder, under ``/robot_i``) find exactly the lab's
struts and bodies; the planner (``fleet_file``) drives them all. N = 1 is not a fleet: today's
graph, names and records.

The mocap bridge (``bridge``): ``shared`` (the default) is one ``qtm_bridge`` at the root with
one QTM connection, publishing each robot's bodies under ``/robot_i`` exactly as a robot's own
bridge does (its parameters ``robots`` and ``robot_i.bodies`` / ``robot_i.rename`` come from the
fleet file); its death stops every robot. ``per_robot``: one bridge per robot under its namespace,
each decoding the whole stream (a robot on another host keeps its own); a robot's bridge death is
that robot's only.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tensegrity_bringup.graph import NodeSpec
from tensegrity_qd.lab.fleet import ROBOT_NODES, Fleet, fleet_params, load_fleet, params_yaml

#: the fleet's mocap bridge: one shared by every robot (one QTM connection), or one per robot
BRIDGES = ("shared", "per_robot")
BRIDGE_NODE = "qtm_bridge"

#: started once per robot too, beside its own nodes: its live picture (viz/markers, viz/struts,
#: viz/base_link under /robot_i; its recorder's bags hold them), parameters as the one robot's
ROBOT_VIEW_NODES = ("viz_publisher",)


def write_sim_fleet(robots: int, folder: Path) -> tuple[Path, Fleet]:
    """The simulated lab's fleet file of ``robots`` robots in ``folder`` (``fleet.yaml``)."""
    from tensegrity_sim.fleet_layout import fleet_layout, write_fleet_file

    path = write_fleet_file(folder / "fleet.yaml", fleet_layout(robots))
    return path, load_fleet(path)


def archive_images(archive_scope: str, robots: Sequence[str]) -> dict[str, str]:
    """Each robot's viz_publisher ``archive_image``: one picture per archive of the fleet.

    ``per_robot``: every robot its own (``own``: ``/robot_i/viz/archive_image``); ``shared``:
    the first robot draws the one archive (``/viz/archive_image``), the others none.
    """
    if archive_scope == "per_robot":
        return {robot: "own" for robot in robots}
    if archive_scope == "shared":
        return {robot: "shared" if i == 0 else "none" for i, robot in enumerate(robots)}
    raise ValueError(f"archive_scope must be shared or per_robot, got {archive_scope!r}")


def check_bridge(bridge: str) -> str:
    """``bridge`` if it is one of :data:`BRIDGES` (ValueError naming it otherwise)."""
    if bridge not in BRIDGES:
        raise ValueError(f"mocap bridge must be one of {', '.join(BRIDGES)}, got {bridge!r}")
    return bridge


def shared_bridge_params(base: Mapping[str, Any], fleet: Fleet) -> dict[str, Any]:
    """The shared bridge's ``ros__parameters``: one robot's (``base``) plus every robot's bodies.

    ``robots`` lists the robots; ``<robot>.bodies`` / ``<robot>.rename`` are what that robot's own
    bridge would get (:func:`tensegrity_qd.lab.fleet.robot_params`). FleetError when a robot of
    the fleet file overrides a bridge parameter: one connection has one set of them.
    """
    from tensegrity_qd.lab.fleet import FleetError, robot_params

    params = copy.deepcopy(dict((base.get(BRIDGE_NODE) or {}).get("ros__parameters") or {}))
    params.pop("bodies", None)
    params.pop("rename", None)
    params["robots"] = [robot.name for robot in fleet.robots]
    for robot in fleet.robots:
        if robot.parameters.get(BRIDGE_NODE):
            raise FleetError(f"robot {robot.namespace}: qtm_bridge parameters "
                             f"{sorted(robot.parameters[BRIDGE_NODE])} need a bridge of its own "
                             "(mocap bridge per_robot), not the shared one")  # fmt: skip
        own = robot_params(base, robot)[robot.node(BRIDGE_NODE)]["ros__parameters"]
        params[robot.name.replace("/", ".")] = {"bodies": list(own["bodies"]),
                                                "rename": list(own["rename"])}  # fmt: skip
    return params


def sim_fleet_params(base: Mapping[str, Any], fleet: Fleet, fleet_file: Path,
                     per_robot: Mapping[str, Mapping[str, Any]] | None = None,
                     bridge: str = "per_robot") -> dict[str, Any]:  # fmt: skip
    """The params file of the fleet's graph from one robot's (``sim_lab.yaml`` + overrides).

    ``per_robot``: node -> parameter -> value with ``{robot}`` in string values replaced by the
    robot's name (e.g. each bridge's ``stats_file``; a shared bridge keeps ``{robot}``: it writes
    one file per robot). ``bridge``: ``shared`` gives one ``qtm_bridge`` entry for every robot
    (:func:`shared_bridge_params`) instead of one per robot. Each viz_publisher's ``archive_image``
    follows the planner's ``archive_scope`` (:func:`archive_images`), and each recorder's
    ``archive_image`` with it (``own``: the robot's own picture in its bags).
    """
    out = fleet_params(base, fleet)
    for robot in fleet.robots:
        for node in ROBOT_VIEW_NODES:
            section = base.get(node) or {}
            out[robot.node(node)] = {"ros__parameters": copy.deepcopy(
                dict(section.get("ros__parameters") or {}))}  # fmt: skip
    out.setdefault("sim_lab", {}).setdefault("ros__parameters", {})["robots"] = len(fleet.robots)
    planner = out.setdefault("map_elites", {}).setdefault("ros__parameters", {})
    planner["fleet_file"] = str(fleet_file)
    images = archive_images(str(planner.get("archive_scope", "shared")),
                            [r.name for r in fleet.robots])  # fmt: skip
    for robot in fleet.robots:
        out[robot.node("viz_publisher")]["ros__parameters"]["archive_image"] = images[robot.name]
        # its recorder records the picture of the archive its trials go to
        out.setdefault(robot.node("trial_recorder"), {}).setdefault("ros__parameters", {})[
            "archive_image"] = "own" if images[robot.name] == "own" else "shared"  # fmt: skip
    shared = check_bridge(bridge) == "shared"
    per_robot = dict(per_robot or {})
    if shared:
        for robot in fleet.robots:
            out.pop(robot.node(BRIDGE_NODE), None)
        out[BRIDGE_NODE] = {"ros__parameters": shared_bridge_params(base, fleet)}
        out[BRIDGE_NODE]["ros__parameters"].update(copy.deepcopy(dict(per_robot.pop(BRIDGE_NODE, {}))))
    for robot in fleet.robots:
        for node, params in per_robot.items():
            target = out[robot.node(node)]["ros__parameters"]
            for key, value in params.items():
                target[key] = value.replace("{robot}", robot.name) if isinstance(value, str) else (
                    copy.deepcopy(value))  # fmt: skip
    return out


def fleet_nodes(nodes: Sequence[NodeSpec], fleet: Fleet, bridge: str = "per_robot") -> list[NodeSpec]:
    """The graph's nodes, each robot node once per robot, in the graph's order.

    ``robot_1_motor_driver`` runs ``motor_driver`` under ``/robot_1``; the lab first, the
    planner last. ``bridge="shared"``: ``qtm_bridge`` once, at the root (the fleet's; its exit
    stops the graph as any shared node's does).
    """
    shared = check_bridge(bridge) == "shared"
    out: list[NodeSpec] = []
    for node in nodes:
        if node.name not in (*ROBOT_NODES, *ROBOT_VIEW_NODES) or (shared and node.name == BRIDGE_NODE):
            out.append(node)
            continue
        for robot in fleet.robots:
            out.append(NodeSpec(name=f"{robot.name}_{node.name}", package=node.package,
                                executable=node.executable, env=dict(node.env),
                                args=list(node.args), wait=node.wait, namespace=robot.name,
                                nice=node.nice))  # fmt: skip
    return out


def write_params(path: Path, params: Mapping[str, Any]) -> Path:
    """Write a params file (no YAML aliases: rcl refuses them)."""
    path.write_text(params_yaml(params))
    return path
