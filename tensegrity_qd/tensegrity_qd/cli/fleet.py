"""`fleet` command (ROS-free): check a fleet file and write every robot's params file.

fleet FLEET.yaml [--params LAB.yaml ...] [-o OUT.yaml]

Without ``-o`` it checks the fleet file only and lists the robots. With it, it writes one params
file holding every robot's nodes under its namespace (``/robot_1/motor_driver``, ...) from the
given params files (later ones win, node by node) and the fleet file, for nodes started with
``--ros-args -r __ns:=/robot_1 --params-file OUT.yaml`` (a graph file's ``namespace:``, a launch
file's ``namespace=``). Exit status 2 with the problem named when the fleet file is bad.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from tensegrity_qd.lab.fleet import FleetError, fleet_params, load_fleet, params_yaml


def merged_params(paths: Sequence[Path]) -> dict[str, Any]:
    """The params files' nodes, each node's parameters merged in file order (FleetError)."""
    out: dict[str, Any] = {}
    for path in paths:
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise FleetError(f"params file {str(path)!r}: cannot read it ({exc})") from None
        if not isinstance(data, dict):
            raise FleetError(f"params file {str(path)!r}: not a params file (a mapping of nodes)")
        for node, section in data.items():
            params = (section or {}).get("ros__parameters") or {}
            out.setdefault(node, {"ros__parameters": {}})["ros__parameters"].update(params)
    return out


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of `fleet`."""
    p = argparse.ArgumentParser(prog="fleet", description=__doc__.split("\n\n")[0])
    p.add_argument("fleet", type=Path, help="the fleet file (YAML: robots)")
    p.add_argument("--params", type=Path, action="append", default=[],
                   help="a params file of one robot's graph (e.g. lab.yaml); repeatable")  # fmt: skip
    p.add_argument("-o", "--output", type=Path, help="write the fleet's params file here")
    args = p.parse_args(argv)
    try:
        fleet = load_fleet(args.fleet)
        params = fleet_params(merged_params(args.params), fleet)
    except FleetError as exc:
        print(f"fleet: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    for robot in fleet.robots:
        struts = ", ".join(f"{s.name}={s.board} (QTM {s.body})" for s in robot.struts)
        print(f"{robot.namespace}: {struts}")
    if args.output is not None:
        args.output.write_text(params_yaml(params))
        print(f"wrote {args.output} ({len(params)} nodes)")
