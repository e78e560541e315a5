"""`repeatability_report` command: the repeatability study's report, from records or bags.

    repeatability_report EXPERIMENT_DIR [--out DIR] [--from-records] [--bins 12x12x6,...]
                         [--target 0.5] [--allow-unusable] [--allow-incomplete]

What it writes and how the recommendation is made: :mod:`tensegrity_qd.analysis.study_report`.

Strict like `report` (:mod:`tensegrity_qd.cli.report`): every trial it could not use is listed
with its cause in the report's notes (appended to repeatability.md), and it exits with status 3,
after writing everything, when the study is incomplete (checkpoint budget) or holds an unusable
trial nothing made good, unless --allow-incomplete / --allow-unusable accept that. Status 2: bad
input or no usable repeats.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tensegrity_qd.analysis import (
    DEFAULT_CANDIDATES,
    DEFAULT_TARGET,
    parse_bins,
    study_report_markdown,
    write_study_report,
)
from tensegrity_qd.analysis.audit import Audit
from tensegrity_qd.cli.report import STRICT_FAILED, audit_experiment, read_bags
from tensegrity_qd.core import GridSpec, TrialRecordData


def _load_records(folder: Path, from_records: bool) -> tuple[list[TrialRecordData], Audit]:
    """The study's records (the checkpoint's or the bags') and the strict audit of the study."""
    if from_records:
        checkpoint = folder / "checkpoint.json"
        if not checkpoint.is_file():
            raise ValueError(f"no checkpoint.json in {folder}")
        data = json.loads(checkpoint.read_text())
        records = [TrialRecordData.from_mapping(r) for r in data["records"]]
        if (folder / "bags").is_dir():
            bag_records, _, problems = read_bags(folder)
            return records, audit_experiment(folder, bag_records, problems)
        return records, audit_experiment(folder, {}, {}, recorded=False)
    bag_records, _, problems = read_bags(folder)
    records = [r for _, r in sorted(bag_records.items()) if r is not None]
    return records, audit_experiment(folder, bag_records, problems)


def _base_grid(folder: Path) -> GridSpec:
    config = folder / "config.json"
    if config.is_file():
        grid = json.loads(config.read_text()).get("config", {}).get("grid")
        if grid:
            return GridSpec.from_mapping(grid)
    return GridSpec()


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point (exit code 2 on bad input or no usable repeats)."""
    parser = argparse.ArgumentParser(prog="repeatability_report",
                                     description=__doc__.split("\n\n")[0])  # fmt: skip
    parser.add_argument("experiment", type=Path, help="study folder (holds bags/)")
    parser.add_argument("--out", type=Path, help="report folder (default EXPERIMENT/repeatability)")
    parser.add_argument("--from-records", action="store_true",
                        help="read the planner's checkpoint.json instead of the bags")  # fmt: skip
    parser.add_argument("--bins", default=None,
                        help="candidate grids, e.g. 6x6x3,12x12x6,24x24x12 (default "
                        + ",".join(f"{a}x{b}x{c}" for a, b, c in DEFAULT_CANDIDATES) + ")")  # fmt: skip
    parser.add_argument("--target", type=float, default=DEFAULT_TARGET,
                        help=f"same-bin probability to reach (default {DEFAULT_TARGET})")  # fmt: skip
    parser.add_argument("--allow-unusable", action="store_true",
                        help="exit 0 even when unusable trials were not made good (still listed)")  # fmt: skip
    parser.add_argument("--allow-incomplete", action="store_true",
                        help="exit 0 even when the study's budget is not done")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        candidates = parse_bins(args.bins) if args.bins else DEFAULT_CANDIDATES
        records, audit = _load_records(args.experiment, args.from_records)
        out = args.out or args.experiment / "repeatability"
        rep, paths = write_study_report(
            records, out, _base_grid(args.experiment), candidates, args.target
        )
    except Exception as exc:  # bad folder, bags, grid or target: one clear line
        print(f"repeatability_report: {type(exc).__name__}: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    notes = audit.notes()
    with paths.markdown.open("a", encoding="utf-8") as md:  # the notes belong to the report
        md.write("\n" + notes)
    print(study_report_markdown(rep))
    print("\n" + notes)
    for label, value in (("report", paths.markdown), ("spreads", paths.spreads_csv),
                         ("same-bin", paths.same_bin_csv), ("figure", paths.figure),
                         ("recommendation", paths.recommendation)):  # fmt: skip
        print(f"  {label}: {value}")
    failed = audit.problems(args.allow_unusable, args.allow_incomplete)
    if failed:
        print(f"repeatability_report: strict check failed for {args.experiment}: "
              + "; ".join(failed)
              + " (the report is written; --allow-unusable / --allow-incomplete accept this)",
              file=sys.stderr, flush=True)  # fmt: skip
        raise SystemExit(STRICT_FAILED)


if __name__ == "__main__":
    main()
