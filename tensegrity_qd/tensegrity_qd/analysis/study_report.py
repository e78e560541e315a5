"""`repeatability_report` command: the repeatability study's report, from records or bags.

    repeatability_report EXPERIMENT_DIR [--out DIR] [--from-records] [--bins 12x12x6,...]
                         [--target 0.5]

Takes the OK trials of phase ``repeat`` (from every trial bag under EXPERIMENT_DIR/bags, or with
``--from-records`` from the planner's checkpoint), groups them by (parameter set, trial length)
and writes to EXPERIMENT_DIR/repeatability (or --out):

* ``repeatability.md``: per-length summary, per set and length spread of dX, dY (sample std)
  and dPsi (circular std), same-bin probability per candidate grid and length (measured, and
  predicted from the spreads), and the recommendation;
* ``spreads.csv``, ``same_bin.csv``, ``recommendation.json``;
* ``repeatability.png``: spreads versus trial length, and same-bin probability versus bin size.

The recommendation is :func:`tensegrity_qd.analysis.repeatability.study`'s rule: the finest candidate
grid whose *monotone* same-bin value (the lower confidence bound of the measured probability
and the prediction from the spreads, the smaller of the two, over this grid and every coarser
one) reaches ``target`` at some length, with the length where it is highest (ties: the
shorter trial); a study smaller than the paper's (5 sets x 10 repeats per length) is flagged.

*Predicted* probability: for Gaussian repeat noise of std ``s`` per axis and a bin of width
``w`` at a random offset, two repeats share the bin along that axis with probability
``E[max(0, 1 - |D|/w)]``, ``D ~ N(0, 2 s^2)``, i.e. ``erf(a) - (1 - exp(-a^2)) / (a sqrt(pi))``
with ``a = w / (2 s)``; the three axes multiply. It shows how the measured spreads imply the
measured probabilities (the measured value also depends on where the means fall on the grid).
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_qd.analysis.repeatability import (
    PAPER_MIN_REPEATS,
    PAPER_MIN_SETS,
    RepeatOutcome,
    SpreadRow,
    StudyResult,
    study,
)
from tensegrity_qd.core import (
    PHASE_REPEAT,
    STATUS_OK,
    GridSpec,
    RepeatabilityConfig,
    TrialRecordData,
)

RecordLike = TrialRecordData | Mapping[str, Any]
Bins = tuple[int, int, int]
DEFAULT_CANDIDATES: tuple[Bins, ...] = tuple(
    (n, n, max(1, n // 2)) for n in (4, 6, 8, 12, 16, 24, 36)
)
DEFAULT_TARGET = 0.5
STILL_M, STILL_RAD = 0.005, math.radians(1.0)  # a repeat this small: the robot did not move


@dataclass(frozen=True)
class LengthSummary:
    """Spreads of every set at one trial length (m, m, rad)."""

    duration: float
    sets: int
    repeats: int  # OK repeats in all
    mean_std_dx: float
    mean_std_dy: float
    mean_std_dpsi: float
    max_std_dx: float
    max_std_dy: float
    max_std_dpsi: float
    mean_distance: float  # mean |(dX, dY)| of the set means: how far the robot went


@dataclass(frozen=True)
class StudyReport:
    """Everything the report shows."""

    result: StudyResult
    lengths: list[LengthSummary]
    predicted: dict[tuple[float, Bins], float]
    base: GridSpec
    trials_ok: int
    trials_other: int  # failed, aborted or skipped attempts (not analysed)
    dropped: list[tuple[tuple[int, int, int], float, int]]  # groups with < 2 OK repeats
    still: int = 0  # analysed repeats with |dX|, |dY| < 5 mm and |dPsi| < 1 deg


@dataclass(frozen=True)
class StudyPaths:
    """Files written by :func:`write_study_report`."""

    markdown: Path
    spreads_csv: Path
    same_bin_csv: Path
    recommendation: Path
    figure: Path


def parse_bins(text: str) -> tuple[Bins, ...]:
    """``"12x12x6,24x24x12"`` -> ((12, 12, 6), (24, 24, 12)); ValueError names a bad item."""
    out: list[Bins] = []
    for item in text.split(","):
        parts = item.strip().lower().split("x")
        try:
            b = tuple(int(v) for v in parts)
        except ValueError:
            b = ()
        if len(b) != 3 or any(v < 1 for v in b):
            raise ValueError(f"bad grid {item!r}: expected NXxNYxNPSI with positive integers")
        out.append((b[0], b[1], b[2]))
    if not out:
        raise ValueError("no candidate grid given")
    return tuple(out)


def repeat_outcomes(
    records: Iterable[RecordLike],
) -> tuple[list[RepeatOutcome], int, int]:
    """OK outcomes of phase ``repeat``; also the counts of OK and of other attempts."""
    outs: list[RepeatOutcome] = []
    other = 0
    for r in (TrialRecordData.coerce(r) for r in records):
        if r.phase != PHASE_REPEAT:
            continue
        if r.status != STATUS_OK:
            other += 1
            continue
        outs.append(RepeatOutcome(r.parameters, float(r.duration), r.dx, r.dy, r.dpsi))
    return outs, len(outs), other


def analyse(
    records: Iterable[RecordLike],
    base: GridSpec = GridSpec(),  # noqa: B008 - frozen dataclass
    candidate_bins: Sequence[Bins] = DEFAULT_CANDIDATES,
    target: float = DEFAULT_TARGET,
) -> StudyReport:
    """Spreads, same-bin probabilities (measured and predicted) and the recommendation."""
    outs, n_ok, n_other = repeat_outcomes(records)
    groups: dict[tuple[tuple[int, int, int], float], list[RepeatOutcome]] = defaultdict(list)
    for o in outs:
        groups[(o.parameters, o.duration)].append(o)
    dropped = [(p, d, len(g)) for (p, d), g in sorted(groups.items()) if len(g) < 2]
    kept = [o for (p, d), g in groups.items() if len(g) >= 2 for o in g]
    if not kept:
        raise ValueError(
            f"repeatability report: no (set, length) with at least 2 OK repeats "
            f"({n_ok} OK trials of phase {PHASE_REPEAT!r}, {n_other} other)"
        )
    result = study(kept, candidate_bins, base, target)
    by_length: dict[float, list[SpreadRow]] = defaultdict(list)
    for row in result.spreads:
        by_length[row.duration].append(row)
    lengths = []
    for d, rows in sorted(by_length.items()):
        sx = [r.std_dx for r in rows]
        sy = [r.std_dy for r in rows]
        sa = [r.std_dpsi for r in rows]
        lengths.append(
            LengthSummary(
                duration=d,
                sets=len(rows),
                repeats=sum(r.n for r in rows),
                mean_std_dx=float(np.mean(sx)),
                mean_std_dy=float(np.mean(sy)),
                mean_std_dpsi=float(np.mean(sa)),
                max_std_dx=float(np.max(sx)),
                max_std_dy=float(np.max(sy)),
                max_std_dpsi=float(np.max(sa)),
                mean_distance=float(np.mean([math.hypot(r.mean_dx, r.mean_dy) for r in rows])),
            )
        )
    predicted = dict(result.predicted)
    still = sum(
        1 for o in kept if abs(o.dx) < STILL_M and abs(o.dy) < STILL_M and abs(o.dpsi) < STILL_RAD
    )
    return StudyReport(result, lengths, predicted, base, n_ok, n_other, dropped, still)


def _grid_label(b: Bins, base: GridSpec) -> str:
    wx = 100 * (base.upper[0] - base.lower[0]) / b[0]
    wy = 100 * (base.upper[1] - base.lower[1]) / b[1]
    wp = math.degrees(base.upper[2] - base.lower[2]) / b[2]
    return f"{b[0]}x{b[1]}x{b[2]} ({wx:.3g} cm, {wy:.3g} cm, {wp:.3g} deg)"


def _sorted_grids(rep: StudyReport) -> list[Bins]:
    return sorted({b for _, b in rep.result.same_bin}, key=lambda b: b[0] * b[1] * b[2])


def recommendation_text(rep: StudyReport) -> str:
    """One sentence: the recommended grid and trial length, and why."""
    res = rep.result
    b, d = res.recommended_bins, res.recommended_duration
    p = res.same_bin[(d, b)]
    if res.meets_target:
        return (
            f"Recommended: {_grid_label(b, rep.base)} bins with {d:g} s trials: the finest "
            f"candidate grid whose same-bin probability reaches the target {res.target:.2f} "
            f"with {res.confidence:.0%} confidence, it and every coarser grid (measured {p:.2f}, "
            f"lower bound {res.lower_bound[(d, b)]:.2f}, predicted from the spreads "
            f"{rep.predicted[(d, b)]:.2f}, monotone {res.monotone[(d, b)]:.2f})."
        ) + _power_note(res)
    return (
        f"Recommended: {_grid_label(b, rep.base)} bins with {d:g} s trials, but NO candidate "
        f"reaches the target {res.target:.2f} with {res.confidence:.0%} confidence (its "
        f"measured {p:.2f}, monotone {res.monotone[(d, b)]:.2f}): add coarser candidates, more "
        "repeats, or reduce the noise."
    ) + _power_note(res)


def _power_note(res: StudyResult) -> str:
    if not res.underpowered:
        return ""
    return (
        f" Underpowered: {min(res.sets.values())} set(s) x {res.min_repeats} repeat(s) per "
        f"length, fewer than the paper's {PAPER_MIN_SETS} x {PAPER_MIN_REPEATS}: the "
        "recommendation rests on wide bounds."
    )


def study_report_markdown(rep: StudyReport) -> str:
    """The whole report as Markdown."""
    res = rep.result
    lines = [
        "# Repeatability study",
        "",
        f"{rep.trials_ok} OK repeats analysed ({rep.trials_other} failed/aborted/skipped "
        f"attempts not analysed); {len({r.parameters for r in res.spreads})} parameter sets, "
        f"lengths {', '.join(f'{s.duration:g} s' for s in rep.lengths)}.",
    ]
    if rep.still:
        lines.append(
            f"{rep.still} analysed repeats barely moved (|dX|, |dY| < 5 mm, |dPsi| < 1 deg): "
            "check the motors and tracking of those trials, they dominate the spreads."
        )
    if rep.dropped:
        lines.append(
            "Left out (fewer than 2 OK repeats): "
            + ", ".join(f"{list(p)} at {d:g} s ({n})" for p, d, n in rep.dropped)
            + "."
        )
    lines += [
        "",
        "## Spread per trial length (mean over sets / worst set)",
        "",
        "| length (s) | sets | repeats | std dX (cm) | std dY (cm) | std dPsi (deg) "
        "| mean distance (cm) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in rep.lengths:
        lines.append(
            f"| {s.duration:g} | {s.sets} | {s.repeats} | {100 * s.mean_std_dx:.2f} / "
            f"{100 * s.max_std_dx:.2f} | {100 * s.mean_std_dy:.2f} / {100 * s.max_std_dy:.2f} "
            f"| {math.degrees(s.mean_std_dpsi):.1f} / {math.degrees(s.max_std_dpsi):.1f} "
            f"| {100 * s.mean_distance:.1f} |"
        )
    lines += [
        "",
        "## Spread per parameter set and length",
        "",
        "| parameters | length (s) | n | mean dX (cm) | mean dY (cm) | mean dPsi (deg) "
        "| std dX (cm) | std dY (cm) | std dPsi (deg) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res.spreads:
        lines.append(
            f"| {list(r.parameters)} | {r.duration:g} | {r.n} | {100 * r.mean_dx:.1f} "
            f"| {100 * r.mean_dy:.1f} | {math.degrees(r.mean_dpsi):.1f} | {100 * r.std_dx:.2f} "
            f"| {100 * r.std_dy:.2f} | {math.degrees(r.std_dpsi):.1f} |"
        )
    durations = [s.duration for s in rep.lengths]
    lines += [
        "",
        "## Probability that a repeat lands in the same bin "
        "(measured / lower bound / predicted / monotone, the value the rule uses)",
        "",
        "| grid (bin size) | " + " | ".join(f"{d:g} s" for d in durations) + " |",
        "|---|" + "---:|" * len(durations),
    ]
    for b in _sorted_grids(rep):
        cells = " | ".join(
            f"{res.same_bin[(d, b)]:.2f} / {res.lower_bound[(d, b)]:.2f} / "
            f"{rep.predicted[(d, b)]:.2f} / {res.monotone[(d, b)]:.2f}"
            for d in durations
        )
        lines.append(f"| {_grid_label(b, rep.base)} | {cells} |")
    lines += ["", recommendation_text(rep)]
    return "\n".join(lines) + "\n"


def write_spreads_csv(rep: StudyReport, path: Path) -> Path:
    """Per set and length: n, means and spreads (m, rad)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["f1", "f2", "f3", "duration_s", "n", "mean_dx_m", "mean_dy_m",
                    "mean_dpsi_rad", "std_dx_m", "std_dy_m", "std_dpsi_rad"])  # fmt: skip
        for r in rep.result.spreads:
            w.writerow([*r.parameters, f"{r.duration:g}", r.n, f"{r.mean_dx:.6f}",
                        f"{r.mean_dy:.6f}", f"{r.mean_dpsi:.6f}", f"{r.std_dx:.6f}",
                        f"{r.std_dy:.6f}", f"{r.std_dpsi:.6f}"])  # fmt: skip
    return path


def write_same_bin_csv(rep: StudyReport, path: Path) -> Path:
    """Per candidate grid and length: bin widths, measured and predicted probability."""
    res = rep.result
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["bins_x", "bins_y", "bins_psi", "width_x_m", "width_y_m", "width_psi_rad",
                    "duration_s", "same_bin_measured", "same_bin_predicted", "recommended",
                    "same_bin_lower_bound", "same_bin_monotone"])  # fmt: skip
        for b in _sorted_grids(rep):
            widths = [(hi - lo) / n for lo, hi, n in zip(rep.base.lower, rep.base.upper, b,
                                                         strict=True)]  # fmt: skip
            for s in rep.lengths:
                d = s.duration
                chosen = b == res.recommended_bins and d == res.recommended_duration
                w.writerow([*b, *(f"{v:.6f}" for v in widths), f"{d:g}",
                            f"{res.same_bin[(d, b)]:.4f}", f"{rep.predicted[(d, b)]:.4f}",
                            int(chosen), f"{res.lower_bound[(d, b)]:.4f}",
                            f"{res.monotone[(d, b)]:.4f}"])  # fmt: skip
    return path


def read_csv(path: Path) -> list[dict[str, str]]:
    """Rows of a CSV written here."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def recommendation_dict(rep: StudyReport) -> dict[str, Any]:
    """JSON-ready recommendation."""
    res = rep.result
    b = res.recommended_bins
    return {
        "bins": list(b),
        "bin_size": [
            (hi - lo) / n for lo, hi, n in zip(rep.base.lower, rep.base.upper, b, strict=True)
        ],
        "duration": res.recommended_duration,
        "same_bin_probability": res.same_bin[(res.recommended_duration, b)],
        "predicted_same_bin_probability": rep.predicted[(res.recommended_duration, b)],
        "lower_bound": res.lower_bound[(res.recommended_duration, b)],
        "monotone_bound": res.monotone[(res.recommended_duration, b)],
        "confidence": res.confidence,
        "underpowered": res.underpowered,
        "target": res.target,
        "meets_target": res.meets_target,
        "text": recommendation_text(rep),
    }


def plot_study(rep: StudyReport, path: Path) -> Path:
    """Spreads versus length (per set and mean) and same-bin probability versus bin size."""
    from matplotlib.figure import Figure

    res = rep.result
    fig = Figure(figsize=(14.0, 4.4), layout="constrained")
    ax_xy, ax_psi, ax_p = fig.subplots(1, 3)
    durations = [s.duration for s in rep.lengths]
    for r in res.spreads:
        ax_xy.plot(r.duration, 100 * r.std_dx, "o", color="tab:blue", alpha=0.35, ms=4)
        ax_xy.plot(r.duration, 100 * r.std_dy, "s", color="tab:orange", alpha=0.35, ms=4)
        ax_psi.plot(r.duration, math.degrees(r.std_dpsi), "o", color="tab:green", alpha=0.35,
                    ms=4)  # fmt: skip
    ax_xy.plot(durations, [100 * s.mean_std_dx for s in rep.lengths], "-o", color="tab:blue",
               label="std dX (mean over sets)")  # fmt: skip
    ax_xy.plot(durations, [100 * s.mean_std_dy for s in rep.lengths], "-s", color="tab:orange",
               label="std dY (mean over sets)")  # fmt: skip
    ax_psi.plot(durations, [math.degrees(s.mean_std_dpsi) for s in rep.lengths], "-o",
                color="tab:green", label="circular std dPsi (mean over sets)")  # fmt: skip
    for ax, unit in ((ax_xy, "cm"), (ax_psi, "deg")):
        ax.set_xlabel("trial length (s)")
        ax.set_ylabel(f"spread between repeats ({unit})")
        ax.set_xticks(durations)
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=8)
    ax_xy.set_title("position spread per set (dots) and mean")
    ax_psi.set_title("yaw spread per set (dots) and mean")
    grids = _sorted_grids(rep)
    widths = [100 * (rep.base.upper[0] - rep.base.lower[0]) / b[0] for b in grids]
    for k, d in enumerate(durations):
        colour = f"C{k}"
        ax_p.plot(widths, [res.same_bin[(d, b)] for b in grids], "-o", color=colour,
                  label=f"{d:g} s measured")  # fmt: skip
        ax_p.plot(widths, [rep.predicted[(d, b)] for b in grids], "--", color=colour,
                  alpha=0.6, label=f"{d:g} s predicted")  # fmt: skip
    ax_p.axhline(res.target, color="grey", lw=1, ls=":", label=f"target {res.target:.2f}")
    b, d = res.recommended_bins, res.recommended_duration
    ax_p.plot(100 * (rep.base.upper[0] - rep.base.lower[0]) / b[0], res.same_bin[(d, b)], "*",
              ms=16, color="red", label=f"recommended {b[0]}x{b[1]}x{b[2]}, {d:g} s")  # fmt: skip
    ax_p.set_xscale("log")
    ax_p.set_xticks(widths)
    ax_p.set_xticklabels([f"{w:.3g}\n{g[0]}x{g[1]}x{g[2]}" for w, g in zip(widths, grids,
                                                                            strict=True)],
                         fontsize=7)  # fmt: skip
    ax_p.minorticks_off()
    ax_p.set_xlabel("dX bin size (cm) and grid")
    ax_p.set_ylabel("P(repeat lands in the same bin)")
    ax_p.set_ylim(0, 1.02)
    ax_p.set_title("same-bin probability vs bin size")
    ax_p.legend(fontsize=7)
    fig.suptitle(f"Repeatability: {len({r.parameters for r in res.spreads})} sets, "
                 f"{rep.trials_ok} repeats")  # fmt: skip
    fig.savefig(path, dpi=90)
    return path


def write_study_report(
    records: Iterable[RecordLike],
    out: Path,
    base: GridSpec = GridSpec(),  # noqa: B008 - frozen dataclass
    candidate_bins: Sequence[Bins] = DEFAULT_CANDIDATES,
    target: float = DEFAULT_TARGET,
) -> tuple[StudyReport, StudyPaths]:
    """Analyse and write every file of the report to ``out``."""
    rep = analyse(records, base, candidate_bins, target)
    out.mkdir(parents=True, exist_ok=True)
    paths = StudyPaths(
        markdown=out / "repeatability.md",
        spreads_csv=out / "spreads.csv",
        same_bin_csv=out / "same_bin.csv",
        recommendation=out / "recommendation.json",
        figure=out / "repeatability.png",
    )
    paths.markdown.write_text(study_report_markdown(rep))
    write_spreads_csv(rep, paths.spreads_csv)
    write_same_bin_csv(rep, paths.same_bin_csv)
    paths.recommendation.write_text(json.dumps(recommendation_dict(rep), indent=1) + "\n")
    plot_study(rep, paths.figure)
    return rep, paths


def log_study_report(
    records: Iterable[RecordLike], out: Path, config: RepeatabilityConfig, logger: Any
) -> None:
    """Planner hook at the end of a study: write the report, log the summary; never raises."""
    try:
        rep, paths = write_study_report(records, out, config.grid)
        summary = study_report_markdown(rep).split("## Spread per parameter set")[0]
        logger.info("repeatability study\n" + summary + recommendation_text(rep))
        logger.info(f"report written: {paths.markdown.parent}")
    except Exception as exc:
        logger.error(f"repeatability report failed: {type(exc).__name__}: {exc}")
