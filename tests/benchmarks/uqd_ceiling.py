"""How many bins can a corrected repertoire reach at all? The pooled re-runs of `study` folders.

    python tests/benchmarks/uqd_ceiling.py OUT [OUT ...] [--grid 4 4 2] [--mutation gaussian]

Reads what `study OUT ... --repro-k K` wrote (nothing is run): every parameter set any arm of any
seed reported as an elite, with the k re-runs on fresh noise that each of its reports got, pooled
per set. On ``--grid`` (default: each folder's own grid) it prints the *corrected ceiling*: the
bins the median of some set lands in (the corrected archive of every elite found, by every arm,
on every seed and grid, together), and the bins where some set also reproduces (at least half of
its re-runs in its median's bin). Beside it, per study folder and seed, the corrected bins that
issue 25's goals ask for: 1.5x the paper's mutation's and 2x random's on the same seed. A goal
above the pooled ceiling is beyond every set that ~1500 trials per seed of five methods found;
a lower bound on what the robot can do (a set no method proposed may reach more), so the
figure says how far the goal sits from what any method here reached, not that it is impossible.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

from uqd_seeds import GOAL_MUTATION, GOAL_RANDOM, seed_table

from tensegrity_qd.cli.study import RANDOM, StudySettings
from tensegrity_qd.core import GridSpec
from tensegrity_qd.core.archive import Archive
from tensegrity_qd.core.corrected import median_behavior

Params = tuple[int, int, int]
Behavior = tuple[float, float, float]


def pooled_reruns(outs: list[Path]) -> dict[Params, list[Behavior]]:
    """Every re-run with a behavior of every reported elite in the folders, per parameter set."""
    runs: dict[Params, list[Behavior]] = defaultdict(list)
    for out in outs:
        for f in sorted(out.glob("repro/*/*/*.json")):
            data = json.loads(f.read_text())
            for _bin, params, _trial, behaviors in data["elites"]:
                runs[tuple(params)].extend(tuple(b) for b in behaviors if b is not None)  # type: ignore[arg-type]
    return dict(runs)


def ceiling(runs: dict[Params, list[Behavior]], grid: GridSpec, min_runs: int = 3) -> tuple[int, int, int]:  # fmt: skip
    """(sets with >= min_runs re-runs, bins some set's median lands in, of those the bins where a
    set reproduces: at least half its re-runs in its median's bin)."""
    archive = Archive(grid)
    median_bins, reproducing = set(), set()
    used = 0
    for behaviors in runs.values():
        if len(behaviors) < min_runs:
            continue
        used += 1
        b = archive.index(*median_behavior(behaviors))[0]
        median_bins.add(b)
        if 2 * sum(1 for r in behaviors if archive.index(*r)[0] == b) >= len(behaviors):
            reproducing.add(b)
    return used, len(median_bins), len(reproducing)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("outs", nargs="+", type=Path, help="study folders (with --repro-k re-runs)")
    ap.add_argument("--grid", nargs=3, type=int, metavar=("NX", "NY", "NPSI"),
                    help="the grid to count on (default: each folder's own)")  # fmt: skip
    ap.add_argument("--mutation", default="gaussian", help="the paper's mutation arm")
    args = ap.parse_args(argv)
    missing = [str(o) for o in args.outs if not (o / "study.json").is_file()]
    if missing:
        print(f"not a study folder (no study.json): {', '.join(missing)}", file=sys.stderr)
        return 2
    runs = pooled_reruns(args.outs)
    print(f"{len(runs)} parameter sets reported as elites, {sum(map(len, runs.values()))} re-runs, "
          f"from {', '.join(map(str, args.outs))}")  # fmt: skip
    for out in args.outs:
        settings = StudySettings.from_mapping(json.loads((out / "study.json").read_text())["settings"])
        grid = GridSpec(bins=tuple(args.grid)) if args.grid else settings.grid  # type: ignore[arg-type]
        used, med, rep = ceiling(runs, grid)
        name = "x".join(map(str, grid.bins))
        print(f"\n{out} on {name} ({grid.cells} bins): the pooled ceiling: medians of {used} sets "
              f"land in {med} bins; a set reproduces its median's bin in {rep}")  # fmt: skip
        if args.grid and tuple(args.grid) != settings.grid.bins:
            continue  # the goals are this folder's own grid's
        _facts, table = seed_table(out, args.mutation)
        by = {(r["emitter"], r["seed"]): r for r in table}
        for seed in sorted({r["seed"] for r in table}):
            mut, rnd = by.get((args.mutation, seed)), by.get((RANDOM, seed))
            if not mut or not rnd or mut["corrected"] is None or rnd["corrected"] is None:
                continue
            need_m, need_r = GOAL_MUTATION * mut["corrected"], GOAL_RANDOM * rnd["corrected"]
            best = max((r for r in table if r["seed"] == seed and r["corrected"] is not None),
                       key=lambda r: r["corrected"])  # fmt: skip
            print(f"  seed {seed}: goal {need_m:.1f} corrected bins (1.5x {args.mutation} "
                  f"{mut['corrected']}) and {need_r:.1f} (2x random {rnd['corrected']}); "
                  f"best arm {best['emitter']} {best['corrected']}; ceiling {med} "
                  f"({'above' if max(need_m, need_r) > med else 'within'} it)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
