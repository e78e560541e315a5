"""Per-seed figures of `study` folders: the noise-aware MAP-Elites goals of issue 25, seed by seed.

    python tests/benchmarks/uqd_seeds.py OUT [OUT ...] [--mutation gaussian] [--markdown]

Reads what `study OUT ...` wrote (nothing is run; the figures are `study`'s own `summarise`, so
they agree with OUT/study.md) and prints, per grid, protocol, arm and seed: the reachable bins
(the ceiling: every bin any trial of that seed, or of any seed, reached, the random pool
included), the raw bins at 500 trials (``N @T`` at the T trials an unfinished arm reached), the
corrected bins (every elite re-run k times, kept where its median lands), the corrected ratios to
the paper's mutation and to random on the same seed, the share of elites reproducing their bin,
and the spread across seeds; then the issue's goals, arm by arm:
corrected >= 1.5x mutation and >= 2x random, >= 70 % reproducing, random's 500-trial coverage in
<= 250 trials, >= 80 % of the reachable bins.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_qd.cli.study import RANDOM, StudySettings, summarise

GOAL_MUTATION, GOAL_RANDOM, GOAL_REPRO, GOAL_TRIALS, GOAL_REACH = 1.5, 2.0, 0.70, 250, 0.80


def _ratio(a: float | None, b: float | None) -> float:
    return a / b if a is not None and b else math.nan


def spread(vals: list[float]) -> str:
    """mean (min-max, sd) over the finite values; "—" for none."""
    v = [x for x in vals if x is not None and math.isfinite(x)]
    if not v:
        return "—"
    if len(v) == 1:
        return f"{v[0]:.2f}"
    return f"{np.mean(v):.2f} ({min(v):.2f}-{max(v):.2f}, sd {np.std(v, ddof=1):.2f})"


def seed_table(out: Path, mutation: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(study-wide facts, one row per protocol, arm and seed) of a study folder."""
    settings = StudySettings.from_mapping(json.loads((out / "study.json").read_text())["settings"])
    rows, facts = summarise(out, settings)
    facts = {**facts, "grid": "x".join(map(str, settings.grid.bins)), "cells": settings.grid.cells,
             "robot": settings.robot, "world": settings.world}  # fmt: skip
    by_arm = {(r["protocol"], r["emitter"]): r["by_seed"] for r in rows}
    table = []
    for r in rows:
        mut = by_arm.get((r["protocol"], mutation), {})
        rnd = by_arm.get((r["protocol"], RANDOM), {})
        for seed, s in sorted(r["by_seed"].items()):
            raw = s["bins@500"] if s["bins@500"] is not None else s["bins_final"]
            corr = s.get("corrected_bins")
            table.append({
                "protocol": r["protocol"], "emitter": r["emitter"], "seed": seed,
                "trials": s["trials"], "partial": s["partial"],
                "reachable_seed": facts["reachable_by_seed"][seed],
                "reachable": facts["reachable_bins"], "raw": raw,
                "raw_share": raw / max(facts["reachable_bins"], 1),
                "to_random": s.get("trials_to_random_final", math.nan),
                "corrected": corr,
                "vs_mutation": _ratio(corr, mut.get(seed, {}).get("corrected_bins")),
                "vs_random": _ratio(corr, rnd.get(seed, {}).get("corrected_bins")),
                "repro": s.get("reproduce_share", math.nan),
                "checked": s.get("checked"), "reported": s.get("reported"), "k": s.get("k"),
            })  # fmt: skip
    return facts, table


def _cell(v: Any, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, fmt)


def print_study(out: Path, mutation: str, markdown: bool) -> None:
    """The per-seed table, the spread across seeds and the goals of one study folder."""
    facts, table = seed_table(out, mutation)
    print(f"\n## {out}: grid {facts['grid']} ({facts['cells']} bins), {facts['world']} world, "
          f"robot {facts['robot']}")  # fmt: skip
    print(f"reachable bins (ceiling): {facts['reachable_bins']} over all seeds "
          f"(random pool {facts['union_trials']} trials: {facts['union_bins']} bins); per seed "
          + ", ".join(f"{s}: {n}" for s, n in facts["reachable_by_seed"].items()))  # fmt: skip
    head = ["protocol", "emitter", "seed", "reachable (seed)", "raw bins @500", "% of reachable",
            "trials to random's final", "corrected bins", "corrected / mutation",
            "corrected / random", "% reproducing", "elites re-run"]  # fmt: skip
    lines = []
    for t in table:
        rerun = f"{t['checked']}/{t['reported']} (k={t['k']})" if t["checked"] is not None else "—"
        lines.append([t["protocol"], t["emitter"], str(t["seed"]) + (" (unfinished)" if t["partial"] else ""),
                      str(t["reachable_seed"]), str(t["raw"]) + (f" @{t['trials']}" if t["partial"] else ""), _cell(100 * t["raw_share"], ".0f"),
                      _cell(t["to_random"], ".0f"), _cell(t["corrected"], ".0f"),
                      _cell(t["vs_mutation"], ".2f"), _cell(t["vs_random"], ".2f"),
                      _cell(100 * t["repro"], ".0f"), rerun])  # fmt: skip
    if markdown:
        print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
        for row in lines:
            print("| " + " | ".join(row) + " |")
    else:
        widths = (
            [max(len(h), *(len(r[i]) for r in lines)) for i, h in enumerate(head)] if lines else []
        )
        print("  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True)))
        for row in lines:
            print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))
    arms = sorted({(t["protocol"], t["emitter"]) for t in table})
    print("\nspread across the finished seeds: mean (min-max, sd)")
    for key in arms:
        mine = [t for t in table if (t["protocol"], t["emitter"]) == key and not t["partial"]]
        print(f"  {key[1]:<26} raw {spread([t['raw'] for t in mine])}; corrected "
              f"{spread([t['corrected'] for t in mine])}; / mutation "
              f"{spread([t['vs_mutation'] for t in mine])}; / random "
              f"{spread([t['vs_random'] for t in mine])}; reproducing "
              f"{spread([t['repro'] for t in mine])}")  # fmt: skip
    print("\ngoals (issue 25), per arm: seeds meeting it / finished seeds measured")
    for protocol, emitter in arms:
        if emitter in (RANDOM, mutation):
            continue
        mine = [t for t in table if (t["protocol"], t["emitter"]) == (protocol, emitter)]

        def met(key: str, ok: Any, rows: list[dict[str, Any]] = mine) -> str:
            # finished arms only: an unfinished arm's figures are at the length it reached
            vals = [t[key] for t in rows if not t["partial"] and t[key] is not None and math.isfinite(t[key])]  # fmt: skip
            return f"{sum(1 for v in vals if ok(v))}/{len(vals)}"

        print(f"  {emitter}: corrected >= {GOAL_MUTATION}x mutation {met('vs_mutation', lambda v: v >= GOAL_MUTATION)}, "
              f">= {GOAL_RANDOM:g}x random {met('vs_random', lambda v: v >= GOAL_RANDOM)}, "
              f">= {GOAL_REPRO:.0%} reproducing {met('repro', lambda v: v >= GOAL_REPRO)}, "
              f"random's final in <= {GOAL_TRIALS} trials {met('to_random', lambda v: v <= GOAL_TRIALS)}, "
              f">= {GOAL_REACH:.0%} of reachable (raw) {met('raw_share', lambda v: v >= GOAL_REACH)}")  # fmt: skip
    if any(t["corrected"] is not None for t in table if t["emitter"] == mutation):
        mut_mean = float(np.mean([t["corrected"] for t in table if t["emitter"] == mutation and t["corrected"] is not None]))  # fmt: skip
        need = GOAL_MUTATION * mut_mean
        print(f"  ceiling: {GOAL_MUTATION}x mutation's corrected bins ({mut_mean:.1f}) = {need:.1f} bins "
              f"against {facts['reachable_bins']} reachable (any trial, lucky noise included): "
              + ("within reach" if need <= facts["reachable_bins"] else "beyond every bin any trial reached"))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("out", type=Path, nargs="+", help="study folders (study OUT ...)")
    p.add_argument(
        "--mutation", default="gaussian", help="the paper's mutation arm (default gaussian)"
    )
    p.add_argument("--markdown", action="store_true", help="the per-seed table as Markdown")
    args = p.parse_args(argv)
    for out in args.out:
        if not (out / "study.json").exists():
            print(f"uqd_seeds: {out} holds no study (no study.json)", file=sys.stderr)
            return 2
        print_study(out, args.mutation, args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
