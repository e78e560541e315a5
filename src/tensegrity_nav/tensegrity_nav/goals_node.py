"""`nav_goals` node: a sequence of goals sent to ``navigate`` one after the other.

It prints each step and each episode's result as it ends (``make navigate``,
``navigate.launch.py``).

Parameters: ``goals`` (flat [x1, y1, x2, y2, ...], m), ``tolerance``, ``max_steps``; optional
damage of the simulated robot (``motor_gains``, ``floor_friction``; empty / 0 = unchanged) set on
``/sim_lab`` before goal number ``damage_before`` (1-based; 0 = never) to show adaptation; with
``report_from`` (a results folder) the report is rebuilt from its bags after the last goal
(``nav_report``, into ``<report_from>/report``), before the node exits. Bad
parameters stop the node (exit 2) before the first goal is sent. Exits 0 when every goal has run
(reached or not); SIGINT/SIGTERM cancel the running goal (the navigator stops the motors) and exit
130/143.
"""

from __future__ import annotations

import math
import signal
import sys
import time
from typing import Any

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from tensegrity_msgs.action import Navigate
from tensegrity_nav.episode import STATUS_NAMES, NavStatus
from tensegrity_nav.session import DamageSpec, SessionError, check_damage

EXIT_BAD_PARAMETERS = 2


class GoalSequence(Node):
    """Navigate action client over a list of goals; damage via sim_lab's parameters."""

    def __init__(self) -> None:
        super().__init__("nav_goals")
        d = self.declare_parameter
        flat = [float(v) for v in d("goals", Parameter.Type.DOUBLE_ARRAY).value or []]
        self.tolerance = float(d("tolerance", 0.10).value)
        self.max_steps = int(d("max_steps", 10).value)
        gains = [float(v) for v in d("motor_gains", Parameter.Type.DOUBLE_ARRAY).value or []]
        friction = float(d("floor_friction", 0.0).value)
        before = int(d("damage_before", 0).value)
        self.sim_lab = str(d("sim_lab_node", "/sim_lab").value)
        self.server_timeout = float(d("server_timeout", 120.0).value)
        self.report_from = str(d("report_from", "").value)
        if not flat or len(flat) % 2 or not all(math.isfinite(v) for v in flat):
            raise SessionError(f"goals must be a flat list [x1, y1, x2, y2, ...] in m, got {flat}")
        self.goals = [(flat[k], flat[k + 1]) for k in range(0, len(flat), 2)]
        check_damage(gains or None, friction or None)
        if before < 0 or before > len(self.goals):
            raise SessionError(f"damage_before must be 0 (never) or 1..{len(self.goals)}, got {before}")
        self.damage = DamageSpec(
            tuple(gains) if gains else None, friction or None, before - 1  # type: ignore[arg-type]
        )
        self.client = ActionClient(self, Navigate, "/navigate")
        self.goal_handle: Any = None
        self.stopping = False

    def say(self, text: str) -> None:
        """One line on the console (the supervisor shows this node's output)."""
        print(text, flush=True)

    def spin_until(self, executor: Any, future: Any, timeout: float) -> Any:
        """Spin until ``future`` is done (None after ``timeout`` or when stopping)."""
        deadline = time.monotonic() + timeout
        while not future.done():
            if self.stopping or time.monotonic() > deadline:
                return None
            executor.spin_once(timeout_sec=0.05)
        return future.result()

    def apply_damage(self, executor: Any) -> bool:
        """Set the damage on sim_lab; False (and the reason printed) when refused."""
        from rcl_interfaces.srv import SetParameters

        cli = self.create_client(SetParameters, f"{self.sim_lab}/set_parameters")
        deadline = time.monotonic() + 30.0
        while not cli.service_is_ready():
            if self.stopping or time.monotonic() > deadline:
                self.say(f"nav_goals: no {self.sim_lab}/set_parameters service: damage not applied")
                return False
            executor.spin_once(timeout_sec=0.05)
        request = SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in self.damage.parameters().items()
        ])  # fmt: skip
        response = self.spin_until(executor, cli.call_async(request), 30.0)
        if response is None:
            return False
        for result in response.results:
            if not result.successful:
                self.say(f"nav_goals: damage refused by {self.sim_lab}: {result.reason}")
                return False
        self.say(f"damage applied: {self.damage.describe()}")
        return True

    def on_feedback(self, index: int, message: Any) -> None:
        """One line per step."""
        fb = message.feedback
        self.say(
            f"  goal {index + 1} step {fb.step + 1}: elite {fb.elite_trial_id} "
            f"predicted ({fb.predicted[0]:+.3f}, {fb.predicted[1]:+.3f}) m, measured "
            f"({fb.measured[0]:+.3f}, {fb.measured[1]:+.3f}) m, {fb.distance_left:.3f} m left"
        )

    def run(self, executor: Any) -> int:
        """Send every goal in turn; 0 when all ran, 1 when the navigator never answered."""
        deadline = time.monotonic() + self.server_timeout
        while not self.client.server_is_ready():
            if self.stopping:
                return 0
            if time.monotonic() > deadline:
                self.say(f"nav_goals: no /navigate action server after {self.server_timeout:.0f} s")
                return 1
            executor.spin_once(timeout_sec=0.05)
        n = len(self.goals)
        reached = 0
        for k, (x, y) in enumerate(self.goals):
            if self.stopping:
                break
            if k == self.damage.before_goal and not self.damage.empty and not self.apply_damage(
                executor
            ):
                return 1
            goal = Navigate.Goal(x=x, y=y, tolerance=self.tolerance, max_steps=self.max_steps)
            self.say(f"goal {k + 1}/{n}: ({x:+.3f}, {y:+.3f}) m, tolerance {self.tolerance:.2f} m, "
                     f"at most {self.max_steps} steps")  # fmt: skip
            sent = self.client.send_goal_async(
                goal, feedback_callback=lambda m, k=k: self.on_feedback(k, m)
            )
            handle = self.spin_until(executor, sent, 30.0)
            if handle is None or not handle.accepted:
                self.say(f"goal {k + 1}/{n}: not accepted by the navigator")
                return 1
            self.goal_handle = handle
            response = self.spin_until(executor, handle.get_result_async(), 1e9)
            if response is None:  # stopping: main() cancels the running goal
                break
            self.goal_handle = None
            r = response.result
            status = NavStatus(r.status)
            reached += status == NavStatus.REACHED
            error = "" if math.isnan(r.final_error) else f", {r.final_error:.3f} m from the target"
            self.say(f"episode {k + 1}/{n} {STATUS_NAMES[status]}: {r.steps} steps{error} — "
                     f"{r.message} [{r.episode_id}]")  # fmt: skip
        if not self.stopping:
            self.say(f"nav_goals: {reached} of {n} goals reached")
            if self.report_from:
                self.report()
        return 0

    def report(self) -> None:
        """nav_report of ``report_from`` from the bags alone (plots, summary.md/json)."""
        from pathlib import Path

        from tensegrity_nav.report import summary_table, write_report

        out = Path(self.report_from) / "report"
        episodes, problems = write_report([Path(self.report_from)], out)
        self.say(f"report from the bags alone ({out}):\n{summary_table(episodes)}")
        for problem in problems:
            self.say(f"unreadable bag: {problem}")

    def cancel(self, executor: Any) -> None:
        """Cancel the running goal and wait (briefly) until the navigator says it stopped."""
        handle = self.goal_handle
        if handle is None:
            return
        future = handle.cancel_goal_async()
        deadline = time.monotonic() + 5.0
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        result = handle.get_result_async()
        while not result.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)


def main(args: list[str] | None = None) -> None:
    """Run the goal sequence; exit 0 when done, 2 on bad parameters, 130/143 when stopped."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = GoalSequence()
    except (SessionError, ValueError) as exc:
        print(f"nav_goals: cannot start: {exc}", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(EXIT_BAD_PARAMETERS) from exc
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    received: list[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        received.append(signum)
        node.stopping = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    code = 1
    try:
        code = node.run(executor)
    finally:
        node.cancel(executor)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(128 + received[0] if received else code)


if __name__ == "__main__":
    main()
