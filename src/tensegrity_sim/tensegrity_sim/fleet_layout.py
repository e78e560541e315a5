"""The simulated fleet's layout: each robot's namespace, struts, QTM bodies and place (ROS-free).

``sim_lab`` with ``robots: N`` hosts N robots, each in its own physics world. Robot ``i``
(1-based) of a fleet (N > 1) is ``robot_i``: BLE struts ``R{i}-Strut-{k}`` at board addresses
``C0:FF:EE:00:{i:02X}:{k:02X}``, QTM 6DOF bodies ``r{i}_strut_{k}``, its arena centred at
``((i - 1) * spacing, 0)`` in the mocap frame (the worlds never meet; the spacing keeps the
arenas apart in the one QTM volume too). One robot (N = 1) is today's lab: no namespace,
``TQD-Strut-{k}`` at ``C0:FF:EE:00:00:{k:02X}``, bodies ``strut_{k}``, at the origin.

:func:`fleet_document` is the matching fleet file of ``tensegrity_qd.lab.fleet`` (its robots'
namespaces, struts and bodies, and each robot's ``arena_centre``), so a fleet graph started from it
finds exactly the lab's struts and bodies. Bad input raises ValueError naming the problem.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

STRUTS_PER_ROBOT = 3  # the motor struts (p = (f1, f2, f3))
#: one robot's names (today's lab)
SINGLE_BODIES = ("strut_1", "strut_2", "strut_3")
SINGLE_BLE_NAMES = ("TQD-Strut-1", "TQD-Strut-2", "TQD-Strut-3")
SINGLE_ADDRESSES = ("C0:FF:EE:00:00:01", "C0:FF:EE:00:00:02", "C0:FF:EE:00:00:03")
STRUT_NAMES = SINGLE_BODIES  # each robot's strut names in its graph (its bridge renames bodies)
DEFAULT_SPACING = 3.0  # m between arena centres (an arena is 1 m in radius)
_ADDRESS = re.compile(r"^[0-9A-F]{2}(:[0-9A-F]{2}){5}$")


@dataclass(frozen=True)
class RobotLayout:
    """One simulated robot: its ROS namespace ('' = none), struts, bodies and arena centre."""

    index: int  # 1-based
    namespace: str  # "" (one robot, today's names) or "robot_<i>"
    bodies: tuple[str, str, str]  # QTM 6DOF body names, strut order
    ble_names: tuple[str, str, str]
    addresses: tuple[str, str, str]
    centre: tuple[float, float]  # m, the arena's (and the robot's start) centre in the mocap frame

    def topic(self, name: str) -> str:
        """Absolute name of one of this robot's topics (``sim/faults`` -> ``/robot_2/sim/faults``)."""
        name = name.lstrip("/")
        return f"/{self.namespace}/{name}" if self.namespace else f"/{name}"


def robot_seed(seed: int, index: int) -> int:
    """Robot ``index``'s noise seed: ``seed`` for robot 1 (as a one-robot lab), else derived.

    Robot i >= 2: the first 31 bits of ``SeedSequence([seed, i])`` (independent streams; the
    lab assistant's resets count up from it, ``reset_seed + 1``, as for one robot).
    """
    if index <= 1:
        return seed
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0]) >> 1


def _names(value: Sequence[str], single: Sequence[str], derived: list[str], robots: int,
           what: str) -> list[str]:  # fmt: skip
    """A 3N list: the derived names when left at today's default, else exactly 3N given."""
    values = [str(v) for v in value]
    if robots == 1:
        if len(values) != STRUTS_PER_ROBOT:
            raise ValueError(f"{what} needs exactly 3 entries (3 motor struts), got {values}")
        return values
    if values == list(single):
        return derived
    if len(values) != STRUTS_PER_ROBOT * robots:
        raise ValueError(
            f"{what}: robots {robots} needs {STRUTS_PER_ROBOT * robots} entries (3 per robot, "
            f"robot by robot) or today's default (then {derived[:3]}...), got {values}"
        )
    return values


def fleet_layout(
    robots: int,
    bodies: Sequence[str] = SINGLE_BODIES,
    ble_names: Sequence[str] = SINGLE_BLE_NAMES,
    addresses: Sequence[str] = SINGLE_ADDRESSES,
    spacing: float = DEFAULT_SPACING,
) -> list[RobotLayout]:
    """The lab's robots; ValueError names a bad count, a name used twice or a bad address.

    ``bodies``/``ble_names``/``addresses``: 3 entries for one robot; for N > 1 either today's
    one-robot defaults (then the fleet's derived names) or 3N entries, robot by robot.
    """
    if isinstance(robots, bool) or not isinstance(robots, int) or robots < 1:
        raise ValueError(f"robots must be an integer >= 1, got {robots!r}")
    if not np.isfinite(spacing) or (robots > 1 and spacing <= 0):
        raise ValueError(f"robot_spacing must be > 0 m, got {spacing!r}")
    ks = range(1, STRUTS_PER_ROBOT + 1)
    idx = range(1, robots + 1)
    body_list = _names(bodies, SINGLE_BODIES, [f"r{i}_strut_{k}" for i in idx for k in ks],
                       robots, "bodies")  # fmt: skip
    ble_list = _names(ble_names, SINGLE_BLE_NAMES, [f"R{i}-Strut-{k}" for i in idx for k in ks],
                      robots, "ble_names")  # fmt: skip
    addr_list = _names(addresses, SINGLE_ADDRESSES,
                       [f"C0:FF:EE:00:{i:02X}:{k:02X}" for i in idx for k in ks], robots,
                       "ble_addresses")  # fmt: skip
    addr_list = [a.upper() for a in addr_list]
    for what, values in (("QTM body", body_list), ("BLE strut name", ble_list),
                         ("board address", addr_list)):  # fmt: skip
        seen: dict[str, int] = {}
        for n, value in enumerate(values):
            robot = n // STRUTS_PER_ROBOT + 1
            if not value.strip():
                raise ValueError(f"{what} of robot {robot} strut {n % 3 + 1} is empty")
            if value in seen:
                where = (f"robots {seen[value]} and {robot}" if seen[value] != robot
                         else f"robot {robot}")  # fmt: skip
                raise ValueError(f"{what} {value!r} named twice ({where})")
            seen[value] = robot
    bad = [a for a in addr_list if not _ADDRESS.match(a)]
    if bad:
        raise ValueError(f"board address {bad[0]!r} is not AA:BB:CC:DD:EE:FF")
    out = []
    for i in idx:
        part = slice((i - 1) * STRUTS_PER_ROBOT, i * STRUTS_PER_ROBOT)
        b, m, a = body_list[part], ble_list[part], addr_list[part]
        out.append(RobotLayout(
            index=i, namespace="" if robots == 1 else f"robot_{i}",
            bodies=(b[0], b[1], b[2]), ble_names=(m[0], m[1], m[2]), addresses=(a[0], a[1], a[2]),
            centre=(float((i - 1) * spacing), 0.0),
        ))  # fmt: skip
    return out


def fleet_document(layout: Sequence[RobotLayout]) -> dict[str, Any]:
    """The fleet file (``tensegrity_qd.lab.fleet``) of the lab's robots.

    Each robot under its namespace (``robot_1`` for the single robot too: a fleet always names
    it), struts ``strut_1..3`` found by BLE name, tracked by its QTM bodies, with its arena centre.
    """
    robots = []
    for robot in layout:
        robots.append({
            "namespace": robot.namespace or f"robot_{robot.index}",
            "arena_centre": [robot.centre[0], robot.centre[1]],
            "struts": [{"name": name, "ble_name": ble, "body": body}
                       for name, ble, body in zip(STRUT_NAMES, robot.ble_names, robot.bodies,
                                                  strict=True)],
        })  # fmt: skip
    return {"robots": robots}


def write_fleet_file(path: str | Path, layout: Sequence[RobotLayout]) -> Path:
    """Write :func:`fleet_document` as YAML to ``path`` (its folder created); return the path."""
    import yaml

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    header = (f"# The simulated lab's fleet ({len(layout)} robot(s)), written by sim_lab / "
              "tensegrity_sim.fleet_layout\n")  # fmt: skip
    target.write_text(header + yaml.safe_dump(fleet_document(layout), sort_keys=False))
    return target


def main(argv: list[str] | None = None) -> None:
    """``python -m tensegrity_sim.fleet_layout --robots N -o fleet.yaml``: the lab's fleet file."""
    parser = argparse.ArgumentParser(description="Write the simulated lab's fleet file.")
    parser.add_argument("--robots", type=int, default=1)
    parser.add_argument("--spacing", type=float, default=DEFAULT_SPACING, help="m between arenas")
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args(argv)
    try:
        layout = fleet_layout(args.robots, spacing=args.spacing)
    except ValueError as exc:
        parser.error(str(exc))
    print(write_fleet_file(args.output, layout))


if __name__ == "__main__":
    main()
