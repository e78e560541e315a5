"""A robot's lockstep with its motor driver as the lab's physics thread follows it. ROS-free.

The driver sends three holds per drive (``tensegrity_driver/sim_lockstep.py``): a hold *now*
(its current time) before the start writes, a hold at the drive's end, then a release (0). Each
is a message of its own and the lab follows them in order, one by one, never by the newest value
alone: the next drive's hold-now may carry the very stamp of the previous drive's end (its
driver's clock still at that motors-off: a loaded machine), and a release and that hold-now may
both arrive while the lab holds at the end. Seen by value, that hold-now was the end hold again
(due at once: the drive started before its scheduled start) or kept the end hold holding (no
confirmation for the driver); issue 27, ``tests/sim/test_drive_hold.py``.

A hold-now due at a scheduled start lands on a frame streamed after the lab followed it: a fleet
robot waiting at its start (its world frozen) would otherwise start on the frame the lab had
already streamed when the message came, before the planner's bag was open (the bag then missed
the frame at motors-on).
"""

from __future__ import annotations

import collections

NOW_TOLERANCE = 1e-9  # s: a hold at or before the lab's time (within float error) asks "now"


class DriveHolds:
    """The holds of one robot's driver: received by a ROS callback, followed by the physics.

    ``receive`` is the callback's (thread-safe: one deque append); everything else the physics
    thread's.
    """

    def __init__(self) -> None:
        self._inbox: collections.deque[float | None] = collections.deque()
        self.until: float | None = None  # the hold in force (sim s); None: none
        self.now = False  # it asked "now" (a drive's start), not a drive's end
        self.drive_active = False  # a drive began (its hold-now applied, or its end hold came)
        self.armed = -1  # lab frame at which the hold-now in force was followed (-1: unknown)

    def receive(self, until: float | None) -> None:
        """A hold message from the driver: a sim time, or None for a release."""
        self._inbox.append(until)

    @property
    def pending(self) -> bool:
        """A message came that the physics thread has not followed yet."""
        return bool(self._inbox)

    def follow(self, sim_time: float, frame: int = -1) -> tuple[bool, list[str]]:
        """Take every message received so far, in order, at the lab's ``sim_time`` (``frame``).

        Returns whether a drive ended among them (released, or its driver's next hold-now came
        without a release) and what each message was ('now', 'end', 'release') for the log.
        """
        ended = False
        kinds: list[str] = []
        while self._inbox:
            until = self._inbox.popleft()
            if until is None:
                kinds.append("release")
                ended |= self._end()
                continue
            now = until <= sim_time + NOW_TOLERANCE
            if now:  # a new drive's start: any drive before it is over
                ended |= self._end()
            else:  # a drive's end: a drive runs (even one started unheld)
                self.drive_active = True
            self.until, self.now = until, now
            if now:
                self.armed = frame
            kinds.append("now" if now else "end")
        return ended, kinds

    def _end(self) -> bool:
        ended, self.drive_active = self.drive_active, False
        self.until, self.now = None, False
        return ended

    def due(self, frame: int, frame_period: float, own_frame: int, start_frame: int | None,
            on_stream: bool) -> bool:  # fmt: skip
        """The hold in force stops the lab at lab frame ``frame``.

        A hold-now: on a frame every stream carries (``on_stream``), not before the robot's
        scheduled start (its ``own_frame`` count at ``start_frame``) and then on a frame after
        the one it was followed at (streamed after it came). An end hold: at the frame nearest
        its time.
        """
        if self.until is None:
            return False
        if self.now:
            return on_stream and (start_frame is None
                                  or (own_frame >= start_frame and frame > self.armed))  # fmt: skip
        return (frame + 1) * frame_period > self.until + 0.5 * frame_period

    def begin(self) -> None:
        """The hold-now is applied: the drive begins at this frame."""
        self.drive_active = True

    def holding(self, sim_time: float) -> bool:
        """The hold in force still holds the physics at ``sim_time`` (nothing new received)."""
        return (not self._inbox and self.until is not None
                and self.until <= sim_time + NOW_TOLERANCE)  # fmt: skip

    def drop(self) -> None:
        """The lab drops the hold (its driver did not release it in time): as a release.

        Followed before anything received since (the drop ends the hold that was in force).
        """
        self._inbox.appendleft(None)
