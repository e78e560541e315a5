"""Unit tests of tensegrity_qd.bag_io (no ROS): writing, reading with rosbags and mcap, errors."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from recorder.bagmaker import RBA, rigid_body_array, write_trial_bag

from tensegrity_qd.io import bag_io


def test_typestore_registers_nested_custom_types() -> None:
    store = bag_io.typestore()
    for name in ("RigidBody", "RigidBodyArray", "Behavior", "TrialRecord", "Elite", "MotorState"):
        assert f"tensegrity_msgs/msg/{name}" in store.fielddefs
    msgdef, _ = store.generate_msgdef("tensegrity_msgs/msg/TrialRecord", ros_version=2)
    assert "MSG: tensegrity_msgs/Behavior" in msgdef


def test_msg_dir_found_from_source_checkout(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TENSEGRITY_MSGS_DIR", raising=False)
    monkeypatch.setenv("AMENT_PREFIX_PATH", "/nonexistent")
    found = bag_io.find_msg_dir()
    assert (found / "TrialRecord.msg").is_file()
    monkeypatch.setenv("TENSEGRITY_MSGS_DIR", str(found))
    assert bag_io.msg_dir_candidates()[0] == found


def test_round_trip_metadata_counts_record(tmp_path: Path) -> None:
    path = write_trial_bag(tmp_path / "trial_000003", frames=50, extra={"arm": "shared"})
    bag = bag_io.read_trial_bag(path)
    assert bag.metadata["experiment_id"] == "exp1"
    assert bag.trial_id == 3
    assert bag.metadata["arm"] == "shared"
    assert bag.metadata["status"] == "0" and bag.metadata["status_name"] == "ok"
    assert bag.parameters == [10, 200, 30]
    assert not bag.aborted
    assert bag.topics == {"/mocap/rigid_bodies": 50, "/qd/trial": 1}
    assert bag.topic_types["/qd/trial"] == "tensegrity_msgs/msg/TrialRecord"
    assert bag.duration_s == pytest.approx(3.0 - 1.0005, abs=1e-6)
    rec = bag.trial_record
    assert rec is not None
    assert rec["trial_id"] == 3 and rec["parameters"] == [10, 200, 30]
    assert rec["behavior"]["dx"] == pytest.approx(0.123)
    assert rec["motors_on"] == {"sec": 1, "nanosec": 0}
    assert rec["bin_index"] == [1, 2, 3]
    sidecar = json.loads((path / "trial.json").read_text())
    assert sidecar["state"] == "closed" and sidecar["metadata"]["trial_id"] == "3"
    assert sidecar["topics"] == {"/mocap/rigid_bodies": 50, "/qd/trial": 1}


def test_rigid_bodies_arrays(tmp_path: Path) -> None:
    bag = bag_io.read_trial_bag(write_trial_bag(tmp_path / "b", frames=20))
    rb = bag.rigid_bodies()
    assert rb.names == ("strut_1", "strut_2", "strut_3")
    assert len(rb) == 20
    assert rb.positions.shape == (20, 3, 3) and rb.quaternions.shape == (20, 3, 4)
    assert rb.stamps[1] - rb.stamps[0] == pytest.approx(0.01)
    assert rb.receive_times[0] == pytest.approx(1.0005)
    assert rb.positions[5, 1].tolist() == pytest.approx([0.005 + 1.0, 2.0, 0.1])
    assert rb.quaternions[4, 0].tolist() == [0.0, 0.0, 0.0, 1.0]
    assert rb.tracked[:, 0].all() and rb.tracked[0::2, 2].all() and not rb.tracked[1::2, 2].any()
    assert math.isnan(rb.positions[1, 2, 0])
    assert rb.frame_numbers.tolist() == list(range(20))
    assert rb.frame_id == "mocap"
    assert rb.body("strut_2") == 1
    with pytest.raises(ValueError, match="strut_9"):
        rb.body("strut_9")
    with pytest.raises(bag_io.BagError, match="no messages on /sim/rigid_bodies"):
        bag.rigid_bodies("/sim/rigid_bodies")


def test_mcap_reader_agrees(tmp_path: Path) -> None:
    path = write_trial_bag(tmp_path / "b", frames=30)
    assert bag_io.read_with_mcap(path) == bag_io.read_trial_bag(path).topics
    decoded = [m for t, _, m in bag_io.iter_with_mcap(path, ["/qd/trial"])]
    assert len(decoded) == 1 and decoded[0].behavior.dx == pytest.approx(0.123)
    frames = [m for _, _, m in bag_io.iter_with_mcap(path, ["/mocap/rigid_bodies"])]
    assert frames[7].bodies[1].pose.position.x == pytest.approx(1.007)


def test_offered_qos_recorded(tmp_path: Path) -> None:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2 import Reader

    zero = QosTime(0, 0)
    qos = Qos(
        QosHistory.KEEP_LAST,
        5,
        QosReliability.BEST_EFFORT,
        QosDurability.VOLATILE,
        zero,
        zero,
        QosLiveliness.AUTOMATIC,
        zero,
        False,
    )
    store = bag_io.typestore()
    w = bag_io.TrialBagWriter(tmp_path / "q", {"experiment_id": "e", "trial_id": "0"}, store)
    w.add_topic("/mocap/rigid_bodies", RBA, [qos])
    w.write("/mocap/rigid_bodies", 1, store.serialize_cdr(rigid_body_array(store, 1.0, 0), RBA))
    assert w.close(0) == 1
    with Reader(tmp_path / "q") as reader:
        (conn,) = reader.connections
        ext: Any = conn.ext
        assert ext.offered_qos_profiles[0].reliability == QosReliability.BEST_EFFORT
    text = (tmp_path / "q" / "metadata.yaml").read_text()
    assert "custom_data" in text and "version: 9" in text


def test_aborted_bag_marked(tmp_path: Path) -> None:
    bag = bag_io.read_trial_bag(write_trial_bag(tmp_path / "a", status=bag_io.STATUS_ABORTED))
    assert bag.aborted and bag.metadata["status_name"] == "aborted"
    assert bag.metadata["abort_reason"] == "test abort"


def test_bag_path_checks(tmp_path: Path) -> None:
    existing = write_trial_bag(tmp_path / "x")
    with pytest.raises(bag_io.BagError, match="already exists"):
        bag_io.TrialBagWriter(existing, {})
    nested = tmp_path / "new" / "bags" / "t0"
    assert bag_io.check_bag_path(nested) == nested and nested.parent.is_dir()
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(bag_io.BagError, match=r"cannot create parent|not a folder"):
        bag_io.check_bag_path(blocker / "t0")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(bag_io.BagError, match="not writable"):
            bag_io.check_bag_path(ro / "t0")


# ------------------------------------------------------------------ error cases


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(bag_io.BagError, match="does not exist") as info:
        bag_io.read_trial_bag(tmp_path / "nope")
    assert info.value.path == tmp_path / "nope"


def test_missing_metadata_yaml(tmp_path: Path) -> None:
    path = write_trial_bag(tmp_path / "m")
    (path / "metadata.yaml").unlink()
    with pytest.raises(bag_io.BagError, match=r"missing metadata.yaml \(trial 3"):
        bag_io.read_trial_bag(path)
    (path / "trial.json").unlink()
    with pytest.raises(bag_io.BagError, match=r"missing metadata\.yaml"):
        bag_io.read_trial_bag(path)


def test_never_closed_bag(tmp_path: Path) -> None:
    store = bag_io.typestore()
    w = bag_io.TrialBagWriter(tmp_path / "open", {"experiment_id": "e", "trial_id": "8"}, store)
    w.add_topic("/mocap/rigid_bodies", RBA)
    w.write("/mocap/rigid_bodies", 1, store.serialize_cdr(rigid_body_array(store, 1.0, 0), RBA))
    # the writer is never closed (recorder killed)
    with pytest.raises(bag_io.BagError, match=r"trial 8 was never closed \(recorder killed"):
        bag_io.read_trial_bag(tmp_path / "open")


def test_truncated_mcap(tmp_path: Path) -> None:
    path = write_trial_bag(tmp_path / "t", frames=200)
    mcap = bag_io.mcap_file(path)
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(bag_io.BagError, match=r"bag .*/t: corrupt or truncated"):
        bag_io.read_trial_bag(path)
    with pytest.raises(bag_io.BagError, match="mcap reader failed"):
        bag_io.read_with_mcap(path)


def test_corrupt_mcap(tmp_path: Path) -> None:
    path = write_trial_bag(tmp_path / "c", frames=200)
    mcap = bag_io.mcap_file(path)
    mcap.write_bytes(b"this is not an mcap file at all" * 100)
    with pytest.raises(bag_io.BagError, match="corrupt or truncated"):
        bag_io.read_trial_bag(path)


def test_unreadable_metadata_yaml(tmp_path: Path) -> None:
    path = write_trial_bag(tmp_path / "y")
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    with pytest.raises(bag_io.BagError, match=r"corrupt or truncated|unreadable metadata"):
        bag_io.read_trial_bag(path)


def test_foreign_bag_without_metadata(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = bag_io.typestore()
    path = tmp_path / "foreign"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hi")
        writer.write(conn, 1, store.serialize_cdr(msg, "std_msgs/msg/String"))
    with pytest.raises(bag_io.BagError, match=r"foreign bag: no trial metadata.*'/chatter'"):
        bag_io.read_trial_bag(path)


def test_foreign_bag_with_metadata_but_wrong_topics(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = bag_io.typestore()
    path = tmp_path / "foreign2"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.set_custom_data("experiment_id", "x")
        writer.set_custom_data("trial_id", "1")
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hi")
        writer.write(conn, 1, store.serialize_cdr(msg, "std_msgs/msg/String"))
    with pytest.raises(bag_io.BagError, match="foreign bag: none of our topics"):
        bag_io.read_trial_bag(path)


def test_not_a_directory(tmp_path: Path) -> None:
    f = tmp_path / "f.mcap"
    f.write_bytes(b"x")
    with pytest.raises(bag_io.BagError, match="not a rosbag2 directory"):
        bag_io.read_trial_bag(f)


def test_iter_experiment_bags_sorted_and_errors_yielded(tmp_path: Path) -> None:
    bags = tmp_path / "exp" / "bags"
    for tid in (10, 2, 7):
        write_trial_bag(bags / f"trial_{tid:06d}", trial_id=tid, frames=5)
    broken = write_trial_bag(bags / "trial_000005", trial_id=5, frames=5)
    (broken / "metadata.yaml").unlink()
    foreign = bags / "trial_000001"
    shutil.copytree(bags / "trial_000002", foreign)
    (foreign / "metadata.yaml").write_text(
        (foreign / "metadata.yaml").read_text().replace("experiment_id", "other_key")
    )
    (bags / "notes.txt").write_text("ignored")
    items = list(bag_io.iter_experiment_bags(tmp_path / "exp"))
    assert len(items) == 5
    kinds = [
        (type(i).__name__, i.trial_id if isinstance(i, bag_io.TrialBag) else i.path.name)
        for i in items
    ]
    assert kinds == [
        ("BagError", "trial_000001"),
        ("TrialBag", 2),
        ("BagError", "trial_000005"),
        ("TrialBag", 7),
        ("TrialBag", 10),
    ]
    with pytest.raises(bag_io.BagError, match="no bags/ folder"):
        list(bag_io.iter_experiment_bags(tmp_path / "missing"))


def test_record_of_other_trial_not_taken(tmp_path: Path) -> None:
    path = write_trial_bag(tmp_path / "r", trial_id=4)
    bag = bag_io.read_trial_bag(path)
    assert bag.trial_record is not None
    # same messages, different trial id in metadata -> the record is not this trial's
    text = (path / "metadata.yaml").read_text().replace("trial_id: '4'", "trial_id: '5'")
    assert "trial_id: '5'" in text
    (path / "metadata.yaml").write_text(text)
    assert bag_io.read_trial_bag(path).trial_record is None


def test_raw_messages_and_to_plain(tmp_path: Path) -> None:
    bag = bag_io.read_trial_bag(write_trial_bag(tmp_path / "p", frames=3))
    raws = list(bag.raw_messages(["/mocap/rigid_bodies"]))
    assert [r[0] for r in raws] == ["/mocap/rigid_bodies"] * 3
    assert raws[0][1] == RBA and isinstance(raws[0][3], bytes)
    assert bag_io.to_plain(np.array([1, 2], dtype=np.uint8)) == [1, 2]


def test_a_bag_names_the_trial_s_parent_and_robot(tmp_path: Path) -> None:
    from tensegrity_qd.io.bag_sets import trial_record_of

    path = write_trial_bag(tmp_path / "trial_000003", parent_trial_id=1, robot="robot_2",
                           extra={"robot": "robot_9", "slot": "7"})  # fmt: skip
    bag = bag_io.read_trial_bag(path)
    assert bag.trial_record is not None
    assert (bag.trial_record["parent_trial_id"], bag.trial_record["robot"]) == (1, "robot_2")
    record = trial_record_of(bag)
    assert record is not None
    assert (record.parent_trial_id, record.robot, record.slot) == (1, "robot_2", 7)  # message's robot
    assert record.told_ns == 2_500_000_000  # the header stamp: the planner's tell time


def test_a_bag_recorded_before_parent_and_robot_existed_still_reads(tmp_path: Path) -> None:
    from recorder.bagmaker import legacy_typestore

    from tensegrity_qd.io.bag_sets import trial_record_of
    from tensegrity_qd.io.messages import records_from_bags

    store = legacy_typestore()
    assert "robot" not in store.types["tensegrity_msgs/msg/TrialRecord"].__dataclass_fields__
    old = write_trial_bag(tmp_path / "bags" / "trial_000003", store=store, trial_id=3,
                          extra={"robot": "robot_1"})  # fmt: skip
    write_trial_bag(tmp_path / "bags" / "trial_000004", trial_id=4, parent_trial_id=3)  # a new one beside it
    bag = bag_io.read_trial_bag(old)
    assert bag.trial_record is not None and "parent_trial_id" not in bag.trial_record
    assert bag.trial_record["trial_id"] == 3 and bag.trial_record["behavior"]["dx"] == pytest.approx(0.123)
    record = trial_record_of(bag)
    assert record is not None
    assert (record.parent_trial_id, record.robot) == (None, "robot_1")  # robot: the metadata's
    records, bags = records_from_bags(tmp_path)
    assert [(r.trial_id, r.parent_trial_id, r.robot) for r in records] == [
        (3, None, "robot_1"), (4, 3, "")]
    assert len(bags) == 2
    assert bag.topics == {"/mocap/rigid_bodies": 50, "/qd/trial": 1}


@pytest.mark.parametrize("with_record", [True, False])
def test_an_older_bag_left_unclosed_is_repaired_in_its_own_format(
    tmp_path: Path, with_record: bool
) -> None:
    """A recorder of the older format killed mid-bag: the repair keeps the bag's own schema (its
    CDR has that layout), and the checkpoint's record it adds is written in that layout."""
    from recorder.bagmaker import TRIAL, legacy_typestore, trial_record

    from tensegrity_qd.core.records import TrialRecordData
    from tensegrity_qd.io.bag_sets import trial_record_of

    store = legacy_typestore()
    path = tmp_path / "trial_000003"
    writer = bag_io.TrialBagWriter(path, {"experiment_id": "exp1", "trial_id": "3",
                                          "parameters": "[10, 200, 30]"}, store)  # fmt: skip
    writer.add_topic("/mocap/rigid_bodies", RBA)
    writer.add_topic("/qd/trial", TRIAL)
    for i in range(20):
        raw = store.serialize_cdr(rigid_body_array(store, 1.0 + i * 0.01, i), RBA)
        writer.write("/mocap/rigid_bodies", int((1.0 + i * 0.01) * 1e9), raw)
    if with_record:
        writer.write("/qd/trial", int(2.5e9), store.serialize_cdr(trial_record(store, "exp1", 3), TRIAL))
    writer.flush()
    crashed = tmp_path / "crashed" / "trial_000003"
    shutil.copytree(path, crashed)
    writer.close(0)
    record = TrialRecordData(experiment_id="exp1", trial_id=3, protocol="paper", phase="mutation",
                             arm="map_elites", parameters=(10, 200, 30), duration=10.0, status=0,
                             dx=0.2, parent_trial_id=1, robot="robot_1")  # fmt: skip
    result = bag_io.repair_bag(crashed, 0, "recording interrupted", record=record)
    assert result.topics == {"/mocap/rigid_bodies": 20, "/qd/trial": 1}
    got = trial_record_of(bag_io.read_trial_bag(crashed))
    assert got is not None and got.trial_id == 3
    # the recorded record (dx 0.123) when there was one, else the checkpoint's in the old layout
    assert got.dx == pytest.approx(0.123 if with_record else 0.2)
    assert (got.parent_trial_id, got.robot) == (None, "")  # the older layout has neither
    assert bag_io.read_with_mcap(crashed)["/qd/trial"] == 1
