"""The one decoder of tensegrity_msgs/RigidBodyArray (raw CDR or a message) into frames.

:func:`decode_rigid_body_array` reads the little-endian CDR the live descriptor's raw
subscription hands over and a bag stores (no deserialisation); :func:`row_of_message` reads a
message object (rclpy's or rosbags'). Both give a :class:`FrameRow`, which :func:`row_values`
maps onto the configured bodies. Used by the live ``behavior_descriptor`` (:class:`FrameStore`),
by rebuilds, replay checks and reports (:func:`tensegrity_qd.io.frames.frames_from_bag`, from the
bag's raw CDR) and by :meth:`tensegrity_qd.io.bag_io.TrialBag.rigid_bodies`, so the live behavior
and the offline one are computed from the same numbers by construction. Bodies are matched by
name; a body absent from a frame, flagged untracked or with a non-finite pose is lost in that
frame; quaternions become matrices with :func:`tensegrity_qd.core.rotation.quaternions_to_matrices`;
a frame older than the newest one kept is dropped (counted).

Frame accounting (:func:`account`): QTM frame numbers step by the stream's divisor (1 for
AllFrames, n for FrequencyDivisor:n); a larger step is a gap, i.e. dropped frames. The stream's
rate is the camera rate (from the QTM timestamps) over that step, so a divided stream is expected
at its own rate, not at the camera's.
"""

from __future__ import annotations

import math
import struct
import threading
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import islice
from typing import Any, NamedTuple

import numpy as np

from tensegrity_qd.core.descriptor import Frames
from tensegrity_qd.core.rotation import quaternions_to_matrices
from tensegrity_qd.io.stamps import stamp_seconds

Row = tuple[float, list[float], list[bool]]  # stamp, 7 floats per body, tracked per body

_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_POSE = struct.Struct("<7d")

# QTM timestamps count microseconds, so a frame's ROS stamp can sit a fraction of a microsecond
# off the instant it was taken at: a frame within this of a window bound (e.g. the frame at
# motors-on) belongs to the window.
STAMP_TOLERANCE = 1e-6  # s


class FrameRow(NamedTuple):
    """One decoded mocap frame: stamp (s), QTM frame number and time (µs), bodies."""

    stamp: float
    frame_number: int
    qtm_timestamp_us: int
    bodies: tuple[tuple[str, bool, tuple[float, ...]], ...]  # (name, tracked, 7 pose floats)


def _aligned(pos: int, size: int) -> int:
    """CDR alignment: offsets count from the end of the 4-byte encapsulation header."""
    return pos + (-(pos - 4)) % size


def decode_rigid_body_array(raw: bytes | memoryview) -> FrameRow:
    """Decode a little-endian CDR RigidBodyArray (ValueError naming the problem otherwise)."""
    data = bytes(raw)
    if len(data) < 16 or data[1] != 1:
        raise ValueError("not a little-endian CDR RigidBodyArray (bad encapsulation header)")
    try:
        sec, nanosec = _STAMP.unpack_from(data, 4)
        (length,) = _U32.unpack_from(data, 12)
        pos = _aligned(16 + length, 4)
        (frame_number,) = _U32.unpack_from(data, pos)
        pos = _aligned(pos + 4, 8)
        (qtm_us,) = _U64.unpack_from(data, pos)
        pos += 8
        (count,) = _U32.unpack_from(data, pos)
        pos += 4
        bodies = []
        for _ in range(count):
            pos = _aligned(pos, 4)
            (length,) = _U32.unpack_from(data, pos)
            name = data[pos + 4 : pos + 3 + length].decode()
            pos = _aligned(pos + 4 + length, 8)
            pose = _POSE.unpack_from(data, pos)
            tracked = data[pos + 56] != 0
            pos = _aligned(pos + 57, 4) + 4  # residual (float32), unused by the descriptor
            bodies.append((name, tracked, pose))
        if pos > len(data):
            raise ValueError("truncated")
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"malformed RigidBodyArray CDR ({len(data)} bytes): {exc}") from exc
    return FrameRow(float(sec) + float(nanosec) * 1e-9, frame_number, qtm_us, tuple(bodies))


def row_of_message(msg: Any) -> FrameRow:
    """The :class:`FrameRow` of a RigidBodyArray message object (rclpy's or rosbags')."""
    bodies = []
    for body in msg.bodies:
        p, q = body.pose.position, body.pose.orientation
        bodies.append((str(body.name), bool(body.tracked), (p.x, p.y, p.z, q.x, q.y, q.z, q.w)))
    return FrameRow(
        stamp_seconds(msg.header.stamp),
        int(getattr(msg, "frame_number", 0)),
        int(getattr(msg, "qtm_timestamp_us", 0)),
        tuple(bodies),
    )


def row_values(
    row: FrameRow, index: Mapping[str, int], keep_untracked: bool = False
) -> tuple[list[float], list[bool], list[str]]:
    """7 floats per configured body, tracked per body, and the unknown names of one frame.

    Lost bodies are NaN unless ``keep_untracked`` (then their pose as sent, for inspection).
    """
    n = len(index)
    values = [math.nan] * (7 * n)
    tracked = [False] * n
    unknown: list[str] = []
    for name, flag, pose in row.bodies:
        i = index.get(name)
        if i is None:
            unknown.append(name)
            continue
        if flag or keep_untracked:
            values[7 * i : 7 * i + 7] = pose
            tracked[i] = flag and all(math.isfinite(v) for v in pose)
    return values, tracked, unknown


def decode_frame(
    msg: Any, index: Mapping[str, int], keep_untracked: bool = False
) -> tuple[Row, list[str]]:
    """(stamp, x y z qx qy qz qw per body, tracked per body) of one message; unknown names.

    ``msg`` is raw CDR or a message object; untracked bodies are NaN unless ``keep_untracked``.
    """
    row = (
        decode_rigid_body_array(msg) if isinstance(msg, bytes | memoryview) else row_of_message(msg)
    )
    values, tracked, unknown = row_values(row, index, keep_untracked)
    return (row.stamp, values, tracked), unknown


def frames_of(rows: Sequence[Row], n_bodies: int) -> Frames:
    """Decoded rows as a :class:`Frames` window (vectorised quaternion conversion)."""
    if not rows:
        return Frames.empty(n_bodies)
    stamps = np.array([r[0] for r in rows])
    data = np.array([r[1] for r in rows]).reshape(len(rows), n_bodies, 7)
    tracked = np.array([r[2] for r in rows], dtype=bool).reshape(len(rows), n_bodies)
    positions = np.where(tracked[..., None], data[:, :, :3], np.nan)
    rotations = quaternions_to_matrices(np.where(tracked[..., None], data[:, :, 3:], np.nan))
    return Frames(stamps, positions, rotations, tracked)


@dataclass(frozen=True)
class StreamAccount:
    """How complete a window of the stream is (frame numbers and rate of the stream received)."""

    frames: int  # frames in the window
    frame_step: int  # QTM frame-number step of the stream (its divisor)
    stream_rate_hz: float  # camera rate / step (NaN when unknown)
    dropped: int  # frame-number gaps inside the window
    expected: float  # frames the window should hold at the stream rate

    @property
    def fraction(self) -> float:
        """Frames received over frames expected (1.0 when nothing is expected)."""
        return 1.0 if self.expected <= 0 else min(1.0, self.frames / self.expected)


def account(
    frame_numbers: Sequence[int], qtm_us: Sequence[int], start: float, end: float,
    reference: tuple[Sequence[int], Sequence[int]] | None = None,
) -> StreamAccount:  # fmt: skip
    """Account for a window's frames (``reference``: more of the stream, to learn step and rate)."""
    numbers = np.asarray(reference[0] if reference else frame_numbers, dtype=np.int64)
    times = np.asarray(reference[1] if reference else qtm_us, dtype=np.int64)
    step, rate = 1, math.nan
    if numbers.size >= 2:
        dn = np.diff(numbers)
        forward = dn > 0
        if forward.any():
            step = int(dn[forward].min())
            period_us = np.diff(times)[forward] / dn[forward]
            period_us = period_us[period_us > 0]
            if period_us.size:
                rate = 1e6 / float(np.median(period_us)) / step
    window = np.asarray(frame_numbers, dtype=np.int64)
    dropped = 0
    if window.size >= 2:
        gaps = np.diff(window)
        gaps = gaps[gaps > step]
        dropped = int(np.sum(np.round(gaps / step) - 1)) if gaps.size else 0
    expected = (end - start) * rate if math.isfinite(rate) else float(window.size)
    return StreamAccount(int(window.size), step, rate, dropped, float(expected))


_Stored = tuple[
    float, int, int, list[float], list[bool]
]  # stamp, frame no., QTM µs, values, tracked


class FrameStore:
    """Bounded, thread-safe, time-ordered store of decoded frames of named bodies.

    ``add`` takes raw CDR (the live descriptor, bags) or a message object.
    """

    def __init__(self, body_names: Iterable[str], capacity: int = 1_000_000) -> None:
        """Store for ``body_names`` keeping the newest ``capacity`` frames."""
        self.body_names = tuple(body_names)
        if not self.body_names or len(set(self.body_names)) != len(self.body_names):
            raise ValueError(f"bodies must be unique names, got {list(self.body_names)}")
        self.index = {name: i for i, name in enumerate(self.body_names)}
        self.rows: deque[_Stored] = deque(maxlen=capacity)
        self.dropped_out_of_order = 0
        self.lock = threading.Lock()

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def latest(self) -> float | None:
        """Stamp of the newest frame."""
        with self.lock:
            return self.rows[-1][0] if self.rows else None

    @property
    def oldest(self) -> float | None:
        """Stamp of the oldest frame kept."""
        with self.lock:
            return self.rows[0][0] if self.rows else None

    def add(self, msg: Any) -> list[str]:
        """Decode and keep one frame (dropped when older than the newest); unknown names.

        Raw CDR that does not decode raises ValueError naming the problem.
        """
        row = (
            decode_rigid_body_array(msg)
            if isinstance(msg, bytes | memoryview)
            else row_of_message(msg)
        )
        values, tracked, unknown = row_values(row, self.index)
        with self.lock:
            if self.rows and row.stamp < self.rows[-1][0]:
                self.dropped_out_of_order += 1
            else:
                self.rows.append(
                    (row.stamp, row.frame_number, row.qtm_timestamp_us, values, tracked)
                )
        return unknown

    def _rows(self, start: float, end: float) -> tuple[list[_Stored], list[_Stored]]:
        lo, hi = start - STAMP_TOLERANCE, end + STAMP_TOLERANCE
        with self.lock:
            rows = [r for r in self.rows if lo <= r[0] <= hi]
            recent = list(islice(reversed(self.rows), 2000))[::-1]
        return rows, recent

    def window(self, start: float = -math.inf, end: float = math.inf) -> Frames:
        """Frames with ``start <= stamp <= end`` (within ``STAMP_TOLERANCE``)."""
        rows, _ = self._rows(start, end)
        return frames_of([(r[0], r[3], r[4]) for r in rows], len(self.body_names))

    def accounted_window(self, start: float, end: float) -> tuple[Frames, StreamAccount]:
        """Frames with ``start <= stamp <= end`` (within ``STAMP_TOLERANCE``), their accounting.

        The stream's step and rate are learnt from its newest 2000 frames.
        """
        rows, recent = self._rows(start, end)
        frames = frames_of([(r[0], r[3], r[4]) for r in rows], len(self.body_names))
        reference = ([r[1] for r in recent], [r[2] for r in recent])
        return frames, account([r[1] for r in rows], [r[2] for r in rows], start, end, reference)
