"""`repeatability_report` command: the repeatability study's report, from records or bags.

    repeatability_report EXPERIMENT_DIR [--out DIR] [--from-records] [--bins 12x12x6,...]
                         [--target 0.5]

What it writes and how the recommendation is made: :mod:`tensegrity_qd.analysis.study_report`.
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
from tensegrity_qd.core import GridSpec, TrialRecordData
from tensegrity_qd.io import records_from_bags


def _load_records(folder: Path, from_records: bool) -> list[TrialRecordData]:
    if from_records:
        checkpoint = folder / "checkpoint.json"
        if not checkpoint.is_file():
            raise ValueError(f"no checkpoint.json in {folder}")
        data = json.loads(checkpoint.read_text())
        return [TrialRecordData.from_mapping(r) for r in data["records"]]
    records, _ = records_from_bags(folder, err=sys.stderr)
    return records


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
    args = parser.parse_args(argv)
    try:
        candidates = parse_bins(args.bins) if args.bins else DEFAULT_CANDIDATES
        records = _load_records(args.experiment, args.from_records)
        out = args.out or args.experiment / "repeatability"
        rep, paths = write_study_report(
            records, out, _base_grid(args.experiment), candidates, args.target
        )
    except Exception as exc:  # bad folder, bags, grid or target: one clear line
        print(f"repeatability_report: {type(exc).__name__}: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    print(study_report_markdown(rep))
    for label, value in (("report", paths.markdown), ("spreads", paths.spreads_csv),
                         ("same-bin", paths.same_bin_csv), ("figure", paths.figure),
                         ("recommendation", paths.recommendation)):  # fmt: skip
        print(f"  {label}: {value}")


if __name__ == "__main__":
    main()
