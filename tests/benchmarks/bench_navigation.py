"""Benchmark: navigating with the repertoire, intact vs damaged robot, with and without adaptation.

Prints, side by side in one run, on the same random targets 0.4-0.8 m from the start (one seeded
start pose per target, identical for every row): success rate within the tolerance (10 cm),
mean steps, mean / median final error, and the straight-line lower bound on steps, for
(1) the intact robot, (2) the damaged robot without adaptation, (3) the damaged robot with
GP adaptation. Goals: intact >= 90 %, damaged + adaptation >= 80 % and clearly above (2).
``--extended``: targets 0.3-1.0 m from the start, inside the arena (up to its edge; a target
outside is turned until it lies inside), with a fourth row, the intact robot with the planner
penalising the whole edge margin (``edge_from_target`` off, the planner before); goal: intact
>= 95 %.
``--corrected K`` adds (4) the damaged robot without adaptation driving the *corrected*
repertoire (every elite re-run K times on the intact robot, kept at the median of its re-runs,
its spread counted as step uncertainty: tensegrity_qd.core.corrected), beside (2) on the same
targets (goal: a success rate above the raw repertoire's).

ROS-free on the physics (tensegrity_nav.physics_robot, reset-free within an episode; the GP of a
row persists across its episodes, as it would on a robot that stays damaged). The repertoire is
the ``map_elites`` arm of the paper's full protocol (100 shared + 400 + 400 trials) run on the
simulated robot by tensegrity_qd's scheduler; it is generated once and cached under ``--out``
(``paper_repertoire_<robot>/checkpoint.json``; ``--robot``, default the default robot;
``--repertoire-seed S``: the experiment of seed S, cached as ``paper_repertoire_<robot>_seed<S>``).
``--graph`` adds one episode through the whole ROS graph (the fixture repertoire, the same target
and start as the ROS-free row it is compared with).

    python tests/benchmarks/bench_navigation.py [--targets 20] [--damage 1,0,1] [--friction 1.0]
        [--graph] [--quick] [--extended] [--corrected K] [--repertoire-seed S]
    python tests/benchmarks/bench_navigation.py --make-fixture tests/nav/fixtures/repertoire
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
for sub in ("src/tensegrity_sim", "src/tensegrity_nav", "tensegrity_qd", "tests"):
    sys.path.insert(0, str(ROOT / sub))

from tensegrity_nav.episode import NavigationGoal, Navigator, NavStatus, run_episode  # noqa: E402
from tensegrity_nav.physics_robot import PhysicsRobot  # noqa: E402
from tensegrity_nav.planning import Arena, PlannerSettings, steps_lower_bound  # noqa: E402
from tensegrity_nav.repertoire import Repertoire, RepertoireError, load_repertoire  # noqa: E402
from tensegrity_sim.physics import (  # noqa: E402
    Damage,
    TensegrityPhysics,
    evaluate,
)
from tensegrity_sim.robots import DEFAULT_ROBOT, Robot, load_robot  # noqa: E402

TOLERANCE = 0.10
MAX_STEPS = 12
COOLDOWN = 1.0
ROBOT: Robot = load_robot(DEFAULT_ROBOT)  # the simulated robot of every row (--robot)


def build_repertoire(
    folder: Path, n_shared: int, n_arm: int, seed: int = 0, max_trials: int | None = None
) -> None:
    """Run the paper protocol ROS-free on the physics and checkpoint it (tensegrity_qd's tools).

    ``max_trials`` stops early and checkpoints with the next trial asked (as a crash would).
    """
    from tensegrity_qd.core import (
        STATUS_OK,
        STATUS_SIM_FAULT,
        Experiment,
        ExperimentConfig,
        TrialOutcome,
        run_outcomes,
    )
    from tensegrity_qd.io import save_experiment

    folder.mkdir(parents=True, exist_ok=True)
    physics = TensegrityPhysics(ROBOT.config, ROBOT.noise, seed)
    config = ExperimentConfig(protocol="paper", n_shared=n_shared, n_arm=n_arm, seed=seed)
    exp = Experiment(config, "nav_paper")
    start = time.monotonic()
    done = [0]

    def run(spec: object) -> TrialOutcome:
        o = evaluate(spec.parameters, spec.duration, seed=spec.trial_id, physics=physics)  # type: ignore[attr-defined]
        done[0] += 1
        if done[0] % 50 == 0:
            print(f"  repertoire: {done[0]} trials, {time.monotonic() - start:.0f} s", flush=True)
            save_experiment(folder / "checkpoint.json", exp)
        if not o.ok:
            return TrialOutcome(spec.trial_id, STATUS_SIM_FAULT, status_detail=o.message)  # type: ignore[attr-defined]
        return TrialOutcome(spec.trial_id, STATUS_OK, o.dx, o.dy, o.dpsi, 1.0, "", 3000)  # type: ignore[attr-defined]

    run_outcomes(exp, run, max_trials)
    if max_trials is not None:
        exp.ask()
    save_experiment(folder / "checkpoint.json", exp)


def repertoire_tag(seed: int) -> str:
    """The cache name of the robot's paper-protocol repertoire of experiment seed ``seed``."""
    return ROBOT.name if seed == 0 else f"{ROBOT.name}_seed{seed}"


def cached_repertoire(out: Path, seed: int = 0) -> Repertoire:
    """The full-protocol repertoire of experiment seed ``seed``, built once into ``out``.

    Its folder is ``paper_repertoire_<robot>`` (seed 0) or ``paper_repertoire_<robot>_seed<S>``.
    """
    folder = out / f"paper_repertoire_{repertoire_tag(seed)}"
    try:
        rep = load_repertoire(folder, "map_elites")
        from tensegrity_qd.io import load_scheduler

        if load_scheduler(folder / "checkpoint.json").done:
            return rep
    except RepertoireError:
        pass
    print(f"building the paper-protocol repertoire (900 trials) into {folder} ...", flush=True)
    tmp = folder.with_name(folder.name + ".partial")
    build_repertoire(tmp, 100, 400, seed=seed)
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
    return load_repertoire(folder, "map_elites")


def corrected_repertoire(rep: Repertoire, k: int, out: Path, seed: int = 0) -> Repertoire:
    """``rep`` re-run ``k`` times per elite on the intact physics (cached), at the re-runs' medians."""
    import json

    from tensegrity_qd.core import Archive, GridSpec
    from tensegrity_qd.core.corrected import correct, median_behavior

    cache = out / f"corrected_{repertoire_tag(seed)}_k{k}_{len(rep)}.json"
    runs: dict[str, list[list[float] | None]] = json.loads(cache.read_text()) if cache.exists() else {}
    physics = TensegrityPhysics(ROBOT.config, ROBOT.noise, 0)
    start = time.monotonic()
    for i, p in enumerate(rep.parameters):
        key = ",".join(str(int(v)) for v in p)
        while len(runs.setdefault(key, [])) < k:
            o = evaluate(tuple(int(v) for v in p), rep.duration, seed=70_000_000 + i * 100 + len(runs[key]), physics=physics)  # fmt: skip
            runs[key].append([o.dx, o.dy, o.dpsi] if o.ok else None)
        if (i + 1) % 20 == 0:
            cache.write_text(json.dumps(runs))
            print(f"  corrected repertoire: {i + 1}/{len(rep)} elites, {time.monotonic() - start:.0f} s", flush=True)  # fmt: skip
    cache.write_text(json.dumps(runs))
    archive = Archive(GridSpec(lower=rep.lower, upper=rep.upper))
    for p, b, tid in zip(rep.parameters, rep.behaviors, rep.trial_ids, strict=True):
        archive.add(tuple(int(v) for v in p), *(float(v) for v in b), int(tid))
    reruns = {tuple(int(v) for v in key.split(",")): [None if b is None else (b[0], b[1], b[2]) for b in bs] for key, bs in runs.items()}  # fmt: skip
    c = correct(archive, reruns)  # type: ignore[arg-type]
    checks = [ch for ch in c.checks if ch.runs]
    spread = []
    for ch in checks:
        b = np.asarray(ch.runs)
        m = median_behavior(ch.runs)
        spread.append((b[:, 0].std(), b[:, 1].std(), np.angle(np.exp(1j * (b[:, 2] - m[2]))).std()))
    print(f"corrected repertoire: {len(checks)} elites re-run {k} times, {c.reproducible} "
          f"({100 * c.reproduce_share:.0f} %) reproduce their bin, corrected coverage "
          f"{len(c.archive)} bins")  # fmt: skip
    return Repertoire.from_elites(
        [ch.elite.parameters for ch in checks], [median_behavior(ch.runs) for ch in checks],
        lower=rep.lower, upper=rep.upper, duration=rep.duration,
        trial_ids=[ch.elite.trial_id for ch in checks], source=rep.source + " (corrected)",
        arm=rep.arm, spread=spread,
    )  # fmt: skip


@dataclass(frozen=True)
class Target:
    """A goal relative to the seeded start pose of one episode."""

    reset_seed: int
    distance: float
    bearing: float


def make_targets(n: int, seed: int, distances: tuple[float, float] = (0.4, 0.8)) -> list[Target]:
    """``n`` targets ``distances`` m away in uniformly random directions."""
    rng = np.random.default_rng(seed)
    return [
        Target(10_000 + i, float(rng.uniform(*distances)), float(rng.uniform(-math.pi, math.pi)))
        for i in range(n)
    ]


def goal_inside(x0: float, y0: float, t: Target, arena: Arena) -> tuple[float, float]:
    """The target ``t`` from (x0, y0), turned in 0.1 rad steps until it lies inside the arena."""
    for k in range(64):
        bearing = t.bearing + 0.1 * k
        gx, gy = x0 + t.distance * math.cos(bearing), y0 + t.distance * math.sin(bearing)
        if arena.contains(gx, gy):
            return gx, gy
    raise ValueError(f"no direction puts a {t.distance:.2f} m target inside the arena")


@dataclass
class Row:
    """Results of one configuration over the targets."""

    name: str
    reached: int
    steps: list[int]
    errors: list[float]
    lower_bounds: list[int]
    wall: float


def run_row(name: str, rep: Repertoire, targets: list[Target], damage: Damage, adapt: bool,
            planner: PlannerSettings | None = None) -> Row:  # fmt: skip
    """Every target in order on one robot; the navigator (and its GP) persists."""
    physics = TensegrityPhysics(ROBOT.config, ROBOT.noise, 0, damage)
    nav = Navigator(rep, adapt=adapt, planner=planner)
    reached, steps, errors, bounds = 0, [], [], []
    start = time.monotonic()
    for k, t in enumerate(targets):
        physics.reset(t.reset_seed)
        robot = PhysicsRobot(physics, cooldown=COOLDOWN)
        p0 = robot.pose()
        assert p0 is not None
        gx, gy = goal_inside(p0.x, p0.y, t, nav.arena)
        goal = NavigationGoal(gx, gy, TOLERANCE, MAX_STEPS)
        result = run_episode(nav, robot, goal)
        ok = result.status == NavStatus.REACHED
        reached += ok
        steps.append(len(result.steps))
        errors.append(result.final_error)
        bounds.append(steps_lower_bound(t.distance, TOLERANCE, rep.max_step))
        print(
            f"  {name:<28} target {k:2d}: {result.status.name:<13} {len(result.steps):2d} steps, "
            f"error {result.final_error:.3f} m",
            flush=True,
        )
    return Row(name, reached, steps, errors, bounds, time.monotonic() - start)


def graph_episode(target: Target, out: Path) -> tuple[int, int, float] | None:
    """One episode through the whole ROS graph (fixture repertoire); (status, steps, error)."""
    import rclpy
    from harness import Graph, reserve_domain_id
    from nav.test_navigation_graph import Client, start_lab, start_navigator, write_params
    from rclpy.context import Context

    from tensegrity_bringup.graph import dds_environment

    os.environ.update(dds_environment(os.environ))  # 127.0.0.1 only, like the nodes
    work = out / "graph_episode"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    with reserve_domain_id() as domain:
        graph = Graph(domain, work)
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        client = None
        try:
            params, bus = write_params(work, work / "results", max_steps=MAX_STEPS)
            start_lab(graph, params, bus)
            nav = start_navigator(graph, params)
            if not nav.wait_for_log("navigator ready", timeout=60):
                print(nav.log()[-2000:])
                return None
            client = Client(context)
            client.nav.wait_for_server(timeout_sec=30)
            client.spin_for(2.0)
            # Target relative to the lab's start (robot settled at the origin, seed 5).
            gx = target.distance * math.cos(target.bearing)
            gy = target.distance * math.sin(target.bearing)
            handle = client.send(gx, gy, tolerance=TOLERANCE, max_steps=MAX_STEPS)
            res = client.result(handle, 1800)
            print(f"  graph episode: {res.message}")
            return int(res.status), int(res.steps), float(res.final_error)
        finally:
            if client is not None:
                client.close()
            graph.stop_all()
            context.try_shutdown()


def main() -> None:
    """Run the benchmark and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "bench_navigation")
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--seed", type=int, default=2026, help="seed of the random targets")
    parser.add_argument("--repertoire-seed", type=int, default=0, metavar="S",
                        help="experiment seed of the paper-protocol repertoire (cached per seed)")  # fmt: skip
    parser.add_argument("--damage", default="0,1,1", help="motor gains of the damaged robot")
    parser.add_argument("--friction", type=float, default=1.0, help="floor friction factor")
    parser.add_argument("--graph", action="store_true", help="add one through-the-graph episode")
    parser.add_argument("--quick", action="store_true", help="fixture repertoire, 5 targets")
    parser.add_argument("--make-fixture", type=Path, help="write the small fixture and exit")
    parser.add_argument("--robot", default=DEFAULT_ROBOT,
                        help=f"simulated robot (tensegrity_sim.robots; default {DEFAULT_ROBOT})")  # fmt: skip
    parser.add_argument("--extended", action="store_true",
                        help="targets 0.3-1.0 m (to the arena edge) and the planner-before row")  # fmt: skip
    parser.add_argument("--fixture", action="store_true",
                        help="the fixture repertoire (100 trials) instead of the paper run's")  # fmt: skip
    parser.add_argument("--intact-only", action="store_true",
                        help="only the intact rows (with --extended: the planner before, too)")  # fmt: skip
    parser.add_argument("--corrected", type=int, default=0, metavar="K",
                        help="add the damaged robot without adaptation on the corrected "
                             "repertoire (K re-runs per elite)")  # fmt: skip
    args = parser.parse_args()
    global ROBOT
    ROBOT = load_robot(args.robot)
    if args.make_fixture is not None:  # the paper run's state after 99 of its shared trials
        build_repertoire(args.make_fixture, 100, 400, max_trials=99)
        print(f"fixture written to {args.make_fixture}/checkpoint.json")
        return
    args.out.mkdir(parents=True, exist_ok=True)
    fixture = ROOT / "tests" / "nav" / "fixtures" / "repertoire"
    if args.quick or args.fixture:
        rep = load_repertoire(fixture)
    else:
        rep = cached_repertoire(args.out, args.repertoire_seed)
    distances = (0.3, 1.0) if args.extended else (0.4, 0.8)
    targets = make_targets(5 if args.quick else args.targets, args.seed, distances)
    gains = tuple(float(v) for v in args.damage.split(","))
    damage = Damage(gains, args.friction)  # type: ignore[arg-type]
    print(f"robot {ROBOT.name}; repertoire: {len(rep)} elites ({rep.source}), "
          f"longest step {rep.max_step:.3f} m")
    print(f"damage: {damage.describe()}; {len(targets)} targets {distances[0]}-{distances[1]} m; "
          f"tolerance {TOLERANCE} m; "
          f"budget {MAX_STEPS} steps of {rep.duration:g} s")  # fmt: skip
    if args.corrected < 0:
        parser.error(f"--corrected must be >= 1 re-runs per elite, got {args.corrected}")
    rows = [run_row("intact", rep, targets, Damage(), adapt=True)]
    if not args.intact_only:
        rows += [
            run_row("damaged, no adaptation", rep, targets, damage, adapt=False),
            run_row("damaged, GP adaptation", rep, targets, damage, adapt=True),
        ]
    if args.extended:
        rows.append(run_row("intact, whole margin (before)", rep, targets, Damage(), adapt=True,
                            planner=PlannerSettings(edge_from_target=False)))  # fmt: skip
    if args.corrected:
        fixed = corrected_repertoire(rep, args.corrected, args.out, args.repertoire_seed)
        rows.append(run_row("damaged, no adapt., corrected", fixed, targets, damage, adapt=False))
    graph = graph_episode(targets[0], args.out) if args.graph else None
    n = len(targets)
    print()
    print(f"{'row':<26} {'success':>9} {'mean steps':>11} {'lower bound':>12} "
          f"{'mean err m':>11} {'median err m':>13} {'wall s':>8}  goal")  # fmt: skip
    goals = {"intact": ">= 95 %" if args.extended else ">= 90 %", "damaged, no adaptation": "",
             "damaged, GP adaptation": ">= 80 %", "intact, whole margin (before)": "",
             "damaged, no adapt., corrected": "> damaged, no adaptation"}  # fmt: skip
    for r in rows:
        print(
            f"{r.name:<26} {100 * r.reached / n:>8.0f}% {np.mean(r.steps):>11.2f} "
            f"{np.mean(r.lower_bounds):>12.2f} {np.nanmean(r.errors):>11.3f} "
            f"{np.nanmedian(r.errors):>13.3f} {r.wall:>8.0f}  {goals[r.name]}"
        )
    if not args.intact_only:
        gain = rows[2].reached - rows[1].reached
        print(f"adaptation gain on the damaged robot: {gain:+d} of {n} targets "
              f"({100 * gain / n:+.0f} points)")  # fmt: skip
    if graph is not None:
        status, steps, error = graph
        print(f"through the graph (fixture repertoire, target 0): status "
              f"{NavStatus(status).name}, {steps} steps, final error {error:.3f} m")  # fmt: skip
        fix = load_repertoire(fixture)
        same = run_row("ROS-free, fixture, target 0", fix, targets[:1], Damage(), adapt=True)
        print(f"ROS-free path, same repertoire and target: "
              f"{'REACHED' if same.reached else 'not reached'}, {same.steps[0]} steps, "
              f"final error {same.errors[0]:.3f} m")  # fmt: skip


if __name__ == "__main__":
    main()
