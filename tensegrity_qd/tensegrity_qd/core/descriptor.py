"""Behavior descriptor of one trial (Doney et al. 2020), ROS-free.

``b = (dX, dY, dPsi)``: displacement and yaw change of the robot between motors-on and
motors-off, expressed in the robot's own frame at trial start.

Conventions (the documented choices):

* **Valid frames.** A frame is *valid* when every configured body is tracked (tracked flag
  set and finite pose). Only valid frames are used, for position and for yaw alike, so the
  start and end poses are always built from the same set of bodies:
  the start pose is the first valid frame of the window, the end pose the last one.
  Frames with a gap (any body lost) are ignored; ``tracking_quality`` is the fraction of
  valid frames in the window and the trial fails below ``min_tracking_quality``.
* **Position** is the centroid of the struts' positions.
* **Yaw** (``yaw_reference`` = a body name, the paper's way): the ZYX yaw
  ``psi = atan2(R[1,0], R[0,0])`` of that body's world-from-body rotation, i.e. the heading
  of the body's x axis (along the strut) projected on the ground plane. It is unwrapped
  over the valid frames of the trial; it is ill-defined if that strut stands vertical.
* **Yaw** (``yaw_reference="fitted"``): a frame fitted to all struts. Each strut gives two
  points (its centre and a point ``lever_arm`` metres along its x axis); the yaw change of
  every valid frame relative to the start frame is the 2-D Kabsch (Procrustes) rotation of
  these points about their centroid in the ground plane. The start heading ``psi0`` is the
  heading of the summed strut x axes projected on the ground plane.
* ``dpsi`` is the unwrapped total yaw change wrapped into ``[-pi, pi]`` (as the paper
  bounds it); the unwrapped total (multi-turn) is kept in ``dpsi_total``.
* ``(dx, dy) = Rz(-psi0) (c_end - c_start)[:2]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

DEFAULT_BODIES: tuple[str, ...] = ("strut_1", "strut_2", "strut_3")
FITTED = "fitted"

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Frames:
    """Rigid-body frames of a time window, oldest first.

    ``stamps`` (N,) seconds, ``positions`` (N,B,3) metres, ``rotations`` (N,B,3,3)
    world-from-body, ``tracked`` (N,B).
    """

    stamps: FloatArray
    positions: FloatArray
    rotations: FloatArray
    tracked: BoolArray

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    @staticmethod
    def empty(n_bodies: int) -> Frames:
        """Return a window with no frames."""
        return Frames(
            np.zeros(0),
            np.zeros((0, n_bodies, 3)),
            np.zeros((0, n_bodies, 3, 3)),
            np.zeros((0, n_bodies), dtype=bool),
        )


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> FloatArray:
    """World-from-body rotation matrix of a quaternion (normalised here; NaN in, NaN out)."""
    q = np.array([x, y, z, w], dtype=np.float64)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n < 1e-12:
        return np.full((3, 3), np.nan)
    x, y, z, w = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternions_to_matrices(q: NDArray[np.floating]) -> FloatArray:
    """Vectorised (x, y, z, w) quaternions (..., 4) to rotation matrices (..., 3, 3); NaN stays NaN."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        x, y, z, w = np.moveaxis(q / norm, -1, 0)
    out = np.empty((*q.shape[:-1], 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


class PoseBuffer:
    """Time-indexed ring buffer of rigid-body frames (fixed capacity, oldest dropped)."""

    def __init__(
        self,
        body_names: Sequence[str] = DEFAULT_BODIES,
        capacity: int = 36000,
        on_out_of_order: str = "raise",
    ) -> None:
        """Create a buffer for ``body_names``; ``on_out_of_order`` is "raise" or "drop"."""
        names = tuple(body_names)
        if not names:
            raise ValueError("PoseBuffer needs at least one body name")
        if len(set(names)) != len(names):
            raise ValueError(f"PoseBuffer body names must be unique, got {list(names)}")
        if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity < 1:
            raise ValueError(f"PoseBuffer capacity must be a positive integer, got {capacity!r}")
        if on_out_of_order not in ("raise", "drop"):
            raise ValueError(f"on_out_of_order must be 'raise' or 'drop', got {on_out_of_order!r}")
        self.body_names = names
        self.capacity = capacity
        self._policy = on_out_of_order
        b = len(names)
        self._stamps = np.zeros(capacity)
        self._pos = np.zeros((capacity, b, 3))
        self._rot = np.zeros((capacity, b, 3, 3))
        self._tracked = np.zeros((capacity, b), dtype=bool)
        self._head = 0  # index of the oldest frame
        self._count = 0
        self.dropped_out_of_order = 0

    def __len__(self) -> int:
        return self._count

    def index_of(self, name: str) -> int:
        """Column of body ``name``."""
        try:
            return self.body_names.index(name)
        except ValueError:
            raise KeyError(
                f"unknown body {name!r}; buffer bodies: {list(self.body_names)}"
            ) from None

    @property
    def latest_stamp(self) -> float | None:
        """Stamp of the newest frame, None when empty."""
        if self._count == 0:
            return None
        return float(self._stamps[(self._head + self._count - 1) % self.capacity])

    @property
    def oldest_stamp(self) -> float | None:
        """Stamp of the oldest frame, None when empty."""
        return None if self._count == 0 else float(self._stamps[self._head])

    def clear(self) -> None:
        """Drop every frame."""
        self._head = 0
        self._count = 0

    def append(
        self,
        stamp: float,
        positions: NDArray[np.floating] | Sequence[Sequence[float]],
        rotations: NDArray[np.floating] | Sequence[Sequence[Sequence[float]]],
        tracked: NDArray[np.bool_] | Sequence[bool],
    ) -> bool:
        """Store one frame; returns False if it was dropped as out of order.

        Stamps must be non-decreasing; an older stamp raises ValueError (or is dropped
        and counted in ``dropped_out_of_order`` with ``on_out_of_order="drop"``).
        """
        b = len(self.body_names)
        pos = np.asarray(positions, dtype=np.float64)
        rot = np.asarray(rotations, dtype=np.float64)
        trk = np.asarray(tracked, dtype=bool)
        if pos.shape != (b, 3) or rot.shape != (b, 3, 3) or trk.shape != (b,):
            raise ValueError(
                f"frame shapes must be positions ({b},3), rotations ({b},3,3), tracked ({b},); "
                f"got {pos.shape}, {rot.shape}, {trk.shape}"
            )
        t = float(stamp)
        if not math.isfinite(t):
            raise ValueError(f"frame stamp must be finite, got {stamp!r}")
        last = self.latest_stamp
        if last is not None and t < last:
            if self._policy == "drop":
                self.dropped_out_of_order += 1
                return False
            raise ValueError(f"frame stamp {t:.9f} is older than the newest frame {last:.9f}")
        i = (self._head + self._count) % self.capacity
        self._stamps[i] = t
        self._pos[i] = pos
        self._rot[i] = rot
        self._tracked[i] = trk
        if self._count < self.capacity:
            self._count += 1
        else:
            self._head = (self._head + 1) % self.capacity
        return True

    def _segments(self) -> list[slice]:
        end = self._head + self._count
        if end <= self.capacity:
            return [slice(self._head, end)]
        return [slice(self._head, self.capacity), slice(0, end - self.capacity)]

    def window(self, start: float, end: float) -> Frames:
        """Frames with ``start <= stamp <= end`` (copies), oldest first."""
        if not (math.isfinite(start) and math.isfinite(end)):
            raise ValueError(f"window bounds must be finite, got [{start}, {end}]")
        if end < start:
            raise ValueError(f"window end {end} is before its start {start}")
        parts: list[NDArray[np.intp]] = []
        for seg in self._segments():
            st = self._stamps[seg]
            lo = int(np.searchsorted(st, start, side="left"))
            hi = int(np.searchsorted(st, end, side="right"))
            if hi > lo:
                parts.append(np.arange(seg.start + lo, seg.start + hi))
        if not parts:
            return Frames.empty(len(self.body_names))
        idx = np.concatenate(parts)
        return Frames(
            self._stamps[idx].copy(),
            self._pos[idx].copy(),
            self._rot[idx].copy(),
            self._tracked[idx].copy(),
        )


@dataclass(frozen=True)
class BehaviorResult:
    """Behavior ``(dx, dy, dpsi)`` of a window (m, m, rad) with its tracking quality."""

    dx: float
    dy: float
    dpsi: float
    tracking_quality: float
    frames: int
    start: float
    end: float
    ok: bool
    message: str
    dpsi_total: float = 0.0  # unwrapped yaw change (multi-turn), radians


def wrap_angle(a: float) -> float:
    """Wrap an angle into [-pi, pi] (pi stays pi)."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def _valid_mask(frames: Frames) -> BoolArray:
    pos_ok = np.isfinite(frames.positions).all(axis=2)
    rot_ok = np.isfinite(frames.rotations).all(axis=(2, 3))
    return np.asarray((frames.tracked & pos_ok & rot_ok).all(axis=1))


def _fitted_yaws(pos: FloatArray, rot: FloatArray, lever_arm: float) -> tuple[FloatArray, float]:
    """Per-frame yaw change relative to frame 0 (wrapped) and the start heading psi0."""
    axes = rot[:, :, :, 0]  # (N,B,3) body x axes in the world frame
    pts = np.concatenate([pos, pos + lever_arm * axes], axis=1)[:, :, :2]  # (N,2B,2)
    centred = pts - pts.mean(axis=1, keepdims=True)
    ref = centred[0]
    dots = np.einsum("nij,ij->n", centred, ref)
    cross = centred[:, :, 1] @ ref[:, 0] - centred[:, :, 0] @ ref[:, 1]
    rel = np.arctan2(cross, dots)
    heading = axes[0].sum(axis=0)
    psi0 = math.atan2(float(heading[1]), float(heading[0]))
    return rel, psi0


def compute_behavior(
    frames: Frames,
    yaw_reference: str = "strut_1",
    body_names: Sequence[str] = DEFAULT_BODIES,
    min_tracking_quality: float = 0.9,
    *,
    min_frames: int = 2,
    lever_arm: float = 0.1,
) -> BehaviorResult:
    """Behavior of the robot over ``frames`` (see the module docstring for the conventions).

    ``yaw_reference`` is a body name of ``body_names`` or ``"fitted"``. ``ok`` is False with a
    message when the window holds fewer than ``min_frames`` valid frames or the tracking
    quality is below ``min_tracking_quality``; the behavior fields are still filled when
    at least two valid frames exist.
    """
    names = tuple(body_names)
    n = len(frames)
    if frames.positions.shape[1:] != (len(names), 3):
        raise ValueError(
            f"frames hold {frames.positions.shape[1]} bodies but {len(names)} names were given"
        )
    if yaw_reference != FITTED and yaw_reference not in names:
        raise ValueError(
            f"yaw_reference {yaw_reference!r} is neither 'fitted' nor a body of {list(names)}"
        )
    if not 0.0 <= min_tracking_quality <= 1.0:
        raise ValueError(f"min_tracking_quality must be in 0..1, got {min_tracking_quality}")
    if n == 0:
        return BehaviorResult(0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, False, "no mocap frames in window")
    valid = _valid_mask(frames)
    idx = np.flatnonzero(valid)
    quality = float(valid.mean())
    t0, t1 = float(frames.stamps[0]), float(frames.stamps[-1])
    if idx.size < 2:
        return BehaviorResult(
            0.0, 0.0, 0.0, quality, n, t0, t1, False,
            f"tracking lost: {idx.size} of {n} frames have every body tracked",
        )  # fmt: skip
    pos = frames.positions[idx]
    rot = frames.rotations[idx]
    if yaw_reference == FITTED:
        rel, psi0 = _fitted_yaws(pos, rot, lever_arm)
        unwrapped = np.unwrap(rel)
        total = float(unwrapped[-1] - unwrapped[0])
    else:
        k = names.index(yaw_reference)
        yaw = np.arctan2(rot[:, k, 1, 0], rot[:, k, 0, 0])
        unwrapped = np.unwrap(yaw)
        psi0 = float(yaw[0])
        total = float(unwrapped[-1] - unwrapped[0])
    centroid = pos.mean(axis=1)
    d = centroid[-1] - centroid[0]
    c, s = math.cos(psi0), math.sin(psi0)
    dx = c * float(d[0]) + s * float(d[1])
    dy = -s * float(d[0]) + c * float(d[1])
    start, end = float(frames.stamps[idx[0]]), float(frames.stamps[idx[-1]])
    ok = True
    message = ""
    if idx.size < min_frames:
        ok, message = False, f"too few frames: {idx.size} valid, at least {min_frames} needed"
    elif quality < min_tracking_quality:
        ok = False
        message = (
            f"tracking lost: quality {quality:.3f} below {min_tracking_quality:.3f} "
            f"({idx.size} of {n} frames have every body tracked)"
        )
    return BehaviorResult(dx, dy, wrap_angle(total), quality, n, start, end, ok, message, total)
