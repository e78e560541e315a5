"""The one RigidBodyArray decoder (FrameStore / decode_frame), on message-like objects (no ROS)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tensegrity_qd.core import compute_behavior, quaternion_to_matrix
from tensegrity_qd.io import FrameStore, decode_frame

NS = SimpleNamespace


def msg(t: float, bodies: list[tuple[str, bool, tuple[float, ...]]]) -> NS:
    sec = int(t)
    return NS(
        header=NS(stamp=NS(sec=sec, nanosec=round((t - sec) * 1e9)), frame_id="mocap"),
        frame_number=int(t * 100),
        bodies=[NS(name=n, tracked=tr, pose=NS(position=NS(x=p[0], y=p[1], z=p[2]),
                                                orientation=NS(x=p[3], y=p[4], z=p[5], w=p[6])))
                for n, tr, p in bodies],
    )  # fmt: skip


def yaw_q(a: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))


def test_decode_matches_names_and_marks_lost_bodies() -> None:
    m = msg(1.5, [("b", True, (1, 2, 3, *yaw_q(0.3))), ("zz", True, (0,) * 7),
                  ("a", False, (4, 5, 6, 0, 0, 0, 1))])  # fmt: skip
    (stamp, values, tracked), unknown = decode_frame(m, {"a": 0, "b": 1, "c": 2})
    assert stamp == pytest.approx(1.5) and unknown == ["zz"]
    assert tracked == [False, True, False]
    assert math.isnan(values[0]) and values[7:10] == [1, 2, 3]
    (_, kept, _), _ = decode_frame(m, {"a": 0, "b": 1, "c": 2}, keep_untracked=True)
    assert kept[:3] == [4, 5, 6]  # the raw pose of an untracked body, for bag inspection
    nan_pose = msg(2.0, [("a", True, (math.nan, 0, 0, 0, 0, 0, 1))])
    assert decode_frame(nan_pose, {"a": 0})[0][2] == [False]


def test_store_window_order_drops_and_capacity() -> None:
    store = FrameStore(("a", "b"), capacity=10)
    for i in range(25):
        store.add(msg(float(i), [("a", True, (i, 0, 0, *yaw_q(0.1 * i))),
                                 ("b", i % 3 != 0, (0, i, 0, 0, 0, 0, 1))]))  # fmt: skip
    assert len(store) == 10 and store.oldest == 15.0 and store.latest == 24.0
    store.add(msg(3.0, []))
    assert store.dropped_out_of_order == 1 and len(store) == 10
    w = store.window(13.0, 18.5)
    assert list(w.stamps) == [15.0, 16.0, 17.0, 18.0]
    assert list(w.positions[:, 0, 0]) == [15.0, 16.0, 17.0, 18.0]
    assert list(w.tracked[:, 1]) == [False, True, True, False]
    assert np.isnan(w.positions[0, 1]).all() and np.isnan(w.rotations[0, 1]).all()
    assert np.allclose(w.rotations[1, 0], quaternion_to_matrix(*yaw_q(1.6)))
    assert len(store.window(30.0, 40.0)) == 0
    with pytest.raises(ValueError, match="unique"):
        FrameStore(("a", "a"))


def test_store_feeds_the_descriptor() -> None:
    names = ("strut_1", "strut_2", "strut_3")
    store = FrameStore(names)
    for i in range(101):
        a = 0.5 * i / 100
        c, s = math.cos(a), math.sin(a)
        bodies = [(n, True, (0.2 * i / 100 + 0.1 * c * k, 0.1 * s * k, 0.05, *yaw_q(a)))
                  for k, n in enumerate(names)]  # fmt: skip
        store.add(msg(10.0 + i / 100, bodies))
    r = compute_behavior(store.window(10.0, 11.0))
    assert r.ok and r.frames == 101 and r.dpsi == pytest.approx(0.5)
