"""Navigation report from the episodes' bags alone: one top-down plot per episode, a summary table.

Each step's bag (``<results_dir>/<episode_id>/step_NNN``, written by ``trial_recorder`` for the
``navigator``) holds the goal, the plan (predicted behavior, its std, the elite) in its metadata,
the step's TrialRecord and the mocap stream from before the motors started until after the
cooldown. From these alone the report takes, per step: the pose before (first valid mocap frame)
and after (last valid frame), the measured behavior recomputed from the mocap between the
driver's on/off stamps (the descriptor's definition), and the predicted one. An episode reached
its target when its last pose lies within the tolerance.

    nav_report RESULTS_OR_EPISODE_DIR... [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_nav.planning import Pose2D

KIND = "navigation"
STATUS_TEXT = {0: "ok", 2: "tracking lost", 3: "driver fault", 4: "aborted", 5: "sim fault"}


@dataclass(frozen=True)
class StepView:
    """One step as read back from its bag."""

    step: int
    bag: str
    status: int
    parameters: tuple[int, ...]
    predicted: tuple[float, float, float]
    measured: tuple[float, float, float] | None  # recomputed from the bag's mocap
    pose_before: Pose2D | None
    pose_after: Pose2D | None


@dataclass
class EpisodeView:
    """One episode as read back from its bags."""

    episode_id: str
    target: tuple[float, float]
    tolerance: float
    max_steps: int
    adapt: bool
    steps: list[StepView] = field(default_factory=list)

    @property
    def final(self) -> Pose2D | None:
        """Last tracked pose of the episode."""
        for s in reversed(self.steps):
            if s.pose_after is not None:
                return s.pose_after
        return self.steps[0].pose_before if self.steps else None

    @property
    def final_error(self) -> float:
        """Distance of the last tracked pose to the target, m."""
        f = self.final
        return math.nan if f is None else f.distance_to(*self.target)

    @property
    def reached(self) -> bool:
        """Whether the last tracked pose is within the tolerance of the target."""
        return bool(self.final_error <= self.tolerance)

    @property
    def outcome(self) -> str:
        """Outcome: reached, budget spent, the last step's failure / incomplete."""
        if self.reached:
            return "reached"
        if self.steps and self.steps[-1].status != 0:
            return STATUS_TEXT.get(self.steps[-1].status, f"status {self.steps[-1].status}")
        if len(self.steps) >= self.max_steps:
            return "budget spent"
        return "incomplete"


def _pose(frames: Any, k: int, yaw_index: int) -> Pose2D:
    c = frames.positions[k].mean(axis=0)
    r = frames.rotations[k, yaw_index]
    return Pose2D(float(c[0]), float(c[1]), math.atan2(float(r[1, 0]), float(r[0, 0])))


def read_step(
    path: Path, bodies: Sequence[str], yaw_reference: str
) -> tuple[dict[str, str], StepView]:
    """Metadata and view of one step bag (BagError if unreadable)."""
    from tensegrity_qd.core import compute_behavior
    from tensegrity_qd.io import frames_from_bag, read_trial_bag, window_frames, window_ns

    bag = read_trial_bag(path)
    meta = bag.metadata
    frames, _ = frames_from_bag(bag, bodies)
    valid = np.flatnonzero(frames.tracked.all(axis=1)) if len(frames) else np.array([], int)
    yaw_index = list(bodies).index(yaw_reference)
    before = _pose(frames, int(valid[0]), yaw_index) if valid.size else None
    after = _pose(frames, int(valid[-1]), yaw_index) if valid.size else None
    measured = None
    window = window_ns(bag)
    if window is not None:
        w = window_frames(frames, window[0] * 1e-9, window[1] * 1e-9)
        b = compute_behavior(w, yaw_reference, bodies)
        if b.ok:
            measured = (b.dx, b.dy, b.dpsi)
    view = StepView(
        step=int(meta.get("step", bag.trial_id)),
        bag=str(path),
        status=bag.status,
        parameters=tuple(int(v) for v in (bag.trial_record or {}).get("parameters", ())),
        predicted=(
            float(meta["predicted_dx"]),
            float(meta["predicted_dy"]),
            float(meta["predicted_dpsi"]),
        ),
        measured=measured,
        pose_before=before,
        pose_after=after,
    )
    return meta, view


def find_step_bags(paths: Iterable[Path | str]) -> list[Path]:
    """Every rosbag2 directory at or below ``paths``."""
    found: set[Path] = set()
    for p in (Path(v) for v in paths):
        if (p / "metadata.yaml").is_file():
            found.add(p)
        elif p.is_dir():
            found.update(m.parent for m in p.rglob("metadata.yaml"))
    return sorted(found)


def read_episodes(
    paths: Iterable[Path | str],
    bodies: Sequence[str] = ("strut_1", "strut_2", "strut_3"),
    yaw_reference: str = "strut_1",
) -> tuple[list[EpisodeView], list[str]]:
    """Episodes (sorted by id, steps in order) and the problems of unreadable bags."""
    from tensegrity_qd.io import BagError

    episodes: dict[str, EpisodeView] = {}
    problems: list[str] = []
    for path in find_step_bags(paths):
        try:
            meta, view = read_step(path, bodies, yaw_reference)
        except (BagError, KeyError, ValueError) as exc:
            problems.append(f"{path}: {exc}")
            continue
        if meta.get("kind") != KIND:
            continue
        eid = meta["episode_id"]
        ep = episodes.get(eid)
        if ep is None:
            ep = episodes[eid] = EpisodeView(
                eid,
                (float(meta["target_x"]), float(meta["target_y"])),
                float(meta["tolerance"]),
                int(meta["max_steps"]),
                meta.get("adapt", "true") == "true",
            )
        ep.steps.append(view)
    for ep in episodes.values():
        ep.steps.sort(key=lambda s: s.step)
    return [episodes[k] for k in sorted(episodes)], problems


def summary(episodes: Sequence[EpisodeView]) -> dict[str, Any]:
    """Success rate, mean steps and final errors over episodes."""
    n = len(episodes)
    errors = [e.final_error for e in episodes if math.isfinite(e.final_error)]
    return {
        "episodes": n,
        "reached": sum(e.reached for e in episodes),
        "success_rate": (sum(e.reached for e in episodes) / n) if n else math.nan,
        "mean_steps": float(np.mean([len(e.steps) for e in episodes])) if n else math.nan,
        "mean_final_error_m": float(np.mean(errors)) if errors else math.nan,
        "median_final_error_m": float(np.median(errors)) if errors else math.nan,
    }


def summary_table(episodes: Sequence[EpisodeView]) -> str:
    """Markdown table: one line per episode, then the totals."""
    lines = [
        "| episode | target (m) | tol (m) | adapt | steps | outcome | final error (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in episodes:
        lines.append(
            f"| {e.episode_id} | ({e.target[0]:+.3f}, {e.target[1]:+.3f}) | {e.tolerance:.2f} | "
            f"{'on' if e.adapt else 'off'} | {len(e.steps)} | {e.outcome} | {e.final_error:.3f} |"
        )
    s = summary(episodes)
    lines += [
        "",
        f"episodes {s['episodes']}, reached {s['reached']} ({100 * s['success_rate']:.0f} %), "
        f"mean steps {s['mean_steps']:.2f}, mean final error {s['mean_final_error_m']:.3f} m, "
        f"median {s['median_final_error_m']:.3f} m",
    ]
    return "\n".join(lines)


def world_arrow(pose: Pose2D, b: tuple[float, float, float]) -> tuple[float, float]:
    """A robot-frame displacement rotated into the mocap frame by the pose's yaw."""
    c, s = math.cos(pose.psi), math.sin(pose.psi)
    return (c * b[0] - s * b[1], s * b[0] + c * b[1])


def plot_episode(episode: EpisodeView, path: Path) -> Path:
    """Top-down plot: path, target with tolerance, predicted (dashed) and measured arrows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(6, 6))
    tx, ty = episode.target
    ax.add_patch(Circle((tx, ty), episode.tolerance, color="tab:green", alpha=0.25))
    ax.plot([tx], [ty], "x", color="tab:green", ms=10, label="target")
    poses = [s.pose_before for s in episode.steps[:1]] + [s.pose_after for s in episode.steps]
    pts = np.array([(p.x, p.y) for p in poses if p is not None])
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], "-o", color="0.3", ms=3, lw=1, label="tracked path")
        ax.plot(pts[:1, 0], pts[:1, 1], "s", color="k", label="start")
    for i, s in enumerate(episode.steps):
        p = s.pose_before
        if p is None:
            continue
        px, py = world_arrow(p, s.predicted)
        ax.arrow(p.x, p.y, px, py, color="tab:blue", ls="--", width=0.002, head_width=0.02,
                 length_includes_head=True, label="predicted" if i == 0 else None)  # fmt: skip
        if s.measured is not None:
            mx, my = world_arrow(p, s.measured)
            ax.arrow(p.x, p.y, mx, my, color="tab:red", width=0.002, head_width=0.02,
                     length_includes_head=True, label="measured" if i == 0 else None)  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, mocap frame)")
    ax.set_ylabel("y (m, mocap frame)")
    ax.set_title(
        f"{episode.episode_id}: {episode.outcome} in {len(episode.steps)} steps, "
        f"error {episode.final_error:.3f} m",
        fontsize=9,
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def write_report(paths: Sequence[Path | str], out: Path) -> tuple[list[EpisodeView], list[str]]:
    """Read the bags under ``paths`` and write plots, summary.md and summary.json to ``out``."""
    episodes, problems = read_episodes(paths)
    out.mkdir(parents=True, exist_ok=True)
    for e in episodes:
        plot_episode(e, out / f"{e.episode_id}.png")
    text = summary_table(episodes)
    if problems:
        text += "\n\nunreadable bags:\n" + "\n".join(f"- {p}" for p in problems)
    (out / "summary.md").write_text(text + "\n", encoding="utf-8")
    data = {
        "summary": summary(episodes),
        "episodes": [
            {
                "episode_id": e.episode_id, "target": e.target, "tolerance": e.tolerance,
                "adapt": e.adapt, "outcome": e.outcome, "final_error_m": e.final_error,
                "steps": [asdict(s) for s in e.steps],
            }
            for e in episodes
        ],
        "problems": problems,
    }  # fmt: skip
    (out / "summary.json").write_text(json.dumps(data, indent=1, default=str), encoding="utf-8")
    return episodes, problems


def main(argv: list[str] | None = None) -> None:
    """Command line: ``nav_report PATH... [--out DIR]``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", type=Path, help="results dir(s) or episode dir(s)")
    parser.add_argument("--out", type=Path, default=Path("nav_report"), help="output folder")
    args = parser.parse_args(argv)
    episodes, problems = write_report(args.paths, args.out)
    print(summary_table(episodes))
    for p in problems:
        print(f"unreadable: {p}")
    if not episodes:
        print("no navigation episodes found")
        raise SystemExit(1)


if __name__ == "__main__":
    main()
