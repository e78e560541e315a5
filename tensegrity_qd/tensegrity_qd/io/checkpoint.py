"""Atomic JSON checkpoints (tmp file in the same folder, fsync, os.replace, fsync folder)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from tensegrity_qd.core import Scheduler, scheduler_from_dict


class CheckpointError(RuntimeError):
    """A checkpoint could not be written, or read back (missing, truncated, corrupt)."""


def save_json_atomic(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as JSON to ``path`` atomically: readers see the old or the new file."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    try:
        text = json.dumps(data, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"cannot serialise checkpoint {target}: {exc}") from exc
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise CheckpointError(f"cannot write checkpoint in {folder}: {exc}") from exc
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise CheckpointError(f"cannot write checkpoint {target}: {exc}") from exc
    return target


def load_json(path: str | os.PathLike[str]) -> Any:
    """Read a JSON checkpoint; CheckpointError names the file and the problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"cannot read checkpoint {p}: {exc}") from exc
    if not text.strip():
        raise CheckpointError(f"checkpoint {p} is empty")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CheckpointError(
            f"checkpoint {p} is corrupt or truncated (line {exc.lineno}, column {exc.colno}): "
            f"{exc.msg}"
        ) from exc


def save_experiment(path: str | os.PathLike[str], experiment: Scheduler) -> Path:
    """Checkpoint an experiment atomically (call after every tell)."""
    return save_json_atomic(path, experiment.to_dict())


def _load_state(path: str | os.PathLike[str]) -> dict[str, Any]:
    data = load_json(path)
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {path} does not hold an experiment (not a JSON object)")
    return data


def load_scheduler(path: str | os.PathLike[str]) -> Scheduler:
    """Restore the checkpoint of any protocol's scheduler (dispatch on the state format)."""
    data = _load_state(path)
    try:
        return scheduler_from_dict(data)
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {path} is invalid: {exc}") from exc
