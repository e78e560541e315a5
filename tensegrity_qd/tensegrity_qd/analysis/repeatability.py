"""Repeatability study (paper section III), ROS-free analysis.

Input: repeated outcomes of chosen parameter sets at several trial lengths (paper: 15 sets x
30 runs, 10 each at 5, 10 and 15 s). Output per (set, length): the spread of dX, dY (sample
standard deviation) and dPsi (circular standard deviation); per (length, candidate grid): the
probability that two repeats of the same set land in the same bin (fraction of same-bin
pairs, averaged over sets); and a recommendation.

Recommendation rule: among all (length, grid) candidates whose same-bin probability is at
least ``target``, take the grid with the most cells (finest resolution the noise allows);
ties go to the higher probability, then to the shorter trial. If none reaches the target,
the candidate with the highest probability is recommended and ``meets_target`` is False.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from tensegrity_qd.core import Archive, GridSpec


@dataclass(frozen=True)
class RepeatOutcome:
    """One repeat: parameters, trial length (s) and measured behavior (m, m, rad)."""

    parameters: tuple[int, int, int]
    duration: float
    dx: float
    dy: float
    dpsi: float


@dataclass(frozen=True)
class SpreadRow:
    """Spread of one parameter set at one trial length."""

    n: int  # repeats
    parameters: tuple[int, int, int]
    duration: float
    mean_dx: float
    mean_dy: float
    mean_dpsi: float  # circular mean
    std_dx: float
    std_dy: float
    std_dpsi: float  # circular standard deviation


@dataclass(frozen=True)
class StudyResult:
    """Spreads, same-bin probabilities and the recommendation."""

    spreads: list[SpreadRow]
    same_bin: dict[tuple[float, tuple[int, int, int]], float]  # (duration, bins) -> probability
    recommended_bins: tuple[int, int, int]
    recommended_duration: float
    meets_target: bool
    target: float


def _groups(
    outcomes: Iterable[RepeatOutcome],
) -> dict[tuple[tuple[int, int, int], float], list[RepeatOutcome]]:
    g: dict[tuple[tuple[int, int, int], float], list[RepeatOutcome]] = defaultdict(list)
    for o in outcomes:
        p = (int(o.parameters[0]), int(o.parameters[1]), int(o.parameters[2]))
        g[(p, float(o.duration))].append(o)
    return dict(g)


def circular_std(angles: Sequence[float] | np.ndarray) -> float:
    """Circular standard deviation sqrt(-2 ln R) of angles in radians."""
    a = np.asarray(angles, dtype=np.float64)
    r = float(np.hypot(np.cos(a).mean(), np.sin(a).mean()))
    return math.sqrt(max(0.0, -2.0 * math.log(max(r, 1e-300))))


def spreads(outcomes: Iterable[RepeatOutcome]) -> list[SpreadRow]:
    """Spread per (parameter set, trial length), sorted by parameters then length."""
    rows = []
    for (p, d), os_ in sorted(_groups(outcomes).items()):
        x = np.array([o.dx for o in os_])
        y = np.array([o.dy for o in os_])
        a = np.array([o.dpsi for o in os_])
        ddof = 1 if len(os_) > 1 else 0
        rows.append(
            SpreadRow(
                parameters=p,
                duration=d,
                n=len(os_),
                mean_dx=float(x.mean()),
                mean_dy=float(y.mean()),
                mean_dpsi=math.atan2(float(np.sin(a).mean()), float(np.cos(a).mean())),
                std_dx=float(x.std(ddof=ddof)),
                std_dy=float(y.std(ddof=ddof)),
                std_dpsi=circular_std(a),
            )
        )
    return rows


def same_bin_probability(repeats: Sequence[RepeatOutcome], archive: Archive) -> float:
    """Fraction of pairs of repeats that fall in the same bin of ``archive``'s grid."""
    if len(repeats) < 2:
        raise ValueError("same-bin probability needs at least 2 repeats")
    bins = [archive.index(o.dx, o.dy, o.dpsi)[0] for o in repeats]
    n = len(bins)
    same = sum(1 for i in range(n) for j in range(i + 1, n) if bins[i] == bins[j])
    return same / (n * (n - 1) / 2)


def study(
    outcomes: Iterable[RepeatOutcome],
    candidate_bins: Sequence[tuple[int, int, int]] = (
        (6, 6, 3),
        (12, 12, 6),
        (18, 18, 9),
        (24, 24, 12),
    ),
    base: GridSpec = GridSpec(),  # noqa: B008 - frozen dataclass
    target: float = 0.5,
) -> StudyResult:
    """Run the analysis and recommend a grid and trial length (see the module docstring)."""
    outs = list(outcomes)
    if not outs:
        raise ValueError("repeatability study needs outcomes")
    if not candidate_bins:
        raise ValueError("repeatability study needs at least one candidate grid")
    if not 0.0 < target <= 1.0:
        raise ValueError(f"target probability must be in (0, 1], got {target}")
    groups = _groups(outs)
    durations = sorted({d for _, d in groups})
    probs: dict[tuple[float, tuple[int, int, int]], float] = {}
    for bins in candidate_bins:
        archive = Archive(GridSpec(bins, base.lower, base.upper))
        for d in durations:
            ps = [same_bin_probability(g, archive) for (_, dd), g in groups.items() if dd == d]
            probs[(d, (int(bins[0]), int(bins[1]), int(bins[2])))] = float(np.mean(ps))

    def cells(b: tuple[int, int, int]) -> int:
        return b[0] * b[1] * b[2]

    ok = [k for k, v in probs.items() if v >= target]
    if ok:
        best = max(ok, key=lambda k: (cells(k[1]), probs[k], -k[0]))
    else:
        best = max(probs, key=lambda k: (probs[k], -k[0]))
    return StudyResult(spreads(outs), probs, best[1], best[0], bool(ok), target)


def study_markdown(result: StudyResult) -> str:
    """Spread table, same-bin table and the recommendation as Markdown."""
    lines = [
        "| parameters | length (s) | n | std dX (mm) | std dY (mm) | std dPsi (deg) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in result.spreads:
        lines.append(
            f"| {list(r.parameters)} | {r.duration:g} | {r.n} | {1e3 * r.std_dx:.1f} "
            f"| {1e3 * r.std_dy:.1f} | {math.degrees(r.std_dpsi):.1f} |"
        )
    grids = sorted({b for _, b in result.same_bin}, key=lambda b: b[0] * b[1] * b[2])
    durations = sorted({d for d, _ in result.same_bin})
    lines += ["", "| grid | " + " | ".join(f"{d:g} s" for d in durations) + " |"]
    lines.append("|---|" + "---:|" * len(durations))
    for b in grids:
        cells = " | ".join(f"{result.same_bin[(d, b)]:.2f}" for d in durations)
        lines.append(f"| {b[0]}x{b[1]}x{b[2]} | {cells} |")
    b = result.recommended_bins
    lines += [
        "",
        f"Recommended: {b[0]}x{b[1]}x{b[2]} bins with {result.recommended_duration:g} s trials "
        f"(same-bin probability {result.same_bin[(result.recommended_duration, b)]:.2f}, "
        f"target {result.target:.2f}{'' if result.meets_target else ', NOT met'}).",
    ]
    return "\n".join(lines) + "\n"
