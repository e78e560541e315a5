"""When a fleet robot's scheduled start holds the whole lab (tensegrity_sim.start_gate); ROS-free.

Its planner calls it idle while its next drive waits for the others (the lab must not hold them at
its start), and names the lab time its start holds again from when the wait ends (the next start
of the robot that ended it), so the drive starts there whatever frame the lab had reached.
"""

from __future__ import annotations

from tensegrity_sim.start_gate import StartGate

HZ = 300.0


def test_a_robot_not_told_anything_holds_the_lab_at_its_start() -> None:
    g = StartGate()
    assert not g.pending and g.holds_lab(10) and g.allows_start(10)


def test_idle_holds_nothing_until_a_resume_from_a_lab_time() -> None:
    g = StartGate()
    g.receive(-1.0)
    assert g.pending
    assert g.follow(100, HZ) == ["idle"]
    assert not g.holds_lab(100) and not g.holds_lab(10_000)
    g.receive(2.0)  # the other robot's next start: lab frame 600
    assert g.follow(120, HZ) == ["resume at frame 600"]
    assert not g.idle and g.not_before == 600
    assert not g.holds_lab(598)  # the lab runs on (the others' rest) ...
    assert g.holds_lab(599)  # ... and holds before frame 600 until its drive begins
    assert not g.allows_start(599) and g.allows_start(600)
    g.begin()
    assert g.not_before is None and g.allows_start(0)


def test_a_resume_for_a_lab_time_already_passed_holds_at_once_and_is_counted() -> None:
    g = StartGate()
    g.receive(-1.0)
    g.receive(1.0)  # frame 300, but the lab is at 400 when it follows
    assert g.follow(400, HZ) == ["idle", "resume (late)"]
    assert g.late == 1 and g.not_before is None and g.holds_lab(400)


def test_a_resume_at_0_is_at_once_and_0_when_not_idle_changes_nothing() -> None:
    g = StartGate()
    g.receive(-1.0)
    g.receive(0.0)
    assert g.follow(50, HZ) == ["idle", "resume"]
    assert g.late == 0 and g.holds_lab(50)
    g.receive(0.0)
    assert g.follow(60, HZ) == ["resume (not idle)"]
    assert g.not_before is None and g.holds_lab(60) and g.late == 0


def test_a_time_for_a_robot_not_idle_is_a_not_before() -> None:
    """The fleet's first start: the robot naming it is never idle (its start holds the lab, so
    the lab cannot pass that time); its start then holds from there, not at its own start."""
    g = StartGate()
    assert g.holds_lab(299)  # the lab holds before its own start (frame 300) ...
    g.receive(1.5)  # ... until the fleet's first start comes: lab frame 450
    assert g.follow(299, HZ) == ["not before frame 450"]
    assert not g.idle and g.not_before == 450 and g.late == 0
    assert not g.holds_lab(300) and not g.allows_start(300)  # its world waits, the lab runs on
    assert g.holds_lab(449) and g.allows_start(450)
    g.receive(1.2)  # an earlier time never brings it forward
    assert g.follow(310, HZ) == ["not before frame 360"] and g.not_before == 450
    g.receive(1.0)  # a time already passed: counted late, nothing changes
    assert g.follow(400, HZ) == ["not before (late)"] and g.late == 1 and g.not_before == 450
    g.begin()
    assert g.not_before is None


def test_a_hold_now_wakes_an_idle_robot_and_keeps_its_earliest_frame() -> None:
    g = StartGate()
    g.receive(-1.0)
    g.receive(3.0)
    g.follow(10, HZ)
    g.receive(-1.0)
    g.follow(20, HZ)
    assert g.idle and g.not_before is None
    g.wake()  # its driver's hold-now: a drive is under way
    assert not g.idle and g.holds_lab(20)
    g.receive(-1.0)
    g.follow(30, HZ)
    g.reset()  # a new schedule
    assert not g.idle and g.not_before is None
