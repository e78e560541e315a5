"""The data path without ROS processes: one frame decoder, frame accounting, compressed crash-safe bags.

The live descriptor's store and the offline rebuild decode the same CDR with the same function and
build the same arrays, so the same frames give the same behavior bit for bit; a divided stream is
accounted at its own rate with frame-number gaps as drops; bags are zstd-chunked, read by both
independent readers, and an unclosed bag (recorder killed) is repaired into a readable one holding
everything flushed before the kill.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from mocap_bridge.cdr import RigidBodyArrayEncoder
from tensegrity_msgs.msg import RigidBodyArray
from tensegrity_qd.core import compute_behavior
from tensegrity_qd.io import (
    FrameStore,
    bag_io,
    decode_rigid_body_array,
    frames_from_bag,
    window_frames,
)

NAMES = ["strut_1", "strut_2", "strut_3"]
TOPIC = "/mocap/rigid_bodies"
MSGTYPE = "tensegrity_msgs/msg/RigidBodyArray"


def stream(n: int, step: int = 1, camera_hz: float = 300.0, seed: int = 0,
           lost: set[int] = frozenset(), drop: set[int] = frozenset()) -> list[bytes]:  # fmt: skip
    """CDR frames of a robot walking and turning (frame numbers step by `step`)."""
    rng = np.random.default_rng(seed)
    encoder = RigidBodyArrayEncoder("mocap", NAMES)
    out = []
    for k in range(n):
        if k in drop:
            continue
        frame = 1000 + k * step
        t = frame / camera_hz
        yaw = 0.4 * t
        rows = []
        for i in range(3):
            if k in lost and i == 1:
                rows.append(((math.nan,) * 3, (math.nan,) * 4, False, math.nan))
                continue
            p = (0.02 * t + 0.1 * i + rng.normal(0, 2e-4), -0.01 * t + rng.normal(0, 2e-4), 0.05)
            q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
            rows.append((p, q, True, 0.0))
        ns = round(t * 1e9)
        out.append(encoder.encode(ns // 10**9, ns % 10**9, frame, round(t * 1e6), rows))
    return out


def write_bag(path: Path, frames: list[bytes], **kw: object) -> bag_io.TrialBagWriter:
    writer = bag_io.TrialBagWriter(path, {"experiment_id": "e", "trial_id": "3"}, **kw)  # type: ignore[arg-type]
    writer.add_topic(TOPIC, MSGTYPE)
    for raw in frames:
        writer.write(TOPIC, bag_io.header_stamp_ns(raw), raw)
    return writer


def test_decoder_agrees_with_rclpy() -> None:
    for raw in stream(50, lost={3, 7}):
        row = decode_rigid_body_array(raw)
        msg = deserialize_message(raw, RigidBodyArray)
        assert row.stamp == msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert (row.frame_number, row.qtm_timestamp_us) == (msg.frame_number, msg.qtm_timestamp_us)
        for (name, tracked, pose), body in zip(row.bodies, msg.bodies, strict=True):
            p, o = body.pose.position, body.pose.orientation
            assert (name, tracked) == (body.name, body.tracked)
            np.testing.assert_array_equal(pose, (p.x, p.y, p.z, o.x, o.y, o.z, o.w))
    with pytest.raises(ValueError, match="malformed"):
        decode_rigid_body_array(stream(1)[0][:40])


def test_divided_stream_accounted_at_its_own_rate_with_gaps_as_drops() -> None:
    store = FrameStore(NAMES, 10_000)
    for raw in stream(400, step=3, drop={100, 101, 250}):
        store.add(raw)
    start, end = 1000 / 300 + 0.5, 1000 / 300 + 3.5  # 3 s of a 100 Hz stream
    frames, acct = store.accounted_window(start, end)
    assert acct.frame_step == 3 and acct.stream_rate_hz == pytest.approx(100.0, rel=1e-3)
    assert acct.dropped == 3 and len(frames) == acct.frames
    assert acct.expected == pytest.approx(300.0, rel=1e-3)
    assert acct.frames == pytest.approx(acct.expected - 3, abs=1.5)
    starved = FrameStore(NAMES, 10_000)
    keep = np.random.default_rng(1).random(400) < 1 / 3
    for k, raw in enumerate(stream(400, step=3)):
        if keep[k]:  # a starved subscriber: two of every three frames lost, at random
            starved.add(raw)
    _, bad = starved.accounted_window(start, end)
    assert bad.fraction < 0.4 and bad.dropped > 150


def test_live_store_and_bag_rebuild_give_the_same_behavior(tmp_path: Path) -> None:
    raws = stream(1200, lost={10, 500})
    store = FrameStore(NAMES, 10_000)
    for raw in raws:
        store.add(raw)
    write_bag(tmp_path / "bag", raws).close(0)
    bag = bag_io.read_trial_bag(tmp_path / "bag")
    all_frames, dropped = frames_from_bag(bag, NAMES)
    assert dropped == 0
    start, end = 1000 / 300 + 0.3, 1000 / 300 + 3.7
    live = store.window(start, end)
    offline = window_frames(all_frames, start, end)
    a = compute_behavior(live, "strut_1", NAMES, 0.9)
    b = compute_behavior(offline, "strut_1", NAMES, 0.9)
    assert a.ok and a.frames == b.frames > 1000
    assert (a.dx, a.dy, a.dpsi, a.tracking_quality) == (b.dx, b.dy, b.dpsi, b.tracking_quality)


def test_compressed_bag_read_by_both_readers_and_smaller(tmp_path: Path) -> None:
    raws = stream(3000)  # 10 s at 300 Hz
    write_bag(tmp_path / "zstd", raws).close(0)
    write_bag(tmp_path / "plain", raws, compression="none").close(0)
    size = {k: bag_io.mcap_file(tmp_path / k).stat().st_size for k in ("zstd", "plain")}
    assert size["zstd"] < 0.5 * size["plain"], size
    assert bag_io.read_with_mcap(tmp_path / "zstd") == {TOPIC: 3000}
    assert bag_io.read_trial_bag(tmp_path / "zstd").topics == {TOPIC: 3000}
    meta = (tmp_path / "zstd" / "metadata.yaml").read_text()
    assert "compression_mode: ''" in meta or 'compression_mode: ""' in meta  # storage-level only


def test_unclosed_bag_is_repaired_with_everything_flushed(tmp_path: Path) -> None:
    raws = stream(3000)
    path = tmp_path / "trial_00003"
    writer = write_bag(path, [], chunk_period=0.2)
    assert (path / "metadata.yaml").is_file()  # provisional, from the start
    assert not bag_io.bag_is_closed(path)
    for written, raw in enumerate(raws[:1500], start=1):
        writer.write(TOPIC, bag_io.header_stamp_ns(raw), raw)
        if written % 300 == 0:
            time.sleep(0.25)  # > chunk_period: the pending chunk is closed on the next write
    # "SIGKILL": what is on disk now is all a dead recorder leaves behind
    crashed = tmp_path / "crashed" / "trial_00003"
    shutil.copytree(path, crashed)
    with pytest.raises(bag_io.BagError):
        bag_io.read_trial_bag(crashed)
    result = bag_io.repair_bag(crashed, status=4, reason="recorder killed")
    assert bag_io.bag_is_closed(crashed)
    bag = bag_io.read_trial_bag(crashed)
    counts = bag_io.read_with_mcap(crashed)
    assert bag.topics == counts == {TOPIC: result.messages}
    assert result.messages >= 1500 - 300  # at most the last chunk period lost
    assert bag.status == 4 and bag.aborted and bag.trial_id == 3
    assert (crashed / "trial_00003.mcap.unclosed").is_file()
    assert bag_io.repair_interrupted_bag(crashed) is None  # closed now: left alone
    writer.close(0)


def test_a_repaired_bag_gets_its_record_from_the_checkpoint(tmp_path: Path) -> None:
    """Planner and recorder killed after the trial was recorded, before the bag's CLOSE: the
    resume's repair writes the checkpoint's record on /qd/trial, as the recorder would have."""
    from tensegrity_qd.core import STATUS_OK, TrialRecordData
    from tensegrity_qd.io.messages import record_from_message_dict

    path = tmp_path / "trial_00003"
    writer = write_bag(path, [], chunk_period=0.2)
    for written, raw in enumerate(stream(600), start=1):
        writer.write(TOPIC, bag_io.header_stamp_ns(raw), raw)
        if written % 300 == 0:
            time.sleep(0.25)
    crashed = tmp_path / "crashed" / "trial_00003"
    shutil.copytree(path, crashed)
    record = TrialRecordData(
        experiment_id="e", trial_id=3, protocol="paper", phase="mutation", arm="map_elites",
        parameters=(120, 7, 255), duration=10.0, status=STATUS_OK, dx=0.1, dy=-0.02, dpsi=0.3,
        tracking_quality=1.0, frames=2990, motors_on=12.5, motors_off=22.5, first_frame=12.6,
        last_frame=22.4, fitness=0.9, bin=17, bin_index=(1, 2, 3), new_elite=True, slot=3)  # fmt: skip
    result = bag_io.repair_interrupted_bag(crashed, STATUS_OK, "recording interrupted",
                                           quiet_s=0.0, record=record)  # fmt: skip
    assert result is not None and result.topics[bag_io.TRIAL_TOPIC] == 1
    bag = bag_io.read_trial_bag(crashed)
    assert bag.trial_record is not None
    got = record_from_message_dict(bag.trial_record)
    want = record.to_dict()
    want.pop("slot")  # not a TrialRecord field: the bag's metadata names the slot
    assert got.told_ns == result.last_log_time_ns  # stamped at the bag's last message
    assert {k: v for k, v in got.to_dict().items() if k not in ("slot", "told_ns")} == want  # field by field
    assert bag_io.read_with_mcap(crashed)[bag_io.TRIAL_TOPIC] == 1  # the independent reader too
    writer.close(0)
