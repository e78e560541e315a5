"""`navigate` command (`make navigate`): navigation with a repertoire on the simulated lab.

Starts the simulated lab, the navigator (tensegrity_nav) and the live view as separate
processes on accelerated sim time, sends a sequence of goals (``--goals x,y ...`` or
``--random-goals N``), optionally damages the robot part-way (``--damage``) to show adaptation,
prints each step and each episode's result as it ends, then rebuilds the navigation report
(plots + summary) from the episodes' bags alone.

Every flag, the repertoire and every goal (the navigator's own checks) are checked before any
node starts. Ctrl-C or SIGTERM stops the graph in order (the goal is canceled, the driver stops
the motors, the recorder closes the bag) and exits 130/143; the episodes so far stay on disk.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from tensegrity_bringup.demo import (
    free_port,
    mocap_stream_rate,
    non_negative,
    port_free,
    port_number,
    positive_int,
    seed_value,
)
from tensegrity_bringup.graph import (
    GraphError,
    GraphRunner,
    Interrupted,
    dds_environment,
    load_graph,
    reserve_domain_id,
    run_graph,
    share_file,
)

#: the shipped small repertoire: 100 paper-protocol trials on the simulated robot (seed 0)
DEFAULT_GOALS = ("0.3,0.1", "0.2,0.4")
RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


def default_repertoire() -> Path:
    """The small repertoire shipped with tensegrity_nav (share/tensegrity_nav/repertoire)."""
    return share_file("tensegrity_nav", "repertoire")


def run_id(text: str) -> str:
    """Argparse type: a plain folder name ('' = a new one)."""
    if text and (not RUN_ID.match(text) or ".." in text):
        raise argparse.ArgumentTypeError(f"--run-id must be a plain folder name, got {text!r}")
    return text


def tolerance(text: str) -> float:
    """Argparse type: tolerance in m, > 0."""
    value = float(non_negative("--tolerance")(text))
    if value <= 0:
        raise argparse.ArgumentTypeError(f"--tolerance must be > 0 m, got {text}")
    return value


def parse_args(argv: Sequence[str] | None, exit_on_error: bool = True) -> argparse.Namespace:
    """Command-line flags (documented in the README), every check of the run included.

    ``exit_on_error=False`` (the launch file): ValueError naming the problem instead of exit 2.
    """
    p = argparse.ArgumentParser(prog="navigate", description=__doc__.split("\n\n")[0],
                                exit_on_error=exit_on_error)  # fmt: skip

    def fail(message: str) -> None:
        if exit_on_error:
            p.error(message)
        raise ValueError(message)

    p.add_argument("--repertoire", type=Path, default=None,
                   help="experiment folder with checkpoint.json (e.g. from make demo ARGS=--full); "
                        "default: the small shipped repertoire")  # fmt: skip
    p.add_argument("--arm", default="map_elites", help="archive of that experiment")
    goals = p.add_mutually_exclusive_group()
    goals.add_argument("--goals", nargs="+", metavar="X,Y",
                       help=f"targets in m, mocap frame (default {' '.join(DEFAULT_GOALS)})")  # fmt: skip
    goals.add_argument("--random-goals", type=positive_int, metavar="N",
                       help="N random targets, each 0.3-0.6 m from the previous (--seed)")  # fmt: skip
    p.add_argument("--tolerance", type=tolerance, default=0.10, help="goal tolerance, m")
    p.add_argument("--max-steps", type=positive_int, default=10, help="step budget per goal")
    p.add_argument("--damage", action="append", default=[], metavar="KEY=VALUE",
                   help="damage applied part-way: motor_gains=G1,G2,G3 (0..1) and/or "
                        "floor_friction=F (0.05..5); repeatable")  # fmt: skip
    p.add_argument("--damage-before", type=positive_int, default=None, metavar="K",
                   help="apply the damage before goal K (default: the middle goal)")  # fmt: skip
    p.add_argument("--no-adapt", action="store_true", help="navigate without the GP correction")
    p.add_argument("--seed", type=seed_value, default=0, help="simulator and random-goal seed")
    p.add_argument("--robot", default="",
                   help="simulated robot (tensegrity_sim.robots name or .json; default: "
                        "sim_lab.yaml's)")  # fmt: skip
    p.add_argument("--rtf", type=non_negative("--rtf"), default=0.0,
                   help="sim real-time factor (0 = as fast as the graph keeps up)")  # fmt: skip
    p.add_argument("--mocap-divisor", type=positive_int, default=None,
                   help="stream every n-th QTM frame (default 30 accelerated, 1 at --rtf 1)")  # fmt: skip
    p.add_argument("--cooldown", type=non_negative("--cooldown"), default=1.0,
                   help="settling time after each step, s")  # fmt: skip
    p.add_argument("--results", type=Path, default=Path("results/navigation"),
                   help="results folder (a run: <results>/<run id>/)")  # fmt: skip
    p.add_argument("--run-id", type=run_id, default="", help="name of the run's folder")
    p.add_argument("--verbose", action="store_true", help="show every node's log")
    p.add_argument("--no-live-view", action="store_true", help="do not start live_view")
    p.add_argument("--live-view-port", type=port_number, default=8765,
                   help="live_view port on 127.0.0.1 (default 8765)")  # fmt: skip
    try:
        args = p.parse_args(argv)
    except argparse.ArgumentError as exc:  # only without exit_on_error
        raise ValueError(str(exc)) from None
    if not args.no_live_view and not port_free(args.live_view_port):
        fail(f"--live-view-port {args.live_view_port}: 127.0.0.1:{args.live_view_port} is in "
                "use (pick another port or --no-live-view)")  # fmt: skip
    try:
        check_session(args)
    except ValueError as exc:
        fail(str(exc))
    return args


def check_session(args: argparse.Namespace) -> None:
    """Load the repertoire and check every goal and the damage as the navigator will.

    Fills ``args.goal_list``, ``args.damage_spec`` and ``args.repertoire``; raises ValueError
    naming the problem.
    """
    from tensegrity_nav.episode import Navigator
    from tensegrity_nav.repertoire import RepertoireError, load_repertoire
    from tensegrity_nav.session import check_goals, parse_damage, parse_goal, random_goals

    folder = args.repertoire or default_repertoire()
    try:
        repertoire = load_repertoire(folder, args.arm)
    except RepertoireError as exc:
        raise ValueError(f"--repertoire {folder}: {exc}") from None
    args.repertoire = Path(folder).resolve()
    if args.robot:
        from tensegrity_sim.robots import load_robot

        try:
            load_robot(args.robot)
        except (ValueError, OSError) as exc:
            raise ValueError(f"--robot {args.robot}: {exc}") from None
    nav = Navigator(repertoire, adapt=not args.no_adapt)  # the navigator's default arena
    if args.random_goals:
        args.goal_list = random_goals(args.random_goals, args.seed, nav)
    else:
        args.goal_list = [parse_goal(g) for g in (args.goals or DEFAULT_GOALS)]
    check_goals(nav, args.goal_list, args.tolerance, args.max_steps)
    n = len(args.goal_list)
    before = args.damage_before or (n // 2 + 1)
    if args.damage and not 1 <= before <= n:
        raise ValueError(f"--damage-before {before}: there are {n} goals")
    if args.damage_before and not args.damage:
        raise ValueError("--damage-before needs --damage")
    args.damage_spec = parse_damage(args.damage, before - 1)
    args.elites = len(repertoire)


def main(argv: Sequence[str] | None = None) -> None:
    """Run the goals; exit 0 when every goal ran and the report was written.

    Other exit codes: 2 bad flags (nothing started), 130/143 interrupted, any other the code of
    the node that stopped the graph.
    """
    args = parse_args(argv)
    rid = args.run_id or f"nav-s{args.seed}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    run_dir = args.results.resolve() / rid
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"navigate: results folder {args.results} is not writable: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    if "ROS_DOMAIN_ID" in os.environ:
        run_navigation(args, run_dir, int(os.environ["ROS_DOMAIN_ID"]))
        return
    with reserve_domain_id() as domain:
        run_navigation(args, run_dir, domain)


def graph_parameters(args: argparse.Namespace, run_dir: Path, port: int) -> dict[str, Any]:
    """The run's parameter overrides of every node (a params file)."""
    flat = [float(v) for g in args.goal_list for v in g]
    spec = args.damage_spec
    return {
        "sim_lab": {"ros__parameters": {
            "real_time_factor": args.rtf, "seed": args.seed, "qtm_port": port,
            **({"robot": args.robot} if getattr(args, "robot", "") else {})}},
        "qtm_bridge": {"ros__parameters": {
            "port": port, "stream_rate": mocap_stream_rate(args.rtf, args.mocap_divisor)}},
        "trial_recorder": {"ros__parameters": {"planner_node": "/navigator"}},
        "live_view": {"ros__parameters": {"port": args.live_view_port}},
        "navigator": {"ros__parameters": {
            "experiment_dir": str(args.repertoire), "arm": args.arm, "adapt": not args.no_adapt,
            "results_dir": str(run_dir), "cooldown": args.cooldown,
            "tolerance": args.tolerance, "max_steps": args.max_steps}},
        "nav_goals": {"ros__parameters": {
            "goals": flat, "tolerance": args.tolerance, "max_steps": args.max_steps,
            "floor_friction": spec.floor_friction or 0.0,
            "damage_before": 0 if spec.empty else spec.before_goal + 1,
            # an empty list is no YAML double array: motor_gains only when given
            **({} if spec.motor_gains is None else {"motor_gains": list(spec.motor_gains)})}},
    }  # fmt: skip


def run_navigation(args: argparse.Namespace, run_dir: Path, domain: int) -> None:
    """Start the graph on ``domain``, wait for the goals, then write the report from the bags."""
    env = dds_environment(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    port = free_port()
    overrides = graph_parameters(args, run_dir, port)
    override_file = run_dir / "navigate_params.yaml"
    override_file.write_text(yaml.safe_dump(overrides))
    goals = " ".join(f"({x:+.2f}, {y:+.2f})" for x, y in args.goal_list)
    damage = args.damage_spec
    print(
        f"navigate: {len(args.goal_list)} goals {goals}, tolerance {args.tolerance:.2f} m, "
        f"at most {args.max_steps} steps each, adaptation {'off' if args.no_adapt else 'on'}\n"
        f"navigate: repertoire {args.repertoire} ({args.elites} elites of {args.arm})"
        + ("" if damage.empty else
           f"\nnavigate: damage {damage.describe()} before goal {damage.before_goal + 1}")
        + f"\nnavigate: run {run_dir.name} in {run_dir} (ROS_DOMAIN_ID={domain}); node logs in "
        f"{run_dir / 'logs'}",
        flush=True,
    )  # fmt: skip
    started = time.monotonic()
    try:
        nodes, variables = load_graph(share_file("tensegrity_bringup", "config", "nav_graph.yaml"))
        if args.no_live_view:
            nodes = [n for n in nodes if n.name != "live_view"]
        else:
            layout = share_file("tensegrity_live", "layouts", "tensegrity_qd.json")
            print(f"navigate: live view at ws://127.0.0.1:{args.live_view_port} (Foxglove: Open "
                  f"connection -> Foxglove WebSocket; layout {layout}, tab Navigation)",
                  flush=True)  # fmt: skip
        runner = GraphRunner(
            nodes,
            [share_file("tensegrity_bringup", "config", "sim_lab.yaml"),
             share_file("tensegrity_nav", "config", "navigator.yaml"), override_file],
            variables=variables, env=env, log_dir=run_dir / "logs",
            console_nodes=None if args.verbose else ["nav_goals"],
        )  # fmt: skip
        code = run_graph(runner)
    except Interrupted as exc:
        print(f"\nnavigate: {exc} received: every node stopped (motors at 0, bag closed); the "
              f"episodes so far are in {run_dir} (nav_report {run_dir})",
              file=sys.stderr, flush=True)  # fmt: skip
        raise SystemExit(exc.exit_code) from None
    except GraphError as exc:
        print(f"navigate: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    wall = time.monotonic() - started
    if code != 0:
        print(f"navigate: stopped with code {code} after {wall:.0f} s; logs in {run_dir / 'logs'}",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(code)
    from tensegrity_nav.report import summary, summary_table, write_report

    out = run_dir / "report"
    episodes, problems = write_report([run_dir], out)
    s = summary(episodes)
    print(f"\nnavigate: report from the bags alone ({out}):\n{summary_table(episodes)}", flush=True)
    for problem in problems:
        print(f"navigate: unreadable bag: {problem}", file=sys.stderr)
    print(f"\nnavigate: done in {wall:.0f} s: {s['reached']} of {s['episodes']} goals reached; "
          f"plots and summary in {out}", flush=True)  # fmt: skip
    if problems:
        raise SystemExit(3)


if __name__ == "__main__":
    main()
