"""`rebuild` command (ROS-free): re-analyse an experiment from its bags alone.

    rebuild EXPERIMENT --out DIR [--bins NX NY NPSI] [--lower X Y PSI] [--upper X Y PSI]
            [--fitness-mode sum|mean] [--fitness-norm X Y PSI] [--yaw-reference NAME|fitted]
            [--bodies B ...] [--min-tracking-quality Q] [--recompute] [--no-figures] [--force]

Units on the command line are the paper's: millimetres and degrees.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from tensegrity_qd.core import DEFAULT_BODIES, FITNESS_MODES, GridSpec

REBUILD_DESCRIPTION = (
    "Rebuild the archive(s), trial records and the whole report (Table I, Fig. 5, Fig. 6, "
    "coverage) of an experiment from its bags alone, into a NEW folder, optionally on another "
    "grid or fitness, or with behaviors recomputed from the recorded /mocap/rigid_bodies "
    "(another yaw reference or tracking threshold). The experiment folder is never written."
)
def _triple_mm_deg(values: Sequence[float] | None) -> tuple[float, float, float] | None:
    if values is None:
        return None
    x, y, psi = values
    return (x * 1e-3, y * 1e-3, math.radians(psi))


def grid_from_args(args: argparse.Namespace, base: GridSpec) -> GridSpec | None:
    """The rebuild grid: `base` with the flags given applied (None when no grid flag)."""
    given = [args.bins, args.lower, args.upper, args.fitness_mode, args.fitness_norm]
    if all(v is None for v in given):
        return None
    lower = _triple_mm_deg(args.lower) or base.lower
    upper = _triple_mm_deg(args.upper) or base.upper
    return GridSpec(
        bins=tuple(args.bins) if args.bins is not None else base.bins,  # type: ignore[arg-type]
        lower=lower,
        upper=upper,
        fitness_mode=args.fitness_mode or base.fitness_mode,
        fitness_norm=_triple_mm_deg(args.fitness_norm) or base.fitness_norm,
    )


def rebuild_parser() -> argparse.ArgumentParser:
    """Flags of `rebuild`."""
    p = argparse.ArgumentParser(prog="rebuild", description=REBUILD_DESCRIPTION)
    p.add_argument("experiment", type=Path, help="experiment folder (holds bags/, config.json)")
    p.add_argument("--out", type=Path, required=True, help="NEW output folder (outside EXPERIMENT)")
    g = p.add_argument_group("grid and fitness (default: the experiment's)")
    g.add_argument("--bins", type=int, nargs=3, metavar=("NX", "NY", "NPSI"),
                   help="bin counts, e.g. 6 6 3")  # fmt: skip
    g.add_argument("--lower", type=float, nargs=3, metavar=("X_MM", "Y_MM", "PSI_DEG"),
                   help="lower grid bounds, mm mm deg (paper: -360 -360 -180)")  # fmt: skip
    g.add_argument("--upper", type=float, nargs=3, metavar=("X_MM", "Y_MM", "PSI_DEG"),
                   help="upper grid bounds, mm mm deg (paper: 360 360 180)")  # fmt: skip
    g.add_argument("--fitness-mode", choices=FITNESS_MODES,
                   help="sum (0..3, default) or mean (0..1) of the normalised terms")  # fmt: skip
    g.add_argument("--fitness-norm", type=float, nargs=3, metavar=("X_MM", "Y_MM", "PSI_DEG"),
                   help="per-term fitness normalisers (default: the largest grid bounds)")  # fmt: skip
    b = p.add_argument_group("behaviors (default: as recorded)")
    b.add_argument("--yaw-reference", help="recompute with this yaw reference: a body or 'fitted'")
    b.add_argument("--bodies", nargs="+", default=list(DEFAULT_BODIES),
                   help="tracked bodies (default strut_1 strut_2 strut_3)")  # fmt: skip
    b.add_argument("--min-tracking-quality", type=float,
                   help="recompute with this tracking threshold 0..1 (default 0.9)")  # fmt: skip
    b.add_argument("--recompute", action="store_true",
                   help="recompute behaviors from the bags with the original settings")  # fmt: skip
    p.add_argument("--no-figures", action="store_true", help="tables and elite lists only")
    p.add_argument("--force", action="store_true", help="replace an earlier rebuild in --out")
    return p


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of `rebuild`."""
    from tensegrity_qd.analysis import (
        RebuildError,
        read_experiment_config,
        rebuild_experiment,
        table_markdown,
        table_one,
    )

    args = rebuild_parser().parse_args(argv)
    try:
        frozen = read_experiment_config(args.experiment)
        cfg = frozen.get("config", {})
        base = GridSpec.from_mapping(cfg["grid"]) if "grid" in cfg else GridSpec()
        spec = grid_from_args(args, base)
        result = rebuild_experiment(
            args.experiment, args.out, spec, args.yaw_reference, tuple(args.bodies),
            args.min_tracking_quality, args.recompute, not args.no_figures, args.force,
        )  # fmt: skip
    except (RebuildError, ValueError, OSError) as exc:
        print(f"rebuild: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    for problem in result.problems:
        print(f"rebuild: skipped {problem}", file=sys.stderr)
    s = result.spec
    print(
        f"rebuild of {result.source} ({result.protocol}, {len(result.records)} trials) on grid "
        f"{'x'.join(map(str, s.bins))} = {s.cells} bins, dX {1e3 * s.lower[0]:.0f}..{1e3 * s.upper[0]:.0f}"
        f" mm, dY {1e3 * s.lower[1]:.0f}..{1e3 * s.upper[1]:.0f} mm, dPsi "
        f"{math.degrees(s.lower[2]):.0f}..{math.degrees(s.upper[2]):.0f} deg, fitness "
        f"{s.fitness_mode}"
    )
    if result.yaw_reference is not None:
        moved = [c for c in result.recomputed if c.old != c.new]
        changed = [c for c in result.recomputed if c.old_status != c.new_status]
        worst = max(
            (max(abs(a - b) for a, b in zip(c.old[:2], c.new[:2], strict=True))
             for c in result.recomputed), default=0.0,
        )  # fmt: skip
        print(
            f"behaviors recomputed (yaw reference {result.yaw_reference}): "
            f"{len(result.recomputed)} trials, {len(moved)} changed (largest |d dX|,|d dY| "
            f"{1e3 * worst:.2f} mm), {len(changed)} changed status"
        )
    for arm, archive in result.archives.items():
        print(f"  {arm}: {len(archive['elites'])} elites")
    print(table_markdown(table_one(result.records, result.spec, result.protocol)))
    print(f"written to {result.out}:")
    for path in result.report_files:
        print(f"  {path}")
