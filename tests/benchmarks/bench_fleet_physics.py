"""How the simulated fleet's physics scales: N worlds in one process or N processes (issue 27).

``python tests/benchmarks/bench_fleet_physics.py [--seconds 4] [--robots 1,2,4]`` prints physics
steps/s per robot (and the whole lab's) for N robots driven the way ``sim_lab`` drives them:

- ``serial``: N worlds in one process, stepped one after the other (the lab loop as it is);
- ``threads``: N worlds in one process, one thread per world (MuJoCo's ``mj_step`` releases the
  GIL: this is how much a thread pool inside ``sim_lab`` could gain);
- ``processes``: one process per world (N physics worker processes under the one ``sim_lab``).

Two step patterns: ``rt`` (1/300 s per call, the real-time lab: a frame at a time) and ``fast``
(0.1 s per call, the flat-out lab with its 10 Hz divided stream). Every column runs the same
simulated seconds per robot, side by side in one run; the machine's load is printed with them.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "src" / "tensegrity_sim"))

from tensegrity_sim.physics import TensegrityPhysics
from tensegrity_sim.robots import DEFAULT_ROBOT, load_robot

CHUNKS = {"rt": 1.0 / 300.0, "fast": 0.1}
SPEEDS = (240, 180, 130)


def make_world(seed: int) -> TensegrityPhysics:
    """One robot's world as sim_lab builds it (default robot, its noise), motors on."""
    robot = load_robot(DEFAULT_ROBOT)
    physics = TensegrityPhysics(robot.physics_config(sample_period=1.0), robot.noise, seed)
    physics.set_speeds(SPEEDS)
    return physics


def drive(physics: TensegrityPhysics, seconds: float, chunk: float) -> int:
    """Step ``seconds`` of physics in calls of ``chunk`` s; the number of MuJoCo steps taken."""
    calls = round(seconds / chunk)
    for _ in range(calls):
        physics.step(chunk)
    return round(calls * chunk / physics.timestep)


def run_serial(n: int, seconds: float, chunk: float) -> tuple[float, int]:
    """N worlds in this process, one after the other, frame by frame (as the lab loop)."""
    worlds = [make_world(i) for i in range(n)]
    calls = round(seconds / chunk)
    t0 = time.perf_counter()
    for _ in range(calls):
        for w in worlds:
            w.step(chunk)
    wall = time.perf_counter() - t0
    return wall, round(calls * chunk / worlds[0].timestep)


def run_threads(n: int, seconds: float, chunk: float) -> tuple[float, int]:
    """N worlds in this process, a thread each."""
    worlds = [make_world(i) for i in range(n)]
    steps = [0] * n
    start = threading.Barrier(n + 1)

    def work(i: int) -> None:
        start.wait()
        steps[i] = drive(worlds[i], seconds, chunk)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    start.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    return time.perf_counter() - t0, steps[0]


def _process_work(i: int, seconds: float, chunk: float, ready: mp.Barrier, out: mp.Queue) -> None:
    physics = make_world(i)
    ready.wait()
    t0 = time.perf_counter()
    steps = drive(physics, seconds, chunk)
    out.put((time.perf_counter() - t0, t0, time.perf_counter(), steps))


def run_processes(n: int, seconds: float, chunk: float) -> tuple[float, int]:
    """One process per world (forked: the model build is in the child, as a worker would do)."""
    ctx = mp.get_context("fork")
    ready = ctx.Barrier(n)
    out: mp.Queue = ctx.Queue()
    procs = [ctx.Process(target=_process_work, args=(i, seconds, chunk, ready, out))
             for i in range(n)]  # fmt: skip
    for p in procs:
        p.start()
    results = [out.get() for _ in procs]
    for p in procs:
        p.join()
    wall = max(r[2] for r in results) - min(r[1] for r in results)  # first start to last end
    return wall, results[0][3]


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="sim s per robot per cell")
    parser.add_argument("--robots", default="1,2,4")
    parser.add_argument("--modes", default="serial,threads,processes")
    parser.add_argument("--patterns", default="rt,fast")
    parser.add_argument("--repeats", type=int, default=3, help="runs per cell (median, min-max)")
    args = parser.parse_args()
    counts = [int(v) for v in args.robots.split(",")]
    modes = {"serial": run_serial, "threads": run_threads, "processes": run_processes}
    print(f"cpus {os.cpu_count()}, load before {os.getloadavg()[0]:.2f}; "
          f"{args.seconds:g} sim s per robot per cell; robot {DEFAULT_ROBOT}")  # fmt: skip
    print(f"{'pattern':8} {'mode':10} {'N':>2} {'wall s':>7} {'steps/s/robot (min-max)':>24} "
          f"{'lab steps/s':>12} {'x realtime/robot':>17} {'vs serial':>9}")  # fmt: skip
    for pattern in args.patterns.split(","):
        chunk = CHUNKS[pattern]
        for n in counts:
            names = args.modes.split(",")
            rates: dict[str, list[float]] = {m: [] for m in names}
            walls: dict[str, list[float]] = {m: [] for m in names}
            for _ in range(args.repeats):  # the modes interleaved: each repeat under one load
                for mode in names:
                    wall, steps = modes[mode](n, args.seconds, chunk)
                    rates[mode].append(steps / wall)
                    walls[mode].append(wall)
            serial = float(np.median(rates["serial"])) if "serial" in rates else 0.0
            for mode in names:
                rate, wall = float(np.median(rates[mode])), float(np.median(walls[mode]))
                gain = f"{rate / serial:9.2f}" if serial else f"{'':9}"
                print(f"{pattern:8} {mode:10} {n:2d} {wall:7.2f} {rate:9.0f} "
                      f"({min(rates[mode]):5.0f}-{max(rates[mode]):5.0f})     {n * rate:12.0f} "
                      f"{args.seconds / wall:17.1f} {gain}", flush=True)  # fmt: skip
    print(f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
