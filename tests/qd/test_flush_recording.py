"""GraphLab.flush_recording: the next OPEN waits for the previous bag's CLOSE answer, woken by it.

An rclpy Future answered from another thread ends the wait at once (a done-callback, not a
poll); a failed close is logged; an unanswered one gives up after the timeout (no ROS graph).
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace
from typing import Any

from rclpy.task import Future

from tensegrity_qd.nodes.graph_lab import GraphLab


class Log:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)


def lab_with(future: Future | None) -> Any:
    log = Log()
    return SimpleNamespace(pending_close=future, get_logger=lambda: log, log=log)


def test_returns_once_the_close_is_answered() -> None:
    future: Future = Future()
    lab = lab_with(future)
    answered: list[float] = []

    def answer() -> None:
        time.sleep(0.3)
        answered.append(time.monotonic())
        future.set_result(SimpleNamespace(success=True, message=""))

    threading.Thread(target=answer, daemon=True).start()
    GraphLab.flush_recording(lab, timeout=10.0)
    returned = time.monotonic()
    assert future.done() and answered and returned >= answered[0]
    assert returned - answered[0] < 0.09  # not the 0.1 s fallback slice: woken by the answer
    assert lab.pending_close is None and lab.log.errors == []


def test_a_failed_close_is_logged_and_a_missing_answer_times_out() -> None:
    failed: Future = Future()
    failed.set_result(SimpleNamespace(success=False, message="disk full"))
    lab = lab_with(failed)
    GraphLab.flush_recording(lab)
    assert lab.log.errors == ["trial_recorder: disk full"]

    silent = lab_with(Future())
    start = time.monotonic()
    GraphLab.flush_recording(silent, timeout=0.3)
    assert 0.29 <= time.monotonic() - start < 5.0
    assert silent.log.errors == ["trial_recorder close: no answer within 0 s"]

    nothing = lab_with(None)
    GraphLab.flush_recording(nothing)
    assert nothing.log.errors == []
