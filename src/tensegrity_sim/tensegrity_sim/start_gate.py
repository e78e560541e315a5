"""Whether a fleet robot's scheduled start holds the whole lab (deterministic mode). ROS-free.

One lab clock for N robots: at any robot's scheduled start the lab holds every world until that
robot's drive begins (its driver's hold-now), so a hand-off late on the wall clock never moves
the start on the lab clock, and the frame at motors-on is streamed only after the hold-now came
(the bag opened before it has it). A robot whose next drive waits for the others (its planner
waits for their results in a round, or for their re-centring walks) would hold them forever:
its planner says it is *idle* (``IDLE_TOPIC`` < 0) and the lab lets it wait at its start alone,
its world frozen. When the wait ends the planner that ended it names a lab time ``t`` (its own
next start, where the lab holds anyway): the robot's start holds again from ``t`` on, and its
drive starts there, not at whatever frame the lab had reached when the message came. The same
message for a robot that is not idle says *not before t*: the robot that names the fleet's first
start (the latest of the robots' first scheduled starts) holds the lab at its own start until it
comes, then at ``t``, so every first drive starts at ``t`` whichever schedule began first. A hold-now
of an idle robot ends its idleness (a drive is under way whatever the planner said).
``tensegrity_common.lockstep``; ``tests/sim/test_start_gate.py``.
"""

from __future__ import annotations

import collections


class StartGate:
    """A fleet robot's idleness and the lab frame its next start waits for.

    ``receive`` is the ROS callback's (thread-safe: one deque append); everything else the
    physics thread's.
    """

    def __init__(self) -> None:
        self._inbox: collections.deque[float] = collections.deque()
        self.idle = False  # its planner waits for the others: its start does not hold the lab
        self.not_before: int | None = None  # lab frame its next drive starts at the earliest
        self.late = 0  # resumes whose lab time had passed when they came (started later)

    def receive(self, value: float) -> None:
        """A message of the robot's planner: < 0 idle, t >= 0 a drive pending from lab time t."""
        self._inbox.append(value)

    @property
    def pending(self) -> bool:
        """A message came that the physics thread has not followed yet."""
        return bool(self._inbox)

    def follow(self, frame: int, frequency: float) -> list[str]:
        """Take every message received so far, in order, at lab frame ``frame``; what each was.

        A resume whose frame is not after ``frame`` (the lab ran past it: it came late) holds
        from now on, counted in :attr:`late`. Sent for a robot that is not idle, ``t > 0`` is
        a *not before*: its start holds the lab from lab time ``t`` on, not before (the fleet's
        first drives, all at the latest robot's first start); ``t = 0`` then changes nothing.
        """
        kinds: list[str] = []
        while self._inbox:
            value = self._inbox.popleft()
            if value < 0:
                self.idle, self.not_before = True, None
                kinds.append("idle")
                continue
            at = round(value * frequency) if value > 0 else None
            was_idle, self.idle = self.idle, False
            if at is not None and at <= frame:  # came late: the lab ran past it
                self.late += 1
                at = None
                kinds.append("resume (late)" if was_idle else "not before (late)")
            elif not was_idle and at is None:
                kinds.append("resume (not idle)")
            else:
                kinds.append(("resume" if at is None else f"resume at frame {at}") if was_idle
                             else f"not before frame {at}")  # fmt: skip
            if was_idle:
                self.not_before = at
            elif at is not None:
                self.not_before = at if self.not_before is None else max(self.not_before, at)
        return kinds

    def wake(self) -> None:
        """Its driver's hold-now came: a drive is pending (not idle), from ``not_before`` on."""
        self.idle = False

    def begin(self) -> None:
        """Its drive began: the next start is one rest after its end, nothing else."""
        self.not_before = None

    def reset(self) -> None:
        """A new schedule (or none): not idle, no earliest frame."""
        self.idle, self.not_before = False, None

    def holds_lab(self, frame: int) -> bool:
        """At its scheduled start, its drive not begun: the lab holds before frame ``frame + 1``."""
        return not self.idle and (self.not_before is None or frame + 1 >= self.not_before)

    def allows_start(self, frame: int) -> bool:
        """Its drive may begin at lab frame ``frame`` (not before the resume's)."""
        return self.not_before is None or frame >= self.not_before
