"""Clients of a running `sim_lab` process for the tests: a ROS probe, a qtm-rt stream, raw RT.

The ROS probe subscribes to the ground truth and sets fault parameters through the parameter
service; the QTM helpers use the official `qtm_rt` SDK (asyncio) or, where the SDK hides a packet
(NoMoreData), a raw socket speaking the RT protocol.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import socket
import struct
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from mocap_bridge.conversion import qtm_matrix_to_rotation

# --------------------------------------------------------------------------- processes / ports


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_accepts(port: int, timeout: float = 0.5) -> bool:
    """True if a TCP connect to 127.0.0.1:port succeeds."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=timeout):
            return True
    except OSError:
        return False


def child_pids(parent: int, comm: str | None = None) -> list[int]:
    """PIDs whose parent is `parent` (optionally with this command name), from /proc."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...; comm may contain spaces/parentheses: split at the last ')'.
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) == parent and (comm is None or name == comm):
            found.append(int(entry.name))
    return found


def process_running(pid: int) -> bool:
    """True if `pid` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


# --------------------------------------------------------------------------- ROS probe


@dataclass
class PoseSample:
    """One /sim/robot_pose message: sim time (s), x, y (m), yaw (rad)."""

    t: float
    x: float
    y: float
    yaw: float


class LabProbe:
    """rclpy node in the test process: ground-truth subscriptions and the parameter client."""

    def __init__(
        self,
        domain_id: int,
        truth_topic: str = "/sim/rigid_bodies",
        pose_topic: str = "/sim/robot_pose",
        lab_node: str = "sim_lab",
        keep: int = 6000,
        probe_name: str = "sim_lab_probe",
    ) -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from tensegrity_bringup.graph import dds_environment
        from tensegrity_msgs.msg import RigidBodyArray

        os.environ.update(dds_environment(os.environ))  # 127.0.0.1 only, like the nodes
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(probe_name, context=self.context)
        self.lock = threading.Lock()
        self.keep = keep
        self.truth: OrderedDict[int, Any] = OrderedDict()
        self.poses: list[PoseSample] = []
        # Best effort like the publisher, with a deep queue so a busy test process loses less.
        qos = QoSProfile(depth=300, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(RigidBodyArray, truth_topic, self._on_truth, qos)
        self.node.create_subscription(PoseStamped, pose_topic, self._on_pose, qos)
        self.params = AsyncParameterClient(self.node, lab_node)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name="probe-spin", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        with contextlib.suppress(Exception):
            self.executor.spin()

    def _on_truth(self, msg: Any) -> None:
        with self.lock:
            self.truth[int(msg.frame_number)] = msg
            while len(self.truth) > self.keep:
                self.truth.popitem(last=False)

    def _on_pose(self, msg: Any) -> None:
        o = msg.pose.orientation
        sample = PoseSample(
            msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
            msg.pose.position.x,
            msg.pose.position.y,
            2.0 * math.atan2(o.z, o.w),
        )
        with self.lock:
            self.poses.append(sample)
            if len(self.poses) > self.keep:
                del self.poses[: len(self.poses) - self.keep]

    def truth_frames(self) -> dict[int, Any]:
        """Snapshot of the ground-truth messages received, by frame number."""
        with self.lock:
            return dict(self.truth)

    def latest_sim_time(self) -> float:
        """Sim time of the newest /sim/robot_pose (-1 before any)."""
        with self.lock:
            return self.poses[-1].t if self.poses else -1.0

    def pose_at(self, t: float) -> PoseSample:
        """The first pose sample at or after sim time t."""
        with self.lock:
            for sample in self.poses:
                if sample.t >= t - 1e-9:
                    return sample
        raise LookupError(f"no /sim/robot_pose at or after t={t:.3f} s")

    def wait_ready(self, timeout: float = 20.0) -> bool:
        """Wait for ground truth to flow and the lab's parameter services to be up."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                flowing = bool(self.truth) and bool(self.poses)
            if flowing and self.params.services_are_ready():
                return True
            time.sleep(0.05)
        return False

    def set_params(self, timeout: float = 5.0, **values: Any) -> list[Any]:
        """Set parameters of the lab; return the SetParametersResult of each."""
        from rclpy.parameter import Parameter

        params = []
        for name, value in values.items():
            if isinstance(value, list) and all(isinstance(v, str) for v in value):
                params.append(Parameter(name, Parameter.Type.STRING_ARRAY, value or [""]))
            else:
                params.append(Parameter(name, value=value))
        future = self.params.set_parameters(params)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError(f"set_parameters {values} got no answer in {timeout} s")
            time.sleep(0.005)
        return list(future.result().results)

    def set_faults(self, **values: Any) -> None:
        """Set fault parameters; fail the test if the lab refuses one."""
        results = self.set_params(**values)
        refused = [r.reason for r in results if not r.successful]
        assert not refused, f"sim_lab refused {values}: {refused}"

    async def wait_sim_time(self, t: float, timeout: float = 20.0) -> None:
        """Asynchronously wait until the lab's sim time reaches t."""
        deadline = time.monotonic() + timeout
        while self.latest_sim_time() < t:
            if time.monotonic() > deadline:
                raise TimeoutError(f"sim time stuck at {self.latest_sim_time():.3f} s < {t:.3f}")
            await asyncio.sleep(0.02)

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self.thread.join(timeout=5.0)


# --------------------------------------------------------------------------- qtm-rt client


@dataclass
class QtmFrame:
    """One received frame: QTM timestamp (us), frame number, 6D and 6DEuler bodies."""

    timestamp: int
    number: int
    positions: np.ndarray  # (n, 3) metres, from the 6D component
    rotations: np.ndarray  # (n, 3, 3) world-from-body, column-major decoding
    raw_matrices: np.ndarray  # (n, 9) the nine floats as sent
    euler_deg: np.ndarray  # (n, 3) roll, pitch, yaw in degrees (6DEuler); NaN if not streamed


@dataclass
class QtmStream:
    """A qtm-rt connection plus what its callbacks saw."""

    connection: Any
    frames: list[QtmFrame] = field(default_factory=list)
    events: list[Any] = field(default_factory=list)
    disconnected: asyncio.Event = field(default_factory=asyncio.Event)

    def on_packet(self, packet: Any) -> None:
        """qtm-rt packet callback: decode 6D (+ 6DEuler when present)."""
        from qtm_rt.packet import QRTComponentType

        _, bodies = packet.get_6d()
        positions = np.array([[b[0].x, b[0].y, b[0].z] for b in bodies], dtype=np.float64) / 1e3
        matrices = np.array([b[1].matrix for b in bodies], dtype=np.float64)
        rotations = np.array([qtm_matrix_to_rotation(m) for m in matrices])
        if QRTComponentType.Component6dEuler in packet.components:
            _, euler_bodies = packet.get_6d_euler()
            euler = np.array([[b[1].a1, b[1].a2, b[1].a3] for b in euler_bodies])
        else:
            euler = np.full((len(bodies), 3), np.nan)
        self.frames.append(
            QtmFrame(packet.timestamp, packet.framenumber, positions, rotations, matrices, euler)
        )

    async def stream(self, components: tuple[str, ...] = ("6d", "6deuler")) -> Any:
        """Start streaming all frames."""
        return await self.connection.stream_frames(
            frames="allframes", components=list(components), on_packet=self.on_packet
        )

    async def wait_frames(self, count: int, timeout: float = 10.0) -> None:
        """Wait until `count` frames arrived in total."""
        deadline = time.monotonic() + timeout
        while len(self.frames) < count:
            if time.monotonic() > deadline:
                raise TimeoutError(f"only {len(self.frames)} of {count} QTM frames in {timeout} s")
            await asyncio.sleep(0.01)


async def qtm_connect(port: int, timeout: float = 5.0) -> QtmStream:
    """Connect the real qtm-rt client to 127.0.0.1:port; fail if it returns None."""
    import qtm_rt

    holder: list[QtmStream] = []

    def on_disconnect(_exc: Any) -> None:
        if holder:
            holder[0].disconnected.set()

    def on_event(event: Any) -> None:
        if holder:
            holder[0].events.append(event)

    connection = await qtm_rt.connect(
        "127.0.0.1", port, version="1.25", on_event=on_event, on_disconnect=on_disconnect,
        timeout=timeout,
    )  # fmt: skip
    assert connection is not None, f"qtm_rt.connect to 127.0.0.1:{port} returned None"
    holder.append(QtmStream(connection))
    return holder[0]


async def qtm_connect_retry(port: int, within: float) -> QtmStream:
    """Connect, retrying while the server is down (e.g. restarting), for up to `within` s."""
    import qtm_rt

    deadline = time.monotonic() + within
    while True:
        try:
            return await qtm_connect(port)
        except (AssertionError, qtm_rt.QRTCommandException, OSError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)


# --------------------------------------------------------------------------- raw RT protocol

_HEADER = struct.Struct("<II")


def _recv_packet(sock: socket.socket) -> tuple[int, bytes]:
    def exact(n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError("RT server closed the connection")
            data += chunk
        return data

    size, kind = _HEADER.unpack(exact(_HEADER.size))
    return kind, exact(size - _HEADER.size)


def _send_command(sock: socket.socket, text: str) -> None:
    payload = text.encode() + b"\0"
    sock.sendall(_HEADER.pack(len(payload) + _HEADER.size, 1) + payload)


def raw_stream_reply(port: int, listen: float = 0.5) -> list[int]:
    """Handshake, `StreamFrames AllFrames 6D`, and the packet types received within `listen` s."""
    with socket.create_connection(("127.0.0.1", port), timeout=2.0) as sock:
        kind, payload = _recv_packet(sock)
        assert (kind, payload.rstrip(b"\0")) == (1, b"QTM RT Interface connected")
        _send_command(sock, "Version 1.25")
        kind, payload = _recv_packet(sock)
        assert (kind, payload.rstrip(b"\0")) == (1, b"Version set to 1.25")
        _send_command(sock, "StreamFrames AllFrames 6D")
        kinds: list[int] = []
        sock.settimeout(listen)
        deadline = time.monotonic() + listen
        with contextlib.suppress(TimeoutError, socket.timeout):
            while time.monotonic() < deadline:
                kinds.append(_recv_packet(sock)[0])
        return kinds


# --------------------------------------------------------------------------- rotations


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking a to b."""
    return float(Rotation.from_matrix(a.T @ b).magnitude())


def quaternion_matrix(o: Any) -> np.ndarray:
    """Rotation matrix of a geometry_msgs Quaternion."""
    return np.asarray(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix())


def qualisys_euler_matrix(roll_pitch_yaw_deg: np.ndarray) -> np.ndarray:
    """R = Rx(roll) Ry(pitch) Rz(yaw) (QTM default, rotated axes), angles in degrees."""
    return np.asarray(Rotation.from_euler("XYZ", roll_pitch_yaw_deg, degrees=True).as_matrix())
