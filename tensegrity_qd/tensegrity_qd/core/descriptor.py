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

from tensegrity_qd.core.rotation import wrap_angle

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
