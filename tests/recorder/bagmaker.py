"""ROS-free helpers for the recorder tests: build tensegrity messages and write trial bags."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_qd.io import bag_io

RBA = "tensegrity_msgs/msg/RigidBodyArray"
TRIAL = "tensegrity_msgs/msg/TrialRecord"


#: tensegrity_msgs/TrialRecord as recorded before ``parent_trial_id`` and ``robot`` existed
LEGACY_TRIAL_RECORD = """\
uint8 STATUS_OK = 0
uint8 STATUS_SKIPPED_BELOW_THRESHOLD = 1
uint8 STATUS_TRACKING_LOST = 2
uint8 STATUS_DRIVER_FAULT = 3
uint8 STATUS_ABORTED = 4
uint8 STATUS_SIM_FAULT = 5
std_msgs/Header header
string experiment_id
uint32 trial_id
string protocol
string phase
string arm
uint8[] parameters
float64 duration
uint8 status
string status_detail
Behavior behavior
float64 fitness
int32 bin
int32[] bin_index
bool out_of_bounds
bool new_elite
builtin_interfaces/Time motors_on
builtin_interfaces/Time motors_off
"""


def legacy_typestore() -> Any:
    """Our typestore, but with the TrialRecord of older bags (no parent_trial_id, no robot)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(LEGACY_TRIAL_RECORD, TRIAL))
    base = bag_io.typestore()
    store.register({k: v for k, v in base.fielddefs.items() if k not in store.fielddefs})
    return store


def _t(store: Any, name: str) -> Any:
    return store.types[name]


def stamp(store: Any, seconds: float) -> Any:
    sec = math.floor(seconds)
    return _t(store, "builtin_interfaces/msg/Time")(sec=sec, nanosec=round((seconds - sec) * 1e9))


def header(store: Any, seconds: float, frame_id: str = "mocap") -> Any:
    return _t(store, "std_msgs/msg/Header")(stamp=stamp(store, seconds), frame_id=frame_id)


def rigid_body_array(store: Any, seconds: float, frame: int, n_bodies: int = 3) -> Any:
    """Body i at (frame*0.001 + i, 2i, 0.1), identity rotation; body 2 untracked on odd frames."""
    bodies = []
    for i in range(n_bodies):
        lost = i == 2 and frame % 2 == 1
        x = math.nan if lost else frame * 0.001 + i
        pose = _t(store, "geometry_msgs/msg/Pose")(
            position=_t(store, "geometry_msgs/msg/Point")(
                x=x, y=math.nan if lost else 2.0 * i, z=math.nan if lost else 0.1
            ),
            orientation=_t(store, "geometry_msgs/msg/Quaternion")(
                x=math.nan if lost else 0.0,
                y=math.nan if lost else 0.0,
                z=math.nan if lost else 0.0,
                w=math.nan if lost else 1.0,
            ),
        )
        bodies.append(
            _t(store, "tensegrity_msgs/msg/RigidBody")(
                name=f"strut_{i + 1}", pose=pose, tracked=not lost, residual=0.001
            )
        )
    return _t(store, RBA)(
        header=header(store, seconds),
        frame_number=frame,
        qtm_timestamp_us=int(seconds * 1e6),
        bodies=bodies,
    )


def trial_record(store: Any, experiment_id: str, trial_id: int, dx: float = 0.123,
                 parent_trial_id: int = -1, robot: str = "") -> Any:  # fmt: skip
    """A TrialRecord of ``store``'s definition (a legacy one: without the newer fields)."""
    newer = {"parent_trial_id": parent_trial_id, "robot": robot}
    known = _t(store, TRIAL).__dataclass_fields__
    behavior = _t(store, "tensegrity_msgs/msg/Behavior")(
        dx=dx,
        dy=-0.05,
        dpsi=0.3,
        tracking_quality=0.99,
        frames=100,
        dropped_frames=0,
        stream_rate_hz=300.0,
        start=stamp(store, 1.0),
        end=stamp(store, 2.0),
    )
    return _t(store, TRIAL)(
        header=header(store, 2.5, ""),
        experiment_id=experiment_id,
        trial_id=trial_id,
        protocol="paper",
        phase="shared_random",
        arm="shared",
        parameters=np.array([10, 200, 30], dtype=np.uint8),
        duration=10.0,
        status=0,
        status_detail="",
        behavior=behavior,
        fitness=0.7,
        bin=17,
        bin_index=np.array([1, 2, 3], dtype=np.int32),
        out_of_bounds=False,
        new_elite=True,
        motors_on=stamp(store, 1.0),
        motors_off=stamp(store, 2.0),
        **{k: v for k, v in newer.items() if k in known},
    )


def write_trial_bag(
    path: Path,
    experiment_id: str = "exp1",
    trial_id: int = 3,
    frames: int = 50,
    status: int = 0,
    with_record: bool = True,
    extra: dict[str, str] | None = None,
    store: Any = None,
    parent_trial_id: int = -1,
    robot: str = "",
) -> Path:
    """A bag like trial_recorder writes: rigid bodies at 100 Hz and the TrialRecord.

    ``store``: the typestore it is recorded with (:func:`legacy_typestore`: an older bag's).
    """
    store = store if store is not None else bag_io.typestore()
    meta = {
        "experiment_id": experiment_id,
        "trial_id": str(trial_id),
        "parameters": json.dumps([10, 200, 30]),
        **(extra or {}),
    }
    writer = bag_io.TrialBagWriter(path, meta, store)
    writer.add_topic("/mocap/rigid_bodies", RBA)
    for i in range(frames):
        t = 1.0 + i * 0.01
        raw = store.serialize_cdr(rigid_body_array(store, t, i), RBA)
        writer.write("/mocap/rigid_bodies", int(t * 1e9) + 500_000, raw)
    if with_record:
        writer.add_topic("/qd/trial", TRIAL)
        record = trial_record(store, experiment_id, trial_id, parent_trial_id=parent_trial_id,
                              robot=robot)  # fmt: skip
        raw = store.serialize_cdr(record, TRIAL)
        writer.write("/qd/trial", int(3e9), raw)
    writer.close(status, "test abort" if status == bag_io.STATUS_ABORTED else "")
    return path
