"""Experiment report from trial records: the paper's Table I and Figs. 5 and 6, coverage curve.

Table I definitions (as we read the paper; they reproduce its own totals, e.g. 27 + 83 = 110
unique behaviours and .32 x 100 + .75 x 400 = .66 x 500 for the mean fitness of all trials):

* *unique behaviours* of a phase row: bins first filled by that phase's trials (empty when the
  phase started, filled at its end) in the arm's archive; of a total row: every elite of the
  arm's final archive.
* *mean fitness of unique behaviours*: mean fitness of the elites of those bins at phase end
  (total rows: of the final archive).
* *mean fitness of all trials*: mean fitness over the row's trials with status OK (skipped and
  failed trials have no behavior and are excluded; they are counted in their own columns).

Fitness is recomputed from each record's behavior with the given GridSpec, so a report built
with another grid or fitness normalisation (a rebuild) is self-consistent.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from tensegrity_qd.core import (
    ARM_MAP_ELITES,
    ARM_RANDOM,
    ARM_SHARED,
    PAPER_GRID,
    PHASE_MUTATION,
    PHASE_RANDOM,
    PHASE_SHARED,
    STATUS_OK,
    STATUS_SKIPPED,
    Archive,
    GridSpec,
    TrialRecordData,
    archives_from_records,
    arms_of,
    fitness,
)

RecordLike = TrialRecordData | Mapping[str, Any]
ARM_PHASE = {ARM_MAP_ELITES: PHASE_MUTATION, ARM_RANDOM: PHASE_RANDOM}
ARM_LABEL = {ARM_MAP_ELITES: "mutation", ARM_RANDOM: "random"}


@dataclass(frozen=True)
class TableRow:
    """One row of Table I."""

    label: str
    arm: str
    trials: int  # records in the row (every status)
    measured: int  # status OK
    skipped: int
    failed: int
    unique_behaviors: int
    coverage: float  # unique_behaviors / cells
    mean_fitness_unique: float  # NaN when no unique behavior
    mean_fitness_all: float  # NaN when no OK trial


@dataclass(frozen=True)
class ReportPaths:
    """Files written by ``write_report``."""

    table_md: Path
    table_csv: Path
    fig5: dict[str, Path] = field(default_factory=dict)
    fig6: dict[str, Path] = field(default_factory=dict)
    coverage: Path | None = None
    elites_csv: dict[str, Path] = field(default_factory=dict)


def _records(records: Iterable[RecordLike]) -> list[TrialRecordData]:
    return sorted((TrialRecordData.coerce(r) for r in records), key=lambda r: r.trial_id)


def _protocol(recs: Sequence[TrialRecordData], protocol: str | None) -> str:
    if protocol is not None:
        arms_of(protocol)
        return protocol
    found = {r.protocol for r in recs}
    if len(found) > 1:
        raise ValueError(f"records mix protocols {sorted(found)}")
    return found.pop() if found else "paper"


def rebuild_archives(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None
) -> dict[str, Archive]:
    """Rebuild the archives the records imply on ``spec`` (any grid or fitness normalisation)."""
    return archives_from_records(records, spec, protocol)


def rebuild_records(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None
) -> list[TrialRecordData]:
    """Recompute fitness, bins, out-of-bounds and new-elite flags of records on ``spec``."""
    recs = _records(records)
    arms = arms_of(_protocol(recs, protocol))
    archives = {a: Archive(spec) for a in arms}
    out = []
    for r in recs:
        if r.status != STATUS_OK:
            out.append(r)
            continue
        targets = list(arms) if r.arm == ARM_SHARED else [r.arm]
        res = [archives[a].add(r.parameters, r.dx, r.dy, r.dpsi, r.trial_id) for a in targets]
        kw = r.to_dict()
        kw.update(
            fitness=res[0].fitness,
            bin=res[0].bin,
            bin_index=list(res[0].bin_index),
            out_of_bounds=res[0].out_of_bounds,
            new_elite=any(x.new_elite for x in res),
        )
        out.append(TrialRecordData.from_mapping(kw))
    return out


def _mean(values: Sequence[float]) -> float:
    return float(sum(values) / len(values)) if values else math.nan


def _row(
    label: str,
    arm: str,
    rows: Sequence[TrialRecordData],
    elites_fitness: Sequence[float],
    spec: GridSpec,
) -> TableRow:
    ok = [r for r in rows if r.status == STATUS_OK]
    skipped = sum(1 for r in rows if r.status == STATUS_SKIPPED)
    return TableRow(
        label=label,
        arm=arm,
        trials=len(rows),
        measured=len(ok),
        skipped=skipped,
        failed=len(rows) - len(ok) - skipped,
        unique_behaviors=len(elites_fitness),
        coverage=len(elites_fitness) / spec.cells,
        mean_fitness_unique=_mean(elites_fitness),
        mean_fitness_all=_mean([fitness(r.dx, r.dy, r.dpsi, spec) for r in ok]),
    )


def table_one(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None
) -> list[TableRow]:
    """Table I rows: phase 1 (shared), each arm's phase, each arm's total."""
    recs = _records(records)
    proto = _protocol(recs, protocol)
    arms = arms_of(proto)
    shared = [r for r in recs if r.phase == PHASE_SHARED]
    phase1 = archives_from_records(shared, spec, proto)
    final = archives_from_records(recs, spec, proto)
    first = phase1[arms[0]]
    rows = [_row(f"phase 1 ({len(shared)})", ARM_SHARED, shared,
                 [e.fitness for e in first.elites()], spec)]  # fmt: skip
    totals = []
    for arm in arms:
        own = [r for r in recs if r.phase != PHASE_SHARED and r.arm == arm]
        before = {e.bin for e in phase1[arm].elites()}
        new = [e.fitness for e in final[arm].elites() if e.bin not in before]
        rows.append(_row(f"{ARM_LABEL[arm]} ({len(own)})", arm, own, new, spec))
        everything = shared + own
        label = f"{ARM_LABEL[arm]} total ({len(everything)})"
        totals.append(_row(label, arm, everything, [e.fitness for e in final[arm].elites()], spec))
    return rows + totals


def _fmt(v: float) -> str:
    return "–" if math.isnan(v) else f"{v:.2f}"


def table_markdown(rows: Sequence[TableRow]) -> str:
    """Table I as a Markdown table."""
    head = (
        "| | trials | measured | skipped | failed | unique behaviors | coverage "
        "| mean fitness (unique) | mean fitness (all trials) |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    body = "".join(
        f"| {r.label} | {r.trials} | {r.measured} | {r.skipped} | {r.failed} "
        f"| {r.unique_behaviors} | {100 * r.coverage:.1f} % "
        f"| {_fmt(r.mean_fitness_unique)} | {_fmt(r.mean_fitness_all)} |\n"
        for r in rows
    )
    return head + body


CSV_COLUMNS = (
    "label", "arm", "trials", "measured", "skipped", "failed", "unique_behaviors", "coverage",
    "mean_fitness_unique", "mean_fitness_all",
)  # fmt: skip


def write_table_csv(rows: Sequence[TableRow], path: Path) -> None:
    """Table I as CSV (empty cell for NaN)."""
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for r in rows:
            vals = [getattr(r, c) for c in CSV_COLUMNS]
            w.writerow(["" if isinstance(v, float) and math.isnan(v) else v for v in vals])


def read_table_csv(path: Path) -> list[dict[str, str]]:
    """Read a Table I CSV back (strings)."""
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def fitness_grid(archive: Archive) -> np.ndarray:
    """Elite fitness per bin, shape ``bins`` (NaN for empty bins)."""
    grid = np.full(archive.spec.bins, np.nan)
    for e in archive.elites():
        grid[e.bin_index] = e.fitness
    return grid


def plot_fig5(archive: Archive, path: Path, title: str = "") -> Path:
    """Fig. 5: one dX x dY heatmap per yaw bin, colour = elite fitness."""
    spec = archive.spec
    grid = fitness_grid(archive)
    n = spec.bins[2]
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(4.0 * ncols, 3.6 * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    edges = np.linspace(spec.lower[2], spec.upper[2], n + 1)
    extent = (1e3 * spec.lower[0], 1e3 * spec.upper[0], 1e3 * spec.lower[1], 1e3 * spec.upper[1])
    image = None
    for k in range(nrows * ncols):
        ax = axes[k // ncols][k % ncols]
        if k >= n:
            ax.set_axis_off()
            continue
        image = ax.imshow(grid[:, :, k].T, origin="lower", extent=extent, vmin=0.0,
                          vmax=spec.fitness_max, cmap="viridis", aspect="auto")  # fmt: skip
        ax.set_title(f"dPsi {math.degrees(edges[k]):.0f}..{math.degrees(edges[k + 1]):.0f} deg")
        ax.set_xlabel("dX (mm)")
        ax.set_ylabel("dY (mm)")
    if image is not None:
        fig.colorbar(image, ax=axes, label="fitness", shrink=0.8)
    fig.suptitle(title or f"elites per yaw bin ({len(archive)} of {spec.cells})")
    fig.savefig(path, dpi=90)
    return path


def plot_fig6(archive: Archive, path: Path, title: str = "") -> Path:
    """Fig. 6: top-down arrows, tail at (dX, dY), direction dPsi (robot start heading = +x)."""
    spec = archive.spec
    fig = Figure(figsize=(6.4, 6.0), layout="constrained")
    ax = fig.subplots()
    es = archive.elites()
    if es:
        x = np.array([1e3 * e.dx for e in es])
        y = np.array([1e3 * e.dy for e in es])
        a = np.array([e.dpsi for e in es])
        f = np.array([e.fitness for e in es])
        q = ax.quiver(x, y, np.cos(a), np.sin(a), f, cmap="viridis", clim=(0, spec.fitness_max),
                      angles="xy", scale=25, width=0.004)  # fmt: skip
        fig.colorbar(q, ax=ax, label="fitness")
    ax.set_xlim(1e3 * spec.lower[0] * 1.1, 1e3 * spec.upper[0] * 1.1)
    ax.set_ylim(1e3 * spec.lower[1] * 1.1, 1e3 * spec.upper[1] * 1.1)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("dX (mm, robot frame at trial start)")
    ax.set_ylabel("dY (mm)")
    ax.set_title(title or f"{len(es)} elites")
    fig.savefig(path, dpi=90)
    return path


def coverage_curves(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None
) -> dict[str, tuple[list[int], list[float]]]:
    """Per arm: (trial counts, coverage 0..1 after each trial feeding that arm)."""
    recs = _records(records)
    arms = arms_of(_protocol(recs, protocol))
    archives = {a: Archive(spec) for a in arms}
    curves: dict[str, tuple[list[int], list[float]]] = {a: ([0], [0.0]) for a in arms}
    for r in recs:
        targets = list(arms) if r.arm == ARM_SHARED else [r.arm]
        for a in targets:
            if a not in archives:
                raise ValueError(f"trial {r.trial_id} feeds arm {r.arm!r} not in {list(arms)}")
            if r.status == STATUS_OK:
                archives[a].add(r.parameters, r.dx, r.dy, r.dpsi, r.trial_id)
            xs, ys = curves[a]
            xs.append(xs[-1] + 1)
            ys.append(len(archives[a]) / spec.cells)
    return curves


def plot_coverage(curves: Mapping[str, tuple[list[int], list[float]]], path: Path) -> Path:
    """Coverage (%) versus trial count, one line per arm."""
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    for arm, (xs, ys) in curves.items():
        ax.step(xs, [100 * v for v in ys], where="post", label=arm)
    ax.set_xlabel("trials (shared phase included)")
    ax.set_ylabel("coverage (% of bins)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=90)
    return path


def write_elites_csv(archive: Archive, path: Path) -> Path:
    """Every elite of an archive as CSV."""
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["bin", "ix", "iy", "ipsi", "f1", "f2", "f3", "dx", "dy", "dpsi", "fitness",
                    "trial_id", "out_of_bounds"])  # fmt: skip
        for e in archive.elites():
            w.writerow([e.bin, *e.bin_index, *e.parameters, e.dx, e.dy, e.dpsi, e.fitness,
                        e.trial_id, int(e.out_of_bounds)])  # fmt: skip
    return path


def write_report(
    records: Iterable[RecordLike],
    out_dir: str | Path,
    spec: GridSpec = PAPER_GRID,
    protocol: str | None = None,
    figures: bool = True,
) -> ReportPaths:
    """Write Table I (Markdown, CSV), Fig. 5 and Fig. 6 per arm, coverage curve, elites CSV.

    ``figures=False`` writes only the tables and elite lists (fast).
    """
    recs = _records(records)
    proto = _protocol(recs, protocol)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create report folder {out}: {exc}") from exc
    rows = table_one(recs, spec, proto)
    md = out / "table1.md"
    md.write_text(
        f"# Table I ({proto} protocol, {len(recs)} trials, {spec.cells} bins)\n\n"
        + table_markdown(rows),
        encoding="utf-8",
    )
    csv_path = out / "table1.csv"
    write_table_csv(rows, csv_path)
    archives = archives_from_records(recs, spec, proto)
    fig5, fig6, elites = {}, {}, {}
    for arm, archive in archives.items():
        elites[arm] = write_elites_csv(archive, out / f"elites_{arm}.csv")
        if figures:
            fig5[arm] = plot_fig5(archive, out / f"fig5_{arm}.png", f"Fig. 5 — {arm} arm")
            fig6[arm] = plot_fig6(archive, out / f"fig6_{arm}.png", f"Fig. 6 — {arm} arm")
    cov = None
    if figures:
        cov = plot_coverage(coverage_curves(recs, spec, proto), out / "coverage.png")
    return ReportPaths(md, csv_path, fig5, fig6, cov, elites)
