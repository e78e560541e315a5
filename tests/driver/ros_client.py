"""Test-side ROS client of the motor driver (action, topics, stop service), spun in a thread."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import rclpy
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from std_srvs.srv import Trigger

from tensegrity_msgs.action import DriveMotors
from tensegrity_msgs.msg import MotorCommand, MotorState, StrutTelemetry

Result = DriveMotors.Result


def duration_msg(seconds: float) -> Duration:
    whole = int(seconds // 1)
    return Duration(sec=whole, nanosec=round((seconds - whole) * 1e9))


def stamp_s(t: Any) -> float:
    return t.sec + t.nanosec * 1e-9


class DriverClient:
    """Everything a test needs to talk to /motors/*."""

    def __init__(self, context: Any, name: str = "driver_test_client") -> None:
        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.action = ActionClient(self.node, DriveMotors, "/motors/drive")
        self.states: list[MotorState] = []
        self.telemetry: list[StrutTelemetry] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.feedback: list[Any] = []
        qos = QoSProfile(depth=10)
        self.node.create_subscription(MotorState, "/motors/state", self.states.append, qos)
        self.node.create_subscription(
            StrutTelemetry, "/motors/telemetry", self.telemetry.append, qos_profile_sensor_data
        )
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, qos)
        self.command_pub = self.node.create_publisher(MotorCommand, "/motors/command", qos)
        self.stop_client = self.node.create_client(Trigger, "/motors/stop")
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        with contextlib.suppress(Exception):
            self.executor.spin()

    def last_state(self) -> MotorState | None:
        return self.states[-1] if self.states else None

    def wait_for(self, predicate: Any, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.02)
        return bool(predicate())

    def wait_connected(self, timeout: float = 20.0) -> bool:
        return self.wait_for(
            lambda: self.last_state() is not None and self.last_state().all_connected, timeout
        )

    def send(self, speeds: list[int], seconds: float, timeout: float = 10.0) -> Any:
        assert self.action.wait_for_server(timeout_sec=timeout), "no /motors/drive server"
        goal = DriveMotors.Goal()
        goal.speeds = speeds
        goal.duration = duration_msg(seconds) if seconds >= 0 else Duration(sec=int(seconds))
        handle = self._call(
            lambda: self.action.send_goal_async(goal, feedback_callback=self.feedback.append),
            timeout,
        )
        assert handle.accepted
        return handle

    def result(self, handle: Any, timeout: float = 20.0) -> Result:
        return self._call(handle.get_result_async, timeout).result

    def result_async(self, handle: Any, timeout: float = 5.0) -> Any:
        """The future of the goal's result, asked now (on the spin thread, see `_call`)."""
        return self._wait_future(self.executor.create_task(handle.get_result_async), timeout)

    def cancel(self, handle: Any, timeout: float = 5.0) -> Any:
        return self._call(handle.cancel_goal_async, timeout)

    def drive(self, speeds: list[int], seconds: float, timeout: float = 20.0) -> Result:
        return self.result(self.send(speeds, seconds), timeout)

    def stop(self, timeout: float = 5.0) -> Trigger.Response:
        assert self.stop_client.wait_for_service(timeout_sec=timeout)
        return self._wait_future(self.stop_client.call_async(Trigger.Request()), timeout)

    def command(self, speeds: list[int], names: list[str] | None = None) -> None:
        msg = MotorCommand()
        msg.names = names or []
        msg.speeds = speeds
        self.command_pub.publish(msg)

    def _call(self, make_future: Callable[[], Any], timeout: float) -> Any:
        """Run an action client's ``*_async`` call on the spin thread, wait for its answer.

        rclpy's ActionClient sends a request and only then files its future (no lock,
        ros2/rclpy#1123): called from this thread while the spin thread takes the answer,
        a fast answer is dropped ("Ignoring unexpected cancel response") and the future
        never completes. On the spin thread the answer is read after the future is filed.
        """
        task = self.executor.create_task(make_future)
        return self._wait_future(self._wait_future(task, timeout), timeout)

    @staticmethod
    def _wait_future(future: Any, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError("ROS future not done in time")
            time.sleep(0.002)
        return future.result()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.action.destroy()
        self.node.destroy_node()
