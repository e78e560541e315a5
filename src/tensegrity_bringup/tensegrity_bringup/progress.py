"""A progress bar (tqdm) for an experiment run by the graph: slots done, ETA, coverage, QD score.

The planner appends one JSON record per finished trial to ``<experiment>/trials.jsonl``; a
watcher thread follows that file (nothing on the ROS graph), so the bar works for any graph the
supervisor starts. The bar counts budget slots (a retried trial's slot once), so it ends at 100 %
with retries shown beside it; the checkpoint's slot counter is the exact count when readable. Coverage and QD score per arm follow the paper's archives: an arm's archive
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
STATUS_OK, STATUS_SKIPPED = 0, 1  # TrialRecord status values (tensegrity_qd.core.Status)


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


def slots_done(records: list[dict[str, Any]], checkpoint: Path | None = None) -> int:
    """Budget slots consumed: the checkpoint's counter, else what the records alone show.

    From the records: a slot is consumed once a trial of it is OK or skipped, or a later slot
    started (a slot given up after its retries shows when the next one starts).
    """
    if checkpoint is not None:
        with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
            return int(json.loads(checkpoint.read_text())["slot"])
    done: set[int] = set()
    latest = -1
    for r in records:
        slot = int(r.get("slot", -1))
        if r.get("status") in (STATUS_OK, STATUS_SKIPPED):
            done.add(slot)
        latest = max(latest, slot)
    done.update(s for s in {int(r.get("slot", -1)) for r in records} if s < latest)
    done.discard(-1)
    return len(done)


def retries(records: list[dict[str, Any]]) -> int:
    """Trials that ran a slot again (attempt > 0)."""
    return sum(1 for r in records if int(r.get("attempt", 0)) > 0)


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
    """Show a bar of budget slots while the body runs; yields a stream for node output."""
    path, checkpoint = exp_dir / "trials.jsonl", exp_dir / "checkpoint.json"
    records = read_records(path)
    initial = slots_done(records, checkpoint)  # a resumed experiment starts where it was
    bar = tqdm(total=total, initial=initial, unit="slot", dynamic_ncols=True, desc="slots",
               smoothing=0.05)  # fmt: skip
    stop = threading.Event()

    def show(seen: int) -> int:
        records = read_records(path)
        done = slots_done(records, checkpoint)
        if done != seen:
            bar.update(done - seen)
        stats = arm_stats(records)
        extra = retries(records)
        bar.set_postfix_str(
            (f"retries {extra}  " if extra else "")
            + "  ".join(f"{arm}: cov {100 * c:.1f}% QD {q:.1f}" for arm, (c, q) in stats.items())
        )
        return done

    seen = [initial]

    def watch() -> None:
        size = -1
        while not stop.wait(period):
            try:
                now = path.stat().st_size
            except OSError:  # no trial finished yet
                continue
            if now != size:
                size = now
                seen[0] = show(seen[0])

    thread = threading.Thread(target=watch, name="progress", daemon=True)
    thread.start()
    try:
        yield _TqdmWriter()  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()
        seen[0] = show(seen[0])  # the last trial's slot (the checkpoint is written before it)
        bar.close()
