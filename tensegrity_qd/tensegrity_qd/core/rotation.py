"""The one quaternion / rotation module of tensegrity_qd (x, y, z, w order, as geometry_msgs)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def quaternions_to_matrices(q: NDArray[np.floating]) -> FloatArray:
    """Vectorised (x, y, z, w) quaternions (..., 4) to world-from-body matrices (..., 3, 3).

    Normalised here; a NaN or zero quaternion gives an all-NaN matrix.
    """
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        x, y, z, w = np.moveaxis(np.where(norm < 1e-12, np.nan, q / norm), -1, 0)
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


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> FloatArray:
    """World-from-body rotation matrix of one quaternion (NaN in, NaN out)."""
    return quaternions_to_matrices(np.array([x, y, z, w], dtype=np.float64))


def wrap_angle(a: float) -> float:
    """Wrap an angle into [-pi, pi] (pi stays pi)."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w
