"""Unit tests of the ROS-free core of the QTM bridge (no network, no ROS)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap_bridge.conversion import (
    BridgeConfigError,
    FrameGapTracker,
    LatencyWindow,
    ProtocolError,
    StreamGaps,
    TimestampMapper,
    TrackingStats,
    check_packet_layout,
    decode_body,
    float32_pose,
    normalize_component,
    normalize_stream_rate,
    parse_parameters_xml,
    parse_rename_map,
    qtm_euler_to_quaternion,
    qtm_matrix_to_quaternion,
    qtm_matrix_to_rotation,
    quaternion_angle,
    rotation_to_quaternion,
    select_bodies,
    stream_divisor,
    topic_token,
)

RNG = np.random.default_rng(7)
RANDOM_ROTATIONS = Rotation.random(200, random_state=11)


def test_column_major_wire_order_of_a_pure_yaw() -> None:
    # +30 deg about Z: columns are the body axes in world coordinates, sent column by column.
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    wire = [c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0]
    r = qtm_matrix_to_rotation(wire)
    assert r[1, 0] == pytest.approx(s)  # body x axis points to +y of the world
    q = qtm_matrix_to_quaternion(wire)
    yaw = 2 * math.atan2(q[2], q[3])
    assert math.degrees(yaw) == pytest.approx(30.0)  # reading it row-major would give -30


@pytest.mark.parametrize("index", range(0, 200, 7))
def test_matrix_to_quaternion_matches_scipy(index: int) -> None:
    rot = RANDOM_ROTATIONS[index]
    wire = rot.as_matrix().flatten(order="F")
    q = qtm_matrix_to_quaternion(wire)
    assert quaternion_angle(q, rot.as_quat()) < 1e-9
    assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-12)
    assert q[3] >= 0.0


def test_rotation_to_quaternion_all_branches() -> None:
    # 180 deg turns exercise each non-trace branch of Shepperd's method.
    for axis in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])):
        rot = Rotation.from_rotvec(math.pi * axis)
        assert quaternion_angle(rotation_to_quaternion(rot.as_matrix()), rot.as_quat()) < 1e-9


@pytest.mark.parametrize(
    "angles", [(0, 0, 0), (10, 20, 30), (-170, 45, 120), (90, -30, -60), (5, 89.9, 5), (0, -90, 0)]
)
def test_qtm_euler_is_intrinsic_xyz(angles: tuple[float, float, float]) -> None:
    # Qualisys standard: roll about X, pitch about the new Y, yaw about the new Z = Rx Ry Rz.
    q = qtm_euler_to_quaternion(*angles)
    expected = Rotation.from_euler("XYZ", angles, degrees=True)
    assert quaternion_angle(q, expected.as_quat()) < 1e-9
    rx, ry, rz = (
        Rotation.from_euler(a, v, degrees=True) for a, v in zip("xyz", angles, strict=True)
    )
    assert np.allclose((rx * ry * rz).as_matrix(), expected.as_matrix())


def test_decode_body_units_and_nan() -> None:
    sample = decode_body((1000.0, -2500.0, 3.0), [1, 0, 0, 0, 1, 0, 0, 0, 1], False, 0.5)
    assert sample.tracked
    assert sample.position == pytest.approx((1.0, -2.5, 0.003))
    assert sample.orientation == pytest.approx((0, 0, 0, 1))
    assert sample.residual == pytest.approx(0.0005)
    lost = decode_body((math.nan,) * 3, [math.nan] * 9, False)
    assert not lost.tracked and all(math.isnan(v) for v in lost.position + lost.orientation)
    euler = decode_body((0.0, 0.0, 0.0), (0.0, 0.0, 90.0), True)
    assert (
        quaternion_angle(euler.orientation, (0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)))
        < 1e-9
    )


def _packet(component_type: int, bodies: int, floats_per_body: int, size_delta: int = 0) -> bytes:
    body = struct.pack(f"<{bodies * floats_per_body}f", *([1.0] * bodies * floats_per_body))
    comp = struct.pack("<IIihh", 16 + len(body) + size_delta, component_type, bodies, 0, 0) + body
    return struct.pack("<qII", 123, 7, 1) + comp


def test_packet_layout_checks() -> None:
    check_packet_layout(_packet(5, 3, 12), "6d", 3)
    check_packet_layout(_packet(12, 2, 7), "6deulerres", 2)
    with pytest.raises(ProtocolError, match="3 bodies, the 6D parameters list 2"):
        check_packet_layout(_packet(5, 3, 12), "6d", 2)
    with pytest.raises(ProtocolError, match="no 6deuler component"):
        check_packet_layout(_packet(5, 3, 12), "6deuler", 3)
    with pytest.raises(ProtocolError, match="claims"):
        check_packet_layout(_packet(5, 3, 12, size_delta=4), "6d", 3)
    with pytest.raises(ProtocolError, match="is 156 bytes, expected 160"):
        check_packet_layout(_packet(5, 3, 12, size_delta=-4), "6d", 3)
    with pytest.raises(ProtocolError, match="add up to"):
        check_packet_layout(_packet(5, 3, 12) + b"\0" * 4, "6d", 3)


XML = (
    "<QTM_Parameters_Ver_1.25><General><Frequency>300</Frequency>"
    '<EulerAngles First="Roll" Second="Pitch" Third="Yaw"/></General>'
    "<The_6D><Body><Name>strut_1</Name></Body><Body><Name> New Body #2 </Name></Body></The_6D>"
    "</QTM_Parameters_Ver_1.25>"
)


def test_parse_parameters_xml() -> None:
    params = parse_parameters_xml(XML.encode() + b"\0")
    assert params.body_names == ("strut_1", "New Body #2")
    assert params.euler == ("roll", "pitch", "yaw")
    assert params.frequency == 300.0
    legacy = parse_parameters_xml(
        "<QTM_Parameters_Ver_1.20><The_6D><Bodies>1</Bodies><Body><Name>a</Name></Body>"
        "<Euler><First>roll</First><Second>pitch</Second><Third>yaw</Third></Euler></The_6D>"
        "</QTM_Parameters_Ver_1.20>"
    )
    assert legacy.body_names == ("a",) and legacy.euler == ("roll", "pitch", "yaw")


@pytest.mark.parametrize(
    ("xml", "match"),
    [
        ("<QTM_Parameters_Ver_1.25><The_6D><Body>", "malformed parameters XML"),
        ("", "empty parameters XML"),
        ("<QTM_Parameters_Ver_1.25><General/></QTM_Parameters_Ver_1.25>", "no <The_6D>"),
        ("<Q><The_6D><Body><Enabled>true</Enabled></Body></The_6D></Q>", "has no <Name>"),
    ],
)
def test_parse_parameters_xml_errors(xml: str, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        parse_parameters_xml(xml)


def test_parameter_validation() -> None:
    assert normalize_stream_rate("AllFrames") == "allframes"
    assert normalize_stream_rate("Frequency:100") == "frequency:100"
    assert normalize_stream_rate("FrequencyDivisor:3") == "frequencydivisor:3"
    for bad in ("all", "Frequency:", "Frequency:-1", "FrequencyDivisor:0", "Frequency:0"):
        with pytest.raises(BridgeConfigError, match="stream_rate"):
            normalize_stream_rate(bad)
    assert normalize_component("6DEulerRes") == "6deulerres"
    with pytest.raises(BridgeConfigError, match="not one of"):
        normalize_component("3D")
    assert stream_divisor("frequency:100", 300.0) == 3
    assert stream_divisor("frequencydivisor:4", None) == 4
    assert stream_divisor("allframes", 300.0) == 1


def test_rename_selection_and_topics() -> None:
    rename = parse_rename_map(["strut_1:front", "a:b:c", ""])
    assert rename == {"strut_1": "front", "a:b": "c"}
    with pytest.raises(BridgeConfigError, match="old:new"):
        parse_rename_map(["nocolon"])
    with pytest.raises(BridgeConfigError, match="same name"):
        parse_rename_map(["x:y", "z:y"])
    sel = select_bodies(
        ("strut_1", "strut_2", "strut_3"), ["strut_3", "strut_1"], {"strut_1": "front"}
    )
    assert sel.indices == (0, 2) and sel.names == ("front", "strut_3")
    assert select_bodies(("a", "b"), [], {}).indices == (0, 1)
    with pytest.raises(BridgeConfigError, match=r"\['ghost'\] are not among"):
        select_bodies(("a", "b"), ["ghost"], {})
    with pytest.raises(BridgeConfigError, match="not unique after renaming"):
        select_bodies(("a", "b"), [], {"a": "b"})
    assert topic_token("New Body #1") == "New_Body_1"
    assert topic_token("1st") == "body_1st"


def test_timestamp_mapper_fixed_offset_drift_and_restart() -> None:
    mapper = TimestampMapper(max_drift_ns=50_000_000, window=200)
    stamp = mapper.map(1_000_000, 10_000_000_000)
    assert stamp == 10_000_000_000
    # Offset stays fixed; 300 Hz frames received 0.2 ms late map onto exact camera spacing.
    for k in range(1, 150):
        qtm_us = 1_000_000 + k * 3333
        assert mapper.map(qtm_us, 10_000_000_000 + k * 3_333_000 + 200_000) == (
            10_000_000_000 + k * 3_333_000
        )
    assert mapper.drift_ns == 0 and mapper.reanchors == 0  # anchor frame sets the baseline
    # The ROS clock runs 100 ms ahead of QTM for good: re-anchored once.
    for k in range(150, 400):
        mapper.map(1_000_000 + k * 3333, 10_100_000_000 + k * 3_333_000)
    assert mapper.reanchors == 1
    assert mapper.drift_ns is not None and mapper.drift_ns < 1_000_000
    # QTM time going backwards (restart) re-anchors at once.
    assert mapper.map(0, 20_000_000_000) == 20_000_000_000


def test_frame_gap_tracker() -> None:
    gaps = FrameGapTracker()
    for frame in [1, 2, 3, 6, 7, 10]:
        gaps.update(frame)
    assert gaps.received == 6 and gaps.dropped == 4
    gaps.update(1)  # restart
    assert gaps.restarts == 1 and gaps.dropped == 4
    divided = FrameGapTracker(expected_step=3)
    for frame in [3, 6, 9, 15, 18]:
        divided.update(frame)
    assert divided.dropped == 1
    divided.reset_sequence()
    divided.update(300)
    assert divided.dropped == 1


def test_stats_windows() -> None:
    tracking = TrackingStats(["a", "b"], window=4)
    for flags in [(True, False), (True, True), (True, False), (True, False)]:
        tracking.update(flags)
    assert tracking.fractions() == {"a": 1.0, "b": 0.25}
    latency = LatencyWindow(size=100)
    assert math.isnan(latency.percentile(50))
    for v in range(1, 101):
        latency.add(v * 1e-3)
    assert latency.percentile(50) == pytest.approx(0.0505)
    assert latency.percentile(99) > 0.098
    assert len(latency) == 100


def test_latency_window_is_the_last_samples_with_numpy_percentiles() -> None:
    rng = np.random.default_rng(3)
    samples = rng.exponential(1e-3, 1234)
    window = LatencyWindow(size=500)
    assert all(math.isnan(v) for v in window.percentiles(50, 99))
    for k, v in enumerate(samples, start=1):
        window.add(float(v))
        if k in (1, 2, 499, 500, 501, 1234):  # filling, full, wrapped around
            last = samples[max(0, k - 500) : k]
            assert len(window) == len(last)
            qs = (0, 1, 50, 90, 99, 99.9, 100)
            assert window.percentiles(*qs) == pytest.approx(
                [float(np.percentile(last, q)) for q in qs], rel=1e-12, abs=1e-15
            ), k
    assert window.percentile(99) == window.percentiles(99)[0]
    with pytest.raises(ValueError, match="size >= 1"):
        LatencyWindow(size=0)


def test_fast_decoder_equals_sdk_getters() -> None:
    from qtm_rt.packet import QRTComponentType, QRTPacket

    from mocap_bridge.conversion import COMPONENTS, decode_component, decode_packet_bodies

    rotations = Rotation.random(3, random_state=5)
    for kind, (_, ctype, per_body) in COMPONENTS.items():
        floats: list[float] = []
        for i in range(3):
            floats += [100.0 * i, -20.0, 3.5]
            if kind.startswith("6deuler"):
                floats += list(rotations[i].as_euler("XYZ", degrees=True))
            else:
                floats += list(rotations[i].as_matrix().flatten(order="F"))
            if kind.endswith("res"):
                floats.append(0.7)
        if kind == "6d":
            floats[12:24] = [math.nan] * 12  # body 2 lost
        body = struct.pack(f"<{len(floats)}f", *floats)
        data = (
            struct.pack("<qII", 5, 9, 1)
            + struct.pack("<IIihh", 16 + len(body), ctype, 3, 0, 0)
            + body
        )
        assert len(body) == 3 * per_body
        check_packet_layout(data, kind, 3)
        packet = QRTPacket(data)
        offset = packet.components[QRTComponentType(ctype)] + 8
        fast = decode_component(data, offset, kind, 3)
        reference = decode_packet_bodies(packet, kind)
        assert [b.tracked for b in fast] == [b.tracked for b in reference]
        for a, b in zip(fast, reference, strict=True):
            if a.tracked:
                assert a.position == pytest.approx(b.position)
                assert quaternion_angle(a.orientation, b.orientation) < 1e-9
        assert fast[0].tracked and (kind != "6d" or not fast[1].tracked)


def test_decoding_selected_bodies_equals_decoding_all() -> None:
    # a fleet's stream: 4 robots x 3 bodies, robot 2's bridge converts bodies 3..5 only
    from mocap_bridge.conversion import COMPONENTS, decode_component

    rotations = Rotation.random(12, random_state=11)
    for kind, (_, _, per_body) in COMPONENTS.items():
        floats: list[float] = []
        for i in range(12):
            floats += [10.0 * i, -2.0 * i, 3.5]
            if kind.startswith("6deuler"):
                floats += list(rotations[i].as_euler("XYZ", degrees=True))
            else:
                floats += list(rotations[i].as_matrix().flatten(order="F"))
            if kind.endswith("res"):
                floats.append(0.1 * i)
        floats[4 * per_body // 4 : 5 * per_body // 4] = [math.nan] * (per_body // 4)  # body 4 lost
        data = b"\0" * 8 + struct.pack(f"<{len(floats)}f", *floats)
        every = decode_component(data, 8, kind, 12)
        for indices in ((3, 4, 5), (11, 0), ()):
            chosen = decode_component(data, 8, kind, 12, indices)
            assert chosen == [every[i] for i in indices]
        assert not every[4].tracked and every[3].tracked and every[5].tracked
        assert every[3].position == pytest.approx((0.03, -0.006, 0.0035))
        with pytest.raises(IndexError, match="body index 12 outside"):
            decode_component(data, 8, kind, 12, (2, 12))


def test_float32_pose_keeps_what_qtm_sent() -> None:
    # QTM sends float32 mm and a float32 matrix: the pose rounded back to float32 differs from the
    # float64 conversion by at most one float32 rounding, and its float64 bytes end in zeros.
    for k in range(0, 200, 13):
        rot = RANDOM_ROTATIONS[k]
        wire_pos = struct.unpack("<3f", struct.pack("<3f", *RNG.uniform(-3000, 3000, 3)))
        wire_rot = struct.unpack("<9f", struct.pack("<9f", *rot.as_matrix().flatten(order="F")))
        exact = decode_body(wire_pos, wire_rot, False)
        position, orientation = float32_pose(exact.position, exact.orientation)
        for a, b in zip(position + orientation, exact.position + exact.orientation, strict=True):
            assert abs(a - b) <= 2**-24 * abs(b) + 1e-45
            assert struct.pack("<d", a)[:3] == b"\0\0\0"  # low mantissa bits cleared
        assert quaternion_angle(orientation, exact.orientation) < 3e-7
        assert math.isclose(sum(v * v for v in orientation), 1.0, rel_tol=3e-7)
    lost_p, lost_q = float32_pose((math.nan,) * 3, (math.nan,) * 4)
    assert all(math.isnan(v) for v in lost_p + lost_q)
    huge = float32_pose((1e300, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    assert huge[0][0] == 1e300  # beyond float32: left as it is


def test_stream_gaps_measure_what_the_stall_watch_sees() -> None:
    gaps = StreamGaps(max_held_silence=30.0)
    assert gaps.update(99.9, 0.0) == 0.0  # before the ROS clock started (sim time 0)
    assert gaps.update(100.0, 5.0) == pytest.approx(0.1)  # the clock's start is not a gap
    assert gaps.update(100.1, 5.1) == pytest.approx(0.1)
    # a held lab: 2 s of wall time, its clock stood still -> no silence the watch counts
    assert gaps.update(102.1, 5.1) == 0.0
    # a lab that ran on without frames: silent on both clocks for 1.5 s
    assert gaps.update(103.6, 6.6) == pytest.approx(1.5)
    # held longer than max_held_silence: a silence after all
    assert gaps.update(140.0, 6.6) == pytest.approx(36.4)
    gaps.new_session()
    assert gaps.update(200.0, 50.0) == 0.0  # a reconnect is not a frame gap
    figures = gaps.as_dict()
    assert figures["gaps"] == 5
    assert figures["max_wall_s"] == pytest.approx(36.4)
    assert figures["max_clock_s"] == pytest.approx(1.5)
    assert figures["max_stall_silence_s"] == pytest.approx(36.4)
    assert (figures["wall_over_0.5_s"], figures["wall_over_1_s"]) == (3, 3)
