"""Protocol-faithful Qualisys QTM real-time (RT) server for the simulated lab (loopback only).

Speaks the little-endian RT protocol (version 1.8 to 1.25) over TCP the way the official `qtm-rt`
SDK expects (see DESIGN.md section 3):

- every packet is `<u32 size incl. 8-byte header, u32 type>` + payload; strings NUL-terminated;
- on connect the server sends the command string `QTM RT Interface connected`; `Version 1.25` is
  answered `Version set to 1.25` (an unsupported version gets an Error packet);
- `GetParameters General|6D|3D|All` answer XML; body order in The_6D is the body index in frames;
  the Euler definition sits in General as `<EulerAngles First= Second= Third=/>`;
- `StreamFrames <rate> <components>` has **no reply**: data packets start (or one NoMoreData packet
  when QTM is not measuring); `StreamFrames Stop` has no reply; `GetState` is answered with an
  Event packet; unknown commands get an Error packet;
- 6D / 6DRes / 6DEuler / 6DEulerRes components with exact sizes; lost bodies are all-NaN.

Rotation matrix element order on the wire is column-major (`R[0,0], R[1,0], R[2,0], R[0,1], ...`),
as Qualisys's own clients read it (Unity `QuaternionHelper.FromMatrix`, `qfly.Pose.from_qtm_6d`).
Euler angles follow the QTM default ("Qualisys standard"): roll about X, then pitch about the new Y,
then yaw about the new Z (local/rotated axes), i.e. `R = Rx(roll) @ Ry(pitch) @ Rz(yaw)`, positive
angles by the right-hand rule, in degrees; roll and yaw in (-180, 180], pitch in [-90, 90].

The server runs its own asyncio loop in a background thread; every public method is thread-safe.
A producer that runs faster than real time can batch frames (`publish_frame(..., flush=False)`
then `flush()`): one loop wake-up and one socket write per client carry the whole batch, the
packets on the wire are the same. `wants_next_frame()` tells it whether any client streams the
next frame number at all (divided streams), so frames nobody asked for need not be computed.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import math
import struct
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "COMPONENT_TYPES",
    "FrameRows",
    "QtmFaults",
    "QtmServer",
    "encode_rows",
    "euler_from_rotation",
    "rotation_to_wire_matrix",
]

# Packet types.
PACKET_ERROR = 0
PACKET_COMMAND = 1
PACKET_XML = 2
PACKET_DATA = 3
PACKET_NO_MORE_DATA = 4
PACKET_EVENT = 6

# Events (qtm_rt.QRTEvent values).
EVENT_CONNECTED = 1
EVENT_CONNECTION_CLOSED = 2
EVENT_QTM_SHUTTING_DOWN = 12

# 6DOF component types and per-body payload sizes in bytes.
COMPONENT_TYPES: dict[str, int] = {"6d": 5, "6deuler": 6, "6dres": 11, "6deulerres": 12}
_BODY_SIZES = {"6d": 48, "6deuler": 24, "6dres": 52, "6deulerres": 28}
_COMPONENT_NAMES = {"6d": "6D", "6deuler": "6DEuler", "6dres": "6DRes", "6deulerres": "6DEulerRes"}
_KNOWN_OTHER_COMPONENTS = {
    "2d", "2dlin", "3d", "3dres", "3dnolabels", "3dnolabelsres", "analog", "analogsingle",
    "force", "forcesingle", "gazevector", "eyetracker", "image", "timecode", "skeleton",
    "skeleton:global",
}  # fmt: skip

_HEADER = struct.Struct("<II")
_DATA_HEADER = struct.Struct("<qII")
_COMPONENT_6D_HEADER = struct.Struct("<IIihh")  # size, type, body count, drop rate, out-of-sync
_MIN_VERSION = (1, 8)
_MAX_VERSION = (1, 25)
_MAX_COMMAND_BYTES = 1 << 20
_WRITE_BUFFER_LIMIT = 8 << 20  # a client this far behind skips frames instead of growing memory
QTM_VERSION_TEXT = "QTM Version is 2024.2 (build 9000, tensegrity-qd simulated lab)"


@dataclass
class QtmFaults:
    """Fault injection state (all mutable at runtime through `QtmServer`'s methods)."""

    occluded: set[str] = field(default_factory=set)
    drop_probability: float = 0.0
    measuring: bool = True


def rotation_to_wire_matrix(rotation: np.ndarray) -> tuple[float, ...]:
    """Nine matrix elements in the RT protocol's column-major order."""
    return tuple(float(v) for v in np.asarray(rotation, dtype=np.float64).flatten(order="F"))


def euler_from_rotation(rotation: np.ndarray) -> tuple[float, float, float]:
    """Qualisys-standard (roll, pitch, yaw) in degrees of `R = Rx(roll) Ry(pitch) Rz(yaw)`."""
    r = np.asarray(rotation, dtype=np.float64)
    sin_pitch = max(-1.0, min(1.0, float(r[0, 2])))
    pitch = math.asin(sin_pitch)
    if abs(sin_pitch) < 1.0 - 1e-12:
        roll = math.atan2(-r[1, 2], r[2, 2])
        yaw = math.atan2(-r[0, 1], r[0, 0])
    else:  # gimbal lock: only roll +/- yaw is defined; put it all in roll
        roll = math.atan2(r[2, 1], r[1, 1])
        yaw = 0.0
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


_FLOAT32_MAX = float(np.finfo(np.float32).max)


class FrameRows:
    """One frame's bodies as the 6DOF components send them, for every component at once.

    ``wire`` holds per body position (mm) and the nine matrix elements in wire order
    (float64, NaN for a lost body); the rotations of the tracked bodies (``rotations``, rows
    ``tracked``) give Euler angles only when a client streams an Euler component, and the
    residuals (``residuals_mm``, default 0.0) only for a residual one. The floats on the wire are
    these float64 values rounded to float32, as ``struct``'s ``f`` rounds them (and raises
    OverflowError where it did).
    """

    __slots__ = ("big", "count", "lost", "residuals_mm", "rotations", "tracked", "wire")

    def __init__(self, wire: np.ndarray, lost: np.ndarray, tracked: np.ndarray,
                 rotations: np.ndarray, residuals_mm: Sequence[float] | None,
                 big: bool) -> None:  # fmt: skip
        self.wire = wire
        self.lost = lost
        self.tracked = tracked  # indices of the tracked bodies, in order
        self.rotations = rotations  # (len(tracked), 3, 3)
        self.residuals_mm = residuals_mm
        self.big = big  # a float beyond float32's range: check for overflow
        self.count = int(wire.shape[0])

    def component_floats(self, kind: str) -> bytes:
        """The little-endian float32 body data of component ``kind`` (6d, 6dres, 6deuler, ...)."""
        euler = kind in ("6deuler", "6deulerres")
        residual = kind in ("6dres", "6deulerres")
        values = self.wire
        if euler:
            angles = np.full((self.count, 3), np.nan)
            for j, i in enumerate(self.tracked):
                angles[i] = euler_from_rotation(self.rotations[j])
            values = np.concatenate([values[:, :3], angles], axis=1)
        if residual:
            column = np.full((self.count, 1), np.nan)
            given = self.residuals_mm
            for i in self.tracked:
                column[i, 0] = 0.0 if given is None else float(given[i])
            values = np.concatenate([values, column], axis=1)
        with np.errstate(over="ignore"):
            floats = values.astype("<f4")
        if (self.big or euler or residual) and np.isinf(floats).any() and not (
            np.isinf(values).any()
        ):
            raise OverflowError("float too large to pack with f format")  # as struct.pack
        return floats.tobytes()


def _stack(items: Sequence[object], shape: tuple[int, ...]) -> np.ndarray:
    """float64 array of ``len(items)`` items of ``shape`` (each item reshaped like numpy would)."""
    try:
        return np.array(items, dtype=np.float64).reshape(len(items), *shape)
    except ValueError:  # ragged (e.g. (3, 1) next to (3,)): item by item
        return np.array([np.asarray(v, dtype=np.float64).reshape(shape) for v in items])


def encode_rows(
    bodies: Sequence[tuple[np.ndarray, np.ndarray] | None],
    occluded: Sequence[bool],
    residuals_mm: Sequence[float] | None = None,
) -> FrameRows:
    """A frame's :class:`FrameRows`: metres to mm, matrices in wire (column-major) order.

    A body that is None, occluded or not finite is lost (all NaN on the wire). Residuals default
    to 0.0 mm for a tracked body.
    """
    n = len(bodies)
    present = [i for i in range(n) if bodies[i] is not None and not occluded[i]]
    if not present:
        return FrameRows(np.full((n, 12), np.nan), np.ones(n, dtype=bool), np.zeros(0, dtype=int),
                         np.zeros((0, 3, 3)), residuals_mm, False)  # fmt: skip
    chosen = [bodies[i] for i in present]
    pos = _stack([b[0] for b in chosen], (3,)) * 1000.0  # type: ignore[index]
    rot = _stack([b[1] for b in chosen], (3, 3))  # type: ignore[index]
    matrix = rot.transpose(0, 2, 1).reshape(len(present), 9)
    rows = np.concatenate([pos, matrix], axis=1)
    if math.isfinite(float(rows.sum())):  # every one finite (a NaN or inf would show)
        tracked = np.asarray(present)
    else:
        finite = np.isfinite(rows).all(axis=1)
        tracked = np.asarray(present)[finite]
        rows, rot = rows[finite], rot[finite]
    if len(tracked) == n:
        wire = rows
    else:
        wire = np.full((n, 12), np.nan)
        wire[tracked] = rows
    lost = np.ones(n, dtype=bool)
    lost[tracked] = False
    big = bool(rows.size) and float(np.abs(rows).max()) > _FLOAT32_MAX
    return FrameRows(wire, lost, tracked, rot, residuals_mm, big)


def _packet(packet_type: int, payload: bytes) -> bytes:
    return _HEADER.pack(len(payload) + _HEADER.size, packet_type) + payload


def _string_packet(packet_type: int, text: str) -> bytes:
    return _packet(packet_type, text.encode() + b"\0")


def _parse_version(text: str) -> tuple[int, int] | None:
    try:
        major, minor = text.strip().split(".")
        return int(major), int(minor)
    except ValueError:
        return None


@dataclass
class _StreamRequest:
    components: list[str]
    divisor: int


@dataclass(eq=False)
class _Client:
    writer: asyncio.StreamWriter
    version: tuple[int, int] = _MAX_VERSION
    stream: _StreamRequest | None = None
    frames_seen: int = 0


class QtmServer:
    """Simulated QTM RT server streaming named 6DOF bodies to every connected client."""

    def __init__(
        self,
        body_names: Sequence[str],
        host: str = "127.0.0.1",
        port: int = 22223,
        frequency: float = 300.0,
        seed: int = 0,
    ) -> None:
        if not body_names:
            raise ValueError("QtmServer needs at least one body name")
        if len(set(body_names)) != len(body_names):
            raise ValueError(f"QtmServer body names must be unique, got {list(body_names)}")
        if host != "localhost":
            try:
                loopback = ipaddress.ip_address(host).is_loopback
            except ValueError:
                loopback = False
            if not loopback:
                raise ValueError(f"QtmServer binds loopback only; refusing host {host!r}")
        if frequency <= 0:
            raise ValueError(f"QtmServer frequency must be > 0 Hz, got {frequency}")
        self.body_names = list(body_names)
        self.host = host
        self.port = port
        self.frequency = float(frequency)
        self.faults = QtmFaults()
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._frame_number = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: asyncio.Server | None = None
        self._clients: set[_Client] = set()
        self._client_count = 0
        self._divisors: tuple[int, ...] = ()  # stream divisors of the streaming clients
        self._pending: list[tuple[int, int, FrameRows]] = []  # frames batched for the next flush
        self.frames_published = 0
        self.frames_dropped = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start listening (returns once the socket is bound; port 0 picks an ephemeral port)."""
        if self._thread is not None:
            return
        loop = asyncio.new_event_loop()
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            asyncio.set_event_loop(loop)
            try:
                self._server = loop.run_until_complete(
                    asyncio.start_server(self._handle_client, self.host, self.port)
                )
                self.port = self._server.sockets[0].getsockname()[1]
            except BaseException as exc:  # report bind errors to the caller
                failure.append(exc)
                ready.set()
                loop.close()
                return
            ready.set()
            try:
                loop.run_forever()
            finally:
                loop.run_until_complete(loop.shutdown_asyncgens())
                loop.close()

        thread = threading.Thread(target=run, name=f"qtm-server-{self.port}", daemon=True)
        thread.start()
        ready.wait()
        if failure:
            thread.join()
            raise RuntimeError(f"QtmServer cannot listen on {self.host}:{self.port}: {failure[0]}")
        self._loop = loop
        self._thread = thread

    def stop(self) -> None:
        """Close every client connection and the listener, and stop the loop thread."""
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        future = asyncio.run_coroutine_threadsafe(self._shutdown(), loop)
        with contextlib.suppress(Exception):
            future.result(timeout=5.0)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(timeout=5.0)
        self._loop = None
        self._thread = None
        self._server = None

    def restart(self) -> None:
        """Stop and start again on the same port (clients see their connection close)."""
        self.stop()
        self.start()

    async def _shutdown(self) -> None:
        if self._server is not None:
            self._server.close()
        for client in list(self._clients):
            client.writer.close()
        for client in list(self._clients):
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.writer.wait_closed(), 1.0)
        self._clients.clear()
        self._client_count = 0
        self._refresh_divisors()
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)

    def __enter__(self) -> QtmServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def clients(self) -> int:
        """Number of connected clients."""
        return self._client_count

    @property
    def frame_number(self) -> int:
        """Frame number of the last frame published (0 before the first)."""
        return self._frame_number

    @property
    def divisors(self) -> tuple[int, ...]:
        """Frame divisors of the clients streaming now (1: every frame)."""
        return self._divisors

    def set_frame_number(self, frame: int) -> None:
        """Continue frame numbers from ``frame`` (a lab resumed from its snapshot)."""
        with self._lock:
            self._frame_number = int(frame)

    def rng_state(self) -> dict[str, object]:
        """State of the frame-drop generator (for a lab snapshot)."""
        with self._lock:
            return dict(self._rng.bit_generator.state)

    def set_rng_state(self, state: dict[str, object]) -> None:
        """Continue the frame-drop generator from :meth:`rng_state`."""
        with self._lock:
            self._rng.bit_generator.state = state

    # ------------------------------------------------------------------ faults
    def set_occluded(self, names: Iterable[str]) -> None:
        """Report these bodies as lost (all NaN) until changed."""
        occluded = set(names)
        unknown = occluded - set(self.body_names)
        if unknown:
            raise ValueError(f"unknown body names {sorted(unknown)}; bodies are {self.body_names}")
        with self._lock:
            self.faults.occluded = occluded

    def set_drop_probability(self, p: float) -> None:
        """Silently skip each frame with probability p (frame numbers still advance)."""
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"drop probability must be within [0, 1], got {p}")
        with self._lock:
            self.faults.drop_probability = float(p)

    def set_measuring(self, measuring: bool) -> None:
        """Start/stop "measuring"; stopping ends every stream, StreamFrames then gets NoMoreData."""
        with self._lock:
            changed = self.faults.measuring != measuring
            self.faults.measuring = measuring
        if changed and self._loop is not None:
            self._loop.call_soon_threadsafe(self._on_measuring_changed, measuring)

    def _on_measuring_changed(self, measuring: bool) -> None:
        event = EVENT_CONNECTED if measuring else EVENT_CONNECTION_CLOSED
        for client in list(self._clients):
            if not measuring and client.stream is not None:
                client.stream = None
                self._write(client, _packet(PACKET_NO_MORE_DATA, b""))
            self._write(client, _packet(PACKET_EVENT, bytes([event])))
        self._refresh_divisors()

    def _refresh_divisors(self) -> None:
        """Loop thread: remember which frame numbers any client streams (read by producers)."""
        self._divisors = tuple(
            sorted({c.stream.divisor for c in self._clients if c.stream is not None})
        )

    def wants_next_frame(self) -> bool:
        """Whether any connected client streams the next frame number (False: nobody does)."""
        if not self.faults.measuring:
            return False
        upcoming = self._frame_number + 1
        return any(upcoming % d == 0 for d in self._divisors)

    def on_every_stream(self) -> bool:
        """Whether every client's stream carries the current frame number (True: none streams)."""
        if not self.faults.measuring:
            return True
        return all(self._frame_number % d == 0 for d in self._divisors)

    def next_on_every_stream(self) -> bool:
        """Whether every client's stream carries the next frame number (True: none streams)."""
        if not self.faults.measuring:
            return True
        upcoming = self._frame_number + 1
        return all(upcoming % d == 0 for d in self._divisors)

    def skip_frame(self) -> int:
        """Advance the frame number without sending anything (a frame no client streams)."""
        with self._lock:
            self._frame_number += 1
            return self._frame_number

    # ------------------------------------------------------------------ frames
    def publish_frame(
        self,
        timestamp_us: int,
        bodies: Sequence[tuple[np.ndarray, np.ndarray] | None],
        residuals_mm: Sequence[float] | None = None,
        flush: bool = True,
    ) -> int:
        """Publish one camera frame and return its frame number.

        `bodies[i]` is `(position (3,) in metres, rotation (3, 3) world-from-body)` for body i
        of `body_names`, or None when the body is lost. `residuals_mm` (optional) gives the
        residual reported by the residual components (default 0.0 mm for tracked bodies).
        With `flush=False` the frame waits for the next `flush()` (or flushing publish).
        """
        if len(bodies) != len(self.body_names):
            raise ValueError(
                f"publish_frame got {len(bodies)} bodies, the server has {len(self.body_names)}"
            )
        with self._lock:
            self._frame_number += 1
            frame = self._frame_number
            faults_occluded = set(self.faults.occluded)
            measuring = self.faults.measuring
            drop = (
                self.faults.drop_probability > 0.0
                and self._rng.random() < self.faults.drop_probability
            )
        if not measuring:
            return frame
        if drop:
            self.frames_dropped += 1
            return frame
        if self._loop is None or not any(frame % d == 0 for d in self._divisors):
            if flush:
                self.flush()
            return frame  # no client streams this frame number
        rows = encode_rows(bodies, [n in faults_occluded for n in self.body_names], residuals_mm)
        self.frames_published += 1
        self._pending.append((int(timestamp_us), frame, rows))
        if flush:
            self.flush()
        return frame

    def flush(self) -> None:
        """Send the frames batched so far (one loop wake-up for all of them)."""
        loop = self._loop
        if not self._pending:
            return
        batch, self._pending = self._pending, []
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # loop closed while stopping
                loop.call_soon_threadsafe(self._broadcast, batch)

    @staticmethod
    def _component(kind: str, rows: FrameRows) -> bytes:
        """One 6DOF component of a frame (its header and every body's floats)."""
        body_bytes = rows.component_floats(kind)
        size = _COMPONENT_6D_HEADER.size + len(body_bytes)
        return (_COMPONENT_6D_HEADER.pack(size, COMPONENT_TYPES[kind], rows.count, 0, 0)
                + body_bytes)  # fmt: skip

    def _broadcast(self, batch: Sequence[tuple[int, int, FrameRows]]) -> None:
        cache: dict[tuple[int, str], bytes] = {}  # (frame, component) -> bytes, across clients
        for client in list(self._clients):
            stream = client.stream
            if stream is None:
                continue
            transport = client.writer.transport
            if transport.get_write_buffer_size() > _WRITE_BUFFER_LIMIT:
                continue  # slow client: skip these frames for it (visible as frame-number gaps)
            packets = []
            for timestamp_us, frame, rows in batch:
                client.frames_seen += 1
                if stream.divisor > 1 and frame % stream.divisor != 0:
                    continue
                parts = []
                for kind in stream.components:
                    key = (frame, kind)
                    if key not in cache:
                        cache[key] = self._component(kind, rows)
                    parts.append(cache[key])
                payload = _DATA_HEADER.pack(timestamp_us, frame, len(parts)) + b"".join(parts)
                packets.append(_packet(PACKET_DATA, payload))
            if packets:
                self._write(client, b"".join(packets))

    # ------------------------------------------------------------------ protocol
    @staticmethod
    def _write(client: _Client, data: bytes) -> None:
        if not client.writer.is_closing():
            client.writer.write(data)

    async def _handle_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        client = _Client(writer)
        self._clients.add(client)
        self._client_count = len(self._clients)
        try:
            self._write(client, _string_packet(PACKET_COMMAND, "QTM RT Interface connected"))
            while True:
                header = await reader.readexactly(_HEADER.size)
                size, packet_type = _HEADER.unpack(header)
                if size < _HEADER.size or size > _MAX_COMMAND_BYTES:
                    self._write(client, _string_packet(PACKET_ERROR, f"Bad packet size {size}"))
                    break
                payload = await reader.readexactly(size - _HEADER.size)
                text = payload.rstrip(b"\0").decode(errors="replace").strip()
                if packet_type == PACKET_COMMAND:
                    self._on_command(client, text)
                elif packet_type == PACKET_XML:
                    self._write(
                        client,
                        _string_packet(
                            PACKET_ERROR, "Setting parameters is not supported by the simulated QTM"
                        ),
                    )
                else:
                    self._write(
                        client,
                        _string_packet(PACKET_ERROR, f"Unexpected packet type {packet_type}"),
                    )
                await writer.drain()
        except (asyncio.IncompleteReadError, ConnectionError, OSError):
            pass
        finally:
            self._clients.discard(client)
            self._client_count = len(self._clients)
            self._refresh_divisors()
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    def _on_command(self, client: _Client, text: str) -> None:
        words = text.split()
        if not words:
            self._write(client, _string_packet(PACKET_ERROR, "Empty command"))
            return
        command, args = words[0].lower(), words[1:]
        if command == "version":
            self._cmd_version(client, args)
        elif command == "qtmversion":
            self._write(client, _string_packet(PACKET_COMMAND, QTM_VERSION_TEXT))
        elif command == "byteorder":
            self._write(client, _string_packet(PACKET_COMMAND, "Byte order is little endian"))
        elif command == "getstate":
            event = EVENT_CONNECTED if self.faults.measuring else EVENT_CONNECTION_CLOSED
            self._write(client, _packet(PACKET_EVENT, bytes([event])))
        elif command == "getparameters":
            self._cmd_get_parameters(client, args)
        elif command == "streamframes":
            self._cmd_stream_frames(client, args)
        elif command == "disconnect":
            client.writer.close()
        else:
            self._write(
                client, _string_packet(PACKET_ERROR, f"Parse error: unknown command '{words[0]}'")
            )

    def _cmd_version(self, client: _Client, args: list[str]) -> None:
        if not args:
            major, minor = client.version
            self._write(client, _string_packet(PACKET_COMMAND, f"Version is {major}.{minor}"))
            return
        version = _parse_version(args[0])
        if version is None or not (_MIN_VERSION <= version <= _MAX_VERSION):
            self._write(
                client,
                _string_packet(PACKET_ERROR, f"Version {args[0]} is not supported (1.8 to 1.25)"),
            )
            return
        client.version = version
        self._write(client, _string_packet(PACKET_COMMAND, f"Version set to {args[0]}"))

    def parameters_xml(
        self, sections: Iterable[str], version: tuple[int, int] = _MAX_VERSION
    ) -> str:
        """The `GetParameters` XML for the given (lower-case) sections."""
        wanted = set(sections)
        if "all" in wanted:
            wanted = {"general", "3d", "6d"}
        major, minor = version
        parts = [f"<QTM_Parameters_Ver_{major}.{minor}>"]
        if "general" in wanted:
            parts.append(
                "<General>"
                f"<Frequency>{self.frequency:g}</Frequency>"
                "<Capture_Time>3600</Capture_Time>"
                "<Start_On_External_Trigger>false</Start_On_External_Trigger>"
                '<EulerAngles First="roll" Second="pitch" Third="yaw"/>'
                "</General>"
            )
        if "3d" in wanted:
            parts.append(
                "<The_3D><AxisUpwards>+Z</AxisUpwards><CalibrationTime>2026-12-01 09:00:00"
                "</CalibrationTime><Labels>0</Labels></The_3D>"
            )
        if "6d" in wanted:
            parts.append("<The_6D>")
            if version < (1, 21):
                parts.append(f"<Bodies>{len(self.body_names)}</Bodies>")
            for name in self.body_names:
                escaped = name.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
                parts.append(
                    f"<Body><Name>{escaped}</Name><Enabled>true</Enabled>"
                    '<Color R="255" G="0" B="0"/><MaximumResidual>10</MaximumResidual>'
                    "<MinimumMarkersInBody>3</MinimumMarkersInBody>"
                    "<BoneLengthTolerance>5</BoneLengthTolerance>"
                    '<Filter Preset="No filter"/><Points></Points></Body>'
                )
            if version < (1, 21):
                parts.append(
                    "<Euler><First>roll</First><Second>pitch</Second><Third>yaw</Third></Euler>"
                )
            parts.append("</The_6D>")
        parts.append(f"</QTM_Parameters_Ver_{major}.{minor}>")
        return "".join(parts)

    def _cmd_get_parameters(self, client: _Client, args: list[str]) -> None:
        sections = [a.lower() for a in args] or ["all"]
        supported = {"all", "general", "3d", "6d"}
        unsupported = [s for s in sections if s not in supported]
        if unsupported:
            self._write(
                client,
                _string_packet(
                    PACKET_ERROR,
                    f"Parameters not available in the simulated QTM: {' '.join(unsupported)}",
                ),
            )
            return
        xml = self.parameters_xml(sections, client.version)
        self._write(client, _string_packet(PACKET_XML, xml))

    def _cmd_stream_frames(self, client: _Client, args: list[str]) -> None:
        if not args:
            self._write(client, _string_packet(PACKET_ERROR, "StreamFrames needs arguments"))
            return
        if args[0].lower() == "stop":
            client.stream = None  # no reply
            self._refresh_divisors()
            return
        rate, *rest = args
        divisor = self._divisor(rate)
        components: list[str] = []
        for word in rest:
            kind = word.lower()
            if kind.startswith("udp") or kind.startswith("updport"):
                continue
            if kind in COMPONENT_TYPES:
                if kind not in components:
                    components.append(kind)
            elif kind in _KNOWN_OTHER_COMPONENTS:
                self._write(
                    client,
                    _string_packet(
                        PACKET_ERROR, f"Component {word} is not available in the simulated QTM"
                    ),
                )
                return
            else:
                self._write(
                    client, _string_packet(PACKET_ERROR, f"Parse error: unknown component '{word}'")
                )
                return
        if divisor is None:
            self._write(
                client, _string_packet(PACKET_ERROR, f"Parse error: bad frame rate '{rate}'")
            )
            return
        if not components:
            self._write(client, _string_packet(PACKET_ERROR, "StreamFrames needs a component"))
            return
        if not self.faults.measuring:
            client.stream = None
            self._write(client, _packet(PACKET_NO_MORE_DATA, b""))
            self._refresh_divisors()
            return
        client.stream = _StreamRequest(components, divisor)  # no reply: data packets start
        self._refresh_divisors()

    def _divisor(self, rate: str) -> int | None:
        word = rate.lower()
        if word == "allframes":
            return 1
        key, _, value = word.partition(":")
        try:
            number = float(value)
        except ValueError:
            return None
        if number <= 0:
            return None
        if key == "frequencydivisor":
            return max(1, round(number))
        if key == "frequency":
            return max(1, round(self.frequency / number))
        return None
