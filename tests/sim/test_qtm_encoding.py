"""The QTM server's vectorised 6DOF encoding gives the very bytes of the per-body one it replaced."""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np
import pytest

from tensegrity_sim.qtm_server import (
    COMPONENT_TYPES,
    QtmServer,
    encode_rows,
    euler_from_rotation,
    rotation_to_wire_matrix,
)

_HEADER = struct.Struct("<IIihh")
Body = tuple[np.ndarray, np.ndarray] | None


def reference_component(kind: str, bodies: Sequence[Body], occluded: Sequence[bool],
                        residuals_mm: Sequence[float] | None) -> bytes:  # fmt: skip
    """The encoding before the change (main 60946cf: a row per body, one struct.pack)."""
    rows: list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], float] | None] = []
    for index, body in enumerate(bodies):
        if body is None or occluded[index]:
            rows.append(None)
            continue
        position, rotation = body
        pos = np.asarray(position, dtype=np.float64).reshape(3) * 1000.0
        rot = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rot))):
            rows.append(None)
            continue
        residual = 0.0 if residuals_mm is None else float(residuals_mm[index])
        rows.append((tuple(pos.tolist()), rotation_to_wire_matrix(rot), euler_from_rotation(rot),
                     residual))  # fmt: skip
    euler = kind in ("6deuler", "6deulerres")
    residual_on = kind in ("6dres", "6deulerres")
    n_floats = (6 if euler else 12) + (1 if residual_on else 0)
    values: list[float] = []
    for row in rows:
        if row is None:
            values.extend([math.nan] * n_floats)
            continue
        p, matrix, angles, res = row
        values.extend(p)
        values.extend(angles if euler else matrix)
        if residual_on:
            values.append(res)
    body_bytes = struct.pack(f"<{len(values)}f", *values)
    size = _HEADER.size + len(body_bytes)
    return _HEADER.pack(size, COMPONENT_TYPES[kind], len(rows), 0, 0) + body_bytes


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def random_frame(rng: np.random.Generator, n: int) -> tuple[list[Body], list[bool], list[float] | None]:
    bodies: list[Body] = []
    for _ in range(n):
        roll = rng.random()
        if roll < 0.1:
            bodies.append(None)
            continue
        position = rng.normal(scale=2.0, size=3)
        rotation = random_rotation(rng)
        if roll < 0.15:
            position[rng.integers(3)] = math.nan  # not finite: lost
        elif roll < 0.2:
            rotation[rng.integers(3), rng.integers(3)] = math.inf
        elif roll < 0.25:  # gimbal lock
            rotation = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
        bodies.append((position, rotation))
    occluded = [bool(rng.random() < 0.1) for _ in range(n)]
    residuals = None if rng.random() < 0.5 else [float(v) for v in rng.random(n) * 3.0]
    return bodies, occluded, residuals


@pytest.mark.parametrize("kind", sorted(COMPONENT_TYPES))
def test_component_bytes_equal_the_per_body_encoding(kind: str) -> None:
    rng = np.random.default_rng(27)
    lost_seen = tracked_seen = 0
    for _ in range(400):
        n = int(rng.integers(1, 13))
        bodies, occluded, residuals = random_frame(rng, n)
        rows = encode_rows(bodies, occluded, residuals)
        lost_seen += int(rows.lost.sum())
        tracked_seen += int((~rows.lost).sum())
        got = QtmServer._component(kind, rows)
        assert got == reference_component(kind, bodies, occluded, residuals)
    assert lost_seen > 100 and tracked_seen > 1000  # both kinds of body were encoded


def test_lists_and_tuples_are_taken_as_arrays() -> None:
    rotation = random_rotation(np.random.default_rng(1))
    bodies: list[Body] = [((0.1, 0.2, 0.3), rotation.tolist())]  # type: ignore[list-item]
    rows = encode_rows(bodies, [False])
    assert QtmServer._component("6d", rows) == reference_component("6d", bodies, [False], None)


def test_a_float_beyond_float32_raises_as_struct_did() -> None:
    bodies: list[Body] = [(np.array([1e36, 0.0, 0.0]), np.eye(3))]  # 1e39 mm
    with pytest.raises(OverflowError):
        reference_component("6d", bodies, [False], None)
    with pytest.raises(OverflowError):
        QtmServer._component("6d", encode_rows(bodies, [False]))
