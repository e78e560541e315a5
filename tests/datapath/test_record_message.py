"""The planner's /qd/trial message and a repaired bag's rosbags CDR come from one field table.

``ros_messages.record_to_msg`` (rclpy) and ``bag_io.trial_record_cdr`` (rosbags, no ROS) both
build tensegrity_msgs/TrialRecord from ``core.records.record_message_fields``: the same record
gives the same message field by field (CDR padding bytes are not defined, so not the bytes), and
both read back to the record.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from tensegrity_qd.core.records import TrialRecordData
from tensegrity_qd.io import bag_io
from tensegrity_qd.io.messages import record_from_message_dict

RECORD = TrialRecordData(
    experiment_id="exp-7", trial_id=42, protocol="paper", phase="map_elites", arm="mutation",
    parameters=(12, 200, 255), duration=10.0, status=1, status_detail="ok", dx=0.123,
    dy=-0.2, dpsi=1.5, tracking_quality=0.97, frames=3001, dropped_frames=3, fitness=1.25,
    bin=517, bin_index=(4, 7, 1), out_of_bounds=True, new_elite=True, motors_on=12.5,
    motors_off=22.5, first_frame=12.503, last_frame=22.497, parent_trial_id=17,
    robot="robot_2")  # fmt: skip
MESSAGE_FIELDS = ("experiment_id", "trial_id", "protocol", "phase", "arm", "parameters",
                  "duration", "status", "status_detail", "dx", "dy", "dpsi", "tracking_quality",
                  "frames", "dropped_frames", "fitness", "bin", "bin_index", "out_of_bounds",
                  "new_elite", "motors_on", "motors_off", "first_frame", "last_frame",
                  "parent_trial_id", "robot")  # fmt: skip
STAMP_NS = 1_234_567_890_123


def _same_message_fields(a: TrialRecordData, b: TrialRecordData) -> None:
    for name in MESSAGE_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, float):
            assert y == pytest.approx(x, abs=1e-9), name
        else:
            assert tuple(x) == tuple(y) if isinstance(x, tuple) else x == y, name


def test_rosbags_cdr_reads_back_to_the_record() -> None:
    store = bag_io.typestore()
    cdr = bag_io.trial_record_cdr(RECORD, STAMP_NS, store)
    msg = store.deserialize_cdr(cdr, "tensegrity_msgs/msg/TrialRecord")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(STAMP_NS, 1_000_000_000)
    d = {k: getattr(msg, k) for k in msg.__dataclass_fields__}
    back = record_from_message_dict(d)
    _same_message_fields(RECORD, back)
    assert (msg.parent_trial_id, msg.robot) == (17, "robot_2")
    assert back.told_ns == STAMP_NS  # the header stamp: when the planner told the trial


def test_no_parent_is_minus_one_and_reads_back_as_none() -> None:
    store = bag_io.typestore()
    orphan = TrialRecordData(experiment_id="e", trial_id=3, protocol="paper", phase="random",
                             arm="random", parameters=(1, 2, 3), duration=10.0, status=0)  # fmt: skip
    msg = store.deserialize_cdr(bag_io.trial_record_cdr(orphan, STAMP_NS, store),
                                "tensegrity_msgs/msg/TrialRecord")  # fmt: skip
    assert (msg.parent_trial_id, msg.robot) == (-1, "")
    back = record_from_message_dict(bag_io.to_plain(msg))
    assert (back.parent_trial_id, back.robot) == (None, "")
    parent_zero = record_from_message_dict({**bag_io.to_plain(msg), "parent_trial_id": 0})
    assert parent_zero.parent_trial_id == 0  # trial 0 is a parent like any other


def test_a_message_from_before_parent_and_robot_reads_with_their_defaults() -> None:
    store = bag_io.typestore()
    d = bag_io.to_plain(store.deserialize_cdr(bag_io.trial_record_cdr(RECORD, STAMP_NS, store),
                                              "tensegrity_msgs/msg/TrialRecord"))  # fmt: skip
    del d["parent_trial_id"], d["robot"]
    old = record_from_message_dict(d)
    assert (old.parent_trial_id, old.robot) == (None, "")
    assert (old.trial_id, old.parameters, old.fitness) == (42, (12, 200, 255), 1.25)


def _plain(value: Any) -> Any:
    """A rosbags message as nested plain values (NaN as the string 'nan': comparable)."""
    if hasattr(value, "__dataclass_fields__"):
        return {k: _plain(getattr(value, k)) for k in value.__dataclass_fields__}
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return value


def test_planner_message_and_rosbags_cdr_are_the_same_message() -> None:
    rclpy_serialization = pytest.importorskip("rclpy.serialization", reason="needs rclpy (ROS env)")
    from builtin_interfaces.msg import Time

    from tensegrity_msgs.msg import TrialRecord
    from tensegrity_qd.io.ros_messages import record_to_msg

    assert TrialRecord().parent_trial_id == -1  # a message built field by field names no parent

    store = bag_io.typestore()
    sec, nanosec = divmod(STAMP_NS, 1_000_000_000)
    unset = TrialRecordData(  # unset stamps, NaN fitness, no bin index
        experiment_id="e", trial_id=0, protocol="paper", phase="random", arm="random",
        parameters=(0, 0, 0), duration=10.0, status=3)  # fmt: skip
    for record in (RECORD, unset):
        planner = rclpy_serialization.serialize_message(
            record_to_msg(record, Time(sec=sec, nanosec=nanosec))
        )
        repaired = bag_io.trial_record_cdr(record, STAMP_NS, store)
        decoded = [_plain(store.deserialize_cdr(bytes(b), "tensegrity_msgs/msg/TrialRecord"))
                   for b in (planner, repaired)]  # fmt: skip
        assert decoded[0] == decoded[1]
    assert decoded[1]["fitness"] == "nan" and (
        decoded[1]["motors_on"]["sec"],
        decoded[1]["motors_on"]["nanosec"],
    ) == (0, 0)
