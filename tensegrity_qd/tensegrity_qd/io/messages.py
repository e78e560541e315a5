"""Conversions between trial records (TrialRecordData) and TrialRecord message dicts; ROS-free."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tensegrity_qd.core.records import TrialRecordData
from tensegrity_qd.io.bag_io import BagError, TrialBag, iter_experiment_bags
from tensegrity_qd.io.stamps import stamp_ns, stamp_seconds_or_nan


def record_from_message_dict(d: Mapping[str, Any]) -> TrialRecordData:
    """TrialRecordData from a TrialRecord message decoded to a dict (nested ``behavior``).

    ``told_ns``: the header stamp (the planner's tell time). Bags recorded before
    ``parent_trial_id`` / ``robot`` existed lack them: None and "".
    """
    behavior = d.get("behavior") or {}
    if not isinstance(behavior, Mapping):
        keys = ("dx", "dy", "dpsi", "tracking_quality", "frames", "dropped_frames", "start", "end")
        # bags recorded before a field existed lack it: absent keys take their defaults
        behavior = {k: getattr(behavior, k) for k in keys if hasattr(behavior, k)}
    flat: dict[str, Any] = {
        "experiment_id": d.get("experiment_id", ""),
        "trial_id": int(d["trial_id"]),
        "protocol": d.get("protocol", ""),
        "phase": d.get("phase", ""),
        "arm": d.get("arm", ""),
        "parameters": [int(v) for v in d.get("parameters", ())],
        "duration": float(d.get("duration", 0.0)),
        "status": int(d.get("status", 0)),
        "status_detail": d.get("status_detail", ""),
        "dx": float(behavior.get("dx", 0.0)),
        "dy": float(behavior.get("dy", 0.0)),
        "dpsi": float(behavior.get("dpsi", 0.0)),
        "tracking_quality": float(behavior.get("tracking_quality", 0.0)),
        "frames": int(behavior.get("frames", 0)),
        "dropped_frames": int(behavior.get("dropped_frames", 0)),
        "fitness": float(d.get("fitness", math.nan)),
        "bin": int(d.get("bin", -1)),
        "bin_index": [int(v) for v in d.get("bin_index", ())],
        "out_of_bounds": bool(d.get("out_of_bounds", False)),
        "new_elite": bool(d.get("new_elite", False)),
        "motors_on": stamp_seconds_or_nan(d.get("motors_on")),
        "motors_off": stamp_seconds_or_nan(d.get("motors_off")),
        "first_frame": stamp_seconds_or_nan(behavior.get("start")),
        "last_frame": stamp_seconds_or_nan(behavior.get("end")),
        "parent_trial_id": parent if (parent := int(d.get("parent_trial_id", -1))) >= 0 else None,
        "robot": str(d.get("robot", "")),
        "told_ns": _header_ns(d.get("header")),
    }
    return TrialRecordData.from_mapping(flat)


def with_bag_metadata(record: TrialRecordData, bag: TrialBag) -> TrialRecordData:
    """``record`` with what only its bag's metadata holds: attempt, slot and (older bags) robot.

    The robot is the message's when it names one.
    """
    extra: dict[str, Any] = {}
    for key in ("attempt", "slot"):
        with contextlib.suppress(KeyError, ValueError):
            extra[key] = int(bag.metadata[key])
    if not record.robot and bag.metadata.get("robot"):
        extra["robot"] = str(bag.metadata["robot"])
    return dataclasses.replace(record, **extra) if extra else record


def _header_ns(header: Any) -> int:
    """The stamp (ns) of a decoded header (dict or message); 0 when absent."""
    stamp = header.get("stamp") if isinstance(header, Mapping) else getattr(header, "stamp", None)
    return 0 if stamp is None else stamp_ns(stamp)


def records_from_bags(
    folder: Path, err: object = sys.stderr
) -> tuple[list[TrialRecordData], list[TrialBag]]:
    """Trial records of every readable bag (sorted by trial id); problems printed to `err`.

    Each with its bag's metadata (:func:`with_bag_metadata`).
    """
    records: dict[int, TrialRecordData] = {}
    bags: list[TrialBag] = []
    for item in iter_experiment_bags(folder):
        if isinstance(item, BagError):
            print(f"report: skipping {item}", file=err)  # type: ignore[call-overload]
            continue
        bags.append(item)
        if item.trial_record is None:
            print(f"report: skipping {item.path}: no TrialRecord in the bag", file=err)  # type: ignore[call-overload]
            continue
        record = with_bag_metadata(record_from_message_dict(item.trial_record), item)
        records[record.trial_id] = record
    return [records[k] for k in sorted(records)], bags
