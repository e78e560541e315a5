"""Benchmark: trials per wall hour with 1, 2, 4 simulated robots, side by side in one run.

Each column is one ``demo --robots N`` (the planner over N robots of one ``sim_lab``, every
robot's nodes under /robot_i), without the live view, re-centring off. Printed per column:
robot trials; trials per wall hour, the sum over robots of (trials - 1) / (its first to its last
record), so start-up is excluded and N robots finishing together are not counted early; its
ratio to the 1-robot column of the same mode; the real-time factor each robot kept (sim s of
trial + cooldown per wall s); the 1-minute load at the column's start and end; and CPU over the
steady window only (start-up, bag-free report and shut-down excluded): each robot's own nodes
(driver with its BLE bus process, bridge, descriptor, recorder) in CPU s per trial of that robot,
between its first and its last record, and the shared nodes (sim_lab: physics + QTM server for
all robots; planner; demo) in CPU s per robot trial and in cores, between the column's first and
last record.

Modes (``--modes``, comma-separated, run in that order): ``fast`` (``--rtf 0``, deterministic,
the accelerated graph's 10 Hz stream; goal: 2 robots >= 1.3x one), ``fastwall`` (``--rtf 0
--wall-clock-starts``: flat out without the deterministic mode's schedule, so a fleet runs no
lockstep rounds and tells each result as it comes; behaviors still exact against the physics,
runs not reproducible), ``rt`` (``--rtf 1``, 300 Hz;
goals: 2 robots >= 1.8x, 4 robots >= 3.5x) and ``rt/D`` (``--rtf 1`` with ``--mocap-divisor D``:
QTM streams every D-th frame, 300/D Hz). The machine is shared: compare the columns of one run.
``--lab-priority N`` is passed to every demo (every node but sim_lab N nice levels below it;
unset: the demo's default, 5 flat out and 0 in real time). ``--mocap-bridge shared,per_robot``
runs each fleet column once per bridge (``demo --mocap-bridge``; default: the demo's, shared): a
shared bridge is no one robot's, its CPU is printed per robot trial beside each robot's own nodes.

    python tests/benchmarks/bench_fleet.py [--quick] [--robots 1,2,4] [--modes fast,fastwall,rt,rt/10]
        [--n-shared N] [--n-arm N] [--duration S] [--cooldown S] [--lab-priority N] [--keep DIR]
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
ROBOT_NODES = ("motor_driver", "qtm_bridge", "behavior_descriptor", "trial_recorder")
NODES = ("sim_lab", "map_elites", "viz_publisher", "live_view", *ROBOT_NODES, "demo")
ONE_ROBOT = "robot_1"  # a one-robot graph's nodes (no namespace) are its robot's
PROVISIONAL = ("demo", "other", "?")  # an owner looked up again until the process is a node


def owner(proc: psutil.Process, fleet: bool = False) -> tuple[str, str]:
    """(robot or "shared", node name) of a graph process; a helper process is its parent's.

    ``fleet``: a robot node without a namespace (the fleet's shared qtm_bridge) is "shared".
    """
    try:
        cmd = proc.cmdline()
    except psutil.Error:
        return "shared", "?"
    names = [Path(c).name for c in cmd[:2]]
    node = next((n for n in names if n in NODES), None)
    if node is None:  # e.g. the driver's BLE bus process (python -m ...bus_process)
        try:
            parent = proc.parent()
        except psutil.Error:
            parent = None
        if parent is None or parent.pid == 1:
            return "shared", "other"
        robot, parent_node = owner(parent, fleet)
        return robot, parent_node if parent_node != "demo" else "other"
    m = NS.search(" ".join(cmd))
    if m:
        return m.group(1), node
    return (ONE_ROBOT if node in ROBOT_NODES and not fleet else "shared"), node


def parse_mode(text: str, divisor: int) -> tuple[str, float, int, bool]:
    """(label, rtf, mocap divisor (0 = the mode's default), wall-clock starts) of a mode."""
    if text in ("fast", "fastwall"):
        return text, 0.0, 0, text == "fastwall"
    if text == "rt":
        return ("rt" if not divisor else f"rt/{divisor}"), 1.0, divisor, False
    if text.startswith("rt/") and text[3:].isdigit() and int(text[3:]) >= 1:
        return text, 1.0, int(text[3:]), False
    raise SystemExit(f"bench_fleet: unknown mode {text!r} (fast, fastwall, rt or rt/D with D >= 1)")


def cpu_by_owner(pids: dict[int, tuple[tuple[str, str], float]]) -> dict[tuple[str, str], float]:
    """CPU seconds summed per (robot, node)."""
    out: dict[tuple[str, str], float] = {}
    for key, seconds in pids.values():
        out[key] = out.get(key, 0.0) + seconds
    return out


def run_demo(robots: int, rtf: float, divisor: int, args: argparse.Namespace,
             tmp: Path, bridge: str = "", wall: bool = False) -> dict[str, Any]:  # fmt: skip
    """One demo; its trial rate and CPU per owner over the steady window."""
    exp = (f"bench-r{robots}-rtf{rtf:g}-d{divisor}{f'-{bridge}' if bridge else ''}"
           f"{'-wall' if wall else ''}")  # fmt: skip
    argv = [str(resolve_executable("tensegrity_bringup", "demo")), "--robots", str(robots),
            "--rtf", str(rtf), "--n-shared", str(args.n_shared), "--n-arm", str(args.n_arm),
            "--duration", str(args.duration), "--cooldown", str(args.cooldown), "--seed", "0",
            "--no-live-view", "--no-recentre", "--results", str(tmp), "--experiment-id", exp]  # fmt: skip
    if divisor:
        argv += ["--mocap-divisor", str(divisor)]
    if args.lab_priority is not None:
        argv += ["--lab-priority", str(args.lab_priority)]
    if bridge:
        argv += ["--mocap-bridge", bridge]
    if wall:
        argv += ["--wall-clock-starts"]
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    load0 = os.getloadavg()[0]
    demo = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)
    trials = tmp / exp / "trials.jsonl"
    root = psutil.Process(demo.pid)
    cpu: dict[int, tuple[tuple[str, str], float]] = {}
    # per robot: (wall time, CPU by owner) at its first and at its latest record
    first: dict[str, tuple[float, dict[tuple[str, str], float]]] = {}
    last: dict[str, tuple[float, dict[tuple[str, str], float]]] = {}
    count: dict[str, int] = {}
    lines = 0
    while demo.poll() is None:
        for proc in [root, *root.children(recursive=True)]:
            try:
                times = proc.cpu_times()
                key = cpu[proc.pid][0] if proc.pid in cpu else ("shared", "?")
                if key[1] in PROVISIONAL and proc.pid != root.pid:
                    # first seen between fork and exec it had the demo's command line (booked
                    # "demo" or "other" for good: 0.4 cores of robot nodes at 4 robots): again
                    key = owner(proc, robots > 1)
                cpu[proc.pid] = (key, times.user + times.system)
            except psutil.Error:
                continue
        text = trials.read_text() if trials.exists() else ""
        new = text.splitlines()[lines:] if text.endswith("\n") else text.splitlines()[lines:-1]
        if new:
            now, snapshot = time.monotonic(), cpu_by_owner(cpu)
            for line in new:
                robot = json.loads(line).get("robot", ONE_ROBOT)
                count[robot] = count.get(robot, 0) + 1
                first.setdefault(robot, (now, snapshot))
                last[robot] = (now, snapshot)
            lines += len(new)
        time.sleep(0.2)
    load1 = os.getloadavg()[0]
    records = [json.loads(x) for x in trials.read_text().splitlines()] if trials.exists() else []
    period = args.duration + args.cooldown
    rate = 0.0
    per_robot: dict[str, dict[str, Any]] = {}
    for robot in sorted(count):
        (t0, c0), (t1, c1) = first[robot], last[robot]
        n = count[robot] - 1
        wall = t1 - t0
        own = {node: c1.get((robot, node), 0.0) - c0.get((robot, node), 0.0)
               for node in ROBOT_NODES}  # fmt: skip
        per_robot[robot] = {"trials": count[robot], "wall": wall,
                            "rtf": n * period / wall if wall > 0 else float("nan"),
                            "cpu": {k: v / n for k, v in own.items()} if n > 0 else {}}  # fmt: skip
        if n > 0 and wall > 0:
            rate += n / wall * 3600
    shared: dict[str, float] = {}
    window = 0.0
    n_window = 0
    if first:
        t0, c0 = min(first.values(), key=lambda x: x[0])
        t1, c1 = max(last.values(), key=lambda x: x[0])
        window, n_window = t1 - t0, len(records) - 1
        for (robot, node), seconds in c1.items():
            if robot == "shared":
                shared[node] = seconds - c0.get((robot, node), 0.0)
    return {"robots": robots, "rtf": rtf, "divisor": divisor, "code": demo.returncode,
            "bridge": bridge,
            "trials": len(records), "robot_trials": sum(1 for r in records if r["status"] != 1),
            "rate": rate if rate > 0 else float("nan"), "per_robot": per_robot,
            "shared": shared, "window": window, "n_window": n_window,
            "load": (load0, load1)}  # fmt: skip


def column_text(r: dict[str, Any], one: float) -> str:
    """The printed lines of one column."""
    robots = r["per_robot"]
    rtfs = ", ".join(f"{v['rtf']:.2f}" for v in robots.values())
    counts = ", ".join(f"{k} {v['trials']}" for k, v in robots.items())
    bridge = f", mocap bridge {r['bridge']}" if r.get("bridge") else ""
    lines = [f"  {r['robots']} robot(s){bridge} [load {r['load'][0]:.1f} -> {r['load'][1]:.1f}]: exit "
             f"{r['code']}, {r['trials']} trials ({counts}); "
             f"{r['rate']:.0f} trials/wall h = {r['rate'] / one:.2f}x one robot; real-time factor "
             f"kept per robot {rtfs}"]  # fmt: skip
    own = [v["cpu"] for v in robots.values() if v["cpu"]]
    if own:
        mean = {node: sum(c[node] for c in own) / len(own) for node in ROBOT_NODES}
        totals = ", ".join(
            f"{k} {sum(v['cpu'].values()):.2f}" for k, v in robots.items() if v["cpu"]
        )
        lines.append(f"    CPU s per trial of each robot's own nodes: {totals} (mean: "
                     + ", ".join(f"{k} {v:.2f}" for k, v in mean.items()) + ")")  # fmt: skip
    n = max(1, r["n_window"])
    shared_bridge = r["shared"].get("qtm_bridge", 0.0)
    if shared_bridge > 0 and own:  # the fleet's one bridge, per robot trial, beside the rest
        rest = sum(sum(c.values()) for c in own) / len(own)
        lines.append(f"    shared qtm_bridge (one for every robot): {shared_bridge / n:.2f} CPU s "
                     f"per robot trial ({shared_bridge / max(r['window'], 1e-9):.2f} cores); a "
                     f"robot's own nodes + its share of the bridge: {rest + shared_bridge / n:.2f}")  # fmt: skip
    window = max(r["window"], 1e-9)
    kept = [v["rtf"] for v in robots.values() if v["rtf"] == v["rtf"]]
    lab = r["shared"].get("sim_lab", 0.0) / window
    if kept and r["rtf"] == 1.0:  # one process, one physics thread for every robot's world
        lines.append(f"    sim_lab used {lab:.2f} cores at a real-time factor {min(kept):.2f}: "
                     f"{lab / max(min(kept), 1e-9):.2f} cores to keep real time")  # fmt: skip
    lines.append(f"    shared, per robot trial (cores) over {r['window']:.0f} s: " + ", ".join(
        f"{k} {v / n:.2f} ({v / window:.2f})" for k, v in sorted(r["shared"].items()) if v > 0.2))  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    """Run the columns and print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a small budget (4 + 2 x 4 trials of 4 s)")
    p.add_argument("--robots", default="1,2", help="robot counts, e.g. 1,2,4")
    p.add_argument("--modes", default="fast,rt",
                   help="fast, fastwall, rt, rt/D (real time, divisor D)")  # fmt: skip
    p.add_argument("--mocap-divisor", type=int, default=0, help="divisor of the plain rt mode")
    p.add_argument("--n-shared", type=int, default=10)
    p.add_argument("--n-arm", type=int, default=20)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--cooldown", type=float, default=2.0)
    p.add_argument("--lab-priority", type=int, default=None,
                   help="demo --lab-priority (unset: the demo's default)")  # fmt: skip
    p.add_argument("--keep", type=Path, default=None, help="keep the experiments (logs) here")
    p.add_argument("--mocap-bridge", default="",
                   help="fleet columns once per demo --mocap-bridge in this list, e.g. "
                        "per_robot,shared (default: the demo's)")  # fmt: skip
    args = p.parse_args()
    if args.quick:
        args.n_shared, args.n_arm, args.duration = 4, 4, 4.0
    counts = [int(n) for n in args.robots.split(",")]
    modes = [parse_mode(m, args.mocap_divisor) for m in args.modes.split(",")]
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}; load "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} (2 cores shared); budget "
          f"{args.n_shared} + 2 x {args.n_arm} trials of {args.duration:g} s + "
          f"{args.cooldown:g} s", flush=True)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="bench_fleet_") as scratch:
        tmp = scratch
        if args.keep is not None:  # a fresh folder per run: an experiment id met again resumes
            tmp = str(args.keep / time.strftime("%Y%m%dT%H%M%S", time.gmtime()))
            Path(tmp).mkdir(parents=True)
        for label, rtf, divisor, wall in modes:
            rate = 300 // divisor if divisor else (300 if rtf == 1.0 else 10)
            priority = "" if args.lab_priority is None else f", --lab-priority {args.lab_priority}"
            starts = ", --wall-clock-starts" if wall else ""
            print(f"\n{label} (--rtf {rtf:g}, QTM stream {rate} Hz{priority}{starts})", flush=True)
            one = float("nan")
            bridges = [b for b in args.mocap_bridge.split(",") if b] or [""]
            for n in counts:
                for bridge in bridges if n > 1 else [""]:
                    r = run_demo(n, rtf, divisor, args, Path(tmp), bridge, wall)
                    if n == 1:
                        one = r["rate"]
                    print(column_text(r, one), flush=True)
    sys.exit(0)


if __name__ == "__main__":
    main()
