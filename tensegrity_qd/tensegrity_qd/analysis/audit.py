"""Which trials of an experiment a report cannot use, and whether the experiment is complete; ROS-free.

A trial is usable when its outcome is OK or skipped (below the speed threshold, by design) and,
when the experiment recorded, its bag is readable and holds its trial record. Every other trial
is listed with its cause: aborted, tracking lost, driver or simulation fault (with the record's
detail), recording missing, bag unreadable, no trial record in the bag. An unusable trial whose
budget slot was run again is *retried*; one whose slot was given up, or whose data is lost, is a
hole in the experiment. Completeness compares the checkpoint's budget slots done with the
protocol's total.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from tensegrity_qd.core import STATUS_NAMES, Status, TrialRecordData

USABLE = (Status.OK, Status.SKIPPED)
_BAG_NAME = re.compile(r"trial_(\d+)$")


def bag_trial_id(name: str) -> int | None:
    """Trial id of a bag folder named like the recorder names them (trial_00012 -> 12)."""
    found = _BAG_NAME.search(name)
    return int(found.group(1)) if found else None


@dataclass(frozen=True)
class UnusableTrial:
    """One trial (or bag) the report could not use."""

    name: str  # "trial 12" or the bag folder's name when the trial is unknown
    cause: str  # "aborted: planner stopped", "recording missing", "bag unreadable: ..."
    trial_id: int | None = None
    slot: int | None = None
    retried_as: int | None = None  # a later usable trial of the same budget slot
    data_lost: bool = False  # the recording is missing or unreadable (not a trial outcome)

    def text(self) -> str:
        """One line for the report's notes."""
        slot = f" (slot {self.slot})" if self.slot is not None else ""
        tail = f"; retried as trial {self.retried_as}" if self.retried_as is not None else ""
        return f"{self.name}{slot}: {self.cause}{tail}"


@dataclass(frozen=True)
class Audit:
    """The report's view of an experiment: unusable trials and completeness."""

    unusable: list[UnusableTrial] = field(default_factory=list)
    slots_done: int | None = None  # None: no checkpoint to tell
    total_slots: int | None = None

    @property
    def complete(self) -> bool:
        """Every budget slot done (False when unknown)."""
        return (
            self.slots_done is not None
            and self.total_slots is not None
            and self.slots_done >= self.total_slots
        )

    @property
    def holes(self) -> list[UnusableTrial]:
        """Unusable trials nothing made good: data lost, or a slot given up."""
        return [u for u in self.unusable if u.data_lost or u.retried_as is None]

    def completeness_text(self) -> str:
        """"complete (6 of 6 budget slots)", "incomplete: 4 of 6 ...", or why it is unknown."""
        if self.slots_done is None or self.total_slots is None:
            return "completeness unknown: no readable checkpoint.json"
        counts = f"{self.slots_done} of {self.total_slots} budget slots"
        return f"complete ({counts})" if self.complete else f"incomplete: {counts} done"

    def notes(self) -> str:
        """Markdown notes for Table I: every unusable trial with its cause, and completeness."""
        lines = ["## Notes", "", f"- Experiment {self.completeness_text()}."]
        if not self.unusable:
            lines.append("- Every trial was usable.")
        else:
            lines.append(f"- {len(self.unusable)} trial(s) could not be used:")
            lines += [f"  - {u.text()}" for u in self.unusable]
        return "\n".join(lines) + "\n"

    def problems(self, allow_unusable: bool, allow_incomplete: bool) -> list[str]:
        """What makes a strict report fail (empty: it passes)."""
        out = []
        if not allow_incomplete and not self.complete:
            out.append(f"experiment {self.completeness_text()}")
        holes = self.holes
        if not allow_unusable and holes:
            out.append(f"{len(holes)} unusable trial(s) not made good: "
                       + "; ".join(u.text() for u in holes))  # fmt: skip
        return out


def _outcome_cause(record: TrialRecordData) -> str:
    name = STATUS_NAMES.get(record.status, f"status {record.status}")
    detail = record.status_detail
    if not detail:
        return name
    return detail if detail.startswith(name) else f"{name}: {detail}"


def audit_trials(
    planned: Iterable[TrialRecordData] | None,
    bag_records: Mapping[int, TrialRecordData | None],
    bag_problems: Mapping[str, str],
    recorded: bool = True,
    slots_done: int | None = None,
    total_slots: int | None = None,
) -> Audit:
    """Audit an experiment.

    ``planned``: the planner's records (the checkpoint's; None when there is none); ``bag_records``:
    trial id -> the record its readable bag holds (None: no record in the bag); ``bag_problems``:
    bag folder name -> why it cannot be read; ``recorded``: whether the experiment recorded bags.
    """
    records: dict[int, TrialRecordData] = {}
    for r in planned if planned is not None else []:
        records[r.trial_id] = r
    for trial_id, held in bag_records.items():  # bags fill in what the checkpoint lacks
        if held is not None:
            records.setdefault(trial_id, held)
    unreadable = {bag_trial_id(name): (name, why) for name, why in bag_problems.items()}
    unusable: list[UnusableTrial] = []
    for trial_id in sorted(records):
        r = records[trial_id]
        cause, lost = "", False
        if r.status not in USABLE:
            cause = _outcome_cause(r)
        elif recorded and trial_id in unreadable and trial_id not in bag_records:
            cause, lost = f"bag unreadable: {unreadable[trial_id][1]}", True
        elif recorded and trial_id not in bag_records:
            cause, lost = "recording missing (no bag)", True
        elif recorded and bag_records[trial_id] is None:
            cause, lost = "no trial record in its bag", True
        if cause:
            later = [o for o in records.values()
                     if o.slot == r.slot and o.trial_id > trial_id and o.status in USABLE]  # fmt: skip
            unusable.append(UnusableTrial(
                f"trial {trial_id}", cause, trial_id, r.slot,
                None if lost or not later else later[0].trial_id, lost))  # fmt: skip
    for trial_id, held in sorted(bag_records.items()):
        if held is None and trial_id not in records:
            unusable.append(UnusableTrial(f"trial {trial_id}", "no trial record in its bag",
                                          trial_id, data_lost=True))  # fmt: skip
    for name, problem in sorted(bag_problems.items()):
        if bag_trial_id(name) not in records:
            unusable.append(UnusableTrial(name, f"bag unreadable: {problem}", data_lost=True))
    return Audit(unusable, slots_done, total_slots)


INTERVENTIONS_KEY = "human_interventions"  # trial metadata (tensegrity_qd.nodes.graph_lab)


def human_interventions(metadata: Iterable[Mapping[str, str]]) -> int | None:
    """Human interventions over trials' metadata in trial order (None: none recorded).

    Each trial's metadata holds the count since its planner started (the simulated lab's
    assistant carrying the robot back into the arena); a count below the previous one is a new
    planner session (a resumed experiment), whose own count adds on.
    """
    total, previous, seen = 0, 0, False
    for meta in metadata:
        text = meta.get(INTERVENTIONS_KEY)
        if text is None:
            continue
        try:
            count = int(text)
        except ValueError:
            continue
        seen = True
        total += count - previous if count >= previous else count
        previous = count
    return total if seen else None


def interventions_note(count: int | None) -> str:
    """Table I's note line about human interventions."""
    if count is None:
        return "- Human interventions: not recorded (bags from before they were counted).\n"
    return (f"- Human interventions: {count} (the robot carried back into the arena by the lab "
            "assistant, as the lab reported them up to the last trial's start).\n")  # fmt: skip


def recentring_note(
    steps: Iterable[Mapping[str, Any]] | None, trials: Iterable[TrialRecordData]
) -> str:
    """Table I's note line about re-centring (the planner walking the robot back).

    ``steps``: the re-centring steps' TrialRecords as dicts (motors_on/off in s; None: the
    experiment did not re-centre, e.g. off). Robot time: motors-on seconds of every drive.
    """
    trial_s = sum(r.motors_off - r.motors_on for r in trials
                  if math.isfinite(r.motors_on) and math.isfinite(r.motors_off))  # fmt: skip
    if steps is None:
        return "- Re-centring: none recorded (off, the paper's behaviour, or an older experiment).\n"
    listed = list(steps)
    step_s = sum(float(s["motors_off"]) - float(s["motors_on"]) for s in listed
                 if math.isfinite(float(s.get("motors_on", math.nan)))
                 and math.isfinite(float(s.get("motors_off", math.nan))))  # fmt: skip
    walks = len({s.get("before_trial", i) for i, s in enumerate(listed)})
    share = 100.0 * step_s / (step_s + trial_s) if step_s + trial_s > 0 else 0.0
    return (f"- Re-centring: {len(listed)} steps in {walks} walk{'s' if walks != 1 else ''} back "
            f"from the arena's edge, "
            f"{step_s:.0f} s of motors-on time = {share:.1f} % of the robot's "
            f"({trial_s:.0f} s in trials; not trials: no archive update, no budget slot).\n")  # fmt: skip


def exactness_note(runs: Iterable[Mapping[str, Any]] | None) -> str:
    """Table I's note line on the simulated lab's deterministic mode, from ``runs.jsonl``.

    ``runs``: the demo's per-run instrument figures (None or empty: not recorded, no line).
    NOT exact when the lab gave up a scheduled start (``starts_given_up``), a driver started a
    drive unheld (``holds_unconfirmed``: the lab confirmed no lockstep hold) or a run started its
    trials by the wall clock (``deterministic`` false).
    """
    listed = list(runs or [])
    if not listed:
        return ""
    given_up = sum(int(r.get("starts_given_up") or 0) for r in listed)
    unheld = sum(int(r.get("holds_unconfirmed") or 0) for r in listed)
    wall = sum(1 for r in listed if r.get("deterministic") is False)
    reasons = []
    if given_up:
        reasons.append(f"{given_up} scheduled start{'s' if given_up != 1 else ''} given up by the "
                       "simulated lab (no drive began and the planner was out of the ROS graph "
                       "for rest_timeout): the trials from the first one on are not those of "
                       "another run with this seed")  # fmt: skip
    if unheld:
        reasons.append(f"{unheld} drive{'s' if unheld != 1 else ''} started unheld (the simulated "
                       "lab confirmed no lockstep hold within sim_lockstep_timeout)")  # fmt: skip
    if wall:
        reasons.append(f"{wall} run{'s' if wall != 1 else ''} with wall-clock trial starts")
    if reasons:
        return f"- Deterministic mode: NOT exact: {'; '.join(reasons)} (runs.jsonl).\n"
    unknown = sum(1 for r in listed if r.get("starts_given_up") is None)
    no_drivers = sum(1 for r in listed if r.get("holds_unconfirmed") is None)
    missing = [f"{unknown} without the lab's figures"] if unknown else []
    missing += [f"{no_drivers} without the drivers' figures"] if no_drivers else []
    return (f"- Deterministic mode: no scheduled start given up in {len(listed)} "
            f"run{'s' if len(listed) != 1 else ''} of the demo and no drive started unheld"
            + (f" ({', '.join(missing)})" if missing else "")
            + " (runs.jsonl).\n")
