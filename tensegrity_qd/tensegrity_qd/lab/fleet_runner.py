"""The ROS-free fleet runner: one experiment, N robots' labs at once (asynchronous MAP-Elites).

:class:`FleetRunner` opens one experiment folder and drives a
:class:`~tensegrity_qd.core.schedulers.fleet.FleetDispatcher` over N :class:`~tensegrity_qd.lab.Lab`
ports, one thread per robot: each robot asks for its next trial as soon as it is free (batched
ask: one spec per free robot, from the archive as it is then), runs it exactly as a one-robot
:class:`~tensegrity_qd.lab.ExperimentRunner` does (its own cooldown, bag, drive, measurement,
re-centring) and tells the result as it finishes. Every record names its robot (``trials.jsonl``,
the bag's metadata ``robot``; a TrialRecord message has no robot field: the planner publishes each
robot's records on ``/qd/trial`` and also on that robot's ``/robot_i/qd/trial``), under one lock:
the checkpoint and ``trials.jsonl`` hold each trial exactly once.

A robot whose lab stops (:class:`~tensegrity_qd.lab.LabStopped`: its driver, bridge, descriptor or
recorder gone) is lost: its trial is recorded ABORTED naming the robot and the cause, the slot is
retried by another robot, the others go on. A lab with ``failed_part()`` (the graph's) is also
checked before each trial and after each failed one, so a robot whose part died between trials
gets no trial, and a dead bridge's tracking loss is the abort it is. When every robot is lost the
run stops (``stop_cause`` names each).

Joining (``joinable``, the planner's ``allow_join``): a robot not up at the start (``run(absent=)``)
or lost mid-run is polled every ``join_period`` wall s (``joinable(robot)``: "" when its pre-flight
passes, else why not); once it is up it joins the dispatch (its own thread again; a lost robot
only after its old thread has ended, so its aborted trial is told once and retried once). With
no robot left, the run waits ``join_timeout`` wall s for one before it stops. Every change of
the fleet is a line of ``robots.jsonl`` in the experiment folder (``up``, ``absent``, ``lost``,
``joined``: robot, wall time, records so far, cause).

Resuming (the folder holds a checkpoint): the dispatch continues where it stood
(:class:`FleetDispatcher` restores it from the records), on the robots given now (the same or
others: a robot's earlier records stay its own). The trials that were running when the run was
cut, which ``in_flight.json`` holds from their ask on (the pending spec is durable before
anything moves, as one robot's), are recorded ABORTED ("planner interrupted (resumed)", their
bags repaired if a killed recorder left them unclosed) and retried; so are the trials a SIGINT
aborted. In deterministic mode the resumed run is a new schedule from the robots' start poses
(one robot's exact resume from the lab's snapshot is not a fleet's).

The re-evaluation phase (``reeval_k``): after the search, the re-runs of the final elites are
trials like any other (the dispatcher's plan, :class:`FleetDispatcher`): dispatched to free
robots, counted in the budget, recorded with their robot (record, bag metadata), retried
elsewhere (``shared``) when a robot drops out, and resumed where they stopped. Under
``per_robot`` an elite is re-run on its own robot only: when only a lost robot's re-runs are
left, the run waits ``join_timeout`` wall s for it to rejoin (``joinable``; at once without)
and then stops naming it, the checkpoint kept (run it again with that robot to finish).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from tensegrity_qd.core import (
    PHASE_REEVAL,
    ExperimentConfig,
    Scheduler,
    SchedulerConfig,
    Status,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
)
from tensegrity_qd.core.schedulers.fleet import ARCHIVE_SCOPES, FleetDispatcher, records_by_robot
from tensegrity_qd.io import ConfigurationError
from tensegrity_qd.io.checkpoint import save_json_atomic
from tensegrity_qd.io.folder import ExperimentFolder
from tensegrity_qd.lab.fleet_rounds import LockstepRounds
from tensegrity_qd.lab.port import Lab, LabStopped, Recentring
from tensegrity_qd.lab.runner import OPEN_LEAD_S, ExperimentRunner, Logger, _Quiet

ROBOTS_LOG = "robots.jsonl"  # the experiment folder's record of the fleet's changes
IN_FLIGHT = "in_flight.json"  # the trials running now (robot, spec): a resume records them aborted
#: after a failed trial, how long a part's silence is awaited before the failure counts as the
#: trial's own (the bridge's diagnostics come once a second; a dead part is silent PART_SILENT_S)
HEALTH_SETTLE_S = 4.0


class _Prefixed:
    """A logger whose lines start with the robot's name."""

    def __init__(self, log: Logger, robot: str) -> None:
        self.log, self.prefix = log, f"[{robot}] "

    def info(self, message: str) -> Any:
        return self.log.info(self.prefix + message)

    def warning(self, message: str) -> Any:
        return self.log.warning(self.prefix + message)

    def error(self, message: str) -> Any:
        return self.log.error(self.prefix + message)


class _SharedFolder:
    """The experiment folder as one robot sees it: the fleet's checkpoint writes (its lock)."""

    def __init__(self, fleet: FleetRunner) -> None:
        self._folder, self._fleet = fleet.folder, fleet

    def save(self) -> None:
        self._fleet.save()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._folder, name)


class _RobotRunner(ExperimentRunner):
    """One robot of the fleet: the one-robot trial, told through the fleet's dispatcher."""

    def __init__(self, fleet: FleetRunner, robot: str, lab: Lab, **kw: Any) -> None:
        super().__init__(lab, fleet.folder.experiment.config, fleet.folder.path.parent,
                         folder=_SharedFolder(fleet),  # type: ignore[arg-type]
                         **kw)  # fmt: skip
        self.fleet, self.robot = fleet, robot
        self.bag_metadata = {"robot": robot}
        self.lost = ""  # why this robot dropped out ("" while it is in the fleet)
        self.scheduled = False  # the lab holds this robot's scheduled drive starts
        # Deterministic mode: why this robot's next drive waits for the others ("round": their
        # results, "turn": their re-centring walks; "" while it does not), the lab told so
        # (its start does not hold the lab meanwhile), and the lab time another robot's next
        # start named when it ended such a wait (this robot's start is not before it).
        self.idle = ""
        self.resumed_at: float | None = None

    def next_start(self) -> float | None:
        """Lab time of this robot's next drive start on the schedule (None: not known yet)."""
        if self.ready_at is None:
            return self.resumed_at
        return self.ready_at if self.resumed_at is None else max(self.ready_at, self.resumed_at)

    def rest(self, lead: float = 0.0) -> None:
        """Sleep on the lab clock until ``lead`` s before its next start (a resume may delay it)."""
        start = self.next_start()
        if start is not None:
            left = start - lead - self.lab.now()
            if left > 0.0:
                self.lab.sleep(left)

    def go_idle(self, why: str) -> None:
        """(Under the fleet's lock.) Its next drive waits for the others: tell the lab.

        One lab clock: its scheduled start would otherwise hold every robot's physics, and the
        others' drives it waits for with them.
        """
        if self.scheduled and not self.idle:
            self.idle = why
            idle = getattr(self.lab, "starts_idle", None)
            if idle is not None:
                idle()

    def resume(self, at: float | None) -> None:
        """(Under the lock.) Another robot, whose next start is at lab time ``at``, ended the wait.

        The lab holds for this robot's start again from ``at`` on (the other's start, where the
        lab holds anyway), so its drive starts there whatever the wall clock did meanwhile.
        """
        if not self.idle:
            return
        self.idle = ""
        if at is not None:
            self.resumed_at = at if self.resumed_at is None else max(self.resumed_at, at)
        pending = getattr(self.lab, "starts_pending", None)
        if pending is not None:
            pending(at)

    def hold_from(self, at: float) -> None:
        """(Under the lock.) Not idle: its next drive starts at lab time ``at``, not before."""
        self.resumed_at = at if self.resumed_at is None else max(self.resumed_at, at)
        pending = getattr(self.lab, "starts_pending", None)
        if pending is not None:
            pending(at)

    def align_first_start(self) -> None:
        """Deterministic mode, several robots: every first drive at one lab time.

        Each robot's schedule begins when its message reaches the lab, so which robot's first
        start comes first, and by how much, depends on the wall clock (0.1 s apart in one run,
        together in the other); the rounds align the robots only from the second round on.
        Each robot waits here, idle, until every robot in the fleet knows its first start; the
        robot completing the set (not idle: its own start holds the lab, so the lab cannot pass
        the others' starts meanwhile) names the latest of them, ``T``, for all: every first
        drive starts at ``T``. A robot joining later, or a lab that does not say when the
        schedule starts (not the simulated lab), does not wait.
        """
        fleet = self.fleet
        begun = getattr(self.lab, "schedule_begun", None)
        if begun is None or fleet.rounds is None or len(fleet.robots) < 2:
            return
        answer = begun()
        start = answer.get("start") if answer else None
        with fleet.changed:
            if fleet.first_start_named:
                return
            fleet.first_starts[self.robot] = None if start is None else float(start)
            while not fleet.stopping() and self.robot in fleet.dispatcher.robots:
                if fleet.first_start_named:
                    break  # resumed by the robot that named it
                active = fleet.dispatcher.robots
                if all(r in fleet.first_starts for r in active):
                    fleet.first_start_named = True
                    known = [s for r, s in fleet.first_starts.items()
                             if r in active and s is not None]  # fmt: skip
                    at = max(known) if known else None
                    for member in fleet.robots.values():
                        if member is not self:
                            member.resume(at)
                    if at is not None:
                        self.hold_from(at)
                    self.log.info("first drives of the fleet at t="
                                  + ("(not known)" if at is None else f"{at:.3f} s") + " "
                                  + str({r: fleet.first_starts[r] for r in active}))  # fmt: skip
                    fleet.changed.notify_all()
                    break
                self.go_idle("start")
                fleet.changed.wait(0.2)
            self.idle = ""

    def health(self, settle: float = 0.0) -> str:
        """The lab's failed part ("" when every part looks up), awaited ``settle`` wall s."""
        check: Callable[[], str] | None = getattr(self.lab, "failed_part", None)
        if check is None:
            return ""
        deadline = time.monotonic() + settle
        while True:
            failed = check()
            if failed or time.monotonic() >= deadline or self.fleet.stopping():
                return failed
            time.sleep(0.1)

    def measure(self, spec: TrialSpec) -> TrialOutcome:
        """As one robot's; a failure whose cause is a dead part is this robot lost (LabStopped)."""
        outcome = super().measure(spec)
        if outcome.status in (Status.TRACKING_LOST, Status.DRIVER_FAULT):
            failed = self.health(HEALTH_SETTLE_S)
            if failed:
                raise LabStopped(f"{failed} (after {outcome.status_detail or 'the drive'})")
        return outcome

    def stopped_trial(self, spec: TrialSpec, exc: LabStopped, close: bool = True) -> TrialRecordData:
        """Planner interrupted: aborted as one robot's; else this robot is lost, the slot retried."""
        if self.fleet.stopping():
            return super().stopped_trial(spec, exc, close)
        record = self.fleet.lose(self, exc.cause)
        assert record is not None
        if close and self.record:
            self.lab.close_recording(spec, Status.ABORTED, record.status_detail)
        self.log_progress(record)
        return record

    def finish_trial(self, spec: TrialSpec, outcome: TrialOutcome,
                     close: bool = True) -> TrialRecordData:  # fmt: skip
        """Tell the dispatcher, checkpoint, append the record (under the lock), close the bag."""
        record = self.fleet.tell(outcome, self)
        self.mark("checkpoint")
        if close and self.record:
            reason = outcome.status_detail if outcome.status == Status.ABORTED else ""
            self.lab.close_recording(spec, outcome.status, reason)
            self.mark("close sent")
        self.log_progress(record)
        return record

    def recentre(self, before: TrialSpec) -> None:
        """As one robot's; in rounds after the walks of the robots before it (robot order)."""
        fleet, rounds = self.fleet, self.fleet.rounds
        if rounds is None:
            return super().recentre(before)
        with fleet.changed:
            while not rounds.recentre_turn(self.robot, fleet.dispatcher.robots) and not (
                fleet.stopping()
            ):
                self.go_idle("turn")
                fleet.changed.wait(0.2)
            self.idle = ""  # resumed by the robot before it (or the run stops)
        try:
            super().recentre(before)
        finally:
            with fleet.changed:
                rounds.recentred.add(self.robot)
                at = self.next_start()  # its drive comes next: the lab holds there
                for member in fleet.robots.values():
                    if member.idle == "turn" and rounds.recentre_turn(member.robot,
                                                                      fleet.dispatcher.robots):  # fmt: skip
                        member.resume(at)
                fleet.changed.notify_all()

    def recentre_step(self, before: TrialSpec, parameters: tuple[int, int, int],
                      duration: float) -> TrialOutcome:  # fmt: skip
        """One re-centring drive, its step number the fleet's next (one ``recentre/`` folder)."""
        with self.fleet.lock:
            self.recentre_steps = self.fleet.recentre_next
            self.fleet.recentre_next += 1
        return super().recentre_step(before, parameters, duration)

    def repertoire_so_far(self) -> tuple[list[tuple[int, int, int]], list[tuple[float, float, float]]]:  # fmt: skip
        """The elites this robot walks back with: the shared archives', or (``per_robot``) its own.

        Read under the lock (other robots tell meanwhile); one behavior per parameter set.
        """
        with self.fleet.lock:
            if self.fleet.dispatcher.archive_scope != "per_robot":
                return super().repertoire_so_far()
            found: dict[tuple[int, int, int], tuple[float, float, float]] = {}
            archives = self.fleet.dispatcher.robot_archives(self.robot)
            for arm in sorted(archives):
                for e in archives[arm].elites():
                    found.setdefault(tuple(e.parameters), (e.dx, e.dy, e.dpsi))  # type: ignore[arg-type]
            return list(found), list(found.values())

    def log_progress(self, r: TrialRecordData) -> None:
        """One robot's line (slots done: the fleet's)."""
        with self.fleet.lock:
            super().log_progress(r)

    def prepare(self) -> None:
        """As a one-robot run starts: this robot's schedule of drive starts, its pose tracking."""
        if self.lab_schedule:
            schedule = getattr(self.lab, "schedule_starts", None)
            if schedule is None or not schedule(self.experiment.config.cooldown):
                self.log.warning("lab_schedule: the lab does not schedule this robot's drive "
                                 "starts (not the simulated lab?); cooldowns on the lab clock")  # fmt: skip
                self.lab_schedule = False
            self.scheduled = self.lab_schedule
            if self.scheduled:
                self.align_first_start()
        if self.recentring is not None and getattr(self.lab, "pose_at", None) is None:
            self.log.warning("re-centring: the lab tracks no pose (not the graph?): off")
            self.recentring = None

    def release_schedule(self) -> None:
        """No drive of this robot is coming (idle, lost, done): the lab stops holding for it.

        One lab clock: a scheduled start nobody drives at would hold every robot's physics.
        """
        if self.scheduled:
            self.scheduled = False
            self.lab.schedule_starts(0.0)  # type: ignore[attr-defined]

    def resume_schedule(self) -> None:
        """A trial again after idling: the schedule anew (the lab puts the robot at its start)."""
        if self.lab_schedule and not self.scheduled:
            self.scheduled = True
            self.ready_at, self.resumed_at, self.idle = None, None, ""
            self.lab.schedule_starts(self.experiment.config.cooldown)  # type: ignore[attr-defined]

    def work(self, stopped: Callable[[], bool]) -> None:
        """Take trials until the budget is done, this robot is lost, or ``stopped()``."""
        fleet = self.fleet
        try:
            self.prepare()
            while not stopped():
                failed = self.health()
                if failed:
                    fleet.lose(self, f"{failed} (before its next trial)")
                    return
                spec = fleet.next_spec(self.robot, stopped, idle=self.release_schedule)
                if spec is None:
                    break
                if not spec.skip:
                    self.resume_schedule()
                self.run_trial(spec)
            self.release_schedule()
            self.rest()  # done: whatever follows finds the robot at rest
        except LabStopped as exc:
            if not self.lost:
                fleet.lose(self, exc.cause)
        finally:
            with contextlib.suppress(Exception):  # a lost robot's lab must not hold the others
                self.release_schedule()


class FleetRunner:
    """Runs one new experiment in its folder on several robots' labs at once (see the module).

    ``labs``: robot name (its namespace) -> its lab; ``recentring(robot)``: that robot's
    re-centring policy (each robot walks back on its own, in its own arena). The other arguments are
    :class:`~tensegrity_qd.lab.ExperimentRunner`'s.
    """

    def __init__(
        self,
        labs: Mapping[str, Lab],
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
        recentring: Callable[[str], Recentring] | None = None,
        on_recentre: Callable[[TrialSpec, TrialOutcome], None] | None = None,
        joinable: Callable[[str], str] | None = None,
        join_period: float = 2.0,
        join_timeout: float = 60.0,
        archive_scope: str = "shared",
    ) -> None:
        """Open a new experiment folder; ConfigurationError names what a fleet cannot run.

        ``joinable`` (None: no robot joins mid-run) and ``archive_scope`` (``shared`` or
        ``per_robot``, :class:`FleetDispatcher`): see the module.
        """
        if not labs:
            raise ConfigurationError("a fleet needs at least one robot")
        if archive_scope not in ARCHIVE_SCOPES:
            raise ConfigurationError(f"archive_scope must be one of {list(ARCHIVE_SCOPES)} "
                                     f"(one archive per arm, or each robot its own), got "
                                     f"{archive_scope!r}")  # fmt: skip
        self.log: Logger = log or _Quiet()
        self.folder = ExperimentFolder.open(Path(results_dir), config, experiment_id,
                                            {**(extra or {}), "robots": list(labs)})  # fmt: skip
        interrupted = self._load_in_flight() if self.folder.resumed else []
        try:
            self.dispatcher = FleetDispatcher(self.experiment, list(labs), archive_scope,
                                              interrupted)  # fmt: skip
        except ValueError as exc:
            raise ConfigurationError(f"cannot resume {self.folder.path}: {exc}"
                                     if self.folder.resumed else str(exc)) from exc  # fmt: skip
        self.interrupted = interrupted
        self.lock = threading.RLock()
        self.changed = threading.Condition(self.lock)
        self.on_record = on_record
        self.report = report
        self.stop_cause = ""
        self._stopped: Callable[[], bool] = lambda: False
        self.recentre_next = 0  # the next re-centring step's number (every robot's)
        self._stalled_since: float | None = None  # only a lost robot's re-runs left (monotonic)
        # deterministic mode (the lab's schedule): trials in rounds, told in slot order
        self.rounds = LockstepRounds(list(labs)) if lab_schedule else None
        self._told: dict[int, TrialRecordData] = {}  # a round's records, for their robots
        # deterministic mode: each robot's first scheduled start (lab s; None: not known), and
        # whether the fleet's first start (the latest of them) was named
        self.first_starts: dict[str, float | None] = {}
        self.first_start_named = False
        self.joinable, self.join_period, self.join_timeout = joinable, join_period, join_timeout
        self.robots = {
            robot: _RobotRunner(self, robot, lab, record=record, log=_Prefixed(self.log, robot),
                                fault_margin=fault_margin, report=False, open_lead=open_lead,
                                lab_schedule=lab_schedule,
                                recentring=recentring(robot) if recentring is not None else None,
                                on_recentre=on_recentre)
            for robot, lab in labs.items()
        }  # fmt: skip

    @property
    def experiment(self) -> Scheduler:
        """The scheduler (one shared archive per arm)."""
        return self.folder.experiment

    def _load_in_flight(self) -> list[tuple[str, TrialSpec]]:
        """The trials a cut run left running (``in_flight.json``), none recorded since."""
        path = self.folder.path / IN_FLIGHT
        if not path.exists():
            return []
        try:
            items = json.loads(path.read_text())
            specs = [(str(x["robot"]), TrialSpec.from_mapping(x["spec"])) for x in items]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigurationError(f"cannot resume {self.folder.path}: {path} is unreadable "
                                     f"({exc!r})") from exc  # fmt: skip
        recorded = {r.trial_id for r in self.experiment.records}
        return [(robot, spec) for robot, spec in specs if spec.trial_id not in recorded]

    def save(self) -> None:
        """Checkpoint and the trials in flight (under the lock): durable before anything moves."""
        with self.lock:
            self.folder.save()
            save_json_atomic(self.folder.path / IN_FLIGHT, [
                {"robot": robot, "spec": spec.to_dict()}
                for robot, spec in self.dispatcher.in_flight.values()])  # fmt: skip

    def tell_interrupted(self) -> None:
        """A resume: the trials the cut run left running, recorded aborted (bags repaired)."""
        first = next(iter(self.robots.values()))
        for robot, spec in self.interrupted:
            outcome = first.interrupted_outcome(spec, f" ({robot}; its slot is retried)")
            with self.changed:
                self._recorded(self.dispatcher.tell(outcome))
        self.interrupted = []
        if first.record:
            first.repair_left_bags()

    def stopping(self) -> bool:
        """The run is being stopped (the planner interrupted), not a robot lost."""
        return self._stopped()

    # -- under the lock ---------------------------------------------------------------------
    def next_spec(self, robot: str, stopped: Callable[[], bool],
                  idle: Callable[[], None] = lambda: None) -> TrialSpec | None:  # fmt: skip
        """The next trial of ``robot`` (waits while the budget's last slots run elsewhere).

        ``idle()`` is called once before such a wait (outside the lock). In rounds (deterministic
        mode) its spec of the round, the next round opened once the last one is told.
        """
        waited = False
        while True:
            with self.changed:
                if stopped() or robot not in self.dispatcher.robots:
                    return None
                if self.rounds is None:
                    spec = self.dispatcher.ask([robot]).get(robot)
                else:
                    self._end_round()
                    if self.rounds.closed(self.dispatcher.robots):
                        self.rounds.open(self.dispatcher.robots, self.dispatcher.ask)
                        self.changed.notify_all()
                    spec = self.rounds.take(robot)
                if spec is not None:
                    self._stalled_since = None
                    self.save()
                    return spec
                if self.dispatcher.done or self._stalled_out():
                    return None
                if waited:
                    self.changed.wait(0.2)  # a slot may come back for a retry
                    continue
            waited = True
            idle()

    def _stalled_out(self) -> bool:
        """(Under the lock.) Only a lost robot's re-runs are left, and it did not come back.

        At once without ``joinable``; else after ``join_timeout`` wall s.
        """
        if not self.dispatcher.stalled():
            self._stalled_since = None
            return False
        now = time.monotonic()
        if self._stalled_since is None:
            self._stalled_since = now
        return self.joinable is None or now - self._stalled_since > self.join_timeout

    def _recorded(self, record: TrialRecordData) -> TrialRecordData:
        self.save()
        self.folder.append(record)
        if self.on_record is not None:
            self.on_record(record, self.experiment)
        self.changed.notify_all()
        return record

    def tell(self, outcome: TrialOutcome, member: _RobotRunner | None = None) -> TrialRecordData:
        """Record a finished trial (checkpoint and trials.jsonl once).

        In rounds: held back until every robot of the round has its outcome (or the run stops),
        then the round's told in slot order; returns this trial's record then. ``member`` (the
        robot telling) is idle on the lab while it waits; the one that closes the round resumes
        the others from its own next start.
        """
        with self.changed:
            if self.rounds is None or not self.rounds.holds(outcome.trial_id):
                return self._recorded(self.dispatcher.tell(outcome))
            self.rounds.hold(outcome)
            while outcome.trial_id not in self._told:
                self._end_round(member)
                if outcome.trial_id not in self._told:
                    if member is not None:
                        member.go_idle("round")
                    self.changed.wait(0.2)
            if member is not None:
                member.idle = ""  # resumed by the robot that closed the round (or stopped)
            return self._told.pop(outcome.trial_id)

    def _end_round(self, closer: _RobotRunner | None = None) -> None:
        """Tell the round's held outcomes in slot order once it is closed (or the run stops).

        The robots waiting for it are resumed on the lab from ``closer``'s next start (its drive
        comes next, so the lab holds there; None: at once).
        """
        assert self.rounds is not None
        if self.rounds.held and (self.rounds.closed(self.dispatcher.robots) or self.stopping()):
            for held in self.rounds.release():
                self._told[held.trial_id] = self._recorded(self.dispatcher.tell(held))
            at = closer.next_start() if closer is not None else None
            for member in self.robots.values():
                if member.idle == "round" and member is not closer:
                    member.resume(at)
            self.changed.notify_all()

    def lose(self, member: _RobotRunner, cause: str) -> TrialRecordData | None:
        """``member``'s robot dropped out: its trial (if any) recorded ABORTED naming it."""
        with self.changed:
            if member.lost:
                return None
            member.lost = cause
            record = self.dispatcher.lose(member.robot, cause)
            left = ", ".join(self.dispatcher.robots) or "none"
            self.log.error(f"robot {member.robot} lost: {cause}; "
                           + ("its trial is retried by another robot; " if record else "")
                           + f"robots left: {left}"
                           + ("; it rejoins when it is up again (allow_join)"
                              if self.joinable is not None else ""))  # fmt: skip
            self.fleet_event("lost", member.robot, cause)
            if record is None:
                self.changed.notify_all()
                return None
            return self._recorded(record)

    # -- the run ------------------------------------------------------------------------------
    def fleet_event(self, event: str, robot: str, cause: str = "") -> None:
        """One line of ``robots.jsonl``: the fleet changed (under the lock)."""
        with self.lock:
            line = {"event": event, "robot": robot, "time": round(time.time(), 3),
                    "records": len(self.experiment.records), "cause": cause}  # fmt: skip
            with (self.folder.path / ROBOTS_LOG).open("a") as f:
                f.write(json.dumps(line) + "\n")

    def join(self, robot: str) -> None:
        """``robot`` (absent at the start or lost) is up: it takes trials from now on."""
        member = self.robots[robot]
        with self.changed:
            self.dispatcher.join(robot)
            if self.rounds is not None:  # its aborted trial of the open round is told already
                self.rounds.forget(robot)
            member.lost = ""
            self.log.info(f"robot {robot} joined: its pre-flight passed after "
                          f"{len(self.experiment.records)} records; robots now "
                          f"{', '.join(self.dispatcher.robots)}")  # fmt: skip
            self.fleet_event("joined", robot)
            self.changed.notify_all()

    def run(self, stopped: Callable[[], bool] = lambda: False,
            absent: Mapping[str, str] | None = None) -> bool:  # fmt: skip
        """Run every robot to the end of the budget; False when stopped or every robot was lost.

        ``absent``: robots not up at the start -> why (they join when ``joinable`` says so).
        """
        self._stopped = stopped
        exp = self.experiment
        absent = dict(absent or {})
        up = [r for r in self.robots if r not in absent]
        if self.folder.resumed:
            self.tell_interrupted()
        self.log.info(f"experiment {exp.experiment_id} ({exp.config.protocol}) "
                      + (f"resumed at {len(exp.records)} trials" if self.folder.resumed else
                         "starting") + f" on {len(up)} robots ({', '.join(up)}); folder "
                      f"{self.folder.path}"
                      + (f"; not up yet: {', '.join(absent)}" if absent else ""))  # fmt: skip
        for robot in self.robots:
            if robot in absent:
                with self.lock:
                    self.dispatcher.lose(robot, absent[robot])  # no trial yet: none aborted
                    self.robots[robot].lost = absent[robot]
                self.fleet_event("absent", robot, absent[robot])
            else:
                self.fleet_event("up", robot)
        threads = {r: self._start(r) for r in up}
        if self.joinable is not None:
            self._watch_joins(threads, stopped)
        for t in list(threads.values()):
            t.join()
        if not self.dispatcher.done:
            lost = [f"{r}: {m.lost}" for r, m in self.robots.items() if m.lost]
            self.stop_cause = ("every robot was lost: " + "; ".join(lost)) if not stopped() else (
                "planner interrupted")  # fmt: skip
            stalled = self.dispatcher.stalled()
            if stalled and not stopped():
                why = "; ".join(f"{r}: {self.robots[r].lost if r in self.robots else 'not here'}"
                                for r in stalled)  # fmt: skip
                self.stop_cause = (f"the re-evaluation waits for robot(s) {', '.join(stalled)} "
                                   f"({why}): archive_scope per_robot re-runs each robot's "
                                   "elites on that robot; run the experiment again with it "
                                   "to finish")  # fmt: skip
            self.log.info(f"experiment stopped: {self.stop_cause}; checkpoint kept")
            return False
        if self.report:
            self.write_report()
        per_robot = ", ".join(f"{r} {len(rs)}" for r, rs in records_by_robot(exp.records).items())
        self.log.info(f"experiment {exp.experiment_id} done: {len(exp.records)} trials "
                      f"({per_robot})")  # fmt: skip
        return True

    def _start(self, robot: str) -> threading.Thread:
        thread = threading.Thread(target=self.robots[robot].work, args=(self._stopped,),
                                  name=f"robot-{robot}", daemon=True)  # fmt: skip
        thread.start()
        return thread

    def _watch_joins(self, threads: dict[str, threading.Thread], stopped: Callable[[], bool]) -> None:
        """Until the budget is done: take in each robot that is up again (see the module)."""
        assert self.joinable is not None
        alone_since: float | None = None  # no robot left since (monotonic)
        while not stopped():
            with self.lock:
                if self.dispatcher.done:
                    return
            working = [r for r, t in threads.items() if t.is_alive()]
            for robot, member in self.robots.items():
                if not member.lost or robot in working or stopped():
                    continue
                try:
                    why = self.joinable(robot)
                except LabStopped:
                    return
                if not why:
                    self.join(robot)
                    threads[robot] = self._start(robot)
                    working.append(robot)
            if working:
                alone_since = None
            elif alone_since is None:
                alone_since = time.monotonic()
            elif time.monotonic() - alone_since > self.join_timeout:
                self.log.error(f"no robot left and none came back within {self.join_timeout:.0f} s")
                return
            time.sleep(self.join_period)

    def write_report(self) -> None:
        """Table I of the shared archive, then one per robot; logs, never raises."""
        exp, out = self.experiment, self.folder.report_dir
        c = exp.config
        if not isinstance(c, ExperimentConfig):  # a repeatability study: its own report
            next(iter(self.robots.values())).write_report()
            return
        try:
            from tensegrity_qd.analysis import (
                rerun_markdown,
                rerun_rows,
                table_markdown,
                table_one,
                write_report,
            )

            paths = write_report(exp.records, out, c.grid, c.protocol, archive=c.archive,
                                 archive_options=c.archive_options)  # fmt: skip
            rows = table_one(exp.records, c.grid, c.protocol, c.archive, c.archive_options)
            own = self.dispatcher.archive_scope == "per_robot"
            text = ("Table I (every robot's trials pooled; each robot explored its own archive: "
                    "archive_scope per_robot)\n" if own else
                    "Table I (shared archive, every robot)\n") + table_markdown(rows)  # fmt: skip
            for robot, records in records_by_robot(exp.records).items():
                # shared: its search trials (the shared archive's re-runs: the table below)
                mine = [r for r in records if own or r.phase != PHASE_REEVAL]
                rows = table_one(mine, c.grid, c.protocol, c.archive, c.archive_options)
                what = "its own archive" if own else "its own trials"
                text += f"\n\nTable I, robot {robot} ({what})\n" + table_markdown(rows)
            reruns = rerun_markdown(rerun_rows(exp.records, c.grid, c.protocol, c.archive,
                                               c.archive_options, self.dispatcher.archive_scope))  # fmt: skip
            if reruns:
                text += "\n\nRe-evaluation per robot\n" + reruns
            self.log.info(text)
            self.log.info(f"report written: {paths.table_md.parent}")
        except Exception as exc:
            self.log.error(f"report failed: {type(exc).__name__}: {exc}")
