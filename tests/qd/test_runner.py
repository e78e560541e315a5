"""ExperimentRunner with a scripted fake lab, no ROS: statuses, retries, skips, cooldown, resume."""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from mocap_bridge.cdr import RigidBodyArrayEncoder
from tensegrity_qd.core import (
    STATUS_ABORTED,
    STATUS_DRIVER_FAULT,
    STATUS_OK,
    STATUS_SIM_FAULT,
    STATUS_SKIPPED,
    STATUS_TRACKING_LOST,
    ExperimentConfig,
    RepeatabilityConfig,
    Scheduler,
    TrialSpec,
)
from tensegrity_qd.io import ConfigurationError, bag_io, load_scheduler
from tensegrity_qd.lab import DriveResult, DriveStatus, ExperimentRunner, LabStopped, Measurement


class Crash(BaseException):
    """The planner process dies here (nothing in the runner may catch it)."""


def behavior_of(p: tuple[int, int, int]) -> tuple[float, float, float]:
    """A toy robot: the behavior depends on p only (so a resumed run can be compared)."""
    f1, f2, f3 = p
    return ((f1 - f2) / 255 * 0.3, (f3 - 128) / 128 * 0.25,
            ((f1 * 7 + f2 * 3 + f3) % 360 - 180) / 180 * math.pi * 0.9)  # fmt: skip


@dataclass
class FakeLab:
    """Scripted lab: ``script[trial_id]`` in {rejected, canceled, fault, lost, sim, stop}."""

    script: dict[int, str] = field(default_factory=dict)
    crash_at: int = -1  # index of the port call that crashes
    clock: float = 100.0
    calls: list[tuple[str, Any]] = field(default_factory=list)
    at: list[float] = field(default_factory=list)  # the lab clock at each call
    trial: int = -1
    lose_slot: int = -1  # first attempt of this slot: tracking lost
    lost_now: bool = False
    latency: float = 0.0  # lab s each OPEN, CLOSE, measure and faults call takes

    def _call(self, name: str, arg: Any = None) -> None:
        if len(self.calls) == self.crash_at:
            raise Crash(name)
        self.calls.append((name, arg))
        self.at.append(self.clock)
        if name in ("open", "close", "measure", "faults"):
            self.clock += self.latency

    def now(self) -> float:
        return self.clock

    def sleep(self, seconds: float) -> None:
        self._call("sleep", seconds)
        self.clock += seconds

    def open_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> None:
        self._call("open", (spec.trial_id, path.name, metadata))

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        self._call("close", (spec.trial_id, int(status)) + ((reason,) if reason else ()))

    def drive(self, spec: TrialSpec) -> DriveResult:
        self._call("drive", spec.trial_id)
        self.trial = spec.trial_id
        self.lost_now = spec.slot == self.lose_slot and spec.attempt == 0
        what = self.script.get(spec.trial_id, "")
        if what == "stop":
            raise LabStopped("descriptor: behavior_descriptor exited (code 1)")
        if what == "rejected":
            return DriveResult(DriveStatus.REJECTED)
        on = self.clock
        self.clock += spec.duration
        if what == "canceled":
            return DriveResult(DriveStatus.CANCELED, on, self.clock, "canceled by client")
        if what == "fault":
            return DriveResult(DriveStatus.DRIVER_FAULT, on, self.clock, "strut_2 link dropped")
        self.params = spec.parameters
        return DriveResult(DriveStatus.SUCCEEDED, on, self.clock)

    def measure(self, start: float, end: float) -> Measurement:
        self._call("measure", (start, end))
        dx, dy, dpsi = behavior_of(self.params)
        ok = self.script.get(self.trial) != "lost" and not self.lost_now
        return Measurement(ok, dx, dy, dpsi, 1.0 if ok else 0.4, 3001, start + 0.001, end - 0.001,
                           "" if ok else "tracking 40 % < 90 %", dropped_frames=7)  # fmt: skip

    def faults(self, start: float, end: float) -> list[str]:
        self._call("faults", (start, end))
        return ["mujoco unstable"] if self.script.get(self.trial) == "sim" else []


def config(**kw: Any) -> ExperimentConfig:
    base: dict[str, Any] = {"protocol": "paper", "n_shared": 3, "n_arm": 3, "seed": 11,
                            "threshold": 250, "duration": 2.0, "cooldown": 1.5, "max_retries": 1}  # fmt: skip
    return ExperimentConfig.from_mapping({**base, **kw})


def run(tmp: Path, lab: FakeLab, cfg: ExperimentConfig | RepeatabilityConfig | None = None,
        **kw: Any) -> ExperimentRunner:  # fmt: skip
    runner = ExperimentRunner(lab, cfg or config(), tmp, "exp", report=False, **kw)
    runner.run()
    return runner


def jsonl(tmp: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (tmp / "exp" / "trials.jsonl").read_text().splitlines()]


def essence(exp: Scheduler) -> list[tuple[Any, ...]]:
    """What a resume must reproduce: the final attempt of every slot, and the archives."""
    last = {r.slot: r for r in exp.records}
    return [(r.slot, r.parameters, r.status, r.dx, r.dy, r.dpsi, r.fitness, r.new_elite)
            for r in last.values()] + [
        (arm, [(e.bin, e.parameters, e.fitness) for e in a.elites()])
        for arm, a in exp.archives.items()]  # fmt: skip


def test_every_status_path_retries_skips_and_cooldown(tmp_path: Path) -> None:
    script = {0: "rejected", 2: "canceled", 4: "fault", 6: "lost", 8: "sim"}
    lab = FakeLab(script=script)
    runner = run(tmp_path, lab)
    exp = runner.experiment
    assert exp.done
    by_id = {r.trial_id: r for r in exp.records}
    skipped = [r for r in exp.records if r.status == STATUS_SKIPPED]
    assert skipped, "the threshold must skip some trials of this seed"
    robot = [r for r in exp.records if r.status != STATUS_SKIPPED]
    expected = {"rejected": (STATUS_DRIVER_FAULT, "drive goal rejected"),
                "canceled": (STATUS_ABORTED, "driver: canceled by client"),
                "fault": (STATUS_DRIVER_FAULT, "driver: strut_2 link dropped"),
                "lost": (STATUS_TRACKING_LOST, "tracking 40 % < 90 %"),
                "sim": (STATUS_SIM_FAULT, "simulated lab: mujoco unstable")}  # fmt: skip
    for tid, what in script.items():
        r = by_id[tid]
        if r.status == STATUS_SKIPPED:
            continue
        assert (r.status, r.status_detail) == expected[what], (tid, r)
        retry = by_id[tid + 1]
        assert retry.slot == r.slot and retry.parameters == r.parameters  # retried as is
        assert retry.attempt == r.attempt + 1
    assert all(r.status == STATUS_OK for r in robot if r.trial_id not in script)
    drives = [a for name, a in lab.calls if name == "drive"]
    assert drives == [r.trial_id for r in robot]  # skipped trials never drive
    sleeps = [a for name, a in lab.calls if name == "sleep"]
    # cooldown after every robot trial (in two parts around the next bag's OPEN; the last one
    # before run() returns), none after a skip
    assert sum(sleeps) == pytest.approx(1.5 * len(robot))
    opens = [a for name, a in lab.calls if name == "open"]
    assert [o[0] for o in opens] == [r.trial_id for r in exp.records]
    assert opens[0][1] == "trial_00000" and opens[0][2]["slot"] == "0"
    closes = [a for name, a in lab.calls if name == "close"]
    assert closes == [(r.trial_id, r.status) for r in exp.records]
    ok = next(r for r in robot if r.status == STATUS_OK)
    assert ok.first_frame == pytest.approx(ok.motors_on + 0.001)  # the frames the behavior used
    assert ok.dropped_frames == 7  # the descriptor's drop count reaches the record
    lost = by_id[6]
    assert lost.dx == behavior_of(lost.parameters)[0] and math.isnan(lost.fitness)
    assert jsonl(tmp_path) == [r.to_dict() for r in exp.records]
    saved = load_scheduler(tmp_path / "exp" / "checkpoint.json")
    assert saved.records == exp.records and saved.done


def test_resume_after_a_crash_at_every_step(tmp_path: Path) -> None:
    probe = FakeLab(lose_slot=3)
    reference = run(tmp_path / "ref", probe)
    n_calls = len(probe.calls)
    assert n_calls > 30
    assert [r.status for r in reference.experiment.records if r.slot == 3] == [
        STATUS_TRACKING_LOST, STATUS_OK]  # fmt: skip
    for k in range(n_calls):
        folder = tmp_path / f"crash{k}"
        with pytest.raises(Crash):
            run(folder, FakeLab(lose_slot=3, crash_at=k))
        resumed = run(folder, FakeLab(lose_slot=3))
        exp = resumed.experiment
        assert resumed.resumed and exp.done
        assert [r.trial_id for r in exp.records] == list(range(len(exp.records)))
        assert essence(exp) == essence(reference.experiment), f"crash at call {k}"
        aborted = [r for r in exp.records if r.status == STATUS_ABORTED]
        assert len(aborted) <= 1
        assert all(r.status_detail == "planner interrupted (resumed)" for r in aborted)
        assert jsonl(folder) == [r.to_dict() for r in exp.records]


@dataclass
class BagLab(FakeLab):
    """A lab whose recorder writes real bags and dies with the planner (bags left unclosed)."""

    writers: list[bag_io.TrialBagWriter] = field(default_factory=list)

    def open_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> None:
        super().open_recording(spec, path, metadata)
        meta = {**metadata, "experiment_id": "exp", "trial_id": str(spec.trial_id)}
        writer = bag_io.TrialBagWriter(path, meta, chunk_period=0.0)  # every write flushed
        writer.add_topic(bag_io.RIGID_BODIES_TOPIC, "tensegrity_msgs/msg/RigidBodyArray")
        encoder = RigidBodyArrayEncoder("mocap", ["strut_1", "strut_2", "strut_3"])
        for k in range(30):
            ns = 10**9 + k * 3_333_333
            raw = encoder.encode(
                1, k * 3_333_333, k, k * 3333, [((0.0, 0.0, 0.05), (0, 0, 0, 1), True, 0.0)] * 3
            )
            writer.write(bag_io.RIGID_BODIES_TOPIC, ns, raw)
        self.writers.append(writer)

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        super().close_recording(spec, status, reason)
        self.writers.pop().close(int(status), reason)


def test_resume_repairs_the_unclosed_bag_a_dead_recorder_left(tmp_path: Path) -> None:
    probe = BagLab()
    run(tmp_path / "probe", probe)
    first_drive = next(i for i, (name, _) in enumerate(probe.calls) if name == "drive")
    trial = probe.calls[first_drive][1]
    with pytest.raises(Crash):
        run(tmp_path, BagLab(crash_at=first_drive))
    bag = tmp_path / "exp" / "bags" / f"trial_{trial:05d}"
    with pytest.raises(bag_io.BagError, match="never closed"):
        bag_io.read_trial_bag(bag)
    old = time.time() - 60  # the dead recorder's file has been quiet for a minute
    os.utime(bag_io.mcap_file(bag), (old, old))
    resumed = run(tmp_path, FakeLab())
    record = next(r for r in resumed.experiment.records if r.trial_id == trial)
    assert record.status == STATUS_ABORTED
    assert record.status_detail == "planner interrupted (resumed); unclosed bag repaired"
    repaired = bag_io.read_trial_bag(bag)
    assert repaired.aborted and repaired.topics == {bag_io.RIGID_BODIES_TOPIC: 30}
    assert bag_io.read_with_mcap(bag) == repaired.topics


@dataclass
class DeadRecorderLab(BagLab):
    """The recorder process dies during trial ``dies_at``: its bag is never closed."""

    dies_at: int = -1
    dead: list[bag_io.TrialBagWriter] = field(default_factory=list)

    def drive(self, spec: TrialSpec) -> DriveResult:
        if spec.trial_id == self.dies_at:
            self.dead.append(self.writers.pop())  # kept referenced: nothing writes a footer
            raise LabStopped("recorder: trial_recorder was killed by SIGKILL")
        return super().drive(spec)

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        if spec.trial_id == self.dies_at:  # asked, but nobody answers
            FakeLab.close_recording(self, spec, status, reason)
            return
        super().close_recording(spec, status, reason)


def test_resume_repairs_the_bag_of_a_trial_aborted_by_a_dead_recorder(tmp_path: Path) -> None:
    probe = BagLab()
    run(tmp_path / "probe", probe)
    trial = probe.calls[next(i for i, (name, _) in enumerate(probe.calls) if name == "drive")][1]
    stopped = run(tmp_path, DeadRecorderLab(dies_at=trial))
    cause = "recorder: trial_recorder was killed by SIGKILL"
    assert stopped.stop_cause == cause and stopped.experiment.pending is None
    bag = tmp_path / "exp" / "bags" / f"trial_{trial:05d}"
    with pytest.raises(bag_io.BagError, match="never closed"):
        bag_io.read_trial_bag(bag)
    old = time.time() - 60
    os.utime(bag_io.mcap_file(bag), (old, old))
    resumed = run(tmp_path, FakeLab())
    assert resumed.experiment.done
    record = next(r for r in resumed.experiment.records if r.trial_id == trial)
    assert (record.status, record.status_detail) == (STATUS_ABORTED, cause)
    repaired = bag_io.read_trial_bag(bag)
    # every flushed frame, and the trial's record from the checkpoint (the recorder died first)
    assert repaired.aborted and repaired.topics == {bag_io.RIGID_BODIES_TOPIC: 30,
                                                    bag_io.TRIAL_TOPIC: 1}  # fmt: skip
    assert repaired.trial_record is not None
    assert (repaired.trial_record["trial_id"], repaired.trial_record["status"],
            repaired.trial_record["status_detail"]) == (trial, STATUS_ABORTED, cause)  # fmt: skip
    assert bag_io.read_with_mcap(bag) == repaired.topics


def test_trials_jsonl_is_rebuilt_when_a_crash_left_it_behind(tmp_path: Path) -> None:
    lab = FakeLab(crash_at=12)
    with pytest.raises(Crash):
        run(tmp_path, lab)
    path = tmp_path / "exp" / "trials.jsonl"
    path.write_text(path.read_text().splitlines(keepends=True)[0])  # lost lines
    runner = run(tmp_path, FakeLab())
    assert jsonl(tmp_path) == [r.to_dict() for r in runner.experiment.records]


def test_stop_records_the_trial_aborted_and_a_rerun_finishes(tmp_path: Path) -> None:
    lab = FakeLab(script={1: "stop"})
    runner = ExperimentRunner(lab, config(threshold=0), tmp_path, "exp", report=False)
    assert runner.run() is False
    last = runner.experiment.records[-1]
    cause = "descriptor: behavior_descriptor exited (code 1)"  # the lab's cause, recorded
    assert (last.trial_id, last.status, last.status_detail) == (1, STATUS_ABORTED, cause)
    assert lab.calls[-1] == ("close", (1, STATUS_ABORTED, cause))  # and sent to the bag
    again = run(tmp_path, FakeLab(), config(threshold=0))
    assert again.experiment.done and again.experiment.records[2].parameters == last.parameters


def test_stop_between_trials(tmp_path: Path) -> None:
    runner = ExperimentRunner(FakeLab(), config(), tmp_path, "exp", report=False)
    assert runner.run(stopped=lambda: len(runner.experiment.records) >= 2) is False
    assert len(runner.experiment.records) == 2 and runner.experiment.pending is None


def test_resume_keeps_the_frozen_config_and_warns(tmp_path: Path) -> None:
    class Log:
        def __init__(self) -> None:
            self.lines: list[str] = []

        def info(self, m: str) -> None:
            self.lines.append(m)

        warning = error = info

    lab = FakeLab(crash_at=5)
    with pytest.raises(Crash):
        run(tmp_path, lab)
    log = Log()
    runner = ExperimentRunner(FakeLab(), config(sigma=5.0), tmp_path, "exp", log=log)
    assert runner.experiment.config.sigma == 25.0
    assert any("ignoring differing parameter(s) ['emitter_options', 'sigma']" in m or
               "['sigma']" in m for m in log.lines), log.lines  # fmt: skip
    runner.run()
    assert any(m.startswith("Table I") for m in log.lines)
    assert (tmp_path / "exp" / "report" / "table1.md").is_file()


def test_bad_folder_input_is_a_configuration_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="plain folder name"):
        ExperimentRunner(FakeLab(), config(), tmp_path, "a/b")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "checkpoint.json").write_text("{not json")
    with pytest.raises(ConfigurationError, match="cannot resume"):
        ExperimentRunner(FakeLab(), config(), tmp_path, "x")


def test_repeatability_study_report_goes_to_its_folder(tmp_path: Path) -> None:
    cfg = RepeatabilityConfig(n_sets=2, repeats=2, durations=(1.0, 2.0), cooldown=0.0)
    runner = ExperimentRunner(FakeLab(), cfg, tmp_path, "exp")
    assert runner.run()
    assert (tmp_path / "exp" / "repeatability" / "repeatability.md").is_file()
    assert not (tmp_path / "exp" / "report").exists()
    assert {r.duration for r in runner.experiment.records} == {1.0, 2.0}


def test_checkpoints_of_the_previous_version_load(tmp_path: Path) -> None:
    runner = run(tmp_path, FakeLab())
    state = runner.experiment.to_dict()
    for key in ("emitter", "emitter_options"):  # configs before pluggable emitters
        del state["config"][key]
    for r in state["records"]:
        del r["first_frame"], r["last_frame"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(state))
    assert load_scheduler(old).records[-1].trial_id == runner.experiment.records[-1].trial_id
    state["format"] = "tensegrity_qd.experiment/9"
    old.write_text(json.dumps(state))
    with pytest.raises(Exception, match=r"experiment/9.*this version reads"):
        load_scheduler(old)


def test_frozen_config_names_the_package_version(tmp_path: Path) -> None:
    import xml.etree.ElementTree as ET

    run(tmp_path, FakeLab())
    frozen = json.loads((tmp_path / "exp" / "config.json").read_text())
    xml = Path(__file__).resolve().parents[2] / "tensegrity_qd" / "package.xml"
    assert frozen["code_version"].split("+")[0] == ET.parse(xml).findtext("version")
    assert frozen["config"]["emitter"] == "gaussian"


@dataclass
class LateBagLab(FakeLab):
    """A recorder whose bag starts after the (lagging) driver's motors_on stamp of some trials."""

    late: float = 0.24  # s between motors_on and the bag's first frame, on even trials

    def open_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> float:
        super().open_recording(spec, path, metadata)
        # motors_on will be self.clock (the drive starts now); odd trials: the bag began earlier
        return self.clock + (self.late if spec.trial_id % 2 == 0 else -1.0)


def test_the_behavior_window_never_starts_before_the_bag(tmp_path: Path) -> None:
    lab = LateBagLab()
    runner = run(tmp_path, lab, config(n_shared=2, n_arm=1))
    by_off = {r.motors_off: r for r in runner.experiment.records}
    measured = [arg for name, arg in lab.calls if name == "measure"]
    assert {by_off[end].trial_id % 2 for _, end in measured} == {0, 1}, measured  # both cases
    for start, end in measured:
        record = by_off[end]
        if record.trial_id % 2 == 0:  # the bag's first frame, not the driver's earlier stamp
            assert start == pytest.approx(record.motors_on + lab.late), (start, record)
        else:  # the bag began before the motors: the driver's stamp
            assert start == record.motors_on, (start, record)
    # the frame-stamp handshake of the recorder's OPEN answer
    assert bag_io.first_frame_of(bag_io.first_frame_message(1_234_567_890)) == 1_234_567_890
    assert bag_io.first_frame_of("recording; no mocap frame within 2 s") is None
    assert bag_io.first_frame_of(bag_io.FIRST_FRAME_PREFIX + "x") is None


def test_the_software_work_overlaps_the_cooldown(tmp_path: Path) -> None:
    """Measure, checkpoint, CLOSE and the next OPEN run inside the cooldown, not after it."""
    script = {2: "rejected", 4: "fault"}  # failed drives cool down from their end too
    lab = FakeLab(script=script, latency=0.05)  # software takes lab time, as in a real lab
    runner = run(tmp_path, lab, config(threshold=250), open_lead=0.4)
    records = runner.experiment.records
    robot = [r for r in records if r.status != STATUS_SKIPPED]
    assert any(r.status == STATUS_SKIPPED for r in records[1:-1]), "want a skip in between"
    assert {r.trial_id for r in robot} >= set(script) and len(robot) >= 5
    events = [(name, arg, t) for (name, arg), t in zip(lab.calls, lab.at, strict=True)]
    drives = [(arg, t) for name, arg, t in events if name == "drive"]
    first = next(i for i, (name, _, _) in enumerate(events) if name == "drive")
    assert "sleep" not in [name for name, _, _ in events[:first]]  # the first drives at once
    ends = {}  # trial id -> the lab clock its drive ended at (its cooldown's start)
    for i, (name, arg, _) in enumerate(events):
        if name == "drive":
            ends[arg] = events[i + 1][2] if i + 1 < len(events) else lab.clock
    for (prev, _), (tid, t) in itertools.pairwise(drives):
        ready = ends[prev] + 1.5
        assert t == pytest.approx(ready), (prev, tid)  # motors-on = the cooldown's end
        opens = [(a[0], at) for name, a, at in events if name == "open" and a[0] == tid]
        assert opens and opens[0][1] == pytest.approx(ready - 0.4), (tid, opens)
        # the previous trial's measurement and CLOSE (and a skipped trial's OPEN and CLOSE)
        # ran inside the cooldown, before the OPEN
        close = next(at for name, a, at in events if name == "close" and a[0] == prev)
        assert ends[prev] <= close < ready - 0.4, (prev, close, ready)
    for r in records:  # a skipped trial neither sleeps nor waits for the cooldown
        if r.status == STATUS_SKIPPED:
            i = next(k for k, (n, a, _) in enumerate(events) if n == "open" and a[0] == r.trial_id)
            assert events[i - 1][0] != "sleep" and events[i + 1][0] == "close", events[
                i - 1 : i + 2
            ]
    ok = [r for r in robot if r.status == STATUS_OK]
    assert ok and all(r.motors_off - r.motors_on == pytest.approx(2.0) for r in ok)
    assert lab.clock == pytest.approx(ends[drives[-1][0]] + 1.5)  # done: the robot is at rest


def test_without_recording_the_cooldown_is_one_sleep(tmp_path: Path) -> None:
    lab = FakeLab()
    runner = run(tmp_path, lab, config(threshold=0), record=False)
    robot = runner.experiment.records
    assert not [c for c in lab.calls if c[0] in ("open", "close")]
    sleeps = [a for name, a in lab.calls if name == "sleep"]
    assert sleeps == [pytest.approx(1.5)] * len(robot)  # no open lead without a bag
    ons = [r.motors_on for r in robot]
    assert [b - a for a, b in itertools.pairwise(ons)] == [pytest.approx(3.5)] * (len(ons) - 1)


@dataclass
class StopInCooldownLab(FakeLab):
    """The lab stops (SIGINT) during the ``stop_at``-th sleep."""

    stop_at: int = 1

    def sleep(self, seconds: float) -> None:
        if sum(name == "sleep" for name, _ in self.calls) == self.stop_at:
            raise LabStopped("planner interrupted (while waiting for the cooldown)")
        super().sleep(seconds)


@pytest.mark.parametrize("stop_at", [0, 1])
def test_a_stop_in_the_cooldown_records_the_waiting_trial_aborted(
    tmp_path: Path, stop_at: int
) -> None:
    lab = StopInCooldownLab(stop_at=stop_at)
    runner = ExperimentRunner(lab, config(threshold=0), tmp_path, "exp", report=False)
    assert runner.run() is False
    exp = runner.experiment
    last = exp.records[-1]
    cause = "planner interrupted (while waiting for the cooldown)"
    assert (last.trial_id, last.status, last.status_detail) == (1, STATUS_ABORTED, cause)
    assert exp.records[0].status == STATUS_OK and exp.pending is None
    opened = [a[0] for name, a in lab.calls if name == "open"]
    closes = [a for name, a in lab.calls if name == "close"]
    if stop_at == 0:  # before the OPEN: no bag, no CLOSE
        assert opened == [0] and closes == [(0, STATUS_OK)]
    else:  # after it: the bag is closed with the cause
        assert opened == [0, 1] and closes == [(0, STATUS_OK), (1, STATUS_ABORTED, cause)]
    assert [name for name, _ in lab.calls].count("drive") == 1
    again = run(tmp_path, FakeLab(), config(threshold=0))
    assert again.experiment.done and again.experiment.records[2].parameters == last.parameters
