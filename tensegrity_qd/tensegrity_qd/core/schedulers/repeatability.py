"""The paper's repeatability study (section III) as a resumable ask/tell scheduler, ROS-free.

``K`` parameter sets (``n_sets``; chosen at random among those NOT below the speed threshold,
distinct, or given as ``parameter_sets``) are each run ``R`` times (``repeats``) at every trial
length in ``durations`` (paper: 15 sets x 30 runs, 10 each at 5, 10 and 15 s). The scheduler has
the same interface as :class:`tensegrity_qd.core.schedulers.experiment.Experiment` (``ask``, ``tell``,
``skipped_outcome``, ``pending``, ``done``, ``records``, ``archives``, ``config``,
``experiment_id``, ``slots_done``, ``to_dict``/``from_dict``), so the planner node runs it trial
by trial through the graph like any protocol, and its bags replay like any other.

Order (drift bias): the K x len(durations) combinations (set, length) form one *block*; the
study runs R blocks, each a fresh random permutation of all combinations (a randomised complete
block design). Slow drift of the robot, battery, floor or tracking therefore falls on every set
and every length alike instead of on whichever ran last, and two repeats of one combination are
never back to back within a block, so the spread is not underestimated by consecutive runs
being more alike. Block ``b`` is permuted by ``default_rng([seed, 1, b])``: ``ask`` depends only
on the seed and the slot counter, and a resumed study continues exactly as an uninterrupted one.

Records: phase ``repeat``, arm ``repeatability``, ``duration`` = the trial's own length. OK
trials also go into one :class:`Archive` (``archives["repeatability"]``, the config's grid) for
compatibility with the planner's status, query and checkpoint code; the study itself is analysed
by :mod:`tensegrity_qd.analysis.study_report`. Retry policy as in :mod:`tensegrity_qd.core.schedulers.experiment`:
a failed trial is retried under the next trial id up to ``max_retries`` times, an aborted one
without counting against the limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from tensegrity_qd.core.archive import Archive, GridSpec
from tensegrity_qd.core.records import (
    STATUS_ABORTED,
    STATUS_OK,
    STATUS_SKIPPED,
    STATUS_TRACKING_LOST,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
)
from tensegrity_qd.core.schedulers.experiment import Experiment, ExperimentConfig, check_outcome
from tensegrity_qd.core.variation import P_MAX, P_MIN, below_threshold, random_parameters

PROTOCOL = "repeatability"
PHASE_REPEAT = "repeat"
ARM_REPEAT = "repeatability"
STATE_FORMAT = "tensegrity_qd.repeatability/1"
# Planner parameters that only one kind of protocol uses (dropped for the other kind).
EXPERIMENT_ONLY_KEYS = ("n_shared", "n_arm", "sigma", "interleave_arms", "duration")
STUDY_ONLY_KEYS = ("n_sets", "repeats", "durations", "parameter_sets")


def _int(name: str, v: Any, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {v!r}")
    return int(v)


def _parameter_set(v: Any, index: int) -> tuple[int, int, int]:
    try:
        p = tuple(v)
    except TypeError:
        p = ()
    if len(p) != 3 or any(
        isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not P_MIN <= s <= P_MAX
        for s in p
    ):
        raise ValueError(
            f"parameter_sets[{index}] must be 3 integer speeds {P_MIN}..{P_MAX}, got {v!r}"
        )
    return (int(p[0]), int(p[1]), int(p[2]))


def random_sets(n: int, threshold: int, seed: int) -> tuple[tuple[int, int, int], ...]:
    """``n`` distinct random parameter sets not below ``threshold`` (deterministic in seed)."""
    rng = np.random.default_rng([seed, 0])
    chosen: list[tuple[int, int, int]] = []
    for _ in range(1000 * n + 1000):
        if len(chosen) == n:
            break
        p = random_parameters(rng)
        if not below_threshold(p, threshold) and p not in chosen:
            chosen.append(p)
    if len(chosen) < n:
        raise ValueError(
            f"cannot draw {n} distinct parameter sets with f1+f2+f3 >= threshold {threshold}"
        )
    return tuple(chosen)


@dataclass(frozen=True)
class RepeatabilityConfig:
    """Repeatability-study configuration; validated on construction (ValueError names it).

    ``parameter_sets`` empty: ``n_sets`` random sets (seeded) are drawn and stored here, so the
    frozen config names the sets. Given sets override ``n_sets`` (set to their count); they
    must be distinct and not below ``threshold``.
    """

    protocol: str = PROTOCOL
    n_sets: int = 15
    repeats: int = 10
    durations: tuple[float, ...] = (5.0, 10.0, 15.0)
    parameter_sets: tuple[tuple[int, int, int], ...] = ()
    threshold: int = 100
    cooldown: float = 5.0
    seed: int = 0
    max_retries: int = 2
    grid: GridSpec = field(default_factory=GridSpec)

    def __post_init__(self) -> None:
        """Validate every field and resolve the parameter sets."""
        if self.protocol != PROTOCOL:
            raise ValueError(
                f"RepeatabilityConfig protocol must be {PROTOCOL!r}, got {self.protocol!r}"
            )
        set_ = object.__setattr__
        set_(self, "n_sets", _int("n_sets", self.n_sets, 1))
        set_(self, "repeats", _int("repeats", self.repeats, 2))  # spread needs 2 repeats
        t = self.threshold
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t <= 765:
            raise ValueError(f"threshold must be an integer 0..765 (sum of 3 speeds), got {t!r}")
        set_(self, "threshold", int(t))
        set_(self, "seed", _int("seed", self.seed, 0))
        set_(self, "max_retries", _int("max_retries", self.max_retries, 0))
        c = self.cooldown
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c < 0:
            raise ValueError(f"cooldown must be a finite number >= 0, got {c!r}")
        set_(self, "cooldown", float(c))
        ds = list(self.durations) if isinstance(self.durations, (list, tuple)) else None
        if not ds or any(
            isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d) or d <= 0
            for d in ds
        ):
            raise ValueError(
                f"durations must be a non-empty list of seconds > 0, got {self.durations!r}"
            )
        if len(set(ds)) != len(ds):
            raise ValueError(f"durations must be distinct, got {self.durations!r}")
        set_(self, "durations", tuple(float(d) for d in ds))
        if isinstance(self.grid, Mapping):
            set_(self, "grid", GridSpec.from_mapping(self.grid))
        elif not isinstance(self.grid, GridSpec):
            raise ValueError(f"grid must be a GridSpec or a mapping, got {self.grid!r}")
        if isinstance(self.parameter_sets, (str, bytes)) or not isinstance(
            self.parameter_sets, Sequence
        ):
            raise ValueError(
                f"parameter_sets must be a list of [f1, f2, f3], got {self.parameter_sets!r}"
            )
        sets = tuple(_parameter_set(p, i) for i, p in enumerate(self.parameter_sets))
        if sets:
            if len(set(sets)) != len(sets):
                raise ValueError(f"parameter_sets must be distinct, got {list(sets)}")
            low = [p for p in sets if below_threshold(p, self.threshold)]
            if low:
                raise ValueError(
                    f"parameter set(s) {low} are below the threshold {self.threshold} "
                    "(the robot is assumed still: nothing to repeat)"
                )
            set_(self, "n_sets", len(sets))
        else:
            sets = random_sets(self.n_sets, self.threshold, self.seed)
        set_(self, "parameter_sets", sets)

    @property
    def arms(self) -> tuple[str, ...]:
        """Archive names."""
        return (ARM_REPEAT,)

    @property
    def block_size(self) -> int:
        """Trials per block: every (set, length) combination once."""
        return self.n_sets * len(self.durations)

    @property
    def total_slots(self) -> int:
        """Budget: K x R x len(durations) trials that consume a slot."""
        return self.block_size * self.repeats

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (``from_mapping`` inverts it)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["durations"] = list(self.durations)
        d["parameter_sets"] = [list(p) for p in self.parameter_sets]
        d["grid"] = self.grid.to_dict()
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> RepeatabilityConfig:
        """Build from a mapping; unknown keys raise ValueError naming them.

        ``parameter_sets`` may also be a flat list ``[f1, f2, f3, f1, f2, f3, ...]`` (a ROS
        integer-array parameter).
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(
                f"unknown repeatability config key(s): {unknown}; known: {sorted(known)}"
            )
        kw = dict(d)
        sets = kw.get("parameter_sets")
        if sets is None:
            kw.pop("parameter_sets", None)
        elif isinstance(sets, (list, tuple)) and sets and not isinstance(sets[0], (list, tuple)):
            if len(sets) % 3:
                raise ValueError(
                    f"flat parameter_sets must hold a multiple of 3 speeds, got {len(sets)}"
                )
            kw["parameter_sets"] = [tuple(sets[i : i + 3]) for i in range(0, len(sets), 3)]
        if "durations" in kw and isinstance(kw["durations"], list):
            kw["durations"] = tuple(kw["durations"])
        return cls(**kw)


SchedulerConfig = ExperimentConfig | RepeatabilityConfig


class RepeatabilityStudy:
    """Ask/tell scheduler of the repeatability study (interface of ``protocol.Experiment``)."""

    def __init__(self, config: RepeatabilityConfig, experiment_id: str = "") -> None:
        """Start a study with no trial run yet."""
        self.config = config
        self.experiment_id = experiment_id
        self.archives: dict[str, Archive] = {ARM_REPEAT: Archive(config.grid)}
        self.records: list[TrialRecordData] = []
        self._slot = 0
        self._attempt = 0
        self._aborts = 0
        self._pending: TrialSpec | None = None

    # -- scheduling -----------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True when every budget slot is consumed."""
        return self._slot >= self.config.total_slots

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

    def slot_plan(self, slot: int) -> tuple[int, int, int]:
        """(set index, duration index, repeat index) of a budget slot."""
        c = self.config
        if not 0 <= slot < c.total_slots:
            raise ValueError(f"slot {slot} outside 0..{c.total_slots - 1}")
        block, pos = divmod(slot, c.block_size)
        cell = int(np.random.default_rng([c.seed, 1, block]).permutation(c.block_size)[pos])
        set_index, duration_index = divmod(cell, len(c.durations))
        return set_index, duration_index, block

    def plan(self) -> list[tuple[tuple[int, int, int], float]]:
        """(parameters, duration) of every slot in run order."""
        c = self.config
        out = []
        for k in range(c.total_slots):
            s, d, _ = self.slot_plan(k)
            out.append((c.parameter_sets[s], c.durations[d]))
        return out

    def ask(self) -> TrialSpec | None:
        """Next trial to run (None when done); the same spec until it is told."""
        if self._pending is not None:
            return self._pending
        if self.done:
            return None
        s, d, _ = self.slot_plan(self._slot)
        params = self.config.parameter_sets[s]
        self._pending = TrialSpec(
            trial_id=self.next_trial_id,
            phase=PHASE_REPEAT,
            arm=ARM_REPEAT,
            parameters=params,
            skip=below_threshold(params, self.config.threshold),
            parent_trial_id=None,
            attempt=self._attempt,
            slot=self._slot,
            duration=self.config.durations[d],
        )
        return self._pending

    def skipped_outcome(self, spec: TrialSpec) -> TrialOutcome:
        """Outcome to tell for a spec with ``skip`` set (never asked: sets are above threshold)."""
        return TrialOutcome(
            spec.trial_id,
            STATUS_SKIPPED,
            status_detail=f"sum of speeds {sum(spec.parameters)} < threshold "
            f"{self.config.threshold}",
        )

    def tell(self, outcome: TrialOutcome) -> TrialRecordData:
        """Record the outcome of the pending spec, update the archive, advance the budget."""
        spec, b = check_outcome(self._pending, outcome)
        st = outcome.status
        kw: dict[str, Any] = {}
        if st == STATUS_OK:
            r = self.archives[ARM_REPEAT].add(spec.parameters, *b, spec.trial_id)
            kw = {
                "fitness": r.fitness,
                "bin": r.bin,
                "bin_index": r.bin_index,
                "out_of_bounds": r.out_of_bounds,
                "new_elite": r.new_elite,
            }
        measured = st in (STATUS_OK, STATUS_TRACKING_LOST)
        record = TrialRecordData(
            experiment_id=self.experiment_id,
            trial_id=spec.trial_id,
            protocol=PROTOCOL,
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
            motors_on=outcome.motors_on,
            motors_off=outcome.motors_off,
            parent_trial_id=None,
            attempt=spec.attempt,
            slot=spec.slot,
            **kw,
        )
        self.records.append(record)
        self._pending = None
        if st in (STATUS_OK, STATUS_SKIPPED):
            consumed = True
        elif st == STATUS_ABORTED:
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
        return record

    # -- persistence ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Full state: config, counters, pending spec, records and archive (JSON-ready)."""
        return {
            "format": STATE_FORMAT,
            "experiment_id": self.experiment_id,
            "config": self.config.to_dict(),
            "slot": self._slot,
            "attempt": self._attempt,
            "aborts": self._aborts,
            "pending": None if self._pending is None else self._pending.to_dict(),
            "records": [r.to_dict() for r in self.records],
            "archives": {k: a.to_dict() for k, a in self.archives.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RepeatabilityStudy:
        """Restore; the archive is rebuilt from the records and checked against the stored one."""
        try:
            if d.get("format") != STATE_FORMAT:
                raise ValueError(f"unknown repeatability state format {d.get('format')!r}")
            study = cls(RepeatabilityConfig.from_mapping(d["config"]), str(d["experiment_id"]))
            study.records = [TrialRecordData.from_mapping(r) for r in d["records"]]
            study._slot = int(d["slot"])
            study._attempt = int(d["attempt"])
            study._aborts = int(d["aborts"])
            pending = d["pending"]
            study._pending = None if pending is None else TrialSpec.from_mapping(pending)
            stored = {k: Archive.from_dict(a) for k, a in d["archives"].items()}
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed repeatability state: missing or bad {exc!r}") from exc
        ids = [r.trial_id for r in study.records]
        if ids != list(range(len(ids))):
            raise ValueError("repeatability state: trial ids are not 0..n-1 in order")
        if study._pending is not None and study._pending.trial_id != len(ids):
            raise ValueError(
                f"repeatability state: pending trial {study._pending.trial_id} != next id "
                f"{len(ids)}"
            )
        archive = Archive(study.config.grid)
        for r in study.records:
            if r.status == STATUS_OK:
                archive.add(r.parameters, r.dx, r.dy, r.dpsi, r.trial_id)
        study.archives = {ARM_REPEAT: archive}
        if stored != study.archives:
            raise ValueError(
                "repeatability state: stored archive differs from what the records imply"
            )
        return study


Scheduler = Experiment | RepeatabilityStudy


def make_config(values: Mapping[str, Any]) -> SchedulerConfig:
    """Planner parameters -> the config of their protocol (keys of the other kind dropped)."""
    if values.get("protocol") == PROTOCOL:
        return RepeatabilityConfig.from_mapping(
            {k: v for k, v in values.items() if k not in EXPERIMENT_ONLY_KEYS}
        )
    return ExperimentConfig.from_mapping(
        {k: v for k, v in values.items() if k not in STUDY_ONLY_KEYS}
    )


def new_scheduler(config: SchedulerConfig, experiment_id: str = "") -> Scheduler:
    """A fresh scheduler for a config."""
    if isinstance(config, RepeatabilityConfig):
        return RepeatabilityStudy(config, experiment_id)
    return Experiment(config, experiment_id)


def scheduler_from_dict(d: Mapping[str, Any]) -> Scheduler:
    """Restore a scheduler from its state, dispatching on the state format."""
    if d.get("format") == STATE_FORMAT:
        return RepeatabilityStudy.from_dict(d)
    return Experiment.from_dict(d)
