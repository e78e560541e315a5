"""The experiment folder: frozen config, checkpoint, trials.jsonl, bags, reports; ROS-free.

<results_dir>/<experiment_id>/
config.json       frozen config (seed, code version, planner settings), written once
checkpoint.json   scheduler state after every step (atomic), the resume point
trials.jsonl      one trial record per line (a convenience copy of the checkpoint's)
bags/trial_NNNNN  one rosbag2 (MCAP) per trial
report/           Table I, Fig. 5, Fig. 6 (``repeatability/`` for a repeatability study)
"""

from __future__ import annotations

import json
import os
import subprocess
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from tensegrity_qd.core import PROTOCOL as REPEATABILITY
from tensegrity_qd.core import Scheduler, SchedulerConfig, TrialRecordData, new_scheduler
from tensegrity_qd.io.checkpoint import (
    CheckpointError,
    load_scheduler,
    save_experiment,
    save_json_atomic,
)

CONFIG = "config.json"
CHECKPOINT = "checkpoint.json"
TRIALS = "trials.jsonl"
BAGS = "bags"


class ConfigurationError(ValueError):
    """Bad configuration: reported before any motor turns (the one spelling of it)."""


def package_version() -> str:
    """Version of tensegrity_qd: the installed distribution's, else the source tree's package.xml."""
    try:
        return metadata.version("tensegrity_qd")
    except metadata.PackageNotFoundError:
        xml = Path(__file__).resolve().parents[2] / "package.xml"
        version = ET.parse(xml).findtext("version") if xml.is_file() else None
        return version or "0+unknown"


def code_version(env: Mapping[str, str] | None = None) -> str:
    """Package version plus the git commit of the source tree when known.

    ``TQD_CODE_VERSION`` in ``env`` overrides the git lookup.
    """
    version = (env if env is not None else os.environ).get("TQD_CODE_VERSION", "")
    if not version:
        try:
            version = subprocess.run(
                ["git", "-C", str(Path(__file__).resolve().parent), "describe", "--always",
                 "--dirty"],
                capture_output=True, text=True, timeout=5, check=False,
            ).stdout.strip()  # fmt: skip
        except (OSError, subprocess.SubprocessError):
            version = ""
    base = package_version()
    return f"{base}+{version}" if version else base


def default_experiment_id(config: SchedulerConfig, now: datetime | None = None) -> str:
    """``<protocol>-s<seed>-<UTC time>``."""
    t = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    return f"{config.protocol}-s{config.seed}-{t}"


@dataclass
class ExperimentFolder:
    """One experiment's folder, opened for a run (new or resumed)."""

    path: Path
    experiment: Scheduler
    resumed: bool
    ignored: tuple[str, ...] = ()  # parameters that differ from the frozen config (resume)

    @property
    def checkpoint(self) -> Path:
        """The checkpoint file."""
        return self.path / CHECKPOINT

    @property
    def report_dir(self) -> Path:
        """Where the report goes (``repeatability/`` for a study, else ``report/``)."""
        protocol = self.experiment.config.protocol
        return self.path / ("repeatability" if protocol == REPEATABILITY else "report")

    def bag_path(self, trial_id: int) -> Path:
        """The bag folder of a trial."""
        return self.path / BAGS / f"trial_{trial_id:05d}"

    def save(self) -> None:
        """Checkpoint the scheduler atomically."""
        save_experiment(self.checkpoint, self.experiment)

    def append(self, record: TrialRecordData) -> None:
        """Add a record to trials.jsonl."""
        with (self.path / TRIALS).open("a") as f:
            f.write(json.dumps(record.to_dict()) + "\n")

    def sync_trials(self) -> None:
        """Rewrite trials.jsonl from the checkpoint when a crash left it behind."""
        path = self.path / TRIALS
        lines = path.read_text().splitlines() if path.exists() else []
        records = self.experiment.records
        if len(lines) != len(records):
            tmp = path.with_suffix(".jsonl.tmp")
            tmp.write_text("".join(json.dumps(r.to_dict()) + "\n" for r in records))
            tmp.replace(path)

    @classmethod
    def open(cls, results_dir: Path, config: SchedulerConfig, experiment_id: str = "",
             extra: Mapping[str, Any] | None = None) -> ExperimentFolder:  # fmt: skip
        """Create the folder of a new experiment, or resume the one with that id.

        A resumed experiment keeps its frozen config (``ignored`` names parameters that differ).
        ConfigurationError names an id that is not a plain folder name, an unwritable folder or
        a checkpoint that cannot be resumed.
        """
        exp_id = experiment_id or default_experiment_id(config)
        if "/" in exp_id or exp_id in (".", ".."):
            raise ConfigurationError(f"experiment_id {exp_id!r} must be a plain folder name")
        path = Path(results_dir).expanduser() / exp_id
        try:
            (path / BAGS).mkdir(parents=True, exist_ok=True)
            probe = path / ".write-test"
            probe.write_text("ok")
            probe.unlink()
        except OSError as exc:
            raise ConfigurationError(f"results folder {path} is not writable: {exc}") from exc
        checkpoint = path / CHECKPOINT
        if checkpoint.exists():
            try:
                experiment = load_scheduler(checkpoint)
            except (CheckpointError, ValueError) as exc:
                raise ConfigurationError(f"cannot resume from {checkpoint}: {exc}") from exc
            frozen, asked = experiment.config.to_dict(), config.to_dict()
            ignored = tuple(sorted(k for k in frozen if frozen[k] != asked.get(k)))
            folder = cls(path, experiment, True, ignored)
            folder.sync_trials()
            return folder
        experiment = new_scheduler(config, exp_id)
        frozen_config = {
            "experiment_id": exp_id,
            "created": datetime.now(UTC).isoformat(),
            "code_version": code_version(),
            "config": config.to_dict(),
            "planner": dict(extra or {}),
        }
        save_json_atomic(path / CONFIG, frozen_config)
        folder = cls(path, experiment, False)
        folder.save()
        return folder
