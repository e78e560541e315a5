"""Benchmark: the `paper` protocol through the whole graph on the simulated lab.

Prints, side by side in one run:
- "before": the accelerated graph as it was before the throughput work (SingleThreadedExecutor
  everywhere, no driver lockstep, /viz/* recorded at their live rate, /clock every 0.02 sim-s at
  any speed, every 3rd mocap frame), for the before/after ratio;
- "s4 /3": the graph as the fourth session left it (EventsExecutor, lockstep, rate caps; still
  /clock every 0.02 sim-s and every 3rd frame), to show what the /clock pacing and the 50 Hz
  stream bought;
- "s5 /6": as the fifth session left it (every 6th frame, the bridge's first-frame anchored
  offset), to show what the 10 Hz stream with exact camera-time stamps and the lab's one-call
  advances bought (the advances cannot be switched off: that column has them too);
- "fast wall": "fast" with trial starts by the software's timing (``lab_schedule`` off: as
  before deterministic mode), for its throughput cost;
- "fast": accelerated (as fast as the graph keeps up) as `demo` runs it now (/clock at most every
  `clock_wall_period` of wall time, FrequencyDivisor:FAST_MOCAP_DIVISOR), and "fast 300Hz" the
  same with all 300 Hz frames: wall time, real-time factor (robot sim time per wall second; goal
  >= 14x so the full 900-trial protocol takes <= 15 min here), CPU seconds per trial of every
  process, bag size per 10 s trial (goal <= 0.4 MB at full rate), log-time pacing of the
  recorded mocap stream;
- real-time mode (--rtf 1, all 300 Hz frames): per-trial software overhead (goal <= 1 % of
  duration + cooldown);
- the mocap path's latency QTM frame -> subscriber at 300 Hz (tests/benchmarks/bench_mocap.py,
  goal p99 <= 2 ms).

The machine is shared: every figure is noisy; compare the columns of one run.

    python tests/benchmarks/bench_experiment.py [--quick | --demo | --full] [--skip-latency]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import psutil
import yaml

from tensegrity_bringup.demo import FAST_MOCAP_DIVISOR, free_port, mocap_stream_rate
from tensegrity_bringup.graph import GraphRunner, load_graph, reserve_domain_id, share_file

HERE = Path(__file__).resolve().parent


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process and its children (0 once it is gone)."""
    try:
        proc = psutil.Process(pid)
        total = sum(proc.cpu_times()[:2])
        for child in proc.children(recursive=True):
            try:
                total += sum(child.cpu_times()[:2])
            except psutil.NoSuchProcess:
                continue
        return float(total)
    except psutil.NoSuchProcess:
        return 0.0


def read_records(exp: Path) -> list[dict[str, Any]]:
    """Trial records so far."""
    try:
        return list(json.loads((exp / "checkpoint.json").read_text())["records"])
    except (OSError, ValueError, KeyError):
        return []


def bag_figures(exp: Path, records: list[dict[str, Any]]) -> dict[str, float]:
    """Mean .mcap size of robot trials and the log-time pacing of their mocap stream."""
    from tensegrity_qd.io import bag_io, decode_rigid_body_array

    sizes, per_log, lags = [], [], []
    for r in records:
        if r["status"] == 1:
            continue
        path = exp / "bags" / f"trial_{r['trial_id']:05d}"
        try:
            sizes.append(bag_io.mcap_file(path).stat().st_size)
            bag = bag_io.read_trial_bag(path)
        except (OSError, bag_io.BagError):
            continue
        logs, stamps = [], []
        for _, _, log_ns, raw in bag.raw_messages([bag_io.RIGID_BODIES_TOPIC]):
            logs.append(log_ns)
            stamps.append(decode_rigid_body_array(raw).stamp)
        if logs:
            per_log.append(len(logs) / len(set(logs)))
            lags.append(max(abs(a * 1e-9 - b) for a, b in zip(logs, stamps, strict=True)))
    n = max(1, len(sizes))
    return {"bag_mb": sum(sizes) / n / 1e6, "frames_per_log_time": max(per_log, default=0.0),
            "log_lag_s": max(lags, default=0.0)}  # fmt: skip


# The graph as it was before this session's changes, for the side-by-side column: rclpy's
# SingleThreadedExecutor in every node, no driver lockstep, visualisation topics recorded at
# their live rate.
BEFORE_ENV = {"TQD_EXECUTOR": "single"}
# Before this session's /clock pacing: /clock every clock_period (0.02 sim-s) at any speed.
S4_PARAMS: dict[str, dict[str, Any]] = {"sim_lab": {"clock_wall_period": 0.0}}
S5_PARAMS: dict[str, dict[str, Any]] = {"qtm_bridge": {"time_source": "qtm"},
                                        "map_elites": {"lab_schedule": False}}  # fmt: skip
# Trial starts by the software's timing, not the lab's schedule (as before deterministic mode).
WALL_CLOCK_STARTS: dict[str, dict[str, Any]] = {"map_elites": {"lab_schedule": False}}
BEFORE_PARAMS: dict[str, dict[str, Any]] = {
    "sim_lab": {"clock_wall_period": 0.0},
    "motor_driver": {"sim_lockstep": False},
    "qtm_bridge": {"time_source": "qtm"},
    "map_elites": {"lab_schedule": False},
    "trial_recorder": {"max_rates": ["/viz/markers:1000", "/viz/struts:1000",
                                     "/viz/archive_image:1000"]},
}  # fmt: skip


def run(
    budget: tuple[int, int], rtf: float, divisor: int, domain: int, duration: float = 10.0,
    cooldown: float = 2.0, bridge: dict[str, Any] | None = None, before: bool = False,
    extra: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Run one experiment through every process; figures of the trials after the first.

    ``before``: the graph as it was before the executor/lockstep/rate-cap changes.
    """
    with tempfile.TemporaryDirectory(prefix="tqd-bench-") as tmp:
        results = Path(tmp)
        port = free_port()
        overrides = {
            "sim_lab": {"ros__parameters": {"real_time_factor": rtf, "qtm_port": port,
                                            "dbus_socket": str(results / "bus")}},
            "qtm_bridge": {"ros__parameters": {
                "port": port, "stream_rate": mocap_stream_rate(rtf, divisor), **(bridge or {})}},
            "map_elites": {"ros__parameters": {
                "protocol": "paper", "n_shared": budget[0], "n_arm": budget[1],
                "duration": duration, "cooldown": cooldown, "results_dir": str(results),
                "experiment_id": "bench"}},
        }  # fmt: skip
        for name, values in {**(BEFORE_PARAMS if before else {}), **(extra or {})}.items():
            overrides.setdefault(name, {"ros__parameters": {}})["ros__parameters"].update(values)
        params = results / "params.yaml"
        params.write_text(yaml.safe_dump(overrides))
        nodes, variables = load_graph(share_file("tensegrity_bringup", "config", "sim_graph.yaml"))
        nodes = [n for n in nodes if n.name != "live_view"]  # nobody watches a benchmark
        for node in nodes:
            if node.name == "motor_driver":
                node.env = {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={results / 'bus'}"}
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   **(BEFORE_ENV if before else {}))  # fmt: skip
        runner = GraphRunner(
            nodes, [share_file("tensegrity_bringup", "config", "sim_lab.yaml"), params],
            variables=variables, env=env, out=open(os.devnull, "w"),  # noqa: SIM115
            log_dir=results / "logs", console_nodes=[],
        )  # fmt: skip
        exp = results / "bench"
        stop = threading.Event()
        codes: list[int] = []
        start = time.monotonic()
        waiter = threading.Thread(target=lambda: codes.append(runner.wait(stop)), daemon=True)
        try:
            runner.start()
            waiter.start()
            pids = {r.spec.name: r.process.pid for r in runner.running}
            while not read_records(exp) and waiter.is_alive():
                time.sleep(0.2)
            first = read_records(exp)
            t0, cpu0 = time.monotonic(), {n: cpu_seconds(p) for n, p in pids.items()}
            t1, cpu1, last = t0, cpu0, first
            while waiter.is_alive():
                now = read_records(exp)
                if len(now) > len(last):
                    last, t1 = now, time.monotonic()
                    cpu1 = {n: cpu_seconds(p) for n, p in pids.items()}
                time.sleep(0.1)
        finally:
            stop.set()
            runner.stop()
        wall = time.monotonic() - start
        measured = [r for r in last[len(first) :] if r["status"] != 1]
        robot = [r for r in last if r["status"] != 1]
        ons = [r["motors_on"] for r in robot if r.get("motors_on")]
        gaps = [b - a for a, b in itertools.pairwise(ons)]
        n = max(1, len(measured))
        return {
            "code": codes[0] if codes else -1, "wall": wall, "trials": len(last),
            "robot": len(robot), "ok": sum(r["status"] == 0 for r in robot),
            "window_wall": t1 - t0, "window_trials": len(measured),
            "cpu": {k: (cpu1[k] - cpu0[k]) / n for k in pids},
            "gap": sum(gaps) / len(gaps) if gaps else float("nan"),
            "drive_error": max((abs(r["motors_off"] - r["motors_on"] - duration) for r in robot
                                if r["status"] == 0 and r.get("motors_on") and r.get("motors_off")),
                               default=float("nan")),  # OK trials: a fault ends a drive early
            **bag_figures(exp, last),
        }  # fmt: skip


def main() -> None:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 + 2 + 2 trials (default)")
    parser.add_argument("--full", action="store_true", help="the paper's 100 + 400 + 400 trials")
    parser.add_argument("--demo", action="store_true", help="make demo's 10 + 20 + 20 trials")
    parser.add_argument("--skip-latency", action="store_true", help="no mocap latency run")
    parser.add_argument("--columns", default="before,s4,s5,fast,fast300,rt",
                        help="comma-separated runs (before,s4,s5,fast,fastwall,fast300,rt), e.g. "
                             "'--full --columns fast' for the full protocol as demo runs it")  # fmt: skip
    args = parser.parse_args()
    budget = (100, 400) if args.full else (10, 20) if args.demo else (2, 2)
    fast = f"fast /{FAST_MOCAP_DIVISOR}"
    columns: dict[str, tuple[str, Callable[[int], dict[str, Any]]]] = {
        "before": ("before", lambda domain: run(budget, 0.0, 3, domain, before=True)),
        "s4": ("s4 /3", lambda domain: run(budget, 0.0, 3, domain,
                                          extra={**S4_PARAMS, **S5_PARAMS})),
        "s5": ("s5 /6", lambda domain: run(budget, 0.0, 6, domain, extra=S5_PARAMS)),
        "fast": (fast, lambda domain: run(budget, 0.0, FAST_MOCAP_DIVISOR, domain)),
        "fastwall": (f"{fast} wall", lambda domain: run(budget, 0.0, FAST_MOCAP_DIVISOR, domain,
                                                      extra=WALL_CLOCK_STARTS)),
        "fast300": ("fast 300Hz", lambda domain: run(budget, 0.0, 1, domain)),
        "rt": ("real time", lambda domain: run((1, 1), 1.0, 1, domain)),
    }  # fmt: skip
    chosen = [k.strip() for k in args.columns.split(",") if k.strip()]
    unknown = [k for k in chosen if k not in columns]
    if unknown or not chosen:
        parser.error(f"--columns: unknown {unknown}; choose from {', '.join(columns)}")
    with reserve_domain_id() as domain:
        runs = {columns[k][0]: columns[k][1](domain) for k in chosen}
    names = list(runs)
    print(f"\n{'measure':<46}" + "".join(f"{k:>14}" for k in names) + "  goal")

    def row(label: str, values: list[str], goal: str = "") -> None:
        print(f"{label:<46}" + "".join(f"{v:>14}" for v in values) + f"  {goal}")

    row("budget (shared + per arm)",
        ["1+1" if k == "real time" else f"{budget[0]}+{budget[1]}" for k in runs])  # fmt: skip
    row("trials run (robot trials, OK)",
        [f"{r['trials']} ({r['robot']}, {r['ok']})" for r in runs.values()])  # fmt: skip
    row("wall time of the run incl. start-up, s", [f"{r['wall']:.1f}" for r in runs.values()])
    rtfs = [
        r["window_trials"] * 12.0 / r["window_wall"] if r["window_wall"] > 0 else float("nan")
        for r in runs.values()
    ]
    row("real-time factor (robot sim time / wall)", [f"{x:.2f}" for x in rtfs], ">= 14x")
    row("full 900-trial protocol at this rate, min",
        [f"{900 * 12.0 / x / 60:.1f}" for x in rtfs], "<= 15 min")  # fmt: skip
    for proc in next(iter(runs.values()))["cpu"]:
        row(f"CPU s per trial: {proc}", [f"{r['cpu'].get(proc, 0.0):.2f}" for r in runs.values()])
    row("CPU s per trial: total", [f"{sum(r['cpu'].values()):.2f}" for r in runs.values()])
    row("bag per 10 s trial, MB", [f"{r['bag_mb']:.3f}" for r in runs.values()], "<= 0.4 (300 Hz)")
    row("mocap frames per distinct log time (max)",
        [f"{r['frames_per_log_time']:.2f}" for r in runs.values()], "1 (was 13)")  # fmt: skip
    row("|log time - header stamp| max, s", [f"{r['log_lag_s']:.4f}" for r in runs.values()])
    row("motors-on to motors-on, sim s (12 s nominal)", [f"{r['gap']:.3f}" for r in runs.values()])
    row("real-time: overhead per trial, % of 12 s",
        [f"{100 * (r['gap'] - 12.0) / 12.0:.2f}" if k == "real time" else ""
         for k, r in runs.items()], "<= 1 %")  # fmt: skip
    row("OK drives: stamped length - 10 s, max |error|, s",
        [f"{r['drive_error']:.3f}" for r in runs.values()], "0 (lockstep)")  # fmt: skip
    row("exit codes", [str(r["code"]) for r in runs.values()])
    if not args.skip_latency:
        print("\nmocap latency at 300 Hz (bench_mocap.py --quick):", flush=True)
        out = subprocess.run([sys.executable, str(HERE / "bench_mocap.py"), "--quick"],
                             capture_output=True, text=True, check=False)  # fmt: skip
        for line in out.stdout.splitlines():
            if "latency" in line.lower() or "p99" in line.lower():
                print("  " + line)


if __name__ == "__main__":
    main()
