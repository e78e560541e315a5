"""Benchmark: does the live view slow the experiment? Trial rate with and without a client.

Runs the `paper` protocol through the whole simulated-lab graph (sim_graph.yaml, as fast as the
graph keeps up) three times in one run, side by side:

* ``no live_view``: the graph without the live_view node;
* ``live_view, no client``: the default graph (viz_publisher and live_view running);
* ``live_view + client``: the reference npm client (`@foxglove/ws-protocol`) subscribed to every
  channel, decoding every message.

The trial rate is robot trials per wall minute between the planner's first and last trial
lines (start-up excluded), averaged over ``--repeats`` runs per configuration in A B C C B A order.
Because the machine is shared, the CPU seconds per trial of every node (psutil, user + system) are
printed too: the live view's share of the graph's CPU is what it costs the experiment on a busy
machine, independent of what else runs. Goal: the client costs <= 5 % (rate ratio >= 0.95). The machine is
shared, so figures are noisy: compare ratios within one run.

    python tests/benchmarks/bench_live_view.py [--quick | --trials N] [--duration S] [--repeats R]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import psutil
import yaml

from tensegrity_bringup.demo import free_port
from tensegrity_bringup.graph import GraphRunner, load_graph, reserve_domain_id, share_file

JS_CLIENT = Path(__file__).resolve().parents[1] / "live" / "js" / "client.mjs"
TRIAL_LINE = re.compile(r"\[INFO\] \[(\d+\.\d+)\] \[map_elites\]: \[(\d+)/(\d+)\] trial")


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process and its children so far (0 if it is gone)."""
    try:
        proc = psutil.Process(pid)
        total = sum(proc.cpu_times()[:2])
        for child in proc.children(recursive=True):
            total += sum(child.cpu_times()[:2])
        return float(total)
    except psutil.Error:
        return 0.0


def run(mode: str, budget: tuple[int, int], duration: float, cooldown: float,
        domain: int) -> dict[str, Any]:  # fmt: skip
    """One experiment; return its trial rate and what the client received."""
    with tempfile.TemporaryDirectory(prefix="tqd-bench-live-") as tmp:
        results = Path(tmp)
        port, live_port = free_port(), free_port()
        overrides = {
            "sim_lab": {"ros__parameters": {"real_time_factor": 0.0, "qtm_port": port,
                                            "dbus_socket": str(results / "bus")}},
            "qtm_bridge": {"ros__parameters": {"port": port}},
            "live_view": {"ros__parameters": {"port": live_port}},
            "map_elites": {"ros__parameters": {
                "protocol": "paper", "n_shared": budget[0], "n_arm": budget[1],
                "duration": duration, "cooldown": cooldown, "results_dir": str(results),
                "experiment_id": "bench"}},
        }  # fmt: skip
        params = results / "params.yaml"
        params.write_text(yaml.safe_dump(overrides))
        nodes, variables = load_graph(share_file("tensegrity_bringup", "config", "sim_graph.yaml"))
        if mode == "none":
            nodes = [n for n in nodes if n.name != "live_view"]
        for node in nodes:
            if node.name == "motor_driver":
                node.env = {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={results / 'bus'}"}
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        sink = open(os.devnull, "w")  # noqa: SIM115
        runner = GraphRunner(
            nodes, [share_file("tensegrity_bringup", "config", "sim_lab.yaml"), params],
            variables=variables, env=env, out=sink, log_dir=results / "logs", console_nodes=[],
        )  # fmt: skip
        client: subprocess.Popen[bytes] | None = None
        client_out = results / "client.jsonl"
        stop = threading.Event()
        try:
            runner.start()
            if mode == "client":
                node_bin = shutil.which("node")
                if node_bin is None:
                    raise SystemExit("bench_live_view: node (Node 20) is not on PATH")
                client = subprocess.Popen(
                    [node_bin, str(JS_CLIENT), "--url", f"ws://127.0.0.1:{live_port}", "--all",
                     "--quiet-messages", "--out", str(client_out)],
                    cwd=JS_CLIENT.parent, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                )  # fmt: skip
            code = runner.wait(stop)
            cpu = {r.spec.name: cpu_seconds(r.process.pid) for r in runner.running}
            if client is not None:
                cpu["client"] = cpu_seconds(client.pid)
        finally:
            if client is not None and client.poll() is None:
                client.send_signal(signal.SIGTERM)
                client.wait(timeout=10)
            runner.stop()
        stamps = [
            float(m.group(1))
            for m in TRIAL_LINE.finditer((results / "logs" / "map_elites.log").read_text())
        ]
        counts: dict[str, int] = {}
        subscribed = 0
        if client_out.exists():
            for line in client_out.read_text().splitlines():
                event = json.loads(line)
                if event["event"] == "counts":
                    counts = event["counts"]
                subscribed += event["event"] == "subscribed"
        span = stamps[-1] - stamps[0] if len(stamps) >= 2 else float("nan")
        return {
            "code": code,
            "trials": len(stamps),
            "rate": (len(stamps) - 1) / span * 60.0 if span > 0 else float("nan"),
            "client_messages": sum(counts.values()),
            "client_channels": subscribed,
            "cpu_live": cpu.get("live_view", 0.0) / max(1, len(stamps)),
            "cpu_client": cpu.get("client", 0.0) / max(1, len(stamps)),
            "cpu_graph": sum(v for k, v in cpu.items() if k != "client") / max(1, len(stamps)),
        }


def main() -> None:
    """Run the three configurations and print their figures side by side."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 + 2 + 2 trials of 5 s (default)")
    parser.add_argument("--trials", type=int, default=0, help="trials per arm (and shared)")
    parser.add_argument("--duration", type=float, default=5.0, help="trial length, s")
    parser.add_argument("--full", action="store_true", help="alias of --trials 10 --duration 10")
    parser.add_argument("--repeats", type=int, default=2, help="runs per configuration (ABC CBA)")
    args = parser.parse_args()
    n = args.trials or (10 if args.full else 2)
    duration = 10.0 if args.full else args.duration
    budget = (n, n)
    modes = ("none", "idle", "client")
    order = [m for r in range(args.repeats) for m in (modes if r % 2 == 0 else modes[::-1])]
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    with reserve_domain_id() as domain:
        for mode in order:  # A B C C B A ...: drifts of the machine's load hit every mode alike
            runs[mode].append(run(mode, budget, duration, 1.0, domain))
            time.sleep(1.0)
    figures = {
        m: {
            "trials": sum(r["trials"] for r in rs),
            "rate": sum(r["rate"] for r in rs) / len(rs),
            "rates": [r["rate"] for r in rs],
            "client_messages": sum(r["client_messages"] for r in rs),
            "client_channels": max(r["client_channels"] for r in rs),
            "code": max(abs(int(r["code"])) for r in rs),
            **{k: sum(r[k] for r in rs) / len(rs) for k in ("cpu_live", "cpu_client", "cpu_graph")},
        }
        for m, rs in runs.items()
    }
    labels = {"none": "no live_view", "idle": "live_view, no client",
              "client": "live_view + client (all channels)"}  # fmt: skip
    print(f"budget {n} shared + {n} per arm, {duration:g} s trials, sim as fast as it keeps up "
          "(shared machine: noisy; compare within this run)")  # fmt: skip
    print(f"{'configuration':<36} {'trials':>7} {'trials/min':>11} {'client msgs':>12} "
          f"{'channels':>9}  per run")  # fmt: skip
    for mode, f in figures.items():
        per_run = ", ".join(f"{r:.2f}" for r in f["rates"])
        print(f"{labels[mode]:<36} {f['trials']:>7} {f['rate']:>11.2f} "
              f"{f['client_messages']:>12} {f['client_channels']:>9}  {per_run}")  # fmt: skip
    print("CPU seconds per trial (load-independent):")
    print(
        f"{'configuration':<36} {'live_view':>10} {'client':>8} {'all nodes':>10} {'live share':>11}"
    )
    for mode, f in figures.items():
        share = f["cpu_live"] / f["cpu_graph"] if f["cpu_graph"] else float("nan")
        print(f"{labels[mode]:<36} {f['cpu_live']:>10.3f} {f['cpu_client']:>8.3f} "
              f"{f['cpu_graph']:>10.3f} {100 * share:>10.1f}%")  # fmt: skip
    extra = figures["client"]["cpu_graph"] - figures["none"]["cpu_graph"]
    print(f"{'extra graph CPU with live_view + client, % of no live_view':<60} "
          f"{100 * extra / figures['none']['cpu_graph']:>6.1f}%  goal <= 5 %")  # fmt: skip
    ratio = figures["client"]["rate"] / figures["idle"]["rate"]
    ratio_none = figures["client"]["rate"] / figures["none"]["rate"]
    print(f"{'rate with client / without client':<48} {ratio:>8.3f}  goal >= 0.95 (<= 5 % slower)")
    print(f"{'rate with client / no live_view at all':<48} {ratio_none:>8.3f}")
    print(f"exit codes: {', '.join(str(f['code']) for f in figures.values())}")


if __name__ == "__main__":
    main()
