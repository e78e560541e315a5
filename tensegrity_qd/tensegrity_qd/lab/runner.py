"""The ROS-free experiment runner: the trial loop of every protocol over a :class:`Lab` port.

Per trial: ask the scheduler for ``p``, checkpoint (the pending spec is durable), open the
trial's bag, drive the motors, measure the behavior between the actual on/off stamps, classify
the outcome, tell the scheduler, checkpoint, append to ``trials.jsonl``, close the bag. The
cooldown runs on the lab clock from motors-off (from the end of a failed drive) and the software
work overlaps it: measure, checkpoint and CLOSE happen right after the drive, and the next trial
opens its bag ``open_lead`` s before the cooldown ends and drives when it ends. So motors-on to
motors-on is duration + cooldown + the drive's own start latency, and a bag holds only
``open_lead`` s of the resting robot before motors-on. Trials below the speed threshold are
recorded as skipped without robot time (inside the cooldown of the trial before). A run's first
trial drives as soon as its bag is open; the run waits out its last cooldown before it returns
done. Deterministic mode (``lab_schedule``, the simulated lab): the lab itself starts every drive
exactly one cooldown after the previous one's end and holds its physics there until the drive
begins, so trial starts on the lab clock depend on the experiment alone. After a crash a new runner on the same folder resumes: the interrupted trial is recorded
as aborted and retried under the next trial id; a ``trials.jsonl`` left behind is rewritten
from the checkpoint.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from tensegrity_qd.core import (
    STATUS_NAMES,
    RepeatabilityConfig,
    Scheduler,
    SchedulerConfig,
    Status,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
)
from tensegrity_qd.io import ConfigurationError
from tensegrity_qd.io.bag_io import repair_interrupted_bag
from tensegrity_qd.io.folder import ExperimentFolder
from tensegrity_qd.lab.port import (
    DriveResult,
    DriveStatus,
    Lab,
    LabStopped,
    Measurement,
    Recentring,
)

INTERRUPTED = "planner interrupted (resumed)"  # the ABORTED detail of a trial a cut run left running
STREAM_CUT = "mocap bridge:"  # a lab fault naming a mocap stream interruption in the window
OPEN_LEAD_S = 0.3  # s before the cooldown's end at which the next trial's bag is opened
#: timing marks of waits (lab time, not software time): left out of the "software ms" log
WAIT_MARKS = frozenset({"drive done", "cooled", "rested", "re-centred"})
POSE_LEAD_S = 0.3  # s before the cooldown's end: the pose re-centring decides on (first frame then)
RECENTRE = "recentre"  # phase and arm of a re-centring step (its bag, record and log)
RECENTRE_LOG = "recentre.jsonl"  # the experiment folder's record of the re-centring steps


class Logger(Protocol):
    """The logging calls the runner makes (rclpy's and logging's loggers both fit)."""

    def info(self, message: str) -> Any:
        """Progress."""
        ...

    def warning(self, message: str) -> Any:
        """Something the user should know."""
        ...

    def error(self, message: str) -> Any:
        """A failure."""
        ...


class _Quiet:
    def info(self, message: str) -> None:
        pass

    def warning(self, message: str) -> None:
        pass

    def error(self, message: str) -> None:
        pass


def classify(
    spec: TrialSpec, drive: DriveResult, measurement: Measurement | None, faults: list[str]
) -> TrialOutcome:
    """Trial outcome from the drive, the measurement and the lab's faults in the window.

    Rejected goal or a driver fault: DRIVER_FAULT; canceled: ABORTED; the mocap stream
    interrupted in the window (a fault starting with ``STREAM_CUT``): TRACKING_LOST naming it; a
    lab fault in the window: SIM_FAULT (behavior kept); tracking poor: TRACKING_LOST; else OK.
    """
    on, off = drive.motors_on, drive.motors_off
    if drive.status == DriveStatus.REJECTED:
        return TrialOutcome(spec.trial_id, Status.DRIVER_FAULT,
                            status_detail=f"drive goal rejected: {drive.message}".rstrip(": "))  # fmt: skip
    if drive.status != DriveStatus.SUCCEEDED:
        status = Status.ABORTED if drive.status == DriveStatus.CANCELED else Status.DRIVER_FAULT
        return TrialOutcome(spec.trial_id, status, status_detail=f"driver: {drive.message}",
                            motors_on=on, motors_off=off)  # fmt: skip
    m = measurement if measurement is not None else Measurement(ok=False, message="no measurement")
    cut = [f for f in faults if f.startswith(STREAM_CUT)]
    if cut:  # the bridge lost the stream in the window (e.g. reconnected): named, not counted
        status, detail = Status.TRACKING_LOST, cut[0]
    elif faults:
        status, detail = Status.SIM_FAULT, f"simulated lab: {faults[0]}"
    elif m.ok:
        status, detail = Status.OK, ""
    else:
        status, detail = Status.TRACKING_LOST, m.message
    return TrialOutcome(
        spec.trial_id, status, m.dx, m.dy, m.dpsi, m.tracking_quality, detail, m.frames,
        on, off, m.first_frame, m.last_frame, m.dropped_frames,
    )  # fmt: skip


class ExperimentRunner:
    """Runs one experiment (new or resumed) in its folder through a lab.

    ``on_record(record, scheduler)`` is called after every trial (the planner publishes there).
    ``fault_margin`` widens the window in which lab faults fail a trial (before, after; s).
    ``open_lead``: the bag is opened this long (lab s) before the cooldown ends (the OPEN's own
    latency, waiting for the bag's first mocap frame, hides in it).
    ``lab_schedule`` (deterministic mode, a simulated lab with ``schedule_starts``): the lab
    starts every drive exactly ``cooldown`` after the previous one's end (the first one
    ``cooldown`` after the robot is put at its start pose), holding its physics there until the
    drive begins; the runner sends the OPEN and, without waiting for its answer, the drive, so
    a trial's start on the lab clock is a function of the experiment alone.
    ``recentring`` (a :class:`~tensegrity_qd.lab.port.Recentring`, e.g.
    ``tensegrity_nav.recentre.Recentring``; the lab must have ``pose_at``): before every robot
    trial, the pose of the first mocap frame ``POSE_LEAD_S`` before the cooldown's end decides
    whether the robot walks back from the arena's edge with every arm's elites so far. Those steps
    are recorded (bags under ``recentre/``, ``recentre.jsonl``, ``on_recentre(spec, outcome)``
    before each bag closes), each a drive of the schedule (duration + cooldown), never a trial:
    no budget slot, no archive update.
    """

    def __init__(
        self,
        lab: Lab,
        config: SchedulerConfig,
        results_dir: Path | str,
        experiment_id: str = "",
        record: bool = True,
        extra: Mapping[str, Any] | None = None,
        log: Logger | None = None,
        on_record: Callable[[TrialRecordData, Scheduler], None] | None = None,
        fault_margin: tuple[float, float] = (0.5, 1.0),
        report: bool = True,
        open_lead: float = OPEN_LEAD_S,
        lab_schedule: bool = False,
        recentring: Recentring | None = None,
        on_recentre: Callable[[TrialSpec, TrialOutcome], None] | None = None,
        folder: ExperimentFolder | None = None,
    ) -> None:
        """Open (create or resume) the experiment folder; ConfigurationError names a problem.

        ``folder``: an experiment folder already open (a fleet's robots share one).
        """
        self.lab = lab
        self.record = record
        self.log: Logger = log or _Quiet()
        self.on_record = on_record
        self.fault_margin = fault_margin
        self.report = report
        self.open_lead = open_lead
        self.lab_schedule = lab_schedule
        self.open_answer: Callable[[], float | None] | None = None  # the OPEN sent, unanswered
        self.ready_at: float | None = None  # lab time the cooldown of the last drive ends
        self.folder = folder or ExperimentFolder.open(Path(results_dir), config, experiment_id, extra)
        fleet = sorted({r.robot for r in self.folder.experiment.records if r.robot})
        if folder is None and fleet:
            raise ConfigurationError(
                f"experiment {self.folder.experiment.experiment_id} was run by a fleet "
                f"(robots {', '.join(fleet)}): resume it with a fleet (demo --robots N, the "
                "planner's fleet_file), or start a new experiment_id"
            )
        self.bag_metadata: dict[str, str] = {}  # added to every trial bag's metadata
        if self.folder.ignored:
            self.log.warning(
                f"resuming {self.experiment.experiment_id} with its frozen config; ignoring "
                f"differing parameter(s) {list(self.folder.ignored)}"
            )
        self.timing: list[tuple[str, float]] = []
        self.recording_from: float | None = None  # first frame stamp the trial's bag holds
        self.stop_cause = ""  # why the last run() stopped early (LabStopped's cause)
        self.recentring = recentring
        self.on_recentre = on_recentre
        self.recentre_steps = self._recentre_count()  # over every session
        self.last_off = math.nan  # motors-off of the last drive (lab clock)

    @property
    def experiment(self) -> Scheduler:
        """The scheduler."""
        return self.folder.experiment

    @property
    def resumed(self) -> bool:
        """True when the folder held a checkpoint."""
        return self.folder.resumed

    # -- the loop -----------------------------------------------------------------------------
    def run(self, stopped: Callable[[], bool] = lambda: False) -> bool:
        """Run to the end of the budget; False when stopped (LabStopped or ``stopped()``)."""
        exp = self.experiment
        try:
            interrupted = exp.pending
            if interrupted is not None:
                self.finish_trial(interrupted, self.interrupted_outcome(interrupted), close=False)
            if self.record and self.resumed:
                self.repair_left_bags()
            self.log.info(
                f"experiment {exp.experiment_id} ({exp.config.protocol}) "
                f"{'resumed at' if self.resumed else 'starting with'} {len(exp.records)} trials; "
                f"folder {self.folder.path}"
            )
            if self.lab_schedule:
                schedule = getattr(self.lab, "schedule_starts", None)
                if schedule is None or not schedule(exp.config.cooldown):
                    self.log.warning("lab_schedule: the lab does not schedule drive starts "
                                     "(not the simulated lab?); cooldowns on the lab clock")  # fmt: skip
                    self.lab_schedule = False
                elif self.resumed:
                    self.continue_schedule()
            if self.recentring is not None and getattr(self.lab, "pose_at", None) is None:
                self.log.warning("re-centring: the lab tracks no pose (not the graph?): off")
                self.recentring = None
            while not stopped():
                spec = exp.ask()
                if spec is None:
                    if self.lab_schedule:
                        self.lab.schedule_starts(0.0)  # type: ignore[attr-defined]
                    self.rest()  # done: whatever follows finds the robot at rest
                    break
                self.run_trial(spec)
        except LabStopped as exc:
            self.stop_cause = exc.cause
            self.log.info(f"experiment stopped: {exc.cause}; checkpoint kept")
            return False
        if not exp.done:
            return False
        if self.report:
            self.write_report()
        walked = f", {self.recentre_steps} re-centring steps" if self.recentring else ""
        self.log.info(f"experiment {exp.experiment_id} done: {len(exp.records)} trials{walked}")
        return True

    def continue_schedule(self) -> None:
        """A resumed run on the schedule: the lab restored its snapshot of the last drive's end.

        The robot is then where that drive left it and the next drive starts at the lab's
        ``start``: the cooldown's end, as in the uninterrupted run, so re-centring reads the same
        pose before the first trial and walks back as that run did. (The start pose, or no answer
        from the lab: a new schedule, nothing to re-centre from.)
        """
        begun = getattr(self.lab, "schedule_begun", None)
        answer = begun() if begun is not None else None
        if not answer or not answer.get("restored") or answer.get("start") is None:
            return
        start = float(answer["start"])
        self.ready_at, self.last_off = start, start - self.experiment.config.cooldown
        self.log.info(f"the lab continues from its snapshot: the next drive starts at "
                      f"t={start:.3f} s")  # fmt: skip

    def interrupted_outcome(self, spec: TrialSpec, note: str = "") -> TrialOutcome:
        """A trial a cut run left running, as its ABORTED outcome (its bag repaired if unclosed).

        One robot's resume and a fleet's (``FleetRunner.tell_interrupted``) both record it so.
        """
        self.log.warning(f"trial {spec.trial_id}{note} was interrupted: recording it as aborted")
        detail = INTERRUPTED
        if self.record:
            detail += self.repair_bag(spec)
        return TrialOutcome(spec.trial_id, Status.ABORTED, status_detail=detail)

    def repair_bag(self, spec: TrialSpec) -> str:
        """Repair the interrupted trial's bag if a dead recorder left it unclosed; a detail note."""
        bag = self.folder.bag_path(spec.trial_id)
        try:
            repaired = repair_interrupted_bag(bag, Status.ABORTED, INTERRUPTED)
        except Exception as exc:  # the bag stays as it is; the record says so
            self.log.error(f"cannot repair the interrupted trial's bag {bag}: {exc}")
            return f"; bag not repaired: {exc}"
        if repaired is None:
            return ""
        self.log.warning(
            f"repaired the interrupted trial's unclosed bag {bag}: "
            f"{repaired.messages} messages recovered"
        )
        return "; unclosed bag repaired"

    def repair_left_bags(self) -> None:
        """Close every earlier trial's bag a dead recorder left unclosed, with its record's status.

        (A recorder killed mid-trial aborts the trial; its bag has every flushed chunk but no
        footer until repaired, and readers refuse it.)
        """
        for r in self.experiment.records:
            bag = self.folder.bag_path(r.trial_id)
            if not bag.is_dir():
                continue
            reason = r.status_detail or "recording interrupted"
            try:
                repaired = repair_interrupted_bag(bag, int(r.status), reason, record=r)
            except Exception as exc:  # the bag stays as it is; `report` lists it
                self.log.error(f"cannot repair trial {r.trial_id}'s unclosed bag {bag}: {exc}")
                continue
            if repaired is not None:
                self.log.warning(
                    f"repaired trial {r.trial_id}'s unclosed bag {bag} ({reason}): "
                    f"{repaired.messages} messages recovered"
                )

    def mark(self, label: str) -> None:
        """Software-time checkpoint of the current trial (for the overhead figures)."""
        self.timing.append((label, time.monotonic()))

    def rest(self, lead: float = 0.0) -> None:
        """Sleep on the lab clock until ``lead`` s before the last drive's cooldown ends."""
        if self.ready_at is not None:
            left = self.ready_at - lead - self.lab.now()
            if left > 0.0:
                self.lab.sleep(left)

    def run_trial(self, spec: TrialSpec) -> TrialRecordData:
        """Run one trial end to end (LabStopped: recorded aborted, then re-raised).

        A robot trial opens its bag ``open_lead`` s before the previous cooldown ends and
        drives when it has ended; a skipped one runs at once (no robot time, no cooldown).
        """
        self.timing = [("start", time.monotonic())]
        self.recording_from = None
        self.folder.save()  # the pending spec is durable before anything moves
        if not spec.skip:
            try:
                self.rest(self.open_lead if self.record else 0.0)
                if self.recentring is not None:
                    self.recentre(spec)
                    self.mark("re-centred")
            except LabStopped as exc:  # stopped in the cooldown: nothing opened, nothing moved
                self.stopped_trial(spec, exc, close=False)
                raise
            self.mark("cooled")
        if self.record:
            metadata = {
                "phase": spec.phase, "arm": spec.arm, "protocol": self.experiment.config.protocol,
                "skip": str(spec.skip), "duration": str(spec.duration),
                "attempt": str(spec.attempt), "slot": str(spec.slot), **self.bag_metadata,
            }  # fmt: skip
            path = self.folder.bag_path(spec.trial_id)
            if self.lab_schedule and not spec.skip:  # the lab holds the start: drive at once
                self.open_answer = self.lab.start_recording(spec, path, metadata)  # type: ignore[attr-defined]
                self.mark("open sent")
            else:
                self.recording_from = self.lab.open_recording(spec, path, metadata)
                self.mark("bag open")
        try:
            if not spec.skip and not self.lab_schedule:
                self.rest()
                self.mark("rested")
            outcome = self.experiment.skipped_outcome(spec) if spec.skip else self.measure(spec)
        except LabStopped as exc:  # the cause names the component that failed
            self.stopped_trial(spec, exc)
            raise
        return self.finish_trial(spec, outcome)  # inside the cooldown

    def stopped_trial(self, spec: TrialSpec, exc: LabStopped, close: bool = True) -> TrialRecordData:
        """The lab stopped during ``spec``: record it aborted with the cause (a fleet: robot lost)."""
        outcome = TrialOutcome(spec.trial_id, Status.ABORTED, status_detail=exc.cause)
        return self.finish_trial(spec, outcome, close=close)

    def measure(self, spec: TrialSpec) -> TrialOutcome:
        """Drive the motors, then measure the behavior between the actual on/off stamps.

        Sets :attr:`ready_at`: motors-off (the lab's now after a failed drive) + cooldown.
        """
        self.ready_at = None
        try:
            drive = self.lab.drive(spec)
        finally:
            answer, self.open_answer = self.open_answer, None
            if answer is not None:
                self.recording_from = answer()
        self.mark("drive done")
        off = drive.motors_off
        if drive.status != DriveStatus.SUCCEEDED or not math.isfinite(off):
            off = self.lab.now()
        self.last_off = off
        self.ready_at = off + self.experiment.config.cooldown
        if drive.status != DriveStatus.SUCCEEDED:
            return classify(spec, drive, None, [])
        before, after = self.fault_margin
        faults = self.lab.faults(drive.motors_on - before, drive.motors_off + after)
        # Never before the bag's first frame: a lagging driver clock can stamp motors_on before
        # the OPEN, but the motors start after it, so only still frames are left out, and the
        # bag holds every frame the behavior uses.
        start = drive.motors_on
        if self.recording_from is not None and self.recording_from > start:
            start = self.recording_from
        measurement = self.lab.measure(start, drive.motors_off)
        self.mark("behavior")
        return classify(spec, drive, measurement, faults)

    # -- re-centring ---------------------------------------------------------------------------
    def _recentre_count(self) -> int:
        """Re-centring steps of earlier sessions (their log lines, or bags: one may be cut)."""
        path, bags = self.folder.path / RECENTRE_LOG, self.folder.path / RECENTRE
        lines = len(path.read_text().splitlines()) if path.is_file() else 0
        return max(lines, len(list(bags.iterdir())) if bags.is_dir() else 0)

    def pose(self) -> tuple[float, float, float] | None:
        """The robot's pose before the next drive: the first frame ``POSE_LEAD_S`` before it.

        (Deterministic mode: a frame of the physics held on the schedule, so a seed's decisions
        repeat.) Before the run's first drive: the pose now, or, on the schedule (the lab puts
        the robot at its start pose), none; a resumed run on the schedule knows the cooldown's
        end from the lab (:meth:`continue_schedule`).
        """
        if self.ready_at is None:
            return None if self.lab_schedule else self.lab.pose_at(self.lab.now())  # type: ignore[attr-defined]
        self.rest(POSE_LEAD_S)
        t = max(self.ready_at - POSE_LEAD_S, self.last_off)
        return self.lab.pose_at(t)  # type: ignore[attr-defined,no-any-return]

    def recentre(self, before: TrialSpec) -> None:
        """Walk the robot back from the edge before trial ``before`` if needed (see the class)."""
        assert self.recentring is not None
        if self.ready_at is None and self.lab_schedule:  # the lab puts it at its start pose
            return
        parameters, behaviors = self.repertoire_so_far()
        grid = self.experiment.config.grid
        result = self.recentring.walk_back(
            _RecentringPort(self, before), parameters, behaviors,
            float(getattr(self.experiment.config, "duration", before.duration)),
            tuple(grid.lower), tuple(grid.upper),
        )  # fmt: skip
        if getattr(result, "message", ""):
            self.log.info(f"before trial {before.trial_id}: {result.message}")

    def repertoire_so_far(self) -> tuple[list[tuple[int, int, int]], list[tuple[float, float, float]]]:  # fmt: skip
        """Every arm's elites (parameters, behavior), one per parameter set; a study: its trials."""
        found: dict[tuple[int, int, int], tuple[float, float, float]] = {}
        exp = self.experiment
        archives = getattr(exp, "archives", {})
        for arm in sorted(archives):
            for e in archives[arm].elites():
                found.setdefault(tuple(e.parameters), (e.dx, e.dy, e.dpsi))  # type: ignore[arg-type]
        if not archives:
            for r in exp.records:
                if r.status == Status.OK:
                    found[r.parameters] = (r.dx, r.dy, r.dpsi)
        return list(found), list(found.values())

    def recentre_step(self, before: TrialSpec, parameters: tuple[int, int, int],
                      duration: float) -> TrialOutcome:  # fmt: skip
        """One re-centring drive, recorded: bag ``recentre/step_NNNNN``, ``recentre.jsonl``."""
        n = self.recentre_steps
        spec = TrialSpec(trial_id=n, parameters=parameters, phase=RECENTRE, arm=RECENTRE,
                         skip=False, parent_trial_id=None, duration=duration)  # fmt: skip
        self.recentre_steps += 1
        self.recording_from = None
        self.rest(self.open_lead if self.record else 0.0)
        if self.record:
            metadata = {
                "phase": RECENTRE, "arm": RECENTRE, "kind": RECENTRE,
                "protocol": self.experiment.config.protocol, "before_trial": str(before.trial_id),
                "skip": "False", "duration": str(duration), "step": str(n), **self.bag_metadata,
            }  # fmt: skip
            path = self.folder.path / RECENTRE / f"step_{n:05d}"
            path.parent.mkdir(parents=True, exist_ok=True)
            if self.lab_schedule:
                self.open_answer = self.lab.start_recording(spec, path, metadata)  # type: ignore[attr-defined]
            else:
                self.recording_from = self.lab.open_recording(spec, path, metadata)
        try:
            if not self.lab_schedule:
                self.rest()
            outcome = self.measure(spec)
        except LabStopped as exc:
            if self.record:
                self.lab.close_recording(spec, Status.ABORTED, exc.cause)
            raise
        line = {"step": n, "before_trial": before.trial_id, "parameters": list(parameters),
                "duration": duration, "status": int(outcome.status), "dx": outcome.dx,
                "dy": outcome.dy, "dpsi": outcome.dpsi, "motors_on": outcome.motors_on,
                "motors_off": outcome.motors_off, "detail": outcome.status_detail,
                **self.bag_metadata}  # fmt: skip
        with (self.folder.path / RECENTRE_LOG).open("a", encoding="utf-8") as log:
            log.write(json.dumps(line) + "\n")
        if self.on_recentre is not None:
            self.on_recentre(spec, outcome)
        if self.record:
            self.lab.close_recording(spec, outcome.status, "")
        self.log.info(
            f"re-centring step {n} p={parameters} " + (
                f"b=({outcome.dx * 1000:+.0f} mm, {outcome.dy * 1000:+.0f} mm, "
                f"{math.degrees(outcome.dpsi):+.0f} deg)" if outcome.status == Status.OK
                else f"{STATUS_NAMES[outcome.status]} ({outcome.status_detail})")
        )  # fmt: skip
        return outcome

    def finish_trial(
        self, spec: TrialSpec, outcome: TrialOutcome, close: bool = True
    ) -> TrialRecordData:
        """Tell the scheduler, checkpoint, append the record, close the bag."""
        record = self.experiment.tell(outcome)
        self.folder.save()
        self.folder.append(record)
        self.mark("checkpoint")
        if self.on_record is not None:
            self.on_record(record, self.experiment)
        if close and self.record:
            reason = outcome.status_detail if outcome.status == Status.ABORTED else ""
            self.lab.close_recording(spec, outcome.status, reason)
            self.mark("close sent")
        self.log_progress(record)
        return record

    # -- reporting ----------------------------------------------------------------------------
    def log_progress(self, r: TrialRecordData) -> None:
        """One line per trial: count, status, behavior, coverage and QD score per arm."""
        exp = self.experiment
        arms = "  ".join(
            f"{arm}: {a.stats.elites} bins {100 * a.stats.coverage:.1f}% QD {a.stats.qd_score:.1f}"
            for arm, a in exp.archives.items()
        )
        behavior = (
            f"b=({r.dx * 1000:+.0f} mm, {r.dy * 1000:+.0f} mm, {math.degrees(r.dpsi):+.0f} deg) "
            f"f={r.fitness:.2f}{' NEW' if r.new_elite else ''}"
            if r.status == Status.OK else STATUS_NAMES[r.status]
            + (f" ({r.status_detail})" if r.status_detail else "")
        )  # fmt: skip
        steps = [
            f"{label} {1000 * (t - prev):.0f}"
            for (_, prev), (label, t) in zip(self.timing, self.timing[1:], strict=False)
            if label not in WAIT_MARKS
        ]
        self.log.info(
            f"[{exp.slots_done}/{exp.total_slots}] trial {r.trial_id} {r.phase} "
            f"p={r.parameters} {behavior} | {arms} | software ms: {', '.join(steps)}"
        )

    def write_report(self) -> None:
        """Table I and figures (a study: its report) from the records; logs, never raises."""
        exp, out = self.experiment, self.folder.report_dir
        try:
            from tensegrity_qd.analysis import (
                recommendation_text,
                study_report_markdown,
                table_markdown,
                table_one,
                write_report,
                write_study_report,
            )

            if isinstance(exp.config, RepeatabilityConfig):
                rep, study_paths = write_study_report(exp.records, out, exp.config.grid)
                summary = study_report_markdown(rep).split("## Spread per parameter set")[0]
                self.log.info("repeatability study\n" + summary + recommendation_text(rep))
                self.log.info(f"report written: {study_paths.markdown.parent}")
                return
            c = exp.config
            paths = write_report(exp.records, out, c.grid, c.protocol, archive=c.archive,
                                 archive_options=c.archive_options)  # fmt: skip
            rows = table_one(exp.records, c.grid, c.protocol, c.archive, c.archive_options)
            self.log.info("Table I\n" + table_markdown(rows))
            self.log.info(f"report written: {paths.table_md.parent}")
        except Exception as exc:
            self.log.error(f"report failed: {type(exc).__name__}: {exc}")


class _RecentringPort:
    """The re-centring walk's port over the runner: pose before the next drive, one step."""

    def __init__(self, runner: ExperimentRunner, before: TrialSpec) -> None:
        self.runner, self.before = runner, before

    def pose(self) -> tuple[float, float, float] | None:
        """The settled pose before the next drive (see :meth:`ExperimentRunner.pose`)."""
        return self.runner.pose()

    def step(self, parameters: tuple[int, int, int], duration: float) -> tuple[float, float, float] | str:  # fmt: skip
        """One recorded re-centring drive: its behavior, or why it failed."""
        out = self.runner.recentre_step(self.before, parameters, duration)
        if out.status != Status.OK:
            return f"{STATUS_NAMES[out.status]}: {out.status_detail}"
        return (out.dx, out.dy, out.dpsi)
