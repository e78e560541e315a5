"""The bridge's pre-compiled CDR encoders give the bytes rclpy's own serializer gives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message, serialize_message

from mocap_bridge.cdr import PoseStampedEncoder, RigidBodyArrayEncoder
from mocap_bridge.conversion import TimestampMapper
from tensegrity_msgs.msg import RigidBody, RigidBodyArray


def masked(data: bytes, padding: tuple[tuple[int, int], ...]) -> bytes:
    """The bytes with CDR padding zeroed (rclpy leaves its buffer's old contents there)."""
    out = bytearray(data)
    for offset, size in padding:
        out[offset : offset + size] = bytes(size)
    return bytes(out)


@pytest.mark.parametrize(
    ("frame_id", "names"),
    [
        ("mocap", ["strut_1", "strut_2", "strut_3"]),
        ("m", ["a", "bb", "ccc", "dddd", "eeeee"]),  # every string-length alignment
        ("world_frame", []),
        ("", ["x"]),
    ],
)
def test_rigid_body_array_bytes_match_rclpy(frame_id: str, names: list[str]) -> None:
    rng = np.random.default_rng(len(names))
    encoder = RigidBodyArrayEncoder(frame_id, names)
    for _ in range(20):
        msg = RigidBodyArray()
        msg.header.frame_id = frame_id
        msg.header.stamp.sec = int(rng.integers(0, 2**31 - 1))
        msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
        msg.frame_number = int(rng.integers(0, 2**32 - 1))
        msg.qtm_timestamp_us = int(rng.integers(0, 2**63 - 1))
        rows = []
        for name in names:
            tracked = bool(rng.random() < 0.7)
            position = rng.normal(size=3).tolist() if tracked else [math.nan] * 3
            q = rng.normal(size=4)
            orientation = (q / np.linalg.norm(q)).tolist() if tracked else [math.nan] * 4
            residual = float(np.float32(rng.random() * 1e-3))
            body = RigidBody(name=name, tracked=tracked, residual=residual)
            p, o = body.pose.position, body.pose.orientation
            p.x, p.y, p.z = position
            o.x, o.y, o.z, o.w = orientation
            msg.bodies.append(body)
            rows.append((position, orientation, tracked, residual))
        data = encoder.encode(
            msg.header.stamp.sec, msg.header.stamp.nanosec, msg.frame_number,
            msg.qtm_timestamp_us, rows,
        )  # fmt: skip
        assert masked(data, encoder.padding) == masked(serialize_message(msg), encoder.padding)
        back = deserialize_message(data, RigidBodyArray)
        assert [b.name for b in back.bodies] == names and back.frame_number == msg.frame_number


def test_pose_stamped_bytes_match_rclpy() -> None:
    for frame_id in ("mocap", "ab", "abc", ""):
        msg = PoseStamped()
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
        p, o = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = 1.5, -2.0, 0.25
        o.x, o.y, o.z, o.w = 0.0, 0.0, math.sin(0.3), math.cos(0.3)
        data = PoseStampedEncoder(frame_id).encode(12, 345, (1.5, -2.0, 0.25), (o.x, o.y, o.z, o.w))
        padding = PoseStampedEncoder(frame_id).padding
        assert masked(data, padding) == masked(serialize_message(msg), padding)


def test_encoder_rejects_wrong_body_count() -> None:
    with pytest.raises(ValueError, match="2 bodies"):
        RigidBodyArrayEncoder("mocap", ["a", "b"]).encode(0, 0, 1, 1, [])


def test_timestamp_mapper_window_minimum_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    window = 50
    mapper = TimestampMapper(max_drift_ns=10**12, window=window)
    lags: list[int] = []
    now = 10**9
    for k in range(1000):
        qtm_us = k * 3333
        now = 10**9 + qtm_us * 1000 + int(rng.integers(0, 5_000_000))
        stamp = mapper.map(qtm_us, now)
        lags.append(now - stamp)
        assert mapper.drift_ns == min(lags[-window:])
