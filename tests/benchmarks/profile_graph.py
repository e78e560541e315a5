"""Profile the whole simulated graph at max speed: CPU seconds per process, and py-spy stacks.

Runs the `paper` protocol through every process (sim_lab, motor_driver, qtm_bridge,
behavior_descriptor, trial_recorder, map_elites) with recording, samples each process's CPU
time (psutil, children included) between the first and the last trial, and optionally records
each process with `py-spy record` for a window, then prints the functions that hold the most
samples (self time and inclusive) per process.

    python tests/benchmarks/profile_graph.py [--trials N] [--rtf X] [--py-spy SECONDS]
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import psutil
import yaml

from tensegrity_bringup.demo import free_port
from tensegrity_bringup.graph import GraphRunner, load_graph, reserve_domain_id, share_file


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process and its children (0 once it is gone)."""
    try:
        proc = psutil.Process(pid)
        total = sum(proc.cpu_times()[:2])
        for child in proc.children(recursive=True):
            with contextlib.suppress(psutil.NoSuchProcess):
                total += sum(child.cpu_times()[:2])
        return float(total)
    except psutil.NoSuchProcess:
        return 0.0


def records(exp: Path) -> list[dict[str, Any]]:
    """Trial records so far (empty before the first checkpoint)."""
    try:
        return list(json.loads((exp / "checkpoint.json").read_text())["records"])
    except (OSError, ValueError, KeyError):
        return []


def summarise(raw: Path, top: int) -> list[str]:
    """Top self-time and inclusive frames of a py-spy `--format raw` (collapsed stacks) file."""
    own: collections.Counter[str] = collections.Counter()
    incl: collections.Counter[str] = collections.Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, count_text = line.rpartition(" ")
        if not stack or not count_text.isdigit():
            print(f"    (unparsed line: {line[:120]!r})")
            continue
        count = int(count_text)
        total += count
        frames = stack.split(";")
        own[frames[-1]] += count
        for frame in set(frames):
            incl[frame] += count
    lines = [f"    samples {total}"]
    lines += [f"    self {100 * n / total:5.1f}%  {f}" for f, n in own.most_common(top)]
    lines += [f"    incl {100 * n / total:5.1f}%  {f}" for f, n in incl.most_common(2 * top)]
    return lines


def main() -> None:
    """Run the graph, measure, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=6, help="robot trials (2 shared + arms)")
    parser.add_argument("--rtf", type=float, default=0.0)
    parser.add_argument("--py-spy", type=float, default=0.0, help="py-spy window, s (0 = off)")
    parser.add_argument("--rate", type=int, default=50, help="py-spy samples per second")
    parser.add_argument("--idle", action="store_true", help="py-spy --idle (waits sampled too)")
    parser.add_argument("--top", type=int, default=12)
    parser.add_argument("--keep", type=Path, default=None, help="copy py-spy raw files here")
    parser.add_argument("--param", action="append", default=[],
                        help="extra NODE.PARAM=YAML override, e.g. qtm_bridge.stream_rate=...")  # fmt: skip
    args = parser.parse_args()
    n_arm = max(1, (args.trials - 2) // 2)
    with reserve_domain_id() as domain, tempfile.TemporaryDirectory(prefix="tqd-prof-") as tmp:
        results = Path(tmp)
        port = free_port()
        overrides: dict[str, Any] = {
            "sim_lab": {"ros__parameters": {"real_time_factor": args.rtf, "qtm_port": port,
                                            "dbus_socket": str(results / "bus")}},
            "qtm_bridge": {"ros__parameters": {"port": port}},
            "map_elites": {"ros__parameters": {
                "protocol": "paper", "n_shared": 2, "n_arm": n_arm, "duration": 10.0,
                "cooldown": 2.0, "results_dir": str(results), "experiment_id": "prof"}},
        }  # fmt: skip
        for item in args.param:
            key, _, value = item.partition("=")
            node, _, name = key.partition(".")
            overrides.setdefault(node, {"ros__parameters": {}})["ros__parameters"][name] = (
                yaml.safe_load(value)
            )
        params = results / "params.yaml"
        params.write_text(yaml.safe_dump(overrides))
        nodes, variables = load_graph(share_file("tensegrity_bringup", "config", "sim_graph.yaml"))
        for node in nodes:
            if node.name == "motor_driver":
                node.env = {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={results / 'bus'}"}
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        runner = GraphRunner(
            nodes, [share_file("tensegrity_bringup", "config", "sim_lab.yaml"), params],
            variables=variables, env=env, out=open(os.devnull, "w"),  # noqa: SIM115
            log_dir=results / "logs", console_nodes=[],
        )  # fmt: skip
        exp = results / "prof"
        stop = threading.Event()
        code: list[int] = []
        waiter = threading.Thread(target=lambda: code.append(runner.wait(stop)), daemon=True)
        try:
            runner.start()
            waiter.start()
            pids = {r.spec.name: r.process.pid for r in runner.running}
            while not records(exp) and waiter.is_alive():
                time.sleep(0.2)
            first = records(exp)
            t0, cpu0 = time.monotonic(), {n: cpu_seconds(p) for n, p in pids.items()}
            spies = []
            if args.py_spy > 0:
                for name, pid in pids.items():
                    out = results / f"{name}.txt"
                    spies.append((name, out, subprocess.Popen(
                        [str(Path(sys.executable).parent / "py-spy"), "record", "--pid", str(pid), "--duration", str(round(args.py_spy)),
                         "--rate", str(args.rate), "--format", "raw", "--threads", *(["--idle"] if args.idle else []),
                         "--nonblocking", "--output", str(out)],
                        stdout=subprocess.DEVNULL, stderr=(results / f"{name}.spy.log").open("w"))))  # fmt: skip
            cpu1 = cpu0
            t1 = t0
            last = first
            while waiter.is_alive():
                now = records(exp)
                if len(now) > len(last):
                    last, t1 = now, time.monotonic()
                    cpu1 = {n: cpu_seconds(p) for n, p in pids.items()}
                time.sleep(0.1)
            for _, _, spy in spies:
                spy.wait(timeout=args.py_spy + 30)
        finally:
            stop.set()
            runner.stop()
        trials = len(last) - len(first)
        wall = t1 - t0
        print(f"trials measured {trials}, wall {wall:.1f} s, "
              f"{trials * 12.0 / max(wall, 1e-9):.2f}x real time (12 sim-s per trial)")  # fmt: skip
        print(f"{'process':<22} {'CPU s / trial':>14} {'CPU % (of 1 core)':>18}")
        total = 0.0
        for name in pids:
            used = cpu1[name] - cpu0[name]
            total += used
            print(
                f"{name:<22} {used / max(trials, 1):>14.2f} {100 * used / max(wall, 1e-9):>18.0f}"
            )
        print(
            f"{'total':<22} {total / max(trials, 1):>14.2f} {100 * total / max(wall, 1e-9):>18.0f}"
        )
        for name, out, _ in spies:
            print(f"== py-spy {name}")
            if out.exists():
                print("\n".join(summarise(out, args.top)))
                if args.keep:
                    args.keep.mkdir(parents=True, exist_ok=True)
                    (args.keep / f"{name}.txt").write_text(out.read_text())
            else:
                print((results / f"{name}.spy.log").read_text()[-800:])
        for log in sorted((results / "logs").glob("sim_lab*")):
            for line in log.read_text(errors="replace").splitlines():
                if "physics thread:" in line:  # where the lab's physics waited (wall s)
                    print(f"sim_lab {line[line.index('physics thread:') :]}")
        print(f"exit code {code[0] if code else 'n/a'}")


if __name__ == "__main__":
    main()
