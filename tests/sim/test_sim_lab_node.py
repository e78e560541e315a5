"""`sim_lab` as its own process against the real clients: qtm-rt, bleak's BlueZ backend, rclpy.

Issue 3 "Done when": the real qtm-rt client gets 300 Hz (sim time) frames equal to the physics
ground truth; bleak finds, connects to and writes to all three struts and the motors turn in the
physics; every fault injection (set at runtime through the parameter service) is visible to the
client; stopping the lab leaves no child process or listening port; the same seed reproduces the
ground truth. Most checks share one lab process (module scope, its own ROS domain).
"""

from __future__ import annotations

import asyncio
import math
import shutil
import signal
import subprocess
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from harness import Graph, NodeProcess, reserve_domain_id, wait_until
from sim.sim_clients import (
    LabProbe,
    child_pids,
    free_port,
    port_accepts,
    process_running,
    qtm_connect,
    qtm_connect_retry,
    qualisys_euler_matrix,
    quaternion_matrix,
    raw_stream_reply,
    rotation_angle,
)

from tensegrity_sim.ble_struts import COMMAND_UUID, TELEMETRY_UUID, telemetry_text

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(shutil.which("dbus-daemon") is None, reason="needs dbus-daemon (dbus)"),
]

BODIES = ["strut_1", "strut_2", "strut_3"]
STRUTS = ["TQD-Strut-1", "TQD-Strut-2", "TQD-Strut-3"]
ADDRESSES = ["C0:FF:EE:00:00:01", "C0:FF:EE:00:00:02", "C0:FF:EE:00:00:03"]
FRAME_US = 1e6 / 300.0


@dataclass
class Lab:
    """The shared sim_lab process and the test process's clients of it."""

    process: NodeProcess
    probe: LabProbe
    qtm_port: int
    dbus_socket: Path
    graph: Graph


def start_lab(
    graph: Graph,
    folder: Path,
    wait: bool = True,
    args: Sequence[str] = (),
    **parameters: Any,
) -> tuple[NodeProcess, int, Path]:
    """Start sim_lab on a free QTM port and a private bus socket in `folder` (wait until ready)."""
    port = free_port()
    sock = folder / "bus.sock"
    assert len(str(sock)) < 100, sock
    params: dict[str, Any] = {"qtm_port": port, "dbus_socket": str(sock), "noise": "none"}
    params["seed"] = 0
    params.update(parameters)
    process = graph.start("tensegrity_sim", "sim_lab", parameters=params, args=args)
    if wait:
        assert process.wait_for_log("sim_lab ready", timeout=30.0), process.log()
    return process, port, sock


@pytest.fixture(scope="module")
def lab() -> Iterator[Lab]:
    """One sim_lab (RTF 1, ground truth every frame) on a domain reserved for this module."""
    folder = Path(tempfile.mkdtemp(prefix="tqd_simlab_", dir="/tmp"))
    with reserve_domain_id() as domain, pytest.MonkeyPatch.context() as mp:
        (folder / "logs").mkdir()
        graph = Graph(domain, folder / "logs")
        probe: LabProbe | None = None
        try:
            # The tests drive the struts by hand, without keep-alives: firmware without watchdog.
            process, port, sock = start_lab(
                graph, folder, ground_truth_divisor=1, ble_watchdog_timeout=0.0
            )
            # bleak keeps one bus connection per loop: point it at the lab's bus before any use.
            mp.setenv("DBUS_SYSTEM_BUS_ADDRESS", f"unix:path={sock}")
            probe = LabProbe(domain)
            assert probe.wait_ready(20.0), process.log()
            yield Lab(process, probe, port, sock, graph)
        finally:
            if probe is not None:
                probe.close()
            graph.stop_all()
            shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(autouse=True)
def _show_lab_log_on_failure(request: pytest.FixtureRequest) -> Iterator[None]:
    yield
    failed = getattr(getattr(request.node, "rep_call", None), "failed", False)
    shared = request.node.funcargs.get("lab")
    if failed and isinstance(shared, Lab):
        print(f"\n===== sim_lab log =====\n{shared.process.log()[-15000:]}")


# ----------------------------------------------------------------------------- (a) QTM


@pytest.mark.timeout(60)
def test_qtm_rt_client_gets_300hz_frames_equal_to_ground_truth(lab: Lab) -> None:
    async def run() -> tuple[str, str, list[Any], float]:
        stream = await qtm_connect(lab.qtm_port)
        xml_6d = await stream.connection.get_parameters(["6d"])
        xml_general = await stream.connection.get_parameters(["general"])
        t0 = time.monotonic()
        await stream.stream()
        await stream.wait_frames(600, timeout=10.0)
        wall = time.monotonic() - t0
        await stream.connection.stream_frames_stop()
        stream.connection.disconnect()
        return xml_6d.decode(), xml_general.decode(), stream.frames[:600], wall

    xml_6d, xml_general, frames, wall = asyncio.run(run())
    names = [b.findtext("Name") for b in ET.fromstring(xml_6d).iter("Body")]
    assert names == BODIES
    assert float(ET.fromstring(xml_general).findtext("General/Frequency") or 0) == 300.0

    # 300 Hz of sim time: consecutive frame numbers, timestamps stepping by 1/300 s.
    numbers = np.array([f.number for f in frames])
    stamps = np.array([f.timestamp for f in frames])
    assert np.all(np.diff(numbers) == 1), "frame numbers are not consecutive"
    assert np.all(np.abs(stamps - numbers * FRAME_US) <= 1.0), "timestamp != frame / 300 s"
    assert set(np.diff(stamps).tolist()) <= {3333, 3334}
    assert 1.5 < wall < 15.0  # real_time_factor 1: never faster than sim time (600 frames = 2 s)

    truth = lab.probe.truth_frames()
    matched = [f for f in frames if f.number in truth]
    assert len(matched) >= 0.8 * len(frames), f"{len(matched)} of {len(frames)} frames matched"
    worst_pos = worst_rot = worst_euler = 0.0
    transposed_error = 0.0
    for f in matched:
        msg = truth[f.number]
        assert msg.qtm_timestamp_us == f.timestamp
        assert [b.name for b in msg.bodies] == BODIES
        for i, body in enumerate(msg.bodies):
            p = body.pose.position
            worst_pos = max(worst_pos, float(np.abs(f.positions[i] - [p.x, p.y, p.z]).max()))
            r_truth = quaternion_matrix(body.pose.orientation)
            worst_rot = max(worst_rot, rotation_angle(f.rotations[i], r_truth))
            r_euler = qualisys_euler_matrix(f.euler_deg[i])
            worst_euler = max(worst_euler, rotation_angle(r_euler, r_truth))
            transposed_error = max(transposed_error, rotation_angle(f.rotations[i].T, r_truth))
    print(
        f"QTM vs ground truth over {len(matched)} frames: position {worst_pos:.2e} m, "
        f"matrix {worst_rot:.2e} rad, Euler {worst_euler:.2e} rad; row-major decoding "
        f"would be off by {transposed_error:.2f} rad; 600 frames in {wall:.2f} s wall"
    )
    assert worst_pos < 1e-4
    assert worst_rot < 1e-4
    assert worst_euler < 1e-4
    assert transposed_error > 1e-2  # the check can tell column- from row-major


# ----------------------------------------------------------------------------- (b) BLE


def displacement(probe: LabProbe, t0: float, t1: float) -> tuple[float, float]:
    """Planar distance (m) and |yaw change| (rad) of the robot between sim times t0 and t1."""
    a, b = probe.pose_at(t0), probe.pose_at(t1)
    dyaw = math.atan2(math.sin(b.yaw - a.yaw), math.cos(b.yaw - a.yaw))
    return math.hypot(b.x - a.x, b.y - a.y), abs(dyaw)


# Two motors high, one lower: a drive that moves the default robot (paper2020: 46-105 mm in 2 s
# over noise seeds 0-3, ROS-free; v1 53-87 mm). Three equal commands mostly shake paper2020 in
# place (200, 200, 200: 4 mm, 4.8 deg), below this test's 30 mm / 5 deg.
MOVING_SPEEDS = (255, 255, 130)


@pytest.mark.timeout(60)
def test_bleak_finds_connects_writes_all_struts_and_motors_turn(lab: Lab) -> None:
    from bleak import BleakClient, BleakScanner

    probe = lab.probe

    async def run() -> dict[str, Any]:
        devices = await BleakScanner.discover(timeout=1.5)
        found = {d.name: d.address for d in devices if d.name in STRUTS}
        clients = [BleakClient(found[name]) for name in STRUTS if name in found]
        telemetry: dict[int, list[bytes]] = {i: [] for i in range(len(clients))}
        out: dict[str, Any] = {"found": found}
        try:

            def keep(i: int) -> Callable[[Any, bytearray], None]:
                return lambda _c, d: telemetry[i].append(bytes(d))

            for i, client in enumerate(clients):
                await client.connect()
                await client.start_notify(TELEMETRY_UUID, keep(i))
            out["connected"] = [c.is_connected for c in clients]
            for client in clients:
                await client.write_gatt_char(COMMAND_UUID, b"0", response=True)
            t0 = probe.latest_sim_time() + 0.05
            await probe.wait_sim_time(t0 + 2.0)
            out["still"] = displacement(probe, t0, t0 + 2.0)
            # Both write types: with response for struts 1 and 2, without for strut 3.
            for i, client in enumerate(clients):
                command = str(MOVING_SPEEDS[i]).encode()
                await client.write_gatt_char(COMMAND_UUID, command, response=i < 2)
            t1 = probe.latest_sim_time() + 0.05
            await probe.wait_sim_time(t1 + 2.0)
            out["moving"] = displacement(probe, t1, t1 + 2.0)
            out["read_back"] = [bytes(await c.read_gatt_char(COMMAND_UUID)) for c in clients]
            out["telemetry"] = [telemetry[i][-1] if telemetry[i] else b"" for i in telemetry]
        finally:
            for client in clients:
                if client.is_connected:
                    await client.write_gatt_char(COMMAND_UUID, b"0", response=True)
                    await client.disconnect()
        return out

    out = asyncio.run(run())
    print(
        f"BLE: found {out['found']}; speeds 0 for 2 s: {out['still'][0] * 1e3:.2f} mm, "
        f"{math.degrees(out['still'][1]):.2f} deg; speeds {MOVING_SPEEDS} for 2 s: "
        f"{out['moving'][0] * 1e3:.1f} mm, {math.degrees(out['moving'][1]):.1f} deg"
    )
    assert out["found"] == dict(zip(STRUTS, ADDRESSES, strict=True))
    assert out["connected"] == [True, True, True]
    assert out["read_back"] == [str(s).encode() for s in MOVING_SPEEDS]
    assert out["telemetry"] == [telemetry_text(s) for s in MOVING_SPEEDS]
    still_d, still_yaw = out["still"]
    moving_d, moving_yaw = out["moving"]
    assert still_d < 0.002 and still_yaw < math.radians(0.5)
    assert moving_d > 0.03 or moving_yaw > math.radians(5.0)


# ----------------------------------------------------------------------------- (c) faults


@pytest.mark.timeout(60)
def test_parameter_service_rejects_non_fault_and_unknown_strut(lab: Lab) -> None:
    (seed,) = lab.probe.set_params(seed=5)
    assert not seed.successful and "fault" in seed.reason
    (drop,) = lab.probe.set_params(drop_link="TQD-Strut-9")
    assert not drop.successful and "TQD-Strut-9" in drop.reason


@pytest.mark.timeout(60)
def test_fault_occluded_body_is_nan_for_that_body_only(lab: Lab) -> None:
    async def run() -> tuple[list[Any], list[Any]]:
        stream = await qtm_connect(lab.qtm_port)
        await stream.stream()
        await stream.wait_frames(30)
        await asyncio.to_thread(lab.probe.set_faults, occluded_bodies=["strut_2"])
        mark = len(stream.frames)
        await stream.wait_frames(mark + 90)
        occluded = stream.frames[mark + 30 :]  # skip frames in flight while the change lands
        await asyncio.to_thread(lab.probe.set_faults, occluded_bodies=[])
        mark = len(stream.frames)
        await stream.wait_frames(mark + 60)
        cleared = stream.frames[mark + 30 :]
        stream.connection.disconnect()
        return occluded, cleared

    try:
        occluded, cleared = asyncio.run(run())
    finally:
        lab.probe.set_faults(occluded_bodies=[])
    for f in occluded:
        assert np.all(np.isnan(f.positions[1])) and np.all(np.isnan(f.raw_matrices[1]))
        assert np.all(np.isnan(f.euler_deg[1]))
        assert np.all(np.isfinite(f.positions[[0, 2]])) and np.all(np.isfinite(f.raw_matrices[0]))
    for f in cleared:
        assert np.all(np.isfinite(f.positions)) and np.all(np.isfinite(f.raw_matrices))


@pytest.mark.timeout(60)
def test_fault_frame_drops_leave_gaps_in_frame_numbers(lab: Lab) -> None:
    async def run() -> list[int]:
        stream = await qtm_connect(lab.qtm_port)
        await stream.stream()
        await stream.wait_frames(10)
        await asyncio.to_thread(lab.probe.set_faults, frame_drop_probability=0.5)
        mark = len(stream.frames)
        await stream.wait_frames(mark + 160)
        numbers = [f.number for f in stream.frames[mark + 10 :]]
        stream.connection.disconnect()
        return numbers

    try:
        numbers = asyncio.run(run())
    finally:
        lab.probe.set_faults(frame_drop_probability=0.0)
    span = numbers[-1] - numbers[0] + 1
    kept = len(numbers) / span
    print(f"frame drops 0.5: kept {len(numbers)} of {span} frames ({kept:.2f})")
    assert np.all(np.diff(numbers) >= 1)
    assert 0.35 < kept < 0.65


@pytest.mark.timeout(60)
def test_fault_not_measuring_sends_no_more_data_and_stream_stops(lab: Lab) -> None:
    import qtm_rt

    async def run() -> dict[str, Any]:
        stream = await qtm_connect(lab.qtm_port)
        await stream.stream()
        await stream.wait_frames(30)
        out: dict[str, Any] = {}
        await asyncio.to_thread(lab.probe.set_faults, qtm_measuring=False)
        await asyncio.sleep(0.3)
        stopped_at = len(stream.frames)
        await asyncio.sleep(0.7)
        out["after_stop"] = len(stream.frames) - stopped_at
        out["events"] = list(stream.events)
        out["raw"] = await asyncio.to_thread(raw_stream_reply, lab.qtm_port, 0.5)
        # A new StreamFrames while not measuring: the SDK says "Ok" and nothing arrives.
        out["restream"] = await stream.stream()
        mark = len(stream.frames)
        await asyncio.sleep(0.5)
        out["while_stopped"] = len(stream.frames) - mark
        await asyncio.to_thread(lab.probe.set_faults, qtm_measuring=True)
        await asyncio.sleep(0.2)
        out["events_after"] = list(stream.events)
        await stream.stream()
        mark = len(stream.frames)
        await stream.wait_frames(mark + 30)
        stream.connection.disconnect()
        return out

    try:
        out = asyncio.run(run())
    finally:
        lab.probe.set_faults(qtm_measuring=True)
    assert qtm_rt.QRTEvent.EventConnectionClosed in out["events"]
    assert out["after_stop"] == 0
    assert out["raw"] == [4], f"expected exactly one NoMoreData packet, got types {out['raw']}"
    assert out["restream"] == b"Ok"
    assert out["while_stopped"] == 0
    assert out["events_after"][-1] == qtm_rt.QRTEvent.EventConnected


@pytest.mark.timeout(60)
def test_fault_qtm_restart_closes_connection_and_reconnect_works(lab: Lab) -> None:
    async def run() -> tuple[bool, int, list[int], bool]:
        first = await qtm_connect(lab.qtm_port)
        await first.stream()
        await first.wait_frames(30)
        await asyncio.to_thread(lab.probe.set_faults, qtm_restart=True)
        await asyncio.wait_for(first.disconnected.wait(), 5.0)
        last_before = first.frames[-1].number
        second = await qtm_connect_retry(lab.qtm_port, within=5.0)
        await second.stream()
        await second.wait_frames(30)
        numbers = [f.number for f in second.frames]
        in_sync = all(abs(f.timestamp - f.number * FRAME_US) <= 1.0 for f in second.frames)
        second.connection.disconnect()
        return first.disconnected.is_set(), last_before, numbers, in_sync

    try:
        closed, last_before, numbers, in_sync = asyncio.run(run())
    finally:
        lab.probe.set_faults(qtm_restart=False)
    assert closed
    assert numbers[0] > last_before  # the lab's frame counter runs on through the restart
    assert np.all(np.diff(numbers) == 1)
    assert in_sync


@pytest.mark.timeout(60)
def test_fault_absent_strut_is_not_found_in_scan(lab: Lab) -> None:
    from bleak import BleakScanner

    async def scan() -> set[str]:
        return {d.name for d in await BleakScanner.discover(timeout=1.0) if d.name}

    try:
        lab.probe.set_faults(absent_struts=["TQD-Strut-3"])
        absent = asyncio.run(scan())
        lab.probe.set_faults(absent_struts=[])
        back = asyncio.run(scan())
    finally:
        lab.probe.set_faults(absent_struts=[])
    assert {"TQD-Strut-1", "TQD-Strut-2"} <= absent
    assert "TQD-Strut-3" not in absent
    assert set(STRUTS) <= back


@pytest.mark.timeout(60)
def test_fault_drop_link_reaches_disconnected_callback(lab: Lab) -> None:
    from bleak import BleakClient, BleakScanner

    async def run() -> tuple[float, bool, bytes]:
        device = await BleakScanner.find_device_by_name("TQD-Strut-1", timeout=3.0)
        assert device is not None
        dropped = asyncio.Event()
        client = BleakClient(device, disconnected_callback=lambda _c: dropped.set())
        await client.connect()
        assert client.is_connected
        t0 = time.monotonic()
        await asyncio.to_thread(lab.probe.set_faults, drop_link="TQD-Strut-1")
        await asyncio.wait_for(dropped.wait(), 5.0)
        latency = time.monotonic() - t0
        still = client.is_connected
        # The strut comes back: connect again and write.
        async with BleakClient(device) as again:
            await again.write_gatt_char(COMMAND_UUID, b"7", response=True)
            value = bytes(await again.read_gatt_char(COMMAND_UUID))
            await again.write_gatt_char(COMMAND_UUID, b"0", response=True)
        return latency, still, value

    try:
        latency, still, value = asyncio.run(run())
    finally:
        lab.probe.set_faults(drop_link="")
    print(f"drop_link: disconnected_callback {latency * 1e3:.1f} ms after the parameter call")
    assert not still
    assert value == b"7"


@pytest.mark.timeout(60)
def test_fault_ignore_writes_acknowledges_but_keeps_the_speed(lab: Lab) -> None:
    from bleak import BleakClient, BleakScanner

    async def run() -> list[bytes]:
        device = await BleakScanner.find_device_by_name("TQD-Strut-2", timeout=3.0)
        assert device is not None
        values = []
        async with BleakClient(device) as client:
            telemetry: list[bytes] = []
            await client.start_notify(TELEMETRY_UUID, lambda _c, d: telemetry.append(bytes(d)))
            await client.write_gatt_char(COMMAND_UUID, b"30", response=True)  # below dead zone
            values.append(bytes(await client.read_gatt_char(COMMAND_UUID)))
            await asyncio.to_thread(lab.probe.set_faults, ignore_writes_struts=["TQD-Strut-2"])
            await client.write_gatt_char(COMMAND_UUID, b"201", response=True)  # acknowledged
            values.append(bytes(await client.read_gatt_char(COMMAND_UUID)))
            telemetry.clear()
            await asyncio.sleep(0.35)
            values.append(telemetry[-1] if telemetry else b"")
            await asyncio.to_thread(lab.probe.set_faults, ignore_writes_struts=[])
            await client.write_gatt_char(COMMAND_UUID, b"0", response=True)
            values.append(bytes(await client.read_gatt_char(COMMAND_UUID)))
        return values

    try:
        values = asyncio.run(run())
    finally:
        lab.probe.set_faults(ignore_writes_struts=[])
    assert values == [b"30", b"30", b"30,1200", b"0"]


# ----------------------------------------------------------------------------- (d) shutdown


def wait_for_moment(process: NodeProcess, moment: str, timeout: float = 30.0) -> None:
    """Return at `moment` of the lab's life, polling fast (the racy windows are short).

    startup: the D-Bus daemon child exists (QTM server up, BLE struts not yet, no spin);
    ready: the "sim_lab ready" line appeared (start-up done, the executor not spinning yet);
    running: 1 s after ready.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.alive():
        if moment == "startup" and child_pids(process.pid, "dbus-daemon"):
            return
        if moment != "startup" and "sim_lab ready" in process.log():
            if moment == "running":
                time.sleep(1.0)
            return
        time.sleep(0.002)
    raise AssertionError(f"sim_lab never reached {moment!r}\n{process.log()}")


@pytest.mark.timeout(90)
@pytest.mark.parametrize("moment", ["startup", "ready", "running"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_stopping_sim_lab_leaves_no_dbus_daemon_and_no_qtm_port(
    graph: Graph, sig: signal.Signals, moment: str
) -> None:
    """A signal at any moment (mid start-up too) ends the lab with every server stopped."""
    folder = Path(tempfile.mkdtemp(prefix="tqd_stop_", dir="/tmp"))
    try:
        process, port, sock = start_lab(graph, folder, wait=False)
        wait_for_moment(process, moment)
        daemons = child_pids(process.pid, "dbus-daemon")
        process.signal(sig)  # the lab process only, not its group: it must stop its children
        try:
            process.process.wait(timeout=20.0)  # generous: seconds on a busy machine, not 20
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"sim_lab still running 20 s after {sig.name} at {moment!r}\n{process.log()}"
            ) from None
        rc = process.process.returncode
        assert rc == 0, f"sim_lab exited with {rc} after {sig.name} at {moment!r}\n{process.log()}"
        for daemon in daemons:
            assert wait_until(lambda d=daemon: not process_running(d), 2.0), (
                f"dbus-daemon {daemon} left over\n{process.log()}"
            )
        assert not port_accepts(port), f"something still listens on QTM port {port}"
        assert not sock.exists(), f"bus socket {sock} left over"
        assert "Traceback" not in process.log(), process.log()
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# ----------------------------------------------------------------------------- (e) seed


@pytest.mark.timeout(60)
def test_same_seed_gives_identical_ground_truth_in_two_processes(
    graph: Graph, domain_id: int
) -> None:
    folders = [Path(tempfile.mkdtemp(prefix=f"tqd_seed{i}_", dir="/tmp")) for i in range(2)]
    probes: list[LabProbe] = []
    labs: list[tuple[NodeProcess, int, Path]] = []
    try:
        for i, folder in enumerate(folders):
            probes.append(
                LabProbe(
                    domain_id,
                    f"/lab{i}/rigid_bodies",
                    f"/lab{i}/robot_pose",
                    f"sim_lab_{i}",
                    probe_name=f"probe_{i}",
                )
            )
            remaps = ["--ros-args", "-r", f"__node:=sim_lab_{i}"]
            remaps += ["-r", f"/sim/rigid_bodies:=/lab{i}/rigid_bodies"]
            remaps += ["-r", f"/sim/robot_pose:=/lab{i}/robot_pose"]
            labs.append(
                start_lab(graph, folder, False, seed=11, ground_truth_divisor=3, args=remaps)
            )
        for process, _, _ in labs:
            assert process.wait_for_log("sim_lab ready", timeout=30.0), process.log()

        def common() -> set[int]:
            return set(probes[0].truth_frames()) & set(probes[1].truth_frames())

        assert wait_until(lambda: len(common()) >= 300, 30.0), f"{len(common())} common frames"
        a, b = probes[0].truth_frames(), probes[1].truth_frames()
        frames = sorted(common())
        for n in frames:
            for x, y in zip(a[n].bodies, b[n].bodies, strict=True):
                assert x.name == y.name
                px, py, ox, oy = (
                    x.pose.position,
                    y.pose.position,
                    x.pose.orientation,
                    y.pose.orientation,
                )
                assert (px.x, px.y, px.z) == (py.x, py.y, py.z), f"frame {n} {x.name}"
                assert (ox.x, ox.y, ox.z, ox.w) == (oy.x, oy.y, oy.z, oy.w), f"frame {n}"
        print(f"same seed: {len(frames)} frames {frames[0]}..{frames[-1]} identical bit for bit")
        # The probes see a lab's frames once discovery completes (best effort, volatile QoS).
        assert frames[0] <= 1500  # compared from the first seconds of the trial on
    finally:
        for probe in probes:
            probe.close()
        for folder in folders:
            shutil.rmtree(folder, ignore_errors=True)
