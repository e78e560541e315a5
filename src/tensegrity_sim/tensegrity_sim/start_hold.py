"""When the simulated lab gives up a scheduled drive start (deterministic mode). ROS-free.

At a scheduled start the lab holds the physics until the planner's drive begins. A planner that
is alive but slow (a loaded machine, a disk flush, SIGSTOP) must never make the lab run on: the
start would move on the lab clock and the experiment would no longer be that of another run with
the same seed. Only a planner gone from the ROS graph (killed, exited) ends the hold, and only
once it has been gone for ``timeout`` wall seconds in a row (``rest_timeout``), so a dead planner
cannot freeze the lab. A planner that comes back (its graph entry lapsed and returned) restarts
that count. A new publisher of the schedule (a planner restarted after a crash, while the dead
one's graph entry still lingers until its DDS lease runs out) supersedes the schedule at once:
its pre-flight needs the mocap stream the hold keeps still, and its own schedule resets the robot.
"""

from __future__ import annotations

HOLD, GIVE_UP, SUPERSEDED = "hold", "give up", "superseded"


class StartHold:
    """The give-up decision of one hold at a scheduled start, fed with graph observations."""

    def __init__(self, timeout: float, now: float) -> None:
        if not timeout >= 0:
            raise ValueError(f"rest_timeout must be >= 0 wall s, got {timeout}")
        self.timeout = timeout
        self.started = now  # wall s (monotonic) the hold began
        self.gone_since: float | None = None  # wall s the planner was first seen gone (in a row)

    def decide(self, now: float, planner_present: bool, newcomer: bool = False) -> str:
        """HOLD on, GIVE_UP (the planner gone ``timeout`` s in a row) or SUPERSEDED (a new one).

        ``planner_present``: the schedule's publisher is in the graph; ``newcomer``: another
        publisher of the schedule is.
        """
        if newcomer:
            return SUPERSEDED
        return GIVE_UP if self.give_up(now, planner_present) else HOLD

    def give_up(self, now: float, planner_present: bool) -> bool:
        """True when the hold ends without a drive: the planner gone for ``timeout`` s in a row."""
        if planner_present:
            self.gone_since = None
            return False
        if self.gone_since is None:
            self.gone_since = now
        return now - self.gone_since > self.timeout

    def gone_for(self, now: float) -> float:
        """Wall s the planner has been out of the graph (0 while it is in it)."""
        return 0.0 if self.gone_since is None else max(0.0, now - self.gone_since)
