"""Finding trial bags in folders and the replay playlist, ROS-free."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from tensegrity_qd.core.records import TrialRecordData
from tensegrity_qd.io.bag_io import BagError, TrialBag, iter_experiment_bags, read_trial_bag
from tensegrity_qd.io.messages import record_from_message_dict, with_bag_metadata

# --------------------------------------------------------------------------------------------
# Finding bags
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BagProblem:
    """A path that could not be used as a trial bag, and why."""

    path: Path
    problem: str

    def __str__(self) -> str:
        return f"{self.path}: {self.problem}"


def is_bag_dir(path: Path) -> bool:
    """True when `path` looks like one bag (metadata.yaml, an .mcap file or the recorder sidecar)."""
    if not path.is_dir():
        return False
    return (
        (path / "metadata.yaml").is_file()
        or (path / "trial.json").is_file()
        or any(path.glob("*.mcap"))
    )


def _problem(exc: BagError) -> BagProblem:
    return BagProblem(exc.path, exc.problem)


def collect_bags(paths: Iterable[Path | str]) -> tuple[list[TrialBag], list[BagProblem]]:
    """Readable trial bags of `paths` (in the given order, each folder sorted by trial id).

    A path may be one bag, an experiment folder (with ``bags/``) or a folder of bags. Unreadable
    bags and paths that are none of these become :class:`BagProblem` entries; nothing raises.
    """
    bags: list[TrialBag] = []
    problems: list[BagProblem] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            problems.append(BagProblem(path, "does not exist"))
            continue
        if path.is_file():
            where = path.parent if path.suffix == ".mcap" else path
            problems.append(
                BagProblem(
                    path,
                    f"is a file; give the bag folder ({where}) or the experiment folder",
                )
            )
            continue
        if is_bag_dir(path):
            try:
                bags.append(read_trial_bag(path))
            except BagError as exc:
                problems.append(_problem(exc))
            continue
        try:
            items = list(iter_experiment_bags(path))
        except BagError as exc:
            problems.append(_problem(exc))
            continue
        if not items:
            problems.append(BagProblem(path, "no bags found (expected bags/trial_NNNNN/ folders)"))
        for item in items:
            if isinstance(item, BagError):
                problems.append(_problem(item))
            else:
                bags.append(item)
    return bags, problems


def trial_record_of(bag: TrialBag) -> TrialRecordData | None:
    """The bag's TrialRecord as TrialRecordData (:func:`with_bag_metadata`), or None."""
    if bag.trial_record is None:
        return None
    return with_bag_metadata(record_from_message_dict(bag.trial_record), bag)


def window_ns(bag: TrialBag) -> tuple[int, int] | None:
    """(motors_on, motors_off) of the bag's TrialRecord in ns; None without a window."""
    rec = bag.trial_record
    if rec is None:
        return None
    on, off = rec.get("motors_on"), rec.get("motors_off")
    if not isinstance(on, dict) or not isinstance(off, dict):
        return None
    a = int(on["sec"]) * 1_000_000_000 + int(on["nanosec"])
    b = int(off["sec"]) * 1_000_000_000 + int(off["nanosec"])
    return (a, b) if a > 0 and b > a else None


# --------------------------------------------------------------------------------------------
# Replay playlist
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlayItem:
    """One message of a playlist: play at `play_ns` after the start (at rate 1)."""

    play_ns: int
    log_ns: int  # original log (receive) time: the /clock value to publish
    topic: str
    msgtype: str
    raw: bytes
    bag: int  # index of the bag in the playlist


def topic_selected(topic: str, topics: Sequence[str] | None, exclude: Sequence[str] = ()) -> bool:
    """Topic filter: in `topics` (all when None or empty) and not in `exclude`."""
    return (not topics or topic in topics) and topic not in exclude


def bag_offsets(bags: Sequence[TrialBag], max_gap: float = 1.0) -> list[int]:
    """Play offset (ns) of each bag's first message.

    Bags play back to back, the original gap between two kept up to `max_gap` seconds (a
    negative gap, e.g. bags of two experiments, becomes 0).
    """
    if max_gap < 0:
        raise ValueError(f"max_gap must be >= 0 s, got {max_gap}")
    offsets: list[int] = []
    cursor = 0
    prev_end: int | None = None
    for bag in bags:
        length = round(bag.duration_s * 1e9)
        if prev_end is not None:
            gap = min(max(bag.start_ns - prev_end, 0), round(max_gap * 1e9))
            cursor += gap
        offsets.append(cursor)
        cursor += length
        prev_end = bag.start_ns + length
    return offsets


def playlist(
    bags: Sequence[TrialBag],
    topics: Sequence[str] | None = None,
    exclude: Sequence[str] = (),
    start_offset: float = 0.0,
    max_gap: float = 1.0,
) -> Iterator[PlayItem]:
    """Every selected message of `bags` in play order (each bag in log-time order).

    ``play_ns`` counts from the playlist start (first message of the first bag) minus
    `start_offset` seconds; messages before the offset are left out.
    """
    if not math.isfinite(start_offset) or start_offset < 0:
        raise ValueError(f"start_offset must be >= 0 s, got {start_offset}")
    skip_ns = round(start_offset * 1e9)
    offsets = bag_offsets(bags, max_gap)
    for k, bag in enumerate(bags):
        wanted = [t for t in bag.topics if topic_selected(t, topics, exclude)]
        if not wanted:
            continue
        base = offsets[k]
        length = round(bag.duration_s * 1e9)
        if base + length < skip_ns:
            continue
        for topic, msgtype, log_ns, raw in bag.raw_messages(wanted):
            play = base + (log_ns - bag.start_ns) - skip_ns
            if play < 0:
                continue
            yield PlayItem(play, log_ns, topic, msgtype, raw, k)




@dataclass
class Pacer:
    """Wall-clock schedule of a playlist that never bursts (the replay's pacing, ROS-free).

    A message ``play_s`` seconds into the playlist is due at ``start + play_s / rate``. When the
    player is later than that by more than ``max_lag`` (a busy machine starved it), the rest of
    the schedule shifts by the delay instead of the overdue messages going out at once: the
    recording's spacing is kept, which is what a subscriber with a shallow best-effort queue
    (sensor-data QoS, depth 5) needs to receive every message.
    """

    start: float
    rate: float = 1.0
    max_lag: float = 0.01
    slips: int = 0  # times the schedule shifted
    slipped: float = 0.0  # seconds it shifted in all

    def wait(self, play_s: float, now: float) -> float:
        """Seconds to wait before sending the message at ``play_s`` (0: send it now)."""
        late = now - (self.start + play_s / self.rate)
        if late > self.max_lag:
            self.start += late
            self.slips += 1
            self.slipped += late
            return 0.0
        return max(0.0, -late)
