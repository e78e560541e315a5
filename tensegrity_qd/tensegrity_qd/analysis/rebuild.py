"""Offline work on recorded trial bags, ROS-free: playlists for replay, rebuilds and summaries.

* :func:`collect_bags` expands bag folders, experiment folders and folders of bags into readable
  trial bags plus the problems of the unreadable ones (corrupt, truncated, foreign, no metadata),
  so every tool reports a bad bag and carries on with the rest.
* :func:`playlist` turns bags into one time line of raw CDR messages (rate-free play offsets,
  topic filter, start offset, bounded gaps between bags) that the ``replay`` node paces.
* :func:`rebuild_experiment` rebuilds archives, trial records and the whole report from an
  experiment's bags alone, on another grid or fitness, or with behaviors recomputed from the
  recorded ``/mocap/rigid_bodies`` with another yaw reference; it writes to a new folder only.
* :func:`summarize` / :func:`summary_text`: trials, statuses, durations, tracking quality, topics
  and message counts of any bag or experiment.

Recomputed behaviors follow the live ``behavior_descriptor`` exactly: frames in receive (log)
order, a frame older than the newest one dropped (its buffer's ``on_out_of_order="drop"``), a body
that is absent or untracked counted as lost, quaternions turned into matrices with
:func:`tensegrity_qd.core.descriptor.quaternion_to_matrix`, and the window ``[motors_on, motors_off]``
taken inclusively on the frames' header stamps.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tensegrity_qd.core.archive import GridSpec
from tensegrity_qd.core.descriptor import DEFAULT_BODIES, FITTED, BehaviorResult, compute_behavior
from tensegrity_qd.core.records import PROTOCOLS, STATUS_OK, STATUS_TRACKING_LOST, TrialRecordData
from tensegrity_qd.io.bag_io import BagError, TrialBag
from tensegrity_qd.io.bag_sets import BagProblem, collect_bags, trial_record_of
from tensegrity_qd.io.frames import frames_from_bag, window_frames

REBUILD_MARKER = "rebuild.json"
ARCHIVES_FILE = "archives.json"


def recompute_behavior(
    bag: TrialBag,
    yaw_reference: str = "strut_1",
    body_names: Sequence[str] = DEFAULT_BODIES,
    min_tracking_quality: float = 0.9,
    window: tuple[float, float] | None = None,
) -> BehaviorResult:
    """Behavior of the bag's trial from its recorded rigid bodies (window: the record's)."""
    if window is None:
        record = trial_record_of(bag)
        if record is None:
            raise BagError(bag.path, "no TrialRecord in the bag: no motors_on/off window")
        window = (record.motors_on, record.motors_off)
    start, end = window
    if not (math.isfinite(start) and math.isfinite(end)) or end <= start:
        raise BagError(bag.path, f"no valid motors_on/off window ({start} .. {end})")
    frames, _ = frames_from_bag(bag, body_names)
    return compute_behavior(
        window_frames(frames, start, end), yaw_reference, body_names, min_tracking_quality
    )


# --------------------------------------------------------------------------------------------
# Rebuild
# --------------------------------------------------------------------------------------------


class RebuildError(ValueError):
    """A rebuild cannot be done; the message names the problem."""


@dataclass(frozen=True)
class Recomputed:
    """One trial whose behavior was recomputed from its bag."""

    trial_id: int
    old_status: int
    new_status: int
    old: tuple[float, float, float]
    new: tuple[float, float, float]
    frames: int
    tracking_quality: float


@dataclass
class RebuildResult:
    """What a rebuild read and wrote."""

    source: Path
    out: Path
    spec: GridSpec
    protocol: str
    records: list[TrialRecordData]
    archives: dict[str, Any]
    problems: list[BagProblem] = field(default_factory=list)
    recomputed: list[Recomputed] = field(default_factory=list)
    yaw_reference: str | None = None
    report_files: list[Path] = field(default_factory=list)


def read_experiment_config(folder: Path) -> dict[str, Any]:
    """The experiment's frozen config.json ({} when absent; RebuildError when unreadable)."""
    path = folder / "config.json"
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RebuildError(f"{path}: unreadable config.json: {exc}") from exc
    if not isinstance(data, dict):
        raise RebuildError(f"{path}: config.json is not a JSON object")
    return data


def check_output_folder(source: Path, out: Path, force: bool = False) -> None:
    """Refuse an output folder that could touch the original results (RebuildError).

    Refused: the source itself, a folder holding it or inside it, and a non-empty folder that is
    not an earlier rebuild (an earlier rebuild is replaced only with `force`).
    """
    src, dst = source.resolve(), out.resolve()
    if dst == src or src.is_relative_to(dst) or dst.is_relative_to(src):
        raise RebuildError(
            f"output folder {out} must be outside the experiment folder {source} "
            "(the original results are never touched)"
        )
    if dst.exists():
        if not dst.is_dir():
            raise RebuildError(f"output {out} exists and is not a folder")
        if any(dst.iterdir()):
            if not (dst / REBUILD_MARKER).is_file():
                raise RebuildError(f"output folder {out} is not empty and not an earlier rebuild")
            if not force:
                raise RebuildError(
                    f"output folder {out} holds an earlier rebuild; pass --force to replace it"
                )
    parent = dst.parent
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RebuildError(f"cannot create {parent}: {exc.strerror or exc}") from exc
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RebuildError(f"output parent folder {parent} is not writable")


def _behavior_changed(
    record: TrialRecordData, bag: TrialBag, yaw: str, bodies: Sequence[str], min_q: float
) -> tuple[TrialRecordData, Recomputed]:
    res = recompute_behavior(bag, yaw, bodies, min_q, (record.motors_on, record.motors_off))
    status = STATUS_OK if res.ok else STATUS_TRACKING_LOST
    detail = "" if res.ok else f"rebuild: {res.message}"
    new = replace(
        record, dx=res.dx, dy=res.dy, dpsi=res.dpsi, tracking_quality=res.tracking_quality,
        frames=res.frames, status=status,
        status_detail=detail if status != record.status or not res.ok else record.status_detail,
    )  # fmt: skip
    info = Recomputed(
        record.trial_id, record.status, status, (record.dx, record.dy, record.dpsi),
        (res.dx, res.dy, res.dpsi), res.frames, res.tracking_quality,
    )  # fmt: skip
    return new, info


def rebuild_experiment(
    source: Path | str,
    out: Path | str,
    spec: GridSpec | None = None,
    yaw_reference: str | None = None,
    body_names: Sequence[str] = DEFAULT_BODIES,
    min_tracking_quality: float | None = None,
    recompute: bool = False,
    figures: bool = True,
    force: bool = False,
) -> RebuildResult:
    """Rebuild archives, trial records and the report of `source` from its bags into `out`.

    `spec` defaults to the experiment's grid (config.json, else the paper's). Behaviors are
    recomputed from the recorded rigid bodies when `recompute`, `yaw_reference` or
    `min_tracking_quality` is given (default yaw reference: the planner's, else "strut_1");
    only trials recorded OK or tracking-lost are recomputed, and either may change status.
    Writes ``out/{rebuild.json, archives.json, trials.jsonl, report/}``; never writes in
    `source`. Unreadable bags are listed in ``problems`` and skipped.
    """
    from tensegrity_qd.analysis.report import rebuild_records, write_report

    source, out = Path(source), Path(out)
    if not source.is_dir():
        raise RebuildError(f"experiment folder {source} does not exist")
    check_output_folder(source, out, force)
    frozen = read_experiment_config(source)
    config = frozen.get("config", {}) if isinstance(frozen.get("config"), dict) else {}
    protocol = str(config.get("protocol", "")) or None
    if protocol is not None and protocol not in PROTOCOLS:
        raise RebuildError(
            f"protocol {protocol!r} of {source} has no archive to rebuild "
            f"(rebuild supports {list(PROTOCOLS)})"
        )
    if spec is None:
        try:
            spec = GridSpec.from_mapping(config["grid"]) if "grid" in config else GridSpec()
        except ValueError as exc:
            raise RebuildError(f"{source}/config.json: bad grid: {exc}") from exc
    planner = frozen.get("planner", {}) if isinstance(frozen.get("planner"), dict) else {}
    do_recompute = recompute or yaw_reference is not None or min_tracking_quality is not None
    yaw = yaw_reference or str(planner.get("yaw_reference", "strut_1"))
    min_q = 0.9 if min_tracking_quality is None else float(min_tracking_quality)
    if yaw != FITTED and yaw not in body_names:
        raise RebuildError(
            f"yaw reference {yaw!r} is neither 'fitted' nor one of the bodies {list(body_names)}"
        )
    if not 0.0 <= min_q <= 1.0:
        raise RebuildError(f"min_tracking_quality must be in 0..1, got {min_q}")

    bags, problems = collect_bags([source])
    records: dict[int, TrialRecordData] = {}
    recomputed: list[Recomputed] = []
    for bag in bags:
        record = trial_record_of(bag)
        if record is None:
            problems.append(BagProblem(bag.path, "no TrialRecord in the bag (trial skipped)"))
            continue
        if record.trial_id in records:
            problems.append(BagProblem(bag.path, f"second bag of trial {record.trial_id} ignored"))
            continue
        if do_recompute and record.status in (STATUS_OK, STATUS_TRACKING_LOST):
            try:
                record, info = _behavior_changed(record, bag, yaw, body_names, min_q)
                recomputed.append(info)
            except BagError as exc:
                problems.append(BagProblem(exc.path, f"behavior not recomputed: {exc.problem}"))
        records[record.trial_id] = record
    if not records:
        detail = "; ".join(str(p) for p in problems[:5])
        raise RebuildError(f"no trial records in the bags of {source}" + (f" ({detail})"
                           if detail else ""))  # fmt: skip
    recs = [records[k] for k in sorted(records)]
    found = {r.protocol for r in recs}
    if protocol is None:
        if len(found) != 1 or next(iter(found)) not in PROTOCOLS:
            raise RebuildError(f"cannot tell the protocol of {source}: records say {sorted(found)}")
        protocol = next(iter(found))
    kind = str(config.get("archive", "grid"))
    options = config.get("archive_options") or {}
    try:
        rebuilt = rebuild_records(recs, spec, protocol, kind, options)
    except ValueError as exc:
        raise RebuildError(f"cannot rebuild {source}: {exc}") from exc
    from tensegrity_qd.analysis.report import rebuild_archives

    archives = rebuild_archives(rebuilt, spec, protocol, kind, options)
    if out.exists():
        _clear_rebuild(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = write_report(rebuilt, out / "report", spec, protocol, figures=figures,
                         archive=kind, archive_options=options)  # fmt: skip
    archive_dicts = {arm: a.to_dict() for arm, a in archives.items()}
    (out / ARCHIVES_FILE).write_text(json.dumps(archive_dicts, indent=1) + "\n")
    with (out / "trials.jsonl").open("w") as f:
        for r in rebuilt:
            f.write(json.dumps(r.to_dict()) + "\n")
    result = RebuildResult(
        source, out, spec, protocol, rebuilt, archive_dicts, problems, recomputed,
        yaw if do_recompute else None,
    )  # fmt: skip
    result.report_files = [
        p for p in (paths.table_md, paths.table_csv, paths.coverage,
                    *paths.fig5.values(), *paths.fig6.values(), *paths.elites_csv.values())
        if p is not None
    ]  # fmt: skip
    marker = {
        "format": "tensegrity_qd.rebuild/1",
        "created": datetime.now(UTC).isoformat(),
        "source": str(source.resolve()),
        "experiment_id": str(frozen.get("experiment_id", recs[0].experiment_id)),
        "protocol": protocol,
        "grid": spec.to_dict(),
        "original_grid": config.get("grid"),
        "behaviors": "recomputed from /mocap/rigid_bodies" if do_recompute else "as recorded",
        "yaw_reference": yaw if do_recompute else planner.get("yaw_reference"),
        "bodies": list(body_names),
        "min_tracking_quality": min_q if do_recompute else None,
        "trials": len(rebuilt),
        "bags_read": len(bags),
        "problems": [str(p) for p in problems],
        "recomputed": [
            {
                "trial_id": c.trial_id,
                "old": list(c.old),
                "new": list(c.new),
                "old_status": c.old_status,
                "new_status": c.new_status,
            }
            for c in recomputed
        ],
    }
    (out / REBUILD_MARKER).write_text(json.dumps(marker, indent=1) + "\n")
    return result


def _clear_rebuild(out: Path) -> None:
    """Remove the files an earlier rebuild wrote (only those)."""
    for name in (REBUILD_MARKER, ARCHIVES_FILE, "trials.jsonl"):
        (out / name).unlink(missing_ok=True)
    report = out / "report"
    if report.is_dir():
        for p in report.iterdir():
            if p.is_file() and p.suffix in (".md", ".csv", ".png"):
                p.unlink()


