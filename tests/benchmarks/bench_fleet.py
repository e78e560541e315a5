"""Benchmark: trials per wall hour with 1, 2 (4) simulated robots, side by side in one run.

Each column is one ``demo --robots N`` (the planner over N robots of one ``sim_lab``, every
robot's nodes under /robot_i), without the live view, re-centring off. Printed per column:
robot trials, the wall time between the first and the last trial record (start-up excluded),
trials per wall hour and its ratio to the 1-robot column of the same mode, and the CPU seconds
per trial of each robot's nodes (driver, bridge, descriptor, recorder) and of the shared ones
(sim_lab, planner), from psutil over the run.

Modes: flat out (``--rtf 0``, deterministic, the accelerated graph's divided stream; goal: 2
robots >= 1.3x one) and real time (``--rtf 1``, 300 Hz unless ``--mocap-divisor``; goals: 2
robots >= 1.8x, 4 robots >= 3.5x). The machine is shared: compare the columns of one run.

    python tests/benchmarks/bench_fleet.py [--quick] [--robots 1,2,4] [--modes fast,rt]
        [--mocap-divisor N] [--n-shared N] [--n-arm N] [--duration S]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

from tensegrity_bringup.graph import resolve_executable

NS = re.compile(r"__ns:=/(robot_\d+)")
NODES = ("sim_lab", "map_elites", "viz_publisher", "live_view", "motor_driver", "qtm_bridge",
         "behavior_descriptor", "trial_recorder", "demo")  # fmt: skip


def owner(proc: psutil.Process) -> str:
    """Which robot a node process is (its ``__ns``), else the shared node's name."""
    try:
        cmd = proc.cmdline()
    except psutil.Error:
        return "?"
    m = NS.search(" ".join(cmd))
    if m:
        return m.group(1)
    # the node's executable: the script a python runs (the params files name nodes too)
    names = [Path(c).name for c in cmd[:2]]
    return next((n for n in names if n in NODES), "other")


def run_demo(robots: int, rtf: float, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """One demo; its trial rate and CPU per owner."""
    exp = f"bench-r{robots}-rtf{rtf:g}"
    argv = [str(resolve_executable("tensegrity_bringup", "demo")), "--robots", str(robots),
            "--rtf", str(rtf), "--n-shared", str(args.n_shared), "--n-arm", str(args.n_arm),
            "--duration", str(args.duration), "--cooldown", str(args.cooldown), "--seed", "0",
            "--no-live-view", "--no-recentre", "--results", str(tmp), "--experiment-id", exp]  # fmt: skip
    if args.mocap_divisor:
        argv += ["--mocap-divisor", str(args.mocap_divisor)]
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    demo = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)
    trials = tmp / exp / "trials.jsonl"
    seen: list[tuple[float, int]] = []  # (wall time, records so far)
    cpu: dict[int, tuple[str, float]] = {}
    root = psutil.Process(demo.pid)
    while demo.poll() is None:
        for proc in [root, *root.children(recursive=True)]:
            try:
                times = proc.cpu_times()
                cpu[proc.pid] = (cpu.get(proc.pid, (owner(proc), 0.0))[0],
                                 times.user + times.system)  # fmt: skip
            except psutil.Error:
                continue
        n = len(trials.read_text().splitlines()) if trials.exists() else 0
        if not seen or n != seen[-1][1]:
            seen.append((time.monotonic(), n))
        time.sleep(0.2)
    records = [json.loads(x) for x in trials.read_text().splitlines()] if trials.exists() else []
    robot_trials = sum(1 for r in records if r["status"] != 1)
    first = next((t for t, n in seen if n >= 1), None)
    wall = (seen[-1][0] - first) if first is not None else float("nan")
    rate = (len(records) - 1) / wall * 3600 if records and wall > 0 else float("nan")
    by_owner: dict[str, float] = {}
    for name, seconds in cpu.values():
        by_owner[name] = by_owner.get(name, 0.0) + seconds
    return {"robots": robots, "rtf": rtf, "code": demo.returncode, "trials": len(records),
            "robot_trials": robot_trials, "wall": wall, "rate": rate, "cpu": by_owner,
            "per_robot": {r: sum(1 for x in records if x.get("robot", "robot_1") == r)
                          for r in sorted({x.get("robot", "robot_1") for x in records})}}  # fmt: skip


def main() -> None:
    """Run the columns and print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a small budget (4 + 2 x 4 trials of 4 s)")
    p.add_argument("--robots", default="1,2", help="robot counts, e.g. 1,2,4")
    p.add_argument("--modes", default="fast,rt", help="fast (--rtf 0) and/or rt (--rtf 1)")
    p.add_argument("--mocap-divisor", type=int, default=0, help="real time: stream every n-th frame")
    p.add_argument("--n-shared", type=int, default=10)
    p.add_argument("--n-arm", type=int, default=20)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--cooldown", type=float, default=2.0)
    args = p.parse_args()
    if args.quick:
        args.n_shared, args.n_arm, args.duration = 4, 4, 4.0
    counts = [int(n) for n in args.robots.split(",")]
    modes = {"fast": 0.0, "rt": 1.0}
    print(f"load {os.getloadavg()[0]:.1f} (2 cores shared); budget {args.n_shared} + 2 x "
          f"{args.n_arm} trials of {args.duration:g} s + {args.cooldown:g} s", flush=True)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="bench_fleet_") as tmp:
        for mode in args.modes.split(","):
            rows = [run_demo(n, modes[mode], args, Path(tmp)) for n in counts]
            one = rows[0]["rate"] if rows[0]["robots"] == 1 else float("nan")
            print(f"\n{mode} (--rtf {modes[mode]:g}"
                  + (f", mocap divisor {args.mocap_divisor}" if args.mocap_divisor else "") + ")")  # fmt: skip
            for r in rows:
                robots_cpu = {k: v for k, v in r["cpu"].items() if k.startswith("robot_")}
                shared = {k: v for k, v in r["cpu"].items() if not k.startswith("robot_")}
                n = max(1, r["trials"])
                per_robot_cpu = ", ".join(f"{k} {v / max(1, r['per_robot'].get(k, 0)):.2f}"
                                          for k, v in sorted(robots_cpu.items()))  # fmt: skip
                shared_cpu = ", ".join(f"{k} {v / n:.2f}" for k, v in sorted(shared.items()) if v > 0.5)
                if r["robots"] == 1:  # one robot's nodes run at the root: listed by name
                    per_robot_cpu = ", ".join(
                        f"{k} {shared.get(k, 0) / n:.2f}" for k in
                        ("motor_driver", "qtm_bridge", "behavior_descriptor", "trial_recorder"))  # fmt: skip
                print(f"  {r['robots']} robot(s): exit {r['code']}, {r['trials']} trials "
                      f"({r['per_robot']}), {r['wall']:.1f} s wall first->last record, "
                      f"{r['rate']:.0f} trials/wall h ({r['rate'] / one:.2f}x one robot); CPU s "
                      f"per trial of its own: {per_robot_cpu}; shared per trial: {shared_cpu}",
                      flush=True)  # fmt: skip
    sys.exit(0)


if __name__ == "__main__":
    main()
