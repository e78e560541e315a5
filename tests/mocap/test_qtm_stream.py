"""The simulated QTM server against the real `qtm_rt` SDK and the bridge's stream client (no ROS)."""

from __future__ import annotations

import asyncio
import itertools
import math
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import qtm_rt
from harness import wait_until
from scipy.spatial.transform import Rotation

from mocap_bridge.conversion import FrameGapTracker, quaternion_angle
from mocap_bridge.qtm_client import Frame, QtmStreamClient, State, StreamConfig
from tensegrity_sim.qtm_server import QtmServer

BODIES = ["strut_1", "strut_2", "strut_3"]
FAST = {
    "backoff_initial": 0.1,
    "backoff_max": 0.3,
    "first_frame_timeout": 0.5,
    "stall_timeout": 0.5,
}


def ground_truth(frame_index: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses at arbitrary yaw and tilt, different per frame (deterministic)."""
    rng = np.random.default_rng(frame_index)
    rotations = Rotation.random(len(BODIES), random_state=frame_index)
    return [(rng.uniform(-3.0, 3.0, 3), rotations[i].as_matrix()) for i in range(len(BODIES))]


class Feeder:
    """Publishes frames at ~rate Hz in a thread; remembers ground truth by frame number."""

    def __init__(self, server: QtmServer, rate: float = 300.0) -> None:
        self.server = server
        self.rate = rate
        self.truth: dict[int, list[tuple[np.ndarray, np.ndarray] | None]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.lost: set[int] = set()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            k += 1
            bodies: list[tuple[np.ndarray, np.ndarray] | None] = list(ground_truth(k))
            for i in self.lost:
                bodies[i] = None
            frame = self.server.publish_frame(k * 3333, bodies)
            self.truth[frame] = bodies
            time.sleep(1.0 / self.rate)

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


@pytest.fixture
def server() -> Iterator[QtmServer]:
    srv = QtmServer(BODIES, port=0, seed=3)
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


class Collector:
    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self.states: list[tuple[State, str]] = []

    def frame(self, f: Frame) -> None:
        self.frames.append(f)

    def status(self, state: State, message: str) -> None:
        self.states.append((state, message))

    def saw(self, state: State, text: str = "") -> bool:
        return any(s == state and text in m for s, m in self.states)


def start_client(port: int, **overrides: object) -> tuple[QtmStreamClient, Collector]:
    collector = Collector()
    settings: dict[str, object] = {"port": port, **FAST, **overrides}
    client = QtmStreamClient(StreamConfig(**settings), collector.frame, collector.status)  # type: ignore[arg-type]
    client.start()
    return client, collector


def assert_matches_truth(frame: Frame, truth: list[tuple[np.ndarray, np.ndarray] | None]) -> None:
    for sample, body in zip(frame.bodies, truth, strict=True):
        if body is None:
            assert not sample.tracked
            assert all(math.isnan(v) for v in sample.position + sample.orientation)
            continue
        position, rotation = body
        assert sample.tracked
        assert np.allclose(sample.position, position, atol=1e-4, rtol=0)
        angle = quaternion_angle(sample.orientation, Rotation.from_matrix(rotation).as_quat())
        assert angle < 1e-4
        assert math.isclose(sum(v * v for v in sample.orientation), 1.0, rel_tol=1e-9)


def test_sdk_handshake_parameters_state_and_errors(server: QtmServer) -> None:
    async def session() -> None:
        connection = await qtm_rt.connect("127.0.0.1", server.port, version="1.25")
        assert connection is not None
        assert b"QTM Version is" in await connection.qtm_version()
        assert await connection.byte_order() == b"Byte order is little endian"
        xml = await connection.get_parameters(["general", "6d"])
        assert xml.startswith(b"<QTM_Parameters_Ver_1.25><General>")
        assert b'<EulerAngles First="roll" Second="pitch" Third="yaw"/>' in xml
        assert xml.count(b"<Body>") == 3 and b"<Bodies>" not in xml
        assert b"<The_3D>" in await connection.get_parameters(["all"])
        assert await connection.get_state() == qtm_rt.QRTEvent.EventConnected
        with pytest.raises(qtm_rt.QRTCommandException, match="not available"):
            await connection.get_parameters(["analog"])
        with pytest.raises(qtm_rt.QRTCommandException, match="unknown command"):
            await connection._protocol.send_command("frobnicate")
        connection.disconnect()
        assert await qtm_rt.connect("127.0.0.1", server.port, version="2.0") is None
        old = await qtm_rt.connect("127.0.0.1", server.port, version="1.20")
        assert old is not None
        assert b"<Bodies>3</Bodies>" in await old.get_parameters(["6d"])
        old.disconnect()

    asyncio.run(session())


def test_refuses_non_loopback_host() -> None:
    with pytest.raises(ValueError, match="loopback only"):
        QtmServer(BODIES, host="0.0.0.0")


@pytest.mark.parametrize("component", ["6d", "6deuler", "6dres", "6deulerres"])
def test_poses_equal_ground_truth_with_occlusion(server: QtmServer, component: str) -> None:
    client, got = start_client(server.port, component=component)
    try:
        with Feeder(server) as feeder:
            assert wait_until(lambda: len(got.frames) > 30, 5.0), got.states
            server.set_occluded(["strut_2"])
            mark = len(got.frames)
            assert wait_until(lambda: len(got.frames) > mark + 30, 5.0)
            server.set_occluded([])
            feeder.lost = {2}  # publish_frame(None) is also a lost body
            mark2 = len(got.frames)
            assert wait_until(lambda: len(got.frames) > mark2 + 30, 5.0)
        frames = list(got.frames)
    finally:
        client.stop()
    occluded = [f for f in frames[mark + 5 : mark2 - 5]]
    assert occluded and all(not f.bodies[1].tracked for f in occluded)
    checked = 0
    for f in frames:
        truth = list(feeder.truth[f.frame_number])
        if f in occluded:
            truth[1] = None
        if not f.bodies[1].tracked:
            truth[1] = None  # frames around the switch
        assert_matches_truth(f, truth)
        checked += 1
    assert checked > 90
    assert any(not f.bodies[2].tracked for f in frames[mark2 + 5 :])
    residual = frames[0].bodies[0].residual
    assert (residual == 0.0) if component.endswith("res") else math.isnan(residual)


def test_matrix_and_euler_give_the_same_quaternion(server: QtmServer) -> None:
    matrix_client, by_matrix = start_client(server.port, component="6D")
    euler_client, by_euler = start_client(server.port, component="6DEuler")
    try:
        assert wait_until(lambda: server.clients == 2, 3.0)
        with Feeder(server):
            assert wait_until(lambda: len(by_matrix.frames) > 60 and len(by_euler.frames) > 60, 5.0)
    finally:
        matrix_client.stop()
        euler_client.stop()
    euler = {f.frame_number: f for f in by_euler.frames}
    common = [f for f in by_matrix.frames if f.frame_number in euler]
    assert len(common) > 50
    for f in common:
        for a, b in zip(f.bodies, euler[f.frame_number].bodies, strict=True):
            assert quaternion_angle(a.orientation, b.orientation) < 1e-4
            assert np.allclose(a.position, b.position, atol=1e-9)


def test_gimbal_lock_and_pure_yaw_through_the_wire(server: QtmServer) -> None:
    poses = [
        Rotation.from_euler("XYZ", [30, 90, 0], degrees=True),
        Rotation.from_euler("z", 170, degrees=True),
        Rotation.from_euler("XYZ", [-10, -90, 40], degrees=True),
    ]
    clients = [start_client(server.port, component=c) for c in ("6d", "6deuler")]
    try:
        assert wait_until(lambda: server.clients == 2, 3.0)

        def publish() -> bool:
            server.publish_frame(1, [(np.zeros(3), p.as_matrix()) for p in poses])
            return all(len(c[1].frames) > 0 for c in clients)

        assert wait_until(publish, 5.0, interval=0.05)
    finally:
        for client, _ in clients:
            client.stop()
    for _, got in clients:
        for sample, rot in zip(got.frames[-1].bodies, poses, strict=True):
            assert quaternion_angle(sample.orientation, rot.as_quat()) < 1e-4


def test_stream_rates(server: QtmServer) -> None:
    divisor_client, divided = start_client(server.port, stream_rate="FrequencyDivisor:3")
    freq_client, freq = start_client(server.port, stream_rate="Frequency:100")
    try:
        assert wait_until(lambda: server.clients == 2, 3.0)
        with Feeder(server):
            assert wait_until(lambda: len(divided.frames) > 20 and len(freq.frames) > 20, 5.0)
    finally:
        divisor_client.stop()
        freq_client.stop()
    for got in (divided, freq):
        numbers = [f.frame_number for f in got.frames]
        assert all(n % 3 == 0 for n in numbers)
        assert all(b - a == 3 for a, b in itertools.pairwise(numbers))


def test_drops_are_frame_number_gaps(server: QtmServer) -> None:
    server.set_drop_probability(0.2)
    client, got = start_client(server.port)
    try:
        assert wait_until(lambda: server.clients == 1, 3.0)
        with Feeder(server, rate=1000.0):
            assert wait_until(lambda: len(got.frames) > 400, 10.0)
        time.sleep(0.1)
    finally:
        client.stop()
    gaps = FrameGapTracker()
    for f in got.frames:
        gaps.update(f.frame_number)
    assert gaps.dropped > 40
    first, last = got.frames[0].frame_number, got.frames[-1].frame_number
    assert gaps.received + gaps.dropped == last - first + 1


def test_not_measuring_and_resume(server: QtmServer) -> None:
    server.set_measuring(False)
    client, got = start_client(server.port)
    try:
        with Feeder(server):
            assert wait_until(lambda: got.saw(State.NOT_MEASURING), 5.0), got.states
            assert not got.frames

            async def state() -> object:
                connection = await qtm_rt.connect("127.0.0.1", server.port)
                result = await connection.get_state()
                connection.disconnect()
                return result

            assert asyncio.run(state()) == qtm_rt.QRTEvent.EventConnectionClosed
            server.set_measuring(True)
            assert wait_until(lambda: len(got.frames) > 10, 5.0), got.states
            server.set_measuring(False)
            assert wait_until(lambda: got.saw(State.NOT_MEASURING, "stopped measuring"), 3.0)
            count = len(got.frames)
            time.sleep(0.3)
            assert len(got.frames) == count  # nothing delivered while not measuring
            server.set_measuring(True)
            assert wait_until(lambda: len(got.frames) > count + 10, 5.0)
    finally:
        client.stop()
    assert client.state == State.STOPPED


def test_reconnects_after_restart(server: QtmServer) -> None:
    client, got = start_client(server.port)
    try:
        with Feeder(server):
            assert wait_until(lambda: len(got.frames) > 10, 5.0)
            server.stop()
            assert wait_until(lambda: got.saw(State.DISCONNECTED), 3.0)
            count = len(got.frames)
            time.sleep(0.5)
            assert len(got.frames) == count
            server.start()
            assert wait_until(lambda: len(got.frames) > count + 10, 5.0), got.states
            count2 = len(got.frames)
            server.restart()
            assert wait_until(lambda: len(got.frames) > count2 + 10, 5.0), got.states
    finally:
        client.stop()
    assert client.sessions >= 3


def test_errors_name_the_problem(server: QtmServer) -> None:
    cases: list[tuple[dict[str, object], str]] = [
        ({"version": "2.0"}, "refused protocol version 2.0"),
        ({"bodies": ("strut_9",)}, "['strut_9'] are not among QTM's 6DOF bodies"),
    ]
    for overrides, text in cases:
        client, got = start_client(server.port, **overrides)
        try:
            expected = text
            assert wait_until(lambda: got.saw(State.ERROR, expected), 5.0), got.states  # noqa: B023
            assert not got.frames
            time.sleep(0.4)  # a few retries: none may leave a connection open
            assert server.clients <= 1
        finally:
            client.stop()
        assert wait_until(lambda: server.clients == 0, 2.0)


class MalformedXmlServer(QtmServer):
    def parameters_xml(self, sections: object, version: tuple[int, int] = (1, 25)) -> str:
        return "<QTM_Parameters_Ver_1.25><The_6D><Body><Name>strut_1"


class BadSizeServer(QtmServer):
    @staticmethod
    def _component(kind: str, rows: object) -> bytes:
        component: bytes = QtmServer._component(kind, rows)  # type: ignore[arg-type]
        return component[:-4]  # one float short, the header still claims the full size


@pytest.mark.parametrize(
    ("cls", "text"),
    [(MalformedXmlServer, "malformed parameters XML"), (BadSizeServer, "claims")],
)
def test_protocol_errors_reported(cls: type[QtmServer], text: str) -> None:
    bad = cls(BODIES, port=0)
    bad.start()
    client, got = start_client(bad.port)
    try:
        with Feeder(bad):
            assert wait_until(lambda: got.saw(State.ERROR, text), 5.0), got.states
        assert client.state in (State.ERROR, State.CONNECTING, State.DISCONNECTED)
    finally:
        client.stop()
        bad.stop()
    assert not got.frames


class PausingFeeder(Feeder):
    """A Feeder whose frames pause (connection open, nothing sent) while ``paused`` is set."""

    def __init__(self, server: QtmServer, rate: float = 100.0) -> None:
        super().__init__(server, rate)
        self.paused = threading.Event()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            if not self.paused.is_set():
                k += 1
                self.server.publish_frame(k * 10000, list(ground_truth(k)))
            time.sleep(1.0 / self.rate)


class FakeClock:
    """The lab clock the bridge reads (seconds): runs with the wall clock unless frozen."""

    def __init__(self) -> None:
        self.frozen_at: float | None = None

    def __call__(self) -> float:
        return self.frozen_at if self.frozen_at is not None else time.monotonic()


@pytest.mark.parametrize("clock_runs", [True, False], ids=["clock runs", "no clock"])
def test_a_stream_paused_longer_than_the_stall_timeout_is_a_stall(
    server: QtmServer, clock_runs: bool
) -> None:
    """A genuine pause (QTM sends nothing, its clock runs on): stalled, reconnected, streams again."""
    got = Collector()
    clock = FakeClock() if clock_runs else None
    client = QtmStreamClient(StreamConfig(port=server.port, **FAST), got.frame, got.status,  # type: ignore[arg-type]
                             clock=clock)  # fmt: skip
    client.start()
    try:
        with PausingFeeder(server) as feeder:
            assert wait_until(lambda: len(got.frames) > 10, 5.0), got.states
            feeder.paused.set()
            assert wait_until(lambda: got.saw(State.DISCONNECTED, "stream stalled"), 3.0), got.states
            feeder.paused.clear()
            count = len(got.frames)
            assert wait_until(lambda: len(got.frames) > count + 10, 5.0), got.states
    finally:
        client.stop()
    assert client.sessions >= 2


def test_a_held_lab_is_not_a_stall_but_a_paused_lab_is_after_max_held_silence(
    server: QtmServer,
) -> None:
    """Frames pause 3x the stall timeout while the lab clock stands still: one session, no stall;
    the same pause longer than max_held_silence is one."""
    got = Collector()
    clock = FakeClock()
    client = QtmStreamClient(StreamConfig(port=server.port, **{**FAST, "max_held_silence": 2.5}),  # type: ignore[arg-type]
                             got.frame, got.status, clock=clock)  # fmt: skip
    client.start()
    try:
        with PausingFeeder(server) as feeder:
            assert wait_until(lambda: len(got.frames) > 10, 5.0), got.states
            clock.frozen_at = clock()
            feeder.paused.set()
            time.sleep(1.5)  # 3x stall_timeout
            assert not got.saw(State.DISCONNECTED), got.states
            clock.frozen_at = None
            feeder.paused.clear()
            count = len(got.frames)
            assert wait_until(lambda: len(got.frames) > count + 10, 5.0), got.states
            assert client.sessions == 1
            clock.frozen_at = clock()  # the lab paused as a whole, past max_held_silence
            feeder.paused.set()
            assert wait_until(lambda: got.saw(State.DISCONNECTED, "stream stalled"), 4.0), got.states
    finally:
        client.stop()
