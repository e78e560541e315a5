"""The one ask/tell scheduler: pending trial, retries, records, archives and serialisation.

A :class:`Scheduler` composes a :class:`Plan` (which phase, arm, length and where the parameters
of budget slot ``k`` come from: the paper's shared-random-then-two-arms order, one arm alone, the
repeatability blocks) with :class:`~tensegrity_qd.core.emitters.Emitter` objects (one per
MAP-Elites arm; the paper's is ``gaussian``). Everything else is here, once:

* Determinism: the parameters of slot ``k`` come from ``default_rng([seed, k])`` (given to the
  emitter or the random draw) and the archive, so ``ask`` depends only on the seed and the
  outcomes told so far, asking twice returns the same spec, and a resumed experiment continues
  exactly as an uninterrupted one (the RNG "state" is the slot counter, kept in the checkpoint).
* Retry policy: a slot is consumed by an OK or skipped trial. A failed trial (tracking lost,
  driver fault, sim fault) is recorded, NOT added to any archive, and its parameters are retried
  under the next trial id up to ``max_retries`` times; then the slot is given up (consumed) so
  the experiment always ends. An aborted trial (planner interrupted, e.g. found pending after a
  crash) is recorded and retried without counting against ``max_retries``. Every attempt gets its
  own trial id, so no trial is lost or counted twice.
* Emitters are told every trial of their arm, the shared first phase included (behavior None
  when it was skipped or failed); on resume they are rebuilt by replaying ``tell`` over the
  records in order.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np

from tensegrity_qd.core.archive import Archive, EliteEntry, fitness
from tensegrity_qd.core.corrected import reeval_order
from tensegrity_qd.core.emitters import Emitter
from tensegrity_qd.core.records import (
    ARM_SHARED,
    MEASURED,
    PHASE_REEVAL,
    STATUS_NAMES,
    Status,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
)
from tensegrity_qd.core.stores import Store, make_store
from tensegrity_qd.core.variation import below_threshold, random_parameters

if TYPE_CHECKING:
    from tensegrity_qd.core.schedulers.paper import ExperimentConfig
    from tensegrity_qd.core.schedulers.repeatability import RepeatabilityConfig

@dataclass(frozen=True)
class Slot:
    """What a plan says about one budget slot."""

    phase: str
    arm: str
    duration: float
    parameters: tuple[int, int, int] | None = None  # fixed parameters (else emitter or random)
    emit: bool = False  # ask the arm's emitter (else random parameters when not fixed)


class Plan(Protocol):
    """Order of an experiment: the slot plan of every budget slot."""

    def slot(self, k: int) -> Slot:
        """Plan of budget slot ``k`` (0 .. total_slots - 1)."""
        ...


# -- outcomes and archives --------------------------------------------------------------------


def check_outcome(
    spec: TrialSpec | None, outcome: TrialOutcome
) -> tuple[TrialSpec, tuple[float, float, float]]:
    """Validate an outcome against the pending spec; return the spec and the behavior.

    ValueError names a tell without a pending trial, for another trial, with an unknown status,
    a skip mismatch, or an OK outcome with a non-finite behavior.
    """
    if spec is None:
        raise ValueError(f"tell for trial {outcome.trial_id} but no trial is pending (ask first)")
    if outcome.trial_id != spec.trial_id:
        raise ValueError(f"tell for trial {outcome.trial_id} but trial {spec.trial_id} is pending")
    st = outcome.status
    if st not in STATUS_NAMES:
        raise ValueError(f"unknown trial status {st!r}; expected one of {sorted(STATUS_NAMES)}")
    if spec.skip and st not in (Status.SKIPPED, Status.ABORTED):
        raise ValueError(f"trial {spec.trial_id} is below threshold: tell STATUS_SKIPPED")
    if st == Status.SKIPPED and not spec.skip:
        raise ValueError(f"trial {spec.trial_id} is not below threshold but told as skipped")
    b = (outcome.dx, outcome.dy, outcome.dpsi)
    if st == Status.OK and not all(math.isfinite(v) for v in b):
        raise ValueError(f"trial {spec.trial_id}: OK outcome with non-finite behavior {b}")
    return spec, b


def fill_archives(
    archives: Mapping[str, Archive | Store], records: Iterable[TrialRecordData]
) -> None:
    """Add the OK records (in the given order) to their archive(s); shared ones feed all.

    Re-evaluation-phase records feed no archive (they check the final one).
    """
    for r in records:
        if r.status != Status.OK or r.phase == PHASE_REEVAL:
            continue
        targets = list(archives) if r.arm == ARM_SHARED else [r.arm]
        for arm in targets:
            if arm not in archives:
                raise ValueError(f"trial {r.trial_id} feeds arm {r.arm!r} not in {list(archives)}")
            archives[arm].add(r.parameters, r.dx, r.dy, r.dpsi, r.trial_id)


# -- the scheduler ----------------------------------------------------------------------------


class Scheduler:
    """Ask/tell scheduler holding the archives and trial records of one experiment.

    Subclasses bind a config type to its plan and name their state ``FORMAT``; the state of
    every format is restored by :meth:`Scheduler.from_dict`.
    """

    FORMAT: ClassVar[str] = ""
    CONFIG: ClassVar[Any] = None  # the config class of the subclass (``from_mapping``)
    _formats: ClassVar[dict[str, type[Scheduler]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Register the state format of a subclass."""
        super().__init_subclass__(**kwargs)
        if cls.FORMAT:
            Scheduler._formats[cls.FORMAT] = cls

    def __init__(
        self,
        config: ExperimentConfig | RepeatabilityConfig,
        plan: Plan,
        experiment_id: str = "",
        emitters: Mapping[str, Emitter] | None = None,
    ) -> None:
        """Start an experiment with no trial run yet."""
        self.config: ExperimentConfig | RepeatabilityConfig = config
        self.plan = plan
        self.experiment_id = experiment_id
        self.emitters: dict[str, Emitter] = dict(emitters or {})
        kind = str(getattr(config, "archive", "grid"))
        options = getattr(config, "archive_options", {})
        # the random control arm is the paper's plain archive whatever the MAP-Elites arm keeps
        self.stores: dict[str, Store] = {
            arm: make_store(kind, config.grid, options) if arm in self.emitters
            else make_store("grid", config.grid)
            for arm in config.arms
        }
        self.records: list[TrialRecordData] = []
        self._reeval: list[tuple[str, EliteEntry]] | None = None
        #: a re-evaluation plan its owner fixes (a fleet's: ``fix_reeval``), with the robot
        #: bound to each re-run ("": any robot); None: the plan is computed from the archives
        self._reeval_robots: list[str] | None = None
        self._reeval_fixed = False
        self._slot = 0
        self._attempt = 0
        self._aborts = 0
        self._pending: TrialSpec | None = None

    @property
    def archives(self) -> dict[str, Archive]:
        """The reported archive of every arm."""
        return {arm: store.archive for arm, store in self.stores.items()}

    # -- scheduling -----------------------------------------------------------------------
    @property
    def reeval_k(self) -> int:
        """Re-runs per final elite in the re-evaluation phase (0: none)."""
        return int(getattr(self.config, "reeval_k", 0))

    def reeval_plan(self) -> list[tuple[str, EliteEntry]]:
        """(arm, elite) of every re-evaluation slot; empty until the search slots are consumed.

        A fixed plan (:meth:`fix_reeval`) is its owner's: empty until the owner sets it.
        """
        if self._reeval_fixed:
            return self._reeval or []
        if self.reeval_k < 1 or self._slot < self.config.total_slots:
            return []
        if self._reeval is None:
            budget = int(getattr(self.config, "reeval_budget", 0))
            self._reeval = reeval_order(self.archives, self.reeval_k, budget)
        return self._reeval

    def fix_reeval(self, plan: Sequence[tuple[str, EliteEntry, str]] | None) -> None:
        """The re-evaluation plan is set by its owner (a fleet): (arm, elite, robot) per re-run.

        None: not known yet (the fleet's search not over); the plan is then empty. A fixed plan
        is kept in the checkpoint (``reeval_plan``), robots and all.
        """
        self._reeval_fixed = True
        if plan is None:
            self._reeval, self._reeval_robots = None, None
        else:
            self._reeval = [(arm, e) for arm, e, _ in plan]
            self._reeval_robots = [robot for _, _, robot in plan]

    @property
    def reeval_robots(self) -> list[str] | None:
        """A fixed plan's robot of every re-run ("": any robot); None without a fixed plan."""
        return self._reeval_robots

    @property
    def reeval_fixed(self) -> bool:
        """The re-evaluation plan is its owner's (a fleet's), not computed from the archives."""
        return self._reeval_fixed

    @property
    def total_slots(self) -> int:
        """Budget slots: the search's, then (once known) the re-evaluation phase's."""
        return self.config.total_slots + len(self.reeval_plan())

    @property
    def done(self) -> bool:
        """True when every budget slot is consumed (the re-evaluation phase's too)."""
        return self._slot >= self.total_slots

    @property
    def pending(self) -> TrialSpec | None:
        """Spec asked but not told yet (after a resume: the interrupted trial)."""
        return self._pending

    @property
    def next_trial_id(self) -> int:
        """Trial id the next new spec gets."""
        return len(self.records)

    @property
    def slots_done(self) -> int:
        """Budget slots consumed."""
        return self._slot

    def slot_of(self, k: int) -> tuple[Slot, int | None]:
        """Plan of budget slot ``k`` and, in the re-evaluation phase, the elite's trial id."""
        search = self.config.total_slots
        if k < search:
            return self.plan.slot(k), None
        arm, elite = self.reeval_plan()[k - search]
        duration = float(getattr(self.config, "duration", 10.0))
        return Slot(PHASE_REEVAL, arm, duration, parameters=elite.parameters), elite.trial_id

    def _propose(self, slot: Slot) -> tuple[tuple[int, int, int], int | None]:
        """Parameters and parent trial of the current slot's first attempt.

        An emitter slot first runs the re-evaluation its arm's store asks for (adaptive
        sampling: a candidate's next run), else asks the emitter.
        """
        if slot.parameters is not None:
            return slot.parameters, None
        rng = np.random.default_rng([self.config.seed, self._slot])
        if slot.emit:
            again = self.stores[slot.arm].next_reevaluation()
            if again is not None:
                return again
        if slot.emit and len(self.archives[slot.arm]) > 0:
            emitter = self.emitters[slot.arm]
            params = emitter.ask(self.archives[slot.arm], rng)
            return params, getattr(emitter, "parent_trial_id", None)
        return random_parameters(rng), None

    def ask(self) -> TrialSpec | None:
        """Next trial to run (None when done); the same spec until it is told."""
        if self._pending is not None:
            return self._pending
        if self.done:
            return None
        slot, checked = self.slot_of(self._slot)
        last = self.records[-1] if self.records else None
        if self._attempt > 0 and last is not None and last.slot == self._slot:
            params, parent = last.parameters, last.parent_trial_id  # a retry: same parameters
        else:
            params, parent = self._propose(slot)
            parent = checked if checked is not None else parent
        self._pending = TrialSpec(
            trial_id=self.next_trial_id,
            phase=slot.phase,
            arm=slot.arm,
            parameters=params,
            skip=below_threshold(params, self.config.threshold),
            parent_trial_id=parent,
            attempt=self._attempt,
            slot=self._slot,
            duration=slot.duration,
        )
        return self._pending

    def skipped_outcome(self, spec: TrialSpec) -> TrialOutcome:
        """Outcome to tell for a spec with ``skip`` set."""
        return TrialOutcome(
            spec.trial_id,
            Status.SKIPPED,
            status_detail=f"sum of speeds {sum(spec.parameters)} < threshold "
            f"{self.config.threshold}",
        )

    def tell(self, outcome: TrialOutcome) -> TrialRecordData:
        """Record the outcome of the pending spec, update the archive(s), advance the budget."""
        spec, b = check_outcome(self._pending, outcome)
        st = outcome.status
        kw: dict[str, Any] = {}
        if st == Status.OK and spec.phase == PHASE_REEVAL:  # checks the final archive only
            flat, bi, oob = self.archives[spec.arm].index(*b)
            kw = {"fitness": fitness(*b, self.config.grid), "bin": flat, "bin_index": bi,
                  "out_of_bounds": oob}  # fmt: skip
        elif st == Status.OK:
            targets = list(self.stores) if spec.arm == ARM_SHARED else [spec.arm]
            results = [self.stores[a].add(spec.parameters, *b, spec.trial_id) for a in targets]
            r = results[0]
            kw = {
                "fitness": r.fitness,
                "bin": r.bin,
                "bin_index": r.bin_index,
                "out_of_bounds": r.out_of_bounds,
                "new_elite": any(x.new_elite for x in results),
            }
        measured = st in MEASURED
        record = TrialRecordData(
            experiment_id=self.experiment_id,
            trial_id=spec.trial_id,
            protocol=self.config.protocol,
            phase=spec.phase,
            arm=spec.arm,
            parameters=spec.parameters,
            duration=spec.duration,
            status=st,
            status_detail=outcome.status_detail,
            dx=outcome.dx if measured else 0.0,
            dy=outcome.dy if measured else 0.0,
            dpsi=outcome.dpsi if measured else 0.0,
            tracking_quality=outcome.tracking_quality,
            frames=outcome.frames,
            dropped_frames=outcome.dropped_frames,
            motors_on=outcome.motors_on,
            motors_off=outcome.motors_off,
            first_frame=outcome.first_frame if measured else math.nan,
            last_frame=outcome.last_frame if measured else math.nan,
            parent_trial_id=spec.parent_trial_id,
            attempt=spec.attempt,
            slot=spec.slot,
            **kw,
        )
        self.records.append(record)
        if spec.phase != PHASE_REEVAL:
            self._tell_emitter(record)
        self._pending = None
        self._advance(st)
        return record

    def _tell_emitter(self, r: TrialRecordData) -> None:
        """Tell every emitter whose archive the trial feeds: its own arm's and the shared phase.

        A model-based emitter thus learns from the shared first phase too, as the ``study``
        command's arms do (skipped and failed trials are told with no behavior).
        """
        ok = r.status == Status.OK
        for arm, emitter in self.emitters.items():
            if r.arm not in (arm, ARM_SHARED):
                continue
            emitter.tell(
                r.parameters,
                (r.dx, r.dy, r.dpsi) if ok else None,
                r.fitness if ok else None,
                self.archives[arm],
            )

    def _advance(self, status: int) -> None:
        if status in (Status.OK, Status.SKIPPED):
            consumed = True
        elif status == Status.ABORTED:
            self._aborts += 1
            consumed = False
        else:
            consumed = self._attempt - self._aborts >= self.config.max_retries
        if consumed:
            self._slot += 1
            self._attempt = 0
            self._aborts = 0
        else:
            self._attempt += 1

    # -- persistence ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Full state: config, counters, pending spec, records and archives (JSON-ready).

        A fixed re-evaluation plan (a fleet's) adds ``reeval_plan``: [arm, elite trial id,
        robot] per re-run, or None while it is not known.
        """
        out: dict[str, Any] = {
            "format": self.FORMAT,
            "experiment_id": self.experiment_id,
            "config": self.config.to_dict(),
            "slot": self._slot,
            "attempt": self._attempt,
            "aborts": self._aborts,
            "pending": None if self._pending is None else self._pending.to_dict(),
            "records": [r.to_dict() for r in self.records],
            "archives": {k: a.to_dict() for k, a in self.archives.items()},
        }
        if self._reeval_fixed:
            robots = self._reeval_robots or []
            out["reeval_plan"] = None if self._reeval is None else [
                [arm, e.trial_id, robot]
                for (arm, e), robot in zip(self._reeval, robots, strict=True)]  # fmt: skip
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scheduler:
        """Restore any format; archives and emitters are rebuilt from the records in order.

        The stored archives must equal what the records imply; ValueError names a format this
        version does not read, a malformed state, or lost or duplicated trials (a fleet's records,
        naming their robots, are in the order the robots finished: only duplicates are refused).
        """
        fmt = d.get("format")
        kind = cls._formats.get(str(fmt))
        if kind is None or (cls is not Scheduler and not issubclass(kind, cls)):
            readable = sorted(cls._formats if cls is Scheduler else [cls.FORMAT])
            raise ValueError(
                f"unknown experiment state format {fmt!r} (this version reads {readable}); "
                "it was written by another version of tensegrity_qd"
            )
        try:
            exp = kind(kind.CONFIG.from_mapping(d["config"]), str(d["experiment_id"]))  # type: ignore[arg-type]
            records = [TrialRecordData.from_mapping(r) for r in d["records"]]
            slot, attempt, aborts = int(d["slot"]), int(d["attempt"]), int(d["aborts"])
            pending = d["pending"]
            stored = {k: Archive.from_dict(a) for k, a in d["archives"].items()}
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed experiment state: missing or bad {exc!r}") from exc
        ids = [r.trial_id for r in records]
        if any(r.robot for r in records):  # a fleet's: in the order the robots finished
            if len(set(ids)) != len(ids):
                raise ValueError("experiment state: a trial id is recorded twice (a fleet's)")
        elif ids != list(range(len(ids))):
            raise ValueError(
                "experiment state: trial ids are not 0..n-1 in order (lost or duplicated)"
            )
        spec = None if pending is None else TrialSpec.from_mapping(pending)
        if spec is not None and spec.trial_id != len(ids):
            raise ValueError(
                f"experiment state: pending trial {spec.trial_id} != next id {len(ids)}"
            )
        exp._slot = slot  # the re-evaluation plan is known once the search slots are consumed
        exp.replay(records)
        if set(stored) != set(exp.archives) or any(stored[k] != exp.archives[k] for k in stored):
            raise ValueError("experiment state: stored archives differ from what the records imply")
        exp._slot, exp._attempt, exp._aborts, exp._pending = slot, attempt, aborts, spec
        if "reeval_plan" in d:
            exp.fix_reeval(None if d["reeval_plan"] is None else
                           _plan_from(d["reeval_plan"], records))  # fmt: skip
        return exp

    def replay(self, records: Sequence[TrialRecordData]) -> None:
        """Rebuild archives and emitters from ``records`` (a fresh scheduler, in trial order)."""
        for r in records:
            self.records.append(r)
            fill_archives(self.stores, [r])
            if r.phase != PHASE_REEVAL:
                self._tell_emitter(r)
        self._reeval = None


def _plan_from(items: Any, records: Sequence[TrialRecordData]) -> list[tuple[str, EliteEntry, str]]:  # fmt: skip
    """A stored fixed re-evaluation plan: each elite rebuilt from its OK record."""
    by_id = {r.trial_id: r for r in records}
    try:
        rows = [(str(arm), int(trial_id), str(robot)) for arm, trial_id, robot in items]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"malformed experiment state: reeval_plan ({exc})") from exc
    plan = []
    for arm, trial_id, robot in rows:
        r = by_id.get(trial_id)
        if r is None or r.status != Status.OK:
            raise ValueError(f"experiment state: the re-evaluation plan names trial {trial_id}, "
                             "which is no OK record")  # fmt: skip
        elite = EliteEntry(r.bin, tuple(r.bin_index), r.parameters, r.dx, r.dy, r.dpsi,  # type: ignore[arg-type]
                           r.fitness, r.trial_id, r.out_of_bounds)  # fmt: skip
        plan.append((arm, elite, robot))
    return plan


def run_outcomes(
    exp: Scheduler,
    evaluate: Callable[[TrialSpec], TrialOutcome],
    max_trials: int | None = None,
) -> list[TrialRecordData]:
    """Drive ``exp`` with ``evaluate(spec) -> TrialOutcome`` (skips handled), without a lab."""
    out: list[TrialRecordData] = []
    while max_trials is None or len(out) < max_trials:
        spec = exp.ask()
        if spec is None:
            break
        outcome = exp.skipped_outcome(spec) if spec.skip else evaluate(spec)
        out.append(exp.tell(outcome))
    return out
