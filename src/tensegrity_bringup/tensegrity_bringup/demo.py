"""`demo` command (`make demo`): the paper's experiment on the simulated lab, end to end.

Starts the simulated lab and every node as separate processes (sim_lab, motor_driver,
qtm_bridge, behavior_descriptor, trial_recorder, map_elites) on accelerated sim time, runs the
`paper` protocol (shared random phase, then MAP-Elites mutation versus random control) with a
reduced budget by default, shows the planner's progress, then rebuilds Table I and the figures
from the trial bags alone and prints them.

Every flag is checked before any node starts. Ctrl-C or SIGTERM stops the graph in order (the
planner cancels the drive, the driver leaves the motors at 0, the recorder closes the bag) and
exits 130 or 143 with "interrupted after N of M trials; resume with --experiment-id ID".
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from tensegrity_bringup.graph import (
    GraphError,
    GraphRunner,
    Interrupted,
    NodeSpec,
    dds_environment,
    load_graph,
    reserve_domain_id,
    run_graph,
    share_file,
)
from tensegrity_bringup.progress import experiment_progress

DEFAULT_SHARED, DEFAULT_ARM = 10, 20
PAPER_SHARED, PAPER_ARM = 100, 400
# repeatability study (paper section III: 15 sets x 10 repeats x 5, 10 and 15 s)
DEFAULT_SETS, DEFAULT_REPEATS, PAPER_SETS, PAPER_REPEATS = 4, 4, 15, 10
PAPER_DURATIONS = (5.0, 10.0, 15.0)
MAX_TRIAL_DURATION = 120.0  # motor_driver's max_drive_duration: longer drives are rejected
EXPERIMENT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
# Accelerated runs ask QTM for every 30th frame (10 Hz of the 300 Hz camera): a thirtieth of the
# messages for the bridge, descriptor, recorder and viz. The lab's lockstep holds land on streamed
# frames and the bridge stamps them with the camera time exactly (time_source qtm_clock), so a
# drive's first and last frames are its motors-on and motors-off instants (a drive a whole number
# of 0.1 s long) and behaviors agree with full rate within 2 mm and 0.5 deg
# (tests/sim/test_fidelity.py). Real time (--rtf 1) keeps AllFrames.
FAST_MOCAP_DIVISOR = 30
# Flat out (--rtf 0) the lab's physics is the graph's bottleneck: every other node keeps pace
# with it by design (the lab waits for the mocap stream beyond max_mocap_lag, holds for the
# driver's lockstep and at every scheduled start), so they run this many nice levels below
# sim_lab (their sessions' autogroups too: GraphRunner) and the physics gets a busy machine's CPU
# first. Issue 27: each node is a session, an autogroup the scheduler treats as an equal, so the
# one sim_lab stepping two robots' worlds in two threads got a single node's share, and its
# worker threads waited for a CPU as long as they ran. Results are the same at any priority.
FLAT_OUT_LAB_PRIORITY = 5
LAB_NODE = "sim_lab"


def mocap_stream_rate(rtf: float, divisor: int | None = None) -> str:
    """The bridge's `stream_rate` for a run at `rtf` (None: the default divisor of that mode)."""
    if divisor is None:
        divisor = 1 if rtf == 1.0 else FAST_MOCAP_DIVISOR
    return "AllFrames" if divisor <= 1 else f"FrequencyDivisor:{divisor}"


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def reeval_k(text: str) -> int:
    """Argparse type of --reeval-k: re-runs per elite, at least 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"--reeval-k must be >= 1 re-runs per elite, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """Argparse type: a positive integer, with a clear message otherwise."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"budget must be a positive integer, got {text!r}"
        ) from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"budget must be a positive integer, got {value}")
    return value


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{what} must be finite, got {text!r}")
    return value


def trial_duration(text: str) -> float:
    """Argparse type: motor run time per trial, 0 < s <= the driver's maximum."""
    value = _number(text, "--duration")
    if not 0 < value <= MAX_TRIAL_DURATION:
        raise argparse.ArgumentTypeError(
            f"--duration must be in (0, {MAX_TRIAL_DURATION:g}] s, got {text}"
        )
    return value


def non_negative(what: str) -> Any:
    """Argparse type: a finite number >= 0."""

    def parse(text: str) -> float:
        value = _number(text, what)
        if value < 0:
            raise argparse.ArgumentTypeError(f"{what} must be >= 0, got {text}")
        return value

    return parse


def seed_value(text: str) -> int:
    """Argparse type: a seed, an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be >= 0, got {value}")
    return value


def port_number(text: str) -> int:
    """Argparse type: a TCP port 1..65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 1..65535, got {value}")
    return value


def nice_levels(text: str) -> int:
    """Argparse type of --lab-priority: nice levels 0..19."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 19:
        raise argparse.ArgumentTypeError(f"--lab-priority must be an integer 0..19, got {text!r}")
    return value


def lab_priority(nodes: Sequence[NodeSpec], levels: int) -> dict[str, int]:
    """Nice levels of every node but the lab (``GraphRunner(nice=)``); none for 0."""
    return {n.name: levels for n in nodes if n.name != LAB_NODE} if levels else {}


def experiment_id(text: str) -> str:
    """Argparse type: a plain folder name (no path separators, no '..', no leading dot).

    The empty default (argparse passes string defaults through ``type`` too) means: a new id.
    """
    if text == "":
        return text
    if not EXPERIMENT_ID.match(text) or ".." in text:
        raise argparse.ArgumentTypeError(
            f"--experiment-id must be a plain name (letters, digits, '_', '-', '.'; no '/', "
            f"no '..', at most 128 characters), got {text!r}"
        )
    return text


def json_object(text: str) -> dict[str, Any]:
    """Argparse type: a JSON object (keyword options)."""
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not JSON: {text!r} ({exc})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object like '{{\"sigma\": 10}}', got {text!r}")
    return value


def port_free(port: int) -> bool:
    """True if nothing listens on 127.0.0.1:port."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def durations_list(text: str) -> list[float]:
    """Argparse type: comma-separated trial lengths in seconds, e.g. ``5,10,15``."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"durations must be seconds like 5,10,15, got {text!r}"
        ) from None
    if not values or any(not 0 < v <= MAX_TRIAL_DURATION for v in values):
        raise argparse.ArgumentTypeError(
            f"durations must be seconds in (0, {MAX_TRIAL_DURATION:g}], got {text!r}"
        )
    return values


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Command-line flags (documented in the README)."""
    p = argparse.ArgumentParser(prog="demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--full", action="store_true",
                   help="the paper's budget: 100 + 400 + 400 trials (repeatability: 15 x 10 x 3)")  # fmt: skip
    p.add_argument(
        "--n-shared", type=positive_int, help=f"shared random trials (default {DEFAULT_SHARED})"
    )
    p.add_argument("--n-arm", type=positive_int, help=f"trials per arm (default {DEFAULT_ARM})")
    p.add_argument("--protocol", default="paper",
                   choices=["paper", "map_elites", "random", "repeatability"])  # fmt: skip
    p.add_argument("--emitter", default="gaussian",
                   help="emitter of the MAP-Elites arm (gaussian: the paper's; iso_line, "
                        "curiosity, surrogate, bop_elites)")  # fmt: skip
    p.add_argument("--emitter-options", type=json_object, default={},
                   help='JSON keyword options of the emitter, e.g. \'{"sigma": 10}\'')  # fmt: skip
    p.add_argument("--archive", default="grid", choices=["grid", "adaptive", "deep_grid"],
                   help="archive of the MAP-Elites arm (grid: the paper's; adaptive: adaptive "
                        "sampling, each elite the median of its runs; deep_grid: Deep-Grid)")  # fmt: skip
    p.add_argument("--archive-options", type=json_object, default={},
                   help='JSON options of the archive, e.g. \'{"samples": 3}\' or \'{"depth": 5}\'')  # fmt: skip
    p.add_argument("--reeval-k", type=reeval_k, default=None,
                   help="after the search, re-run every final elite K times (the corrected "
                        "archive: Table I's corrected coverage and QD score)")  # fmt: skip
    p.add_argument("--reeval-budget", type=positive_int, default=None,
                   help="robot trials the re-evaluation may use (default: K x every elite)")  # fmt: skip
    p.add_argument("--max-trials", type=positive_int, default=None,
                   help="robot trials the whole experiment may use (search + re-evaluation)")  # fmt: skip
    p.add_argument("--n-sets", type=positive_int,
                   help=f"repeatability: parameter sets (default {DEFAULT_SETS})")  # fmt: skip
    p.add_argument("--repeats", type=positive_int,
                   help=f"repeatability: repeats per set and length (default {DEFAULT_REPEATS})")  # fmt: skip
    p.add_argument("--durations", type=durations_list, default=list(PAPER_DURATIONS),
                   help="repeatability: trial lengths, s (default 5,10,15)")  # fmt: skip
    p.add_argument("--seed", type=seed_value, default=0, help="experiment and simulator seed")
    p.add_argument(
        "--rtf",
        type=non_negative("--rtf"),
        default=0.0,
        help="sim real-time factor (0 = as fast as the graph keeps up)",
    )
    p.add_argument("--mocap-divisor", type=positive_int, default=None,
                   help=f"stream every n-th QTM frame (default {FAST_MOCAP_DIVISOR} when "
                   "accelerated, 1 = all 300 Hz at --rtf 1)")  # fmt: skip
    p.add_argument("--duration", type=trial_duration, default=10.0,
                   help="motor run time per trial, s")  # fmt: skip
    p.add_argument("--cooldown", type=non_negative("--cooldown"), default=2.0,
                   help="cooldown between trials, s")  # fmt: skip
    p.add_argument("--results", type=Path, default=Path("results"), help="results folder")
    p.add_argument("--experiment-id", type=experiment_id, default="",
                   help="resume (or name) an experiment: a plain folder name")  # fmt: skip
    p.add_argument(
        "--verbose", action="store_true", help="show every node's log, not only the planner's"
    )
    p.add_argument("--wall-clock-starts", action="store_true",
                   help="accelerated runs too: trial starts follow the software's timing (not "
                        "deterministic; the default at --rtf 1)")  # fmt: skip
    p.add_argument("--rest-timeout", type=non_negative("--rest-timeout"), default=None,
                   help="deterministic mode: the simulated lab gives up a scheduled trial start "
                        "once the planner has been out of the ROS graph this long, wall s "
                        "(default: sim_lab.yaml's 20; never while the planner is in it)")  # fmt: skip
    p.add_argument("--robot", default="",
                   help="simulated robot (tensegrity_sim.robots name or .json; default: "
                        "sim_lab.yaml's)")  # fmt: skip
    p.add_argument("--arena-radius", type=non_negative("--arena-radius"), default=1.0,
                   help="the tracked arena around the start, m: the lab assistant carries the "
                        "robot back from beyond it (default 1)")  # fmt: skip
    p.add_argument("--no-recentre", action="store_true",
                   help="the paper's behaviour: never walk the robot back from the arena's edge "
                        "(the lab assistant carries it back: a human intervention)")  # fmt: skip
    p.add_argument("--recentre-radius", type=non_negative("--recentre-radius"), default=0.7,
                   help="walk back before a trial when the robot is farther than this from the "
                        "arena's centre, m (default 0.7 of the 1 m arena)")  # fmt: skip
    p.add_argument("--recentre-tolerance", type=non_negative("--recentre-tolerance"),
                   default=0.25, help="... until it is this close to the centre, m (default 0.25)")  # fmt: skip
    p.add_argument("--recentre-min-elites", type=positive_int, default=5,
                   help="fewer elites so far: too thin to walk back, the assistant does it "
                        "(default 5)")  # fmt: skip
    p.add_argument("--robots", type=positive_int, default=1,
                   help="simulated robots exploring one archive together (robot_1..robot_N, "
                        "each its nodes under its namespace; default 1: today's graph)")  # fmt: skip
    p.add_argument("--archive-scope", choices=("shared", "per_robot"), default="shared",
                   help="with --robots N: one archive all robots explore (shared, the paper's "
                        "method: one repertoire of one robot design) or one per robot "
                        "(per_robot: each robot's own repertoire, Table I per robot)")  # fmt: skip
    p.add_argument("--mocap-bridge", choices=("shared", "per_robot"), default="shared",
                   help="with --robots N: one qtm_bridge for every robot (shared, the default: "
                        "one QTM connection and one decode, each robot's bodies published under "
                        "/robot_i; its death stops every robot) or one per robot (per_robot: "
                        "each decodes the whole stream; a bridge's death is its robot's only)")  # fmt: skip
    p.add_argument("--no-live-view", action="store_true",
                   help="do not start live_view (the Foxglove WebSocket server)")  # fmt: skip
    p.add_argument("--live-view-port", type=port_number, default=8765,
                   help="live_view port on 127.0.0.1 (default 8765)")  # fmt: skip
    p.add_argument("--lab-priority", type=nice_levels, default=None,
                   help="every node but sim_lab runs this many nice levels below it (default "
                        f"{FLAT_OUT_LAB_PRIORITY} flat out, --rtf 0, where the lab's physics is "
                        "the bottleneck the others keep pace with; 0 otherwise)")  # fmt: skip
    args = p.parse_args(argv)
    if args.lab_priority is None:
        args.lab_priority = FLAT_OUT_LAB_PRIORITY if args.rtf == 0 else 0
    try:  # a bad emitter or option stops here, before anything starts
        from tensegrity_qd.core.emitters import make_emitter

        make_emitter(args.emitter, **args.emitter_options)
    except ValueError as exc:
        p.error(f"--emitter {args.emitter}: {exc}")
    if args.protocol != "repeatability":  # archive, re-evaluation budget: before anything starts
        from tensegrity_qd.core import ExperimentConfig

        n_shared = args.n_shared or (PAPER_SHARED if args.full else DEFAULT_SHARED)
        n_arm = args.n_arm or (PAPER_ARM if args.full else DEFAULT_ARM)
        try:
            r = reeval_values(args)
            ExperimentConfig(protocol=args.protocol, n_shared=n_shared, n_arm=n_arm,
                             emitter=args.emitter, emitter_options=args.emitter_options,
                             archive=args.archive, archive_options=args.archive_options,
                             reeval_k=r["reeval_k"], reeval_budget=r["reeval_budget"],
                             max_trials=r["max_trials"])  # fmt: skip
        except ValueError as exc:
            p.error(str(exc))
    if args.robot:
        from tensegrity_sim.robots import load_robot

        try:
            load_robot(args.robot)
        except (ValueError, OSError) as exc:
            p.error(f"--robot {args.robot}: {exc}")
    try:  # re-centring settings: before anything starts
        from tensegrity_nav.recentre import RecentringSettings

        RecentringSettings(arena_radius=args.arena_radius, edge_radius=args.recentre_radius,
                           tolerance=args.recentre_tolerance, min_elites=args.recentre_min_elites)  # fmt: skip
    except ValueError as exc:
        p.error(str(exc).replace("recentre_", "--recentre-").replace("arena_radius", "--arena-radius"))
    if args.robots > 1:  # what a fleet does not run: refused before anything starts
        if args.protocol == "repeatability":
            p.error(f"--robots {args.robots}: the repeatability study runs on one robot")
        try:
            import tensegrity_sim.fleet_layout  # noqa: F401 (the simulated fleet's names)
        except ImportError as exc:
            p.error(f"--robots {args.robots}: this simulated lab hosts one robot ({exc})")
    elif args.archive_scope != "shared":
        p.error("--archive-scope per_robot: needs a fleet (--robots 2 or more)")
    if not args.no_live_view and not port_free(args.live_view_port):
        p.error(
            f"--live-view-port {args.live_view_port}: 127.0.0.1:{args.live_view_port} is in use "
            "(pick another port or --no-live-view)"
        )
    return args


def reeval_values(args: argparse.Namespace) -> dict[str, int]:
    """The planner's re-evaluation parameters from the flags (0: not given)."""
    if args.reeval_budget is not None and args.reeval_k is None:
        raise ValueError(f"--reeval-budget {args.reeval_budget} needs --reeval-k K (re-runs per elite)")
    return {"reeval_k": args.reeval_k or 0, "reeval_budget": args.reeval_budget or 0,
            "max_trials": args.max_trials or 0}  # fmt: skip


def trials_done(exp_dir: Path) -> int | None:
    """Budget slots the experiment's checkpoint says are done (None if unreadable)."""
    checkpoint = exp_dir / "checkpoint.json"
    if not checkpoint.exists():
        return 0
    try:
        from tensegrity_qd.io import load_scheduler

        return int(load_scheduler(checkpoint).slots_done)
    except Exception:
        return None


SIM_STATE = "sim_state"  # the simulated lab's snapshots at each drive's end (resume; sim only)
RUNS = "runs.jsonl"  # one line of instrument figures per run of the demo on the folder
# trial statuses whose drive reached its end (the lab snapshot of that end exists)
DRIVE_ENDED = (0, 2, 5)  # OK, TRACKING_LOST, SIM_FAULT


def last_drive_end(exp_dir: Path) -> float | None:
    """Motors-off (lab s) of the last drive the checkpoint records as having reached its end."""
    checkpoint = exp_dir / "checkpoint.json"
    if not checkpoint.exists():
        return None
    try:
        from tensegrity_qd.io import load_scheduler

        records = load_scheduler(checkpoint).records
    except Exception:
        return None
    for r in reversed(records):
        if int(r.status) in DRIVE_ENDED and math.isfinite(r.motors_off):
            return float(r.motors_off)
    return None


def read_records(exp_dir: Path) -> list[dict[str, Any]]:
    """The trial records of trials.jsonl ([] when none)."""
    path = exp_dir / "trials.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


BRIDGE_STATS = re.compile(r"qtm_bridge(?:_(?P<robot>.+))?_stats\.json")
# Stream figures a fleet summary adds up; the others (gaps in s, stall timeout) take the largest.
SUMMED = ("frames", "sessions", "stalls", "interruptions", "frames_dropped", "gaps",
          "wall_over_0.5_s", "wall_over_1_s")  # fmt: skip


def bridge_stats(logs: Path) -> dict[str, dict[str, Any]]:
    """Every bridge's stats file in `logs` by robot; unreadable files left out.

    Keys: ``robot_i`` for ``qtm_bridge_robot_i_stats.json`` (a fleet), ``""`` for
    ``qtm_bridge_stats.json``.
    """
    stats: dict[str, dict[str, Any]] = {}
    for path in sorted(logs.glob("qtm_bridge*_stats.json")):
        match = BRIDGE_STATS.fullmatch(path.name)
        if match is None:
            continue
        try:
            stats[match["robot"] or ""] = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
    return stats


def stream_summary(streams: dict[str, dict[str, Any]] | None) -> dict[str, Any] | None:
    """The run's stream figures: one robot's as they are, a fleet's summed up.

    Counts (frames, stalls, gaps, ...) added, the others (longest gaps, stall timeout) the
    largest; ``bridges``: how many robots' figures.
    """
    if not streams:
        return None
    if len(streams) == 1:
        return next(iter(streams.values()))
    summary: dict[str, Any] = {"bridges": len(streams)}
    for stats in streams.values():
        for key, value in stats.items():
            if not isinstance(value, int | float):
                continue
            if key in SUMMED:
                summary[key] = summary.get(key, 0) + value
            else:
                summary[key] = max(summary.get(key, value), value)
    return summary


def run_figures(
    exp_dir: Path, first_trial: int, wall: float, code: int | str, deterministic: bool = True
) -> dict[str, Any]:
    """Instrument figures of this run: wall time, trials, lost to tracking, frame gaps, pauses.

    From trials.jsonl and the stats files the bridges and the lab write at exit; appended to
    ``runs.jsonl`` and returned. ``streams``: each bridge's figures by robot (``""``: the one
    robot of a single-robot run); ``stream``: their :func:`stream_summary`. ``starts_given_up``:
    scheduled starts the lab gave up (the run is not exact from the first; None: the lab wrote
    no figures). ``holds_unconfirmed``:
    drives every robot's driver started unheld, the lab having confirmed no lockstep hold (not
    exact either; None: no driver wrote figures).
    """
    records = [r for r in read_records(exp_dir) if int(r.get("trial_id", -1)) >= first_trial]
    figures: dict[str, Any] = {
        "finished_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"), "exit": code,
        "wall_s": round(wall, 1), "trials": len(records),
        "robot_trials": sum(1 for r in records if r.get("status") != 1),
        "lost_to_tracking": sum(1 for r in records if r.get("status") == 2),
        "aborted": sum(1 for r in records if r.get("status") == 4),
        "deterministic": deterministic,
    }  # fmt: skip
    figures["streams"] = bridge_stats(exp_dir / "logs") or None
    figures["stream"] = stream_summary(figures["streams"])
    try:
        figures["lab"] = json.loads((exp_dir / "logs" / "sim_lab_stats.json").read_text())
    except (OSError, ValueError):
        figures["lab"] = None
    lab = figures["lab"]
    figures["starts_given_up"] = lab.get("start_gave_up") if isinstance(lab, dict) else None
    drivers = []
    for path in sorted((exp_dir / "logs").glob("motor_driver*_stats.json")):
        try:
            drivers.append(json.loads(path.read_text()))
        except (OSError, ValueError):
            continue
    figures["drivers"] = drivers or None
    figures["holds_unconfirmed"] = (sum(int(d.get("holds_unconfirmed") or 0) for d in drivers)
                                    if drivers else None)  # fmt: skip
    with (exp_dir / RUNS).open("a") as out:
        out.write(json.dumps(figures) + "\n")
    return figures


def figures_text(f: dict[str, Any]) -> str:
    """The figures of :func:`run_figures` as one paragraph for the console."""
    text = (f"demo: this run: {f['wall_s']:.1f} s wall, {f['trials']} trials ({f['robot_trials']} "
            f"on the robot), {f['lost_to_tracking']} lost to tracking")  # fmt: skip
    s = f.get("stream")
    if s:
        bridges = f" of {s['bridges']} robots" if s.get("bridges") else ""
        text += (f"; mocap{bridges} {s['frames']} frames, longest gap between two {s['max_wall_s']:.3f} s "
                 f"wall / {s['max_clock_s']:.3f} s ROS clock, {s['max_stall_silence_s']:.3f} s on "
                 f"both (a stall: > {s['stall_timeout_s']:g} s on both), {s['stalls']} "
                 f"stall(s), {s['wall_over_1_s']} gap(s) > 1 s wall")  # fmt: skip
    lab = f.get("lab")
    if lab:
        p = lab["pauses"]
        text += (f"; physics held: {p['hold']['count']} lockstep holds (longest "
                 f"{p['hold']['longest_s']:.3f} s), {p['start hold']['count']} at scheduled starts "
                 f"(longest {p['start hold']['longest_s']:.3f} s), {p['pacing wait']['count']} "
                 f"pacing waits (longest {p['pacing wait']['longest_s']:.3f} s, "
                 f"{lab['pacing_gave_up']} ended by a quiet stream)")  # fmt: skip
    text += f" ({RUNS})"
    if f.get("starts_given_up"):
        text += (f"\ndemo: NOT exact: {f['starts_given_up']} scheduled start(s) given up by the "
                 "simulated lab (no drive began and the planner was out of the ROS graph for "
                 "rest_timeout): the trials from the first one on are not those of another run "
                 "with this seed")  # fmt: skip
    if f.get("holds_unconfirmed"):
        text += (f"\ndemo: NOT exact: {f['holds_unconfirmed']} drive(s) started unheld (the "
                 "simulated lab confirmed no lockstep hold within sim_lockstep_timeout, so their "
                 "commands landed in the physics later than their stamped motors-on): the trials "
                 "from the first one on are not those of another run with this seed")  # fmt: skip
    if not (f.get("starts_given_up") or f.get("holds_unconfirmed")) and not f.get(
        "deterministic", True
    ):
        text += "\ndemo: not exact: wall-clock trial starts (--rtf 1 or --wall-clock-starts)"
    return text


def main(argv: Sequence[str] | None = None) -> None:
    """Run the demo; exit code 0 when the experiment completed and its strict report passed.

    Other exit codes: 2 bad flags, 3 the report found a trial lost for good (its data, or a
    budget slot given up: the report's notes name it), 130/143 interrupted (resume hint printed),
    any other the code of the node that stopped the graph.
    """
    args = parse_args(argv)
    n_shared = args.n_shared or (PAPER_SHARED if args.full else DEFAULT_SHARED)
    n_arm = args.n_arm or (PAPER_ARM if args.full else DEFAULT_ARM)
    exp_id = args.experiment_id or (
        f"demo-{args.protocol}-s{args.seed}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    )
    results = args.results.resolve()
    exp_dir = results / exp_id
    if exp_dir.resolve().parent != results:  # belt and braces after experiment_id()
        print(f"demo: experiment folder {exp_dir} is outside {results}", file=sys.stderr)
        raise SystemExit(2)
    try:
        exp_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"demo: results folder {results} is not writable: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    if "ROS_DOMAIN_ID" in os.environ:
        run_demo(args, n_shared, n_arm, exp_id, exp_dir, int(os.environ["ROS_DOMAIN_ID"]))
        return
    with reserve_domain_id() as domain:  # a domain no other graph or test here is using
        run_demo(args, n_shared, n_arm, exp_id, exp_dir, domain)


def run_demo(
    args: argparse.Namespace, n_shared: int, n_arm: int, exp_id: str, exp_dir: Path, domain: int
) -> None:
    """Start the graph on `domain`, wait for the planner, then rebuild the report from bags."""
    results = exp_dir.parent
    env = dds_environment(os.environ)  # every ROS socket on 127.0.0.1
    env["ROS_DOMAIN_ID"] = str(domain)
    port = free_port()
    deterministic = args.rtf != 1.0 and not args.wall_clock_starts
    logs = exp_dir / "logs"
    lab: dict[str, Any] = {"real_time_factor": args.rtf, "seed": args.seed, "qtm_port": port,
                           "stats_file": str(logs / "sim_lab_stats.json"),
                           "arena_radius": args.arena_radius,
                           **({} if args.rest_timeout is None
                              else {"rest_timeout": args.rest_timeout}),
                           **({"robot": args.robot} if args.robot else {})}  # fmt: skip
    resume_after = None if args.robots > 1 else last_drive_end(exp_dir)
    if deterministic and args.robots == 1:  # snapshots at every drive's end; a resume continues from the last one
        lab["state_dir"] = str(exp_dir / SIM_STATE)
        if resume_after is not None:
            lab["resume_after"] = resume_after
    overrides = {
        "sim_lab": {"ros__parameters": lab},
        "qtm_bridge": {"ros__parameters": {
            "port": port, "stream_rate": mocap_stream_rate(args.rtf, args.mocap_divisor),
            "stats_file": str(logs / "qtm_bridge_stats.json")}},
        "motor_driver": {"ros__parameters": {
            "stats_file": str(logs / "motor_driver_stats.json")}},
        "live_view": {"ros__parameters": {"port": args.live_view_port}},
        "map_elites": {"ros__parameters": {
            "protocol": args.protocol, "n_shared": n_shared, "n_arm": n_arm,
            "seed": args.seed, "duration": args.duration, "cooldown": args.cooldown,
            "results_dir": str(results), "experiment_id": exp_id,
            "emitter": args.emitter, "emitter_options": json.dumps(args.emitter_options),
            # deterministic mode when accelerated; real time stays paced by the wall clock
            "lab_schedule": deterministic,
            "recentre": not args.no_recentre, "arena_radius": args.arena_radius,
            "recentre_radius": args.recentre_radius,
            "recentre_tolerance": args.recentre_tolerance,
            "recentre_min_elites": args.recentre_min_elites}},
    }  # fmt: skip
    if args.robots > 1:
        overrides["map_elites"]["ros__parameters"]["archive_scope"] = args.archive_scope
    if args.protocol != "repeatability":
        overrides["map_elites"]["ros__parameters"].update(
            {"archive": args.archive, "archive_options": json.dumps(args.archive_options),
             **reeval_values(args)})  # fmt: skip
    study = args.protocol == "repeatability"
    if study:
        n_sets = args.n_sets or (PAPER_SETS if args.full else DEFAULT_SETS)
        repeats = args.repeats or (PAPER_REPEATS if args.full else DEFAULT_REPEATS)
        overrides["map_elites"]["ros__parameters"].update(
            {"n_sets": n_sets, "repeats": repeats, "durations": list(args.durations)}
        )
        total = n_sets * repeats * len(args.durations)
        budget = (f"{n_sets} sets x {repeats} repeats x lengths "
                  f"{','.join(f'{d:g}' for d in args.durations)} s = {total} trials")  # fmt: skip
    else:
        total = n_shared + n_arm * (2 if args.protocol == "paper" else 1)
        budget = (f"{n_shared} shared + {n_arm} per arm = {total} trials "
                  f"of {args.duration:.0f} s")  # fmt: skip
        if args.reeval_k:
            budget += (f", then {args.reeval_k} re-runs of every final elite"
                       + (f" (at most {args.reeval_budget})" if args.reeval_budget else ""))  # fmt: skip
    override_file = exp_dir / "demo_params.yaml"
    params_files = [share_file("tensegrity_bringup", "config", "sim_lab.yaml"), override_file]
    fleet = None
    if args.robots > 1:  # one sim_lab with N robots; each robot's nodes under /robot_i
        from tensegrity_bringup.fleet_graph import sim_fleet_params, write_params, write_sim_fleet

        fleet_file, fleet = write_sim_fleet(args.robots, exp_dir)
        base = yaml.safe_load(params_files[0].read_text())
        for node, section in overrides.items():
            base.setdefault(node, {}).setdefault("ros__parameters", {}).update(section["ros__parameters"])
        per_robot = {"qtm_bridge": {"stats_file": str(logs / "qtm_bridge_{robot}_stats.json")},
                     "motor_driver": {"stats_file": str(logs / "motor_driver_{robot}_stats.json")}}
        write_params(override_file, sim_fleet_params(base, fleet, fleet_file, per_robot,
                                                     bridge=args.mocap_bridge))  # fmt: skip
        params_files = [override_file]
        budget += (f" on {args.robots} robots (fleet file {fleet_file}; mocap bridge "
                   f"{args.mocap_bridge.replace('_', '-')})")  # fmt: skip
    else:
        override_file.write_text(yaml.safe_dump(overrides))
    print(
        f"demo: {args.protocol} protocol, {budget} "
        f"on the simulated lab {f'at {args.rtf:g}x real time' if args.rtf else 'as fast as the graph keeps up'}\n"
        f"demo: experiment {exp_id} in {exp_dir} (ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, "
        f"QTM port {port}); node logs in {exp_dir / 'logs'}",
        flush=True,
    )
    if resume_after is not None:
        print("demo: resuming; the simulated lab continues "
              + (f"from its snapshot at the end of the drive at t={resume_after:.3f} s "
                 "(the trials from here are those of an uninterrupted run)" if deterministic
                 else "afresh (wall-clock starts: not exact)"), flush=True)  # fmt: skip
    first_trial = len(read_records(exp_dir))
    started = time.monotonic()
    code: int | str = "?"
    try:
        nodes, variables = load_graph(share_file("tensegrity_bringup", "config", "sim_graph.yaml"))
        if fleet is not None:
            from tensegrity_bringup.fleet_graph import fleet_nodes

            nodes = fleet_nodes(nodes, fleet, bridge=args.mocap_bridge)
        if args.no_live_view:
            nodes = [n for n in nodes if n.name != "live_view"]
        else:
            layout = share_file("tensegrity_live", "layouts", "tensegrity_qd.json")
            print(f"demo: live view at ws://127.0.0.1:{args.live_view_port} (Foxglove or "
                  f"Lichtblick: Open connection -> Foxglove WebSocket; layout {layout})",
                  flush=True)  # fmt: skip
        # The bar stays at the bottom; the planner's per-trial lines and any node's errors
        # print above it.
        reeval = reeval_values(args) if not study else {}
        with experiment_progress(exp_dir, total, reeval_k=reeval.get("reeval_k", 0),
                                 reeval_budget=reeval.get("reeval_budget", 0)) as console:  # fmt: skip
            runner = GraphRunner(
                nodes,
                params_files,
                variables=variables,
                env=env,
                out=console,
                log_dir=exp_dir / "logs",
                console_nodes=None if args.verbose else ["map_elites"],
                fleet=fleet is not None,
                nice=lab_priority(nodes, args.lab_priority),
            )
            code = run_graph(runner)
    except Interrupted as exc:
        code = exc.exit_code
        print(figures_text(run_figures(exp_dir, first_trial, time.monotonic() - started, code,
                                       deterministic)), file=sys.stderr, flush=True)  # fmt: skip
        done = trials_done(exp_dir)
        print(
            f"\ndemo: {exc} received: every node stopped (motors at 0, bag closed); "
            f"interrupted after {'?' if done is None else done} of {total} trials"
            f"{' + the re-evaluation' if getattr(args, 'reeval_k', None) else ''}; "
            f"resume with --experiment-id {exp_id}",
            file=sys.stderr,
            flush=True,
        )
        raise SystemExit(exc.exit_code) from None
    except GraphError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    print(figures_text(run_figures(exp_dir, first_trial, time.monotonic() - started, code,
                                   deterministic)), flush=True)  # fmt: skip
    if code != 0:
        print(f"demo: the experiment stopped with code {code}; logs in {exp_dir / 'logs'}",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(code)
    print("\ndemo: rebuilding the report from the trial bags alone\n", flush=True)
    from tensegrity_qd.cli.report import main as report_main

    try:  # strict (a study's report too): a trial lost for good is not a clean demo
        report_main([str(exp_dir)])  # a repeatability study: its own report, as strict
    except SystemExit as exc:
        if exc.code:
            notes = "repeatability.md" if study else "table1.md"
            print(f"\ndemo: the experiment ran to its end, but its report is not clean (exit "
                  f"{exc.code}: see the notes above and the report's {notes}); logs in "
                  f"{exp_dir / 'logs'}", file=sys.stderr, flush=True)  # fmt: skip
        raise
    print(f"\ndemo: done. Resume or extend with --experiment-id {exp_id}")


if __name__ == "__main__":
    main()
