"""The Lab port over the ROS graph (mixed into the planner node): drive, measure, record, clock.

drive = ``/motors/drive`` action (cancelled on shutdown: the driver stops the motors), measure =
``/behavior/compute``, recording = ``/recorder/trial``, faults = ``/sim/faults``, clock = the ROS
clock (sim time under use_sim_time). Every request is sent from the executor's thread (rclpy's
ActionClient registers a goal's future only after sending, so a request sent from the experiment
thread can have its answer dropped); the experiment thread waits, interruptible by shutdown.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.task import Future
from std_msgs.msg import String

from tensegrity_msgs.action import DriveMotors
from tensegrity_msgs.msg import MotorState, RigidBodyArray
from tensegrity_msgs.srv import ComputeBehavior, RecordTrial
from tensegrity_qd.core import TrialSpec
from tensegrity_qd.io import stamp_seconds, to_stamp
from tensegrity_qd.lab import DriveResult, DriveStatus, LabStopped, Measurement


class GraphLab(Node):
    """A node that is a :class:`~tensegrity_qd.lab.Lab` over the driver, descriptor, recorder."""

    def setup_lab(self, record: bool, server_timeout: float, drive_margin: float) -> None:
        """Create the clients and subscriptions of the port."""
        self.record, self.server_timeout, self.drive_margin = record, server_timeout, drive_margin
        self.experiment_id = ""
        group = ReentrantCallbackGroup()
        self.drive_client = ActionClient(self, DriveMotors, "/motors/drive", callback_group=group)
        self.compute = self.create_client(ComputeBehavior, "/behavior/compute", callback_group=group)
        self.recorder = self.create_client(RecordTrial, "/recorder/trial", callback_group=group)
        self.sim_faults: list[tuple[float, str]] = []
        self.create_subscription(String, "/sim/faults", self.on_sim_fault, 10)
        self.ready = {"motors": False, "mocap": False}
        self.create_subscription(MotorState, "/motors/state", self.on_motor_state, 10)
        self.stop_event = threading.Event()
        self.pending_close: Future | None = None

    def on_motor_state(self, msg: MotorState) -> None:
        """Pre-flight: the driver reports every strut connected."""
        self.ready["motors"] = bool(msg.all_connected)

    def on_mocap(self, msg: RigidBodyArray) -> None:
        """Pre-flight: mocap frames with every body tracked arrive."""
        self.ready["mocap"] = bool(msg.bodies) and all(b.tracked for b in msg.bodies)

    def on_sim_fault(self, msg: String) -> None:
        """Remember simulated-lab faults (ROS-clock time) to fail the trial they hit."""
        self.sim_faults.append((self.now(), msg.data))

    # -- waiting on the graph -------------------------------------------------------------
    def call(self, request: Callable[[], Future], timeout: float, what: str) -> Any:
        """Send a request from the executor's thread (closes rclpy's action-client race), wait."""
        executor, done = self.executor, threading.Event()
        future = request() if executor is None else self._in_executor(executor, request)
        future.add_done_callback(lambda _f: done.set())
        deadline = time.monotonic() + timeout
        while not done.wait(0.05):
            if self.stop_event.is_set():
                raise LabStopped(what)
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: no answer within {timeout:.0f} s")
        return future.result()

    @staticmethod
    def _in_executor(executor: Any, request: Callable[[], Future]) -> Future:
        task, ran = executor.create_task(request), threading.Event()
        task.add_done_callback(lambda _t: ran.set())
        if not ran.wait(10.0) or task.result() is None:
            raise TimeoutError(f"the executor did not send {request}: {task.exception()}")
        return task.result()  # type: ignore[no-any-return]

    def until(
        self, ready: Callable[[], bool], deadline: float, what: str, poll: float = 0.05
    ) -> None:
        """Wait until ``ready()``; LabStopped on shutdown, TimeoutError naming ``what``."""
        while not ready():
            if self.stop_event.is_set():
                raise LabStopped(what)
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {what} after {self.server_timeout:.0f} s")
            time.sleep(poll)

    def wait_for_servers(self) -> None:
        """Driver, descriptor (and recorder) up; mocap fully tracked; every strut connected."""
        deadline = time.monotonic() + self.server_timeout
        self.until(self.drive_client.server_is_ready, deadline, "/motors/drive action server")
        self.until(self.compute.service_is_ready, deadline, "/behavior/compute service")
        if self.record:
            self.until(self.recorder.service_is_ready, deadline, "/recorder/trial service")
        probe = rclpy.create_node("map_elites_preflight", context=self.context)  # keeps 300 Hz
        probe.create_subscription(RigidBodyArray, "/mocap/rigid_bodies", self.on_mocap,
                                  qos_profile_sensor_data)  # off the planner's executor  # fmt: skip
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(probe)
        try:
            self.until(lambda: executor.spin_once(timeout_sec=0.05) or self.ready["mocap"],
                       deadline, "fully tracked mocap frame on /mocap/rigid_bodies")  # fmt: skip
        finally:
            executor.shutdown()
            probe.destroy_node()
        self.until(lambda: self.ready["motors"], deadline, "motors (all struts connected)")

    # -- the Lab port -----------------------------------------------------------------------
    def now(self) -> float:
        """ROS-clock seconds."""
        return float(self.get_clock().now().nanoseconds) * 1e-9

    def sleep(self, seconds: float) -> None:
        """Sleep on the ROS clock, interruptible by shutdown."""
        end = self.now() + seconds
        self.until(lambda: self.now() >= end, time.monotonic() + 1e9, "cooldown", poll=0.01)

    def _recorder(self, request: Any, what: str) -> None:
        try:
            response = self.call(lambda: self.recorder.call_async(request), 30.0, what)
            if not response.success:
                self.get_logger().error(f"trial_recorder: {response.message}")
        except TimeoutError as exc:  # a missing bag must not stop a run
            self.get_logger().error(str(exc))

    def flush_recording(self, timeout: float = 30.0) -> None:
        """Wait for the previous trial's bag to be closed (also while stopping)."""
        future, self.pending_close = self.pending_close, None
        deadline = time.monotonic() + timeout
        while future is not None and not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        if future is None or not future.done():
            if future is not None:
                self.get_logger().error(f"trial_recorder close: no answer within {timeout:.0f} s")
            return
        if not future.result().success:
            self.get_logger().error(f"trial_recorder: {future.result().message}")

    def open_recording(self, spec: TrialSpec, path: Path, metadata: dict[str, str]) -> None:
        """OPEN the trial's bag (after the previous one is closed)."""
        self.flush_recording()
        exp_id = self.experiment_id
        self._recorder(RecordTrial.Request(command=RecordTrial.Request.OPEN, experiment_id=exp_id,
                                           trial_id=spec.trial_id, bag_path=str(path),
                                           parameters=list(spec.parameters),
                                           metadata_json=json.dumps(metadata)), "trial_recorder")  # fmt: skip

    def close_recording(self, spec: TrialSpec, status: int) -> None:
        """CLOSE the bag; it overlaps the cooldown (the next OPEN waits for it)."""
        request = RecordTrial.Request(command=RecordTrial.Request.CLOSE, trial_id=spec.trial_id,
                                      experiment_id=self.experiment_id,
                                      status=int(status))  # fmt: skip
        executor = self.executor
        self.pending_close = self._in_executor(executor, lambda: self.recorder.call_async(request)) \
            if executor is not None else self.recorder.call_async(request)  # fmt: skip

    def drive(self, spec: TrialSpec) -> DriveResult:
        """Run the drive action; on shutdown cancel it (the driver stops the motors)."""
        goal = DriveMotors.Goal(speeds=list(spec.parameters),
                                duration=Duration(seconds=spec.duration).to_msg())  # fmt: skip
        handle = self.call(lambda: self.drive_client.send_goal_async(goal), 30.0, "drive goal")
        if not handle.accepted:
            return DriveResult(DriveStatus.REJECTED)
        try:
            timeout = spec.duration * 50 + self.drive_margin
            result = self.call(handle.get_result_async, timeout, "drive result").result
        except LabStopped:
            self._in_executor(self.executor, handle.cancel_goal_async)
            raise
        return DriveResult(DriveStatus(result.status), stamp_seconds(result.motors_on),
                           stamp_seconds(result.motors_off), result.message)  # fmt: skip

    def measure(self, start: float, end: float) -> Measurement:
        """Call /behavior/compute for the window."""
        request = ComputeBehavior.Request()
        request.start, request.end = to_stamp(start), to_stamp(end)
        r = self.call(lambda: self.compute.call_async(request), 30.0, "behavior compute")
        b = r.behavior
        return Measurement(r.success, b.dx, b.dy, b.dpsi, b.tracking_quality, b.frames,
                           stamp_seconds(b.start), stamp_seconds(b.end), r.message,
                           int(b.dropped_frames))  # fmt: skip

    def faults(self, start: float, end: float) -> list[str]:
        """Simulated-lab faults reported in the window."""
        return [m for t, m in self.sim_faults if start <= t <= end]

