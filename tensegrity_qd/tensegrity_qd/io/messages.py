"""Conversions between trial records (TrialRecordData) and TrialRecord message dicts; ROS-free."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tensegrity_qd.core.records import TrialRecordData
from tensegrity_qd.io.bag_io import BagError, TrialBag, iter_experiment_bags
from tensegrity_qd.io.stamps import stamp_seconds_or_nan


def record_from_message_dict(d: Mapping[str, Any]) -> TrialRecordData:
    """TrialRecordData from a TrialRecord message decoded to a dict (nested ``behavior``)."""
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
    }
    return TrialRecordData.from_mapping(flat)


def records_from_bags(
    folder: Path, err: object = sys.stderr
) -> tuple[list[TrialRecordData], list[TrialBag]]:
    """Trial records of every readable bag (sorted by trial id); problems printed to `err`."""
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
        record = record_from_message_dict(item.trial_record)
        records[record.trial_id] = record
    return [records[k] for k in sorted(records)], bags
