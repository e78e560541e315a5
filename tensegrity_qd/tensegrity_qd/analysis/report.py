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

Corrected metrics (:mod:`tensegrity_qd.core.corrected`): when the experiment ran a re-evaluation
phase (``reeval_k`` re-runs of every final elite, phase ``reevaluation``), each arm's total row
gives its QD score beside the *corrected* coverage and QD score (every re-run elite kept where
the median of its re-runs lands) and the share of re-run elites that reproduce their bin, and a
``re-evaluation`` row per arm counts those robot trials; the coverage figure marks the corrected
coverage at the end of each arm's curve. All of it from the records (the bags) alone.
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
    PHASE_REEVAL,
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
from tensegrity_qd.core.corrected import Corrected, correct, reruns_of
from tensegrity_qd.core.records import tell_order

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
    qd_score: float = math.nan  # total rows: sum of the final elites' fitness
    corrected_coverage: float = math.nan  # total rows with re-runs: corrected archive / cells
    corrected_qd: float = math.nan  # ... its QD score
    reproduce: float = math.nan  # ... share of the re-run elites that reproduce their bin
    checked: int = 0  # ... elites re-run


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
    """The records in tell order (the planner's archive order; trial-id order for one robot)."""
    return tell_order(TrialRecordData.coerce(r) for r in records)


def _protocol(recs: Sequence[TrialRecordData], protocol: str | None) -> str:
    if protocol is not None:
        arms_of(protocol)
        return protocol
    found = {r.protocol for r in recs}
    if len(found) > 1:
        raise ValueError(f"records mix protocols {sorted(found)}")
    return found.pop() if found else "paper"


def rebuild_archives(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None,
    archive: str = "grid", archive_options: Mapping[str, Any] | None = None,
) -> dict[str, Archive]:  # fmt: skip
    """Rebuild the archives the records imply on ``spec`` (any grid or fitness normalisation)."""
    return archives_from_records(records, spec, protocol, archive, archive_options)


def corrected_archives(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None,
    archive: str = "grid", archive_options: Mapping[str, Any] | None = None,
) -> dict[str, Corrected]:  # fmt: skip
    """Per arm with re-evaluation-phase records: the corrected archive of its final archive."""
    recs = _records(records)
    proto = _protocol(recs, protocol)
    final = archives_from_records(recs, spec, proto, archive, archive_options)
    out = {}
    for arm, a in final.items():
        runs = [r for r in recs if r.phase == PHASE_REEVAL and r.arm == arm
                and r.status != STATUS_SKIPPED]  # fmt: skip
        if runs:
            out[arm] = correct(a, *reruns_of(runs))
    return out


def rebuild_records(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None,
    archive: str = "grid", archive_options: Mapping[str, Any] | None = None,
) -> list[TrialRecordData]:  # fmt: skip
    """Recompute fitness, bins, out-of-bounds and new-elite flags of records on ``spec``."""
    from tensegrity_qd.core.stores import make_store

    recs = _records(records)
    arms = arms_of(_protocol(recs, protocol))
    archives = {a: make_store(archive, spec, archive_options) if a == ARM_MAP_ELITES
                else make_store("grid", spec)
                for a in arms}  # fmt: skip
    probe = Archive(spec)
    out = []
    for r in recs:
        if r.status != STATUS_OK:
            out.append(r)
            continue
        if r.phase == PHASE_REEVAL:
            flat, bi, oob = probe.index(r.dx, r.dy, r.dpsi)
            kw = r.to_dict()
            kw.update(fitness=fitness(r.dx, r.dy, r.dpsi, spec), bin=flat, bin_index=list(bi),
                      out_of_bounds=oob, new_elite=False)  # fmt: skip
            out.append(TrialRecordData.from_mapping(kw))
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
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None,
    archive: str = "grid", archive_options: Mapping[str, Any] | None = None,
) -> list[TableRow]:  # fmt: skip
    """Table I rows: phase 1 (shared), each arm's phase, re-evaluation, each arm's total.

    A total row counts the search's trials; its corrected columns come from the arm's
    re-evaluation row (the re-runs of its final elites), when the experiment ran one.
    """
    recs = _records(records)
    proto = _protocol(recs, protocol)
    arms = arms_of(proto)
    shared = [r for r in recs if r.phase == PHASE_SHARED]
    phase1 = archives_from_records(shared, spec, proto, archive, archive_options)
    final = archives_from_records(recs, spec, proto, archive, archive_options)
    corrected = corrected_archives(recs, spec, proto, archive, archive_options)
    first = archives_from_records(shared, spec, proto)[arms[0]]  # the paper's grid
    rows = [_row(f"phase 1 ({len(shared)})", ARM_SHARED, shared,
                 [e.fitness for e in first.elites()], spec)]  # fmt: skip
    totals, checks = [], []
    for arm in arms:
        own = [r for r in recs if r.phase not in (PHASE_SHARED, PHASE_REEVAL) and r.arm == arm]
        before = {e.bin for e in phase1[arm].elites()}
        new = [e.fitness for e in final[arm].elites() if e.bin not in before]
        rows.append(_row(f"{ARM_LABEL[arm]} ({len(own)})", arm, own, new, spec))
        everything = shared + own
        label = f"{ARM_LABEL[arm]} total ({len(everything)})"
        row = _row(label, arm, everything, [e.fitness for e in final[arm].elites()], spec)
        extra: dict[str, Any] = {"qd_score": final[arm].stats.qd_score}
        c = corrected.get(arm)
        if c is not None:
            extra.update(corrected_coverage=c.coverage, corrected_qd=c.qd_score,
                         reproduce=c.reproduce_share, checked=c.checked)  # fmt: skip
            runs = [r for r in recs if r.phase == PHASE_REEVAL and r.arm == arm]
            checks.append(_row(f"{ARM_LABEL[arm]} re-evaluation ({len(runs)}, k={c.k})", arm,
                               runs, [e.fitness for e in c.archive.elites()], spec))  # fmt: skip
        totals.append(TableRow(**{**row.__dict__, **extra}))
    return rows + checks + totals


@dataclass(frozen=True)
class RerunRow:
    """A fleet's re-evaluation on one robot: its re-runs of one arm's elites, and where they landed."""

    robot: str
    arm: str
    reruns: int  # re-evaluation trials it ran (every status)
    measured: int  # ... with a behavior (status OK)
    hits: int  # ... that landed in the bin of the elite they re-ran
    elites: int  # distinct elites it re-ran

    @property
    def hit_share(self) -> float:
        """Share of its measured re-runs in the elite's reported bin (NaN: none measured)."""
        return self.hits / self.measured if self.measured else math.nan


def rerun_rows(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None,
    archive: str = "grid", archive_options: Mapping[str, Any] | None = None,
    archive_scope: str = "shared",
) -> list[RerunRow]:  # fmt: skip
    """Per robot and arm, its re-evaluation trials and how many landed in their elite's bin.

    From what the bags hold: a re-run's elite is the trial its record names
    (``parent_trial_id``; a hit lands in the bin that trial reached); a re-run of an older bag
    that names none is matched by its parameters to the final elites holding them, in the
    shared archive or, with ``archive_scope`` ``per_robot``, in the robot's own. Robots differ
    (built by hand): a robot that repeats the repertoire less often than the others shows here.
    """
    recs = _records(records)
    proto = _protocol(recs, protocol)
    search = [r for r in recs if r.phase != PHASE_REEVAL]
    pooled = archives_from_records(search, spec, proto, archive, archive_options)
    probe = Archive(spec)
    reached = {r.trial_id: probe.index(r.dx, r.dy, r.dpsi)[0] for r in search
               if r.status == STATUS_OK}  # fmt: skip
    groups: dict[tuple[str, str], list[TrialRecordData]] = {}
    for r in recs:
        if r.phase == PHASE_REEVAL and r.status != STATUS_SKIPPED:
            groups.setdefault((r.robot, r.arm), []).append(r)
    rows = []
    for (robot, arm), runs in sorted(groups.items()):
        final = pooled
        if archive_scope == "per_robot":
            own = [r for r in search if r.robot == robot]
            final = archives_from_records(own, spec, proto, archive, archive_options)
        bins: dict[tuple[int, int, int], set[int]] = {}
        for e in final[arm].elites() if arm in final else ():
            bins.setdefault(tuple(e.parameters), set()).add(e.bin)  # type: ignore[arg-type]
        ok = [r for r in runs if r.status == STATUS_OK]
        hits = sum(probe.index(r.dx, r.dy, r.dpsi)[0] in (
            bins.get(r.parameters, set()) if r.parent_trial_id is None
            else {reached.get(r.parent_trial_id, -1)}) for r in ok)  # fmt: skip
        elites = {("id", r.parent_trial_id) if r.parent_trial_id is not None
                  else ("p", r.parameters) for r in runs}  # fmt: skip
        rows.append(RerunRow(robot, arm, len(runs), len(ok), hits, len(elites)))
    return rows


def rerun_markdown(rows: Sequence[RerunRow]) -> str:
    """The re-evaluation per robot as a Markdown table ("" without re-runs)."""
    if not rows:
        return ""
    lines = ["| robot | arm | re-runs | measured | in the elite's bin | elites re-run |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r.robot or '-'} | {ARM_LABEL.get(r.arm, r.arm)} | {r.reruns} "
                     f"| {r.measured} | {r.hits} ({_pct(r.hit_share)}) | {r.elites} |")  # fmt: skip
    return "\n".join(lines)


def fleet_sections(
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None,
    archive: str = "grid", archive_options: Mapping[str, Any] | None = None,
    archive_scope: str = "shared",
) -> str:  # fmt: skip
    """A fleet's report after the pooled Table I: one Table I per robot, then its re-runs.

    ``per_robot``: a robot's Table I is its own archive with its corrected figures (its elites
    were re-run on it). ``shared``: a robot's Table I is its own search trials (the corrected
    figures are the shared archive's, above: its elites' re-runs spread over the robots), and
    the re-run table says how often each robot repeated the shared repertoire's elites.
    """
    recs = _records(records)
    own_scope = archive_scope == "per_robot"
    text = ""
    for robot in sorted({r.robot for r in recs if r.robot}):
        own = [r for r in recs if r.robot == robot and (own_scope or r.phase != PHASE_REEVAL)]
        what = "its own archive, " if own_scope else ""
        text += (f"\n## Table I, robot {robot} ({what}{len(own)} trials)\n\n"
                 + table_markdown(table_one(own, spec, protocol, archive, archive_options)) + "\n")  # fmt: skip
    reruns = rerun_markdown(rerun_rows(recs, spec, protocol, archive, archive_options, archive_scope))
    if reruns:
        where = ("each robot re-ran its own elites" if own_scope else
                 "the shared archive's elites, each one's re-runs spread over the robots")  # fmt: skip
        text += f"\n## Re-evaluation per robot ({where})\n\n{reruns}\n"
    return text


def _fmt(v: float, digits: int = 2) -> str:
    return "–" if math.isnan(v) else f"{v:.{digits}f}"


def _pct(v: float) -> str:
    return "–" if math.isnan(v) else f"{100 * v:.1f} %"


def table_markdown(rows: Sequence[TableRow]) -> str:
    """Table I as a Markdown table (corrected columns: total rows of re-evaluated arms)."""
    head = (
        "| | trials | measured | skipped | failed | unique behaviors | coverage "
        "| mean fitness (unique) | mean fitness (all trials) | QD score | corrected coverage "
        "| corrected QD score | reproduce |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    body = "".join(
        f"| {r.label} | {r.trials} | {r.measured} | {r.skipped} | {r.failed} "
        f"| {r.unique_behaviors} | {100 * r.coverage:.1f} % "
        f"| {_fmt(r.mean_fitness_unique)} | {_fmt(r.mean_fitness_all)} | {_fmt(r.qd_score, 1)} "
        f"| {_pct(r.corrected_coverage)} | {_fmt(r.corrected_qd, 1)} "
        f"| {_pct(r.reproduce) + (f' of {r.checked}' if r.checked else '')} |\n"
        for r in rows
    )
    return head + body


CSV_COLUMNS = (
    "label", "arm", "trials", "measured", "skipped", "failed", "unique_behaviors", "coverage",
    "mean_fitness_unique", "mean_fitness_all", "qd_score", "corrected_coverage", "corrected_qd",
    "reproduce", "checked",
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
    records: Iterable[RecordLike], spec: GridSpec = PAPER_GRID, protocol: str | None = None,
    archive: str = "grid", archive_options: Mapping[str, Any] | None = None,
) -> dict[str, tuple[list[int], list[float]]]:  # fmt: skip
    """Per arm: (trial counts, coverage 0..1 of the reported archive after each search trial)."""
    from tensegrity_qd.core.stores import make_store

    recs = [r for r in _records(records) if r.phase != PHASE_REEVAL]
    arms = arms_of(_protocol(recs, protocol))
    archives = {a: make_store(archive, spec, archive_options) if a == ARM_MAP_ELITES
                else make_store("grid", spec)
                for a in arms}  # fmt: skip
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
            ys.append(len(archives[a].archive) / spec.cells)
    return curves


def plot_coverage(
    curves: Mapping[str, tuple[list[int], list[float]]], path: Path,
    corrected: Mapping[str, Corrected] | None = None,
    reeval_trials: Mapping[str, int] | None = None,
) -> Path:  # fmt: skip
    """Coverage (%) versus trial count, one line per arm; corrected coverage after the re-runs.

    ``corrected``: per arm, drawn as a marker at the arm's search trials plus its re-evaluation
    trials (``reeval_trials``), joined to the raw curve's end by a dashed line.
    """
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    for arm, (xs, ys) in curves.items():
        (line,) = ax.step(xs, [100 * v for v in ys], where="post", label=f"{arm} (raw)")
        c = (corrected or {}).get(arm)
        if c is not None:
            x_end = xs[-1] + (reeval_trials or {}).get(arm, 0)
            ax.plot([xs[-1], x_end], [100 * ys[-1], 100 * c.coverage], ls="--",
                    color=line.get_color())  # fmt: skip
            ax.plot([x_end], [100 * c.coverage], marker="o", color=line.get_color(),
                    label=f"{arm} corrected ({c.checked} elites x {c.k} re-runs; "
                    f"{100 * c.reproduce_share:.0f} % reproduce)")  # fmt: skip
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
    archive: str = "grid",
    archive_options: Mapping[str, Any] | None = None,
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
    rows = table_one(recs, spec, proto, archive, archive_options)
    md = out / "table1.md"
    md.write_text(
        f"# Table I ({proto} protocol, {len(recs)} trials, {spec.cells} bins)\n\n"
        + table_markdown(rows),
        encoding="utf-8",
    )
    csv_path = out / "table1.csv"
    write_table_csv(rows, csv_path)
    archives = archives_from_records(recs, spec, proto, archive, archive_options)
    corrected = corrected_archives(recs, spec, proto, archive, archive_options)
    fig5, fig6, elites = {}, {}, {}
    for arm, a in archives.items():
        elites[arm] = write_elites_csv(a, out / f"elites_{arm}.csv")
        c = corrected.get(arm)
        if c is not None:
            elites[f"{arm}_corrected"] = write_corrected_csv(c, out / f"elites_{arm}_corrected.csv")
        if figures:
            fig5[arm] = plot_fig5(a, out / f"fig5_{arm}.png", f"Fig. 5 — {arm} arm")
            fig6[arm] = plot_fig6(a, out / f"fig6_{arm}.png", f"Fig. 6 — {arm} arm")
    cov = None
    if figures:
        runs = {arm: sum(1 for r in recs if r.phase == PHASE_REEVAL and r.arm == arm)
                for arm in archives}  # fmt: skip
        cov = plot_coverage(coverage_curves(recs, spec, proto, archive, archive_options),
                            out / "coverage.png", corrected, runs)  # fmt: skip
    return ReportPaths(md, csv_path, fig5, fig6, cov, elites)


def write_corrected_csv(c: Corrected, path: Path) -> Path:
    """Every reported elite with its re-runs: reported and median behavior, spread, hits.

    The navigator loads a corrected repertoire (and the per-elite spread) from this file.
    """
    from tensegrity_qd.core.corrected import median_behavior

    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["bin", "f1", "f2", "f3", "trial_id", "dx", "dy", "dpsi", "runs", "failed",
                    "hits", "reproduces", "median_bin", "median_dx", "median_dy", "median_dpsi",
                    "sd_dx", "sd_dy", "sd_dpsi", "kept"])  # fmt: skip
        kept = {(e.parameters, e.bin) for e in c.archive.elites()}
        for ch in c.checks:
            e = ch.elite
            if ch.runs:
                m = median_behavior(ch.runs)
                b = np.asarray(ch.runs)
                rel = np.remainder(b[:, 2] - m[2] + math.pi, 2 * math.pi) - math.pi
                sd = (float(b[:, 0].std()), float(b[:, 1].std()), float(rel.std()))
            else:
                m, sd = (math.nan,) * 3, (math.nan,) * 3
            w.writerow([e.bin, *e.parameters, e.trial_id, e.dx, e.dy, e.dpsi, len(ch.runs),
                        ch.failed, ch.hits, int(ch.reproduces), ch.median_bin, *m, *sd,
                        int((e.parameters, ch.median_bin) in kept)])  # fmt: skip
    return path
