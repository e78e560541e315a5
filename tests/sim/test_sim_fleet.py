"""`sim_lab` hosting a fleet (``robots: 2``) against the real clients (issue 27).

One lab process, two robots each in its own physics world: the real qtm-rt SDK reads all six
bodies from one stream at the camera rate; bleak's real BlueZ backend finds, connects to and
drives all six struts on the one bus, each moving its own robot only; a driver that hangs or dies
stops its own robot's motors (the strut watchdog and the central-loss stop), the other robot
drives on; each robot's ground truth is under its namespace. The determinism test runs the whole
lockstep path twice: two namespaced motor drivers on a fixed drive script, each robot's bodies'
trajectories identical between the runs and equal to its physics alone.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from harness import Graph, NodeProcess, reserve_domain_id, share, wait_until
from sim.sim_clients import LabProbe, free_port, qtm_connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "driver"))

from ros_client import DriverClient, stamp_s

from tensegrity_sim.ble_struts import COMMAND_UUID, TELEMETRY_UUID, telemetry_text
from tensegrity_sim.fleet_layout import fleet_layout

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(shutil.which("dbus-daemon") is None, reason="needs dbus-daemon (dbus)"),
]

ROBOTS = fleet_layout(2)
BODIES = [b for r in ROBOTS for b in r.bodies]
STRUTS = {name: address for r in ROBOTS for name, address in zip(r.ble_names, r.addresses,
                                                                  strict=True)}  # fmt: skip
MOVING_SPEEDS = (255, 255, 130)  # moves the default robot 46-105 mm in 2 s (test_sim_lab_node)
# The fixture's struts stop a motor 1.5 s after its last command (the contract's default is 0.5 s:
# a test process starved on a loaded machine, load 23, missed that with 0.15 s keep-alives)
WATCHDOG_S = 1.5
KEEP_ALIVE_S = 0.1


@dataclass
class Fleet:
    """The shared two-robot lab and the test process's clients of it."""

    process: NodeProcess
    probes: list[LabProbe]  # per robot: its /robot_i/sim/* ground truth
    qtm_port: int
    dbus_socket: Path


def start_fleet_lab(graph: Graph, folder: Path, **parameters: Any) -> tuple[NodeProcess, int, Path]:
    """A two-robot sim_lab on a free QTM port and a private bus (waits until ready)."""
    port, sock = free_port(), folder / "bus.sock"
    params: dict[str, Any] = {"robots": 2, "qtm_port": port, "dbus_socket": str(sock),
                              "noise": "none", "seed": 0}  # fmt: skip
    params.update(parameters)
    process = graph.start("tensegrity_sim", "sim_lab", parameters=params)
    assert process.wait_for_log("sim_lab ready", timeout=60.0), process.log()
    return process, port, sock


@pytest.fixture(scope="module")
def fleet() -> Iterator[Fleet]:
    """One two-robot sim_lab (RTF 1, ground truth every 3rd frame, struts' watchdog 1.5 s)."""
    folder = Path(tempfile.mkdtemp(prefix="tqd_fleet_", dir="/tmp"))
    with reserve_domain_id() as domain, pytest.MonkeyPatch.context() as mp:
        (folder / "logs").mkdir()
        graph = Graph(domain, folder / "logs")
        probes: list[LabProbe] = []
        try:
            process, port, sock = start_fleet_lab(graph, folder, ground_truth_divisor=3,
                                                  ble_watchdog_timeout=WATCHDOG_S,
                                                  fleet_file=str(folder / "fleet.yaml"))  # fmt: skip
            mp.setenv("DBUS_SYSTEM_BUS_ADDRESS", f"unix:path={sock}")
            for r in ROBOTS:
                probes.append(LabProbe(domain, r.topic("sim/rigid_bodies"),
                                       r.topic("sim/robot_pose"), probe_name=f"probe_{r.index}"))  # fmt: skip
            for probe in probes:
                assert probe.wait_ready(30.0), process.log()
            yield Fleet(process, probes, port, sock)
        finally:
            for probe in probes:
                probe.close()
            graph.stop_all()
            shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(autouse=True)
def _show_lab_log_on_failure(request: pytest.FixtureRequest) -> Iterator[None]:
    yield
    failed = getattr(getattr(request.node, "rep_call", None), "failed", False)
    shared = request.node.funcargs.get("fleet")
    if failed and isinstance(shared, Fleet):
        print(f"\n===== sim_lab log =====\n{shared.process.log()[-15000:]}")


def moved(probe: LabProbe, t0: float, t1: float) -> tuple[float, float]:
    """Planar distance (m) and |yaw change| (rad) of a robot between sim times t0 and t1."""
    a, b = probe.pose_at(t0), probe.pose_at(t1)
    dyaw = math.atan2(math.sin(b.yaw - a.yaw), math.cos(b.yaw - a.yaw))
    return math.hypot(b.x - a.x, b.y - a.y), abs(dyaw)


def seen(fleet: Fleet) -> float:
    """The newest sim time every robot's ground truth has reached at the test."""
    return min(p.latest_sim_time() for p in fleet.probes)


def is_moving(d: tuple[float, float]) -> bool:
    # 5 mm / 2 deg: a driven robot moved 19-105 mm in the 1.5-2 s windows (19.4 mm failed the
    # former 20 mm bound once), a stopped one 0.01-0.02 mm (is_still: < 2 mm)
    return d[0] > 0.005 or d[1] > math.radians(2.0)


def is_still(d: tuple[float, float]) -> bool:
    return d[0] < 0.002 and d[1] < math.radians(0.5)


# ----------------------------------------------------------------------------- QTM


@pytest.mark.timeout(90)
def test_qtm_rt_reads_every_robots_bodies_from_one_stream(fleet: Fleet) -> None:
    async def run() -> tuple[str, list[Any], float]:
        stream = await qtm_connect(fleet.qtm_port)
        xml_6d = await stream.connection.get_parameters(["6d"])
        await stream.stream(components=("6d",))
        await stream.wait_frames(30, timeout=10.0)  # streaming: time the steady rate from here
        t0, n0 = time.monotonic(), len(stream.frames)
        await stream.wait_frames(n0 + 900, timeout=30.0)
        wall = time.monotonic() - t0
        await stream.connection.stream_frames_stop()
        stream.connection.disconnect()
        return xml_6d.decode(), stream.frames[n0 : n0 + 900], wall

    xml_6d, frames, wall = asyncio.run(run())
    names = [b.findtext("Name") for b in ET.fromstring(xml_6d).iter("Body")]
    assert names == BODIES
    numbers = np.array([f.number for f in frames])
    assert np.all(np.diff(numbers) == 1), "frame numbers are not consecutive"
    fps = len(frames) / wall
    print(f"qtm-rt: {len(names)} bodies {names}, {len(frames)} frames in {wall:.2f} s wall = "
          f"{fps:.1f} frames/s")  # fmt: skip
    stamps = np.array([f.timestamp for f in frames])
    assert np.all(np.abs(stamps - numbers * 1e6 / 300.0) <= 1.0), "timestamp != frame / 300 s"
    # real time: the camera rate in wall time, never faster; slower only on a loaded machine
    # (the figure is printed; 55/s seen at load 26, 290-300/s quieter)
    assert 30.0 < fps < 310.0
    assert all(f.positions.shape == (6, 3) and np.isfinite(f.positions).all() for f in frames)
    # each robot's bodies in its own arena, 3 m apart, and equal to that robot's ground truth
    centroids = np.array([[f.positions[3 * i : 3 * i + 3].mean(axis=0) for i in range(2)]
                          for f in frames])  # fmt: skip
    assert np.all(np.abs(centroids[:, 0, :2]) < 1.0)
    assert np.all(np.abs(centroids[:, 1, :2] - [3.0, 0.0]) < 1.0)
    worst, matched = 0.0, 0
    for i, probe in enumerate(fleet.probes):
        truth = probe.truth_frames()
        for f in frames:
            msg = truth.get(f.number)
            if msg is None:
                continue
            matched += 1
            assert [b.name for b in msg.bodies] == list(ROBOTS[i].bodies)
            for k, body in enumerate(msg.bodies):
                p = body.pose.position
                worst = max(worst, float(np.abs(f.positions[3 * i + k] - [p.x, p.y, p.z]).max()))
    assert matched >= 0.5 * 2 * len(frames) / 3, f"{matched} frames matched ground truth"
    assert worst < 1e-4, worst


# ----------------------------------------------------------------------------- BLE


async def keep_driving(clients: dict[str, Any], speeds: dict[str, int], until: Callable[[], bool],
                       timeout: float = 30.0) -> None:  # fmt: skip
    """Write each strut's speed every KEEP_ALIVE_S (the driver's keep-alive) until ``until()``."""
    deadline = time.monotonic() + timeout
    while not until():
        assert time.monotonic() < deadline, "sim time did not advance"
        for name, client in clients.items():  # without response, as a keep-alive loop would
            await client.write_gatt_char(COMMAND_UUID, str(speeds.get(name, 0)).encode(),
                                         response=False)  # fmt: skip
        await asyncio.sleep(KEEP_ALIVE_S)


def robot_speeds(index: int, speeds: tuple[int, int, int]) -> dict[str, int]:
    """Strut name -> speed for robot ``index`` (1-based), the other robots at 0."""
    return dict(zip(ROBOTS[index - 1].ble_names, speeds, strict=True))


@pytest.mark.timeout(120)
def test_bleak_drives_each_robot_by_its_own_struts(fleet: Fleet) -> None:
    from bleak import BleakClient, BleakScanner

    p1, p2 = fleet.probes

    async def run() -> dict[str, Any]:
        devices = await BleakScanner.discover(timeout=2.0)
        found = {d.name: d.address for d in devices if d.name in STRUTS}
        clients = {name: BleakClient(found[name]) for name in STRUTS if name in found}
        telemetry: dict[str, list[bytes]] = {name: [] for name in clients}
        out: dict[str, Any] = {"found": found}
        try:
            for name, client in clients.items():
                await client.connect()
                await client.start_notify(
                    TELEMETRY_UUID, lambda _c, d, n=name: telemetry[n].append(bytes(d))
                )
            out["connected"] = [c.is_connected for c in clients.values()]
            for index in (1, 2):  # robot 1 driven, robot 2 still; then the other way round
                speeds = robot_speeds(index, MOVING_SPEEDS)
                t0 = max(p.latest_sim_time() for p in fleet.probes) + 0.3  # past the start
                await keep_driving(clients, speeds, lambda t=t0: seen(fleet) >= t + 2.0)
                out[f"robot {index} driven"] = (moved(p1, t0, t0 + 2.0), moved(p2, t0, t0 + 2.0))
                out[f"telemetry {index}"] = {n: t[-1] if t else b"" for n, t in telemetry.items()}
                for client in clients.values():
                    await client.write_gatt_char(COMMAND_UUID, b"0", response=True)
                await p1.wait_sim_time(seen(fleet) + 1.0, timeout=60.0)  # it coasts to a stop
        finally:
            for client in clients.values():
                if client.is_connected:
                    await client.write_gatt_char(COMMAND_UUID, b"0", response=True)
                    await client.disconnect()
        return out

    out = asyncio.run(run())
    for index in (1, 2):
        (d1, y1), (d2, y2) = out[f"robot {index} driven"]
        print(f"robot {index}'s struts at {MOVING_SPEEDS} for 2 s: robot 1 {d1 * 1e3:.1f} mm "
              f"{math.degrees(y1):.1f} deg, robot 2 {d2 * 1e3:.2f} mm {math.degrees(y2):.2f} deg")  # fmt: skip
    assert out["found"] == STRUTS  # all six, at the fleet's own addresses
    assert out["connected"] == [True] * 6
    one_moves, two_still = out["robot 1 driven"]
    one_still, two_moves = out["robot 2 driven"]
    assert is_moving(one_moves) and is_still(two_still)
    assert is_moving(two_moves) and is_still(one_still)
    for index in (1, 2):
        expected = {n: telemetry_text(s) for n, s in robot_speeds(index, MOVING_SPEEDS).items()}
        notified = out[f"telemetry {index}"]
        assert {n: notified[n] for n in expected} == expected


DRIVER_SCRIPT = textwrap.dedent("""
    import asyncio, sys
    from bleak import BleakClient, BleakScanner
    COMMAND = sys.argv[1]
    SPEEDS = dict(zip(sys.argv[2].split(","), sys.argv[3].split(",")))
    async def main():
        devices = await BleakScanner.discover(timeout=2.0)
        found = {d.name: d.address for d in devices}
        clients = [(BleakClient(found[n]), s) for n, s in SPEEDS.items()]
        for client, _ in clients:
            await client.connect()
        print("driving", flush=True)
        while True:
            for client, speed in clients:
                await client.write_gatt_char(COMMAND, speed.encode(), response=False)
            await asyncio.sleep(0.1)
    asyncio.run(main())
""")


def start_driver(index: int, sock: Path) -> subprocess.Popen[str]:
    """A driver process (bleak) keeping robot ``index``'s struts at MOVING_SPEEDS."""
    import os

    env = dict(os.environ, DBUS_SYSTEM_BUS_ADDRESS=f"unix:path={sock}")
    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER_SCRIPT, COMMAND_UUID, ",".join(ROBOTS[index - 1].ble_names),
         ",".join(str(s) for s in MOVING_SPEEDS)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip() == "driving", line + proc.stdout.read() if proc.poll() is not None else line
    return proc


@pytest.mark.timeout(150)
def test_a_driver_that_hangs_or_dies_stops_its_own_robot_only(fleet: Fleet) -> None:
    """Robot 1's driver (its own process) hangs (SIGSTOP: no keep-alive, the link stays), then
    dies (SIGKILL: its bus connection closes): each time robot 1's struts stop their motors,
    robot 2 (driven by this process) drives on."""
    from bleak import BleakClient, BleakScanner

    p1, p2 = fleet.probes
    out: dict[str, Any] = {}
    log_start = len(fleet.process.log())

    async def run() -> None:
        devices = await BleakScanner.discover(timeout=2.0)
        found = {d.name: d.address for d in devices}
        names = ROBOTS[1].ble_names
        clients = {n: BleakClient(found[n]) for n in names}
        speeds = robot_speeds(2, MOVING_SPEEDS)
        try:
            for client in clients.values():
                await client.connect()
            for how, sig in (("hung", signal.SIGSTOP), ("died", signal.SIGKILL)):
                driver = start_driver(1, fleet.dbus_socket)
                try:
                    t0 = seen(fleet) + 0.3
                    await keep_driving(clients, speeds, lambda t=t0: seen(fleet) >= t + 1.5)
                    both = (moved(p1, t0, t0 + 1.5), moved(p2, t0, t0 + 1.5))
                    driver.send_signal(sig)
                    t_sig = max(p.latest_sim_time() for p in fleet.probes)
                    # the watchdog (1.5 s wall, >= 1.5 s sim at RTF 1), then the robot coasts
                    # (paper2020: < 0.7 s): look from +2.5 s
                    await keep_driving(clients, speeds, lambda t=t_sig: seen(fleet) >= t + 4.0)
                    after = (moved(p1, t_sig + 2.5, t_sig + 4.0), moved(p2, t_sig + 2.5, t_sig + 4.0))
                    out[how] = (both, after)
                    # robot 2 to 0 before this loop stops writing (the next driver's start
                    # blocks it): else its own watchdog stops it and latches until a 0
                    for client in clients.values():
                        await client.write_gatt_char(COMMAND_UUID, b"0", response=True)
                finally:
                    driver.kill()
                    driver.wait(timeout=10)
        finally:
            for client in clients.values():
                if client.is_connected:
                    await client.disconnect()

    asyncio.run(run())
    for how in ("hung", "died"):
        (m1, m2), (a1, a2) = out[how]
        print(f"driver of robot 1 {how}: before robot 1 {m1[0] * 1e3:.1f} mm, robot 2 "
              f"{m2[0] * 1e3:.1f} mm; 2.5-4 s after: robot 1 {a1[0] * 1e3:.2f} mm "
              f"{math.degrees(a1[1]):.2f} deg, robot 2 {a2[0] * 1e3:.1f} mm")  # fmt: skip
        assert is_moving(m1) and is_moving(m2), how
        assert is_still(a1), how  # its struts stopped its motors
        assert is_moving(a2), how  # the other robot drove on
    log = fleet.process.log()[log_start:]
    assert "Traceback" not in log
    for name in ROBOTS[0].ble_names:  # the hung driver: its struts' own watchdog stopped them
        assert f"strut {name}: motor stopped (watchdog: no command" in log, log
        assert f"strut {name}: central" in log and "went away" in log, log  # the dead one
    for name in ROBOTS[1].ble_names:  # robot 2's struts fed all along
        assert f"strut {name}: motor stopped" not in log, log


# ----------------------------------------------------------------------------- namespaces


@pytest.mark.timeout(60)
def test_every_robot_has_its_own_topics_and_the_lab_one_clock(fleet: Fleet) -> None:
    node = fleet.probes[0].node
    deadline = time.monotonic() + 20.0
    wanted = {f"/robot_{i}/{t}" for i in (1, 2) for t in (
        "sim/rigid_bodies", "sim/robot_pose", "sim/faults", "lab/interventions",
        "sim/lockstep/held")} | {"/clock"}  # fmt: skip
    topics: set[str] = set()
    while time.monotonic() < deadline and not wanted <= topics:
        topics = {name for name, _ in node.get_topic_names_and_types()}
        time.sleep(0.2)
    assert wanted <= topics, sorted(wanted - topics)
    root = {"/sim/rigid_bodies", "/sim/robot_pose", "/sim/faults", "/lab/interventions",
            "/sim/lockstep/held"}  # fmt: skip
    assert not root & topics, sorted(root & topics)  # nothing of a robot at the root
    subscribed = {f"/robot_{i}/{t}" for i in (1, 2) for t in (
        "sim/lockstep/hold", "sim/lockstep/rest", "mocap/rigid_bodies")}  # fmt: skip
    for topic in subscribed:
        assert node.count_subscribers(topic) >= 1, topic


@pytest.mark.timeout(60)
def test_faults_are_per_robot_at_runtime(fleet: Fleet) -> None:
    probe = fleet.probes[0]
    (top,) = probe.set_params(motor_gains=[0.5, 0.5, 0.5])
    assert not top.successful and "robot_<i>.motor_gains" in top.reason
    (bad,) = probe.set_params(**{"robot_2.motor_gains": [0.5, 0.5]})
    assert not bad.successful and "3 values" in bad.reason
    probe.set_faults(**{"robot_2.motor_gains": [1.0, 0.0, 1.0]})
    probe.set_faults(**{"robot_2.motor_gains": [1.0, 1.0, 1.0]})
    assert fleet.process.wait_for_log("robot_2: robot damage now", 5.0)
    assert "robot_1: robot damage now" not in fleet.process.log()


def test_bad_fleet_parameters_are_refused_before_anything_starts(graph: Graph, tmp_path: Path) -> None:
    for params, message in (
        ({"robots": 0}, "robots must be an integer >= 1 (robots hosted), got 0"),
        ({"robots": 2, "bodies": ["a", "b", "c", "d", "e", "a"]}, "QTM body 'a' named twice"),
        ({"robots": 2, "ble_names": ["x"] * 6}, "BLE strut name 'x' named twice"),
        ({"robots": 2, "state_dir": str(tmp_path / "state")}, "state_dir / resume_after"),
    ):
        sock = tmp_path / f"bus{len(graph.nodes)}.sock"
        process = graph.start("tensegrity_sim", "sim_lab", parameters={
            "qtm_port": free_port(), "dbus_socket": str(sock), **params})  # fmt: skip
        process.process.wait(timeout=60)
        assert process.process.returncode == 2, process.log()
        assert f"sim_lab: cannot start: {message}" in process.log(), process.log()
        assert not sock.exists()  # nothing started


# ----------------------------------------------------------------------------- determinism

# A fixed drive script per robot: (rest before each drive, speeds, duration). The robots' drives
# overlap with different lengths, so each robot's holds fall inside the other's drives.
SCRIPT = {
    1: (0.5, [((240, 180, 130), 2.0), ((80, 230, 150), 1.5)]),
    2: (0.8, [((80, 230, 150), 2.5), ((240, 180, 130), 1.0)]),
}
FRAME_S = 1.0 / 300.0


class RobotDriverClient(DriverClient):
    """The test's client of one namespaced robot's motor driver (its action and state)."""

    def __init__(self, context: Any, namespace: str) -> None:
        from rclpy.action import ActionClient
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile

        from tensegrity_msgs.action import DriveMotors
        from tensegrity_msgs.msg import MotorState

        self.node = rclpy_node(context, f"fleet_client_{namespace}")
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.action = ActionClient(self.node, DriveMotors, f"/{namespace}/motors/drive")
        self.states: list[Any] = []
        self.feedback: list[Any] = []
        self.node.create_subscription(MotorState, f"/{namespace}/motors/state", self.states.append,
                                      QoSProfile(depth=10))  # fmt: skip
        self.spin_error = ""
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception as exc:  # reported with the drive that then times out
            self.spin_error = f"{type(exc).__name__}: {exc}"


def rclpy_node(context: Any, name: str) -> Any:
    import rclpy

    return rclpy.create_node(name, context=context)


def record_qtm(port: int, frames: list[Any], stop: threading.Event, divisor: int
               ) -> threading.Thread:  # fmt: skip
    """Stream every ``divisor``-th frame of the lab into ``frames`` (qtm-rt) until ``stop``."""

    async def run() -> None:
        stream = await qtm_connect(port)
        rate = "allframes" if divisor == 1 else f"frequencydivisor:{divisor}"
        await stream.connection.stream_frames(frames=rate, components=["6d"],
                                              on_packet=stream.on_packet)  # fmt: skip
        while not stop.is_set():
            frames[:] = stream.frames
            await asyncio.sleep(0.05)
        frames[:] = stream.frames
        await stream.connection.stream_frames_stop()
        stream.connection.disconnect()

    thread = threading.Thread(target=lambda: asyncio.run(run()), daemon=True)
    thread.start()
    return thread


def run_script(folder: Path, rtf: float, divisor: int, late: float = 0.0
               ) -> dict[int, dict[str, Any]]:  # fmt: skip
    """One run: a fleet lab (seed 5, the robot's noise) at ``rtf`` streaming every ``divisor``-th
    frame, each robot's motor driver under its namespace with the lockstep, the script (robot 1's
    second drive sent ``late`` wall s after its first ended); per robot its drives and its
    bodies' streamed frames from its first motors-on on."""
    import rclpy
    import yaml
    from rclpy.context import Context
    from std_msgs.msg import Float64

    from tensegrity_bringup.graph import dds_environment
    from tensegrity_common import LOCKSTEP_QOS, REST_TOPIC, robot_topic
    from tensegrity_qd.lab.fleet import fleet_params, load_fleet, params_yaml

    folder.mkdir(parents=True)
    (folder / "logs").mkdir()
    out: dict[int, dict[str, Any]] = {}
    with reserve_domain_id() as domain:
        graph = Graph(domain, folder / "logs")
        os.environ.update(dds_environment(os.environ))
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        clients: list[RobotDriverClient] = []
        frames: list[Any] = []
        stop = threading.Event()
        recorder: threading.Thread | None = None
        try:
            lab, port, sock = start_fleet_lab(graph, folder, noise="default", seed=5,
                                            real_time_factor=rtf,
                                            fleet_file=str(folder / "fleet.yaml"))  # fmt: skip
            recorder = record_qtm(port, frames, stop, divisor)
            base = yaml.safe_load(share("tensegrity_bringup", "config", "sim_lab.yaml").read_text())
            params = fleet_params(base, load_fleet(folder / "fleet.yaml"))  # the lab's own file
            (folder / "params.yaml").write_text(params_yaml(params))
            for r in ROBOTS:
                graph.start("tensegrity_driver", "motor_driver", name=f"driver_{r.index}",
                            env={"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={sock}"},
                            args=["--ros-args", "-r", f"__ns:=/{r.namespace}",
                                  "--params-file", str(folder / "params.yaml")])  # fmt: skip
                clients.append(RobotDriverClient(context, r.namespace))
            for client in clients:
                assert client.wait_connected(90.0), graph.logs()
            helper = rclpy_node(context, "fleet_schedule")
            rest_pubs = {r.index: helper.create_publisher(
                Float64, robot_topic(REST_TOPIC, r.namespace), LOCKSTEP_QOS) for r in ROBOTS}  # fmt: skip
            assert wait_until(lambda: all(p.get_subscription_count() for p in rest_pubs.values()),
                              30.0)  # fmt: skip
            failures: list[str] = []

            def drive(index: int, client: RobotDriverClient) -> None:
                rest, drives = SCRIPT[index]
                rest_pubs[index].publish(Float64(data=rest))  # the robot's schedule begins
                results = []
                try:
                    # as a planner does (its pre-flight): the first drive once the schedule holds
                    # (sent at once, its hold could reach the lab before the schedule does)
                    assert lab.wait_for_log(f"robot_{index}: deterministic schedule from", 60.0)
                    for n, (speeds, seconds) in enumerate(drives):
                        if n == 1 and index == 1:
                            time.sleep(late)  # a slow hand-off: robot 1 waits at its start
                        handle = client.send(list(speeds), seconds, timeout=60.0)
                        result = client.result(handle, timeout=120.0)
                        results.append((stamp_s(result.motors_on), stamp_s(result.motors_off),
                                        result.status, result.message))  # fmt: skip
                    # no drive of it is coming: as a planner does, it ends its schedule (else
                    # its next scheduled start would hold the lab, the other robot's drives too)
                    rest_pubs[index].publish(Float64(data=0.0))
                except Exception as exc:  # reported by the test thread
                    failures.append(f"robot {index}: {type(exc).__name__}: {exc} (client "
                                    f"spinning: {client._thread.is_alive()} "
                                    f"{client.spin_error})")  # fmt: skip
                out[index] = {"drives": results}

            threads = [threading.Thread(target=drive, args=(r.index, c))
                       for r, c in zip(ROBOTS, clients, strict=True)]  # fmt: skip
            for t in threads:
                t.start()
            for t in threads:
                t.join(timeout=300.0)
            if failures:
                print(graph.logs())
            assert not failures, failures
            last_off = max(d[1] for robot in out.values() for d in robot["drives"])
            assert wait_until(lambda: bool(frames) and frames[-1].number * FRAME_S > last_off + 0.1,
                              30.0)  # fmt: skip
        finally:
            stop.set()
            if recorder is not None:
                recorder.join(timeout=10.0)
            for client in clients:
                client.close()
            context.try_shutdown()
            graph.stop_all()
    by_number = {f.number: f for f in frames}
    for r in ROBOTS:
        rest, _ = SCRIPT[r.index]
        (on1, off1, *_), (on2, off2, *_) = out[r.index]["drives"]
        # the robot's own time: its first drive, the rest, then (after any wait at its
        # scheduled start, its world frozen) its second drive
        start2 = round(off1 / FRAME_S) + round(rest / FRAME_S)
        first, on2_frame = round(on1 / FRAME_S), round(on2 / FRAME_S)
        numbers = [*range(first, start2 + 1, divisor),
                   *range(on2_frame + divisor, round(off2 / FRAME_S) + 1, divisor)]  # fmt: skip
        waited = range(start2, on2_frame + 1, divisor)
        missing = [n for n in [*numbers, *waited] if n not in by_number]
        assert not missing, f"robot {r.index}: {len(missing)} frames missing from the stream"
        k = 3 * (r.index - 1)
        out[r.index]["positions"] = np.array([by_number[n].positions[k : k + 3] for n in numbers])
        out[r.index]["matrices"] = np.array([by_number[n].raw_matrices[k : k + 3]
                                             for n in numbers])  # fmt: skip
        out[r.index]["waited"] = np.array([by_number[n].positions[k : k + 3] for n in waited])
    return out


def physics_alone(index: int, seed: int) -> np.ndarray:
    """Robot ``index``'s bodies frame by frame of its own time in the physics alone, from its
    first motors-on to its last motors-off: its world reset with its seed ``rest`` before the
    first drive (the schedule's start), each drive ``rest`` after the previous one's end."""
    from tensegrity_sim.fleet_layout import robot_seed
    from tensegrity_sim.physics import TensegrityPhysics
    from tensegrity_sim.robots import load_robot

    robot = load_robot()
    noise = dataclasses.replace(robot.noise, tracking_noise_m=0.0)  # as sim_lab's default
    physics = TensegrityPhysics(robot.physics_config(sample_period=1.0), noise,
                                robot_seed(seed, index))  # fmt: skip
    rest, script = SCRIPT[index]
    commands: list[tuple[int, ...]] = [(0, 0, 0)] * round(rest / FRAME_S)
    for speeds, seconds in script:
        commands += [speeds] * round(seconds / FRAME_S) + [(0, 0, 0)] * round(rest / FRAME_S)
    commands = commands[: -round(rest / FRAME_S)]  # ends at the last motors-off
    out = []
    for n, speeds in enumerate([*commands, (0, 0, 0)]):
        if n >= round(rest / FRAME_S):
            out.append([b.position for b in physics.tracked_bodies()])
        physics.set_speeds(speeds)
        physics.step(FRAME_S)
    return np.array(out) + np.array([*ROBOTS[index - 1].centre, 0.0])


DIVISOR = 6  # the flat-out run's stream: every 6th frame (20 physics steps: threaded stepping)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_each_robot_is_deterministic_and_exact_against_its_physics(tmp_path: Path) -> None:
    """Two runs of one seed and one drive script through the real drivers' lockstep, one at 2x
    real time streaming every frame, one flat out streaming every 6th (the lab then steps its
    worlds in threads): each robot's bodies' trajectories are identical between the runs frame
    for frame, every drive exactly as long as asked and one rest after the previous one on the
    lab clock, and equal to its physics alone. In the flat-out run robot 1's second drive comes
    1.5 s (wall) late: the whole lab holds at its scheduled start (robot 2's drive too), so its
    start does not move on the lab clock. Robot 1 runs out of drives first and ends its schedule
    (as a planner does): its next scheduled start then does not hold robot 2's last drive."""
    runs = [run_script(tmp_path / "run_2x", 2.0, 1),
            run_script(tmp_path / "run_max", 0.0, DIVISOR, late=1.5)]
    for r in ROBOTS:
        rest, script = SCRIPT[r.index]
        for run in runs:
            drives = run[r.index]["drives"]
            assert [d[2] for d in drives] == [0] * len(script), drives
            for (on, off, _, _), (_, seconds) in zip(drives, script, strict=True):
                assert off - on == pytest.approx(seconds, abs=1e-6), (r.index, drives)
            # on the lab clock exactly one rest apart (the lab held at its start, however late)
            assert drives[1][0] - drives[0][1] == pytest.approx(rest, abs=1e-6), drives
            assert np.all(run[r.index]["waited"] == run[r.index]["waited"][0])  # it stood still
        a, b = runs[0][r.index], runs[1][r.index]
        ref = physics_alone(r.index, 5)
        assert a["positions"].shape == ref.shape and b["positions"].shape == ref[::DIVISOR].shape
        err = float(np.abs(a["positions"] - ref).max())
        err_b = float(np.abs(b["positions"] - ref[::DIVISOR]).max())
        travel = float(np.linalg.norm(a["positions"][-1].mean(axis=0) - a["positions"][0].mean(axis=0)))
        waits = [round((run[r.index]["drives"][1][0] - run[r.index]["drives"][0][1] - rest), 3)
                 for run in runs]  # fmt: skip
        print(f"robot {r.index}: {len(b['positions'])} streamed frames of the flat-out run equal "
              f"the 2x run's ({len(a['positions'])} frames; drives at "
              f"{[round(d[0], 3) for d in a['drives']]} / {[round(d[0], 3) for d in b['drives']]}"
              f" s, waited {waits} s at its second start), {travel * 1e3:.1f} mm travelled; vs "
              f"its physics alone {err * 1e3:.5f} / {err_b * 1e3:.5f} mm")  # fmt: skip
        assert waits == [0.0, 0.0], waits  # late or not: no wait at its start on the lab clock
        assert np.array_equal(a["positions"][::DIVISOR], b["positions"]), f"robot {r.index} differs"
        assert np.array_equal(a["matrices"][::DIVISOR], b["matrices"]), f"robot {r.index} differs"
        assert travel > 0.01, "the robot barely moved: no test"
        assert err < 1e-5 and err_b < 1e-5  # 0.01 mm (float32 wire: 2.4e-4 mm at 3 m)
