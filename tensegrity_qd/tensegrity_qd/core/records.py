"""Trial records, specs and outcomes, and the status / phase / arm names; ROS-free."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from enum import IntEnum, StrEnum
from typing import Any


class Status(IntEnum):
    """Trial status codes (the values of tensegrity_msgs/TrialRecord.STATUS_*)."""

    OK = 0
    SKIPPED = 1
    TRACKING_LOST = 2
    DRIVER_FAULT = 3
    ABORTED = 4
    SIM_FAULT = 5

    @property
    def label(self) -> str:
        """Human-readable name ("tracking lost")."""
        return self.name.lower().replace("_", " ")

    @property
    def slug(self) -> str:
        """Machine name used in bag metadata ("skipped_below_threshold" for SKIPPED)."""
        return "skipped_below_threshold" if self is Status.SKIPPED else self.name.lower()


class ProtocolName(StrEnum):
    """Experiment protocols: the paper's two arms, one arm alone, the repeatability study."""

    PAPER = "paper"
    MAP_ELITES = "map_elites"
    RANDOM = "random"
    REPEATABILITY = "repeatability"


class Phase(StrEnum):
    """Phase of a trial within its protocol."""

    SHARED = "shared_random"
    MUTATION = "mutation"
    RANDOM = "random_control"
    REPEAT = "repeat"
    REEVAL = "reevaluation"  # k re-runs of every final elite (the corrected archive's data)


class Arm(StrEnum):
    """Archive (arm) a trial feeds; SHARED feeds every archive of the protocol."""

    SHARED = "shared"
    MAP_ELITES = "map_elites"
    RANDOM = "random"
    REPEAT = "repeatability"


STATUS_OK = Status.OK
STATUS_SKIPPED = Status.SKIPPED
STATUS_TRACKING_LOST = Status.TRACKING_LOST
STATUS_DRIVER_FAULT = Status.DRIVER_FAULT
STATUS_ABORTED = Status.ABORTED
STATUS_SIM_FAULT = Status.SIM_FAULT
STATUS_NAMES: dict[int, str] = {s.value: s.label for s in Status}
#: measured trials: the behavior fields of their records hold what the descriptor measured
MEASURED = (Status.OK, Status.TRACKING_LOST)

PROTOCOLS = (ProtocolName.PAPER.value, ProtocolName.MAP_ELITES.value, ProtocolName.RANDOM.value)
PHASE_SHARED = Phase.SHARED.value
PHASE_MUTATION = Phase.MUTATION.value
PHASE_RANDOM = Phase.RANDOM.value
PHASE_REPEAT = Phase.REPEAT.value
PHASE_REEVAL = Phase.REEVAL.value
ARM_SHARED = Arm.SHARED.value
ARM_MAP_ELITES = Arm.MAP_ELITES.value
ARM_RANDOM = Arm.RANDOM.value
ARM_REPEAT = Arm.REPEAT.value


_NAN_FIELDS = ("fitness", "motors_on", "motors_off", "first_frame", "last_frame")


@dataclass(frozen=True)
class TrialSpec:
    """What the planner must run next."""

    trial_id: int
    parameters: tuple[int, int, int]
    phase: str
    arm: str
    skip: bool
    parent_trial_id: int | None
    attempt: int = 0  # 0 for the first try of a budget slot, then retries
    slot: int = 0  # budget slot (0..total_slots-1)
    duration: float = 10.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping."""
        d = asdict(self)
        d["parameters"] = list(self.parameters)
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> TrialSpec:
        """Inverse of ``to_dict``."""
        kw = dict(d)
        kw["parameters"] = tuple(int(v) for v in kw["parameters"])
        return cls(**kw)


@dataclass(frozen=True)
class TrialOutcome:
    """What happened when a spec was run (status codes of tensegrity_msgs/TrialRecord)."""

    trial_id: int
    status: int
    dx: float = 0.0
    dy: float = 0.0
    dpsi: float = 0.0
    tracking_quality: float = 0.0
    status_detail: str = ""
    frames: int = 0
    motors_on: float = math.nan  # seconds, ROS clock
    motors_off: float = math.nan
    first_frame: float = math.nan  # stamps of the first and last mocap frame used
    last_frame: float = math.nan
    dropped_frames: int = 0  # mocap frames missing in the window (QTM frame-number gaps)


def _nan_to_none(v: float) -> float | None:
    return None if isinstance(v, float) and math.isnan(v) else v


def _none_to_nan(v: Any) -> float:
    return math.nan if v is None else float(v)


@dataclass(frozen=True)
class TrialRecordData:
    """Everything a tensegrity_msgs/TrialRecord holds, plus scheduler bookkeeping."""

    experiment_id: str
    trial_id: int
    protocol: str
    phase: str
    arm: str
    parameters: tuple[int, int, int]
    duration: float
    status: int
    status_detail: str = ""
    dx: float = 0.0
    dy: float = 0.0
    dpsi: float = 0.0
    tracking_quality: float = 0.0
    frames: int = 0
    dropped_frames: int = 0  # mocap frames missing in the window (QTM frame-number gaps)
    fitness: float = math.nan  # NaN unless status is OK
    bin: int = -1
    bin_index: tuple[int, ...] = ()
    out_of_bounds: bool = False
    new_elite: bool = False
    motors_on: float = math.nan
    motors_off: float = math.nan
    parent_trial_id: int | None = None
    attempt: int = 0
    slot: int = 0
    first_frame: float = math.nan  # first mocap frame the behavior used (s); NaN: none
    last_frame: float = math.nan  # last mocap frame the behavior used (s)
    robot: str = ""  # the fleet robot (namespace) that ran it; "" = the one robot (not written)
    #: the planner's tell time (ns, the /qd/trial header stamp) as read from a bag; 0: not known
    #: (a record the planner holds: its list order is the tell order). Not written when 0.
    told_ns: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (NaN as null; ``robot``, ``told_ns`` only when set: as before)."""
        d = {name: getattr(self, name) for name in _RECORD_FIELDS
             if name not in _OPTIONAL_FIELDS or getattr(self, name)}  # fmt: skip
        d["parameters"] = list(self.parameters)
        d["bin_index"] = list(self.bin_index)
        for k in _NAN_FIELDS:
            d[k] = _nan_to_none(d[k])
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> TrialRecordData:
        """From ``to_dict`` output or any mapping with the same keys (extra keys ignored)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        try:
            kw["parameters"] = tuple(int(v) for v in kw["parameters"])
            kw["bin_index"] = tuple(int(v) for v in kw.get("bin_index", ()))
            for k in _NAN_FIELDS:
                if k in kw:
                    kw[k] = _none_to_nan(kw[k])
            return cls(**kw)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed trial record {dict(d)!r}: {exc}") from exc

    @classmethod
    def coerce(cls, r: TrialRecordData | Mapping[str, Any]) -> TrialRecordData:
        """Accept a record or a mapping."""
        return r if isinstance(r, TrialRecordData) else cls.from_mapping(r)


MESSAGE_STAMPS = frozenset({"start", "end", "motors_on", "motors_off"})  # seconds -> Time


def record_message_fields(r: TrialRecordData) -> dict[str, Any]:
    """The fields of tensegrity_msgs/TrialRecord for ``r`` (no header), ROS-free.

    The one table behind the planner's message and the rosbags CDR of a repaired bag: nested
    ``behavior`` as in the message; the stamps named in ``MESSAGE_STAMPS`` in seconds.
    """
    return {
        "experiment_id": r.experiment_id, "trial_id": int(r.trial_id), "protocol": r.protocol,
        "phase": r.phase, "arm": r.arm, "parameters": [int(v) for v in r.parameters],
        "duration": float(r.duration), "status": int(r.status), "status_detail": r.status_detail,
        "behavior": {
            "dx": float(r.dx), "dy": float(r.dy), "dpsi": float(r.dpsi),
            "tracking_quality": float(r.tracking_quality), "frames": int(r.frames),
            "dropped_frames": int(r.dropped_frames),
            "start": float(r.first_frame), "end": float(r.last_frame)},
        "fitness": float(r.fitness), "bin": int(r.bin), "bin_index": [int(v) for v in r.bin_index],
        "out_of_bounds": bool(r.out_of_bounds), "new_elite": bool(r.new_elite),
        "motors_on": float(r.motors_on), "motors_off": float(r.motors_off),
        "parent_trial_id": -1 if r.parent_trial_id is None else int(r.parent_trial_id),
        "robot": r.robot,
    }  # fmt: skip


def tell_order(records: Iterable[TrialRecordData]) -> list[TrialRecordData]:
    """Records in the order the planner told them, as far as the records know it.

    A fleet's planner fills its archives in tell order (results as they come), which is not
    trial-id order; an order-sensitive archive (``deep_grid``, ``adaptive``; the grid on exact
    fitness ties) rebuilds to the planner's only in that order. Sorted by ``told_ns`` (the
    /qd/trial header stamp a bag holds), equal stamps (a deterministic round told at one lab
    instant) by slot (the round's tell order), then trial id; a record without a stamp (0) is
    placed right after the trial before it by id. Without any stamp (the planner's own
    records): trial-id order, which is the tell order of one robot.
    """
    by_id = sorted(records, key=lambda r: r.trial_id)
    keyed: list[tuple[tuple[int, int, int], TrialRecordData]] = []
    last = 0
    for r in by_id:
        last = r.told_ns if r.told_ns > 0 else last
        keyed.append(((last, r.slot if last else 0, r.trial_id), r))
    keyed.sort(key=lambda item: item[0])
    return [r for _, r in keyed]


_RECORD_FIELDS = tuple(f.name for f in fields(TrialRecordData))
_OPTIONAL_FIELDS = frozenset({"robot", "told_ns"})
