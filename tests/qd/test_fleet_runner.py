"""FleetRunner with scripted fake labs, no ROS: N robots at once, a robot lost mid-run, refusals."""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from qd.test_runner import FakeLab, config

from tensegrity_qd.core import STATUS_ABORTED, STATUS_OK, STATUS_SKIPPED, TrialSpec
from tensegrity_qd.core.schedulers.fleet import records_by_robot
from tensegrity_qd.io import ConfigurationError, load_scheduler
from tensegrity_qd.lab import DriveResult, ExperimentRunner, FleetRunner, LabStopped

DONE = (STATUS_OK, STATUS_SKIPPED)


class SlowLab(FakeLab):
    """A fake lab whose drive takes some wall time (so the robots' trials overlap)."""

    lock = threading.Lock()
    running = 0
    overlap = 0  # most drives running at once, over every SlowLab
    together: threading.Barrier | None = None  # first drives wait here for each other
    met = False  # every robot's first drive was in flight at once

    def __init__(self, wall: float = 0.01, die_at_drive: int = -1, **kw: Any) -> None:
        super().__init__(**kw)
        self.wall, self.die_at_drive, self.drives = wall, die_at_drive, 0

    def drive(self, spec: TrialSpec) -> DriveResult:
        self.drives += 1
        if self.drives == self.die_at_drive:
            raise LabStopped("driver: no /motors/state for 5.0 s (while waiting for the drive result)")
        with SlowLab.lock:
            SlowLab.running += 1
            SlowLab.overlap = max(SlowLab.overlap, SlowLab.running)
        if self.drives == 1 and SlowLab.together is not None:
            try:  # one robot at a time would never get past this
                SlowLab.together.wait(timeout=30)
                SlowLab.met = True
            except threading.BrokenBarrierError:
                SlowLab.met = False
        time.sleep(self.wall)
        with SlowLab.lock:
            SlowLab.running -= 1
        return super().drive(spec)


def check_every_slot_once(runner: FleetRunner, folder: Path) -> list[dict[str, Any]]:
    """Nothing lost, nothing counted twice: checkpoint, trials.jsonl and the slots agree."""
    exp = runner.experiment
    records = exp.records
    assert exp.done
    assert sorted(r.trial_id for r in records) == list(range(len(records)))
    assert sorted(r.slot for r in records if r.status in DONE) == list(range(exp.total_slots))
    lines = [json.loads(x) for x in (folder / "trials.jsonl").read_text().splitlines()]
    assert [x["trial_id"] for x in lines] == [r.trial_id for r in records]
    saved = load_scheduler(folder / "checkpoint.json")
    assert [r.to_dict() for r in saved.records] == [r.to_dict() for r in records]
    return lines


def test_two_robots_share_one_experiment(tmp_path: Path) -> None:
    SlowLab.overlap, SlowLab.together = 0, threading.Barrier(2)
    labs = {"robot_1": SlowLab(), "robot_2": SlowLab()}
    cfg = config(n_shared=4, n_arm=8, threshold=0)
    runner = FleetRunner(labs, cfg, tmp_path, "exp", report=False)
    try:
        assert runner.run()
    finally:
        SlowLab.together = None
    lines = check_every_slot_once(runner, tmp_path / "exp")
    assert {x["robot"] for x in lines} == {"robot_1", "robot_2"}
    assert SlowLab.met and SlowLab.overlap == 2  # both robots' trials were in flight at once
    for robot, records in records_by_robot(runner.experiment.records).items():
        arms = Counter(r.arm for r in records if r.arm != "shared")
        assert abs(arms["map_elites"] - arms["random"]) <= 1, (robot, arms)
        opened = [c[1] for c in labs[robot].calls if c[0] == "open"]
        assert len(opened) == len(records)  # each robot opened its own trials' bags ...
        assert all(meta["robot"] == robot for _, _, meta in opened)  # ... naming it
    config_json = json.loads((tmp_path / "exp" / "config.json").read_text())
    assert config_json["planner"]["robots"] == ["robot_1", "robot_2"]


def test_a_lost_robot_trial_is_aborted_and_retried(tmp_path: Path) -> None:
    labs = {"robot_1": SlowLab(), "robot_2": SlowLab(die_at_drive=3), "robot_3": SlowLab()}
    runner = FleetRunner(labs, config(n_shared=6, n_arm=9, threshold=0), tmp_path, "exp",
                         report=False)  # fmt: skip
    assert runner.run()
    lines = check_every_slot_once(runner, tmp_path / "exp")
    (aborted,) = [x for x in lines if x["status"] == STATUS_ABORTED]
    assert aborted["robot"] == "robot_2"
    assert aborted["status_detail"].startswith("robot robot_2 lost: driver: no /motors/state")
    retry = [x for x in lines if x["slot"] == aborted["slot"] and x["status"] == STATUS_OK]
    assert len(retry) == 1 and retry[0]["robot"] != "robot_2" and retry[0]["attempt"] == 1
    assert retry[0]["parameters"] == aborted["parameters"]
    assert [x["trial_id"] for x in lines if x["robot"] == "robot_2"][-1] == aborted["trial_id"]
    closes = [c[1] for c in labs["robot_2"].calls if c[0] == "close"]
    assert closes[-1][:2] == (aborted["trial_id"], STATUS_ABORTED)  # its bag says so


def test_every_robot_lost_stops_the_run(tmp_path: Path) -> None:
    labs = {"robot_1": SlowLab(die_at_drive=2), "robot_2": SlowLab(die_at_drive=2)}
    runner = FleetRunner(labs, config(n_shared=6, n_arm=9, threshold=0), tmp_path, "exp",
                         report=False)  # fmt: skip
    assert not runner.run()
    assert runner.stop_cause.startswith("every robot was lost: robot_1: driver")
    aborted = [r for r in runner.experiment.records if r.status == STATUS_ABORTED]
    assert {r.robot for r in aborted} == {"robot_1", "robot_2"}


def test_fleet_refusals(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="archive_scope must be one of"):
        FleetRunner({"a": FakeLab()}, config(reeval_k=2), tmp_path, "r", archive_scope="each")
    assert not (tmp_path / "r").exists()  # refused before the folder is made
    runner = FleetRunner({"a": FakeLab(), "b": FakeLab()}, config(n_shared=2, n_arm=1), tmp_path,
                         "exp", report=False)  # fmt: skip
    runner.run()
    with pytest.raises(ConfigurationError, match=r"run by a fleet \(robots a, b\): resume it "):
        ExperimentRunner(FakeLab(), config(), tmp_path, "exp")


class KilledPlanner(BaseException):
    """The planner process dies in the middle of a drive (nothing of it runs after)."""


class DyingLab(SlowLab):
    """A lab whose planner is killed during drive ``die_at`` (the trial stays in flight)."""

    def __init__(self, die_at: int, **kw: Any) -> None:
        super().__init__(**kw)
        self.die_at = die_at

    def drive(self, spec: TrialSpec) -> DriveResult:
        if self.drives + 1 == self.die_at:
            self.drives += 1
            raise KilledPlanner(spec.trial_id)
        return super().drive(spec)


def test_a_cut_fleet_run_resumes_with_nothing_lost_or_counted_twice(tmp_path: Path) -> None:
    """The planner killed mid-trial (robot_2's trial in flight, robot_1's aborted by the stop):
    the resumed run records the one in flight aborted, retries both slots, ends every slot once."""
    cfg = config(n_shared=4, n_arm=8, threshold=0)
    labs = {"robot_1": SlowLab(), "robot_2": DyingLab(die_at=3)}
    killed = threading.Event()

    def excepthook(args: threading.ExceptHookArgs) -> None:
        assert args.exc_type is KilledPlanner
        killed.set()

    hook, threading.excepthook = threading.excepthook, excepthook
    try:
        first = FleetRunner(labs, cfg, tmp_path, "exp", report=False)
        assert not first.run(stopped=killed.is_set)
    finally:
        threading.excepthook = hook
    folder = tmp_path / "exp"
    in_flight = json.loads((folder / "in_flight.json").read_text())
    (cut,) = [x for x in in_flight if x["robot"] == "robot_2"]  # the killed one's, unrecorded
    cut_id = cut["spec"]["trial_id"]
    before = [json.loads(x) for x in (folder / "trials.jsonl").read_text().splitlines()]
    assert cut_id not in {x["trial_id"] for x in before}
    labs2 = {"robot_1": SlowLab(), "robot_2": SlowLab()}
    again = FleetRunner(labs2, cfg, tmp_path, "exp", report=False)
    assert again.run()
    lines = check_every_slot_once(again, folder)
    assert lines[:len(before)] == before  # nothing recorded so far changed
    (told,) = [x for x in lines if x["trial_id"] == cut_id]
    assert (told["status"], told["robot"]) == (STATUS_ABORTED, "robot_2")
    assert told["status_detail"].startswith("planner interrupted (resumed)")
    retried = [x for x in lines if x["slot"] == cut["spec"]["slot"] and x["status"] == STATUS_OK]
    assert len(retried) == 1 and retried[0]["attempt"] == cut["spec"]["attempt"] + 1
    assert json.loads((folder / "in_flight.json").read_text()) == []  # none left running


class ScheduledLab(SlowLab):
    """A fake simulated lab that takes a schedule of drive starts (deterministic mode)."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.schedules: list[float] = []

    def schedule_starts(self, rest: float) -> bool:
        self.schedules.append(rest)
        return True

    def start_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> Any:
        self.open_recording(spec, path, metadata)
        return lambda: None


class IdleLab(ScheduledLab):
    """A scheduled fake lab that logs what the planner says of its robot's starts (idle, pending)."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.gate: list[tuple[str, float | None]] = []  # ("idle", None) / ("pending", at)
        self.ends: list[float] = []  # lab time of every drive's end

    def drive(self, spec: TrialSpec) -> DriveResult:
        result = super().drive(spec)
        self.ends.append(result.motors_off)
        return result

    def starts_idle(self) -> None:
        self.gate.append(("idle", None))

    def starts_pending(self, at: float | None) -> None:
        self.gate.append(("pending", at))


def test_in_rounds_a_robot_waiting_for_the_others_is_idle_until_the_closer_resumes_it(
    tmp_path: Path,
) -> None:
    """One lab clock: the robot done first in a round must not hold the lab at its start (the
    other's drive would never end); the robot closing the round resumes it from its own next
    start (its motors-off + cooldown), where the lab holds anyway."""
    labs = {"robot_1": IdleLab(wall=0.001), "robot_2": IdleLab(wall=0.05)}
    runner = FleetRunner(labs, config(n_shared=4, n_arm=2, threshold=0, cooldown=1.5), tmp_path,
                         "exp", report=False, lab_schedule=True)  # fmt: skip
    assert runner.run()
    fast, slow = labs["robot_1"], labs["robot_2"]
    kinds = [k for k, _ in fast.gate]
    assert kinds and kinds == ["idle", "pending"] * (len(kinds) // 2), fast.gate  # never left idle
    resumes = [at for k, at in fast.gate if k == "pending"]
    assert resumes, fast.gate
    # each from the slow robot's next start: one of its drive ends + the cooldown
    slow_starts = {round(end + 1.5, 9) for end in slow.ends}
    assert all(at is not None and round(at, 9) in slow_starts for at in resumes), (resumes, slow.ends)
    assert runner.robots["robot_1"].idle == "" and runner.robots["robot_2"].idle == ""


class FirstStartLab(IdleLab):
    """An IdleLab that says when its robot's schedule starts (as the simulated lab does)."""

    def __init__(self, first: float, answer_after: float = 0.0, **kw: Any) -> None:
        super().__init__(**kw)
        self.first, self.answer_after = first, answer_after

    def schedule_begun(self, timeout: float = 10.0) -> dict[str, Any] | None:
        time.sleep(self.answer_after)  # the lab's answer takes its time
        return {"restored": False, "start": self.first}


@pytest.mark.parametrize("late", ["robot_1", "robot_2"])
def test_every_first_drive_waits_for_the_latest_first_start(late: str, tmp_path: Path) -> None:
    """Each robot's schedule begins when its message reaches the lab (wall-clock dependent): the
    robot whose answer completes the set names the latest first start for every robot, without
    going idle (its start holds the lab); the others wait idle, then resume from there."""
    firsts = {"robot_1": 1.0, "robot_2": 2.5}
    labs = {r: FirstStartLab(first, answer_after=0.3 if r == late else 0.0)
            for r, first in firsts.items()}  # fmt: skip
    runner = FleetRunner(labs, config(n_shared=2, n_arm=1, threshold=0, cooldown=1.5), tmp_path,
                         "exp", report=False, lab_schedule=True)  # fmt: skip
    assert runner.run()
    namer, waiter = labs[late], labs["robot_2" if late == "robot_1" else "robot_1"]
    assert namer.gate[0] == ("pending", 2.5), namer.gate  # never idle before its first drive
    assert waiter.gate[:2] == [("idle", None), ("pending", 2.5)], waiter.gate
    assert runner.first_start_named and runner.first_starts == firsts
    assert runner.robots["robot_1"].idle == "" and runner.robots["robot_2"].idle == ""


def test_each_robot_gets_its_schedule_of_drive_starts(tmp_path: Path) -> None:
    """Deterministic mode: every robot's lab is told the cooldown first and 0 at the end."""
    labs = {"robot_1": ScheduledLab(), "robot_2": ScheduledLab()}
    runner = FleetRunner(labs, config(n_shared=2, n_arm=2, threshold=0, cooldown=1.5), tmp_path,
                         "exp", report=False, lab_schedule=True)  # fmt: skip
    assert runner.run()
    for lab in labs.values():
        assert lab.schedules == [1.5, 0.0]
        assert any(c[0] == "drive" for c in lab.calls)


def test_an_idle_or_lost_robot_releases_its_schedule(tmp_path: Path) -> None:
    """One lab clock: a robot with no drive coming must not leave its scheduled start held."""
    labs = {"robot_1": ScheduledLab(), "robot_2": ScheduledLab(die_at_drive=2)}
    runner = FleetRunner(labs, config(n_shared=4, n_arm=3, threshold=0, cooldown=1.5), tmp_path,
                         "exp", report=False, lab_schedule=True)  # fmt: skip
    assert runner.run()
    assert labs["robot_2"].schedules == [1.5, 0.0]  # lost: released
    assert labs["robot_1"].schedules[0] == 1.5 and labs["robot_1"].schedules[-1] == 0.0


def fleet_records(folder: Path, walls: dict[str, float], lab_schedule: bool) -> list[dict[str, Any]]:
    """One fleet run on scheduled fake labs whose drives take ``walls`` wall s: its records."""
    labs = {robot: ScheduledLab(wall=wall) for robot, wall in walls.items()}
    runner = FleetRunner(labs, config(n_shared=4, n_arm=6, threshold=0, cooldown=1.5), folder,
                         "exp", report=False, lab_schedule=lab_schedule)  # fmt: skip
    assert runner.run()
    lines = check_every_slot_once(runner, folder / "exp")
    keys = ("trial_id", "slot", "robot", "arm", "parameters", "parent_trial_id", "dx", "dy")
    return [{k: x.get(k) for k in keys} for x in lines]


def test_deterministic_mode_gives_the_same_records_whatever_robot_finishes_first(
    tmp_path: Path,
) -> None:
    """On the lab's schedule a fleet runs in rounds: the same slots, robots, parents and records
    whichever robot is the slow one in wall time; told as they come (no schedule) they differ."""
    slow_first = {"robot_1": 0.03, "robot_2": 0.001}
    slow_second = {"robot_1": 0.001, "robot_2": 0.03}
    a = fleet_records(tmp_path / "a", slow_first, lab_schedule=True)
    b = fleet_records(tmp_path / "b", slow_second, lab_schedule=True)
    assert a == b
    assert {x["robot"] for x in a} == {"robot_1", "robot_2"}
    rounds = [{x["robot"] for x in a[i : i + 2]} for i in range(0, len(a), 2)]
    assert rounds == [{"robot_1", "robot_2"}] * (len(a) // 2)  # one trial each a round
    assert all(a[i]["slot"] < a[i + 1]["slot"] for i in range(0, len(a), 2))  # in slot order
    assert any(x["parent_trial_id"] is not None for x in a)  # emitter slots: parents drawn
    c = fleet_records(tmp_path / "c", slow_first, lab_schedule=False)
    d = fleet_records(tmp_path / "d", slow_second, lab_schedule=False)
    assert [x["robot"] for x in c] != [x["robot"] for x in d]  # the control: wall order decides


def fleet_events(folder: Path) -> list[tuple[str, str]]:
    """robots.jsonl as (event, robot)."""
    lines = [json.loads(x) for x in (folder / "robots.jsonl").read_text().splitlines()]
    return [(x["event"], x["robot"]) for x in lines]


def test_a_robot_absent_at_the_start_joins_when_it_is_up(tmp_path: Path) -> None:
    """allow_join: robot_2 is not up at the start, joins once its pre-flight passes."""
    labs = {"robot_1": SlowLab(wall=0.03), "robot_2": SlowLab(wall=0.03)}
    runner: FleetRunner
    polls: list[int] = []

    def joinable(robot: str) -> str:
        polls.append(len(runner.experiment.records))
        return "" if len(runner.experiment.records) >= 4 else "driver: no /motors/drive server"

    runner = FleetRunner(labs, config(n_shared=4, n_arm=8, threshold=0), tmp_path, "exp",
                         report=False, joinable=joinable, join_period=0.01)  # fmt: skip
    assert runner.run(absent={"robot_2": "did not come up: no /motors/drive action server"})
    lines = check_every_slot_once(runner, tmp_path / "exp")
    assert polls and polls[-1] >= 4 and polls[0] < 4  # polled while absent, joined when up
    first = min(x["trial_id"] for x in lines if x["robot"] == "robot_2")
    assert first >= 4 and [x["robot"] for x in lines[:4]] == ["robot_1"] * 4
    assert sum(x["robot"] == "robot_2" for x in lines) >= 3  # it took its share after joining
    assert fleet_events(tmp_path / "exp") == [("up", "robot_1"), ("absent", "robot_2"),
                                              ("joined", "robot_2")]  # fmt: skip
    joined = json.loads((tmp_path / "exp" / "robots.jsonl").read_text().splitlines()[-1])
    assert joined["records"] >= 4 and joined["cause"] == ""


def test_a_lost_robot_rejoins_when_it_is_up_again(tmp_path: Path) -> None:
    """A robot lost mid-trial (its driver restarted) joins again: nothing lost or told twice."""
    labs = {"robot_1": SlowLab(wall=0.03), "robot_2": SlowLab(wall=0.03, die_at_drive=2)}
    runner = FleetRunner(labs, config(n_shared=4, n_arm=8, threshold=0), tmp_path, "exp",
                         report=False, joinable=lambda robot: "", join_period=0.01)  # fmt: skip
    assert runner.run()
    lines = check_every_slot_once(runner, tmp_path / "exp")
    (aborted,) = [x for x in lines if x["status"] == STATUS_ABORTED]
    assert aborted["robot"] == "robot_2"
    assert aborted["status_detail"].startswith("robot robot_2 lost: driver: no /motors/state")
    assert len([x for x in lines if x["slot"] == aborted["slot"] and x["status"] in DONE]) == 1
    later = [x for x in lines if x["robot"] == "robot_2" and x["trial_id"] > aborted["trial_id"]]
    assert later and all(x["status"] in DONE for x in later)  # it ran trials again
    assert fleet_events(tmp_path / "exp") == [("up", "robot_1"), ("up", "robot_2"),
                                              ("lost", "robot_2"), ("joined", "robot_2")]  # fmt: skip


def test_without_joining_a_lost_robot_stays_out(tmp_path: Path) -> None:
    labs = {"robot_1": SlowLab(wall=0.03), "robot_2": SlowLab(wall=0.03, die_at_drive=2)}
    runner = FleetRunner(labs, config(n_shared=4, n_arm=8, threshold=0), tmp_path, "exp",
                         report=False)  # fmt: skip
    assert runner.run()
    lines = check_every_slot_once(runner, tmp_path / "exp")
    (aborted,) = [x for x in lines if x["status"] == STATUS_ABORTED]
    assert not [x for x in lines if x["robot"] == "robot_2" and x["trial_id"] > aborted["trial_id"]]
    assert fleet_events(tmp_path / "exp") == [("up", "robot_1"), ("up", "robot_2"),
                                              ("lost", "robot_2")]  # fmt: skip


def test_no_robot_back_within_join_timeout_stops_the_run(tmp_path: Path) -> None:
    labs = {"robot_1": SlowLab(die_at_drive=2), "robot_2": SlowLab(die_at_drive=2)}
    runner = FleetRunner(labs, config(n_shared=6, n_arm=9, threshold=0), tmp_path, "exp",
                         report=False, joinable=lambda robot: "driver: gone", join_period=0.01,
                         join_timeout=0.3)  # fmt: skip
    started = time.monotonic()
    assert not runner.run()
    assert time.monotonic() - started >= 0.3  # it waited for a robot to come back
    assert runner.stop_cause.startswith("every robot was lost: robot_1: driver")


def test_per_robot_archives_in_the_runner(tmp_path: Path) -> None:
    labs = {"robot_1": SlowLab(), "robot_2": SlowLab()}
    runner = FleetRunner(labs, config(n_shared=4, n_arm=8, threshold=0), tmp_path, "exp",
                         report=False, archive_scope="per_robot",
                         extra={"archive_scope": "per_robot"})  # fmt: skip
    assert runner.run()
    check_every_slot_once(runner, tmp_path / "exp")
    d = runner.dispatcher
    for robot, records in records_by_robot(runner.experiment.records).items():
        ok = {r.trial_id for r in records if r.status == STATUS_OK}
        kept = {e.trial_id for e in d.robot_archives(robot)["random"].elites()}
        assert kept and kept <= ok  # its archive holds its own trials only
        own = {tuple(r.parameters) for r in records if r.status == STATUS_OK}
        walk, _ = runner.robots[robot].repertoire_so_far()  # re-centring: its own elites
        assert walk and set(walk) <= own, robot
    with pytest.raises(ConfigurationError, match="archive_scope must be one of"):
        FleetRunner(labs, config(), tmp_path, "exp2", archive_scope="pooled")
    assert not (tmp_path / "exp2").exists()  # refused before the folder is made


@pytest.mark.parametrize("lab_schedule", [False, True])
def test_a_lost_robot_rejoins_in_rounds_too(tmp_path: Path, lab_schedule: bool) -> None:
    """Deterministic mode runs in rounds: a robot lost mid-round and back is not awaited for the
    trial it lost (told ABORTED at once); it takes its spec from a later round."""
    # robot_1 slow: robot_2 is back while the round it was lost in is still open
    labs = {"robot_1": ScheduledLab(wall=0.3), "robot_2": ScheduledLab(wall=0.01, die_at_drive=2)}
    runner = FleetRunner(labs, config(n_shared=4, n_arm=6, threshold=0, cooldown=1.5), tmp_path,
                         "exp", report=False, lab_schedule=lab_schedule, joinable=lambda r: "",
                         join_period=0.01)  # fmt: skip
    result: list[bool] = []
    worker = threading.Thread(target=lambda: result.append(runner.run()), daemon=True)
    worker.start()
    worker.join(60)
    assert result == [True], "the run did not end (a round waiting for the rejoined robot?)"
    lines = check_every_slot_once(runner, tmp_path / "exp")
    (aborted,) = [x for x in lines if x["status"] == STATUS_ABORTED]
    assert [x for x in lines if x["robot"] == "robot_2" and x["trial_id"] > aborted["trial_id"]]
    assert fleet_events(tmp_path / "exp")[-1] == ("joined", "robot_2")
