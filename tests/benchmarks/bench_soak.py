"""Soak benchmark: 10,000 ROS-free trials through the ExperimentRunner, RSS sampled as it goes.

Run ``python tests/benchmarks/bench_soak.py`` (10,000 trials: 20 paper-protocol experiments of
500 trials each, one after the other in this process, each in a fresh folder; a few minutes) or
``--trials 2000`` for a shorter run. ``--graph`` runs the other soak instead: ``--trials`` (500)
trials through the whole simulated graph (``demo`` at full speed, 2 s trials) with the RSS of
every process sampled (see :func:`graph_soak`). The lab is a fast fake (pure logic: a toy robot whose
behavior depends on p, a lost-tracking trial now and then, a driver fault now and then), so what
is measured is the runner, the scheduler, the emitter, the archive, the checkpoint and the
trial log: the whole planner minus ROS.

An experiment legitimately holds its records while it runs, so RSS is compared at experiment
boundaries: after the first experiment (warm-up: imports, caches, allocator pools) the RSS at the
end of every later experiment must stay within ``--max-growth`` (10 %) of it. The figures printed:
RSS every ``--every`` trials, the growth, per-trial wall time (the checkpoint is rewritten after
every trial, so it grows with the experiment), and the Python objects alive at the end versus
after the warm-up. Exit status 1 when the growth bound is broken.
"""

from __future__ import annotations

import argparse
import gc
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import psutil

from tensegrity_qd.core import ExperimentConfig, TrialSpec
from tensegrity_qd.lab import DriveResult, DriveStatus, ExperimentRunner, Measurement


class FastLab:
    """A fake lab that answers at once: drive, measure and faults are pure functions of p."""

    def __init__(self, seed: int) -> None:
        self.clock = 0.0
        self.seed = seed
        self.params = (0, 0, 0)
        self.trial = 0

    def now(self) -> float:
        return self.clock

    def sleep(self, seconds: float) -> None:
        self.clock += max(0.0, seconds)

    def open_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> None:
        pass

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        pass

    def drive(self, spec: TrialSpec) -> DriveResult:
        self.params, self.trial = spec.parameters, spec.trial_id
        on = self.clock
        self.clock += spec.duration
        if (spec.trial_id * 7919 + self.seed) % 97 == 0:  # now and then a driver fault
            return DriveResult(DriveStatus.DRIVER_FAULT, on, self.clock, "strut_2 link dropped")
        return DriveResult(DriveStatus.SUCCEEDED, on, self.clock)

    def measure(self, start: float, end: float) -> Measurement:
        f1, f2, f3 = self.params
        dx = (f1 - f2) / 255 * 0.3
        dy = (f3 - 128) / 128 * 0.25
        dpsi = ((f1 * 7 + f2 * 3 + f3 + self.seed) % 360 - 180) / 180 * math.pi * 0.9
        ok = (self.trial * 104729 + self.seed) % 53 != 0  # now and then tracking lost
        return Measurement(ok, dx, dy, dpsi, 1.0 if ok else 0.4, 3000, start, end,
                           "" if ok else "tracking 40 % < 90 %")  # fmt: skip

    def faults(self, start: float, end: float) -> list[str]:
        return []


def rss_mb() -> float:
    """Resident set size of this process (MB)."""
    return float(psutil.Process().memory_info().rss) / 2**20


def graph_soak(trials: int, max_growth: float, period: float = 20.0) -> int:
    """``trials`` trials through ``demo`` (every node a process); RSS of each sampled.

    Each node's RSS after the warm-up (the first 20 % of the trials: imports, DDS discovery,
    caches, the archive's first elites) is compared with its largest later sample. The planner
    and the descriptor hold per-trial state that legitimately grows (records, archive); the
    bound is for every process all the same.
    """
    import re
    import subprocess

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from harness import resolve_executable, ros_environment

    n_shared = max(1, trials // 5)
    n_arm = max(1, (trials - n_shared) // 2)
    root = Path(tempfile.mkdtemp(prefix="tqd_graph_soak_"))
    env = ros_environment(0)
    env.pop("ROS_DOMAIN_ID")
    argv = [str(resolve_executable("tensegrity_bringup", "demo")), "--n-shared", str(n_shared),
            "--n-arm", str(n_arm), "--duration", "2", "--cooldown", "0", "--no-live-view",
            "--results", str(root), "--experiment-id", "soak"]  # fmt: skip
    total = n_shared + 2 * n_arm
    print(f"graph soak: demo, {total} trials of 2 s at full speed, RSS of every process every "
          f"{period:.0f} s; machine shared with other jobs")  # fmt: skip
    demo = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True, text=True)  # fmt: skip
    assert demo.stdout is not None
    samples: list[tuple[int, dict[str, float]]] = []  # (trials done, {process: RSS MB})
    done = 0
    last = 0.0
    t0 = time.monotonic()
    try:
        for line in demo.stdout:
            found = re.search(r"\[(\d+)/(\d+)\]", line)
            if found:
                done = int(found.group(1))
            if time.monotonic() - last >= period and done:
                last = time.monotonic()
                rss: dict[str, float] = {}
                for child in psutil.Process(demo.pid).children(recursive=True):
                    try:
                        cmd = child.cmdline()
                        name = Path(cmd[1] if "python" in Path(cmd[0]).name else cmd[0]).name
                        rss[name] = child.memory_info().rss / 2**20
                    except (psutil.NoSuchProcess, IndexError):
                        continue
                samples.append((done, rss))
                print(f"{done:5d}/{total} " + " ".join(f"{n} {v:.0f}" for n, v in sorted(
                    rss.items())) + " MB", flush=True)  # fmt: skip
        code = demo.wait()
    finally:
        if demo.poll() is None:
            demo.kill()
        shutil.rmtree(root, ignore_errors=True)
    wall = time.monotonic() - t0
    print(f"demo exit {code}: {done} trials in {wall:.0f} s")
    warm = next((rss for n, rss in samples if n >= 0.2 * total), None)
    if warm is None or len(samples) < 3:
        print("FAIL: too few samples", file=sys.stderr)
        return 1
    worst = 0.0
    # Up to the last trial: the planner's final report (figures: matplotlib) is not the loop.
    for name, base in sorted(warm.items()):
        later = [rss[name] for n, rss in samples if 0.2 * total < n < total and name in rss]
        if not later:
            continue
        growth = (max(later) - base) / base
        worst = max(worst, growth)
        print(f"  {name:22s} after warm-up {base:7.1f} MB, max later {max(later):7.1f} MB, "
              f"growth {100 * growth:+.1f} %")  # fmt: skip
    print(f"largest growth after warm-up: {100 * worst:+.1f} % (bound {100 * max_growth:.0f} %)")
    return 0 if worst <= max_growth and code == 0 else 1


def main(argv: list[str] | None = None) -> int:
    """Run the soak; print the figures; 1 when RSS grew beyond the bound."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=10_000)
    parser.add_argument("--per-experiment", type=int, default=500, help="n_shared + 2 n_arm")
    parser.add_argument("--every", type=int, default=1000, help="print RSS every N trials")
    parser.add_argument("--max-growth", type=float, default=0.10)
    parser.add_argument("--emitter", default="gaussian")
    parser.add_argument("--graph", action="store_true", help="trials through the demo graph")
    args = parser.parse_args(argv)
    if args.graph:
        return graph_soak(args.trials if args.trials != 10_000 else 500, args.max_growth)
    n_shared = args.per_experiment // 5
    n_arm = (args.per_experiment - n_shared) // 2
    per_experiment = n_shared + 2 * n_arm
    experiments = max(2, math.ceil(args.trials / per_experiment))
    root = Path(tempfile.mkdtemp(prefix="tqd_soak_"))
    print(f"soak: {experiments} paper experiments x {per_experiment} budget slots "
          f"(n_shared {n_shared}, n_arm {n_arm}, emitter {args.emitter}), fake lab, no ROS; "
          f"machine shared with other jobs: wall figures are noisy")  # fmt: skip
    print(f"{'trials':>8} {'RSS MB':>8} {'ms/trial':>9}  note")
    start_rss = rss_mb()
    boundary: list[float] = []
    objects_after_warmup = 0
    trials = 0
    t_last, n_last = time.perf_counter(), 0
    t0 = time.perf_counter()
    try:
        for k in range(experiments):
            config = ExperimentConfig.from_mapping({
                "protocol": "paper", "n_shared": n_shared, "n_arm": n_arm, "seed": k,
                "duration": 10.0, "cooldown": 0.0, "threshold": 100, "emitter": args.emitter})  # fmt: skip
            folder = root / f"exp{k}"
            runner = ExperimentRunner(FastLab(k), config, folder, f"soak-{k}", record=False,
                                      report=False)  # fmt: skip
            exp = runner.experiment
            while (spec := exp.ask()) is not None:
                runner.run_trial(spec)
                trials += 1
                if trials % args.every == 0:
                    now = time.perf_counter()
                    ms = 1e3 * (now - t_last) / (trials - n_last)
                    print(f"{trials:8d} {rss_mb():8.1f} {ms:9.2f}  experiment {k + 1}")
                    t_last, n_last = now, trials
            assert exp.done, "the budget was not consumed"
            del runner, exp
            shutil.rmtree(folder)
            gc.collect()
            boundary.append(rss_mb())
            if k == 0:
                objects_after_warmup = len(gc.get_objects())
    finally:
        shutil.rmtree(root, ignore_errors=True)
    wall = time.perf_counter() - t0
    warm = boundary[0]
    worst = max(boundary[1:])
    growth = (worst - warm) / warm
    objects = len(gc.get_objects())
    print(f"\n{trials} trials in {wall:.1f} s ({1e3 * wall / trials:.2f} ms/trial)")
    print(f"RSS: start {start_rss:.1f} MB, after the warm-up experiment {warm:.1f} MB, "
          f"at the end of experiments 2..{experiments}: "
          + ", ".join(f"{b:.1f}" for b in boundary[1:]) + " MB")  # fmt: skip
    print(f"growth after warm-up: {100 * growth:+.1f} % (bound {100 * args.max_growth:.0f} %); "
          f"Python objects alive: {objects_after_warmup} after the warm-up, {objects} at the end")
    if growth > args.max_growth:
        print("FAIL: RSS grew beyond the bound", file=sys.stderr)
        return 1
    print("OK: flat within the bound")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
