"""Summaries of trial bags and experiment folders, ROS-free."""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tensegrity_qd.analysis.rebuild import RebuildError, read_experiment_config
from tensegrity_qd.core.records import (
    STATUS_NAMES,
    STATUS_OK,
    STATUS_TRACKING_LOST,
    TrialRecordData,
)
from tensegrity_qd.io.bag_io import RIGID_BODIES_TOPIC, BagError, TrialBag
from tensegrity_qd.io.bag_sets import BagProblem, collect_bags, trial_record_of
from tensegrity_qd.io.frames import frames_from_bag, window_frames

# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BagSummary:
    """One readable bag."""

    path: Path
    experiment_id: str
    trial_id: int
    status: str
    phase: str
    arm: str
    parameters: list[int]
    bag_seconds: float
    motors_seconds: float | None
    tracking_quality: float | None  # the descriptor's, from the TrialRecord
    frames: int | None  # frames the descriptor used
    behavior: tuple[float, float, float] | None  # m, m, rad (OK trials)
    topics: dict[str, int]
    messages: int
    mocap_rate_hz: float | None = None
    bag_tracking: float | None = None  # fraction of recorded frames in the window all tracked
    abort_reason: str = ""
    note: str = ""


@dataclass
class Summary:
    """Bags summarised, problems found, totals."""

    bags: list[BagSummary] = field(default_factory=list)
    problems: list[BagProblem] = field(default_factory=list)
    experiments: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def statuses(self) -> Counter[str]:
        """Trials per status."""
        return Counter(b.status for b in self.bags)

    @property
    def topic_totals(self) -> Counter[str]:
        """Messages per topic over every bag."""
        total: Counter[str] = Counter()
        for b in self.bags:
            total.update(b.topics)
        return total


def _status_name(bag: TrialBag, record: TrialRecordData | None) -> str:
    if record is not None:
        return STATUS_NAMES.get(record.status, f"status {record.status}")
    name = bag.metadata.get("status_name", "")
    return f"{name or 'unknown'} (no TrialRecord)"


def summarize_bag(bag: TrialBag, deep: bool = True) -> BagSummary | BagProblem:
    """Summary of one bag; `deep` reads every message (integrity check, tracking from the bag)."""
    record = trial_record_of(bag)
    topics = dict(bag.topics)
    note = ""
    rate = bag_tracking = None
    if deep:
        counts: Counter[str] = Counter()
        try:
            for topic, _, _, _ in bag.raw_messages():
                counts[topic] += 1
        except BagError as exc:
            return BagProblem(bag.path, exc.problem)
        if dict(counts) != {t: n for t, n in topics.items() if n}:
            note = "message counts differ from metadata.yaml; "
            topics = dict(counts)
        if topics.get(RIGID_BODIES_TOPIC):
            try:
                frames, dropped = frames_from_bag(bag)
            except (BagError, ValueError) as exc:
                return BagProblem(bag.path, f"unreadable {RIGID_BODIES_TOPIC}: {exc}")
            if len(frames) > 1:
                span = float(frames.stamps[-1] - frames.stamps[0])
                rate = (len(frames) - 1) / span if span > 0 else None
            if dropped:
                note += f"{dropped} mocap frames out of stamp order; "
            if record is not None and record.motors_off > record.motors_on:
                win = window_frames(frames, record.motors_on, record.motors_off)
                if len(win):
                    bag_tracking = float(win.tracked.all(axis=1).mean())
    behavior = motors = tq = nframes = None
    if record is not None:
        if record.status == STATUS_OK:
            behavior = (record.dx, record.dy, record.dpsi)
        if math.isfinite(record.motors_on) and math.isfinite(record.motors_off):
            motors = record.motors_off - record.motors_on
        if record.status in (STATUS_OK, STATUS_TRACKING_LOST):
            tq, nframes = record.tracking_quality, record.frames
    params: list[int] = []
    try:
        params = bag.parameters
    except BagError as exc:
        note += exc.problem + "; "
    return BagSummary(
        path=bag.path, experiment_id=bag.experiment_id, trial_id=bag.trial_id,
        status=_status_name(bag, record),
        phase=record.phase if record else bag.metadata.get("phase", ""),
        arm=record.arm if record else bag.metadata.get("arm", ""),
        parameters=list(record.parameters) if record else params,
        bag_seconds=bag.duration_s, motors_seconds=motors, tracking_quality=tq, frames=nframes,
        behavior=behavior, topics=topics, messages=sum(topics.values()), mocap_rate_hz=rate,
        bag_tracking=bag_tracking, abort_reason=bag.metadata.get("abort_reason", ""),
        note=note.rstrip("; "),
    )  # fmt: skip


def _foreign_topics(path: Path) -> str:
    """Topic list of a bag that is not a trial bag, when rosbags can still open it."""
    try:
        from rosbags.rosbag2 import Reader

        with Reader(path) as reader:
            return ", ".join(f"{t}={i.msgcount}" for t, i in sorted(reader.topics.items()))
    except Exception:
        return ""


def _experiment_info(folder: Path) -> dict[str, Any]:
    info: dict[str, Any] = {"folder": str(folder)}
    try:
        frozen = read_experiment_config(folder)
    except RebuildError as exc:
        info["config_problem"] = str(exc)
        frozen = {}
    cfg = frozen.get("config", {}) if isinstance(frozen.get("config"), dict) else {}
    for key in ("protocol", "n_shared", "n_arm", "duration", "seed"):
        if key in cfg:
            info[key] = cfg[key]
    if "experiment_id" in frozen:
        info["experiment_id"] = frozen["experiment_id"]
    trials = folder / "trials.jsonl"
    if trials.is_file():
        try:
            lines = [ln for ln in trials.read_text().splitlines() if ln.strip()]
            info["trials_jsonl"] = len(lines)
            info["trial_ids_jsonl"] = sorted(int(json.loads(ln)["trial_id"]) for ln in lines)
        except (OSError, ValueError, KeyError) as exc:
            info["trials_jsonl_problem"] = f"unreadable trials.jsonl: {exc}"
    return info


def summarize(paths: Iterable[Path | str], deep: bool = True) -> Summary:
    """Summary of bags, experiment folders or folders of bags (problems collected, never raised)."""
    folders = [Path(p) for p in paths]
    bags, problems = collect_bags(folders)
    summary = Summary()
    for problem in problems:
        if "foreign bag" in problem.problem and "topics:" not in problem.problem:
            topics = _foreign_topics(problem.path)
            extra = f" (topics: {topics})" if topics else ""
            problem = BagProblem(problem.path, problem.problem + extra)  # noqa: PLW2901
        summary.problems.append(problem)
    for bag in bags:
        item = summarize_bag(bag, deep)
        if isinstance(item, BagProblem):
            summary.problems.append(item)
        else:
            summary.bags.append(item)
    for path in folders:
        if path.is_dir() and (path / "bags").is_dir():
            info = _experiment_info(path)
            ids = {b.trial_id for b in summary.bags if b.path.parent == path / "bags"}
            if "trial_ids_jsonl" in info:
                missing = sorted(set(info.pop("trial_ids_jsonl")) - ids)
                info["trials_without_readable_bag"] = missing
            summary.experiments[str(path)] = info
    return summary


def _mm(v: float) -> str:
    return f"{1e3 * v:+.1f}"


def summary_text(summary: Summary) -> str:
    """Human-readable summary: experiments, one line per bag, totals, problems."""
    lines: list[str] = []
    for folder, info in summary.experiments.items():
        head = ", ".join(f"{k}={v}" for k, v in info.items() if k != "folder")
        lines.append(f"experiment {folder}: {head}")
    if summary.bags:
        lines.append(
            f"{'bag':<14} {'trial':>5} {'status':<16} {'phase':<15} {'p':<15} {'bag s':>6} "
            f"{'motors s':>8} {'track':>6} {'frames':>6} {'dX mm':>7} {'dY mm':>7} "
            f"{'dPsi deg':>8} {'msgs':>6}"
        )
    for b in summary.bags:
        motors = "–" if b.motors_seconds is None else f"{b.motors_seconds:.2f}"
        tq = "–" if b.tracking_quality is None else f"{b.tracking_quality:.3f}"
        fr = "–" if b.frames is None else str(b.frames)
        if b.behavior is None:
            beh = f"{'–':>7} {'–':>7} {'–':>8}"
        else:
            beh = f"{_mm(b.behavior[0]):>7} {_mm(b.behavior[1]):>7} " \
                  f"{math.degrees(b.behavior[2]):>+8.1f}"  # fmt: skip
        p = "(" + ",".join(str(v) for v in b.parameters) + ")"
        lines.append(
            f"{b.path.name:<14} {b.trial_id:>5} {b.status:<16} {b.phase:<15} {p:<15} "
            f"{b.bag_seconds:>6.2f} {motors:>8} {tq:>6} {fr:>6} {beh} {b.messages:>6}"
        )
        extra = []
        if b.mocap_rate_hz is not None:
            extra.append(f"mocap {b.mocap_rate_hz:.0f} Hz")
        if b.bag_tracking is not None:
            extra.append(f"all bodies tracked in {100 * b.bag_tracking:.1f} % of recorded frames")
        if b.abort_reason:
            extra.append(f"aborted: {b.abort_reason}")
        if b.note:
            extra.append(b.note)
        extra.append("topics: " + ", ".join(f"{t}={n}" for t, n in sorted(b.topics.items())))
        lines.append("    " + "; ".join(extra))
    if summary.bags:
        st = ", ".join(f"{k}={v}" for k, v in sorted(summary.statuses.items()))
        secs = sum(b.bag_seconds for b in summary.bags)
        tqs = [b.tracking_quality for b in summary.bags if b.tracking_quality is not None]
        mean_tq = f", mean tracking quality {sum(tqs) / len(tqs):.3f}" if tqs else ""
        lines.append(
            f"total: {len(summary.bags)} bags, {secs:.1f} s recorded, statuses: {st}{mean_tq}"
        )
        lines.append(
            "messages: " + ", ".join(f"{t}={n}" for t, n in sorted(summary.topic_totals.items()))
        )
    if summary.problems:
        lines.append(f"{len(summary.problems)} problem(s), skipped:")
        lines.extend(f"  SKIPPED {p}" for p in summary.problems)
    if not summary.bags and not summary.problems:
        lines.append("no bags found")
    return "\n".join(lines)


def summary_json(summary: Summary) -> dict[str, Any]:
    """JSON-ready summary."""

    def bag(b: BagSummary) -> dict[str, Any]:
        d = {k: getattr(b, k) for k in BagSummary.__dataclass_fields__}
        d["path"] = str(b.path)
        d["behavior"] = None if b.behavior is None else list(b.behavior)
        return d

    return {
        "experiments": summary.experiments,
        "bags": [bag(b) for b in summary.bags],
        "problems": [{"path": str(p.path), "problem": p.problem} for p in summary.problems],
        "statuses": dict(summary.statuses),
        "messages": dict(summary.topic_totals),
    }
