"""A fleet's trials in rounds (deterministic mode): the same seed, the same fleet experiment.

Robots finish in an order the wall clock decides (a loaded machine, one robot's bag flush), so a
fleet that gives the next slot to whichever robot is free first and tells results as they come
has its slots, robots and archive (an emitter's parent, a re-centring walk's repertoire) depend on
that order. On the simulated lab's schedule (``lab_schedule``: each robot's drives start exactly
one cooldown after its previous end, in its own time) the fleet runs in rounds instead: a round
asks one spec per robot in the fleet's robot order (pyribs' batched ask), from the archive as the
previous round left it; a robot's result waits until every robot of the round has its own, then
the round is told in slot order. Which robot runs which slot, every parameter set and every record
then follow from the seed alone; the round's re-centring walks (before its trials) go one robot
after the other in robot order, so their steps are numbered and recorded alike. The cost: a robot done early in a round waits (its world frozen
at its scheduled start) for the round's slowest. A robot lost mid-round is the exception it is
(its trial aborted and told at once, its slot retried in a later round). ROS-free, no locking:
:class:`~tensegrity_qd.lab.fleet_runner.FleetRunner` holds its lock around every call.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence

from tensegrity_qd.core.records import TrialOutcome, TrialSpec


class LockstepRounds:
    """The open round: its specs (asked in robot order), who took them, the outcomes held back."""

    def __init__(self, order: Sequence[str]) -> None:
        self.order = list(order)  # the fleet's robot order (ties: the first robot asks first)
        self.number = 0  # rounds opened so far
        self.specs: dict[str, TrialSpec] = {}  # robot -> its spec of the open round
        self.taken: set[str] = set()
        self.held: dict[int, TrialOutcome] = {}  # trial id -> outcome, not told yet
        self.recentred: set[str] = set()  # robots past their re-centring in this round

    def closed(self, active: Collection[str]) -> bool:
        """Every robot of the round still in the fleet (``active``) has its outcome."""
        ids = {s.trial_id for r, s in self.specs.items() if r in active}
        return ids <= set(self.held)

    def open(self, active: Collection[str], ask: Callable[[list[str]], dict[str, TrialSpec]]
             ) -> dict[str, TrialSpec]:  # fmt: skip
        """A new round (the last one closed and told): one spec per active robot, in order."""
        if self.held:
            raise RuntimeError("a round opened before the last one was told")
        free = [r for r in self.order if r in active]
        free += sorted(r for r in active if r not in self.order)  # joined, not in the order
        self.specs, self.taken = ask(free), set()
        self.recentred = {r for r, s in self.specs.items() if s.skip}  # a skipped trial: no walk
        self.number += 1
        return self.specs

    def take(self, robot: str) -> TrialSpec | None:
        """``robot``'s spec of the open round, once (None: none for it in this round)."""
        if robot in self.taken or robot not in self.specs:
            return None
        self.taken.add(robot)
        return self.specs[robot]

    def forget(self, robot: str) -> None:
        """``robot`` was lost (its trial told ABORTED) and joins again: not awaited any more.

        The open round no longer waits for it; it takes a spec from the next round.
        """
        self.specs.pop(robot, None)
        self.taken.discard(robot)

    def recentre_turn(self, robot: str, active: Collection[str]) -> bool:
        """Every robot before ``robot`` in the round (still in the fleet) is past its walk."""
        for r in self.specs:  # asked in robot order
            if r == robot:
                return True
            if r in active and r not in self.recentred:
                return False
        return True

    def holds(self, trial_id: int) -> bool:
        """The trial is one of the open round's (its outcome is held back until the round ends)."""
        return any(s.trial_id == trial_id for s in self.specs.values())

    def hold(self, outcome: TrialOutcome) -> None:
        """A robot's outcome of the open round, held back."""
        if not self.holds(outcome.trial_id):
            raise ValueError(f"trial {outcome.trial_id} is not of the open round")
        self.held[outcome.trial_id] = outcome

    def release(self) -> list[TrialOutcome]:
        """The held outcomes in slot order (then trial id), to be told now; the round is over."""
        slot = {s.trial_id: (s.slot, s.trial_id) for s in self.specs.values()}
        out = sorted(self.held.values(), key=lambda o: slot[o.trial_id])
        self.held, self.specs, self.taken, self.recentred = {}, {}, set(), set()
        return out
