"""The paper's repeatability study (section III) as a resumable ask/tell scheduler, ROS-free.

``K`` parameter sets (``n_sets``; chosen at random among those NOT below the speed threshold,
distinct, or given as ``parameter_sets``) are each run ``R`` times (``repeats``) at every trial
length in ``durations`` (paper: 15 sets x 30 runs, 10 each at 5, 10 and 15 s). It is the one
:class:`~tensegrity_qd.core.schedulers.base.Scheduler` with :class:`RepeatabilityPlan` (fixed
parameters per slot, no emitter), so the runner and the planner node run it like any protocol,
and its bags replay like any other.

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
by :mod:`tensegrity_qd.analysis.study_report`. Retry policy as in :mod:`tensegrity_qd.core.schedulers.base`:
a failed trial is retried under the next trial id up to ``max_retries`` times, an aborted one
without counting against the limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from tensegrity_qd.core import checks
from tensegrity_qd.core.archive import GridSpec
from tensegrity_qd.core.records import ARM_REPEAT, PHASE_REPEAT, ProtocolName
from tensegrity_qd.core.schedulers.base import Scheduler, Slot
from tensegrity_qd.core.schedulers.paper import Experiment, ExperimentConfig
from tensegrity_qd.core.variation import P_MAX, P_MIN, below_threshold, random_parameters

PROTOCOL = ProtocolName.REPEATABILITY.value
STATE_FORMAT = "tensegrity_qd.repeatability/1"
# Planner parameters that only one kind of protocol uses (dropped for the other kind).
EXPERIMENT_ONLY_KEYS = (
    "n_shared", "n_arm", "sigma", "interleave_arms", "duration", "emitter", "emitter_options",
    "archive", "archive_options", "reeval_k", "reeval_budget", "max_trials",
)  # fmt: skip
STUDY_ONLY_KEYS = ("n_sets", "repeats", "durations", "parameter_sets")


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
        set_(self, "n_sets", checks.integer("n_sets", self.n_sets, 1))
        set_(self, "repeats", checks.integer("repeats", self.repeats, 2))  # spread needs 2 repeats
        set_(self, "threshold", checks.threshold(self.threshold))
        set_(self, "seed", checks.integer("seed", self.seed, 0))
        set_(self, "max_retries", checks.integer("max_retries", self.max_retries, 0))
        set_(self, "cooldown", checks.number("cooldown", self.cooldown, 0.0, False))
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
        set_(self, "grid", checks.grid(self.grid))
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
        checks.keys("repeatability", d, (f.name for f in fields(cls)))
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


class RepeatabilityPlan:
    """Slot order of the study: R blocks, each a seeded permutation of every (set, length)."""

    def __init__(self, config: RepeatabilityConfig) -> None:
        """Plan of ``config``."""
        self.config = config

    def cell(self, slot: int) -> tuple[int, int, int]:
        """(set index, duration index, repeat index) of a budget slot."""
        c = self.config
        if not 0 <= slot < c.total_slots:
            raise ValueError(f"slot {slot} outside 0..{c.total_slots - 1}")
        block, pos = divmod(slot, c.block_size)
        cell = int(np.random.default_rng([c.seed, 1, block]).permutation(c.block_size)[pos])
        set_index, duration_index = divmod(cell, len(c.durations))
        return set_index, duration_index, block

    def slot(self, k: int) -> Slot:
        """Fixed parameters and length of budget slot ``k``."""
        s, d, _ = self.cell(k)
        c = self.config
        return Slot(PHASE_REPEAT, ARM_REPEAT, c.durations[d], parameters=c.parameter_sets[s])


class RepeatabilityStudy(Scheduler):
    """Scheduler of the repeatability study (:class:`RepeatabilityPlan`, no emitter)."""

    CONFIG = RepeatabilityConfig
    FORMAT = STATE_FORMAT
    config: RepeatabilityConfig
    plan: RepeatabilityPlan

    def __init__(self, config: RepeatabilityConfig, experiment_id: str = "") -> None:
        """Start a study with no trial run yet."""
        super().__init__(config, RepeatabilityPlan(config), experiment_id)

    def slot_plan(self, slot: int) -> tuple[int, int, int]:
        """(set index, duration index, repeat index) of a budget slot."""
        return self.plan.cell(slot)

    def run_order(self) -> list[tuple[tuple[int, int, int], float]]:
        """(parameters, duration) of every slot in run order."""
        slots = (self.plan.slot(k) for k in range(self.config.total_slots))
        return [(s.parameters, s.duration) for s in slots if s.parameters is not None]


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
    """Restore a scheduler of any protocol from its state (dispatch on the state format)."""
    return Scheduler.from_dict(d)
