"""ROS-free core of the QTM bridge: decoding, rotations, time mapping and stream bookkeeping.

Conventions (established from Qualisys's own material; see the package README / report):

- 6D rotation matrix: the nine floats are **column-major**, `m[0..2]` is the first column
  (`R[0,0], R[1,0], R[2,0]`), and `R` maps body coordinates to global ones
  (`P_global = R @ P_local + P_origin`, QTM manual "Rotation angle calculations in QTM").
- 6DEuler angles: QTM default ("Qualisys standard"): roll about X, pitch about the rotated Y, yaw
  about the twice-rotated Z, right-hand positive, degrees: `R = Rx(roll) @ Ry(pitch) @ Rz(yaw)`.
- Positions arrive in millimetres; everything leaving this module is SI (metres, radians).
- Quaternions are `(x, y, z, w)` (geometry_msgs order), unit norm, with `w >= 0`.
"""

from __future__ import annotations

import math
import re
import struct
import xml.etree.ElementTree as ET
from array import array
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

Quaternion = tuple[float, float, float, float]

# Component name (parameter value, case-insensitive) -> (qtm_rt name, RT type id, bytes per body).
COMPONENTS: dict[str, tuple[str, int, int]] = {
    "6d": ("6d", 5, 48),
    "6deuler": ("6deuler", 6, 24),
    "6dres": ("6dres", 11, 52),
    "6deulerres": ("6deulerres", 12, 28),
}
COMPONENT_HEADER_BYTES = 16  # u32 size, u32 type, i32 body count, i16 drop rate, i16 out-of-sync
_DATA_HEADER = struct.Struct("<qII")
_COMPONENT_HEADER = struct.Struct("<IIi")
QUALISYS_STANDARD_EULER = ("roll", "pitch", "yaw")


class BridgeConfigError(ValueError):
    """Bad parameter value or an incompatible QTM setup (the message names the problem)."""


class ProtocolError(RuntimeError):
    """QTM sent something the bridge cannot use (malformed XML, inconsistent packet sizes)."""


# --------------------------------------------------------------------------- rotations
def qtm_matrix_to_rotation(m: Sequence[float]) -> np.ndarray:
    """3x3 rotation from the RT protocol's nine column-major floats."""
    return np.asarray(m, dtype=np.float64).reshape(3, 3).T


def _shepperd(
    m00: float,
    m01: float,
    m02: float,
    m10: float,
    m11: float,
    m12: float,
    m20: float,
    m21: float,
    m22: float,
) -> Quaternion:
    """Unnormalised quaternion (x, y, z, w) of a row-major rotation (Shepperd's method)."""
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-300))
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 1e-300))
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 1e-300))
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    return (x, y, z, w)


def rotation_to_quaternion(r: np.ndarray) -> Quaternion:
    """Unit quaternion (x, y, z, w), w >= 0, of a 3x3 rotation matrix (Shepperd's method)."""
    m00, m01, m02 = float(r[0, 0]), float(r[0, 1]), float(r[0, 2])
    m10, m11, m12 = float(r[1, 0]), float(r[1, 1]), float(r[1, 2])
    m20, m21, m22 = float(r[2, 0]), float(r[2, 1]), float(r[2, 2])
    return normalize_quaternion(_shepperd(m00, m01, m02, m10, m11, m12, m20, m21, m22))


def qtm_matrix_to_quaternion(m: Sequence[float]) -> Quaternion:
    """Unit quaternion of a QTM 6D rotation (nine column-major floats; pure Python, fast)."""
    m00, m10, m20, m01, m11, m21, m02, m12, m22 = m
    x, y, z, w = _shepperd(m00, m01, m02, m10, m11, m12, m20, m21, m22)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot convert rotation matrix {tuple(m)} to a quaternion")
    if w < 0.0:
        n = -n
    return (x / n, y / n, z / n, w / n)


def normalize_quaternion(q: Sequence[float]) -> Quaternion:
    """Unit-norm copy of q with w >= 0 (q and -q are the same rotation)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise quaternion {tuple(q)}")
    if w < 0.0:
        n = -n
    return (x / n, y / n, z / n, w / n)


def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> Quaternion:
    """Hamilton product a * b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def axis_angle_quaternion(axis: int, angle_rad: float) -> Quaternion:
    """Quaternion of a rotation by angle about coordinate axis 0 (X), 1 (Y) or 2 (Z)."""
    half = 0.5 * angle_rad
    v = [0.0, 0.0, 0.0]
    v[axis] = math.sin(half)
    return (v[0], v[1], v[2], math.cos(half))


def qtm_euler_to_quaternion(roll_deg: float, pitch_deg: float, yaw_deg: float) -> Quaternion:
    """Quaternion of Qualisys-standard Euler angles (degrees): `R = Rx(roll) Ry(pitch) Rz(yaw)`."""
    q = quaternion_multiply(
        axis_angle_quaternion(0, math.radians(roll_deg)),
        quaternion_multiply(
            axis_angle_quaternion(1, math.radians(pitch_deg)),
            axis_angle_quaternion(2, math.radians(yaw_deg)),
        ),
    )
    return normalize_quaternion(q)


def quaternion_angle(a: Sequence[float], b: Sequence[float]) -> float:
    """Rotation angle (rad) between two unit quaternions (atan2 form: exact near zero)."""
    ax, ay, az, aw = (float(v) for v in a)
    bx, by, bz, bw = (float(v) for v in b)
    dx, dy, dz, dw = quaternion_multiply((-ax, -ay, -az, aw), (bx, by, bz, bw))
    return 2.0 * math.atan2(math.sqrt(dx * dx + dy * dy + dz * dz), abs(dw))


# --------------------------------------------------------------------------- bodies
class BodySample(NamedTuple):
    """One body of one frame, in SI units (a NamedTuple: cheap to build at 1000s of frames/s)."""

    tracked: bool
    position: tuple[float, float, float]
    orientation: Quaternion
    residual: float  # metres; NaN when absent or lost


NAN_POSITION = (math.nan, math.nan, math.nan)
NAN_QUATERNION = (math.nan, math.nan, math.nan, math.nan)
LOST = BodySample(False, NAN_POSITION, NAN_QUATERNION, math.nan)


def decode_body(
    position_mm: Sequence[float],
    rotation: Sequence[float],
    euler: bool,
    residual_mm: float | None = None,
) -> BodySample:
    """Convert one body as it is on the wire (mm; 9 matrix floats or 3 Euler degrees)."""
    x, y, z = position_mm
    # NaN is the lost marker; a NaN anywhere makes the sum NaN (and inf - inf too).
    if not math.isfinite(x + y + z + sum(rotation)):
        return LOST
    try:
        q = qtm_euler_to_quaternion(*rotation) if euler else qtm_matrix_to_quaternion(rotation)
    except ValueError:
        return LOST
    residual = math.nan if residual_mm is None else residual_mm * 1e-3
    return BodySample(True, (x * 1e-3, y * 1e-3, z * 1e-3), q, residual)


_F32_POSE = struct.Struct("<7f")


def float32_pose(
    position: Sequence[float], orientation: Sequence[float]
) -> tuple[tuple[float, float, float], Quaternion]:
    """Position and quaternion rounded to float32 precision (still float64 in the message).

    The RT protocol sends 6DOF data as float32 (mm, matrix or Euler degrees): the extra digits
    of the mm -> m and rotation -> quaternion conversions in float64 are not information, but
    they make every float of a recorded frame incompressible. Rounding what the conversion
    derived back to float32 (relative error <= 2**-24, 60 nm at 1 m) keeps what QTM measured
    and lets zstd halve the mocap stream in a bag. NaN (a lost body) stays NaN.
    """
    try:
        x, y, z, qx, qy, qz, qw = _F32_POSE.unpack(_F32_POSE.pack(*position, *orientation))
    except (OverflowError, struct.error):  # beyond float32's range: leave it as it is
        px, py, pz = (float(v) for v in position)
        ox, oy, oz, ow = (float(v) for v in orientation)
        return (px, py, pz), (ox, oy, oz, ow)
    return (x, y, z), (qx, qy, qz, qw)


_BODY_FORMATS: dict[tuple[str, int], struct.Struct] = {}


def decode_component(
    data: bytes,
    offset: int,
    component: str,
    body_count: int,
    indices: Sequence[int] | None = None,
) -> list[BodySample]:
    """Decode the bodies of a 6DOF component of `body_count` bodies whose data starts at `offset`.

    `offset` is the position right after the component's 16-byte header (what the SDK's
    `QRTPacket.components[type] + 8` points at). One `struct.unpack_from` for all bodies; only
    the bodies at `indices` (in that order; None: all) are converted. One QTM stream carries
    every robot's bodies, so a fleet robot's bridge converts its own 3 of the 3 N, as decoding
    them all and keeping those does (`tests/mocap/test_conversion.py`).
    """
    kind = component.lower()
    key = (kind, body_count)
    fmt = _BODY_FORMATS.get(key)
    if fmt is None:
        fmt = struct.Struct(f"<{body_count * COMPONENTS[kind][2] // 4}f")
        _BODY_FORMATS[key] = fmt
    values = fmt.unpack_from(data, offset)
    euler = kind.startswith("6deuler")
    residual = kind.endswith("res")
    stride = COMPONENTS[kind][2] // 4
    rot_end = 6 if euler else 12
    samples = []
    for index in range(body_count) if indices is None else indices:
        if not 0 <= index < body_count:
            raise IndexError(f"body index {index} outside the component's {body_count} bodies")
        i = index * stride
        samples.append(
            decode_body(
                values[i : i + 3],
                values[i + 3 : i + rot_end],
                euler,
                values[i + rot_end] if residual else None,
            )
        )
    return samples


def decode_packet_bodies(packet: object, component: str) -> list[BodySample]:
    """All bodies of the requested component from a `qtm_rt.QRTPacket` via the SDK's getters.

    Reference path (slower; the bridge uses `decode_component`): tests check both agree.
    """
    kind = component.lower()
    if kind == "6d":
        result = packet.get_6d()  # type: ignore[attr-defined]
    elif kind == "6dres":
        result = packet.get_6d_residual()  # type: ignore[attr-defined]
    elif kind == "6deuler":
        result = packet.get_6d_euler()  # type: ignore[attr-defined]
    elif kind == "6deulerres":
        result = packet.get_6d_euler_residual()  # type: ignore[attr-defined]
    else:
        raise BridgeConfigError(f"unknown component {component!r}")
    if result is None:
        raise ProtocolError(f"data packet has no {component} component")
    _, bodies = result
    euler = kind.startswith("6deuler")
    samples = []
    for body in bodies:
        rotation = tuple(body[1]) if euler else body[1].matrix
        residual = body[2].residual if len(body) > 2 else None
        samples.append(decode_body(tuple(body[0]), rotation, euler, residual))
    return samples


_SINGLE = struct.Struct("<qIIIIi")


def check_packet_layout(data: bytes, component: str, body_count: int) -> None:
    """Raise ProtocolError unless the data payload holds exactly the expected 6DOF component.

    `data` is the payload after the 8-byte packet header (what `QRTPacket.data` holds).
    """
    _, type_id, per_body = COMPONENTS[component.lower()]
    if len(data) >= _SINGLE.size:  # fast path: the one component the bridge asked for
        _, _, count, size, ctype, bodies = _SINGLE.unpack_from(data, 0)
        if (
            count == 1
            and ctype == type_id
            and bodies == body_count
            and size == len(data) - _DATA_HEADER.size
            and size == COMPONENT_HEADER_BYTES + body_count * per_body
        ):
            return
    if len(data) < _DATA_HEADER.size:
        raise ProtocolError(f"data packet of {len(data)} bytes is shorter than its header")
    _, frame, count = _DATA_HEADER.unpack_from(data, 0)
    position = _DATA_HEADER.size
    found = False
    for _ in range(count):
        if position + _COMPONENT_HEADER.size > len(data):
            raise ProtocolError(f"frame {frame}: component header runs past the packet end")
        size, ctype, bodies = _COMPONENT_HEADER.unpack_from(data, position)
        if size < 8 or position + size > len(data):
            raise ProtocolError(
                f"frame {frame}: component type {ctype} claims {size} bytes, "
                f"{len(data) - position} remain in the packet"
            )
        if ctype == type_id:
            expected = COMPONENT_HEADER_BYTES + body_count * per_body
            if bodies != body_count:
                raise ProtocolError(
                    f"frame {frame}: {component} component has {bodies} bodies, "
                    f"the 6D parameters list {body_count}"
                )
            if size != expected:
                raise ProtocolError(
                    f"frame {frame}: {component} component is {size} bytes, expected "
                    f"{expected} for {body_count} bodies"
                )
            found = True
        position += size
    if position != len(data):
        raise ProtocolError(
            f"frame {frame}: components add up to {position} bytes, packet has {len(data)}"
        )
    if not found:
        raise ProtocolError(f"frame {frame}: no {component} component in the data packet")


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class QtmParameters:
    """What the bridge needs from `GetParameters General 6D`."""

    body_names: tuple[str, ...]
    euler: tuple[str, str, str] | None  # (First, Second, Third) as QTM reports them, lower-case
    frequency: float | None


def parse_parameters_xml(xml: bytes | str) -> QtmParameters:
    """Body names (in body-index order) and the Euler definition from the parameters XML."""
    text = xml.decode(errors="replace") if isinstance(xml, bytes) else xml
    text = text.rstrip("\0").strip()
    if not text:
        raise ProtocolError("QTM sent an empty parameters XML")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ProtocolError(f"malformed parameters XML from QTM ({exc}): {text[:120]!r}") from exc
    six_d = root.find("The_6D")
    if six_d is None:
        raise ProtocolError(
            f"parameters XML has no <The_6D> section (no 6DOF bodies defined in QTM?): "
            f"{text[:120]!r}"
        )
    names = []
    for index, body in enumerate(six_d.findall("Body")):
        name = body.findtext("Name")
        if name is None or not name.strip():
            raise ProtocolError(f"6DOF body #{index} in the parameters XML has no <Name>")
        names.append(name.strip())
    euler: tuple[str, str, str] | None = None
    element = root.find("General/EulerAngles")
    if element is not None:
        euler = (
            element.get("First", "").strip().lower(),
            element.get("Second", "").strip().lower(),
            element.get("Third", "").strip().lower(),
        )
    else:  # protocol < 1.21 kept it in The_6D
        legacy = six_d.find("Euler")
        if legacy is not None:
            euler = (
                (legacy.findtext("First") or "").strip().lower(),
                (legacy.findtext("Second") or "").strip().lower(),
                (legacy.findtext("Third") or "").strip().lower(),
            )
    frequency: float | None = None
    freq_text = root.findtext("General/Frequency")
    if freq_text:
        try:
            frequency = float(freq_text)
        except ValueError:
            frequency = None
    return QtmParameters(tuple(names), euler, frequency)


# --------------------------------------------------------------------------- parameters of the node
_RATE_RE = re.compile(r"^(allframes|frequency:(\d+(\.\d+)?)|frequencydivisor:(\d+))$", re.I)


def normalize_stream_rate(rate: str) -> str:
    """Validate "AllFrames" | "Frequency:n" | "FrequencyDivisor:n"; return the qtm_rt form."""
    text = rate.strip()
    match = _RATE_RE.match(text)
    if match is None:
        raise BridgeConfigError(
            f"stream_rate {rate!r} is not 'AllFrames', 'Frequency:n' or 'FrequencyDivisor:n'"
        )
    value = text.lower()
    number = value.partition(":")[2]
    if number and float(number) <= 0:
        raise BridgeConfigError(f"stream_rate {rate!r}: n must be > 0")
    return value


def normalize_component(component: str) -> str:
    """Validate the component parameter ("6D", "6DEuler", "6DRes", "6DEulerRes")."""
    kind = component.strip().lower()
    if kind not in COMPONENTS:
        raise BridgeConfigError(
            f"component {component!r} is not one of 6D, 6DEuler, 6DRes, 6DEulerRes"
        )
    return kind


def parse_rename_map(entries: Iterable[str]) -> dict[str, str]:
    """["old:new", ...] -> {old: new}; the last colon separates (QTM names may contain ':')."""
    mapping: dict[str, str] = {}
    for entry in entries:
        if not entry.strip():
            continue
        old, sep, new = entry.rpartition(":")
        if not sep or not old.strip() or not new.strip():
            raise BridgeConfigError(f"rename entry {entry!r} is not of the form 'old:new'")
        if old.strip() in mapping:
            raise BridgeConfigError(f"rename map names body {old.strip()!r} twice")
        mapping[old.strip()] = new.strip()
    if len(set(mapping.values())) != len(mapping):
        raise BridgeConfigError(f"rename map gives two bodies the same name: {mapping}")
    return mapping


_TOKEN_RE = re.compile(r"[^A-Za-z0-9_]")


def topic_token(name: str) -> str:
    """A valid ROS topic token for a body name ('New Body #1' -> 'New_Body_1')."""
    token = _TOKEN_RE.sub("_", name.strip())
    token = re.sub("_+", "_", token).strip("_") or "body"
    if token[0].isdigit():
        token = "body_" + token
    return token


@dataclass(frozen=True)
class BodySelection:
    """Which QTM body indices to publish, under which names."""

    indices: tuple[int, ...]
    names: tuple[str, ...]  # output names (after renaming), parallel to indices


def select_bodies(
    qtm_names: Sequence[str], wanted: Sequence[str], rename: dict[str, str]
) -> BodySelection:
    """Resolve the selection (empty = all) against QTM's bodies; unknown names raise."""
    wanted = [w for w in (s.strip() for s in wanted) if w]
    missing = [w for w in wanted if w not in qtm_names]
    if missing:
        raise BridgeConfigError(
            f"requested bodies {missing} are not among QTM's 6DOF bodies {list(qtm_names)}"
        )
    unknown_renames = [old for old in rename if old not in qtm_names]
    if unknown_renames:
        raise BridgeConfigError(
            f"rename map names bodies {unknown_renames} that QTM does not have {list(qtm_names)}"
        )
    indices = tuple(i for i, n in enumerate(qtm_names) if not wanted or n in wanted)
    names = tuple(rename.get(qtm_names[i], qtm_names[i]) for i in indices)
    if len(set(names)) != len(names):
        raise BridgeConfigError(f"body names are not unique after renaming: {list(names)}")
    return BodySelection(indices, names)


# --------------------------------------------------------------------------- time
@dataclass
class TimestampMapper:
    """Map QTM camera time (µs) onto the ROS clock (ns) with an offset fixed at stream start.

    `drift_ns` is how far behind the ROS clock each mapped stamp is at receipt
    (receive latency plus accumulated clock drift); the minimum over a window is the drift
    estimate, the offset is re-anchored only when it exceeds `max_drift_ns` either way.
    """

    max_drift_ns: int = 1_000_000_000
    window: int = 3000
    offset_ns: int | None = None
    reanchors: int = 0
    _last_qtm_us: int | None = None
    _count: int = 0  # lags seen since the last anchor
    # Sliding-window minimum in O(1) per frame: (index, lag) pairs with increasing lags.
    _minima: deque[tuple[int, int]] = field(default_factory=deque)

    def reset(self) -> None:
        """Forget the anchor (new stream)."""
        self.offset_ns = None
        self._last_qtm_us = None
        self._clear()

    def _clear(self) -> None:
        self._count = 0
        self._minima.clear()

    def map(self, qtm_us: int, ros_now_ns: int) -> int:
        """ROS stamp (ns) of a frame with QTM timestamp `qtm_us` received at `ros_now_ns`."""
        qtm_ns = int(qtm_us) * 1000
        if self._last_qtm_us is not None and qtm_us < self._last_qtm_us:
            self.reset()  # QTM time went backwards: QTM restarted or looped RT-from-file
        self._last_qtm_us = int(qtm_us)
        if self.offset_ns is None:
            self.offset_ns = ros_now_ns - qtm_ns
        stamp = qtm_ns + self.offset_ns
        lag = ros_now_ns - stamp
        minima = self._minima
        while minima and minima[-1][1] >= lag:
            minima.pop()
        minima.append((self._count, lag))
        self._count += 1
        if minima[0][0] <= self._count - 1 - self.window:
            minima.popleft()
        if lag < -self.max_drift_ns or (
            min(self._count, self.window) >= min(self.window, 100)
            and minima[0][1] > self.max_drift_ns
        ):
            self.reanchors += 1
            self.offset_ns = ros_now_ns - qtm_ns
            self._clear()
            stamp = ros_now_ns
        return stamp

    @property
    def drift_ns(self) -> int | None:
        """Smallest lag in the window (ns): the clock drift estimate (latency floor removed)."""
        return self._minima[0][1] if self._minima else None


# --------------------------------------------------------------------------- statistics
@dataclass
class FrameGapTracker:
    """Received and dropped frames from QTM frame numbers (gaps = drops)."""

    expected_step: int = 1
    received: int = 0
    dropped: int = 0
    restarts: int = 0
    last_frame: int | None = None

    def update(self, frame: int) -> int:
        """Account for one received frame; return the frames missed just before it."""
        self.received += 1
        missed = 0
        if self.last_frame is not None:
            step = frame - self.last_frame
            if step <= 0:
                self.restarts += 1  # frame numbers restarted (QTM restart / new measurement)
            elif step > self.expected_step:
                missed = max(0, round(step / self.expected_step) - 1)
                self.dropped += missed
        self.last_frame = frame
        return missed

    def reset_sequence(self) -> None:
        """A new stream starts: the next frame number is not compared with the last one."""
        self.last_frame = None


@dataclass
class StreamGaps:
    """Every gap between two consecutive frames of a session, on the wall clock and on ``clock``.

    The stall watch (:class:`mocap_bridge.qtm_client.QtmStreamClient`) takes a silence for a
    stall only when it lasts over ``stall_timeout`` on both clocks (a held simulated lab stops its
    clock with its frames), up to ``max_held_silence`` wall s; ``silence`` is that same figure
    for each gap, so ``max_silence`` below the stall timeout is the measured margin.
    """

    max_held_silence: float = 30.0
    gaps: int = 0
    max_wall: float = 0.0
    max_clock: float = 0.0
    max_silence: float = 0.0
    wall_over_half: int = 0  # gaps > 0.5 s of wall time
    wall_over_one: int = 0  # gaps > 1 s of wall time (the default stall timeout)
    _last: tuple[float, float] | None = None

    def update(self, wall: float, clock: float) -> float:
        """A frame arrived at ``wall`` / ``clock`` seconds; the silence of the gap before it."""
        last, self._last = self._last, (wall, clock)
        if last is None:
            return 0.0
        gap_wall, gap_clock = wall - last[0], max(0.0, clock - last[1])
        silence = gap_wall if gap_wall > self.max_held_silence else min(gap_wall, gap_clock)
        self.gaps += 1
        self.max_wall = max(self.max_wall, gap_wall)
        if last[1] > 0.0:  # a clock that had not started yet (sim time 0) jumps, not a gap
            self.max_clock = max(self.max_clock, gap_clock)
        self.max_silence = max(self.max_silence, silence)
        self.wall_over_half += gap_wall > 0.5
        self.wall_over_one += gap_wall > 1.0
        return silence

    def new_session(self) -> None:
        """A new session: its first frame follows no gap (a reconnect is not a frame gap)."""
        self._last = None

    def as_dict(self) -> dict[str, float]:
        """JSON figures (s)."""
        return {"gaps": self.gaps, "max_wall_s": round(self.max_wall, 4),
                "max_clock_s": round(self.max_clock, 4),
                "max_stall_silence_s": round(self.max_silence, 4),
                "wall_over_0.5_s": self.wall_over_half, "wall_over_1_s": self.wall_over_one}  # fmt: skip


class LatencyWindow:
    """Last N latency samples (seconds) with percentiles.

    A ring of C doubles (``array``): ``add`` is one store per frame, and reading percentiles
    is one numpy sort of the window, read in place (≈ 20 µs for 3000 samples), instead of a
    deque copy and an ``np.percentile`` per figure (≈ 0.2 ms each): the diagnostics timer holds
    the GIL, which the frame thread needs, that much less. Percentiles interpolate linearly, as
    ``np.percentile``'s default.
    """

    def __init__(self, size: int = 3000) -> None:
        if size < 1:
            raise ValueError(f"a latency window needs size >= 1, got {size}")
        self._samples = array("d", bytes(8 * size))
        self._size = size
        self._next = 0
        self._count = 0

    def add(self, seconds: float) -> None:
        """Record one sample (the oldest drops out of a full window)."""
        index = self._next
        self._samples[index] = seconds
        index += 1
        self._next = 0 if index == self._size else index
        if self._count < self._size:
            self._count += 1

    def percentiles(self, *qs: float) -> tuple[float, ...]:
        """q-th percentiles (0..100) of the window from one sort, NaN when empty."""
        n = self._count
        if n == 0:
            return tuple(math.nan for _ in qs)
        ordered = np.sort(np.frombuffer(self._samples, dtype=np.float64, count=n))
        out = []
        for q in qs:
            position = (n - 1) * min(max(q, 0.0), 100.0) / 100.0
            low = int(position)
            high = min(low + 1, n - 1)
            lo, hi = float(ordered[low]), float(ordered[high])
            out.append(lo + (hi - lo) * (position - low))
        return tuple(out)

    def percentile(self, q: float) -> float:
        """q-th percentile (0..100) of the window, NaN when empty."""
        return self.percentiles(q)[0]

    def __len__(self) -> int:
        return self._count


@dataclass
class TrackingStats:
    """Per-body tracked fraction over the last `window` frames."""

    names: Sequence[str]
    window: int = 300
    _history: list[deque[bool]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._history = [deque(maxlen=self.window) for _ in self.names]

    def update(self, tracked: Sequence[bool]) -> None:
        """Record one frame's tracked flags (parallel to names)."""
        for history, flag in zip(self._history, tracked, strict=True):
            history.append(bool(flag))

    def fractions(self) -> dict[str, float]:
        """Tracked fraction per body (NaN before any frame)."""
        return {
            name: (sum(h) / len(h)) if h else math.nan
            for name, h in zip(self.names, self._history, strict=True)
        }


def stream_divisor(stream_rate: str, camera_hz: float | None) -> int:
    """Expected frame-number step for a stream rate (for drop counting)."""
    key, _, value = stream_rate.lower().partition(":")
    if key == "frequencydivisor":
        return max(1, round(float(value)))
    if key == "frequency" and camera_hz:
        return max(1, round(camera_hz / float(value)))
    return 1
