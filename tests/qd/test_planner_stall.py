"""GraphLab.call with ``watch_driver``: a planner that was itself stopped is not fooled.

A planner stopped (SIGSTOP) or starved for seconds while it waits for a drive resumes with the
driver's /motors/state messages of that time still queued: the driver is not silent, the planner
was. Its silence check counts from the planner's resumption (a wait-loop tick more than STALL_S
after the one before), so the queued state arrives first and the drive's answer is taken; a
driver silent while the planner runs is still given up after DRIVER_SILENT_S (no ROS graph: the
node's methods on a stand-in, its clock shifted as a stop would shift it).
"""

from __future__ import annotations

import math
import threading
import time
from functools import partial
from types import SimpleNamespace
from typing import Any

import pytest
from rclpy.task import Future

from tensegrity_qd.lab import LabStopped
from tensegrity_qd.nodes import graph_lab
from tensegrity_qd.nodes.graph_lab import DRIVER_SILENT_S, STALL_S, GraphLab


class ShiftedClock:
    """time.monotonic plus a jump (the seconds a stopped process did not see pass)."""

    def __init__(self) -> None:
        self.jump = 0.0

    def monotonic(self) -> float:
        return time.monotonic() + self.jump

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


def stand_in(clock: ShiftedClock, state_age: float) -> Any:
    ready = SimpleNamespace(server_is_ready=lambda: True, service_is_ready=lambda: True)
    lab = SimpleNamespace(
        executor=None, stop_event=threading.Event(), drive_client=ready, compute=ready,
        record=False, recorder=ready, now=lambda: 0.0, bridge_seen=math.nan,
        bridge_seen_ros=math.nan, bridge_status=(0, ""), awake_since=-math.inf,
        motor_state_seen=clock.monotonic() - state_age,
    )  # fmt: skip
    for name in ("silent", "note_awake", "failed_part", "stop_cause"):
        setattr(lab, name, partial(getattr(GraphLab, name), lab))
    return lab


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> ShiftedClock:
    shifted = ShiftedClock()
    monkeypatch.setattr(graph_lab, "time", shifted)
    return shifted


def test_a_stopped_planner_takes_the_answer_that_came_meanwhile(clock: ShiftedClock) -> None:
    lab = stand_in(clock, 0.1)
    future: Future = Future()

    def stop_then_resume() -> None:
        time.sleep(0.2)
        clock.jump = 8.0  # the planner was stopped 8 s: the state's stamp is 8 s old on resume
        time.sleep(0.3)
        lab.motor_state_seen = clock.monotonic()  # its queued /motors/state, taken after resume
        time.sleep(0.1)
        future.set_result("drive result")

    threading.Thread(target=stop_then_resume, daemon=True).start()
    got = GraphLab.call(lab, lambda: future, 30.0, "drive result", "driver", watch_driver=True)
    assert got == "drive result"
    assert lab.awake_since > lab.motor_state_seen - 1.0  # the stall was seen


def test_a_driver_silent_while_the_planner_runs_is_given_up(clock: ShiftedClock) -> None:
    lab = stand_in(clock, DRIVER_SILENT_S + 1.0)
    start = time.monotonic()
    with pytest.raises(LabStopped, match=r"driver: no /motors/state for 6\.\d s"):
        GraphLab.call(lab, Future, 30.0, "drive result", "driver", watch_driver=True)
    assert time.monotonic() - start < 1.0


def test_silence_counts_from_the_last_resumption(clock: ShiftedClock) -> None:
    lab = stand_in(clock, 0.0)
    seen = lab.motor_state_seen
    assert math.isnan(lab.silent(math.nan, seen + 9.0))  # never heard: never silent
    assert lab.silent(seen, seen + 9.0) == pytest.approx(9.0)
    tick = lab.note_awake(clock.monotonic() - STALL_S / 2)  # a tick on time: no stall
    assert lab.awake_since == -math.inf
    clock.jump = 9.0
    resumed = lab.note_awake(tick)  # the next tick 9 s later: this process stalled
    assert lab.awake_since == resumed
    assert lab.silent(seen, resumed + 0.5) == pytest.approx(0.5)
