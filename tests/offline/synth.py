"""A synthetic experiment folder, written the way the planner and trial_recorder write a real one.

The scheduler (`Experiment`) chooses the trials; each robot trial gets a smooth rigid-body
trajectory of three struts at `rate_hz`; its behavior is what the descriptor computes from every
frame of the motors window (`compute_behavior`, yaw from strut_1), so the TrialRecord holds what
a lossless live descriptor reports. Bags: rosbag2 MCAP via `TrialBagWriter`, rigid bodies with
best-effort QoS, the TrialRecord transient-local, log time = header stamp + 1 ms (receive time).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_qd.analysis import write_report
from tensegrity_qd.core import (
    STATUS_OK,
    STATUS_TRACKING_LOST,
    Experiment,
    ExperimentConfig,
    Frames,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
    compute_behavior,
)
from tensegrity_qd.io import bag_io, save_experiment
from tensegrity_qd.io.rigid_bodies import Row
from tensegrity_qd.io.rigid_bodies import frames_of as rows_to_frames

RBA = "tensegrity_msgs/msg/RigidBodyArray"
TRIAL = "tensegrity_msgs/msg/TrialRecord"
BODIES = ("strut_1", "strut_2", "strut_3")
OFFSETS = np.array([[0.08, 0.0, 0.05], [-0.04, 0.07, 0.05], [-0.04, -0.07, 0.05]])
TILTS = (0.0, 0.4, -0.3)  # roll of each strut, rad


def qos(best_effort: bool, latched: bool = False) -> Any:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    inf = QosTime(9223372036, 854775807)
    return Qos(
        QosHistory.UNKNOWN, 0,
        QosReliability.BEST_EFFORT if best_effort else QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        inf, inf, QosLiveliness.AUTOMATIC, inf, False,
    )  # fmt: skip


def quat(yaw: float, roll: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of Rz(yaw) Rx(roll)."""
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    return (cy * sr, sy * sr, sy * cr, cy * cr)


def toy_behavior(p: tuple[int, int, int], trial_id: int) -> tuple[float, float, float]:
    f1, f2, f3 = p
    rng = np.random.default_rng(trial_id)
    dx = (f1 - f2) / 255 * 0.3 + rng.normal(0, 0.01)
    dy = (f3 - 128) / 128 * 0.25 + rng.normal(0, 0.01)
    dpsi = ((f1 * 7 + f2 * 3 + f3) % 360 - 180) / 180 * math.pi * 0.9
    return dx, dy, dpsi


class Trajectory:
    """Frames of one trial: still before motors_on, smooth motion to motors_off, still after."""

    def __init__(self, p: tuple[int, int, int], trial_id: int, t_on: float, duration: float,
                 lose_tracking: bool = False) -> None:  # fmt: skip
        dx, dy, dpsi = toy_behavior(p, trial_id)
        rng = np.random.default_rng(1000 + trial_id)
        self.psi0 = float(rng.uniform(-math.pi, math.pi))
        self.c0 = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0])
        c, s = math.cos(self.psi0), math.sin(self.psi0)
        self.dc = np.array([c * dx - s * dy, s * dx + c * dy, 0.0])
        self.dpsi = dpsi
        self.t_on, self.duration = t_on, duration
        self.lose = lose_tracking

    def at(
        self, t: float
    ) -> tuple[np.ndarray, list[tuple[float, float, float, float]], list[bool]]:
        u = min(max((t - self.t_on) / self.duration, 0.0), 1.0)
        s = 3 * u * u - 2 * u**3
        yaw = self.psi0 + self.dpsi * s
        c = self.c0 + self.dc * s
        rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                       [0, 0, 1]])  # fmt: skip
        pos = c + OFFSETS @ rz.T
        quats = [quat(yaw, r) for r in TILTS]
        frame = round(t * 1000)
        tracked = [not (self.lose and i == 2 and frame % 3 != 0) for i in range(3)]
        return pos, quats, tracked


def stamp(store: Any, ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def rigid_body_array(store: Any, ns: int, frame: int, traj: Trajectory) -> Any:
    t = store.types
    pos, quats, tracked = traj.at(ns * 1e-9)
    bodies = []
    for i, name in enumerate(BODIES):
        ok = tracked[i]
        p = pos[i] if ok else (math.nan, math.nan, math.nan)
        q = quats[i] if ok else (math.nan,) * 4
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        bodies.append(t["tensegrity_msgs/msg/RigidBody"](name=name, pose=pose, tracked=ok,
                                                         residual=0.001))  # fmt: skip
    header = t["std_msgs/msg/Header"](stamp=stamp(store, ns), frame_id="mocap")
    return t[RBA](header=header, frame_number=frame, qtm_timestamp_us=ns // 1000, bodies=bodies)


def record_message(store: Any, r: TrialRecordData, now_ns: int) -> Any:
    t = store.types

    def st(seconds: float) -> Any:
        return stamp(store, 0 if not math.isfinite(seconds) else round(seconds * 1e9))

    behavior = t["tensegrity_msgs/msg/Behavior"](
        dx=r.dx, dy=r.dy, dpsi=r.dpsi, tracking_quality=r.tracking_quality, frames=r.frames,
        dropped_frames=r.dropped_frames, stream_rate_hz=0.0,
        start=st(r.motors_on), end=st(r.motors_off),
    )  # fmt: skip
    return t[TRIAL](
        header=t["std_msgs/msg/Header"](stamp=stamp(store, now_ns), frame_id=""),
        experiment_id=r.experiment_id, trial_id=r.trial_id, protocol=r.protocol, phase=r.phase,
        arm=r.arm, parameters=np.array(r.parameters, dtype=np.uint8), duration=r.duration,
        status=r.status, status_detail=r.status_detail, behavior=behavior, fitness=r.fitness,
        bin=r.bin, bin_index=np.array(r.bin_index, dtype=np.int32),
        out_of_bounds=r.out_of_bounds, new_elite=r.new_elite, motors_on=st(r.motors_on),
        motors_off=st(r.motors_off),
        parent_trial_id=-1 if r.parent_trial_id is None else r.parent_trial_id, robot=r.robot,
    )  # fmt: skip


def frames_of(traj: Trajectory, stamps_ns: list[int]) -> Frames:
    """The window as the live descriptor builds it (tensegrity_qd.io.rigid_bodies.frames_of)."""
    rows: list[Row] = []
    for ns in stamps_ns:
        p, q, tr = traj.at(ns * 1e-9)
        values: list[float] = []
        for i in range(3):
            values += [*p[i], *q[i]] if tr[i] else [math.nan] * 7
        rows.append((ns * 1e-9, values, [bool(v) for v in tr]))
    return rows_to_frames(rows, 3)


def run_trial(folder: Path, exp: Experiment, spec: TrialSpec, clock_ns: int, rate_hz: float,
              lose: bool) -> tuple[TrialRecordData, int]:  # fmt: skip
    """Record one trial's bag; return its record and the clock after it."""
    store = bag_io.typestore()
    meta = {
        "experiment_id": exp.experiment_id, "trial_id": str(spec.trial_id),
        "parameters": json.dumps(list(spec.parameters)), "phase": spec.phase, "arm": spec.arm,
        "protocol": exp.config.protocol, "skip": str(spec.skip), "attempt": str(spec.attempt),
        "slot": str(spec.slot), "duration": str(spec.duration),
    }  # fmt: skip
    writer = bag_io.TrialBagWriter(folder / "bags" / f"trial_{spec.trial_id:05d}", meta, store)
    if spec.skip:
        outcome = exp.skipped_outcome(spec)
        end_ns = clock_ns + 10_000_000
    else:
        writer.add_topic("/mocap/rigid_bodies", RBA, [qos(True)])
        on_ns = clock_ns + 200_000_000 + 1_234_567  # off the frame grid, like a real driver
        off_ns = on_ns + round(spec.duration * 1e9) + 3_000_000
        traj = Trajectory(spec.parameters, spec.trial_id, on_ns * 1e-9, spec.duration, lose)
        period = round(1e9 / rate_hz)
        stamps = list(range(clock_ns, off_ns + 200_000_000, period))
        for k, ns in enumerate(stamps):
            raw = store.serialize_cdr(rigid_body_array(store, ns, k, traj), RBA)
            writer.write("/mocap/rigid_bodies", ns + 1_000_000, raw)
        on, off = on_ns * 1e-9, off_ns * 1e-9
        window = [ns for ns in stamps if on <= ns * 1e-9 <= off]
        res = compute_behavior(frames_of(traj, window), "strut_1", BODIES, 0.9)
        outcome = TrialOutcome(
            spec.trial_id, STATUS_OK if res.ok else STATUS_TRACKING_LOST, res.dx, res.dy,
            res.dpsi, res.tracking_quality, "" if res.ok else res.message, res.frames, on, off,
        )  # fmt: skip
        end_ns = stamps[-1] + 1_000_000
    record = exp.tell(outcome)
    writer.add_topic("/qd/trial", TRIAL, [qos(False, latched=True)])
    writer.write("/qd/trial", end_ns + 5_000_000,
                 store.serialize_cdr(record_message(store, record, end_ns), TRIAL))  # fmt: skip
    writer.close(record.status, extra={"trial_record_received": "true"})
    return record, end_ns + 100_000_000


def make_experiment(
    folder: Path, n_shared: int = 6, n_arm: int = 6, duration: float = 1.0, rate_hz: float = 50.0,
    seed: int = 3, lose_trial: int | None = 2,
) -> Path:  # fmt: skip
    """Write results/<id>-like `folder`: config.json, checkpoint.json, trials.jsonl, bags/, report/."""
    cfg = ExperimentConfig.from_mapping({
        "protocol": "paper", "n_shared": n_shared, "n_arm": n_arm, "seed": seed,
        "duration": duration, "cooldown": 0.0, "threshold": 100,
    })  # fmt: skip
    exp = Experiment(cfg, folder.name)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({
        "experiment_id": folder.name, "code_version": "test", "config": cfg.to_dict(),
        "planner": {"yaw_reference": "strut_1", "use_sim_time": True},
    }, indent=1))  # fmt: skip
    clock = 5_000_000_000
    with (folder / "trials.jsonl").open("w") as f:
        while (spec := exp.ask()) is not None:
            lose = spec.trial_id == lose_trial
            record, clock = run_trial(folder, exp, spec, clock, rate_hz, lose)
            f.write(json.dumps(record.to_dict()) + "\n")
    save_experiment(folder / "checkpoint.json", exp)
    write_report(exp.records, folder / "report", cfg.grid, cfg.protocol, figures=False)
    return folder
