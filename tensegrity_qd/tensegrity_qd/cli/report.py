"""`report` command: rebuild an experiment's report (Table I, figures) from its bags alone.

    report EXPERIMENT_DIR [--out DIR] [--summary]

Reads every trial bag under EXPERIMENT_DIR/bags (unreadable or foreign bags are reported and
skipped), takes the TrialRecord of each, and writes Table I (Markdown, CSV), Fig. 5 and Fig. 6
per arm and the coverage curve to EXPERIMENT_DIR/report (or --out).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from tensegrity_qd.core import PROTOCOL as REPEATABILITY
from tensegrity_qd.core import STATUS_NAMES, GridSpec
from tensegrity_qd.io import BagError, records_from_bags


def grid_of(folder: Path) -> tuple[GridSpec, str | None]:
    """Grid and protocol from the frozen config, else the paper's."""
    config = folder / "config.json"
    if config.is_file():
        data = json.loads(config.read_text()).get("config", {})
        grid = GridSpec.from_mapping(data["grid"]) if "grid" in data else GridSpec()
        return grid, data.get("protocol")
    return GridSpec(), None


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    parser = argparse.ArgumentParser(prog="report", description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", type=Path, help="experiment folder (holds bags/)")
    parser.add_argument("--out", type=Path, help="report folder (default EXPERIMENT/report)")
    parser.add_argument("--summary", action="store_true", help="print a per-trial summary too")
    args = parser.parse_args(argv)
    from tensegrity_qd.analysis import table_markdown, table_one, write_report

    try:
        records, bags = records_from_bags(args.experiment)
    except BagError as exc:
        print(f"report: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    if args.summary:
        for bag in bags:
            counts = ", ".join(f"{t}={n}" for t, n in sorted(bag.topics.items()))
            print(f"{bag.path.name}: status={STATUS_NAMES.get(bag.status, bag.status)} "
                  f"{bag.duration_s:.1f} s {counts}")  # fmt: skip
    if grid_of(args.experiment)[1] == REPEATABILITY:  # a study, not a repertoire
        from tensegrity_qd.cli.repeatability_report import main as study_main

        study_main([str(args.experiment)] + (["--out", str(args.out)] if args.out else []))
        return
    if not records:
        print(f"report: no trial records in {args.experiment}/bags", file=sys.stderr)
        raise SystemExit(2)
    spec, protocol = grid_of(args.experiment)
    out = args.out or args.experiment / "report"
    paths = write_report(records, out, spec, protocol)
    print(table_markdown(table_one(records, spec, protocol)))
    print(f"\n{len(records)} trials from {len(bags)} bags; report in {out}")
    for label, value in (("Table I", paths.table_md), ("Table I (CSV)", paths.table_csv),
                         ("coverage", paths.coverage)):  # fmt: skip
        print(f"  {label}: {value}")
    for arm, path in paths.fig5.items():
        print(f"  Fig. 5 ({arm}): {path}")
    for arm, path in paths.fig6.items():
        print(f"  Fig. 6 ({arm}): {path}")


if __name__ == "__main__":
    main()
