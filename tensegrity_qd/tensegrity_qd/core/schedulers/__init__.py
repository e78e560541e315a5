"""Schedulers of the experiment protocols (paper, map_elites, random, repeatability)."""

from __future__ import annotations

from tensegrity_qd.core.schedulers.base import (
    ConfigLike,
    Plan,
    Scheduler,
    Slot,
    check_outcome,
    fill_archives,
    run_outcomes,
)
from tensegrity_qd.core.schedulers.paper import (
    DEFAULT_EMITTER,
    Experiment,
    ExperimentConfig,
    PaperPlan,
    archives_from_records,
    arms_of,
)
from tensegrity_qd.core.schedulers.repeatability import (
    EXPERIMENT_ONLY_KEYS,
    PROTOCOL,
    STATE_FORMAT,
    STUDY_ONLY_KEYS,
    RepeatabilityConfig,
    RepeatabilityPlan,
    RepeatabilityStudy,
    SchedulerConfig,
    make_config,
    new_scheduler,
    random_sets,
    scheduler_from_dict,
)

__all__ = [
    "DEFAULT_EMITTER",
    "EXPERIMENT_ONLY_KEYS",
    "PROTOCOL",
    "STATE_FORMAT",
    "STUDY_ONLY_KEYS",
    "ConfigLike",
    "Experiment",
    "ExperimentConfig",
    "PaperPlan",
    "Plan",
    "RepeatabilityConfig",
    "RepeatabilityPlan",
    "RepeatabilityStudy",
    "Scheduler",
    "SchedulerConfig",
    "Slot",
    "archives_from_records",
    "arms_of",
    "check_outcome",
    "fill_archives",
    "make_config",
    "new_scheduler",
    "random_sets",
    "run_outcomes",
    "scheduler_from_dict",
]
