"""Behavior descriptor maths: frames, yaw unwrapping, tilt, NaN gaps, ring buffer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tensegrity_qd.core import (
    Frames,
    compute_behavior,
    quaternion_to_matrix,
    wrap_angle,
)

OFFSETS = np.array([[0.05, 0.0, 0.0], [-0.025, 0.043, 0.0], [-0.025, -0.043, 0.0]])  # zero mean


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# Struts' own orientation in the robot frame: strut_1 has no yaw offset (robot x = strut_1 x).
STRUT_REL = [ry(0.4) @ rx(0.2), rz(2.1) @ ry(-0.3), rz(-2.0) @ rx(0.5)]


def make_frames(
    c0: tuple[float, float, float],
    psi0: float,
    d_robot: tuple[float, float],
    dpsi_total: float,
    n: int = 301,
    tilt: tuple[float, float] = (0.0, 0.0),
) -> Frames:
    """Robot moving linearly by d_robot (start frame) while turning by dpsi_total."""
    stamps = np.linspace(100.0, 110.0, n)
    pos = np.zeros((n, 3, 3))
    rot = np.zeros((n, 3, 3, 3))
    d_world = rz(psi0)[:2, :2] @ np.array(d_robot)
    for i in range(n):
        s = i / (n - 1)
        psi = psi0 + s * dpsi_total
        c = np.array(c0) + np.array([d_world[0] * s, d_world[1] * s, 0.0])
        body = rz(psi) @ ry(tilt[0] * math.sin(7 * s)) @ rx(tilt[1] * math.cos(5 * s))
        for k in range(3):
            pos[i, k] = c + body @ OFFSETS[k]
            rot[i, k] = body @ STRUT_REL[k]
    return Frames(stamps, pos, rot, np.ones((n, 3), dtype=bool))


@pytest.mark.parametrize("ref", ["strut_1", "fitted"])
def test_arbitrary_start_pose_and_yaw(ref: str) -> None:
    fr = make_frames((1.2, -0.7, 0.1), 2.5, (0.1, -0.05), 0.3)
    r = compute_behavior(fr, yaw_reference=ref)
    assert r.ok, r.message
    assert r.dpsi == pytest.approx(0.3, abs=1e-9)
    assert r.tracking_quality == 1.0 and r.frames == 301
    assert (r.start, r.end) == (100.0, 110.0)
    if ref == "strut_1":
        assert (r.dx, r.dy) == pytest.approx((0.1, -0.05), abs=1e-9)
    else:  # fitted heading differs from strut_1's, but the displacement length is frame-free
        assert math.hypot(r.dx, r.dy) == pytest.approx(math.hypot(0.1, -0.05), abs=1e-9)


def test_other_strut_reference_rotates_displacement() -> None:
    fr = make_frames((0.0, 0.0, 0.0), 0.0, (0.1, 0.0), 0.0)
    r = compute_behavior(fr, yaw_reference="strut_2")
    # strut_2 heading = yaw of rz(2.1) @ ry(-0.3) = 2.1 rad: displacement seen from it
    assert (r.dx, r.dy) == pytest.approx((0.1 * math.cos(2.1), -0.1 * math.sin(2.1)), abs=1e-9)


@pytest.mark.parametrize("ref", ["strut_1", "fitted"])
def test_wrap_around_at_180(ref: str) -> None:
    fr = make_frames((0.0, 0.0, 0.0), math.radians(170), (0.0, 0.0), math.radians(20))
    r = compute_behavior(fr, yaw_reference=ref)
    assert math.degrees(r.dpsi) == pytest.approx(20.0, abs=1e-7)
    fr = make_frames((0.0, 0.0, 0.0), math.radians(-170), (0.0, 0.0), math.radians(-20))
    assert math.degrees(compute_behavior(fr, yaw_reference=ref).dpsi) == pytest.approx(-20.0)


@pytest.mark.parametrize("ref", ["strut_1", "fitted"])
def test_multi_turn_unwrapping(ref: str) -> None:
    total = 2 * math.pi * 3.25  # 3 and a quarter turns in 600 frames (< pi per frame)
    fr = make_frames((0.3, 0.3, 0.0), -1.0, (0.02, 0.0), total, n=600)
    r = compute_behavior(fr, yaw_reference=ref)
    assert r.dpsi_total == pytest.approx(total, abs=1e-7)
    assert r.dpsi == pytest.approx(math.pi / 2, abs=1e-7)
    assert -math.pi <= r.dpsi <= math.pi


def test_tilted_struts_changing_roll_pitch_do_not_fake_yaw() -> None:
    fr = make_frames((0.0, 0.5, 0.2), -0.8, (-0.2, 0.15), 0.0, tilt=(0.6, 0.5))
    rot = fr.rotations.copy()
    for i in range(len(fr)):  # strut_1 strongly pitched/rolled (changing), heading fixed
        s = i / (len(fr) - 1)
        rot[i, 0] = rz(-0.8) @ ry(0.9 * math.sin(7 * s)) @ rx(1.2 * math.cos(5 * s))
    r = compute_behavior(Frames(fr.stamps, fr.positions, rot, fr.tracked))
    assert r.dpsi == pytest.approx(0.0, abs=1e-9)
    # tilt of the whole body moves the centroid not at all (offsets have zero mean)
    assert (r.dx, r.dy) == pytest.approx((-0.2, 0.15), abs=1e-9)


def test_nan_gaps_use_first_and_last_fully_tracked_frames() -> None:
    fr = make_frames((0.0, 0.0, 0.0), 0.7, (0.2, 0.1), 1.0, n=101)
    clean = compute_behavior(fr)
    pos, rot, trk = fr.positions.copy(), fr.rotations.copy(), fr.tracked.copy()
    for i in (10, 11, 12, 50, 77):  # interior gaps: same behavior, quality drops
        pos[i, 1] = np.nan
        rot[i, 1] = np.nan
        trk[i, 1] = False
    gappy = compute_behavior(Frames(fr.stamps, pos, rot, trk), min_tracking_quality=0.9)
    assert gappy.ok
    assert gappy.tracking_quality == pytest.approx(96 / 101)
    assert (gappy.dx, gappy.dy, gappy.dpsi) == pytest.approx((clean.dx, clean.dy, clean.dpsi))
    # lose strut_3 in the first frame: the start moves to frame 1
    trk[0, 2] = False
    pos[0, 2] = np.nan
    r = compute_behavior(Frames(fr.stamps, pos, rot, trk), min_tracking_quality=0.9)
    assert r.start == fr.stamps[1]
    assert r.dpsi == pytest.approx(1.0 * 100 / 100 - 1.0 / 100, abs=1e-9)
    # a body flagged tracked but with a NaN pose counts as lost
    pos2 = fr.positions.copy()
    pos2[40:, 0] = np.nan
    bad = compute_behavior(Frames(fr.stamps, pos2, fr.rotations, fr.tracked))
    assert not bad.ok and "tracking lost" in bad.message
    assert bad.tracking_quality == pytest.approx(40 / 101)


def test_tracking_lost_and_too_few_frames() -> None:
    fr = make_frames((0.0, 0.0, 0.0), 0.0, (0.1, 0.0), 0.0, n=10)
    trk = fr.tracked.copy()
    trk[::2, 0] = False
    r = compute_behavior(Frames(fr.stamps, fr.positions, fr.rotations, trk))
    assert not r.ok and r.tracking_quality == 0.5 and "0.500" in r.message
    one = Frames(fr.stamps[:1], fr.positions[:1], fr.rotations[:1], fr.tracked[:1])
    r1 = compute_behavior(one)
    assert not r1.ok and r1.frames == 1
    r2 = compute_behavior(fr, min_frames=20)
    assert not r2.ok and "too few" in r2.message


def test_empty_window() -> None:
    r = compute_behavior(Frames.empty(3))
    assert not r.ok and r.frames == 0 and "no mocap frames" in r.message


def test_bad_arguments() -> None:
    fr = make_frames((0.0, 0.0, 0.0), 0.0, (0.1, 0.0), 0.0, n=5)
    with pytest.raises(ValueError, match="yaw_reference"):
        compute_behavior(fr, yaw_reference="strut_9")
    with pytest.raises(ValueError, match="bodies"):
        compute_behavior(fr, body_names=("a", "b"))


def test_wrap_angle() -> None:
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(math.radians(190)) == pytest.approx(math.radians(-170))


def test_quaternion_to_matrix() -> None:
    a = 0.9
    m = quaternion_to_matrix(0.0, 0.0, math.sin(a / 2), math.cos(a / 2))
    assert np.allclose(m, rz(a))
    assert np.isnan(quaternion_to_matrix(math.nan, 0, 0, 1)).all()


