"""A fleet of robots in one experiment: the fleet file, its checks, each robot's parameters.

Pure and ROS-free. A fleet file (YAML) names each robot's ROS namespace, its struts (in the order of
p = (f1, f2, f3)) with the BLE name or address of each strut's board and the QTM body that tracks it,
and optional per-robot parameter overrides (robots are built by hand)::

    robots:
      - namespace: robot_1
        struts:
          - {name: strut_1, ble_name: TQD-Strut-1, body: r1_strut_1}
          - {name: strut_2, ble_name: TQD-Strut-2, body: r1_strut_2}
          - {name: strut_3, address: "AA:BB:CC:DD:EE:03", body: r1_strut_3}
        parameters:                       # optional: node -> parameter -> value, this robot only
          behavior_descriptor: {min_tracking_quality: 0.8}
        arena_centre: [0.0, 0.0]          # optional (m, mocap frame): the centre of its arena
      - namespace: robot_2
        ...

Each robot's nodes run under ``/<namespace>`` (``--ros-args -r __ns:=/robot_1``, launch
``namespace=``) and see the names of a single robot: ``mocap/rigid_bodies``, ``motors/drive``, ...
One QTM tracks every robot's bodies; each robot's ``qtm_bridge`` publishes only that robot's
bodies, renamed to its strut names. Bad input raises :class:`FleetError` naming the problem
before any node (and so any motor) starts.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

#: the nodes every robot has one of (the planner, viz and live view are the experiment's)
ROBOT_NODES = ("motor_driver", "qtm_bridge", "behavior_descriptor", "trial_recorder")
#: parameters the fleet file's struts list sets: not overridable in a robot's ``parameters``
FLEET_OWNED = {
    "motor_driver": ("strut_names", "struts"),
    "qtm_bridge": ("bodies", "rename"),
    "behavior_descriptor": ("bodies",),
    "trial_recorder": ("service",),
}
_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ADDRESS = re.compile(r"^[0-9A-F]{2}(:[0-9A-F]{2}){5}$")
_ROBOT_KEYS = {"namespace", "struts", "parameters", "arena_centre"}
_STRUT_KEYS = {"name", "ble_name", "address", "body"}


class FleetError(ValueError):
    """A fleet file that cannot be run; the message names the robot, strut or body."""


@dataclass(frozen=True)
class StrutSpec:
    """One strut: its name in the graph, its board (BLE name or address) and its QTM body."""

    name: str
    ble_name: str
    address: str  # wins over ble_name when set (as in the driver)
    body: str  # the QTM 6DOF body name

    @property
    def board(self) -> str:
        """How the driver finds the board: its address, else its BLE name."""
        return self.address or self.ble_name


@dataclass(frozen=True)
class RobotSpec:
    """One robot of the fleet."""

    namespace: str  # absolute ROS namespace, e.g. "/robot_1"
    struts: tuple[StrutSpec, ...]
    parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    # m, mocap frame: where its arena is (one QTM volume, the robots' arenas apart; the
    # simulated fleet places robot i at ((i - 1) * 3 m, 0)); the planner re-centres it there
    arena_centre: tuple[float, float] = (0.0, 0.0)

    @property
    def name(self) -> str:
        """The robot's name: its namespace without the leading '/' (``robot_1``)."""
        return self.namespace.lstrip("/")

    def node(self, node: str) -> str:
        """Fully qualified name of one of this robot's nodes (``/robot_1/motor_driver``)."""
        return f"{self.namespace}/{node}"


@dataclass(frozen=True)
class Fleet:
    """The robots of one experiment (at least one; all with the same number of struts)."""

    robots: tuple[RobotSpec, ...]

    @property
    def namespaces(self) -> tuple[str, ...]:
        """Every robot's namespace, in file order."""
        return tuple(r.namespace for r in self.robots)


def normalise_namespace(value: Any, where: str) -> str:
    """``robot_1`` / ``/lab/robot_1`` -> an absolute ROS namespace (FleetError naming it)."""
    if not isinstance(value, str) or not value.strip("/"):
        raise FleetError(f"{where}: namespace must be a non-empty ROS name, got {value!r}")
    tokens = value.strip().strip("/").split("/")
    bad = [t for t in tokens if not _TOKEN.match(t)]
    if bad:
        raise FleetError(f"{where}: namespace {value!r} is not a valid ROS namespace ({bad[0]!r}: "
                         "letters, digits and '_', not starting with a digit)")  # fmt: skip
    return "/" + "/".join(tokens)


def _mapping(value: Any, where: str, keys: set[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise FleetError(f"{where}: expected a mapping, got {type(value).__name__}")
    unknown = sorted(set(value) - keys)
    if unknown:
        raise FleetError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(keys))})")
    return value


def _text(value: Any, where: str) -> str:
    if value is None:
        return ""
    if not isinstance(value, str):
        raise FleetError(f"{where}: expected a string, got {value!r}")
    return value.strip()


def _strut(value: Any, where: str) -> StrutSpec:
    entry = _mapping(value, where, _STRUT_KEYS)
    name = _text(entry.get("name"), f"{where}.name")
    if not _TOKEN.match(name):
        raise FleetError(f"{where}: strut name {name!r} is not a ROS name token")
    where = f"{where} ({name})"
    ble_name = _text(entry.get("ble_name"), f"{where}.ble_name")
    address = _text(entry.get("address"), f"{where}.address").upper()
    if address and not _ADDRESS.match(address):
        raise FleetError(f"{where}: address {address!r} is not AA:BB:CC:DD:EE:FF")
    if not ble_name and not address:
        raise FleetError(f"{where}: needs a ble_name or an address (its board)")
    body = _text(entry.get("body"), f"{where}.body") or name
    return StrutSpec(name, ble_name, address, body)


def _centre(value: Any, where: str) -> tuple[float, float]:
    if value is None:
        return (0.0, 0.0)
    ok = isinstance(value, list | tuple) and len(value) == 2 and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    if not ok:
        raise FleetError(f"{where}: arena_centre must be [x, y] in m, got {value!r}")
    return (float(value[0]), float(value[1]))


def _parameters(value: Any, where: str) -> dict[str, dict[str, Any]]:
    if value is None:
        return {}
    nodes = _mapping(value, where, set(ROBOT_NODES))
    out: dict[str, dict[str, Any]] = {}
    for node, params in nodes.items():
        if not isinstance(params, Mapping):
            raise FleetError(f"{where}.{node}: expected a mapping of parameters")
        owned = sorted(set(params) & set(FLEET_OWNED.get(node, ())))
        if owned:
            raise FleetError(f"{where}.{node}.{owned[0]}: set by the robot's struts list, "
                             "not in parameters")  # fmt: skip
        out[str(node)] = dict(params)
    return out


def parse_fleet(data: Any, source: str = "fleet file") -> Fleet:
    """Check a parsed fleet file (see the module doc); FleetError names the first problem.

    Refused: no robots; a namespace used twice; a strut name twice in one robot; a BLE name,
    a board address or a QTM body name used twice anywhere in the fleet; robots with different
    numbers of struts (one archive: one parameter space); per-robot overrides of the struts list.
    """
    top = _mapping(data, source, {"robots"})
    robots_raw = top.get("robots")
    if not isinstance(robots_raw, list) or not robots_raw:
        raise FleetError(f"{source}: 'robots' must be a non-empty list")
    robots: list[RobotSpec] = []
    namespaces: dict[str, int] = {}
    boards: dict[tuple[str, str], str] = {}  # ("BLE name" | "address", value) -> where
    bodies: dict[str, str] = {}
    for index, raw in enumerate(robots_raw, 1):
        where = f"{source}: robot {index}"
        entry = _mapping(raw, where, _ROBOT_KEYS)
        namespace = normalise_namespace(entry.get("namespace"), where)
        where = f"{source}: robot {namespace}"
        if namespace in namespaces:
            raise FleetError(f"{source}: robots {namespaces[namespace]} and {index} both use "
                             f"namespace {namespace}")  # fmt: skip
        namespaces[namespace] = index
        struts_raw = entry.get("struts")
        if not isinstance(struts_raw, list) or not struts_raw:
            raise FleetError(f"{where}: 'struts' must be a non-empty list")
        struts = tuple(_strut(s, f"{where} strut {i}") for i, s in enumerate(struts_raw, 1))
        names = [s.name for s in struts]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise FleetError(f"{where}: strut {twice[0]!r} named twice")
        for strut in struts:
            at = f"{namespace} {strut.name}"
            keys = [("BLE name", strut.ble_name)] if strut.ble_name else []
            keys += [("address", strut.address)] if strut.address else []
            for key in keys:
                if key in boards:
                    raise FleetError(f"{source}: strut {key[0]} {key[1]!r} named twice: "
                                     f"{boards[key]} and {at}")  # fmt: skip
                boards[key] = at
            if strut.body in bodies:
                raise FleetError(f"{source}: QTM body {strut.body!r} named twice: "
                                 f"{bodies[strut.body]} and {at}")  # fmt: skip
            bodies[strut.body] = at
        if robots and len(struts) != len(robots[0].struts):
            raise FleetError(f"{where}: {len(struts)} struts, but {robots[0].namespace} has "
                             f"{len(robots[0].struts)} (one archive: one parameter set size)")  # fmt: skip
        robots.append(RobotSpec(namespace, struts, _parameters(entry.get("parameters"),
                                                                f"{where} parameters"),
                                _centre(entry.get("arena_centre"), where)))  # fmt: skip
    return Fleet(tuple(robots))


def load_fleet(path: str | Path) -> Fleet:
    """Read and check a fleet file (FleetError naming the file and the problem)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise FleetError(f"fleet file {str(path)!r}: cannot read it ({exc})") from None
    return parse_fleet(data, f"fleet file {str(path)!r}")


def robot_params(base: Mapping[str, Any], robot: RobotSpec) -> dict[str, Any]:
    """One robot's params-file entries, keyed by its nodes' full names (``/robot_1/motor_driver``).

    ``base`` is a params file of one robot (``lab.yaml``: ``{node: {ros__parameters: ...}}``);
    every robot node gets its base parameters, then the struts list (driver struts, the bridge's
    bodies renamed to the strut names, the descriptor's bodies), then the robot's overrides.
    """
    names = [s.name for s in robot.struts]
    fleet_owned: dict[str, dict[str, Any]] = {
        "motor_driver": {"strut_names": names,
                         "struts": {s.name: {"ble_name": s.ble_name, "address": s.address}
                                    for s in robot.struts}},
        "qtm_bridge": {"bodies": [s.body for s in robot.struts],
                       "rename": [f"{s.body}:{s.name}" for s in robot.struts
                                  if s.body != s.name] or [""]},
        "behavior_descriptor": {"bodies": list(names)},
        # relative: the robot's own (the recorder's default stays /recorder/trial, as before)
        "trial_recorder": {"service": "recorder/trial"},
    }  # fmt: skip
    out: dict[str, Any] = {}
    for node in ROBOT_NODES:
        section = base.get(node) or {}
        params = copy.deepcopy(dict(section.get("ros__parameters") or {}))
        params.update(copy.deepcopy(fleet_owned.get(node, {})))
        params.update(copy.deepcopy(dict(robot.parameters.get(node, {}))))
        if node == "behavior_descriptor":
            yaw = params.get("yaw_reference", names[0])
            if yaw != "fitted" and yaw not in names:
                raise FleetError(f"robot {robot.namespace}: behavior_descriptor yaw_reference "
                                 f"{yaw!r} is none of its struts {names}")  # fmt: skip
        out[robot.node(node)] = {"ros__parameters": params}
    return out


def fleet_params(base: Mapping[str, Any], fleet: Fleet) -> dict[str, Any]:
    """The params file of a whole fleet (its experiment nodes as in ``base``, robots namespaced).

    Every robot's nodes come from :func:`robot_params`.
    """
    out: dict[str, Any] = {k: copy.deepcopy(v) for k, v in base.items() if k not in ROBOT_NODES}
    for robot in fleet.robots:
        out.update(robot_params(base, robot))
    return out


class _NoAliases(yaml.SafeDumper):
    def ignore_aliases(self, data: Any) -> bool:
        return True


def params_yaml(params: Mapping[str, Any]) -> str:
    """A params file's text (rcl's parser refuses YAML anchors and aliases: none are written)."""
    return str(yaml.dump(dict(params), Dumper=_NoAliases, sort_keys=False))
