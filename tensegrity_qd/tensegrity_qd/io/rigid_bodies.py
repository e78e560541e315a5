"""The one decoder of tensegrity_msgs/RigidBodyArray (live message or bag CDR) into frames.

Used by the live ``behavior_descriptor`` (:class:`FrameStore`), by rebuilds, replay checks and
reports (:func:`tensegrity_qd.io.frames.frames_from_bag`) and by
:meth:`tensegrity_qd.io.bag_io.TrialBag.rigid_bodies`, so the live behavior and the offline one
are computed from the same numbers by construction. Bodies are matched by name; a body absent
from a frame, flagged untracked or with a non-finite pose is lost in that frame; quaternions
become matrices with :func:`tensegrity_qd.core.rotation.quaternions_to_matrices`; a frame older
than the newest one kept is dropped (counted).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from tensegrity_qd.core.descriptor import Frames
from tensegrity_qd.core.rotation import quaternions_to_matrices
from tensegrity_qd.io.stamps import stamp_seconds

Row = tuple[float, list[float], list[bool]]  # stamp, 7 floats per body, tracked per body


def decode_frame(
    msg: Any, index: Mapping[str, int], keep_untracked: bool = False
) -> tuple[Row, list[str]]:
    """(stamp, x y z qx qy qz qw per body, tracked per body) of one message; unknown names.

    Untracked bodies are NaN unless ``keep_untracked`` (then their pose as sent).
    """
    n = len(index)
    values = [math.nan] * (7 * n)
    tracked = [False] * n
    unknown: list[str] = []
    for body in msg.bodies:
        i = index.get(body.name)
        if i is None:
            unknown.append(body.name)
            continue
        flag = bool(body.tracked)
        if flag or keep_untracked:
            p, q = body.pose.position, body.pose.orientation
            pose = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
            values[7 * i : 7 * i + 7] = pose
            tracked[i] = flag and all(math.isfinite(v) for v in pose)
    return (stamp_seconds(msg.header.stamp), values, tracked), unknown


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


class FrameStore:
    """Bounded, thread-safe, time-ordered store of decoded frames of named bodies."""

    def __init__(self, body_names: Iterable[str], capacity: int = 1_000_000) -> None:
        """Store for ``body_names`` keeping the newest ``capacity`` frames."""
        self.body_names = tuple(body_names)
        if not self.body_names or len(set(self.body_names)) != len(self.body_names):
            raise ValueError(f"bodies must be unique names, got {list(self.body_names)}")
        self.index = {name: i for i, name in enumerate(self.body_names)}
        self.rows: deque[Row] = deque(maxlen=capacity)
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
        """Decode and keep one message (dropped when older than the newest); unknown names."""
        row, unknown = decode_frame(msg, self.index)
        with self.lock:
            if self.rows and row[0] < self.rows[-1][0]:
                self.dropped_out_of_order += 1
            else:
                self.rows.append(row)
        return unknown

    def window(self, start: float = -math.inf, end: float = math.inf) -> Frames:
        """Frames with ``start <= stamp <= end``."""
        with self.lock:
            rows = [r for r in self.rows if start <= r[0] <= end]
        return frames_of(rows, len(self.body_names))
