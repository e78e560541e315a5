"""`summary` command (ROS-free): what is in trial bags or experiment folders.

summary PATH [...] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

SUMMARY_DESCRIPTION = (
    "Summarise trial bags or experiment folders: trials, statuses, durations, tracking quality, "
    "behaviors, topics and message counts. Corrupt, truncated or foreign bags are reported and "
    "skipped. Exit status 0 when every bag was read, 1 when some were skipped, 2 when none was."
)


def summary_parser() -> argparse.ArgumentParser:
    """Flags of `summary`."""
    p = argparse.ArgumentParser(prog="summary", description=SUMMARY_DESCRIPTION)
    p.add_argument("paths", type=Path, nargs="+", help="bag, experiment folder or folder of bags")
    p.add_argument("--quick", action="store_true",
                   help="metadata only (no full read, no integrity check)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    return p


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of `summary`."""
    from tensegrity_qd.analysis import summarize, summary_json, summary_text

    args = summary_parser().parse_args(argv)
    summary = summarize(args.paths, deep=not args.quick)
    if args.json:
        print(json.dumps(summary_json(summary), indent=1))
    else:
        print(summary_text(summary))
    if not summary.bags:
        raise SystemExit(2)
    if summary.problems:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
