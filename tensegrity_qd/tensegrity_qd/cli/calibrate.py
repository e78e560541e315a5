"""`calibrate` command (ROS-free): fit the simulated robot's physics to a lab's random-trial figures.

    calibrate OUT [--targets FILE | --targets-from EXPERIMENT_DIR] [--base v1]
              [--param NAME=LOW:HIGH ...] [--fix NAME=VALUE ...] [--screen 10] [--rounds 2]
              [--per-round 5] [--confirm 2] [--seeds 1000] [--confirm-seeds 1000 1001]
              [--workers N | --dask ADDRESS] [--name paper2020] [--write-model PATH]
              [--report-only]

Fits ONLY to what random trials and the repeatability test show (the paper's Table I phase 1:
27 unique behaviors and mean fitness 0.32 of all trials over 100 random trials; phase-2 random:
44 new and 0.36 over 400 more; section III: repeats of a parameter set stay in their 12x12x6 bin
in 10 s trials). The mutation arm's figures are never used: they are the validation.

A candidate is a set of robot parameters (:data:`tensegrity_sim.robots.PARAMETERS`) on top of
``--base``. It is measured on common random numbers: trial ``k`` of calibration seed ``s`` has
the same parameters and noise seed for every candidate (the study's convention: phase 1 p from
``default_rng([s, 0, k])``, phase-2 random p from ``default_rng([s, 1, k])``, noise seed
``s * 100000 + k``), so candidates differ only by their physics. The calibration seeds
(default 1000, 1001) are not the validation seeds (0..4). Repeatability: ``--repeat-sets``
random parameter sets (the repeatability study's draw) each run ``--repeats`` times at the
target length; the same-bin probability is the mean fraction of same-bin pairs.

Search (deterministic): a scrambled Sobol design of ``--screen`` candidates over the box
(phase 1 and repeatability only: cheap), ``--rounds`` rounds of ``--per-round`` Gaussian
perturbations of the best so far (shrinking), then the best ``--confirm`` candidates measured
on the whole random protocol (phase 1 + phase-2 random) over ``--confirm-seeds``. Each
candidate is one job writing ``OUT/candidates/<key>.json`` (a finished one is never re-run:
a killed calibration resumes), on local processes (``--workers``) or Dask (``--dask``).

Loss: squared errors scaled by the tolerances (unique behaviors: 20 % of the target, at least 4;
mean fitness: 0.06; same-bin probability: a shortfall only). The fit *converges* when the
confirmed best is within every tolerance; only then is the robot file written (``--write-model``;
the built-in ``v1`` is never replaced). A target file with missing or impossible figures, a
parameter out of its physical range, or a fit that does not converge: a message, exit 2 or 3.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_qd.cli.study import (  # fmt: skip
    Job,
    _DaskExecutor,
    _LocalExecutor,
    _read_json,
    _write_json,
    run_jobs,
)
from tensegrity_qd.core.archive import Archive, GridSpec, fitness

FORMAT = "tensegrity_qd.calibrate/1"
TARGET_FORMAT = "tensegrity_qd.calibration_targets/1"
NOISE_REPEAT = 90_000_000
GRID_CELLS_MAX = 10_000
#: The paper's figures (Doney et al. 2020, Table I and section III).
PAPER_TARGETS: dict[str, Any] = {
    "format": TARGET_FORMAT,
    "source": "Doney et al. 2020, Table I (random trials) and section III (repeatability)",
    "threshold": 100,
    "duration": 10.0,
    "phase1": {"trials": 100, "unique": 27, "mean_fitness": 0.32},
    "random": {"trials": 400, "new_unique": 44, "mean_fitness": 0.36},
    "repeatability": {"bins": [12, 12, 6], "duration": 10.0, "same_bin": 0.5},
}
#: Default search box (within every parameter's physical range).
DEFAULT_BOX: dict[str, tuple[float, float]] = {
    "dead_zone": (60.0, 200.0),
    "max_hz": (30.0, 80.0),
    "speed_curve": (0.7, 3.0),
    "friction": (0.5, 1.4),
    "rotor_mass": (0.0015, 0.006),
    "supply_sag": (0.0, 0.25),
}


# ------------------------------------------------------------------------------------ targets
@dataclass(frozen=True)
class Targets:
    """What the fit aims at; validated on construction (ValueError names the problem)."""

    threshold: int
    duration: float
    n1: int
    unique1: int
    fit1: float
    n2: int
    new2: int | None
    fit2: float | None
    repeat_bins: tuple[int, int, int] | None
    repeat_duration: float
    repeat_same_bin: float | None
    source: str = ""

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], where: str = "targets") -> Targets:
        """Targets from a target file's mapping."""
        if not isinstance(d, Mapping):
            raise ValueError(f"{where}: expected an object")

        def need(m: Mapping[str, Any], key: str, ctx: str) -> Any:
            if not isinstance(m, Mapping) or key not in m:
                raise ValueError(f"{where}: missing figure {ctx}.{key}".replace(" .", " "))
            v = m[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{where}: {ctx}.{key} must be a number, got {v!r}")
            return v

        unknown = sorted(set(d) - {"format", "source", "threshold", "duration", "phase1",
                                   "random", "repeatability"})  # fmt: skip
        if unknown:
            raise ValueError(f"{where}: unknown keys {unknown}")
        if "phase1" not in d:
            raise ValueError(f"{where}: missing figure phase1 (trials, unique, mean_fitness)")
        threshold = int(d.get("threshold", 100))
        duration = float(d.get("duration", 10.0))
        p1 = d["phase1"]
        n1, u1, f1 = int(need(p1, "trials", "phase1")), need(p1, "unique", "phase1"), need(p1, "mean_fitness", "phase1")  # fmt: skip
        rnd = d.get("random")
        n2, u2, f2 = 0, None, None
        if rnd is not None:
            n2 = int(need(rnd, "trials", "random"))
            u2, f2 = need(rnd, "new_unique", "random"), need(rnd, "mean_fitness", "random")
        rep = d.get("repeatability")
        bins, rd, sb = None, duration, None
        if rep is not None:
            b = rep.get("bins") if isinstance(rep, Mapping) else None
            if not isinstance(b, (list, tuple)) or len(b) != 3 or not all(isinstance(v, int) and v >= 1 for v in b):  # fmt: skip
                raise ValueError(f"{where}: repeatability.bins must be 3 positive integers, got {b!r}")  # fmt: skip
            bins = (int(b[0]), int(b[1]), int(b[2]))
            rd = float(need(rep, "duration", "repeatability"))
            sb = float(need(rep, "same_bin", "repeatability"))
        t = cls(threshold, duration, n1, int(u1), float(f1), n2,
                None if u2 is None else int(u2), None if f2 is None else float(f2),
                bins, rd, sb, str(d.get("source", "")))  # fmt: skip
        t.check(where)
        return t

    def check(self, where: str) -> None:
        """Impossible figures -> ValueError naming them."""
        cells = 12 * 12 * 6
        if not 0 <= self.threshold <= 765:
            raise ValueError(f"{where}: threshold must be 0..765, got {self.threshold}")
        if not (0 < self.duration <= 120):
            raise ValueError(f"{where}: duration must be in (0, 120] s, got {self.duration}")
        if not 10 <= self.n1 <= 5000:
            raise ValueError(f"{where}: phase1.trials must be 10..5000, got {self.n1}")
        if not 1 <= self.unique1 <= min(self.n1, cells):
            raise ValueError(f"{where}: phase1.unique = {self.unique1} is impossible: it must be "
                             f"1..{min(self.n1, cells)} (at most one new bin per trial)")  # fmt: skip
        for name, f in (("phase1.mean_fitness", self.fit1), ("random.mean_fitness", self.fit2)):
            if f is not None and not 0.0 <= f <= 3.0:
                raise ValueError(f"{where}: {name} = {f} is impossible: fitness is 0..3")
        if self.new2 is not None:
            if not 10 <= self.n2 <= 5000:
                raise ValueError(f"{where}: random.trials must be 10..5000, got {self.n2}")
            if not 0 <= self.new2 <= min(self.n2, cells - self.unique1):
                raise ValueError(f"{where}: random.new_unique = {self.new2} is impossible: it "
                                 f"must be 0..{min(self.n2, cells - self.unique1)}")  # fmt: skip
        if self.repeat_same_bin is not None:
            if not 0.0 < self.repeat_same_bin <= 1.0:
                raise ValueError(f"{where}: repeatability.same_bin must be in (0, 1], got {self.repeat_same_bin}")  # fmt: skip
            if not 0 < self.repeat_duration <= 120:
                raise ValueError(f"{where}: repeatability.duration must be in (0, 120] s")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (a target file)."""
        d: dict[str, Any] = {"format": TARGET_FORMAT, "source": self.source,
                             "threshold": self.threshold, "duration": self.duration,
                             "phase1": {"trials": self.n1, "unique": self.unique1,
                                        "mean_fitness": self.fit1}}  # fmt: skip
        if self.new2 is not None:
            d["random"] = {"trials": self.n2, "new_unique": self.new2, "mean_fitness": self.fit2}
        if self.repeat_same_bin is not None and self.repeat_bins is not None:
            d["repeatability"] = {"bins": list(self.repeat_bins), "duration": self.repeat_duration,
                                  "same_bin": self.repeat_same_bin}  # fmt: skip
        return d


def load_targets(path: Path | None) -> Targets:
    """The target file at ``path`` (JSON or YAML), or the paper's figures."""
    if path is None:
        return Targets.from_mapping(PAPER_TARGETS, "paper targets")
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"targets file {path}: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"targets file {path}: neither JSON nor YAML: {exc}") from None
    return Targets.from_mapping(data, f"targets file {path}")


def targets_from_experiment(folder: Path, repeat: Targets | None = None) -> Targets:
    """A lab's own figures: phase 1 (and the random arm, if run) of an experiment's bags.

    Reads every trial bag under ``folder`` (or, if it has none, the planner's checkpointed
    records) and computes Table I's rows; the repeatability target is the paper's unless the
    lab gives its own file.
    """
    from tensegrity_qd.analysis.report import table_one
    from tensegrity_qd.io.messages import records_from_bags

    if not folder.is_dir():
        raise ValueError(f"experiment folder {folder} does not exist")
    records, _ = records_from_bags(folder)
    if not records:
        raise ValueError(f"experiment folder {folder}: no readable trial bag with a TrialRecord")
    rows = table_one(records)
    first = rows[0]
    random_row = next((r for r in rows[1:] if r.arm == "random" and "total" not in r.label), None)
    base = repeat or Targets.from_mapping(PAPER_TARGETS)
    d: dict[str, Any] = base.to_dict()
    d["source"] = f"experiment {folder} ({first.trials} phase-1 trials)"
    d["phase1"] = {"trials": first.trials, "unique": first.unique_behaviors,
                   "mean_fitness": round(first.mean_fitness_all, 4)}  # fmt: skip
    if random_row is not None and random_row.trials >= 10:
        d["random"] = {"trials": random_row.trials, "new_unique": random_row.unique_behaviors,
                       "mean_fitness": round(random_row.mean_fitness_all, 4)}  # fmt: skip
    else:
        d.pop("random", None)
    durations = {float(r.duration) for r in records if r.phase == "shared"}
    if len(durations) == 1:
        d["duration"] = durations.pop()
    return Targets.from_mapping(d, f"figures of {folder}")


# --------------------------------------------------------------------------------- measuring
@dataclass(frozen=True)
class EvalPlan:
    """How a candidate is measured (part of its key)."""

    base: str
    seeds: tuple[int, ...]
    n1: int
    n2: int  # 0: phase 1 only
    duration: float
    threshold: int
    repeat_sets: int
    repeats: int
    repeat_duration: float
    repeat_bins: tuple[int, int, int]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = asdict(self)
        d["seeds"], d["repeat_bins"] = list(self.seeds), list(self.repeat_bins)
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> EvalPlan:
        """Inverse of ``to_dict``."""
        return cls(str(d["base"]), tuple(int(s) for s in d["seeds"]), int(d["n1"]), int(d["n2"]),
                   float(d["duration"]), int(d["threshold"]), int(d["repeat_sets"]),
                   int(d["repeats"]), float(d["repeat_duration"]),
                   (int(d["repeat_bins"][0]), int(d["repeat_bins"][1]), int(d["repeat_bins"][2])))  # fmt: skip


def candidate_key(params: Mapping[str, float], plan: EvalPlan) -> str:
    """Stable file name of a (candidate, plan) pair."""
    text = json.dumps({"p": {k: round(float(v), 9) for k, v in sorted(params.items())},
                       "plan": plan.to_dict()}, sort_keys=True)  # fmt: skip
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _behave(params: Mapping[str, float], base: str) -> Callable[[tuple[int, int, int], int, float], tuple[float, float, float] | None]:  # fmt: skip
    from tensegrity_sim.physics import PhysicsFault, evaluate
    from tensegrity_sim.robots import build, load_robot

    robot = load_robot(base)
    config, noise = build(params, robot.config, robot.noise)

    def run(p: tuple[int, int, int], seed: int, duration: float) -> tuple[float, float, float] | None:  # fmt: skip
        try:
            out = evaluate(p, duration, seed=seed, noise=noise, config=config)
        except PhysicsFault:  # the candidate's robot does not even settle: every trial a fault
            return None
        return (out.dx, out.dy, out.dpsi) if out.ok else None

    return run


def _p(rng: np.random.Generator) -> tuple[int, int, int]:
    v = rng.integers(0, 256, size=3)
    return (int(v[0]), int(v[1]), int(v[2]))


def measure(params: Mapping[str, float], plan: EvalPlan) -> dict[str, Any]:
    """The random-trial figures and the same-bin probability of one candidate."""
    from tensegrity_qd.core.schedulers.repeatability import random_sets

    behave = _behave(params, plan.base)
    per_seed = []
    faults = trials = 0
    for s in plan.seeds:
        archive = Archive(GridSpec())
        fits1: list[float] = []
        fits2: list[float] = []
        unique1 = new2 = 0
        for k in range(plan.n1 + plan.n2):
            if k == plan.n1:
                unique1 = len(archive)
            p = _p(np.random.default_rng([s, 0, k] if k < plan.n1 else [s, 1, k]))
            if sum(p) < plan.threshold:
                continue
            trials += 1
            b = behave(p, s * 100_000 + k, plan.duration)
            if b is None:
                faults += 1
                continue
            before = len(archive)
            archive.add(p, b[0], b[1], b[2], k)
            (fits1 if k < plan.n1 else fits2).append(fitness(*b))
            if k >= plan.n1 and len(archive) > before:
                new2 += 1
        if plan.n2 == 0:
            unique1 = len(archive)
        row: dict[str, Any] = {"seed": s, "unique1": unique1,
                               "fit1": float(np.mean(fits1)) if fits1 else 0.0}  # fmt: skip
        if plan.n2:
            row |= {"new2": new2, "fit2": float(np.mean(fits2)) if fits2 else 0.0}
        per_seed.append(row)
    same_bin = None
    if plan.repeat_sets > 0:
        grid = Archive(GridSpec(bins=plan.repeat_bins))
        probs = []
        for i, p in enumerate(random_sets(plan.repeat_sets, plan.threshold, plan.seeds[0])):
            bins = []
            for r in range(plan.repeats):
                trials += 1
                b = behave(p, NOISE_REPEAT + plan.seeds[0] * 10_000 + i * 100 + r, plan.repeat_duration)  # fmt: skip
                if b is None:
                    faults += 1
                    continue
                bins.append(grid.index(*b)[0])
            n = len(bins)
            if n >= 2:
                same = sum(bins[a] == bins[c] for a in range(n) for c in range(a + 1, n))
                probs.append(same / (n * (n - 1) / 2))
        same_bin = float(np.mean(probs)) if probs else 0.0
    out: dict[str, Any] = {"per_seed": per_seed, "same_bin": same_bin, "trials": trials,
                           "faults": faults}  # fmt: skip
    for key in ("unique1", "fit1", "new2", "fit2"):
        vals = [r[key] for r in per_seed if key in r]
        if vals:
            out[key] = float(np.mean(vals))
    return out


def job_candidate(out: str, key: str, params: Mapping[str, float], plan_d: Mapping[str, Any]) -> str:  # fmt: skip
    """Measure one candidate; its result file is written once (resume skips it)."""
    path = Path(out) / "candidates" / f"{key}.json"
    if path.exists():
        return str(path)
    plan = EvalPlan.from_mapping(plan_d)
    result = measure(params, plan)
    _write_json(path, {"format": FORMAT, "key": key, "params": dict(params),
                       "plan": plan.to_dict(), "result": result})  # fmt: skip
    return str(path)


# --------------------------------------------------------------------------------------- loss
def tolerance(targets: Targets) -> dict[str, float]:
    """Per-figure tolerance (the scale of the loss and the convergence test)."""
    tol = {"unique1": max(4.0, 0.2 * targets.unique1), "fit1": 0.06}
    if targets.new2 is not None:
        tol |= {"new2": max(4.0, 0.2 * targets.new2), "fit2": 0.06}
    if targets.repeat_same_bin is not None:
        tol["same_bin"] = 0.1
    return tol


def goal(targets: Targets) -> dict[str, float]:
    """Target value per figure."""
    g = {"unique1": float(targets.unique1), "fit1": targets.fit1}
    if targets.new2 is not None and targets.fit2 is not None:
        g |= {"new2": float(targets.new2), "fit2": targets.fit2}
    if targets.repeat_same_bin is not None:
        g["same_bin"] = targets.repeat_same_bin
    return g


def errors(result: Mapping[str, Any], targets: Targets) -> dict[str, float]:
    """Signed error per figure in tolerance units (same_bin: its shortfall only)."""
    tol, g = tolerance(targets), goal(targets)
    e = {}
    for k in g:
        v = result.get(k)
        if v is None:
            continue
        d = (float(v) - g[k]) / tol[k]
        e[k] = min(0.0, d) if k == "same_bin" else d
    return e


def loss(result: Mapping[str, Any], targets: Targets) -> float:
    """Sum of squared tolerance-scaled errors, plus a fault penalty."""
    e = errors(result, targets)
    faults = float(result.get("faults", 0)) / max(1.0, float(result.get("trials", 1)))
    return float(sum(v * v for v in e.values()) + 100.0 * faults)


def converged(result: Mapping[str, Any], targets: Targets) -> tuple[bool, list[str]]:
    """Whether every figure of ``targets`` is measured and within tolerance; why not."""
    why = []
    e = errors(result, targets)
    for k in goal(targets):
        if k not in e:
            why.append(f"{k} not measured")
        elif abs(e[k]) > 1.0:
            why.append(f"{k} = {result[k]:.3g} vs target {goal(targets)[k]:.3g} (tolerance {tolerance(targets)[k]:.3g})")  # fmt: skip
    if result.get("faults", 0):
        why.append(f"{result['faults']} physics fault(s)")
    return not why, why


# ------------------------------------------------------------------------------------- search
@dataclass(frozen=True)
class SearchPlan:
    """The search's settings (stored in OUT/calibrate.json; a mismatch is refused)."""

    box: dict[str, tuple[float, float]]
    fixed: dict[str, float]
    screen: int = 10
    rounds: int = 2
    per_round: int = 5
    confirm: int = 2
    seed: int = 0


def _snap(name: str, v: float) -> float:
    from tensegrity_sim.robots import PARAMETERS

    return float(round(v)) if PARAMETERS[name].integer else float(round(v, 6))


def screen_points(plan: SearchPlan) -> list[dict[str, float]]:
    """The Sobol design of the first stage (deterministic in ``plan.seed``)."""
    from scipy.stats import qmc

    names = sorted(plan.box)
    if plan.screen < 1:
        return []
    with warnings.catch_warnings():  # any n is fine here (not only powers of 2)
        warnings.simplefilter("ignore", UserWarning)
        u = qmc.Sobol(len(names), scramble=True, seed=plan.seed).random(plan.screen)
    out = []
    for row in u:
        c = {n: _snap(n, plan.box[n][0] + x * (plan.box[n][1] - plan.box[n][0])) for n, x in zip(names, row, strict=True)}  # fmt: skip
        out.append({**plan.fixed, **c})
    return out


def perturb(best: Mapping[str, float], plan: SearchPlan, round_: int) -> list[dict[str, float]]:
    """``per_round`` Gaussian perturbations of ``best`` (scale 0.15 of the box, x0.6 per round)."""
    rng = np.random.default_rng([plan.seed, 7, round_])
    scale = 0.15 * 0.6 ** (round_ - 1)
    out = []
    for _ in range(plan.per_round):
        c = dict(best)
        for n in sorted(plan.box):
            lo, hi = plan.box[n]
            c[n] = _snap(n, float(np.clip(best[n] + rng.normal(0.0, scale * (hi - lo)), lo, hi)))
        out.append(c)
    return out


@dataclass
class Calibration:
    """Everything measured: candidates per stage and the chosen fit."""

    targets: Targets
    entries: list[dict[str, Any]]  # {"stage", "key", "params", "result", "loss"}
    best: dict[str, Any] | None
    converged: bool
    why: list[str]


def _run(out: Path, todo: Sequence[tuple[str, dict[str, float], EvalPlan]], ex_factory: Callable[[], Any],
         log: Callable[[str], None]) -> None:  # fmt: skip
    jobs: list[Job] = []
    for _stage, params, plan in todo:
        key = candidate_key(params, plan)
        if (out / "candidates" / f"{key}.json").exists() or any(j.key == key for j in jobs):
            continue
        jobs.append(Job(key, job_candidate, (str(out), key, params, plan.to_dict())))
    if not jobs:
        return
    ex = ex_factory()
    try:
        run_jobs(ex, jobs, lambda s: log(s.replace("[study]", "[calibrate]")))
    finally:
        ex.shutdown()


def _entry(out: Path, stage: str, params: Mapping[str, float], plan: EvalPlan, targets: Targets) -> dict[str, Any]:  # fmt: skip
    key = candidate_key(params, plan)
    d = _read_json(out / "candidates" / f"{key}.json")
    return {"stage": stage, "key": key, "params": d["params"], "result": d["result"],
            "loss": loss(d["result"], targets)}  # fmt: skip


def calibrate(
    out: Path, targets: Targets, search: SearchPlan, screen_plan: EvalPlan, confirm_plan: EvalPlan,
    ex_factory: Callable[[], Any], log: Callable[[str], None] = print, run: bool = True,
) -> Calibration:  # fmt: skip
    """Run (or, ``run=False``, only read) every stage; return what was measured."""
    entries: list[dict[str, Any]] = []

    def stage(name: str, cands: list[dict[str, float]], plan: EvalPlan) -> None:
        if run:
            _run(out, [(name, c, plan) for c in cands], ex_factory, log)
        for c in cands:
            if (out / "candidates" / f"{candidate_key(c, plan)}.json").exists():
                entries.append(_entry(out, name, c, plan, targets))

    stage("screen", screen_points(search), screen_plan)
    for r in range(1, search.rounds + 1):
        if not entries:
            break
        best = min(entries, key=lambda e: e["loss"])
        stage(f"round {r}", perturb(best["params"], search, r), screen_plan)
    ranked = sorted(entries, key=lambda e: e["loss"])
    seen: list[dict[str, float]] = []
    for e in ranked:
        if len(seen) >= search.confirm:
            break
        if e["params"] not in seen:
            seen.append(e["params"])
    confirm_entries: list[dict[str, Any]] = []
    if seen:
        n = len(entries)
        stage("confirm", seen, confirm_plan)
        confirm_entries = entries[n:]
    best_e = min(confirm_entries, key=lambda e: e["loss"]) if confirm_entries else None
    if best_e is None:
        return Calibration(targets, entries, None, False, ["no candidate was confirmed"])
    ok, why = converged(best_e["result"], targets)
    return Calibration(targets, entries, best_e, ok, why)


# ------------------------------------------------------------------------------------- output
def _fig(v: Any, digits: int) -> str:
    return "—" if v is None else f"{float(v):.{digits}f}"


def report_markdown(cal: Calibration, name: str) -> str:
    """The fit as Markdown: parameters, achieved vs target figures, every candidate."""
    t = cal.targets
    lines = [f"# Calibration of robot `{name}`", "",
             f"Targets: {t.source or 'custom'}; threshold {t.threshold}, {t.duration:g} s trials.", ""]  # fmt: skip
    if cal.best is not None:
        r = cal.best["result"]
        lines += ["| figure | target | achieved (mean over seeds) | per seed | tolerance |",
                  "|---|---:|---:|---|---:|"]  # fmt: skip
        tol = tolerance(t)
        labels = {"unique1": f"phase 1 ({t.n1} random): unique behaviors",
                  "fit1": "phase 1: mean fitness of all trials",
                  "new2": f"phase-2 random ({t.n2}): new unique behaviors",
                  "fit2": "phase-2 random: mean fitness of all trials",
                  "same_bin": f"same-bin probability of repeats ({'x'.join(map(str, t.repeat_bins or ()))}, {t.repeat_duration:g} s)"}  # fmt: skip
        for k, v in goal(t).items():
            per = ", ".join(_fig(s.get(k), 2 if "fit" in k else 0) for s in r["per_seed"]) if k != "same_bin" else "—"  # fmt: skip
            d = 2 if k in ("fit1", "fit2", "same_bin") else 0
            lines.append(f"| {labels[k]} | {_fig(v, d)} | {_fig(r.get(k), d if d else 1)} | {per} | ±{tol[k]:.{d}f} |")  # fmt: skip
        lines += ["", f"Physics faults: {r['faults']} of {r['trials']} trials. Loss {cal.best['loss']:.2f}.", "",
                  "Fitted parameters:", ""]  # fmt: skip
        lines += [f"- `{k}` = {v:g}" for k, v in sorted(cal.best["params"].items())]
        lines += ["", ("**Converged**: every figure within its tolerance." if cal.converged else
                       "**NOT converged**: " + "; ".join(cal.why) + ". No robot file was written.")]  # fmt: skip
    else:
        lines += ["No candidate confirmed yet."]
    lines += ["", "| stage | loss | unique1 | fit1 | new2 | fit2 | same-bin | faults | parameters |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for e in cal.entries:
        r = e["result"]
        ps = ", ".join(f"{k}={v:g}" for k, v in sorted(e["params"].items()))
        lines.append(f"| {e['stage']} | {e['loss']:.2f} | {_fig(r.get('unique1'), 1)} | {_fig(r.get('fit1'), 2)} | "
                     f"{_fig(r.get('new2'), 1)} | {_fig(r.get('fit2'), 2)} | {_fig(r.get('same_bin'), 2)} | {r['faults']} | {ps} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _read_plan(cal: Calibration) -> dict[str, Any]:
    best = cal.best or {}
    return {"candidates": len(cal.entries), "confirm_key": best.get("key", "")}


def write_model(cal: Calibration, name: str, base: str, path: Path) -> Path:
    """Write the fitted robot file (only a converged fit; never over ``v1``)."""
    from tensegrity_sim.robots import BUILTIN, Robot, build, load_robot, robot_to_dict

    if name == BUILTIN:
        raise ValueError(f"the built-in robot {BUILTIN!r} is never replaced; choose another --name")
    if cal.best is None or not cal.converged:
        raise ValueError("the fit did not converge: no robot file written")
    b = load_robot(base)
    config, noise = build(cal.best["params"], b.config, b.noise)
    r = cal.best["result"]
    fit = {"targets": cal.targets.to_dict(), "achieved": {k: r.get(k) for k in goal(cal.targets)},
           "per_seed": r["per_seed"], "plan": _read_plan(cal), "base": base,
           "parameters": dict(cal.best["params"])}  # fmt: skip
    robot = Robot(name, config, noise, f"fitted by `calibrate` to {cal.targets.source}", fit)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(robot_to_dict(robot), indent=2) + "\n")
    load_robot(str(path))  # read back: a file the registry cannot load is an error here
    return path


# --------------------------------------------------------------------------------- validation
#: Table I of the paper (physical robot): what the validation compares with.
PAPER_TABLE: dict[str, float] = {
    "phase1_unique": 27, "phase1_fit_all": 0.32, "phase1_fit_unique": 0.67,
    "mutation_new": 83, "mutation_fit_all": 0.75, "mutation_fit_unique": 0.97,
    "random_new": 44, "random_fit_all": 0.36, "random_fit_unique": 0.87,
    "mutation_total": 110, "random_total": 71, "mutation_total_fit_unique": 0.90,
    "mutation_total_fit_all": 0.66, "ratio": 83 / 44,
}  # fmt: skip
VALIDATION_LABELS: dict[str, str] = {
    "phase1_unique": "phase 1 (100 random): unique behaviors [fitted]",
    "phase1_fit_all": "phase 1: mean fitness of all trials [fitted]",
    "phase1_fit_unique": "phase 1: mean fitness of unique behaviors",
    "random_new": "phase 2 random (400): new unique behaviors [fitted]",
    "random_fit_all": "phase 2 random: mean fitness of all trials [fitted]",
    "random_fit_unique": "phase 2 random: mean fitness of new unique behaviors",
    "mutation_new": "phase 2 mutation (400): new unique behaviors",
    "mutation_fit_all": "phase 2 mutation: mean fitness of all trials",
    "mutation_fit_unique": "phase 2 mutation: mean fitness of new unique behaviors",
    "mutation_total": "mutation 500 total: unique behaviors",
    "random_total": "random 500 total: unique behaviors",
    "mutation_total_fit_unique": "mutation 500 total: mean fitness of unique behaviors",
    "mutation_total_fit_all": "mutation 500 total: mean fitness of all trials",
    "ratio": "mutation new / random new (goal >= 1.6)",
}


def table_of_seed(shared: Sequence[Sequence[Any]], random_arm: Sequence[Sequence[Any]],
                  mutation_arm: Sequence[Sequence[Any]]) -> dict[str, float]:  # fmt: skip
    """Table I's figures of one seed from a study's trials ([f1, f2, f3, status, dx, dy, dpsi, ...])."""
    from tensegrity_qd.cli.study import STATUS_OK

    def mean(v: Sequence[float]) -> float:
        return float(np.mean(v)) if len(v) else math.nan

    def fits(trials: Sequence[Sequence[Any]]) -> list[float]:
        return [fitness(t[4], t[5], t[6]) for t in trials if t[3] == STATUS_OK]

    def archive(trials: Sequence[Sequence[Any]]) -> Archive:
        a = Archive(GridSpec())
        for k, t in enumerate(trials):
            if t[3] == STATUS_OK:
                a.add((t[0], t[1], t[2]), t[4], t[5], t[6], k)
        return a

    a1 = archive(shared)
    before = {e.bin for e in a1.elites()}
    out = {"phase1_unique": float(len(a1)), "phase1_fit_all": mean(fits(shared)),
           "phase1_fit_unique": mean([e.fitness for e in a1.elites()])}  # fmt: skip
    for name, arm in (("random", random_arm), ("mutation", mutation_arm)):
        a = archive([*shared, *arm])
        new = [e.fitness for e in a.elites() if e.bin not in before]
        out[f"{name}_new"] = float(len(new))
        out[f"{name}_fit_all"] = mean(fits(arm))
        out[f"{name}_fit_unique"] = mean(new)
        out[f"{name}_total"] = float(len(a))
        if name == "mutation":
            out["mutation_total_fit_unique"] = mean([e.fitness for e in a.elites()])
            out["mutation_total_fit_all"] = mean(fits([*shared, *arm]))
    out["ratio"] = out["mutation_new"] / max(out["random_new"], 1.0)
    return out


def validate(out: Path, robot: str, seeds: Sequence[int], workers: int | None, dask: str | None,
             log: Callable[[str], None] = print, run: bool = True) -> tuple[str, dict[str, Any]]:  # fmt: skip
    """The paper's protocol (100 shared + 400 random + 400 mutation) on ``robot``, per seed.

    Runs as a ROS-free study under ``out`` (resumable); returns the side-by-side Markdown table
    (mean, sd and min..max over the seeds that finished) and the per-seed figures.
    """
    from tensegrity_qd.cli.study import RANDOM, StudyPlan, StudySettings, run_study

    settings = StudySettings(robot=robot)
    plan = StudyPlan((("paper", 100, 400),), (RANDOM, "gaussian"), tuple(seeds), 0, 0)
    if run:
        run_study(out, settings, plan, workers=workers, dask=dask, log=log)
    from tensegrity_qd.cli.study import _arm_trials

    per_seed: dict[int, dict[str, float]] = {}
    lengths: dict[int, int] = {}
    for s in seeds:
        try:
            shared = _read_json(out / "shared" / "paper" / f"seed{s}.json")["trials"]
            rnd = _arm_trials(out, "paper", RANDOM, s)  # an unfinished arm: its checkpoint
            mut = _arm_trials(out, "paper", "gaussian", s)
        except FileNotFoundError:
            continue
        n = min(len(rnd), len(mut))  # both arms compared at the length both reached
        if n == 0:
            continue
        per_seed[s] = table_of_seed(shared, rnd[:n], mut[:n])
        lengths[s] = n
    partial = {s: n for s, n in lengths.items() if n < 400}
    lines = [f"# Validation of robot `{robot}`: the paper's protocol, {len(per_seed)} seed(s) {sorted(per_seed)}", "",
             *([f"UNFINISHED seeds (phase-2 trials per arm so far; both arms cut to the same length, "
                f"the 400-trial figures are NOT reached): {partial}", ""] if partial else []),
             "ROS-free (`study`: shared phase 1, then 400 random vs 400 MAP-Elites gaussian mutation trials, "
             "10 s, threshold 100). [fitted]: figures the calibration was fitted to (on other seeds); "
             "the rest were not fitted.", "",
             "| figure | paper | simulated: mean | sd | min..max |", "|---|---:|---:|---:|---:|"]  # fmt: skip
    n2 = min(lengths.values()) if lengths else 400
    for k, full in VALIDATION_LABELS.items():
        label = full
        if n2 < 400:  # an unfinished validation: say how far the arms got
            label = full.replace("(400)", f"({n2} of 400 so far)").replace("500 total", f"{100 + n2} total")
        v = [d[k] for d in per_seed.values() if not math.isnan(d[k])]
        digits = 2 if ("fit" in k or k == "ratio") else 0
        paper = PAPER_TABLE[k]
        if v:
            sd = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
            lines.append(f"| {label} | {paper:.{digits}f} | {np.mean(v):.{max(digits, 1) if digits == 0 else digits}f} | "
                         f"{sd:.{digits if digits else 1}f} | {min(v):.{digits}f}..{max(v):.{digits}f} |")  # fmt: skip
        else:
            lines.append(f"| {label} | {paper:.{digits}f} | — | — | — |")
    md = "\n".join(lines) + "\n"
    return md, {"robot": robot, "per_seed": {str(k): v for k, v in per_seed.items()},
                "phase2_trials": {str(k): v for k, v in lengths.items()}, "paper": PAPER_TABLE}


# ---------------------------------------------------------------------------------------- CLI
def _assignments(items: Sequence[str], what: str, ranged: bool) -> dict[str, Any]:
    from tensegrity_sim.robots import check_parameter

    out: dict[str, Any] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"{what} {item!r}: expected NAME={'LOW:HIGH' if ranged else 'VALUE'}")
        try:
            if ranged:
                lo_s, colon, hi_s = value.partition(":")
                if not colon:
                    raise ValueError
                lo, hi = float(lo_s), float(hi_s)
            else:
                v = float(value)
        except ValueError:
            raise ValueError(f"{what} {item!r}: expected NAME={'LOW:HIGH' if ranged else 'VALUE'} with numbers") from None  # fmt: skip
        if ranged:
            check_parameter(name, lo)
            check_parameter(name, hi)
            if not lo < hi:
                raise ValueError(f"{what} {item!r}: LOW must be below HIGH")
            out[name] = (lo, hi)
        else:
            out[name] = check_parameter(name, v)
    return out


def parser() -> argparse.ArgumentParser:
    """Flags of `calibrate`."""
    desc = __doc__.split("\n\n")[0] if __doc__ else None
    p = argparse.ArgumentParser(prog="calibrate", description=desc,
                                epilog="Parameters (name: physical range): " + _param_help())  # fmt: skip
    p.add_argument("out", type=Path, help="calibration folder (created; re-running resumes)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--targets", type=Path, default=None,
                     help="target figures (JSON/YAML, format tensegrity_qd.calibration_targets/1; default: the paper's)")  # fmt: skip
    src.add_argument("--targets-from", type=Path, default=None, metavar="EXPERIMENT_DIR",
                     help="a lab's own figures: Table I's phase 1 (and random arm) from the experiment's trial bags")  # fmt: skip
    p.add_argument("--base", default="v1", help="robot the candidates start from (name or .json)")
    p.add_argument("--param", nargs="*", default=None, metavar="NAME=LOW:HIGH",
                   help=f"search box (default: {' '.join(f'{k}={a:g}:{b:g}' for k, (a, b) in DEFAULT_BOX.items())})")  # fmt: skip
    p.add_argument("--fix", nargs="*", default=[], metavar="NAME=VALUE", help="parameters held fixed")
    p.add_argument("--screen", type=int, default=10, help="Sobol candidates of the first stage")
    p.add_argument("--rounds", type=int, default=2, help="refinement rounds")
    p.add_argument("--per-round", type=int, default=5, help="candidates per refinement round")
    p.add_argument("--confirm", type=int, default=2, help="best candidates measured on the whole random protocol")  # fmt: skip
    p.add_argument("--seeds", type=int, nargs="+", default=[1000], help="calibration seeds of the screening stages")  # fmt: skip
    p.add_argument("--confirm-seeds", type=int, nargs="+", default=[1000, 1001])
    p.add_argument("--repeat-sets", type=int, default=4, help="parameter sets of the repeatability measure (0: none)")  # fmt: skip
    p.add_argument("--repeats", type=int, default=4, help="repeats per set")
    p.add_argument("--search-seed", type=int, default=0, help="seed of the Sobol design and perturbations")  # fmt: skip
    p.add_argument("--workers", type=int, default=None, help="local processes (default: cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None, help="dask.distributed scheduler")
    p.add_argument("--name", default="paper2020", help="name of the fitted robot")
    p.add_argument("--write-model", type=Path, default=None, metavar="PATH",
                   help="write the robot file here if (and only if) the fit converged")  # fmt: skip
    p.add_argument("--report-only", action="store_true", help="print the fit so far, run nothing")
    p.add_argument("--validate", metavar="ROBOT", default=None,
                   help="instead of fitting: run the paper's whole protocol on ROBOT (name or .json) "
                        "over --validate-seeds and print it beside the paper's Table I")  # fmt: skip
    p.add_argument("--validate-seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    return p


def _param_help() -> str:
    try:
        from tensegrity_sim.robots import PARAMETERS
    except ImportError:  # pragma: no cover - depends on the workspace
        return "(tensegrity_sim not importable)"
    return "; ".join(f"{p.name} {p.low:g}..{p.high:g} {p.unit}".rstrip() for p in PARAMETERS.values())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 converged, 2 bad input, 3 did not converge."""
    args = parser().parse_args(argv)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    if args.validate is not None:
        try:
            from tensegrity_sim.robots import load_robot

            load_robot(args.validate)
            if len(set(args.validate_seeds)) != len(args.validate_seeds) or min(args.validate_seeds) < 0:
                raise ValueError("--validate-seeds must be distinct non-negative integers")
            md, data = validate(args.out, args.validate, args.validate_seeds, args.workers,
                                args.dask, log, run=not args.report_only)  # fmt: skip
        except (ValueError, ImportError, FileNotFoundError) as exc:
            print(f"calibrate: error: {exc}", file=sys.stderr)
            return 2
        (args.out / "validation.md").write_text(md)
        _write_json(args.out / "validation.json", data)
        print(md)
        return 0
    try:
        from tensegrity_sim.robots import load_robot

        load_robot(args.base)
        targets = (targets_from_experiment(args.targets_from) if args.targets_from
                   else load_targets(args.targets))  # fmt: skip
        box = DEFAULT_BOX if args.param is None else _assignments(args.param, "--param", True)
        fixed = _assignments(args.fix, "--fix", False)
        if not box:
            raise ValueError("--param: nothing to fit")
        both = sorted(set(box) & set(fixed))
        if both:
            raise ValueError(f"parameters both searched and fixed: {both}")
        for flag in ("screen", "rounds", "per_round", "confirm", "repeat_sets", "repeats"):
            if getattr(args, flag) < 0:
                raise ValueError(f"--{flag.replace('_', '-')} must be >= 0")
        if args.repeat_sets and args.repeats < 2:
            raise ValueError("--repeats must be >= 2 (a same-bin pair needs two repeats)")
        if args.screen < 1 or args.confirm < 1:
            raise ValueError("--screen and --confirm must be >= 1")
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        if not args.name.isidentifier():
            raise ValueError(f"--name must be an identifier, got {args.name!r}")
        from tensegrity_sim.robots import BUILTIN

        if args.name == BUILTIN and args.write_model is not None:
            raise ValueError(f"--name: the built-in robot {BUILTIN!r} is never replaced; choose another name")  # fmt: skip
        if targets.repeat_same_bin is None or targets.repeat_bins is None:
            args.repeat_sets = 0
        rb = targets.repeat_bins or (12, 12, 6)
        common = dict(base=args.base, duration=targets.duration, threshold=targets.threshold,
                      repeat_sets=args.repeat_sets, repeats=args.repeats,
                      repeat_duration=targets.repeat_duration, repeat_bins=rb)  # fmt: skip
        screen_plan = EvalPlan(seeds=tuple(args.seeds), n1=targets.n1, n2=0, **common)  # type: ignore[arg-type]
        confirm_plan = EvalPlan(seeds=tuple(args.confirm_seeds), n1=targets.n1,
                                n2=targets.n2 if targets.new2 is not None else 0, **common)  # type: ignore[arg-type]
        search = SearchPlan(dict(box), dict(fixed), args.screen, args.rounds, args.per_round,
                            args.confirm, args.search_seed)  # fmt: skip
        args.out.mkdir(parents=True, exist_ok=True)
        meta = args.out / "calibrate.json"
        stored = {"format": FORMAT, "targets": targets.to_dict(),
                  "search": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(search).items()},
                  "screen_plan": screen_plan.to_dict(), "confirm_plan": confirm_plan.to_dict()}  # fmt: skip
        stored = json.loads(json.dumps(stored))
        if meta.exists() and _read_json(meta) != stored:
            raise ValueError(f"{args.out} holds a calibration with other settings; use a new OUT")
        _write_json(meta, stored)
        factory = (lambda: _DaskExecutor(args.dask)) if args.dask else (lambda: _LocalExecutor(args.workers))  # fmt: skip
        cal = calibrate(args.out, targets, search, screen_plan, confirm_plan, factory, log,
                        run=not args.report_only)  # fmt: skip
    except (ValueError, ImportError, FileNotFoundError) as exc:
        print(f"calibrate: error: {exc}", file=sys.stderr)
        return 2
    md = report_markdown(cal, args.name)
    (args.out / "calibration.md").write_text(md)
    summary = {"converged": cal.converged, "why": cal.why, "best": cal.best,
               "targets": targets.to_dict()}  # fmt: skip
    _write_json(args.out / "calibration.json", summary)
    print(md)
    if args.report_only:
        return 0
    if not cal.converged:
        print(f"calibrate: the fit did NOT converge ({'; '.join(cal.why)}); no robot file written, "
              "the default robot is unchanged", file=sys.stderr)  # fmt: skip
        return 3
    if args.write_model is not None:
        try:
            path = write_model(cal, args.name, args.base, args.write_model)
        except (ValueError, OSError) as exc:
            print(f"calibrate: error: {exc}", file=sys.stderr)
            return 2
        print(f"calibrate: wrote robot {args.name!r} to {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
