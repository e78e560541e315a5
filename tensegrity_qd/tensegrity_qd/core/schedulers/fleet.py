"""Several robots, one experiment: batched ask, asynchronous tell (asynchronous MAP-Elites).

:class:`FleetDispatcher` drives one :class:`~tensegrity_qd.core.schedulers.base.Scheduler` (any
protocol, one shared archive per arm: the paper's method is one archive filled by every trial of
an arm, so robots exploring together fill it together) for N robots at once:

* ``ask(free_robots)`` is pyribs-style batched: one spec per free robot, all proposed from the
  archive as it is now (a slot's random parameters still come from ``default_rng([seed, slot])``,
  the same as one robot's run; an emitter's parent is drawn from the archive at ask time).
* ``tell(outcome)`` takes results in any order, as each robot finishes; the record names the robot.
* Fair arms: a robot takes, among the next ``len(robots)`` slots of the plan (a failed slot's retry
  first), the one whose arm it has run least, so with the paper's interleaving every robot runs
  both arms equally and no arm is confounded with one hand-built robot.
* A robot lost mid-trial (``lose``): its trial is recorded ABORTED with the cause and its slot is
  retried by another robot (an abort does not count against ``max_retries``); the others go on.
  ``join`` adds a robot (a new one, or a lost one back: its arm counts and archives kept).
* ``archive_scope``: ``shared`` (default: the fleet pools every trial of an arm into one archive,
  so N robots fill one repertoire N times faster; mutation parents come from any robot's elites)
  or ``per_robot`` (the paper's method applied to each robot: each robot's trials fill its own
  archive per arm (:meth:`robot_archives`), its mutation parents come from its own elites and its
  emitter learns from its own trials only; ``new_elite`` in a record is its robot's archive's).
  Either way the scheduler's archives hold every trial (the pooled view: checkpoint, /qd/query;
  a robot's own ``/robot_i/qd/query`` answers from :meth:`robot_archives`)
  and the budget (slots) is the fleet's.

Resuming: a scheduler restored from a fleet's checkpoint (its records in tell order) gives the
dispatch as it stood (:meth:`FleetDispatcher._restore`): slots consumed, slots waiting for a retry
(their attempt and abort counts), fresh slots never asked, each robot's arm counts and (per_robot)
its own archives; ``in_flight`` (robot, spec) pairs are the trials that were running when the run
was cut (saved beside the checkpoint): they are running again, to be told (ABORTED) first.

The re-evaluation phase (``reeval_k``, the corrected archive): once every search slot is
consumed and nothing runs (the final archive), the plan of re-runs is fixed
(:meth:`Scheduler.fix_reeval`, kept in the checkpoint) and its slots are dispatched like any
other, counted in the budget, retried on failure, aborted and retried when a robot is lost.
Which robot re-runs an elite depends on ``archive_scope``:

* ``per_robot``: an elite is re-run on its own robot only (each robot's corrected archive says
  what that hand-built robot repeats); the robots' elites alternate in the plan
  (:func:`~tensegrity_qd.core.corrected.reeval_order_by_robot`, a budget shared evenly). A lost
  robot's re-runs wait for it (:meth:`stalled` names it when nothing else is left).
* ``shared``: the fleet's one repertoire is what any of its robots is asked to run, so its
  correction asks every robot: a free robot takes the first re-run slot (retries first) of an
  elite it has re-run (OK) fewer than ``ceil(k / N)`` times (N: robots in the fleet now), so an
  elite's ``k`` re-runs land on ``k`` distinct robots when ``k <= N`` (every robot ``k / N``
  times when more); its median is then the fleet's behavior, not one lucky robot's. At the
  phase's end a robot rather waits for another than re-run an elite twice.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from tensegrity_qd.core.archive import Archive, EliteEntry
from tensegrity_qd.core.corrected import reeval_order, reeval_order_by_robot
from tensegrity_qd.core.records import (
    ARM_SHARED,
    PHASE_REEVAL,
    Status,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
)
from tensegrity_qd.core.schedulers.base import Scheduler
from tensegrity_qd.core.variation import below_threshold

ARCHIVE_SCOPES = ("shared", "per_robot")


@dataclass(frozen=True)
class _Retry:
    """A slot waiting for another attempt (same parameters, as one robot's retry)."""

    slot: int
    attempt: int
    aborts: int
    parameters: tuple[int, int, int]
    parent: int | None


class FleetDispatcher:
    """Batched ask / asynchronous tell of one scheduler over several robots."""

    def __init__(self, scheduler: Scheduler, robots: Iterable[str], archive_scope: str = "shared",
                 in_flight: Sequence[tuple[str, TrialSpec]] = ()) -> None:  # fmt: skip
        """``robots``: their names (namespaces); ValueError naming an unsupported set-up.

        A scheduler with records is resumed (see the module); ``in_flight``: its trials that
        were running when its run was cut.
        """
        if archive_scope not in ARCHIVE_SCOPES:
            raise ValueError(f"archive_scope must be one of {list(ARCHIVE_SCOPES)}, "
                             f"got {archive_scope!r}")  # fmt: skip
        self.archive_scope = archive_scope
        #: per_robot: each robot's own scheduler state (its stores, emitters, records)
        self.own: dict[str, Scheduler] = {}
        if scheduler.pending is not None:
            raise ValueError("a fleet resumes a fleet's experiment (this one has the pending "
                             "trial of a one-robot run: resume it with one robot)")  # fmt: skip
        if scheduler.reeval_k > 0 and not scheduler.reeval_fixed:
            if any(r.phase == PHASE_REEVAL for r in scheduler.records):
                raise ValueError("a fleet resumes a fleet's re-evaluation (this experiment has "
                                 "a one-robot run's re-evaluation records: resume it with one "
                                 "robot)")  # fmt: skip
            scheduler.fix_reeval(None)  # the fleet's plan, once its search is over
        self.scheduler = scheduler
        self.robots: list[str] = []
        self.arms_run: dict[str, Counter[str]] = {}
        for robot in robots:
            self.join(robot)
        if not self.robots:
            raise ValueError("a fleet needs at least one robot")
        self.next_slot = 0  # first slot never asked
        self.next_trial_id = 0
        self.retries: list[_Retry] = []  # in slot order
        self.in_flight: dict[int, tuple[str, TrialSpec]] = {}  # trial id -> (robot, spec)
        self.consumed: set[int] = set()
        self._state: dict[int, tuple[int, int]] = {}  # trial id -> (attempt, aborts) of its slot
        self._asked_ahead: set[int] = set()  # fresh slots asked before an earlier one
        #: (robot, arm, elite trial id) -> OK re-runs of that arm's elite on that robot
        self.reran: Counter[tuple[str, str, int]] = Counter()
        if scheduler.records or in_flight:
            self._restore(in_flight)
        self._open_reevaluation()

    def _restore(self, in_flight: Sequence[tuple[str, TrialSpec]]) -> None:
        """The dispatch of a resumed experiment, from its records (tell order) and ``in_flight``.

        Each slot's attempts replay the scheduler's rule (an abort does not count against
        ``max_retries``); a slot not consumed whose last trial failed waits for its retry unless
        that retry is in flight.
        """
        s = self.scheduler
        asked: set[int] = set()
        last: dict[int, TrialRecordData] = {}
        aborts: Counter[int] = Counter()
        for r in s.records:
            asked.add(r.slot)
            last[r.slot] = r
            if r.status == Status.ABORTED:
                aborts[r.slot] += 1
            if r.robot:
                self.arms_run.setdefault(r.robot, Counter())[r.arm] += 1
                if r.phase == PHASE_REEVAL and r.status == Status.OK and r.parent_trial_id is not None:
                    self.reran[(r.robot, r.arm, r.parent_trial_id)] += 1
            if self.archive_scope == "per_robot" and r.robot:
                if r.robot not in self.own:
                    self.own[r.robot] = type(s)(s.config, s.experiment_id)  # type: ignore[arg-type]
                self._tell_own(self.own[r.robot], r)
        running = {spec.slot for _, spec in in_flight}
        for k, r in sorted(last.items()):
            consumed = r.status in (Status.OK, Status.SKIPPED) or (
                r.status != Status.ABORTED and r.attempt - aborts[k] >= s.config.max_retries)
            if consumed:
                self.consumed.add(k)
            elif k not in running:
                self.retries.append(_Retry(k, r.attempt + 1, aborts[k], r.parameters,
                                           r.parent_trial_id))  # fmt: skip
        recorded = {r.trial_id for r in s.records}
        for robot, spec in in_flight:
            if spec.trial_id in recorded:
                raise ValueError(f"trial {spec.trial_id} is both recorded and in flight")
            asked.add(spec.slot)
            self.in_flight[spec.trial_id] = (robot, spec)
            self._state[spec.trial_id] = (spec.attempt, aborts[spec.slot])
            self.arms_run.setdefault(robot, Counter())[spec.arm] += 1
        if s.reeval_robots is not None:  # the checkpoint's plan: the one its records imply
            stored = [(arm, e.trial_id) for arm, e in s.reeval_plan()]
            implied = self._plan()
            if stored != [(arm, e.trial_id) for arm, e, _ in implied] or (
                    s.reeval_robots != [robot for _, _, robot in implied]):  # fmt: skip
                raise ValueError("the checkpoint's re-evaluation plan differs from the one its "
                                 "records imply")  # fmt: skip
        ids = [r.trial_id for r in s.records] + list(self.in_flight)
        self.next_trial_id = max(ids, default=-1) + 1
        self.next_slot = next(k for k in range(self.total_slots + 1) if k not in asked)
        self._asked_ahead = {k for k in asked if k > self.next_slot}
        s._slot = self.next_slot

    # -- robots ---------------------------------------------------------------------------
    def join(self, robot: str) -> None:
        """Add a robot (it gets trials from the next ask on)."""
        if robot in self.robots:
            raise ValueError(f"robot {robot!r} is already in the fleet")
        self.robots.append(robot)
        self.arms_run.setdefault(robot, Counter())
        if self.archive_scope == "per_robot" and robot not in self.own:
            s = self.scheduler
            self.own[robot] = type(s)(s.config, s.experiment_id)  # type: ignore[arg-type]

    def robot_archives(self, robot: str) -> dict[str, Archive]:
        """``robot``'s own archive of every arm (per_robot), else the shared ones."""
        if self.archive_scope == "per_robot":
            return self.own[robot].archives
        return self.scheduler.archives

    def busy(self, robot: str) -> TrialSpec | None:
        """The trial ``robot`` is running, if any."""
        return next((s for r, s in self.in_flight.values() if r == robot), None)

    def lose(self, robot: str, cause: str) -> TrialRecordData | None:
        """``robot`` dropped out: its trial (if any) is recorded ABORTED naming the cause.

        The slot is retried by another robot; the lost robot gets no more trials.
        """
        if robot not in self.robots:
            raise ValueError(f"robot {robot!r} is not in the fleet")
        self.robots.remove(robot)
        spec = self.busy(robot)
        if spec is None:
            return None
        return self.tell(TrialOutcome(spec.trial_id, Status.ABORTED,
                                      status_detail=f"robot {robot} lost: {cause}"))  # fmt: skip

    # -- ask / tell -----------------------------------------------------------------------
    @property
    def total_slots(self) -> int:
        """Budget slots of the experiment: the search's, then (once fixed) its re-runs."""
        return self.scheduler.total_slots

    @property
    def reeval_open(self) -> bool:
        """The re-evaluation plan is fixed (False also without a re-evaluation phase)."""
        return self.scheduler.reeval_robots is not None

    @property
    def done(self) -> bool:
        """Every slot consumed (the re-evaluation's too), nothing running."""
        waiting = self.scheduler.reeval_k > 0 and not self.reeval_open
        return len(self.consumed) >= self.total_slots and not self.in_flight and not waiting

    def _plan(self) -> list[tuple[str, EliteEntry, str]]:
        """(arm, elite, robot or "") of every re-run, from the final archive(s) (see the module)."""
        s = self.scheduler
        k, budget = s.reeval_k, int(getattr(s.config, "reeval_budget", 0))
        if self.archive_scope == "per_robot":
            own = {robot: self.own[robot].archives for robot in sorted(self.own)}
            return reeval_order_by_robot(own, k, budget)
        return [(arm, e, "") for arm, e in reeval_order(s.archives, k, budget)]

    def _open_reevaluation(self) -> None:
        """Fix the re-evaluation plan once every search slot is consumed and nothing runs."""
        s = self.scheduler
        if s.reeval_k < 1 or self.reeval_open or self.in_flight:
            return
        if len(self.consumed) < s.config.total_slots:
            return
        s.fix_reeval(self._plan())

    def robot_of_slot(self, k: int) -> str:
        """The robot slot ``k`` is bound to ("": any; per_robot re-runs: the elite's robot)."""
        search = self.scheduler.config.total_slots
        robots = self.scheduler.reeval_robots
        return robots[k - search] if k >= search and robots is not None else ""

    def stalled(self) -> list[str]:
        """The lost robots the rest of the budget waits for, when no robot here can go on.

        (per_robot: a lost robot's re-runs are its own.) Empty while anything runs or a robot
        in the fleet has a slot to take.
        """
        if self.done or self.in_flight or any(self._candidates(r) for r in self.robots):
            return []
        fresh = [k for k in range(self.next_slot, self.total_slots) if k not in self._asked_ahead]
        bound = {self.robot_of_slot(k) for k in [*fresh, *(r.slot for r in self.retries)]}
        return sorted(r for r in bound if r and r not in self.robots)

    def ask(self, free: Sequence[str]) -> dict[str, TrialSpec]:
        """One spec per free robot (fewer when the budget runs out), from the archive as it is now.

        A robot that is busy or not in the fleet is refused (ValueError).
        """
        out: dict[str, TrialSpec] = {}
        for robot in free:
            if robot not in self.robots:
                raise ValueError(f"robot {robot!r} is not in the fleet")
            if self.busy(robot) is not None or robot in out:
                raise ValueError(f"robot {robot!r} is already running a trial")
            spec = self._ask_one(robot)
            if spec is not None:  # (per_robot re-runs: the next robot may have its own)
                out[robot] = spec
        return out

    def _may_rerun(self, robot: str, k: int) -> bool:
        """``robot`` may take re-run slot ``k`` (per_robot: its own; shared: see the module)."""
        bound = self.robot_of_slot(k)
        if bound:
            return bound == robot
        plan, elite = self.scheduler.slot_of(k)
        cap = -(-self.scheduler.reeval_k // max(1, len(self.robots)))
        return elite is None or self.reran[(robot, plan.arm, elite)] < cap

    def _candidates(self, robot: str) -> list[_Retry | int]:
        """The slots ``robot`` may take next: retries first, then the next fresh ones.

        In the re-evaluation phase: every remaining re-run slot it may take, in plan order.
        """
        if self.reeval_open:
            left = [k for k in range(self.next_slot, self.total_slots) if k not in self._asked_ahead]
            slots: list[_Retry | int] = [*self.retries, *left]
            return [c for c in slots
                    if self._may_rerun(robot, c.slot if isinstance(c, _Retry) else c)]  # fmt: skip
        window = max(1, len(self.robots))

        fresh: list[int] = []
        k = self.next_slot
        while k < self.total_slots and len(fresh) < window:
            if k not in self._asked_ahead:
                fresh.append(k)
            k += 1
        candidates: list[_Retry | int] = [*self.retries, *fresh]
        return candidates[:window]

    def _ask_one(self, robot: str) -> TrialSpec | None:
        s = self.scheduler
        candidates = self._candidates(robot)
        if not candidates:
            return None
        runs = self.arms_run[robot]

        def arm_of(c: _Retry | int) -> str:
            return s.slot_of(c.slot if isinstance(c, _Retry) else c)[0].arm

        # the search: the first of the least-run arm; a re-run: the first it may take
        choice = candidates[0] if self.reeval_open else min(candidates, key=lambda c: runs[arm_of(c)])
        if isinstance(choice, _Retry):
            self.retries.remove(choice)
            k, attempt, aborts = choice.slot, choice.attempt, choice.aborts
            plan, _ = s.slot_of(k)
            params, parent = choice.parameters, choice.parent
        else:
            k, attempt, aborts = choice, 0, 0
            self._skip_to(k)
            plan, checked = s.slot_of(k)
            s._slot = k  # the slot's own RNG stream: default_rng([seed, k])
            own = self.own.get(robot)
            if own is None:
                params, parent = s._propose(plan)
            else:  # from the robot's own archive and emitter
                own._slot = k
                params, parent = own._propose(plan)
            parent = checked if checked is not None else parent
        spec = TrialSpec(trial_id=self.next_trial_id, phase=plan.phase, arm=plan.arm,
                         parameters=params, skip=below_threshold(params, s.config.threshold),
                         parent_trial_id=parent, attempt=attempt, slot=k,
                         duration=plan.duration)  # fmt: skip
        self.next_trial_id += 1
        self.in_flight[spec.trial_id] = (robot, spec)
        self._state[spec.trial_id] = (attempt, aborts)
        self.arms_run[robot][plan.arm] += 1
        return spec

    def _skip_to(self, k: int) -> None:
        """Mark fresh slot ``k`` asked; next_slot moves past every slot asked so far."""
        if k == self.next_slot:
            self.next_slot += 1
            while self.next_slot in self._asked_ahead:
                self._asked_ahead.discard(self.next_slot)
                self.next_slot += 1
        else:
            self._asked_ahead.add(k)

    def skipped_outcome(self, spec: TrialSpec) -> TrialOutcome:
        """Outcome to tell for a spec with ``skip`` set (no robot time)."""
        return self.scheduler.skipped_outcome(spec)

    def tell(self, outcome: TrialOutcome) -> TrialRecordData:
        """Record a running trial's outcome (in any order).

        A failed or aborted slot is queued for another attempt, on whichever robot is free first.
        """
        if outcome.trial_id not in self.in_flight:
            raise ValueError(f"tell for trial {outcome.trial_id}, which is not running")
        robot, spec = self.in_flight.pop(outcome.trial_id)
        attempt, aborts = self._state.pop(outcome.trial_id)
        s = self.scheduler
        s._pending, s._slot, s._attempt, s._aborts = spec, spec.slot, attempt, aborts
        record = dataclasses.replace(s.tell(outcome), robot=robot)
        if record.phase == PHASE_REEVAL and record.status == Status.OK and (
                record.parent_trial_id is not None):  # fmt: skip
            self.reran[(robot, record.arm, record.parent_trial_id)] += 1
        own = self.own.get(robot)
        if own is not None:
            record = self._tell_own(own, record)
        s.records[-1] = record
        if s._slot > spec.slot:  # consumed (OK, skipped, or out of retries)
            self.consumed.add(spec.slot)
        else:
            retry = _Retry(spec.slot, s._attempt, s._aborts, spec.parameters, spec.parent_trial_id)
            self.retries = sorted([*self.retries, retry], key=lambda r: r.slot)
        s._slot = self.next_slot
        self._open_reevaluation()
        return record

    @staticmethod
    def _tell_own(own: Scheduler, record: TrialRecordData) -> TrialRecordData:
        """Add a record to its robot's own archives and emitters; ``new_elite`` theirs."""
        if record.status == Status.OK and record.phase != PHASE_REEVAL:
            targets = list(own.stores) if record.arm == ARM_SHARED else [record.arm]
            new = [own.stores[a].add(record.parameters, record.dx, record.dy, record.dpsi,
                                     record.trial_id).new_elite for a in targets]  # fmt: skip
            record = dataclasses.replace(record, new_elite=any(new))
        own.records.append(record)
        if record.phase != PHASE_REEVAL:  # re-runs check the final archive: no emitter learns
            own._tell_emitter(record)
        return record


def records_by_robot(records: Iterable[TrialRecordData]) -> dict[str, list[TrialRecordData]]:
    """The records of each robot (``""``: a one-robot run's), in record order."""
    out: dict[str, list[TrialRecordData]] = {}
    for r in records:
        out.setdefault(r.robot, []).append(r)
    return out
