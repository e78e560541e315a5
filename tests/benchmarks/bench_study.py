"""Benchmark: emitters side by side (the `study` command), and one `paper` run through the graph.

Study mode (default) runs `study OUT` (resumable: re-run to continue) and prints its table and the
issue's goals next to the measured figures: the best emitter's share of the reachable bins at
500 trials (goal >= 80 %) and the trials it needs to reach random's 500-trial coverage (goal
<= 250, i.e. 2x random's sample efficiency; the paper's mutation is measured in the same run).
Figures from a busy machine: ask times are noisy.

    python tests/benchmarks/bench_study.py OUT [--seeds 0 1 2] [--emitter ...] [study flags]
    python tests/benchmarks/bench_study.py OUT --graph surrogate [--n-shared 6 --n-arm 6]

Graph mode starts the simulated lab and every node as separate processes (as
bench_experiment.py does), runs the `paper` protocol with EMITTER in the ME arm (the planner's
``emitter`` parameter), and prints bins per arm from the planner's records.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from tensegrity_qd.cli.study import main as study_main


def goals(out: Path) -> None:
    """Print the issue's goals beside the figures of study.csv."""
    rows = list(csv.DictReader((out / "study.csv").open()))
    if not rows:
        print("no finished arm yet")
        return

    def num(r: dict[str, Any], key: str) -> float:
        v = r.get(key, "")
        return float(v) if v not in ("", None) else math.nan

    print(f"\nreachable bins (estimate): {rows[0]['reachable_bins']}")
    print(f"{'emitter':<12} {'trials':>7} {'% reachable':>12} {'trials to random final':>22} {'ask s':>7}")  # fmt: skip
    for r in rows:
        print(f"{r['emitter']:<12} {num(r, 'trials_mean'):>7.0f} {100 * num(r, 'reachable_share_mean'):>11.1f}% "
              f"{num(r, 'trials_to_random_final_mean'):>22.0f} {num(r, 'ask_s_mean'):>7.3f}")  # fmt: skip
    others = [r for r in rows if r["emitter"] != "random"]
    if others:
        best = max(others, key=lambda r: num(r, "reachable_share_mean"))
        share = 100 * num(best, "reachable_share_mean")
        print(f"best emitter: {best['emitter']}: {share:.1f} % of reachable (goal >= 80 %), "
              f"random's final coverage after {num(best, 'trials_to_random_final_mean'):.0f} "
              f"trials (goal <= 250 of 500)")  # fmt: skip


def graph_run(out: Path, emitter: str, n_shared: int, n_arm: int) -> int:
    """One `paper` run through the whole graph with ``emitter`` in the ME arm."""
    from tensegrity_bringup.demo import free_port
    from tensegrity_bringup.graph import GraphRunner, load_graph, reserve_domain_id, share_file
    from tensegrity_qd.core import Archive

    out.mkdir(parents=True, exist_ok=True)
    results = Path(tempfile.mkdtemp(prefix="graph-", dir=out))
    port = free_port()
    options = json.dumps({"threshold": 100}) if emitter != "gaussian" else ""
    overrides = {
        "sim_lab": {"ros__parameters": {"qtm_port": port, "dbus_socket": str(results / "bus")}},
        "qtm_bridge": {"ros__parameters": {"port": port}},
        "map_elites": {"ros__parameters": {
            "protocol": "paper", "n_shared": n_shared, "n_arm": n_arm, "duration": 10.0,
            "cooldown": 1.0, "results_dir": str(results), "experiment_id": "graph",
            "emitter": emitter, "emitter_options": options}},
    }  # fmt: skip
    params = results / "params.yaml"
    params.write_text(yaml.safe_dump(overrides))
    nodes, variables = load_graph(share_file("tensegrity_bringup", "config", "sim_graph.yaml"))
    for node in nodes:
        if node.name == "motor_driver":
            node.env = {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={results / 'bus'}"}
    start = time.monotonic()
    with reserve_domain_id() as domain, open(results / "graph.log", "w") as sink:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        runner = GraphRunner(
            nodes, [share_file("tensegrity_bringup", "config", "sim_lab.yaml"), params],
            variables=variables, env=env, out=sink, log_dir=results / "logs", console_nodes=[],
        )  # fmt: skip
        try:
            runner.start()
            code = runner.wait(threading.Event())
        finally:
            runner.stop()
    wall = time.monotonic() - start
    folder = results / "graph"
    state = json.loads((folder / "checkpoint.json").read_text())
    records = state.get("records", [])
    print(f"paper run through the graph, emitter {emitter!r} in the ME arm: exit {code}, "
          f"{len(records)} trials in {wall:.0f} s; folder {folder}")  # fmt: skip
    arms: dict[str, Archive] = {}
    for r in sorted(records, key=lambda r: r["trial_id"]):
        if r["status"] != 0:
            continue
        for arm in ["map_elites", "random"] if r["arm"] == "shared" else [r["arm"]]:
            arms.setdefault(arm, Archive()).add(r["parameters"], r["dx"], r["dy"], r["dpsi"], r["trial_id"])  # fmt: skip
    for arm, archive in sorted(arms.items()):
        print(f"  arm {arm:<11} bins {len(archive):>4}  QD score {archive.stats.qd_score:.2f}")
    config = state.get("config", {})
    print(f"  planner config: emitter={config.get('emitter')!r} options={config.get('emitter_options')!r}")  # fmt: skip
    bags = sorted((folder / "bags").glob("trial_*")) if (folder / "bags").exists() else []
    print(f"  trial bags: {len(bags)}")
    return int(code)


def main() -> int:
    """Entry point."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("out", type=Path)
    p.add_argument("--graph", metavar="EMITTER", default=None,
                   help="one short paper run through the whole graph with EMITTER")  # fmt: skip
    p.add_argument("--n-shared", type=int, default=6)
    p.add_argument("--n-arm", type=int, default=6)
    args, rest = p.parse_known_args()
    if args.graph:
        return graph_run(args.out, args.graph, args.n_shared, args.n_arm)
    defaults = ["--emitter", "random", "gaussian", "iso_line", "curiosity", "surrogate"]
    flags = rest if any(a == "--emitter" for a in rest) else [*defaults, *rest]
    code = study_main([str(args.out), *flags])
    if code == 0:
        goals(args.out)
    return code


if __name__ == "__main__":
    sys.exit(main())
