"""`report` command: rebuild an experiment's report (Table I, figures) from its bags alone.

    report EXPERIMENT_DIR [--out DIR] [--robot NAME] [--summary] [--allow-unusable]
           [--allow-incomplete]

Reads every trial bag under EXPERIMENT_DIR/bags (unreadable or foreign bags are reported and
skipped), takes the TrialRecord of each, and writes Table I (Markdown, CSV), Fig. 5 and Fig. 6
per arm and the coverage curve to EXPERIMENT_DIR/report (or --out).

The report is strict: it lists every trial it could not use with its cause (aborted, tracking
lost, faults, recording missing, bag unreadable; retried ones say so) in Table I's notes, and
exits with status 3, after writing everything, when the experiment is incomplete (checkpoint
budget) or holds an unusable trial nothing made good (data lost, or a budget slot given up),
unless --allow-incomplete / --allow-unusable accept that. Status 2: nothing to report on.

A fleet's experiment (bags naming their ``robot``): Table I of the shared archive (with the
planner's ``archive_scope: per_robot``: of every robot's trials pooled), then one per robot (its
own trials: under per_robot exactly the archive it explored, with its corrected figures; under
shared its search trials), then, after a re-evaluation phase, each robot's re-runs and how many
landed in their elite's bin; ``--robot NAME`` reports that robot's trials alone (the strict
check stays the whole experiment's).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tensegrity_qd.analysis.audit import Audit, audit_trials
from tensegrity_qd.core import PROTOCOL as REPEATABILITY
from tensegrity_qd.core import STATUS_NAMES, GridSpec, TrialRecordData
from tensegrity_qd.io import (
    CHECKPOINT,
    BagError,
    CheckpointError,
    TrialBag,
    iter_experiment_bags,
    load_scheduler,
    record_from_message_dict,
)
from tensegrity_qd.io.messages import with_bag_metadata

STRICT_FAILED = 3  # exit status: report written, but the experiment is not complete and clean


def grid_of(folder: Path) -> tuple[GridSpec, str | None]:
    """Grid and protocol from the frozen config, else the paper's."""
    config = folder / "config.json"
    if config.is_file():
        data = json.loads(config.read_text()).get("config", {})
        grid = GridSpec.from_mapping(data["grid"]) if "grid" in data else GridSpec()
        return grid, data.get("protocol")
    return GridSpec(), None


def archive_of(folder: Path) -> tuple[str, dict[str, Any]]:
    """The MAP-Elites arm's archive kind and options from the frozen config (else the grid)."""
    config = folder / "config.json"
    if config.is_file():
        data = json.loads(config.read_text()).get("config", {})
        return str(data.get("archive", "grid")), dict(data.get("archive_options") or {})
    return "grid", {}


def scope_of(folder: Path) -> str:
    """A fleet's ``archive_scope`` (``config.json``'s planner; ``shared`` when not named)."""
    with contextlib.suppress(ValueError, OSError, AttributeError):
        planner = json.loads((folder / "config.json").read_text()).get("planner", {})
        return str(planner.get("archive_scope", "shared"))
    return "shared"


def read_bags(folder: Path) -> tuple[dict[int, TrialRecordData | None], list[TrialBag], dict[str, str]]:
    """Records of the readable bags (trial id -> record or None), the bags, the unreadable ones."""
    records: dict[int, TrialRecordData | None] = {}
    bags: list[TrialBag] = []
    problems: dict[str, str] = {}
    for item in iter_experiment_bags(folder):
        if isinstance(item, BagError):
            print(f"report: skipping {item}", file=sys.stderr)
            problems[item.path.name] = item.problem
            continue
        bags.append(item)
        if item.trial_record is None:
            print(f"report: skipping {item.path}: no TrialRecord in the bag", file=sys.stderr)
            records[item.trial_id] = None
            continue
        record = with_bag_metadata(record_from_message_dict(item.trial_record), item)
        records[record.trial_id] = record
    return records, bags, problems


def recentre_steps(folder: Path) -> list[dict[str, Any]] | None:
    """The re-centring steps from their bags (``recentre/``) alone; None: the experiment had none.

    None also when the planner did not re-centre (``config.json``: planner ``recentre`` false or
    absent) and left no such bags.
    """
    bags_dir = folder / "recentre"
    if not bags_dir.is_dir():
        config = folder / "config.json"
        with contextlib.suppress(ValueError, OSError, AttributeError):
            if json.loads(config.read_text()).get("planner", {}).get("recentre"):
                return []
        return None
    steps: list[dict[str, Any]] = []
    for item in iter_experiment_bags(bags_dir):
        if isinstance(item, BagError):
            print(f"report: skipping re-centring {item}", file=sys.stderr)
            continue
        if item.trial_record is None:
            continue
        r = record_from_message_dict(item.trial_record)
        steps.append({"step": r.trial_id, "motors_on": r.motors_on, "motors_off": r.motors_off,
                      "before_trial": item.metadata.get("before_trial", "")})  # fmt: skip
    return steps


def demo_runs(folder: Path) -> list[dict[str, Any]]:
    """The demo's per-run instrument figures (``runs.jsonl``; [] when none or unreadable)."""
    runs = []
    with contextlib.suppress(OSError):
        for line in (folder / "runs.jsonl").read_text().splitlines():
            with contextlib.suppress(ValueError):
                if isinstance(entry := json.loads(line), dict):
                    runs.append(entry)
    return runs


def audit_experiment(
    folder: Path,
    bag_records: dict[int, TrialRecordData | None],
    problems: dict[str, str],
    recorded: bool | None = None,
) -> Audit:
    """Unusable trials and completeness, from the checkpoint (when readable) and the bags.

    ``recorded``: whether bags are expected (None: as the experiment's config.json says).
    """
    planned = slots_done = total = None
    if (folder / CHECKPOINT).is_file():
        try:
            scheduler = load_scheduler(folder / CHECKPOINT)
            planned = list(scheduler.records)
            slots_done, total = scheduler.slots_done, scheduler.total_slots
        except (CheckpointError, ValueError, OSError) as exc:
            print(f"report: cannot read {folder / CHECKPOINT}: {exc}", file=sys.stderr)
    config = folder / "config.json"
    if recorded is None:
        recorded = True
        if config.is_file():
            with contextlib.suppress(ValueError, OSError, AttributeError):
                planner = json.loads(config.read_text()).get("planner", {})
                recorded = bool(planner.get("record", True))
    return audit_trials(planned, bag_records, problems, recorded, slots_done, total)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    parser = argparse.ArgumentParser(prog="report", description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", type=Path, help="experiment folder (holds bags/)")
    parser.add_argument("--out", type=Path, help="report folder (default EXPERIMENT/report)")
    parser.add_argument("--summary", action="store_true", help="print a per-trial summary too")
    parser.add_argument("--allow-unusable", action="store_true",
                        help="exit 0 even when unusable trials were not made good (still listed)")
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="exit 0 even when the experiment's budget is not done")  # fmt: skip
    parser.add_argument("--robot", default="",
                        help="a fleet's experiment: Table I and figures of this robot's trials")  # fmt: skip
    args = parser.parse_args(argv)
    from tensegrity_qd.analysis import fleet_sections, table_markdown, table_one, write_report

    try:
        bag_records, bags, problems = read_bags(args.experiment)
    except BagError as exc:
        print(f"report: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    records = [r for _, r in sorted(bag_records.items()) if r is not None]
    robots = sorted({r.robot for r in records if r.robot})
    if args.robot:
        if args.robot.strip("/") not in robots:
            print(f"report: no trial of robot {args.robot!r} in {args.experiment} (robots: "
                  f"{', '.join(robots) or 'none: not a fleet'})", file=sys.stderr)  # fmt: skip
            raise SystemExit(2)
        records = [r for r in records if r.robot == args.robot.strip("/")]
    if args.summary:
        for bag in bags:
            counts = ", ".join(f"{t}={n}" for t, n in sorted(bag.topics.items()))
            print(f"{bag.path.name}: status={STATUS_NAMES.get(bag.status, bag.status)} "
                  f"{bag.duration_s:.1f} s {counts}")  # fmt: skip
    if grid_of(args.experiment)[1] == REPEATABILITY:  # a study, not a repertoire (as strict)
        from tensegrity_qd.cli.repeatability_report import main as study_main

        study_main([str(args.experiment)] + (["--out", str(args.out)] if args.out else [])
                   + (["--allow-unusable"] if args.allow_unusable else [])
                   + (["--allow-incomplete"] if args.allow_incomplete else []))  # fmt: skip
        return
    if not records:
        print(f"report: no trial records in {args.experiment}/bags", file=sys.stderr)
        raise SystemExit(2)
    spec, protocol = grid_of(args.experiment)
    kind, options = archive_of(args.experiment)
    out = args.out or args.experiment / "report"
    paths = write_report(records, out, spec, protocol, archive=kind, archive_options=options)
    audit = audit_experiment(args.experiment, bag_records, problems)
    from tensegrity_qd.analysis.audit import (
        exactness_note,
        human_interventions,
        interventions_note,
        recentring_note,
    )

    steps = recentre_steps(args.experiment)
    notes = audit.notes() + interventions_note(
        human_interventions(b.metadata for b in sorted(bags, key=lambda b: b.trial_id))
    ) + recentring_note(steps, records) + exactness_note(demo_runs(args.experiment))
    sections = ""
    if args.robot:
        sections = (f"\nRobot {args.robot.strip('/')} only: its own {len(records)} trials "
                    "(the notes are the whole experiment's).\n")  # fmt: skip
    elif len(robots) > 1:  # per robot, then (a re-evaluation) each robot's re-runs
        sections = fleet_sections(records, spec, protocol, kind, options, scope_of(args.experiment))
    with paths.table_md.open("a", encoding="utf-8") as table:  # the notes belong to Table I
        table.write(sections + "\n" + notes)
    if len(robots) > 1 and not args.robot:
        print("Table I (every robot's trials pooled; each robot explored its own archive: "
              "archive_scope per_robot)" if scope_of(args.experiment) == "per_robot"
              else "Table I (shared archive, every robot)")  # fmt: skip
    print(table_markdown(table_one(records, spec, protocol, kind, options)))
    print(sections, end="")
    print("\n" + notes)
    print(f"{len(records)} trials from {len(bags)} bags; report in {out}")
    for label, value in (("Table I", paths.table_md), ("Table I (CSV)", paths.table_csv),
                         ("coverage", paths.coverage)):  # fmt: skip
        print(f"  {label}: {value}")
    for arm, path in paths.fig5.items():
        print(f"  Fig. 5 ({arm}): {path}")
    for arm, path in paths.fig6.items():
        print(f"  Fig. 6 ({arm}): {path}")
    failed = audit.problems(args.allow_unusable, args.allow_incomplete)
    if failed:
        print(f"report: strict check failed for {args.experiment}: " + "; ".join(failed)
              + " (the report is written; --allow-unusable / --allow-incomplete accept this)",
              file=sys.stderr, flush=True)  # fmt: skip
        raise SystemExit(STRICT_FAILED)


if __name__ == "__main__":
    main()
