"""`study` command (ROS-free): compare emitters across protocols and seeds on the simulated robot.

    study OUT [--protocol paper ...] [--emitter random gaussian surrogate ...] [--seeds 0 1 2]
          [--union-trials 5000] [--repro-k 5] [--repro-seeds N] [--workers N | --dask ADDRESS]
          [--world physics|analytic] [--threshold 100] [--duration 10] [--report-only]

Every arm of a seed starts from the same shared first phase (the paper's N1 random trials, run
once per seed and cached), and trial ``k`` of every arm of a seed runs on the same physics noise
seed, so arms differ only by their emitter. Jobs (each writes one JSON result file under OUT;
a finished file is never recomputed, so a killed study resumes where it stopped; an arm job
also checkpoints every ``CHECKPOINT_EVERY`` trials and resumes mid-run by replaying ``tell``):

* ``shared/<protocol>/seed<S>.json``: the shared phase of a seed;
* ``arms/<protocol>/<emitter>/seed<S>.json``: one arm (``random`` is the paper's control);
* ``union/chunk<I>.json``: random trials for the reachable-bins estimate (cached across studies
  in the same OUT);
* ``repro/<protocol>/<emitter>/seed<S>.json``: each final elite re-run ``repro_k`` times on fresh
  noise seeds; its bin is *reproducible* when at least half the re-runs land in it; the corrected
  archive keeps each elite where the median of its re-runs lands (corrected bins, QD score).

An arm is an emitter, optionally with a noise-aware archive: ``gaussian@adaptive`` (adaptive
sampling: the arm re-runs promising parameter sets itself, inside its N2 trials), or
``gaussian@deep_grid`` (Deep-Grid).

Jobs run in parallel on local processes (``--workers``, default: the machine's cores) or on a
Dask cluster (``--dask tcp://HOST:PORT``; dask.distributed). The report (``study.md``,
``study.csv``, ``coverage.png`` with per-seed bands, ``trials.png`` showing where each
emitter's trials went) is rebuilt from the result files after every run, or alone with
``--report-only``.

Metrics per protocol and emitter (mean over seeds, with min..max): bins after 200/300/400/500
trials (budget slots, skipped ones included), phase-2 new bins as a ratio to random's from the
same shared trials, QD score, ask time per trial, trials needed to reach random's final
coverage, coverage as a share of the reachable bins (the union of the random pool and every
trial of every run), and reproducible coverage.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_qd.core.archive import Archive, GridSpec
from tensegrity_qd.core.corrected import correct, reruns_by_parameters
from tensegrity_qd.core.emitters import EMITTERS, make_emitter
from tensegrity_qd.core.stores import ARCHIVES, Store, check_archive, make_store

FORMAT = "tensegrity_qd.study/1"
RANDOM = "random"  # the paper's control arm: uniform random parameters
PROTOCOLS: dict[str, tuple[int, int]] = {"paper": (100, 400), "short": (50, 150)}
CHECKPOINT_EVERY = 25
UNION_CHUNK = 250
MILESTONES = (200, 300, 400, 500)
STATUS_OK, STATUS_SKIPPED, STATUS_FAILED = 0, 1, 2
# Noise-seed bases: trial k of seed s of every arm runs on NOISE_ARM + s * 100_000 + k.
NOISE_ARM = 0
NOISE_UNION = 50_000_000
NOISE_REPRO = 80_000_000
THRESHOLD_EMITTERS = ("iso_line", "curiosity", "surrogate", "noisy_surrogate", "bop_elites")


# ------------------------------------------------------------------------------------- worlds
def analytic_behavior(p: Sequence[int], noise_seed: int, noise: float = 0.01) -> tuple[float, float, float] | None:  # fmt: skip
    """A cheap analytic stand-in for the robot: smooth, many-to-one, noisy.

    Speeds below 40 stall (as the simulated motors do). Returns None (a fault) for no input.
    """
    u = np.where(np.asarray(p, dtype=np.float64) < 40, 0.0, np.asarray(p, dtype=np.float64) / 255)
    rng = np.random.default_rng([noise_seed, 0xA7A1])
    dx = 0.4 * (u[0] ** 3 - u[1] ** 3) + rng.normal(0.0, noise)
    dy = 0.4 * (u[1] ** 3 - u[2] ** 3) + rng.normal(0.0, noise)
    dpsi = math.pi * math.sin(3.0 * float(u.sum())) + rng.normal(0.0, 10 * noise)
    return (float(dx), float(dy), float(math.atan2(math.sin(dpsi), math.cos(dpsi))))


_ROBOTS: dict[str, Any] = {}  # per-process cache of loaded robots
#: the physics world's robot unless told otherwise (= tensegrity_sim.robots.DEFAULT_ROBOT, which
#: a test checks; named here so this module imports without tensegrity_sim)
DEFAULT_ROBOT = "paper2020"
#: the robot of a study folder that names none (written before robots had names)
LEGACY_ROBOT = "v1"


def physics_behavior(p: Sequence[int], noise_seed: int, duration: float, robot: str = DEFAULT_ROBOT) -> tuple[float, float, float] | None:  # fmt: skip
    """One trial of the simulated robot ``robot`` (MuJoCo, its default noise); None on a fault."""
    try:
        from tensegrity_sim.physics import evaluate
        from tensegrity_sim.robots import load_robot
    except ImportError as exc:  # pragma: no cover - depends on the workspace
        raise RuntimeError("study --world physics needs the tensegrity_sim package") from exc
    r = _ROBOTS.get(robot)
    if r is None:
        r = _ROBOTS[robot] = load_robot(robot)
    out = evaluate(tuple(int(v) for v in p), duration=duration, seed=int(noise_seed),
                   noise=r.noise, config=r.config)  # fmt: skip
    return (out.dx, out.dy, out.dpsi) if out.ok else None


def behavior_of(world: str, duration: float, robot: str = DEFAULT_ROBOT) -> Callable[[Sequence[int], int], tuple[float, float, float] | None]:  # fmt: skip
    """The p -> b function of a world."""
    if world == "analytic":
        return analytic_behavior
    if world.startswith("analytic:"):  # the stand-in with another noise level (m; dPsi x 10 rad)
        noise = float(world.partition(":")[2])
        return lambda p, s: analytic_behavior(p, s, noise)
    if world == "physics":
        return lambda p, s: physics_behavior(p, s, duration, robot)
    raise ValueError(f"unknown world {world!r}; expected 'physics' or 'analytic'")


# ----------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class StudySettings:
    """What every job of a study shares (stored in OUT/study.json; a mismatch is refused)."""

    world: str = "physics"
    duration: float = 10.0
    threshold: int = 100
    grid: GridSpec = field(default_factory=GridSpec)
    robot: str = DEFAULT_ROBOT  # the simulated robot (tensegrity_sim.robots), physics world only

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``robot`` only when not v1: older study folders stay valid)."""
        d = asdict(self)
        d["grid"] = self.grid.to_dict()
        if self.robot == LEGACY_ROBOT:
            del d["robot"]
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> StudySettings:
        """Inverse of ``to_dict``."""
        return cls(str(d["world"]), float(d["duration"]), int(d["threshold"]),
                   GridSpec.from_mapping(d["grid"]), str(d.get("robot", LEGACY_ROBOT)))  # fmt: skip


def parse_protocol(text: str) -> tuple[str, int, int]:
    """``paper``, ``short`` or ``NAME:N1+N2`` -> (name, N1, N2)."""
    if text in PROTOCOLS:
        return (text, *PROTOCOLS[text])
    name, sep, budget = text.partition(":")
    n1, plus, n2 = budget.partition("+")
    if not sep or not plus or not name.isidentifier() or not (n1.isdigit() and n2.isdigit()):
        raise ValueError(f"protocol {text!r}: expected one of {sorted(PROTOCOLS)} or NAME:N1+N2")
    if int(n1) < 1 or int(n2) < 1:
        raise ValueError(f"protocol {text!r}: N1 and N2 must be positive")
    return (name, int(n1), int(n2))


# --------------------------------------------------------------------------------- file utils
def _write_json(path: Path, data: Any) -> None:
    """Atomic write (a crash never leaves a half-written result file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data))
    tmp.replace(path)


def _read_json(path: Path) -> Any:
    return json.loads(path.read_text())


Trial = list[Any]  # [f1, f2, f3, status, dx, dy, dpsi, ask_seconds]


def _trial(p: Sequence[int], b: tuple[float, float, float] | None, skipped: bool, ask_s: float) -> Trial:  # fmt: skip
    if skipped:
        return [int(p[0]), int(p[1]), int(p[2]), STATUS_SKIPPED, 0.0, 0.0, 0.0, ask_s]
    if b is None:
        return [int(p[0]), int(p[1]), int(p[2]), STATUS_FAILED, 0.0, 0.0, 0.0, ask_s]
    return [int(p[0]), int(p[1]), int(p[2]), STATUS_OK, b[0], b[1], b[2], ask_s]


def _random_p(rng: np.random.Generator) -> tuple[int, int, int]:
    v = rng.integers(0, 256, size=3)
    return (int(v[0]), int(v[1]), int(v[2]))


def _run_trial(
    p: tuple[int, int, int], noise_seed: int, settings: StudySettings,
    behave: Callable[[Sequence[int], int], tuple[float, float, float] | None], ask_s: float,
) -> Trial:  # fmt: skip
    if sum(p) < settings.threshold:
        return _trial(p, None, True, ask_s)
    return _trial(p, behave(p, noise_seed), False, ask_s)


def _random_trials(
    settings_d: Mapping[str, Any], n: int, rng_key: tuple[int, int], noise_base: int
) -> list[Trial]:
    """Trials k = 0..n-1 of uniform random p (rng [*rng_key, k], noise seed noise_base + k)."""
    settings = StudySettings.from_mapping(settings_d)
    behave = behavior_of(settings.world, settings.duration, settings.robot)
    return [
        _run_trial(
            _random_p(np.random.default_rng([*rng_key, k])), noise_base + k, settings, behave, 0.0
        )
        for k in range(n)
    ]


# ------------------------------------------------------------------------------------- jobs
def job_shared(out: str, settings_d: Mapping[str, Any], protocol: str, n1: int, seed: int) -> str:
    """The shared first phase of one seed: N1 uniform random trials."""
    path = Path(out) / "shared" / protocol / f"seed{seed}.json"
    if path.exists():
        return str(path)
    trials = _random_trials(settings_d, n1, (seed, 0), NOISE_ARM + seed * 100_000)
    _write_json(path, {"format": FORMAT, "protocol": protocol, "seed": seed, "trials": trials})
    return str(path)


def arm_kind(arm: str) -> tuple[str, str]:
    """An arm's (emitter, archive kind): ``EMITTER`` (the paper's grid) or ``EMITTER@ARCHIVE[:OPTS]``."""
    emitter, _, kind = arm.partition("@")
    return emitter, kind.partition(":")[0] or "grid"


def arm_options(arm: str) -> dict[str, int | float]:
    """The archive options of ``EMITTER@ARCHIVE:key=value,...`` (numbers), ``{}`` without."""
    text = arm.partition("@")[2].partition(":")[2]
    options: dict[str, int | float] = {}
    for item in filter(None, text.split(",")):
        key, _, value = (part.strip() for part in item.partition("="))
        try:
            options[key] = int(value) if value.lstrip("-").isdigit() else float(value)
        except ValueError:
            options[key] = math.nan
        if not key or not math.isfinite(options[key]):
            raise ValueError(f"arm {arm!r}: archive option {item!r} is not key=number")
    return options


def check_arm(arm: str, threshold: int) -> None:
    """ValueError naming an unknown emitter or archive, or an archive the emitter cannot use."""
    emitter, kind = arm_kind(arm)
    if emitter != RANDOM and emitter not in EMITTERS:
        raise ValueError(f"unknown emitter {emitter!r} in arm {arm!r}; valid: {[RANDOM, *sorted(EMITTERS)]}")  # fmt: skip
    if kind not in ARCHIVES:
        raise ValueError(f"unknown archive {kind!r} in arm {arm!r}; valid: {sorted(ARCHIVES)}")
    if emitter == RANDOM and kind != "grid":
        raise ValueError(f"arm {arm!r}: the random control keeps the paper's grid archive")
    if emitter != RANDOM:
        make_emitter(emitter, **emitter_options(emitter, threshold))
        check_archive(kind, arm_options(arm), emitter)


def arm_store(arm: str, grid: GridSpec) -> Store:
    """A fresh archive store of an arm (its options from ``EMITTER@ARCHIVE:key=value``)."""
    return make_store(arm_kind(arm)[1], grid, arm_options(arm))


def _add(archive: Archive | Store, t: Trial, trial_id: int) -> tuple[bool, float | None]:
    """Offer an OK trial to an archive or store; (new bin in the reported archive?, fitness)."""
    if t[3] != STATUS_OK:
        return False, None
    def reported() -> Archive:
        return archive if isinstance(archive, Archive) else archive.archive

    before = len(reported())
    r = archive.add((t[0], t[1], t[2]), t[4], t[5], t[6], trial_id)
    return len(reported()) > before, r.fitness


def _behavior(t: Trial) -> tuple[float, float, float] | None:
    return (float(t[4]), float(t[5]), float(t[6])) if t[3] == STATUS_OK else None


def emitter_options(emitter: str, threshold: int) -> dict[str, Any]:
    """Options a study gives an emitter: the skip threshold where the emitter takes one."""
    return {"threshold": threshold} if emitter in THRESHOLD_EMITTERS else {}


def job_arm(
    out: str,
    settings_d: Mapping[str, Any],
    protocol: str,
    n1: int,
    n2: int,
    emitter: str,
    seed: int,
) -> str:
    """One arm: the seed's shared phase, then N2 trials proposed by ``emitter`` (or random).

    ``emitter`` may name an archive kind too (``gaussian@adaptive``): the arm's store then asks
    for its re-runs before the emitter proposes, each one of the N2 trials.
    """
    path = Path(out) / "arms" / protocol / emitter / f"seed{seed}.json"
    if path.exists():
        return str(path)
    settings = StudySettings.from_mapping(settings_d)
    behave = behavior_of(settings.world, settings.duration, settings.robot)
    shared = _read_json(Path(out) / "shared" / protocol / f"seed{seed}.json")["trials"]
    store = arm_store(emitter, settings.grid)
    name = arm_kind(emitter)[0]
    em = None if name == RANDOM else make_emitter(name, **emitter_options(name, settings.threshold))  # fmt: skip
    for k, t in enumerate(shared):
        _, f = _add(store, t, k)
        if em is not None:
            em.tell((t[0], t[1], t[2]), _behavior(t), f, store.archive)
    partial = path.with_suffix(".partial.json")
    trials: list[Trial] = _read_json(partial)["trials"] if partial.exists() else []
    for j, t in enumerate(trials):  # resume: replay tell in order
        _, f = _add(store, t, n1 + j)
        if em is not None:
            em.tell((t[0], t[1], t[2]), _behavior(t), f, store.archive)
    for j in range(len(trials), n2):
        k = n1 + j
        rng = np.random.default_rng([seed, 1, k])
        t0 = time.perf_counter()
        again = store.next_reevaluation()
        if again is not None:
            p = again[0]
        else:
            p = _random_p(rng) if em is None else em.ask(store.archive, rng)
        ask_s = time.perf_counter() - t0
        t = _run_trial(p, NOISE_ARM + seed * 100_000 + k, settings, behave, ask_s)
        _, f = _add(store, t, k)
        if em is not None:
            em.tell(p, _behavior(t), f, store.archive)
        trials.append(t)
        if (j + 1) % CHECKPOINT_EVERY == 0 and j + 1 < n2:
            _write_json(partial, {"trials": trials})
    _write_json(path, {"format": FORMAT, "protocol": protocol, "emitter": emitter, "seed": seed,
                       "n_shared": n1, "trials": trials})  # fmt: skip
    partial.unlink(missing_ok=True)
    return str(path)


def job_union(out: str, settings_d: Mapping[str, Any], chunk: int) -> str:
    """UNION_CHUNK uniform random trials of the reachable-bins pool."""
    path = Path(out) / "union" / f"chunk{chunk}.json"
    if path.exists():
        return str(path)
    trials = _random_trials(settings_d, UNION_CHUNK, (chunk, 2), NOISE_UNION + chunk * UNION_CHUNK)
    _write_json(path, {"format": FORMAT, "chunk": chunk, "trials": trials})
    return str(path)


def final_archive(shared: list[Trial], trials: list[Trial], grid: GridSpec, arm: str = RANDOM) -> Archive:  # fmt: skip
    """The (reported) archive an arm ends with."""
    store = arm_store(arm, grid)
    for k, t in enumerate([*shared, *trials]):
        _add(store, t, k)
    return store.archive


def _arm_trials(out: Path, protocol: str, emitter: str, seed: int) -> list[Trial]:
    """The arm's trials: the finished file, else its latest checkpoint (a study stopped early)."""
    base = out / "arms" / protocol / emitter / f"seed{seed}"
    final, partial = base.with_suffix(".json"), base.with_suffix(".partial.json")
    if final.exists():
        return list(_read_json(final)["trials"])
    if partial.exists():
        return list(_read_json(partial)["trials"])
    raise FileNotFoundError(f"no results for arm {protocol}/{emitter}/seed{seed} under {out}")


def job_repro(
    out: str, settings_d: Mapping[str, Any], protocol: str, emitter: str, seed: int, k: int,
    sample: int = 0,
) -> str:  # fmt: skip
    """Re-run the final (reported) elites of an arm ``k`` times each on fresh noise seeds.

    ``sample`` > 0 re-runs that many elites drawn at random (an estimate, for expensive worlds).
    Each row keeps the re-runs' behaviors (the corrected archive is built from them).
    """
    settings = StudySettings.from_mapping(settings_d)
    shared = _read_json(Path(out) / "shared" / protocol / f"seed{seed}.json")["trials"]
    arm = _arm_trials(Path(out), protocol, emitter, seed)
    name = f"seed{seed}_k{k}_n{len(shared) + len(arm)}" + (f"_s{sample}" if sample else "")
    path = Path(out) / "repro" / protocol / emitter / f"{name}.json"
    if path.exists():
        return str(path)
    behave = behavior_of(settings.world, settings.duration, settings.robot)
    archive = final_archive(shared, arm, settings.grid, emitter)
    elites = archive.elites()
    chosen = list(range(len(elites)))
    if 0 < sample < len(elites):
        chosen = sorted(int(i) for i in np.random.default_rng([seed, 3]).choice(len(elites), sample, replace=False))  # fmt: skip
    rows = []
    for i in chosen:
        e = elites[i]
        hits = 0
        runs: list[list[float] | None] = []
        for r in range(k):
            b = behave(e.parameters, NOISE_REPRO + seed * 1_000_000 + i * 100 + r)
            runs.append(None if b is None else [float(v) for v in b])
            if b is not None and archive.index(*b)[0] == e.bin:
                hits += 1
        rows.append([e.bin, list(e.parameters), hits, runs])
    _write_json(path, {"format": FORMAT, "k": k, "elites_total": len(elites), "trials": len(shared) + len(arm), "elites": rows})  # fmt: skip
    return str(path)


# --------------------------------------------------------------------------------- executors
class _DaskExecutor:
    """The subset of concurrent.futures.Executor the study uses, on a dask.distributed Client."""

    def __init__(self, address: str) -> None:
        from dask.distributed import Client

        self.client = Client(address)  # type: ignore[no-untyped-call]

    @property
    def slots(self) -> int:
        """Jobs the cluster runs at once (its worker threads)."""
        return max(1, sum(self.client.nthreads().values()))  # type: ignore[no-untyped-call]

    def submit(self, fn: Callable[..., str], *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False)

    def wait_one(self, futures: Iterable[Any]) -> set[Any]:
        from dask.distributed import wait

        return set(wait(list(futures), return_when="FIRST_COMPLETED").done)  # type: ignore[no-untyped-call]

    def shutdown(self) -> None:
        self.client.close()  # type: ignore[no-untyped-call]


class _LocalExecutor:
    """Local worker processes."""

    def __init__(self, workers: int | None) -> None:
        self.slots = workers or os.cpu_count() or 1
        self.pool = cf.ProcessPoolExecutor(max_workers=self.slots)

    def submit(self, fn: Callable[..., str], *args: Any) -> Any:
        return self.pool.submit(fn, *args)

    def wait_one(self, futures: Iterable[Any]) -> set[Any]:
        return set(cf.wait(list(futures), return_when=cf.FIRST_COMPLETED).done)

    def shutdown(self) -> None:
        self.pool.shutdown(cancel_futures=True)


@dataclass(frozen=True)
class Job:
    """One result file to produce: ``fn(*args)`` once every job in ``after`` is done."""

    key: str
    fn: Callable[..., str]
    args: tuple[Any, ...]
    after: tuple[str, ...] = ()


@dataclass(frozen=True)
class StudyPlan:
    """What to run."""

    protocols: tuple[tuple[str, int, int], ...]
    emitters: tuple[str, ...]
    seeds: tuple[int, ...]
    union_trials: int = 5000
    repro_k: int = 5
    repro_seeds: int = 1
    repro_sample: int = 0

    def jobs(self, out: str, settings_d: Mapping[str, Any]) -> list[Job]:
        """Every job, in priority order.

        Seed by seed (shared phase, its arms, then, for the first ``repro_seeds`` seeds, the
        re-runs of its arms' elites), the union pool last: a long study stopped early has whole
        seeds with their corrected metrics.
        """
        jobs: list[Job] = []
        for i, s in enumerate(self.seeds):
            for name, n1, n2 in self.protocols:
                shared = f"shared/{name}/{s}"
                jobs.append(Job(shared, job_shared, (out, settings_d, name, n1, s)))
                for em in self.emitters:
                    arm_args = (out, settings_d, name, n1, n2, em, s)
                    jobs.append(Job(f"arm/{name}/{em}/{s}", job_arm, arm_args, (shared,)))
            if self.repro_k > 0 and i < self.repro_seeds:
                for name, _, _ in self.protocols:
                    for em in self.emitters:
                        rep_args = (out, settings_d, name, em, s, self.repro_k, self.repro_sample)
                        jobs.append(Job(f"repro/{name}/{em}/{s}", job_repro, rep_args, (f"arm/{name}/{em}/{s}",)))  # fmt: skip
        for c in range(math.ceil(self.union_trials / UNION_CHUNK)):
            jobs.append(Job(f"union/{c}", job_union, (out, settings_d, c)))
        return jobs


def run_jobs(ex: Any, jobs: Sequence[Job], log: Callable[[str], None] = print) -> list[str]:
    """Run ``jobs`` on ``ex``, at most ``ex.slots`` at once, the first ready one first.

    The first failure is raised (the caller's ``shutdown`` cancels the rest).
    """
    done: set[str] = set()
    results: list[str] = []
    todo = list(jobs)
    running: dict[Any, Job] = {}
    while todo or running:
        for job in list(todo):
            if len(running) >= ex.slots:
                break
            if all(a in done for a in job.after):
                running[ex.submit(job.fn, *job.args)] = job
                todo.remove(job)
        if not running:
            missing = sorted({a for j in todo for a in j.after} - done - {j.key for j in todo})
            raise RuntimeError(f"study: jobs wait for unknown jobs {missing}")
        for fut in ex.wait_one(running):
            job = running.pop(fut)
            results.append(fut.result())
            done.add(job.key)
            log(f"[study] done {job.key} ({len(done)}/{len(jobs)})")
    return results


def run_study(
    out: Path, settings: StudySettings, plan: StudyPlan, workers: int | None = None,
    dask: str | None = None, log: Callable[[str], None] = print,
) -> None:  # fmt: skip
    """Run every missing job (finished result files are kept: a re-run resumes)."""
    out.mkdir(parents=True, exist_ok=True)
    meta = out / "study.json"
    if meta.exists():
        stored = StudySettings.from_mapping(_read_json(meta)["settings"])
        if stored != settings:
            raise ValueError(f"{out} holds a study with other settings {stored}; use a new OUT")
    else:
        _write_json(meta, {"format": FORMAT, "settings": settings.to_dict()})
    ex: Any = _DaskExecutor(dask) if dask else _LocalExecutor(workers)
    try:
        run_jobs(ex, plan.jobs(str(out), settings.to_dict()), log)
    finally:
        ex.shutdown()


# ------------------------------------------------------------------------------------ metrics
@dataclass
class ArmResult:
    """One arm, loaded (``partial``: from the checkpoint of an unfinished arm)."""

    protocol: str
    emitter: str
    seed: int
    n_shared: int
    shared: list[Trial]
    trials: list[Trial]
    partial: bool = False


def load_arms(out: Path) -> list[ArmResult]:
    """Every arm under OUT: finished ones, and the checkpoints of unfinished ones."""
    arms = []
    for path in sorted((out / "arms").glob("*/*/seed*.json")):
        partial = path.name.endswith(".partial.json")
        if partial and path.with_name(path.name.replace(".partial", "")).exists():
            continue
        protocol, emitter = path.parent.parent.name, path.parent.name
        seed = int(path.name.split(".")[0].removeprefix("seed"))
        shared = _read_json(out / "shared" / protocol / f"seed{seed}.json")["trials"]
        trials = _read_json(path)["trials"]
        arms.append(ArmResult(protocol, emitter, seed, len(shared), shared, trials, partial))
    return arms


def coverage_curve(arm: ArmResult, grid: GridSpec) -> np.ndarray:
    """Bins of the reported archive after each trial (index i: after i + 1 trials, shared too)."""
    store = arm_store(arm.emitter, grid)
    curve = []
    for k, t in enumerate([*arm.shared, *arm.trials]):
        _add(store, t, k)
        curve.append(len(store.archive))
    return np.array(curve)


def corrected_of(arm: ArmResult, grid: GridSpec, repro: Mapping[str, Any]) -> tuple[float, float, float, int, int, int]:  # fmt: skip
    """An arm's corrected bins, QD score, reproducing share, elites checked, reported, k."""
    archive = final_archive(arm.shared, arm.trials, grid, arm.emitter)
    runs = [(tuple(p), None if b is None else (b[0], b[1], b[2])) for _, p, _, bs in repro["elites"] for b in bs]  # fmt: skip
    c = correct(archive, reruns_by_parameters(runs))  # type: ignore[arg-type]
    return (float(len(c.archive)), c.qd_score, c.reproduce_share, c.checked, c.reported, c.k)


def bins_of(trials: Iterable[Trial], archive: Archive) -> set[int]:
    """Flat bins hit by OK trials."""
    return {archive.index(t[4], t[5], t[6])[0] for t in trials if t[3] == STATUS_OK}


def summarise(out: Path, settings: StudySettings) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Per (protocol, emitter) rows of metrics, and study-wide facts (reachable bins...)."""
    arms = load_arms(out)
    probe = Archive(settings.grid)
    union_trials: list[Trial] = []
    for path in sorted((out / "union").glob("chunk*.json")):
        union_trials += _read_json(path)["trials"]
    pool = bins_of(union_trials, probe)
    reachable = set(pool)
    for a in arms:
        reachable |= bins_of([*a.shared, *a.trials], probe)
    by_seed_reach: dict[int, set[int]] = {}
    for a in arms:  # what any arm of one seed reached (the pool too): that seed's ceiling
        by_seed_reach.setdefault(a.seed, set(pool)).update(bins_of([*a.shared, *a.trials], probe))
    facts = {"union_trials": len(union_trials), "union_bins": len(pool),
             "reachable_bins": len(reachable), "arms": len(arms),
             "reachable_by_seed": {s: len(b) for s, b in sorted(by_seed_reach.items())}}  # fmt: skip
    curves = {(a.protocol, a.emitter, a.seed): coverage_curve(a, settings.grid) for a in arms}
    rows = []
    for protocol, emitter in sorted({(a.protocol, a.emitter) for a in arms}):
        mine = [a for a in arms if (a.protocol, a.emitter) == (protocol, emitter)]
        row: dict[str, Any] = {"protocol": protocol, "emitter": emitter, "seeds": len(mine),
                               "partial": sum(a.partial for a in mine)}  # fmt: skip
        lengths = [len(curves[(protocol, emitter, a.seed)]) for a in mine]
        row["trials"] = _stat(lengths)
        for m in MILESTONES:
            vals = [curves[(protocol, emitter, a.seed)][m - 1] for a, n in zip(mine, lengths, strict=True) if m <= n]  # fmt: skip
            row[f"bins@{m}"] = _stat(vals)
        finals = [float(curves[(protocol, emitter, a.seed)][-1]) for a in mine]
        row["bins_final"] = _stat(finals)
        row["reachable_share"] = _stat([f / max(len(reachable), 1) for f in finals])
        ratios, to_random, qd, asks, skipped = [], [], [], [], []
        per_seed: dict[int, dict[str, Any]] = {}  # per-seed figures (tests/benchmarks/uqd_seeds.py)
        for a in mine:
            c = curves[(protocol, emitter, a.seed)]
            per_seed[a.seed] = {"trials": len(c), "bins_final": int(c[-1]), "partial": a.partial,
                               "bins@500": int(c[499]) if len(c) >= 500 else None}  # fmt: skip
            rnd = curves.get((protocol, RANDOM, a.seed))
            if rnd is not None:
                n = min(len(c), len(rnd))  # compare at the length both arms reached
                new_rnd = rnd[n - 1] - rnd[a.n_shared - 1]
                ratios.append((c[n - 1] - c[a.n_shared - 1]) / max(new_rnd, 1))
                hit = np.flatnonzero(c >= rnd[n - 1])
                to_random.append(float(hit[0] + 1) if len(hit) else math.nan)
                per_seed[a.seed]["trials_to_random_final"] = to_random[-1]
            qd.append(final_archive(a.shared, a.trials, settings.grid, a.emitter).stats.qd_score)
            asks.append(float(np.mean([t[7] for t in a.trials])) if a.trials else math.nan)
            skipped.append(sum(t[3] == STATUS_SKIPPED for t in a.trials))
        row["new_vs_random"] = _stat(ratios)
        row["trials_to_random_final"] = _stat(to_random)
        row["qd_score"] = _stat(qd)
        row["ask_s"] = _stat(asks)
        row["skipped"] = _stat(skipped)
        latest: dict[int, dict[str, Any]] = {}
        for path in sorted((out / "repro" / protocol / emitter).glob("seed*_k*.json")):
            d = _read_json(path)
            seed = int(path.name.split("_")[0].removeprefix("seed"))
            if seed not in latest or int(d["trials"]) >= int(latest[seed]["trials"]):
                latest[seed] = d
        repro, corr = [], []
        by_seed = {a.seed: a for a in mine}
        for seed, d in sorted(latest.items()):
            k = int(d["k"])
            good = sum(1 for e in d["elites"] if e[2] >= k / 2)
            entry = (good, len(d["elites"]), k, int(d["elites_total"]))
            if seed in by_seed and all(len(e) > 3 for e in d["elites"]) and int(d["trials"]) == len(by_seed[seed].shared) + len(by_seed[seed].trials):  # fmt: skip
                got = corrected_of(by_seed[seed], settings.grid, d)
                corr.append(got)
                per_seed[seed].update(zip(("corrected_bins", "corrected_qd", "reproduce_share", "checked", "reported", "k"), got, strict=True))  # fmt: skip
                entry = (round(got[2] * got[3]) if got[3] else 0, got[3], k, got[4])  # this grid
            repro.append(entry)
        row["repro"] = repro
        row["corrected_bins"] = _stat([x[0] for x in corr]) if corr else None
        row["corrected_qd"] = _stat([x[1] for x in corr]) if corr else None
        row["reproduce_share"] = _stat([x[2] for x in corr]) if corr else None
        row["corrected_detail"] = corr
        row["by_seed"] = per_seed
        rows.append(row)
    return rows, facts


def _stat(vals: Sequence[float]) -> dict[str, float] | None:
    v = [float(x) for x in vals if not (isinstance(x, float) and math.isnan(x))]
    if not vals:
        return None
    return {"mean": float(np.mean(v)) if v else math.nan, "min": float(min(v)) if v else math.nan,
            "max": float(max(v)) if v else math.nan, "n": len(v), "of": len(vals)}  # fmt: skip


def _percent(s: dict[str, float] | None) -> dict[str, float] | None:
    if s is None:
        return None
    return {k: (v * 100 if k in ("mean", "min", "max") else v) for k, v in s.items()}


def _fmt(s: dict[str, float] | None, digits: int = 0) -> str:
    if s is None:
        return "—"
    if s["n"] == 0:
        return f"never (0/{s['of']})"
    text = f"{s['mean']:.{digits}f}"
    if s["of"] > 1:
        text += f" ({s['min']:.{digits}f}–{s['max']:.{digits}f})"
    if s["n"] < s["of"]:
        text += f" [{s['n']}/{s['of']} seeds]"
    return text


STAY_GRIDS = ((12, 12, 6), (12, 12, 3), (6, 6, 6), (6, 6, 3), (4, 4, 2))  # + the study's own


def bin_stay(out: Path, settings: StudySettings) -> list[str]:
    """Markdown lines: how often two re-runs of one elite share a bin, per candidate grid.

    The grids: ``STAY_GRIDS`` and the study's own (``--grid``).

    Over every re-run elite of every arm (the repeat data the re-run measure gives): the
    probability that two re-runs of the same parameters land in the same bin (the repeatability
    study's same-bin probability), mean and best over the elites, and the share of elites at
    least 0.5: an elite whose pair probability is p reproduces its bin with about that chance,
    so these bound the reproducing share any archive can report on that grid.
    """
    from tensegrity_qd.analysis.repeatability import RepeatOutcome, same_bin_probability

    groups: dict[tuple[int, int, int], list[RepeatOutcome]] = {}
    for path in sorted((out / "repro").glob("*/*/seed*_k*.json")):
        for row in _read_json(path)["elites"]:
            if len(row) < 4:
                continue
            p = (int(row[1][0]), int(row[1][1]), int(row[1][2]))
            for b in row[3]:
                if b is not None:
                    groups.setdefault(p, []).append(RepeatOutcome(p, settings.duration, *b))
    groups = {p: g for p, g in groups.items() if len(g) >= 2}
    if not groups:
        return []
    g0 = settings.grid
    lines = ["", f"Bin stay (repeat data: {len(groups)} parameter sets, "
             f"{sum(len(g) for g in groups.values())} re-runs): probability that two re-runs of one "
             "elite land in the same bin", "",
             "| grid | bins | mean | best | elites with p >= 0.5 |", "|---|---:|---:|---:|---:|"]  # fmt: skip
    for bins in dict.fromkeys([*STAY_GRIDS, g0.bins]):
        archive = Archive(GridSpec(bins, g0.lower, g0.upper, g0.fitness_mode, g0.fitness_norm))
        ps = np.array([same_bin_probability(g, archive) for g in groups.values()])
        lines.append(f"| {'x'.join(map(str, bins))} | {archive.spec.cells} | {ps.mean():.2f} | "
                     f"{ps.max():.2f} | {100 * (ps >= 0.5).mean():.0f} % |")  # fmt: skip
    return lines


def write_report(out: Path, settings: StudySettings, dest: Path | None = None) -> str:
    """study.md, study.csv, coverage.png, trials.png (into ``dest``, default OUT); the Markdown."""
    rows, facts = summarise(out, settings)
    dest = out if dest is None else dest
    dest.mkdir(parents=True, exist_ok=True)
    head = ["protocol", "emitter", "seeds", "trials", *[f"bins@{m}" for m in MILESTONES],
            "% reachable (final)", "phase-2 new bins / random", "trials to random's final",
            "QD score", "ask s/trial", "skipped", "reproducible bins (k re-runs)",
            "corrected bins", "corrected QD score", "% of elites reproducing"]  # fmt: skip
    lines = [
        f"# Emitter study ({settings.world} world"
        + (f", robot {settings.robot}" if settings.world == "physics" else "")
        + f", {settings.duration:g} s trials, "
        f"threshold {settings.threshold})",
        "",
        f"Reachable bins (estimate): **{facts['reachable_bins']}** = union of "
        f"{facts['union_trials']} random pool trials ({facts['union_bins']} bins) and every "
        f"trial of the {facts['arms']} arms. Values: mean over seeds (min–max).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    csv_rows = []
    for r in rows:
        share = r["reachable_share"]
        share_txt = "—" if share is None else _fmt({k: (v * 100 if k in ("mean", "min", "max") else v) for k, v in share.items()}, 0) + " %"  # fmt: skip
        repro_txt = (
            ", ".join(
                f"{g}/{n} (k={k})"
                if n == tot
                else f"{g}/{n} sampled of {tot} (k={k}): ≈ {g / max(n, 1) * tot:.0f}"
                for g, n, k, tot in r["repro"]
            )
            or "—"
        )
        seeds_txt = str(r["seeds"]) + (f" ({r['partial']} unfinished)" if r["partial"] else "")
        cells = [r["protocol"], r["emitter"], seeds_txt, _fmt(r["trials"]),
                 *[_fmt(r[f"bins@{m}"]) for m in MILESTONES], share_txt,
                 _fmt(r["new_vs_random"], 2), _fmt(r["trials_to_random_final"]),
                 _fmt(r["qd_score"], 1), _fmt(r["ask_s"], 3), _fmt(r["skipped"]), repro_txt,
                 _fmt(r["corrected_bins"]), _fmt(r["corrected_qd"], 1),
                 _fmt(_percent(r["reproduce_share"]), 0)]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
        flat = {"protocol": r["protocol"], "emitter": r["emitter"], "seeds": r["seeds"]}
        for key in ["trials", *[f"bins@{m}" for m in MILESTONES], "bins_final", "reachable_share",
                    "new_vs_random", "trials_to_random_final", "qd_score", "ask_s", "skipped",
                    "corrected_bins", "corrected_qd", "reproduce_share"]:  # fmt: skip
            s = r[key]
            for stat in ("mean", "min", "max"):
                flat[f"{key}_{stat}"] = "" if s is None else s[stat]
        flat["repro_good"] = ";".join(str(g) for g, _, _, _ in r["repro"])
        flat["repro_tested"] = ";".join(str(n) for _, n, _, _ in r["repro"])
        flat["repro_elites"] = ";".join(str(t) for _, _, _, t in r["repro"])
        flat["unfinished_seeds"] = r["partial"]
        flat["reachable_bins"] = facts["reachable_bins"]
        csv_rows.append(flat)
    lines += ["", "Trials: budget slots, the shared phase included (skipped ones count). "
              "Unfinished arms (a study stopped early) are reported at the length they reached; "
              "ratios to random compare both arms at the length both reached. Reproducible bins: "
              "final elites whose bin holds at least half of k re-runs on fresh noise seeds "
              "(the first --repro-seeds seeds of each arm). Corrected bins / QD score: the "
              "corrected archive (every re-run elite kept where the median of its k re-runs "
              "lands; Flageat & Cully 2023), over the seeds whose every elite was re-run; "
              "% reproducing: of those elites. The re-runs measure the archive and are not "
              "part of any arm's trials; an arm's own re-runs (EMITTER@adaptive) are.", ""]  # fmt: skip
    lines += bin_stay(out, settings)
    md = "\n".join(lines) + "\n"
    (dest / "study.md").write_text(md)
    if csv_rows:
        with (dest / "study.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(csv_rows[0]))
            w.writeheader()
            w.writerows(csv_rows)
    _figures(out, settings, facts, dest)
    return md


def _figures(out: Path, settings: StudySettings, facts: Mapping[str, Any], dest: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = load_arms(out)
    if not arms:
        return
    protocols = sorted({a.protocol for a in arms})
    fig, axes = plt.subplots(1, len(protocols), figsize=(7 * len(protocols), 4.5), squeeze=False)
    for ax, protocol in zip(axes[0], protocols, strict=True):
        for emitter in sorted({a.emitter for a in arms if a.protocol == protocol}):
            cs = [coverage_curve(a, settings.grid) for a in arms if (a.protocol, a.emitter) == (protocol, emitter)]  # fmt: skip
            n = max(len(c) for c in cs)  # unfinished arms: each x over the seeds that reached it
            m = np.full((len(cs), n), np.nan)
            for i, c in enumerate(cs):
                m[i, : len(c)] = c
            x = np.arange(1, n + 1)
            (line,) = ax.plot(x, np.nanmean(m, axis=0), label=f"{emitter} ({len(cs)} seeds)")
            ax.fill_between(x, np.nanmin(m, axis=0), np.nanmax(m, axis=0), color=line.get_color(), alpha=0.2)  # fmt: skip
        ax.axhline(facts["reachable_bins"], color="k", ls="--", lw=0.8, label="reachable (est.)")
        ax.axhline(0.8 * facts["reachable_bins"], color="k", ls=":", lw=0.8, label="80 % of reachable")  # fmt: skip
        ax.set_xlabel("trials (budget slots, shared phase included)")
        ax.set_ylabel("bins filled")
        ax.set_title(f"coverage, protocol {protocol} (band: min–max over seeds)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(dest / "coverage.png", dpi=110)
    plt.close(fig)
    # Where each emitter's phase-2 trials went (first seed of each arm): dX-dY of every OK trial,
    # coloured by outcome, over the reachable bins' footprint.
    first: dict[tuple[str, str], ArmResult] = {}
    for a in sorted(arms, key=lambda a: a.seed):
        first.setdefault((a.protocol, a.emitter), a)
    keys = sorted(first)
    cols = min(len(keys), 3)
    rows_n = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(5 * cols, 5 * rows_n), squeeze=False)
    for ax, key in zip(axes.flat, keys, strict=False):
        a = first[key]
        archive = Archive(settings.grid)
        for k, t in enumerate(a.shared):
            _add(archive, t, k)
        new: list[tuple[float, float]] = []
        old: list[tuple[float, float]] = []
        counts = {"new": 0, "filled": 0, "skipped": 0, "failed": 0}
        for j, t in enumerate(a.trials):
            if t[3] == STATUS_SKIPPED:
                counts["skipped"] += 1
                continue
            if t[3] == STATUS_FAILED:
                counts["failed"] += 1
                continue
            is_new, _ = _add(archive, t, a.n_shared + j)
            (new if is_new else old).append((t[4], t[5]))
            counts["new" if is_new else "filled"] += 1
        sh = np.array([(t[4], t[5]) for t in a.shared if t[3] == STATUS_OK]).reshape(-1, 2)
        ax.scatter(sh[:, 0] * 1000, sh[:, 1] * 1000, s=6, c="0.6", label="shared phase")
        if old:
            o = np.array(old)
            ax.scatter(o[:, 0] * 1000, o[:, 1] * 1000, s=6, c="tab:blue", label="landed in a filled bin")  # fmt: skip
        if new:
            nw = np.array(new)
            ax.scatter(nw[:, 0] * 1000, nw[:, 1] * 1000, s=10, c="tab:red", label="new bin")
        ax.set_xlim(settings.grid.lower[0] * 1000, settings.grid.upper[0] * 1000)
        ax.set_ylim(settings.grid.lower[1] * 1000, settings.grid.upper[1] * 1000)
        ax.set_title(f"{key[1]} ({key[0]}, seed {a.seed}): " + ", ".join(f"{v} {k}" for k, v in counts.items()), fontsize=8)  # fmt: skip
        ax.set_xlabel("dX (mm)")
        ax.set_ylabel("dY (mm)")
        ax.legend(fontsize=7, loc="upper right")
    for ax in list(axes.flat)[len(keys) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(dest / "trials.png", dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------- CLI
def world_name(text: str) -> str:
    """Argparse type of --world."""
    if text in ("physics", "analytic"):
        return text
    name, _, sd = text.partition(":")
    try:
        ok = name == "analytic" and math.isfinite(float(sd)) and float(sd) >= 0
    except ValueError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(f"--world must be physics, analytic or analytic:SD, got {text!r}")
    return text


def parser() -> argparse.ArgumentParser:
    """Flags of `study`."""
    p = argparse.ArgumentParser(prog="study", description=__doc__.split("\n\n")[0] if __doc__ else None)  # fmt: skip
    p.add_argument("out", type=Path, help="study folder (created; re-running resumes)")
    p.add_argument("--protocol", nargs="+", default=["paper"],
                   help=f"protocols: {sorted(PROTOCOLS)} or NAME:N1+N2 (default paper = 100+400)")  # fmt: skip
    p.add_argument("--emitter", nargs="+", default=[RANDOM, "gaussian"],
                   help=f"arms: {RANDOM} and/or emitters {sorted(EMITTERS)}, each optionally "
                        f"EMITTER@ARCHIVE with an archive of {sorted(ARCHIVES)}")  # fmt: skip
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--union-trials", type=int, default=5000,
                   help="random pool for the reachable-bins estimate (0: none)")  # fmt: skip
    p.add_argument("--repro-k", type=int, default=5, help="re-runs per final elite (0: none)")
    p.add_argument("--repro-seeds", type=int, default=None,
                   help="seeds per arm whose elites are re-run, the first N of --seeds (default: "
                        "every seed, so each seed gets corrected figures)")  # fmt: skip
    p.add_argument("--repro-sample", type=int, default=0,
                   help="re-run only this many elites per arm, drawn at random (0: all)")  # fmt: skip
    p.add_argument("--workers", type=int, default=None, help="local processes (default: cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run the jobs on this dask.distributed scheduler instead")  # fmt: skip
    p.add_argument("--world", type=world_name, default="physics",
                   help="physics (the simulated robot), analytic (a cheap noisy stand-in), or "
                        "analytic:SD (the stand-in with noise SD m on dX, dY, 10 x SD rad on dPsi)")  # fmt: skip
    p.add_argument("--robot", default=DEFAULT_ROBOT,
                   help="simulated robot of the physics world: a name (tensegrity_sim.robots) or a "
                        f".json file (default {DEFAULT_ROBOT})")  # fmt: skip
    p.add_argument("--duration", type=float, default=10.0, help="trial length (s)")
    p.add_argument("--threshold", type=int, default=100, help="skip when f1+f2+f3 < threshold")
    p.add_argument("--report-only", action="store_true", help="rebuild the report, run nothing")
    p.add_argument("--bins", type=int, nargs=3, metavar=("NX", "NY", "NPSI"),
                   help="with --report-only: the report on another grid (as `rebuild --bins`), "
                        "into OUT/grid_NXxNYxNPSI")  # fmt: skip
    p.add_argument("--grid", type=int, nargs=3, metavar=("NX", "NY", "NPSI"),
                   help="run the study on this grid (the emitters aim at its bins; default the "
                        "paper's 12 12 6, bounds unchanged); stored in OUT/study.json")  # fmt: skip
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    args = parser().parse_args(argv)
    try:
        protocols = tuple(parse_protocol(t) for t in args.protocol)
        bad = [e for e in args.emitter if arm_kind(e)[0] not in (RANDOM, *EMITTERS)]
        if bad:
            raise ValueError(f"unknown emitter(s) {bad}; valid: {[RANDOM, *sorted(EMITTERS)]}")
        for arm in args.emitter:  # emitters, archives and options: before any trial runs
            check_arm(arm, args.threshold)
        if len(set(args.seeds)) != len(args.seeds) or any(s < 0 for s in args.seeds):
            raise ValueError(f"seeds must be distinct non-negative integers, got {args.seeds}")
        if args.repro_seeds is None:
            args.repro_seeds = len(args.seeds)
        if min(args.union_trials, args.repro_k, args.repro_seeds, args.repro_sample) < 0:
            raise ValueError(
                "--union-trials, --repro-k, --repro-seeds, --repro-sample must be >= 0"
            )
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration must be > 0, got {args.duration}")
        if not 0 <= args.threshold <= 765:
            raise ValueError(f"--threshold must be 0..765, got {args.threshold}")
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        if args.world == "physics":
            from tensegrity_sim.robots import load_robot

            load_robot(args.robot)  # an unknown robot is refused before anything runs
        # the analytic worlds have no robot: stored as older folders store it, so they resume
        robot = args.robot if args.world == "physics" else LEGACY_ROBOT
        grid = GridSpec()
        if args.grid is not None:
            if args.report_only:
                raise ValueError("--grid sets the grid a study runs on: to re-bin a report use --bins")
            if any(n < 1 for n in args.grid):
                raise ValueError(f"--grid needs bin counts >= 1, got {args.grid}")
            grid = replace(grid, bins=tuple(args.grid))
        settings = StudySettings(args.world, args.duration, args.threshold, grid, robot)
        plan = StudyPlan(protocols, tuple(args.emitter), tuple(args.seeds), args.union_trials,
                         args.repro_k, args.repro_seeds, args.repro_sample)  # fmt: skip
        if not args.report_only:
            run_study(args.out, settings, plan, workers=args.workers, dask=args.dask,
                      log=lambda s: print(s, file=sys.stderr, flush=True))  # fmt: skip
        elif (args.out / "study.json").exists():
            settings = StudySettings.from_mapping(_read_json(args.out / "study.json")["settings"])
        dest = None
        if args.bins is not None:
            if not args.report_only:
                raise ValueError("--bins re-bins a finished study's report: use it with --report-only")
            g = settings.grid
            settings = replace(settings, grid=GridSpec(tuple(args.bins), g.lower, g.upper, g.fitness_mode, g.fitness_norm))  # fmt: skip
            dest = args.out / f"grid_{'x'.join(map(str, args.bins))}"
        print(write_report(args.out, settings, dest))
    except (ValueError, ImportError, FileNotFoundError) as exc:
        print(f"study: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
