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
REEVAL = "reevaluation"  # the re-evaluation phase (tensegrity_qd.core.PHASE_REEVAL)
STATUS_OK, STATUS_SKIPPED = 0, 1  # TrialRecord status values (tensegrity_qd.core.Status)


def arm_stats(
    records: list[dict[str, Any]], cells: int = GRID_CELLS
) -> dict[str, tuple[float, float]]:
    """(coverage, QD score) per arm from trial records (OK search trials with a bin only)."""
    return {arm: (len(best) / cells, sum(best.values())) for arm, best in _elites(records).items()}


def _elites(records: list[dict[str, Any]]) -> dict[str, dict[int, float]]:
    """Per arm, the best fitness of every filled bin (re-evaluation trials fill none)."""
    arms = sorted({str(r.get("arm", "")) for r in records} - {SHARED, ""}) or [SHARED]
    out: dict[str, dict[int, float]] = {}
    for arm in arms:
        best: dict[int, float] = {}
        for r in records:
            fitness = r.get("fitness")
            if (r.get("arm") not in (arm, SHARED) or r.get("status") != 0 or fitness is None
                    or r.get("phase") == REEVAL):  # fmt: skip
                continue
            b = int(r.get("bin", -1))
            if b >= 0 and math.isfinite(float(fitness)):
                best[b] = max(best.get(b, -math.inf), float(fitness))
        out[arm] = best
    return out


def reeval_trials(
    records: list[dict[str, Any]], k: int, budget: int = 0, checkpoint: Path | None = None
) -> int:
    """Re-evaluation trials (slots) of the budget: ``k`` re-runs of every final elite.

    The checkpoint's fixed plan (a fleet's, once its search is over) when it has one; else
    ``k`` times the elites of the checkpoint's archives now (the records' filled bins when it is
    unreadable): exact from the search's end. At most ``budget // k`` elites.
    """
    if k < 1:
        return 0
    elites = None
    if checkpoint is not None:
        with contextlib.suppress(OSError, ValueError, TypeError, AttributeError, KeyError):
            state = json.loads(checkpoint.read_text())
            if isinstance(plan := state.get("reeval_plan"), list):
                return len(plan)
            elites = sum(len(a["elites"]) for a in state["archives"].values())
    if elites is None:
        elites = sum(len(best) for best in _elites(records).values())
    if budget > 0:
        elites = min(elites, budget // k)
    return k * elites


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
def experiment_progress(
    exp_dir: Path, total: int, period: float = 0.5, reeval_k: int = 0, reeval_budget: int = 0
) -> Iterator[IO[str]]:
    """Show a bar of budget slots while the body runs; yields a stream for node output.

    ``total``: the search's slots; with ``reeval_k`` the bar's total adds the re-evaluation's
    (:func:`reeval_trials`: it grows with the archive, exact from the search's end).
    """
    path, checkpoint = exp_dir / "trials.jsonl", exp_dir / "checkpoint.json"
    records = read_records(path)
    initial = slots_done(records, checkpoint)  # a resumed experiment starts where it was

    def bar_total(records: list[dict[str, Any]]) -> int:
        return total + reeval_trials(records, reeval_k, reeval_budget, checkpoint)

    bar = tqdm(total=bar_total(records), initial=initial, unit="slot", dynamic_ncols=True,
               desc="slots", smoothing=0.05)  # fmt: skip
    stop = threading.Event()

    def show(seen: int) -> int:
        records = read_records(path)
        done = slots_done(records, checkpoint)
        if (new_total := bar_total(records)) != bar.total:
            bar.total = new_total
            bar.refresh()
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
