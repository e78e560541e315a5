"""How the lab follows its driver's holds, message by message (tensegrity_sim.drive_hold); ROS-free.

The interleavings are those of a loaded machine (issue 27): the next drive's hold-now stamped
with the previous drive's motors-off (the driver's clock not moved on yet), arriving after the
lab ran on, or together with the release while the lab still holds at the end.
"""

from __future__ import annotations

from tensegrity_sim.drive_hold import DriveHolds

FP = 1.0 / 300.0
REST = 150  # frames of rest between drives


def t(frame: int) -> float:
    return frame * FP


def drive_to_end(h: DriveHolds, on: int, frames: int) -> float:
    """A drive from frame ``on`` (its hold-now applied) to its end hold (followed, not due yet)."""
    h.receive(t(on))
    assert h.follow(t(on)) == (False, ["now"])
    assert h.due(on, FP, on, None, on_stream=True)
    h.begin()
    end = t(on + frames)
    h.receive(end)
    assert not h.holding(t(on))  # the end hold releases the start's hold
    assert h.follow(t(on)) == (False, ["end"])
    assert not h.due(on + frames - 1, FP, on + frames - 1, None, True)
    assert h.due(on + frames, FP, on + frames, None, True) and h.holding(end)
    return end


def test_a_whole_drive_start_end_release() -> None:
    h = DriveHolds()
    end = drive_to_end(h, 100, 300)
    h.receive(None)
    assert not h.holding(end)
    assert h.follow(end) == (True, ["release"])  # the drive ended: the next start is set from here
    assert h.until is None and not h.drive_active


def test_next_hold_now_with_the_end_stamp_after_the_lab_ran_on_waits_for_the_start() -> None:
    """Seen by value this hold-now was the old end hold: due at once, 14 frames after the end."""
    h = DriveHolds()
    end = drive_to_end(h, 100, 300)
    h.receive(None)
    assert h.follow(end) == (True, ["release"])
    start = 400 + REST
    h.receive(end)  # the driver's clock still shows the motors-off
    assert h.follow(t(414)) == (False, ["now"])
    assert h.now and h.until == end
    assert not h.due(414, FP, 414, start, on_stream=True)  # before the scheduled start: no
    assert not h.due(start - 1, FP, start - 1, start, on_stream=True)
    assert h.due(start, FP, start, start, on_stream=True)
    assert not h.due(start, FP, start, start, on_stream=False)  # a frame some stream skips


def test_release_and_next_hold_now_during_the_end_hold_end_it_and_end_the_drive() -> None:
    """Seen by value the hold went on (same stamp) and the drive's end was missed."""
    h = DriveHolds()
    end = drive_to_end(h, 100, 300)
    h.receive(None)
    h.receive(end)  # both before the physics thread looks again
    assert not h.holding(end)  # the hold ends: its driver moved on
    assert h.follow(end) == (True, ["release", "now"])
    assert h.now and h.until == end and not h.drive_active
    assert not h.due(400, FP, 400, 400 + REST, True)


def test_a_hold_now_without_release_still_ends_the_drive_before_it() -> None:
    h = DriveHolds()
    end = drive_to_end(h, 100, 300)
    h.receive(end)  # a restarted driver's first hold-now: no release of the old drive came
    assert h.follow(end) == (True, ["now"])


def test_a_start_that_failed_is_a_drive_ended_and_an_unapplied_hold_now_is_not() -> None:
    h = DriveHolds()
    h.receive(t(50))
    h.follow(t(50))
    h.receive(None)  # released before it was applied (its scheduled start not reached)
    assert h.follow(t(60)) == (False, ["release"])
    h.receive(t(70))
    h.follow(t(70))
    h.begin()
    h.receive(None)  # the start writes failed: released without an end hold
    assert h.follow(t(70)) == (True, ["release"])


def test_an_unheld_drive_end_hold_is_a_drive_and_a_drop_is_a_release_before_newer_ones() -> None:
    h = DriveHolds()
    h.receive(t(500))  # the end of a drive that began unheld (no hold-now confirmed)
    assert h.follow(t(200)) == (False, ["end"]) and h.drive_active
    assert h.due(500, FP, 500, None, True) and h.holding(t(500))
    h.drop()  # the lab's lockstep timeout
    assert not h.holding(t(500))
    assert h.follow(t(500)) == (True, ["release"])
    h.receive(t(600))
    h.follow(t(300))
    h.receive(t(300))  # the next hold-now arrived just as the lab dropped the end hold
    h.drop()
    assert h.follow(t(600)) == (True, ["release", "now"]) and h.now


def test_a_hold_now_at_a_start_already_reached_lands_on_the_next_frame() -> None:
    """A fleet robot waiting at its start (frozen) when its hold-now comes: the frame the lab is
    at was streamed before it came (before the planner's bag was open), so the drive starts on
    the next one, streamed after it."""
    h = DriveHolds()
    start = 700
    h.receive(t(650))  # the driver's clock
    assert h.follow(t(705), 705) == (False, ["now"])  # the lab at lab frame 705, robot at its start
    assert not h.due(705, FP, start, start, on_stream=True)
    assert h.due(706, FP, start, start, on_stream=True)
    # one robot, held before its start: the hold-now followed there is due at the start itself
    h2 = DriveHolds()
    h2.receive(t(600))
    h2.follow(t(start - 1), start - 1)
    assert not h2.due(start - 1, FP, start - 1, start, on_stream=True)
    assert h2.due(start, FP, start, start, on_stream=True)
