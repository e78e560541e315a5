"""Resumable ask/tell scheduler of the paper's experiment protocols, ROS-free.

Protocols:

* ``paper``: ``n_shared`` random trials (phase ``shared_random``, arm ``shared``) feed BOTH
  archives, then ``n_arm`` MAP-Elites mutation trials (arm ``map_elites``) and ``n_arm``
  random-control trials (arm ``random``), alternating when ``interleave_arms`` (so drift of
  the robot, battery or floor affects both arms alike) or all mutation trials first.
* ``map_elites``: ``n_shared`` random then ``n_arm`` mutation trials on one archive.
* ``random``: ``n_shared`` + ``n_arm`` random trials on one archive.

Determinism: the parameters of budget slot ``k`` come from ``default_rng([seed, k])`` and the
archive contents, so ``ask`` depends only on the seed and the outcomes told so far, asking
twice returns the same spec, and a resumed experiment continues exactly as an
uninterrupted one (the RNG "state" is the slot counter, stored in the checkpoint).

Retry policy: a budget slot is consumed by an OK or skipped trial. A failed trial
(tracking lost, driver fault, sim fault) is recorded, NOT added to any archive, and its
parameters are retried under the next trial id up to ``max_retries`` times; after that the
slot is given up (consumed) so the experiment always ends. An aborted trial (planner
interrupted, e.g. found pending after a crash) is recorded and retried without counting
against ``max_retries``. Every attempt gets its own trial id, so no trial is lost or counted
twice. If a mutation slot finds its archive empty, it falls back to random parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from tensegrity_qd.core.archive import Archive, GridSpec
from tensegrity_qd.core.records import (
    ARM_MAP_ELITES,
    ARM_RANDOM,
    ARM_SHARED,
    PHASE_MUTATION,
    PHASE_RANDOM,
    PHASE_SHARED,
    PROTOCOLS,
    STATUS_ABORTED,
    STATUS_NAMES,
    STATUS_OK,
    STATUS_SKIPPED,
    STATUS_TRACKING_LOST,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
)
from tensegrity_qd.core.variation import below_threshold, mutate, random_parameters


def arms_of(protocol: str) -> tuple[str, ...]:
    """Archive names of a protocol."""
    if protocol == "paper":
        return (ARM_MAP_ELITES, ARM_RANDOM)
    if protocol == "map_elites":
        return (ARM_MAP_ELITES,)
    if protocol == "random":
        return (ARM_RANDOM,)
    raise ValueError(f"unknown protocol {protocol!r}; expected one of {PROTOCOLS}")


def _positive_int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) <= 0:
        raise ValueError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def _number(name: str, v: Any, minimum: float, strict: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    if (strict and float(v) <= minimum) or (not strict and float(v) < minimum):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {minimum}, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class ExperimentConfig:
    """Experiment configuration; validated on construction (ValueError names the problem).

    ``sigma`` (mutation, speed units), ``threshold`` (skip when f1+f2+f3 < threshold),
    ``duration`` and ``cooldown`` (s) are our defaults: the paper does not state them.
    """

    protocol: str = "paper"
    n_shared: int = 100
    n_arm: int = 400
    sigma: float = 25.0
    threshold: int = 100
    duration: float = 10.0
    cooldown: float = 5.0
    seed: int = 0
    interleave_arms: bool = True
    max_retries: int = 2
    grid: GridSpec = field(default_factory=GridSpec)

    def __post_init__(self) -> None:
        """Validate every field."""
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {self.protocol!r}; expected one of {PROTOCOLS}")
        object.__setattr__(self, "n_shared", _positive_int("n_shared", self.n_shared))
        object.__setattr__(self, "n_arm", _positive_int("n_arm", self.n_arm))
        object.__setattr__(self, "sigma", _number("sigma", self.sigma, 0.0, True))
        t = self.threshold
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t <= 765:
            raise ValueError(f"threshold must be an integer 0..765 (sum of 3 speeds), got {t!r}")
        object.__setattr__(self, "threshold", int(t))
        object.__setattr__(self, "duration", _number("duration", self.duration, 0.0, True))
        object.__setattr__(self, "cooldown", _number("cooldown", self.cooldown, 0.0, False))
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ValueError(f"seed must be a non-negative integer, got {s!r}")
        object.__setattr__(self, "seed", int(s))
        if not isinstance(self.interleave_arms, bool):
            raise ValueError(f"interleave_arms must be a bool, got {self.interleave_arms!r}")
        r = self.max_retries
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or r < 0:
            raise ValueError(f"max_retries must be a non-negative integer, got {r!r}")
        object.__setattr__(self, "max_retries", int(r))
        if isinstance(self.grid, Mapping):
            object.__setattr__(self, "grid", GridSpec.from_mapping(self.grid))
        elif not isinstance(self.grid, GridSpec):
            raise ValueError(f"grid must be a GridSpec or a mapping, got {self.grid!r}")

    @property
    def arms(self) -> tuple[str, ...]:
        """Archive names."""
        return arms_of(self.protocol)

    @property
    def total_slots(self) -> int:
        """Budget: trials that consume a slot (OK or skipped, or given up after retries)."""
        return self.n_shared + self.n_arm * (2 if self.protocol == "paper" else 1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (``from_mapping`` inverts it)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["grid"] = self.grid.to_dict()
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> ExperimentConfig:
        """Build from a mapping; unknown keys raise ValueError naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown experiment config key(s): {unknown}; known: {sorted(known)}")
        return cls(**dict(d))


def archives_from_records(
    records: Iterable[TrialRecordData | Mapping[str, Any]],
    spec: GridSpec,
    protocol: str | None = None,
) -> dict[str, Archive]:
    """Rebuild the archives implied by records (OK trials only, in trial order).

    Shared-arm trials feed every archive of the protocol (taken from the records when
    ``protocol`` is None).
    """
    recs = sorted((TrialRecordData.coerce(r) for r in records), key=lambda r: r.trial_id)
    if protocol is None:
        protocols = {r.protocol for r in recs}
        if len(protocols) > 1:
            raise ValueError(f"records mix protocols {sorted(protocols)}")
        protocol = protocols.pop() if protocols else "paper"
    archives = {arm: Archive(spec) for arm in arms_of(protocol)}
    for r in recs:
        if r.status != STATUS_OK:
            continue
        targets = list(archives) if r.arm == ARM_SHARED else [r.arm]
        for arm in targets:
            if arm not in archives:
                raise ValueError(f"trial {r.trial_id} feeds arm {r.arm!r} not in {list(archives)}")
            archives[arm].add(r.parameters, r.dx, r.dy, r.dpsi, r.trial_id)
    return archives


def check_outcome(
    spec: TrialSpec | None, outcome: TrialOutcome
) -> tuple[TrialSpec, tuple[float, float, float]]:
    """Validate an outcome against the pending spec; return the spec and the behavior.

    Shared by every scheduler's ``tell``: ValueError names a tell without a pending trial, for
    another trial, with an unknown status, a skip mismatch, or an OK outcome with a non-finite
    behavior.
    """
    if spec is None:
        raise ValueError(f"tell for trial {outcome.trial_id} but no trial is pending (ask first)")
    if outcome.trial_id != spec.trial_id:
        raise ValueError(f"tell for trial {outcome.trial_id} but trial {spec.trial_id} is pending")
    st = outcome.status
    if st not in STATUS_NAMES:
        raise ValueError(f"unknown trial status {st!r}; expected one of {sorted(STATUS_NAMES)}")
    if spec.skip and st not in (STATUS_SKIPPED, STATUS_ABORTED):
        raise ValueError(f"trial {spec.trial_id} is below threshold: tell STATUS_SKIPPED")
    if st == STATUS_SKIPPED and not spec.skip:
        raise ValueError(f"trial {spec.trial_id} is not below threshold but told as skipped")
    b = (outcome.dx, outcome.dy, outcome.dpsi)
    if st == STATUS_OK and not all(math.isfinite(v) for v in b):
        raise ValueError(f"trial {spec.trial_id}: OK outcome with non-finite behavior {b}")
    return spec, b


class Experiment:
    """Ask/tell scheduler holding the archives and trial records of one experiment."""

    def __init__(self, config: ExperimentConfig, experiment_id: str = "") -> None:
        """Start an experiment with no trial run yet."""
        self.config = config
        self.experiment_id = experiment_id
        self.archives: dict[str, Archive] = {arm: Archive(config.grid) for arm in config.arms}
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

    def slot_phase(self, slot: int) -> tuple[str, str]:
        """(phase, arm) of a budget slot."""
        c = self.config
        if slot < c.n_shared:
            return PHASE_SHARED, (ARM_SHARED if c.protocol == "paper" else c.arms[0])
        k = slot - c.n_shared
        if c.protocol == "map_elites":
            return PHASE_MUTATION, ARM_MAP_ELITES
        if c.protocol == "random":
            return PHASE_RANDOM, ARM_RANDOM
        mutation = (k % 2 == 0) if c.interleave_arms else (k < c.n_arm)
        return (PHASE_MUTATION, ARM_MAP_ELITES) if mutation else (PHASE_RANDOM, ARM_RANDOM)

    def ask(self) -> TrialSpec | None:
        """Next trial to run (None when done); the same spec until it is told."""
        if self._pending is not None:
            return self._pending
        if self.done:
            return None
        phase, arm = self.slot_phase(self._slot)
        rng = np.random.default_rng([self.config.seed, self._slot])
        parent: int | None = None
        if phase == PHASE_MUTATION and len(self.archives[arm]) > 0:
            elite = self.archives[arm].sample_elite(rng)
            params = mutate(elite.parameters, self.config.sigma, rng)
            parent = elite.trial_id
        else:
            params = random_parameters(rng)
        self._pending = TrialSpec(
            trial_id=self.next_trial_id,
            phase=phase,
            arm=arm,
            parameters=params,
            skip=below_threshold(params, self.config.threshold),
            parent_trial_id=parent,
            attempt=self._attempt,
            slot=self._slot,
            duration=self.config.duration,
        )
        return self._pending

    def skipped_outcome(self, spec: TrialSpec) -> TrialOutcome:
        """Outcome to tell for a spec with ``skip`` set."""
        return TrialOutcome(
            spec.trial_id,
            STATUS_SKIPPED,
            status_detail=f"sum of speeds {sum(spec.parameters)} < threshold "
            f"{self.config.threshold}",
        )

    def tell(self, outcome: TrialOutcome) -> TrialRecordData:
        """Record the outcome of the pending spec, update the archive(s), advance the budget."""
        spec, b = check_outcome(self._pending, outcome)
        st = outcome.status
        kw: dict[str, Any] = {}
        if st == STATUS_OK:
            targets = list(self.archives) if spec.arm == ARM_SHARED else [spec.arm]
            results = [self.archives[a].add(spec.parameters, *b, spec.trial_id) for a in targets]
            r = results[0]
            kw = {
                "fitness": r.fitness,
                "bin": r.bin,
                "bin_index": r.bin_index,
                "out_of_bounds": r.out_of_bounds,
                "new_elite": any(x.new_elite for x in results),
            }
        measured = st in (STATUS_OK, STATUS_TRACKING_LOST)
        record = TrialRecordData(
            experiment_id=self.experiment_id,
            trial_id=spec.trial_id,
            protocol=self.config.protocol,
            phase=spec.phase,
            arm=spec.arm,
            parameters=spec.parameters,
            duration=self.config.duration,
            status=st,
            status_detail=outcome.status_detail,
            dx=outcome.dx if measured else 0.0,
            dy=outcome.dy if measured else 0.0,
            dpsi=outcome.dpsi if measured else 0.0,
            tracking_quality=outcome.tracking_quality,
            frames=outcome.frames,
            motors_on=outcome.motors_on,
            motors_off=outcome.motors_off,
            parent_trial_id=spec.parent_trial_id,
            attempt=spec.attempt,
            slot=spec.slot,
            **kw,
        )
        self.records.append(record)
        self._pending = None
        self._advance(st)
        return record

    def _advance(self, status: int) -> None:
        if status in (STATUS_OK, STATUS_SKIPPED):
            consumed = True
        elif status == STATUS_ABORTED:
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
        """Full state: config, counters, pending spec, records and archives (JSON-ready)."""
        return {
            "format": "tensegrity_qd.experiment/1",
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
    def from_dict(cls, d: Mapping[str, Any]) -> Experiment:
        """Restore; archives are rebuilt from the records and checked against the stored ones."""
        try:
            if d.get("format") != "tensegrity_qd.experiment/1":
                raise ValueError(f"unknown experiment state format {d.get('format')!r}")
            exp = cls(ExperimentConfig.from_mapping(d["config"]), str(d["experiment_id"]))
            exp.records = [TrialRecordData.from_mapping(r) for r in d["records"]]
            exp._slot = int(d["slot"])
            exp._attempt = int(d["attempt"])
            exp._aborts = int(d["aborts"])
            pending = d["pending"]
            exp._pending = None if pending is None else TrialSpec.from_mapping(pending)
            stored = {k: Archive.from_dict(a) for k, a in d["archives"].items()}
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed experiment state: missing or bad {exc!r}") from exc
        ids = [r.trial_id for r in exp.records]
        if ids != list(range(len(ids))):
            raise ValueError(
                "experiment state: trial ids are not 0..n-1 in order (lost or duplicated)"
            )
        if exp._pending is not None and exp._pending.trial_id != len(ids):
            raise ValueError(
                f"experiment state: pending trial {exp._pending.trial_id} != next id {len(ids)}"
            )
        exp.archives = archives_from_records(exp.records, exp.config.grid, exp.config.protocol)
        if set(stored) != set(exp.archives) or any(stored[k] != exp.archives[k] for k in stored):
            raise ValueError("experiment state: stored archives differ from what the records imply")
        return exp


def run_outcomes(
    exp: Experiment,
    evaluate: Callable[[TrialSpec], TrialOutcome],
    max_trials: int | None = None,
) -> list[TrialRecordData]:
    """Drive ``exp`` with ``evaluate(spec) -> TrialOutcome`` (skips handled); for tests/sims."""
    out: list[TrialRecordData] = []
    while max_trials is None or len(out) < max_trials:
        spec = exp.ask()
        if spec is None:
            break
        outcome = exp.skipped_outcome(spec) if spec.skip else evaluate(spec)
        out.append(exp.tell(outcome))
    return out
