"""The `demo` / `graph` supervisor through real processes: nothing outlives it, Ctrl-C is honest,
logs of every run are kept, bad flags are refused before anything starts."""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import psutil
import pytest
from harness import cut_in_flight, resolve_executable, ros_environment, wait_until

from tensegrity_bringup.graph import DOMAIN_LOCK_DIR

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

NODES = ("sim_lab", "motor_driver", "qtm_bridge", "behavior_descriptor", "trial_recorder")
SMALL = ["--n-shared", "2", "--n-arm", "2", "--duration", "2", "--cooldown", "0.5",
         "--no-live-view"]  # fmt: skip


class Demo:
    """`demo` started as a user would (its own session, output captured)."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        exe = resolve_executable("tensegrity_bringup", "demo")
        self.process = subprocess.Popen(
            [str(exe), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for raw in iter(self.process.stdout.readline, b""):
            self.output.append(raw.decode(errors="replace"))

    def text(self) -> str:
        return "".join(self.output)

    def graph_pids(self) -> set[int]:
        try:
            return {c.pid for c in psutil.Process(self.process.pid).children(recursive=True)}
        except psutil.NoSuchProcess:
            return set()

    def kill_all(self) -> None:
        pids = self.graph_pids()
        for pid in [self.process.pid, *pids]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.process.wait(10)
        self._reader.join(5)


def alive(pids: set[int]) -> set[int]:
    out = set()
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.add(pid)
        except psutil.NoSuchProcess:
            pass
    return out


def domain_locked(domain: int) -> bool:
    with (DOMAIN_LOCK_DIR / f"{domain}.lock").open("w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
        return False


def demo_env() -> dict[str, str]:
    env = ros_environment(0)
    env.pop("ROS_DOMAIN_ID")  # demo reserves its own domain (file lock), as for a user
    return env


def test_sigkill_orphans_nothing_resume_keeps_logs_ctrl_c_exits_130_with_the_hint(tmp_path):
    results = tmp_path / "results"
    args = [*SMALL, "--results", str(results), "--experiment-id", "crash-1"]
    first = Demo(args, demo_env())
    try:
        assert wait_until(lambda: "[1/" in first.text(), 150.0), first.text()
        domain = int(re.search(r"ROS_DOMAIN_ID=(\d+)", first.text()).group(1))
        pids = first.graph_pids()
        names = {psutil.Process(p).name() for p in pids}
        assert len(pids) >= len(NODES) + 1, names  # every node + the lab's dbus-daemon
        assert "dbus-daemon" in names
        t_kill = time.monotonic()
        os.kill(first.process.pid, signal.SIGKILL)
        assert wait_until(lambda: not alive(pids), 2.0), {
            p: psutil.Process(p).name() for p in alive(pids)
        }
        gone = time.monotonic() - t_kill
        print(f"SIGKILL of demo: the last of {len(pids)} graph processes gone after {gone:.2f} s")
        assert wait_until(lambda: not domain_locked(domain), 2.0)
    finally:
        first.kill_all()
    logs = results / "crash-1" / "logs"
    first_logs = {n: (logs / f"{n}.log").read_text() for n in (*NODES, "map_elites")}
    assert all("===== run " in text for text in first_logs.values())

    # Resume the crashed experiment, then Ctrl-C it.
    second = Demo(args, demo_env())
    try:
        assert wait_until(lambda: "[2/" in second.text() or "[3/" in second.text(), 150.0), (
            second.text()
        )
        pids = second.graph_pids()
        second.process.send_signal(signal.SIGINT)
        code = second.process.wait(150)
        second._reader.join(5)
    finally:
        second.kill_all()
    out = second.text()
    assert code == 130, out
    match = re.search(
        r"interrupted after (\d+) of 6 trials; resume with --experiment-id crash-1", out
    )
    assert match, out[-3000:]
    assert int(match.group(1)) >= 1
    assert "demo: done" not in out and "Table I" not in out
    assert not alive(pids)
    for name, before in first_logs.items():
        text = (logs / f"{name}.log").read_text()
        assert text.startswith(before), name  # the crashed run's log is still there, whole
        assert text.count("===== run ") == 2, name
    driver_log = (logs / "motor_driver.log").read_text()
    assert "all struts commanded to 0 and acknowledged" in driver_log.split("===== run ")[-1]


def test_sigterm_exits_143(tmp_path):
    demo = Demo([*SMALL, "--results", str(tmp_path), "--experiment-id", "term-1"], demo_env())
    try:
        assert wait_until(lambda: "demo: experiment term-1" in demo.text(), 30.0), demo.text()
        assert wait_until(lambda: len(demo.graph_pids()) > len(NODES), 30.0)
        time.sleep(3.0)  # mid start-up
        pids = demo.graph_pids()
        demo.process.send_signal(signal.SIGTERM)
        code = demo.process.wait(150)
    finally:
        demo.kill_all()
    assert code == 143, demo.text()
    assert "resume with --experiment-id term-1" in demo.text()
    assert not alive(pids)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--duration", "0"], "--duration must be in (0, 120] s"),
        (["--duration", "nan"], "--duration must be finite"),
        (["--rtf", "-1"], "--rtf must be >= 0"),
        (["--cooldown", "-0.5"], "--cooldown must be >= 0"),
        (["--seed", "-3"], "--seed must be >= 0"),
        (["--n-arm", "0"], "budget must be a positive integer"),
        (["--durations", "5,-1"], "durations must be seconds"),
        (["--experiment-id", "../escape"], "--experiment-id must be a plain name"),
        (["--experiment-id", "a/b"], "--experiment-id must be a plain name"),
        (["--experiment-id", ".."], "--experiment-id must be a plain name"),
        (["--live-view-port", "70000"], "port must be in 1..65535"),
        (["--emitter", "evolve"], "unknown emitter 'evolve'; valid emitters: ['bop_elites'"),
        (["--emitter-options", "[1]"], "expected a JSON object"),
        (["--emitter-options", "{sigma"], "not JSON"),
        (["--emitter-options", '{"sigma": -1}'], "--emitter gaussian: gaussian emitter: sigma"),
        (["--emitter", "iso_line", "--emitter-options", '{"pace": 2}'], "bad options ['pace']"),
        (["--reeval-k", "0"], "--reeval-k must be >= 1 re-runs per elite"),
        (["--reeval-budget", "10"], "--reeval-budget 10 needs --reeval-k K"),
        (["--reeval-k", "3", "--reeval-budget", "2"], "cannot re-run one elite reeval_k = 3"),
        (["--reeval-k", "2", "--reeval-budget", "20", "--max-trials", "60"],
         "reeval_budget 20 is larger than what is left of max_trials 60"),
        (["--archive", "deep_grid", "--emitter", "curiosity"],
         "archive 'deep_grid' cannot be used with emitter 'curiosity'"),
        (["--archive", "adaptive", "--archive-options", '{"depth": 3}'], "bad options ['depth']"),
    ],
)
def test_bad_flags_are_refused_before_anything_starts(tmp_path, flags, message):
    results = tmp_path / "results"
    exe = resolve_executable("tensegrity_bringup", "demo")
    t0 = time.monotonic()
    done = subprocess.run(  # noqa: PLW1510
        [str(exe), "--results", str(results), *flags],
        capture_output=True,
        text=True,
        env=demo_env(),
        timeout=60,
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    assert time.monotonic() - t0 < 15.0  # argparse only: no node start-up (that takes 10 s+)
    assert not results.exists() and not (tmp_path / "escape").exists()


def test_a_node_that_exits_shows_its_last_lines_and_the_graph_stops(tmp_path):
    from harness import reserve_domain_id

    exe = resolve_executable("tensegrity_bringup", "graph")
    with reserve_domain_id() as domain:
        done = subprocess.run(  # noqa: PLW1510
            [
                str(exe),
                "--only",
                "sim_lab,motor_driver",
                "-p",
                "sim_lab.real_time_factor:=-1.0",
                "--log-dir",
                str(tmp_path / "logs"),
            ],
            capture_output=True,
            text=True,
            env=ros_environment(domain),
            timeout=120,
        )
    assert done.returncode != 0
    assert "[graph] sim_lab exited with code" in done.stdout, done.stdout
    assert "real_time_factor must be >= 0" in done.stdout, done.stdout
    assert "===== run " in (tmp_path / "logs" / "sim_lab.log").read_text()


def test_graph_refuses_unknown_nodes_and_missing_files_before_starting(tmp_path):
    exe = resolve_executable("tensegrity_bringup", "graph")
    for flags, message in [
        (["-p", "nosuch.x:=1"], "-p for node(s) not in the graph: ['nosuch']"),
        (["--params-file", str(tmp_path / "missing.yaml")], "params file not found"),
        (["--graph", str(tmp_path / "missing.yaml")], "graph file not found"),
        (["--only", "nosuch"], "--only names not in the graph"),
    ]:
        done = subprocess.run(  # noqa: PLW1510
            [str(exe), *flags], capture_output=True, text=True, env=ros_environment(0), timeout=60
        )
        assert done.returncode == 2, (flags, done.stderr)
        assert message in done.stderr, (flags, done.stderr)


def test_a_path_like_experiment_id_makes_no_folder_anywhere(tmp_path: Path):
    results = tmp_path / "r"
    exe = resolve_executable("tensegrity_bringup", "demo")
    done = subprocess.run(  # noqa: PLW1510
        [str(exe), "--results", str(results), "--experiment-id", "../../x"],
        capture_output=True,
        text=True,
        env=demo_env(),
        timeout=60,
    )
    assert done.returncode == 2
    assert not any(tmp_path.rglob("x"))


def test_default_flags_parse() -> None:
    """`make demo` with no flags: every default passes its own validation (argparse runs string
    defaults through ``type``), a new experiment id is made later, the paper's emitter is used."""
    from tensegrity_bringup.demo import parse_args

    args = parse_args(["--no-live-view"])
    assert args.experiment_id == "" and args.protocol == "paper" and args.emitter == "gaussian"
    assert args.emitter_options == {}


def test_archive_scope_needs_a_fleet(capsys: pytest.CaptureFixture[str]) -> None:
    """`--archive-scope per_robot` is a fleet's choice: refused with one robot, taken with two."""
    from tensegrity_bringup.demo import parse_args

    with pytest.raises(SystemExit) as exit_:
        parse_args(["--no-live-view", "--archive-scope", "per_robot"])
    assert exit_.value.code == 2
    assert "--archive-scope per_robot: needs a fleet" in capsys.readouterr().err
    args = parse_args(["--no-live-view", "--robots", "2", "--archive-scope", "per_robot"])
    assert args.archive_scope == "per_robot"
    assert parse_args(["--no-live-view"]).archive_scope == "shared"


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--reeval-k", "0"], "--reeval-k must be >= 1 re-runs per elite"),
        (["--reeval-k", "3", "--reeval-budget", "2"], "cannot re-run one elite reeval_k = 3"),
        (["--reeval-k", "2", "--reeval-budget", "20", "--max-trials", "60"],
         "reeval_budget 20 is larger than what is left of max_trials 60"),
    ],
)
def test_a_fleet_refuses_bad_reevaluation_input_as_one_robot(
    capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    """`--robots 2`: the re-evaluation's bad input is the same error as one robot's, at parse
    time (before anything starts); good input is taken."""
    from tensegrity_bringup.demo import parse_args

    for robots in ("1", "2"):
        with pytest.raises(SystemExit) as exit_:
            parse_args(["--no-live-view", "--robots", robots, *flags])
        assert exit_.value.code == 2
        assert message in capsys.readouterr().err
    args = parse_args(["--no-live-view", "--robots", "2", "--reeval-k", "2", "--reeval-budget", "8"])
    assert (args.robots, args.reeval_k, args.reeval_budget) == (2, 2, 8)


@pytest.mark.timeout(900)
def test_a_killed_fleet_run_resumes_with_every_slot_once(tmp_path: Path) -> None:
    """demo --robots 2 SIGKILLed mid-run (trials in flight, unrecorded), then run again: the
    resumed fleet records those trials aborted, retries their slots and ends every slot once."""
    import json

    results = tmp_path / "results"
    args = [*SMALL, "--robots", "2", "--n-arm", "3", "--results", str(results),
            "--experiment-id", "fleet-cut"]  # fmt: skip
    folder = results / "fleet-cut"
    first = Demo(args, demo_env())
    try:
        trials, in_flight = folder / "trials.jsonl", folder / "in_flight.json"

        def cut_now() -> bool:  # 2 or more trials recorded and one running
            return (trials.exists() and in_flight.exists()
                    and len(trials.read_text().splitlines()) >= 2
                    and bool(json.loads(in_flight.read_text() or "[]")))  # fmt: skip

        assert wait_until(cut_now, 200.0, 0.05), first.text()[-3000:]
        os.kill(first.process.pid, signal.SIGKILL)  # the planner with it: no trial told
        first.process.wait(10)
    finally:
        first.kill_all()
    before = (folder / "trials.jsonl").read_text().splitlines()
    cut = {x["spec"]["trial_id"]: x for x in cut_in_flight(folder)}
    assert cut, "no trial was in flight when the planner was killed"

    second = Demo(args, demo_env())
    try:
        code = second.process.wait(600)
        second._reader.join(5)
    finally:
        second.kill_all()
    out = second.text()
    assert code == 0, out[-4000:]
    assert "resumed at" in out, out[-4000:]
    assert "Experiment complete (8 of 8 budget slots)" in out, out[-4000:]
    after = (folder / "trials.jsonl").read_text().splitlines()
    assert after[:len(before)] == before, (before, after)  # nothing recorded so far changed
    records = [json.loads(x) for x in after]
    assert sorted(r["trial_id"] for r in records) == list(range(len(records)))  # none twice
    assert sorted(r["slot"] for r in records if r["status"] in (0, 1)) == list(range(8))
    for trial_id, item in cut.items():
        (told,) = [r for r in records if r["trial_id"] == trial_id]
        assert (told["status"], told["robot"]) == (4, item["robot"])  # aborted, its robot
        assert told["status_detail"].startswith("planner interrupted (resumed)")
        assert [r for r in records if r["slot"] == told["slot"] and r["status"] in (0, 1)]
