"""A progress bar (tqdm) for an experiment run by the graph: trials done, ETA, coverage, QD score.

The planner appends one JSON record per finished trial to ``<experiment>/trials.jsonl``; a
watcher thread follows that file (nothing on the ROS graph), so the bar works for any graph the
supervisor starts. Coverage and QD score per arm follow the paper's archives: an arm's archive
holds the shared random trials plus its own (864 bins, the best fitness per bin).
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from tqdm import tqdm  # type: ignore[import-untyped]

GRID_CELLS = 12 * 12 * 6
SHARED = "shared"


def arm_stats(
    records: list[dict[str, Any]], cells: int = GRID_CELLS
) -> dict[str, tuple[float, float]]:
    """(coverage, QD score) per arm from trial records (OK trials with a bin only)."""
    arms = sorted({str(r.get("arm", "")) for r in records} - {SHARED, ""}) or [SHARED]
    out: dict[str, tuple[float, float]] = {}
    for arm in arms:
        best: dict[int, float] = {}
        for r in records:
            fitness = r.get("fitness")
            if r.get("arm") not in (arm, SHARED) or r.get("status") != 0 or fitness is None:
                continue
            b = int(r.get("bin", -1))
            if b >= 0 and math.isfinite(float(fitness)):
                best[b] = max(best.get(b, -math.inf), float(fitness))
        out[arm] = (len(best) / cells, sum(best.values()))
    return out


class _TqdmWriter:
    """A text stream that prints above the bar (for the supervisor's node output)."""

    def write(self, text: str) -> int:
        if text.strip():
            tqdm.write(text.rstrip("\n"))
        return len(text)

    def flush(self) -> None:
        """Nothing buffered."""


def read_records(path: Path) -> list[dict[str, Any]]:
    """Records of a trials.jsonl (a partial last line is skipped)."""
    records = []
    with contextlib.suppress(OSError):
        for line in path.read_text().splitlines():
            with contextlib.suppress(ValueError):
                records.append(json.loads(line))
    return records


@contextlib.contextmanager
def experiment_progress(exp_dir: Path, total: int, period: float = 0.5) -> Iterator[IO[str]]:
    """Show a bar while the body runs; yields a stream to print node output through."""
    path = exp_dir / "trials.jsonl"
    initial = len(read_records(path))  # a resumed experiment starts where it was
    bar = tqdm(total=total, initial=initial, unit="trial", dynamic_ncols=True, desc="trials",
               smoothing=0.05)  # fmt: skip
    stop = threading.Event()

    def watch() -> None:
        seen = initial
        while not stop.wait(period):
            records = read_records(path)
            if len(records) == seen:
                continue
            bar.update(len(records) - seen)
            seen = len(records)
            stats = arm_stats(records)
            bar.set_postfix_str(
                "  ".join(f"{arm}: cov {100 * c:.1f}% QD {q:.1f}" for arm, (c, q) in stats.items())
            )

    thread = threading.Thread(target=watch, name="progress", daemon=True)
    thread.start()
    try:
        yield _TqdmWriter()  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()
        bar.close()
