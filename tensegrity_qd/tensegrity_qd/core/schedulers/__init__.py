"""Schedulers of the experiment protocols (paper, map_elites, random, repeatability)."""

from __future__ import annotations

from tensegrity_qd.core.schedulers.experiment import (
    Experiment,
    ExperimentConfig,
    archives_from_records,
    arms_of,
    check_outcome,
    run_outcomes,
)
from tensegrity_qd.core.schedulers.repeatability import (
    ARM_REPEAT,
    EXPERIMENT_ONLY_KEYS,
    PHASE_REPEAT,
    PROTOCOL,
    STATE_FORMAT,
    STUDY_ONLY_KEYS,
    RepeatabilityConfig,
    RepeatabilityStudy,
    Scheduler,
    SchedulerConfig,
    make_config,
    new_scheduler,
    random_sets,
    scheduler_from_dict,
)

__all__ = [
    "ARM_REPEAT",
    "EXPERIMENT_ONLY_KEYS",
    "PHASE_REPEAT",
    "PROTOCOL",
    "STATE_FORMAT",
    "STUDY_ONLY_KEYS",
    "Experiment",
    "ExperimentConfig",
    "RepeatabilityConfig",
    "RepeatabilityStudy",
    "Scheduler",
    "SchedulerConfig",
    "archives_from_records",
    "arms_of",
    "check_outcome",
    "make_config",
    "new_scheduler",
    "random_sets",
    "run_outcomes",
    "scheduler_from_dict",
]
