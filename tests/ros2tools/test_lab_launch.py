"""`ros2 launch tensegrity_bringup lab.launch.py` (the real lab's graph) against the simulated lab.

The simulated lab runs on its own (`ros2 run tensegrity_sim sim_lab`, real time, its QTM server
and BLE struts standing in for the lab's); lab.launch.py starts the real lab's graph with a copy
of the shipped lab.yaml pointed at them (wall clock, QTM time mapped by the bridge, no lockstep).
The planner stays up after its experiment (exit_when_done false), so this one graph serves:
`ros2 node list`, `ros2 node info`, `ros2 topic hz` at the configured stream rate, `ros2 param
dump` of every node, `ros2 action send_goal /motors/drive` (the motors run, then stop),
`ros2 service call /qd/query`; then SIGINT to `ros2 launch` stops it in order with no ERROR and
no traceback. Last, `ros2 run PKG EXE --ros-args --params-file ...` starts every node executable
(each from its own dump: the dump loads back, parameter for parameter), and stops on SIGINT.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from harness import free_port, share
from ros2tools.cli import Launched, Ros2, error_lines, graph_yaml_names, group_alive, node_names

pytestmark = [pytest.mark.integration, pytest.mark.slow]

EXPERIMENT = "lab"
DIVISOR = 10  # the lab's stream here: FrequencyDivisor:10 = 30 Hz of the 300 Hz camera
TIMEOUT = 180.0


@dataclass
class LabLaunch:
    """The simulated lab (ros2 run) and the real lab's launched graph."""

    ros2: Ros2
    domain: int
    lab: Launched
    launch: Launched
    results: Path
    dumps: dict[str, Path] = field(default_factory=dict)


def lab_params(tmp: Path, port: int, results: Path) -> Path:
    """The shipped lab.yaml pointed at the simulated lab (its copy in ``tmp``)."""
    params = yaml.safe_load(share("tensegrity_bringup", "config", "lab.yaml").read_text())
    params["qtm_bridge"]["ros__parameters"].update(
        port=port, stream_rate=f"FrequencyDivisor:{DIVISOR}", publish_poses=False)
    params["live_view"]["ros__parameters"]["port"] = free_port()
    params["map_elites"]["ros__parameters"].update(
        n_shared=1, n_arm=1, duration=2.0, cooldown=0.5, results_dir=str(results),
        experiment_id=EXPERIMENT, exit_when_done=False)  # fmt: skip
    path = tmp / "lab.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


@pytest.fixture(scope="module")
def lab(ros2: Ros2, module_domain: int, module_tmp: Path) -> Iterator[LabLaunch]:
    port, bus, results = free_port(), module_tmp / "bus" / "system_bus_socket", module_tmp / "results"
    sim = module_tmp / "sim_lab.yaml"
    sim.write_text(yaml.safe_dump({"sim_lab": {"ros__parameters": {
        "real_time_factor": 1.0, "qtm_port": port, "dbus_socket": str(bus), "seed": 2}}}))  # fmt: skip
    lab_sim = ros2.start(module_domain, module_tmp / "sim_lab.log", "run", "tensegrity_sim",
                         "sim_lab", "--ros-args", "--params-file",
                         str(share("tensegrity_bringup", "config", "sim_lab.yaml")),
                         "--params-file", str(sim))  # fmt: skip
    launch = None
    try:
        assert lab_sim.wait_for("sim_lab ready", TIMEOUT), lab_sim.log()[-3000:]
        launch = ros2.start(module_domain, module_tmp / "launch.log", "launch",
                            "tensegrity_bringup", "lab.launch.py",
                            f"params:={lab_params(module_tmp, port, results)}",
                            env={"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={bus}"})  # fmt: skip
        yield LabLaunch(ros2, module_domain, lab_sim, launch, results)
    finally:
        if launch is not None:
            if launch.alive():
                launch.interrupt(90)
            launch.close()
        if lab_sim.alive():
            lab_sim.interrupt_group()
            lab_sim.wait(60)
        lab_sim.close()
        ros2.stop_daemon(module_domain)


def test_node_list_is_the_lab_graph_plus_the_sim(lab: LabLaunch) -> None:
    expected = graph_yaml_names(share("tensegrity_bringup", "config", "lab_graph.yaml")) | {"/sim_lab"}
    deadline, names = time.monotonic() + TIMEOUT, []
    while time.monotonic() < deadline and lab.launch.alive():
        names = node_names(lab.ros2.run(lab.domain, "node", "list", "--no-daemon",
                                        "--spin-time", "2").stdout)  # fmt: skip
        if expected <= set(names):
            break
        time.sleep(1.0)
    assert set(names) == expected and len(names) == len(set(names)), (names, lab.launch.log()[-4000:])


def node_info(lab: LabLaunch, name: str, *items: str) -> str:
    """`ros2 node info NAME` once it lists every item (a node still starting lists fewer)."""
    return lab.ros2.until(lab.domain, "node", "info", name, "--no-daemon", "--spin-time", "2",
                          ready=lambda out: all(item in out for item in items))  # fmt: skip


def test_node_info(lab: LabLaunch) -> None:
    items = ("/qd/trial: tensegrity_msgs/msg/TrialRecord", "/qd/query: tensegrity_msgs/srv/QueryArchive",
             "/motors/drive: tensegrity_msgs/action/DriveMotors")  # fmt: skip
    planner = node_info(lab, "/map_elites", *items)
    assert all(item in planner for item in items), planner
    assert "/motors/drive" in planner.split("Action Clients:")[1], planner
    driver = node_info(lab, "/motor_driver", "/motors/drive: tensegrity_msgs/action/DriveMotors")
    assert "/motors/drive: tensegrity_msgs/action/DriveMotors" in driver.split("Action Servers:")[1], driver
    assert "/motors/state: tensegrity_msgs/msg/MotorState" in driver.split("Publishers:")[1], driver


def test_topic_hz_is_the_configured_stream_rate(lab: LabLaunch) -> None:
    # on the lab's camera time (-s: sim_lab's /clock): a sim starved of CPU falls behind real
    # time (wall-clock rates of 25-32 Hz seen under load), its stream rate does not
    hz = lab.ros2.start(lab.domain, lab.launch.log_path.with_name("hz.log"), "topic", "hz",
                        "-s", "--window", "60", "/mocap/rigid_bodies")  # fmt: skip
    try:
        deadline, rates = time.monotonic() + 60, []
        while time.monotonic() < deadline and len(rates) < 5 and hz.alive():
            rates = [float(r) for r in re.findall(r"average rate: ([0-9.]+)", hz.log())]
            time.sleep(0.5)
    finally:
        hz.interrupt(15)
    expected = 300.0 / DIVISOR
    print(f"ros2 topic hz /mocap/rigid_bodies: {rates} (configured {expected:g} Hz)")
    assert rates and abs(rates[-1] - expected) < 0.1 * expected, rates


def param_dump(lab: LabLaunch, name: str) -> tuple[str, dict]:
    """`ros2 param dump NAME` (again when discovery or its parameter service was too slow)."""

    def full(out: str) -> bool:
        dump = yaml.safe_load(out)
        return isinstance(dump, dict) and bool(dump.get(name, {}).get("ros__parameters"))

    text = lab.ros2.until(lab.domain, "param", "dump", name, "--no-daemon", ready=full, timeout=90)
    return text, yaml.safe_load(text)


def test_param_dump_of_every_node(lab: LabLaunch, module_tmp: Path) -> None:
    names = sorted(graph_yaml_names(share("tensegrity_bringup", "config", "lab_graph.yaml")) | {"/sim_lab"})
    folder = module_tmp / "dumps"
    folder.mkdir()
    for name in names:
        text, dump = param_dump(lab, name)
        assert list(dump) == [name] and "use_sim_time" in dump[name]["ros__parameters"], text[:500]
        path = folder / f"{name.strip('/')}.yaml"
        path.write_text(text)
        lab.dumps[name] = path


def test_action_send_goal_drives_then_stops(lab: LabLaunch) -> None:
    assert lab.launch.wait_for(f"experiment {EXPERIMENT} done", TIMEOUT), lab.launch.log()[-4000:]
    out = lab.ros2.ok(lab.domain, "action", "send_goal", "--feedback", "/motors/drive",
                      "tensegrity_msgs/action/DriveMotors",
                      "{speeds: [200, 180, 220], duration: {sec: 1, nanosec: 0}}", timeout=90)  # fmt: skip
    assert "Goal accepted" in out and "SUCCEEDED" in out, out
    assert re.search(r"elapsed: 0\.\d+", out), f"no feedback while the motors ran:\n{out}"
    assert re.search(r"status: 0\b", out) and "speeds:" in out, out
    assert lab.launch.wait_for("drive [200, 180, 220] for 1.000 s ended: done", 10)
    # again until it exits 0: without the daemon, discovery within one try may miss the topic
    # under load (CI rehearsal: "topic [/motors/state] does not appear to be published yet")
    state = yaml.safe_load(lab.ros2.until(lab.domain, "topic", "echo", "--once", "--no-daemon",
                                          "/motors/state", timeout=60).split("\n---")[0])  # fmt: skip
    assert list(state["speeds"]) == [0, 0, 0] and list(state["confirmed_speeds"]) == [0, 0, 0], state


def test_service_call_query(lab: LabLaunch) -> None:
    out = lab.ros2.ok(lab.domain, "service", "call", "/qd/query", "tensegrity_msgs/srv/QueryArchive",
                      "{query: 1, arm: random, dx: 0.0, dy: 0.0, dpsi: 0.0}")  # fmt: skip
    assert "found=True" in out, out


def test_sigint_stops_every_node_without_errors(lab: LabLaunch) -> None:
    code = lab.launch.interrupt(120)  # as `kill -INT`: launch signals every node itself
    log = lab.launch.log()
    assert error_lines(log) == [], "\n".join(error_lines(log)) + "\n" + log[-6000:]
    for name in ("map_elites", "motor_driver", "qtm_bridge", "behavior_descriptor",
                 "trial_recorder", "viz_publisher", "live_view"):  # fmt: skip
        assert re.search(rf"\[{name}-\d+\]: process has finished cleanly", log), name
    assert "all struts commanded to 0 and acknowledged" in log
    assert code == 0, f"ros2 launch exited {code}"
    assert not group_alive(lab.launch.process.pid)
    lab.lab.interrupt_group()
    assert lab.lab.wait(60) == 0, lab.lab.log()[-3000:]
    assert error_lines(lab.lab.log()) == [], lab.lab.log()[-3000:]


# Node executables with no node in the lab graph: their shipped config, plus what they need.
OTHERS = {
    "/replay": ("tensegrity_qd", "replay", "replay.yaml"),
    "/navigator": ("tensegrity_nav", "navigator", "navigator.yaml"),
}
PACKAGES = {"/sim_lab": "tensegrity_sim", "/motor_driver": "tensegrity_driver",
            "/qtm_bridge": "mocap_bridge", "/behavior_descriptor": "tensegrity_qd",
            "/trial_recorder": "tensegrity_qd", "/map_elites": "tensegrity_qd",
            "/viz_publisher": "tensegrity_live", "/live_view": "tensegrity_live"}  # fmt: skip
CHANGED = {"/map_elites": {"results_dir", "server_timeout"}, "/live_view": {"port"}}  # set anew: not the dump's


def test_ros2_run_every_node_executable_from_its_params_file(lab: LabLaunch, module_tmp: Path) -> None:
    assert lab.dumps, "no dumps (test_param_dump_of_every_node failed)"
    assert not lab.launch.alive() and not lab.lab.alive()
    exp = lab.results / EXPERIMENT
    started: dict[str, Launched] = {}
    try:
        for name, path in lab.dumps.items():
            args = ["run", PACKAGES[name], name.strip("/"), "--ros-args", "--params-file", str(path)]
            if name == "/map_elites":  # a new experiment elsewhere (the dump's is complete)
                args += ["-p", f"results_dir:={module_tmp / 'run'}", "-p", "server_timeout:=900.0"]
            if name == "/live_view":
                args += ["-p", f"port:={free_port()}"]
            started[name] = lab.ros2.start(lab.domain, module_tmp / f"run_{name.strip('/')}.log", *args)
        for name, (package, exe, config) in OTHERS.items():
            args = ["run", package, exe, *([str(exp)] if exe == "replay" else []), "--ros-args",
                    "--params-file", str(share(package, "config", config))]  # fmt: skip
            if exe == "replay":
                args += ["-p", "loop:=true"]  # stays up to be listed
            if exe == "navigator":
                args += ["-p", f"experiment_dir:={exp}", "-p", f"results_dir:={module_tmp / 'nav'}"]
            started[name] = lab.ros2.start(lab.domain, module_tmp / f"run_{exe}.log", *args)
        expected = set(started)
        deadline, names = time.monotonic() + TIMEOUT, []
        while time.monotonic() < deadline:
            names = node_names(lab.ros2.run(lab.domain, "node", "list", "--no-daemon",
                                            "--spin-time", "2").stdout)  # fmt: skip
            if expected <= set(names):
                break
            time.sleep(1.0)
        dead = {n: s.log()[-1500:] for n, s in started.items() if not s.alive()}
        assert expected <= set(names), (sorted(expected - set(names)), dead)
        for name, path in lab.dumps.items():  # every parameter as dumped
            again = param_dump(lab, name)[1]
            before = yaml.safe_load(path.read_text())[name]["ros__parameters"]
            after = again[name]["ros__parameters"]
            differ = {k for k in before if before[k] != after.get(k)} - CHANGED.get(name, set())
            assert not differ, {k: (before[k], after.get(k)) for k in differ}
    finally:
        for process in started.values():
            if process.alive():
                process.interrupt_group()
        codes = {}
        for name, process in started.items():
            try:
                codes[name] = process.wait(60)
            except TimeoutError:
                codes[name] = None
            process.close()
    assert all(code == 0 for code in codes.values()), codes
