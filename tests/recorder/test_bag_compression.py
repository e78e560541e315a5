"""The trial bag writer's chunk settings (no ROS): zstd level, chunk period, topic grouping.

Bags written with the default settings (zstd level `DEFAULT_COMPRESSION_LEVEL`, chunks closed
every `DEFAULT_CHUNK_PERIOD` s, a chunk's messages grouped by topic) must stay standard MCAP chunk
compression: rosbags and the `mcap` reader (with mcap_ros2 decoding from the embedded schema) both
give back every message byte for byte with its log time, in log-time order, and metadata.yaml
stays plain rosbag2 v9 (storage-level compression only).
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from recorder.bagmaker import RBA, TRIAL, header, trial_record

from tensegrity_qd.io import bag_io

MOCAP = "/mocap/rigid_bodies"
N_FRAMES = 3000  # 10 s at 300 Hz
FRAMES_PER_CHUNK = 600  # chunks closed as the recorder does at 300 Hz with 2 s chunks


def mocap_frames(store: Any, n: int = N_FRAMES, seed: int = 1) -> list[tuple[int, bytes]]:
    """(log time ns, CDR) of a 300 Hz stream as the bridge publishes it: float32-valued poses.

    Three struts walking with noise; strut_3 lost for 30 frames (NaN pose, untracked).
    """
    rng = np.random.default_rng(seed)
    t_ = store.types
    out = []
    for k in range(n):
        t = 5.0 + k / 300.0
        bodies = []
        for i in range(3):
            lost = i == 2 and 1000 <= k < 1030
            p = np.float32([0.02 * t + 0.1 * i, -0.01 * t, 0.05]) + rng.normal(0, 2e-4, 3)
            yaw = 0.4 * t + i
            q = np.float32([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
            p, q = p.astype(np.float32).astype(float), q.astype(float)
            if lost:
                p, q = np.full(3, math.nan), np.full(4, math.nan)
            pose = t_["geometry_msgs/msg/Pose"](
                position=t_["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                orientation=t_["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            )
            residual = math.nan if lost else float(np.float32(abs(rng.normal(0, 5e-4))))
            bodies.append(
                t_["tensegrity_msgs/msg/RigidBody"](
                    name=f"strut_{i + 1}", pose=pose, tracked=not lost, residual=residual
                )
            )
        msg = t_[RBA](
            header=header(store, t, "mocap"),
            frame_number=1000 + k,
            qtm_timestamp_us=round(t * 1e6),
            bodies=bodies,
        )
        out.append((round(t * 1e9), bytes(store.serialize_cdr(msg, RBA))))
    return out


def write(path: Path, frames: list[tuple[int, bytes]], store: Any, **options: Any) -> Path:
    """A bag of `frames` plus one TrialRecord; a chunk closed every FRAMES_PER_CHUNK frames."""
    writer = bag_io.TrialBagWriter(path, {"experiment_id": "c", "trial_id": "1"}, store, **options)
    writer.add_topic(MOCAP, RBA)
    writer.add_topic(bag_io.TRIAL_TOPIC, TRIAL)
    for k, (log_time, raw) in enumerate(frames, start=1):
        writer.write(MOCAP, log_time, raw)
        if k % FRAMES_PER_CHUNK == 0:
            writer.flush()
    record = store.serialize_cdr(trial_record(store, "c", 1), TRIAL)
    writer.write(bag_io.TRIAL_TOPIC, frames[-1][0] + 1, record)
    writer.close(0)
    return path


@pytest.fixture(scope="module")
def store() -> Any:
    return bag_io.typestore()


@pytest.fixture(scope="module")
def frames(store: Any) -> list[tuple[int, bytes]]:
    return mocap_frames(store)


def chunk_compressions(path: Path) -> list[str]:
    from mcap.reader import make_reader

    with bag_io.mcap_file(path).open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    return [index.compression for index in summary.chunk_indexes]


def test_default_bag_read_back_intact_by_rosbags_and_mcap(
    tmp_path: Path, store: Any, frames: list[tuple[int, bytes]]
) -> None:
    from mcap.reader import make_reader

    path = write(tmp_path / "trial_00001", frames, store)
    expected = [(MOCAP, t, raw) for t, raw in frames]
    # rosbags: every raw message and log time, in order
    bag = bag_io.read_trial_bag(path)
    assert bag.topics == {MOCAP: N_FRAMES, bag_io.TRIAL_TOPIC: 1}
    got = [(topic, t, raw) for topic, _, t, raw in bag.raw_messages([MOCAP])]
    assert got == expected
    assert bag.trial_record is not None and bag.trial_record["trial_id"] == 1
    # the mcap reader: the same bytes, and mcap_ros2 decodes them from the embedded schema
    with bag_io.mcap_file(path).open("rb") as stream:
        raw_mcap = [
            (channel.topic, message.log_time, bytes(message.data))
            for _, channel, message in make_reader(stream).iter_messages(topics=[MOCAP])
        ]
    assert raw_mcap == expected
    decoded = [m for _, _, m in bag_io.iter_with_mcap(path, [MOCAP])]
    assert [m.frame_number for m in decoded] == list(range(1000, 1000 + N_FRAMES))
    series = bag.rigid_bodies()
    assert decoded[500].bodies[1].pose.position.x == series.positions[500, 1, 0]
    assert not decoded[1010].bodies[2].tracked and math.isnan(series.positions[1010, 2, 0])
    assert bag_io.read_with_mcap(path) == bag.topics
    # standard MCAP chunk compression, one chunk per FRAMES_PER_CHUNK frames; plain rosbag2 v9
    assert chunk_compressions(path) == ["zstd"] * (N_FRAMES // FRAMES_PER_CHUNK + 1)
    meta = (path / "metadata.yaml").read_text()
    assert "version: 9" in meta and "storage_identifier: mcap" in meta
    assert "compression_format: ''" in meta and "compression_mode: ''" in meta


def test_default_level_smaller_than_zstd_3_and_none_plain(
    tmp_path: Path, store: Any, frames: list[tuple[int, bytes]]
) -> None:
    size = {}
    for name, options in {
        "default": {},
        "level3": {"compression_level": 3},
        "plain": {"compression": "none"},
    }.items():
        path = write(tmp_path / name, frames, store, **options)
        size[name] = bag_io.mcap_file(path).stat().st_size
        assert [t for _, _, t, _ in bag_io.read_trial_bag(path).raw_messages([MOCAP])] == [
            t for t, _ in frames
        ]
    assert chunk_compressions(tmp_path / "plain") == [""] * (N_FRAMES // FRAMES_PER_CHUNK + 1)
    assert size["default"] < size["level3"] < size["plain"], size


def test_flush_due_closes_a_chunk_only_once_it_is_chunk_period_old(
    tmp_path: Path, store: Any, frames: list[tuple[int, bytes]]
) -> None:
    def on_disk(path: Path) -> int:
        return bag_io.mcap_file(path).stat().st_size

    slow = bag_io.TrialBagWriter(tmp_path / "slow", {"trial_id": "0"}, store, chunk_period=60.0)
    slow.add_topic(MOCAP, RBA)
    before = on_disk(slow.path)
    for t, raw in frames[:300]:
        slow.write(MOCAP, t, raw)
    slow.flush_due()  # a quiet-stream check long before the chunk is 60 s old: nothing closed
    assert on_disk(slow.path) == before
    slow.close(0)
    assert bag_io.read_with_mcap(slow.path) == {MOCAP: 300}

    fast = bag_io.TrialBagWriter(tmp_path / "fast", {"trial_id": "0"}, store, chunk_period=0.05)
    fast.add_topic(MOCAP, RBA)
    before = on_disk(fast.path)
    for t, raw in frames[:300]:
        fast._writer.write(fast._connections[MOCAP], t, raw)  # no age check on the way
    time.sleep(0.1)
    fast.flush_due()  # older than chunk_period: closed and on disk
    assert on_disk(fast.path) > before
    fast.close(0)


@pytest.mark.parametrize(
    ("options", "problem"),
    [
        ({"compression_level": 0}, "compression_level must be a zstd level 1..22, got 0"),
        ({"compression_level": 23}, "compression_level must be a zstd level 1..22, got 23"),
        ({"compression_level": 3.5}, "compression_level must be a zstd level 1..22, got 3.5"),
        ({"compression": "lz5"}, "compression must be 'zstd' or 'none', got 'lz5'"),
        ({"chunk_period": -1.0}, "chunk_period must be finite seconds >= 0, got -1.0"),
        ({"chunk_period": math.inf}, "chunk_period must be finite seconds >= 0, got inf"),
        ({"chunk_size": 100}, "chunk_size must be 1024..1048576 bytes, got 100"),
        ({"chunk_size": 2 << 20}, "chunk_size must be 1024..1048576 bytes, got 2097152"),
    ],
)
def test_bad_writer_option_is_named_before_anything_is_created(
    tmp_path: Path, store: Any, options: dict[str, Any], problem: str
) -> None:
    path = tmp_path / "new" / "trial_00000"
    with pytest.raises(bag_io.BagError, match=problem.replace(".", r"\.")):
        bag_io.TrialBagWriter(path, {"trial_id": "0"}, store, **options)
    assert not path.parent.exists()


def file_order(path: Path) -> list[str]:
    """Topics of the messages in the order they sit in the file (chunks decompressed)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    order = []
    with bag_io.mcap_file(path).open("rb") as stream:
        for record in StreamReader(stream).records:
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Message):
                order.append(topics[record.channel_id])
    return order


@pytest.mark.parametrize("grouped", [True, False])
def test_interleaved_topics_read_in_log_time_order_grouped_or_not(
    tmp_path: Path, store: Any, frames: list[tuple[int, bytes]], grouped: bool
) -> None:
    """Mocap frames with a TrialRecord every 100th: both readers give log-time order either way."""
    from mcap.reader import make_reader

    record = bytes(store.serialize_cdr(trial_record(store, "c", 1), TRIAL))
    written = []
    writer = bag_io.TrialBagWriter(
        tmp_path / "b", {"experiment_id": "c", "trial_id": "1"}, store, chunk_period=60.0,
        group_by_topic=grouped,
    )
    writer.add_topic(MOCAP, RBA)
    writer.add_topic(bag_io.TRIAL_TOPIC, TRIAL)
    for k, (log_time, raw) in enumerate(frames[:1000]):
        writer.write(MOCAP, log_time, raw)
        written.append((MOCAP, log_time, raw))
        if k % 100 == 50:
            writer.write(bag_io.TRIAL_TOPIC, log_time + 1, record)
            written.append((bag_io.TRIAL_TOPIC, log_time + 1, record))
        if k == 500:
            writer.flush()  # two chunks
    assert writer.counts == {MOCAP: 1000, bag_io.TRIAL_TOPIC: 10}
    writer.close(0)
    path = tmp_path / "b"
    # in the file: topic by topic inside each chunk when grouped, arrival order otherwise
    in_file = file_order(path)
    arrival = [topic for topic, _, _ in written]
    switches = sum(a != b for a, b in itertools.pairwise(in_file))
    assert (in_file != arrival, switches) == ((True, 3) if grouped else (False, 20))

    rosbags = [(t, ts, raw) for t, _, ts, raw in bag_io.read_trial_bag(path).raw_messages()]
    with bag_io.mcap_file(path).open("rb") as stream:
        mcap = [
            (c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(stream).iter_messages()
        ]
    assert rosbags == mcap == written


def test_chunk_closed_once_it_holds_chunk_size_bytes(
    tmp_path: Path, store: Any, frames: list[tuple[int, bytes]]
) -> None:
    """At any rate a chunk stays near chunk_size (one compression stays short); none is lost."""
    from mcap.reader import make_reader

    size = 64 * 1024
    writer = bag_io.TrialBagWriter(
        tmp_path / "b", {"experiment_id": "c", "trial_id": "1"}, store, chunk_period=60.0,
        chunk_size=size,
    )  # fmt: skip
    writer.add_topic(MOCAP, RBA)
    for log_time, raw in frames:
        writer.write(MOCAP, log_time, raw)
    writer.close(0)
    with bag_io.mcap_file(tmp_path / "b").open("rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes  # type: ignore[union-attr]
    frame_bytes = sum(len(raw) for _, raw in frames)
    assert len(chunks) >= frame_bytes // size
    # records add 31 bytes per message; the first chunk also holds the schema and channel
    assert all(c.uncompressed_size <= size * 1.15 + 4096 for c in chunks), chunks
    assert bag_io.read_with_mcap(tmp_path / "b") == {MOCAP: N_FRAMES}
