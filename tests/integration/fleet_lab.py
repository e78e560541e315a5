"""A fleet of simulated robots for the integration tests: each robot's nodes under /robot_i.

Each robot has a simulated lab of its own (its own QTM server on its own port, so its bodies keep
the simulator's names ``strut_k``; its D-Bus socket; BLE names ``R{i}-Strut-{k}``), all on the
wall clock (``lab.yaml``, real time); the planner at the root drives every robot through its
namespace. (One QTM for every robot names bodies per robot: the fleet file refuses a body named
twice, so each robot's parameters come from a fleet of its own.) Not one ``sim_lab`` with
``robots: N``, measured side by side on this file (2026-12-24, loaded): on the wall clock one
real-time lab process hosting 2-3 robots fell up to 27 s behind real time at load 15-33 (its
frames, stamped on the QTM clock, then lag the drives' windows: "no mocap frames in window" for
every robot at once, slots given up; 2 of 4 tests failed), and on its one /clock (every node
``use_sim_time``) every test passed but cost more (448 CPU s for the 5 tests vs 330 with a lab
per robot at a similar load; the bridge-kill test 280 s vs 58-85 s).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml
from harness import Graph, NodeProcess, free_port, share, wait_until

from tensegrity_qd.lab.fleet import RobotSpec, params_yaml, parse_fleet, robot_params

ROBOT_NODES = (("tensegrity_driver", "motor_driver"), ("mocap_bridge", "qtm_bridge"),
               ("tensegrity_qd", "behavior_descriptor"), ("tensegrity_qd", "trial_recorder"))  # fmt: skip


def fleet_of(n: int, ports: list[int]) -> list[RobotSpec]:
    """Robots robot_1..robot_n: struts strut_k, BLE R{i}-Strut-{k}, each its own QTM's bodies."""
    return [parse_fleet({"robots": [{
        "namespace": f"robot_{i}",
        "struts": [{"name": f"strut_{k}", "ble_name": f"R{i}-Strut-{k}", "body": f"strut_{k}"}
                   for k in (1, 2, 3)],
        # a divided stream (30 Hz): N real-time robots share two cores with everything else
        "parameters": {"qtm_bridge": {"port": ports[i - 1], "host": "127.0.0.1",
                                      "stream_rate": "FrequencyDivisor:10", "publish_poses": False},
                       "behavior_descriptor": {"wait_timeout": 20.0}},
    }]}).robots[0] for i in range(1, n + 1)]  # fmt: skip


class FleetLab:
    """N simulated robots and their nodes, started as a user would (one process each)."""

    def __init__(self, graph: Graph, tmp: Path, n: int, seed: int = 2) -> None:
        self.graph, self.tmp, self.n = graph, tmp, n
        self.ports = [free_port() for _ in range(n)]
        self.robots = fleet_of(n, self.ports)
        self.results = tmp / "results"
        base = yaml.safe_load(share("tensegrity_bringup", "config", "lab.yaml").read_text())
        self.params: dict[str, Any] = {}
        for robot in self.robots:
            self.params.update(robot_params(base, robot))
        self.planner: dict[str, Any] = dict(base["map_elites"]["ros__parameters"])
        self.seed = seed
        self.nodes: dict[str, dict[str, NodeProcess]] = {}

    def bus(self, i: int) -> Path:
        """Robot i's simulated D-Bus socket."""
        return self.tmp / f"bus_{i}"

    def start_robots(self, robots: list[int] | None = None) -> None:
        """Each robot's simulated lab, then its nodes under its namespace (robots 1-based)."""
        params_file = self.tmp / "fleet_params.yaml"
        if not params_file.exists():
            params = dict(self.params)
            for i, robot in enumerate(self.robots, 1):
                params[f"{robot.namespace}/sim_lab"] = {"ros__parameters": {
                    "real_time_factor": 1.0, "qtm_port": self.ports[i - 1],
                    "ground_truth_divisor": 150, "dbus_socket": str(self.bus(i)),
                    "seed": self.seed + i, "ble_names": [s.ble_name for s in robot.struts]}}  # fmt: skip
            params_file.write_text(params_yaml(params))
        chosen = robots or list(range(1, self.n + 1))
        for i in chosen:
            self.nodes[self.robots[i - 1].namespace] = {}
            self.start_node(i, "tensegrity_sim", "sim_lab")
        for i in chosen:
            assert wait_until(self.bus(i).exists, timeout=90), f"robot {i}'s D-Bus did not come up"
        for i in chosen:
            for package, executable in ROBOT_NODES:
                self.start_node(i, package, executable)

    def start_node(self, i: int, package: str, executable: str) -> NodeProcess:
        """Robot ``i``'s node under its namespace (again: a restart, e.g. of its driver)."""
        ns = self.robots[i - 1].namespace
        env = ({"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={self.bus(i)}"}
               if executable == "motor_driver" else None)  # fmt: skip
        node = self.graph.start(package, executable, env=env, name=f"{executable}_{i}", args=[
            "--ros-args", "-r", f"__ns:={ns}", "--params-file", str(self.tmp / "fleet_params.yaml")])
        self.nodes[ns][executable] = node
        return node

    def start_planner(self, **overrides: Any) -> NodeProcess:
        """The planner at the root over every robot of the fleet."""
        planner = {**self.planner, "robots": [r.name for r in self.robots],
                   "results_dir": str(self.results), "recentre": False, **overrides}  # fmt: skip
        path = self.tmp / "planner.yaml"
        path.write_text(params_yaml({"map_elites": {"ros__parameters": planner}}))
        return self.graph.start("tensegrity_qd", "map_elites", name="map_elites",
                                args=["--ros-args", "--params-file", str(path)])  # fmt: skip

    def records(self, experiment: str) -> list[dict[str, Any]]:
        """The experiment's trials.jsonl."""
        path = self.results / experiment / "trials.jsonl"
        return [json.loads(x) for x in path.read_text().splitlines()]
