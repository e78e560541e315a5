"""Compare two experiment folders of the simulated lab: is the same seed the same experiment?

    python tests/benchmarks/compare_experiments.py EXP_A EXP_B

Prints, and exits 1 unless everything matches:
- trial records (``trials.jsonl``): each trial's robot (a fleet's), parameters, status, behavior,
  frames, bin and fitness compared as JSON text (to the last bit); the first differing trial and
  its fields;
- re-centring steps (``recentre.jsonl``) likewise;
- Table I (``report/table1.md``, notes included) byte for byte;
- per folder: runs, wall time, scheduled starts given up, stalls, trials lost to tracking
  (``runs.jsonl``) and the "stream stalled" lines of the bridge's log.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

TRIAL = ("trial_id", "slot", "attempt", "robot", "phase", "arm", "parameters", "status", "dx",
         "dy", "dpsi", "frames", "bin", "fitness")  # fmt: skip
STEP = ("step", "before_trial", "parameters", "status", "dx", "dy", "dpsi")


def lines(path: Path) -> list[dict[str, Any]]:
    """JSON lines of a file ([] when missing)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def first_difference(
    a: list[dict[str, Any]], b: list[dict[str, Any]], fields: tuple[str, ...]
) -> tuple[int, int, str]:
    """(records identical in a row from the first, of how many, the first difference or '')."""
    key = [[json.dumps({k: r.get(k) for k in fields}) for r in records] for records in (a, b)]
    same = 0
    for x, y in zip(key[0], key[1], strict=False):
        if x != y:
            break
        same += 1
    if same == len(key[0]) == len(key[1]):
        return same, same, ""
    if same < min(len(a), len(b)):
        ra, rb = a[same], b[same]
        fields_differ = [k for k in fields if ra.get(k) != rb.get(k)]
        text = f"record {same}: " + ", ".join(
            f"{k} {ra.get(k)!r} vs {rb.get(k)!r}" for k in fields_differ)  # fmt: skip
    else:
        text = f"lengths {len(a)} vs {len(b)} (the shorter is a prefix of the longer)"
    return same, max(len(a), len(b)), text


def figures(exp: Path) -> dict[str, Any]:
    """Instrument figures of every run on the folder (runs.jsonl) and the bridge's log."""
    runs = lines(exp / "runs.jsonl")
    log = exp / "logs" / "qtm_bridge.log"
    stalled = log.read_text(errors="replace").count("stream stalled") if log.exists() else None
    return {
        "runs": len(runs),
        "wall_s": sum(float(r.get("wall_s", 0.0)) for r in runs),
        "starts_given_up": [r.get("starts_given_up") for r in runs],
        "stalls": [(r.get("stream") or {}).get("stalls") for r in runs],
        "lost_to_tracking": sum(int(r.get("lost_to_tracking", 0)) for r in runs),
        "trials": sum(int(r.get("trials", 0)) for r in runs),
        "stream_stalled_lines": stalled,
    }


def main(argv: list[str] | None = None) -> int:
    """Compare; 0 when identical."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("a", type=Path, help="experiment folder")
    parser.add_argument("b", type=Path, help="experiment folder (same seed)")
    args = parser.parse_args(argv)
    for exp in (args.a, args.b):
        if not (exp / "trials.jsonl").is_file():
            parser.error(f"{exp}: no trials.jsonl (not an experiment folder)")
    ok = True
    for name, fields in (("trials.jsonl", TRIAL), ("recentre.jsonl", STEP)):
        same, total, text = first_difference(lines(args.a / name), lines(args.b / name), fields)
        ok &= not text
        print(f"{name}: {same} of {total} records identical from the first"
              + (f"; first difference: {text}" if text else ""))  # fmt: skip
    tables = [(e / "report" / "table1.md") for e in (args.a, args.b)]
    if all(t.exists() for t in tables):
        equal = tables[0].read_bytes() == tables[1].read_bytes()
        ok &= equal
        print(f"Table I (report/table1.md, notes included): {'identical' if equal else 'DIFFERENT'}")
    else:
        ok = False
        print("Table I: missing in " + ", ".join(str(t) for t in tables if not t.exists()))
    for exp in (args.a, args.b):
        print(f"{exp}: {json.dumps(figures(exp))}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
