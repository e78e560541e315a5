"""Repeatability study (paper section III), ROS-free analysis.

Input: repeated outcomes of chosen parameter sets at several trial lengths (paper: 15 sets x
30 runs, 10 each at 5, 10 and 15 s). Output per (set, length): the spread of dX, dY (sample
standard deviation) and dPsi (circular standard deviation); per (length, candidate grid): the
probability that two repeats of the same set land in the same bin (fraction of same-bin
pairs, averaged over sets); and a recommendation.

Recommendation rule (monotone in bin size, with its uncertainty). Per (length, grid):

* ``same_bin``: the measured probability (mean over sets of the fraction of same-bin pairs);
* ``lower_bound``: its one-sided ``confidence`` lower bound, ``p - z * se`` with
  ``se**2 = max(var_sets / m, p (1 - p) / pairs)`` (``var_sets``: variance of the per-set
  fractions over the ``m`` sets; ``pairs``: independent pairs, ``n // 2`` per set) -- a study
  whose sets all happen to agree still carries the binomial uncertainty of its few pairs;
* ``predicted``: the probability the spreads imply (Gaussian repeat noise, see
  :func:`pair_same_bin_1d`), monotone in bin size by construction;
* ``monotone``: the smallest of ``min(lower_bound, predicted)`` over this grid and every
  coarser-or-equal candidate (each bin count <= this grid's): a grid never passes where a
  coarser one fails, however the measured value of one grid happened to fall.

Among all (length, grid) candidates whose ``monotone`` value reaches ``target``, the grid with
the most cells is recommended (the finest resolution the noise allows, with confidence); ties
go to the higher value, then to the shorter trial. If none reaches the target, the candidate
with the highest ``monotone`` value is recommended and ``meets_target`` is False.
``underpowered``: fewer sets or repeats per length than the paper's study size
(:data:`PAPER_MIN_SETS` sets x :data:`PAPER_MIN_REPEATS` repeats): the recommendation stands
on little evidence (its bounds are wide) and says so.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from tensegrity_qd.core import Archive, GridSpec

#: The study size below which a recommendation is flagged (the issue's reading of the paper's
#: study: 5 sets x 10 repeats per length at least; the paper ran 15 sets).
PAPER_MIN_SETS = 5
PAPER_MIN_REPEATS = 10
#: One-sided normal quantiles of the supported confidence levels.
_Z = {0.8: 0.8416, 0.9: 1.2816, 0.95: 1.6449, 0.975: 1.96, 0.99: 2.3263}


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
    lower_bound: dict[tuple[float, tuple[int, int, int]], float] = field(default_factory=dict)
    predicted: dict[tuple[float, tuple[int, int, int]], float] = field(default_factory=dict)
    monotone: dict[tuple[float, tuple[int, int, int]], float] = field(default_factory=dict)
    confidence: float = 0.95
    sets: dict[float, int] = field(default_factory=dict)  # sets analysed per length
    min_repeats: int = 0  # fewest repeats of any analysed (set, length)
    underpowered: bool = False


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


def pair_same_bin_1d(std: float, width: float) -> float:
    """P(two repeats share a bin of ``width`` at a random offset), Gaussian noise ``std``.

    ``E[max(0, 1 - |D|/w)]`` with ``D ~ N(0, 2 s^2)``: ``erf(a) - (1 - exp(-a^2)) / (a sqrt(pi))``,
    ``a = w / (2 s)``.
    """
    if width <= 0:
        raise ValueError(f"bin width must be positive, got {width}")
    if std <= 0:
        return 1.0
    a = width / (2.0 * std)
    return math.erf(a) - (1.0 - math.exp(-a * a)) / (a * math.sqrt(math.pi))


def predicted_same_bin(row: SpreadRow, bins: tuple[int, int, int], base: GridSpec) -> float:
    """Predicted same-bin probability of one set from its spreads (the three axes multiply)."""
    widths = [(hi - lo) / n for lo, hi, n in zip(base.lower, base.upper, bins, strict=True)]
    stds = (row.std_dx, row.std_dy, row.std_dpsi)
    return float(np.prod([pair_same_bin_1d(s, w) for s, w in zip(stds, widths, strict=True)]))


def lower_confidence_bound(per_set: Sequence[float], pairs: int, confidence: float = 0.95) -> float:
    """One-sided lower bound of the mean same-bin probability (see the module docstring)."""
    if confidence not in _Z:
        raise ValueError(f"confidence must be one of {sorted(_Z)}, got {confidence}")
    v = np.asarray(per_set, dtype=np.float64)
    if v.size == 0:
        raise ValueError("a confidence bound needs at least one set")
    p = float(v.mean())
    var_sets = float(v.var(ddof=1)) / v.size if v.size > 1 else 0.25
    var_pairs = p * (1.0 - p) / max(1, pairs)
    # a probability of exactly 0 or 1 still has the uncertainty of few pairs (rule of three)
    floor = (1.8 / max(1, pairs)) ** 2  # z * se = 3 / pairs at 95 %: the rule of three
    se = math.sqrt(max(var_sets, var_pairs, floor))
    return max(0.0, p - _Z[confidence] * se)


def coarser_or_equal(a: tuple[int, int, int], b: tuple[int, int, int]) -> bool:
    """Whether grid ``a`` has at most as many bins as ``b`` along every axis."""
    return all(x <= y for x, y in zip(a, b, strict=True))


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
    confidence: float = 0.95,
) -> StudyResult:
    """Run the analysis and recommend a grid and trial length (see the module docstring)."""
    outs = list(outcomes)
    if not outs:
        raise ValueError("repeatability study needs outcomes")
    if not candidate_bins:
        raise ValueError("repeatability study needs at least one candidate grid")
    if not 0.0 < target <= 1.0:
        raise ValueError(f"target probability must be in (0, 1], got {target}")
    if confidence not in _Z:
        raise ValueError(f"confidence must be one of {sorted(_Z)}, got {confidence}")
    groups = {k: g for k, g in _groups(outs).items() if len(g) >= 2}
    if not groups:
        raise ValueError("repeatability study needs a (set, length) with at least 2 repeats")
    durations = sorted({d for _, d in groups})
    rows = {(r.parameters, r.duration): r for r in spreads(o for g in groups.values() for o in g)}
    grids = [(int(b[0]), int(b[1]), int(b[2])) for b in candidate_bins]
    probs: dict[tuple[float, tuple[int, int, int]], float] = {}
    lower: dict[tuple[float, tuple[int, int, int]], float] = {}
    pred: dict[tuple[float, tuple[int, int, int]], float] = {}
    for bins in grids:
        archive = Archive(GridSpec(bins, base.lower, base.upper))
        for d in durations:
            mine = [(k, g) for k, g in groups.items() if k[1] == d]
            ps = [same_bin_probability(g, archive) for _, g in mine]
            pairs = sum(len(g) // 2 for _, g in mine)
            probs[(d, bins)] = float(np.mean(ps))
            lower[(d, bins)] = lower_confidence_bound(ps, pairs, confidence)
            pred[(d, bins)] = float(np.mean([predicted_same_bin(rows[k], bins, base) for k, _ in mine]))  # fmt: skip
    mono = {
        (d, b): min(min(lower[(d, c)], pred[(d, c)]) for c in grids if coarser_or_equal(c, b))
        for (d, b) in probs
    }

    def cells(b: tuple[int, int, int]) -> int:
        return b[0] * b[1] * b[2]

    ok = [k for k, v in mono.items() if v >= target]
    if ok:
        best = max(ok, key=lambda k: (cells(k[1]), mono[k], -k[0]))
    else:
        best = max(mono, key=lambda k: (mono[k], -k[0]))
    sets = {d: sum(1 for k in groups if k[1] == d) for d in durations}
    min_rep = min(len(g) for g in groups.values())
    under = min(sets.values()) < PAPER_MIN_SETS or min_rep < PAPER_MIN_REPEATS
    return StudyResult(spreads(outs), probs, best[1], best[0], bool(ok), target, lower, pred,
                       mono, confidence, sets, min_rep, under)  # fmt: skip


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
    lines += ["", "Same-bin probability: measured / lower bound / predicted / monotone (used).", "",
              "| grid | " + " | ".join(f"{d:g} s" for d in durations) + " |"]  # fmt: skip
    lines.append("|---|" + "---:|" * len(durations))
    for b in grids:
        cells = " | ".join(
            f"{result.same_bin[(d, b)]:.2f} / {result.lower_bound.get((d, b), math.nan):.2f} / "
            f"{result.predicted.get((d, b), math.nan):.2f} / {result.monotone.get((d, b), math.nan):.2f}"
            for d in durations
        )
        lines.append(f"| {b[0]}x{b[1]}x{b[2]} | {cells} |")
    b = result.recommended_bins
    lines += [
        "",
        f"Recommended: {b[0]}x{b[1]}x{b[2]} bins with {result.recommended_duration:g} s trials "
        f"(same-bin probability {result.same_bin[(result.recommended_duration, b)]:.2f}, "
        f"monotone {result.confidence:.0%} bound "
        f"{result.monotone.get((result.recommended_duration, b), math.nan):.2f}, "
        f"target {result.target:.2f}{'' if result.meets_target else ', NOT met'})."
        + (f" Underpowered: fewer than {PAPER_MIN_SETS} sets x {PAPER_MIN_REPEATS} repeats per length."
           if result.underpowered else ""),
    ]
    return "\n".join(lines) + "\n"
