"""The paper's experiment protocols (Algorithm 1 and its random control) as plans, ROS-free.

* ``paper``: ``n_shared`` random trials (phase ``shared_random``, arm ``shared``) feed BOTH
  archives, then ``n_arm`` MAP-Elites trials (arm ``map_elites``, parameters from its emitter:
  the paper's uniform-elite Gaussian mutation by default) and ``n_arm`` random-control trials
  (arm ``random``), alternating when ``interleave_arms`` (so drift of the robot, battery or floor
  affects both arms alike) or all MAP-Elites trials first.
* ``map_elites``: ``n_shared`` random then ``n_arm`` emitter trials on one archive.
* ``random``: ``n_shared`` + ``n_arm`` random trials on one archive.

If an emitter slot finds its archive empty, it falls back to random parameters. Scheduling,
retries, records and checkpoints: :mod:`tensegrity_qd.core.schedulers.base`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from tensegrity_qd.core import checks
from tensegrity_qd.core.archive import Archive, GridSpec
from tensegrity_qd.core.emitters import EMITTERS, Emitter, make_emitter
from tensegrity_qd.core.records import (
    ARM_MAP_ELITES,
    ARM_RANDOM,
    ARM_REPEAT,
    ARM_SHARED,
    PHASE_MUTATION,
    PHASE_RANDOM,
    PHASE_SHARED,
    PROTOCOLS,
    ProtocolName,
    TrialRecordData,
    tell_order,
)
from tensegrity_qd.core.schedulers.base import Scheduler, Slot, fill_archives
from tensegrity_qd.core.stores import check_archive, make_store

DEFAULT_EMITTER = "gaussian"


def arms_of(protocol: str) -> tuple[str, ...]:
    """Archive names of a protocol."""
    table: dict[str, tuple[str, ...]] = {
        ProtocolName.PAPER: (ARM_MAP_ELITES, ARM_RANDOM),
        ProtocolName.MAP_ELITES: (ARM_MAP_ELITES,),
        ProtocolName.RANDOM: (ARM_RANDOM,),
        ProtocolName.REPEATABILITY: (ARM_REPEAT,),
    }
    arms = table.get(protocol)
    if arms is None:
        raise ValueError(f"unknown protocol {protocol!r}; expected one of {PROTOCOLS}")
    return arms


@dataclass(frozen=True)
class ExperimentConfig:
    """Experiment configuration; validated on construction (ValueError names the problem).

    ``sigma`` (mutation, speed units), ``threshold`` (skip when f1+f2+f3 < threshold),
    ``duration`` and ``cooldown`` (s) are our defaults: the paper does not state them.
    ``emitter`` names the MAP-Elites arm's emitter (:data:`~tensegrity_qd.core.emitters.EMITTERS`)
    and ``emitter_options`` its keyword options (``gaussian`` takes ``sigma`` from here).
    """

    protocol: str = "paper"
    n_shared: int = 100
    n_arm: int = 400
    sigma: float = 25.0
    emitter_options: Mapping[str, Any] = field(default_factory=dict)
    threshold: int = 100
    duration: float = 10.0
    cooldown: float = 5.0
    seed: int = 0
    grid: GridSpec = field(default_factory=GridSpec)
    interleave_arms: bool = True
    max_retries: int = 2
    emitter: str = DEFAULT_EMITTER
    archive: str = "grid"
    archive_options: Mapping[str, Any] = field(default_factory=dict)
    reeval_k: int = 0
    reeval_budget: int = 0
    max_trials: int = 0

    def __post_init__(self) -> None:
        """Validate every field."""
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {self.protocol!r}; expected one of {PROTOCOLS}")
        set_ = object.__setattr__
        set_(self, "n_shared", checks.integer("n_shared", self.n_shared, 1))
        set_(self, "n_arm", checks.integer("n_arm", self.n_arm, 1))
        set_(self, "sigma", checks.number("sigma", self.sigma, 0.0, True))
        set_(self, "threshold", checks.threshold(self.threshold))
        set_(self, "duration", checks.number("duration", self.duration, 0.0, True))
        set_(self, "cooldown", checks.number("cooldown", self.cooldown, 0.0, False))
        set_(self, "seed", checks.integer("seed", self.seed, 0))
        if not isinstance(self.interleave_arms, bool):
            raise ValueError(f"interleave_arms must be a bool, got {self.interleave_arms!r}")
        set_(self, "max_retries", checks.integer("max_retries", self.max_retries, 0))
        set_(self, "grid", checks.grid(self.grid))
        if self.emitter not in EMITTERS:
            raise ValueError(f"unknown emitter {self.emitter!r}; valid emitters: {sorted(EMITTERS)}")
        if not isinstance(self.emitter_options, Mapping):
            raise ValueError(f"emitter_options must be a mapping, got {self.emitter_options!r}")
        set_(self, "emitter_options", dict(self.emitter_options))
        self.make_emitter()  # bad options fail here, before anything moves
        if not isinstance(self.archive_options, Mapping):
            raise ValueError(f"archive_options must be a mapping, got {self.archive_options!r}")
        set_(self, "archive_options", dict(self.archive_options))
        check_archive(self.archive, self.archive_options,
                      self.emitter if ARM_MAP_ELITES in self.arms else None)  # fmt: skip
        self._check_reevaluation()

    def _check_reevaluation(self) -> None:
        """K >= 1 re-runs, a budget that can re-run one elite and fits in what max_trials leaves."""
        set_ = object.__setattr__
        k = self.reeval_k
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"reeval_k must be >= 1 re-runs per elite (0: no re-evaluation), got {k!r}")
        set_(self, "reeval_budget", checks.integer("reeval_budget", self.reeval_budget, 0))
        set_(self, "max_trials", checks.integer("max_trials", self.max_trials, 0))
        if self.reeval_budget and k < 1:
            raise ValueError(f"reeval_budget {self.reeval_budget} needs reeval_k >= 1 re-runs per elite, got {k}")
        if k and self.reeval_budget and self.reeval_budget < k:
            raise ValueError(f"reeval_budget {self.reeval_budget} cannot re-run one elite reeval_k = {k} times")
        if self.max_trials:
            search = self.total_slots
            left = self.max_trials - search
            if left < 0:
                raise ValueError(f"max_trials {self.max_trials} is smaller than the search's {search} trials")
            if k and self.reeval_budget > left:
                raise ValueError(
                    f"reeval_budget {self.reeval_budget} is larger than what is left of max_trials "
                    f"{self.max_trials} after the search's {search} trials ({left})"
                )
            if k and left < k:
                raise ValueError(
                    f"max_trials {self.max_trials} leaves {left} trials after the search's {search}: "
                    f"too few to re-run one elite reeval_k = {k} times"
                )
            if k and not self.reeval_budget:
                set_(self, "reeval_budget", left)

    @property
    def arms(self) -> tuple[str, ...]:
        """Archive names."""
        return arms_of(self.protocol)

    @property
    def total_slots(self) -> int:
        """Budget: trials that consume a slot (OK or skipped, or given up after retries)."""
        return self.n_shared + self.n_arm * (2 if self.protocol == ProtocolName.PAPER else 1)

    def make_emitter(self) -> Emitter:
        """A fresh emitter for the MAP-Elites arm."""
        options = dict(self.emitter_options)
        if self.emitter == DEFAULT_EMITTER:
            options.setdefault("sigma", self.sigma)
        return make_emitter(self.emitter, **options)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (``from_mapping`` inverts it)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["grid"] = self.grid.to_dict()
        d["emitter_options"] = dict(self.emitter_options)
        d["archive_options"] = dict(self.archive_options)
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> ExperimentConfig:
        """Build from a mapping; unknown keys raise ValueError naming them.

        Configs written before emitters were pluggable have no ``emitter``: the paper's.
        """
        checks.keys("experiment", d, (f.name for f in fields(cls)))
        return cls(**dict(d))


class PaperPlan:
    """Slot order of the ``paper``, ``map_elites`` and ``random`` protocols."""

    def __init__(self, config: ExperimentConfig) -> None:
        """Plan of ``config``."""
        self.config = config

    def slot(self, k: int) -> Slot:
        """Phase and arm of budget slot ``k``; MAP-Elites slots ask the arm's emitter."""
        c = self.config
        if k < c.n_shared:
            arm = ARM_SHARED if c.protocol == ProtocolName.PAPER else c.arms[0]
            return Slot(PHASE_SHARED, arm, c.duration)
        j = k - c.n_shared
        if c.protocol == ProtocolName.MAP_ELITES:
            mutation = True
        elif c.protocol == ProtocolName.RANDOM:
            mutation = False
        else:
            mutation = (j % 2 == 0) if c.interleave_arms else (j < c.n_arm)
        if mutation:
            return Slot(PHASE_MUTATION, ARM_MAP_ELITES, c.duration, emit=True)
        return Slot(PHASE_RANDOM, ARM_RANDOM, c.duration)


class Experiment(Scheduler):
    """Scheduler of the paper's protocols: :class:`PaperPlan` plus the MAP-Elites emitter."""

    CONFIG = ExperimentConfig
    FORMAT = "tensegrity_qd.experiment/1"
    config: ExperimentConfig

    def __init__(self, config: ExperimentConfig, experiment_id: str = "") -> None:
        """Start an experiment with no trial run yet."""
        emitters = {ARM_MAP_ELITES: config.make_emitter()} if ARM_MAP_ELITES in config.arms else {}
        super().__init__(config, PaperPlan(config), experiment_id, emitters)

    def slot_phase(self, slot: int) -> tuple[str, str]:
        """(phase, arm) of a budget slot."""
        s = self.plan.slot(slot)
        return s.phase, s.arm


def archives_from_records(
    records: Iterable[TrialRecordData | Mapping[str, Any]],
    spec: GridSpec,
    protocol: str | None = None,
    archive: str = "grid",
    archive_options: Mapping[str, Any] | None = None,
) -> dict[str, Archive]:
    """Rebuild the reported archives implied by records (OK trials only, in tell order).

    Tell order (:func:`~tensegrity_qd.core.records.tell_order`): the order the planner filled
    its archives in, from the records' tell stamps (bags) — a fleet's is not trial-id order.

    Shared-arm trials feed every archive of the protocol (taken from the records when
    ``protocol`` is None). ``archive``: the MAP-Elites arm's store kind (the random arm's is
    always the plain grid); re-evaluation-phase records feed none.
    """
    recs = tell_order(TrialRecordData.coerce(r) for r in records)
    if protocol is None:
        protocols = {r.protocol for r in recs}
        if len(protocols) > 1:
            raise ValueError(f"records mix protocols {sorted(protocols)}")
        protocol = protocols.pop() if protocols else ProtocolName.PAPER.value
    stores = {arm: make_store(archive, spec, archive_options) if arm == ARM_MAP_ELITES
              else make_store("grid", spec) for arm in arms_of(protocol)}  # fmt: skip
    fill_archives(stores, recs)
    return {arm: s.archive for arm, s in stores.items()}
