"""The one graph client: drive, measure, record, pose, clock over the ROS graph.

Mixed into the planner node (its :class:`~tensegrity_qd.lab.Lab` port) and into the navigator's
I/O node (``tensegrity_nav.navigator_node``: its Robot port), so both talk to the graph through
one implementation. drive = ``/motors/drive`` action (cancelled on shutdown or on the caller's
cancel: the driver stops the motors), measure = ``/behavior/compute``, recording =
``/recorder/trial``, faults = ``/sim/faults``, pose = the newest fully tracked mocap frame
(:meth:`GraphLab.track_pose`), clock = the ROS clock (sim time under use_sim_time). Every request
is sent from the executor's thread (rclpy's ActionClient registers a goal's future only after
sending, so a request sent from the experiment thread can have its answer dropped); the calling
thread waits, interruptible by shutdown (:class:`LabStopped`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rclpy.task import Future
from std_msgs.msg import Float64, String

from tensegrity_common import IDLE_TOPIC, LOCKSTEP_QOS, REST_TOPIC, SCHEDULED_TOPIC, helper_node
from tensegrity_msgs.action import DriveMotors
from tensegrity_msgs.msg import MotorState, RigidBodyArray
from tensegrity_msgs.srv import ComputeBehavior, RecordTrial
from tensegrity_qd.core import TrialSpec
from tensegrity_qd.io import bag_io, stamp_seconds, to_stamp
from tensegrity_qd.lab import DriveResult, DriveStatus, LabStopped, Measurement
from tensegrity_qd.lab.port import COMPONENTS, PLANNER_INTERRUPTED

PART_SILENT_S = 3.0  # a part whose status topic is silent this long counts as failed
DRIVER_SILENT_S = 5.0  # a drive is given up when /motors/state is silent this long
# A wait loop that did not run this long: this process itself was stopped (SIGSTOP) or starved;
# what the parts sent meanwhile is still queued, so their silence counts from its resumption.
STALL_S = 1.0
STOP_REPORT_ENV = "TQD_STOP_REPORT"  # file in which the supervisor names the node that exited
#: the simulated lab's assistant resets (sim_lab); relative, like ``sim/faults``: a fleet's robot
#: client hears its own robot's (``/robot_1/lab/interventions``), one robot at the root as before
INTERVENTIONS_TOPIC = "lab/interventions"
INTERVENTIONS_KEY = "human_interventions"  # bag metadata: interventions since the client started
MOCAP_HISTORY = 1200  # mocap frames kept for pose_at (4 s at 300 Hz)


class MocapPose(NamedTuple):
    """Planar pose of the robot in one mocap frame: stamp (s, ROS clock), x, y (m), yaw (rad)."""

    stamp: float
    x: float
    y: float
    yaw: float


def pose_from_frame(msg: Any, bodies: tuple[str, ...], yaw_reference: str) -> MocapPose | None:
    """Pose of a RigidBodyArray: centroid of ``bodies``, ZYX yaw of ``yaw_reference``.

    None unless every body is tracked with a finite pose (the descriptor's valid frame).
    """
    found: dict[str, Any] = {b.name: b for b in msg.bodies}
    xs, ys = [], []
    yaw = math.nan
    for name in bodies:
        body = found.get(name)
        if body is None or not body.tracked:
            return None
        p, q = body.pose.position, body.pose.orientation
        if not all(math.isfinite(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w)):
            return None
        xs.append(p.x)
        ys.append(p.y)
        if name == yaw_reference:
            # ZYX yaw of the body: atan2(R[1,0], R[0,0]) of its rotation matrix.
            yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    stamp = stamp_seconds(msg.header.stamp)
    return MocapPose(stamp, sum(xs) / len(xs), sum(ys) / len(ys), yaw)


def supervisor_report() -> str:
    """The supervisor's account of the node whose exit stopped the graph ("" when none).

    ``graph``/``demo`` write ``{"node": ..., "code": ..., "detail": ...}`` to the file named by
    ``TQD_STOP_REPORT`` before they stop the other nodes.
    """
    path = os.environ.get(STOP_REPORT_ENV, "")
    try:
        report = json.loads(Path(path).read_text()) if path else None
    except (OSError, ValueError):
        return ""
    if not isinstance(report, dict) or "node" not in report:
        return ""
    node = str(report["node"])
    detail = str(report.get("detail", "")).strip()
    text = f"{COMPONENTS.get(node, node)}: {node} {report.get('how', 'exited')}"
    return text + (f" ({detail})" if detail else "")


class GraphLab(Node):
    """A node that is a :class:`~tensegrity_qd.lab.Lab` over the driver, descriptor, recorder."""

    def setup_lab(self, record: bool, server_timeout: float, drive_margin: float) -> None:
        """Create the clients and subscriptions of the port."""
        self.record, self.server_timeout, self.drive_margin = record, server_timeout, drive_margin
        self.experiment_id = ""
        group = ReentrantCallbackGroup()
        self.drive_client = ActionClient(self, DriveMotors, "motors/drive", callback_group=group)
        self.compute = self.create_client(ComputeBehavior, "behavior/compute", callback_group=group)
        self.recorder = self.create_client(RecordTrial, "recorder/trial", callback_group=group)
        self.sim_faults: list[tuple[float, str]] = []
        self.create_subscription(String, "sim/faults", self.on_sim_fault, 10)
        # A person (the simulated lab's assistant) carried the robot back: human interventions
        # since this client started, in every trial's metadata (the report counts them).
        self.interventions: list[str] = []
        self.create_subscription(String, INTERVENTIONS_TOPIC, self.on_intervention, 10)
        self.ready = {"motors": False, "mocap": False}
        self.create_subscription(MotorState, "motors/state", self.on_motor_state, 10)
        # Health of the parts, for abort causes: last /motors/state, last bridge diagnostics.
        self.motor_state_seen = math.nan  # monotonic time of the last /motors/state
        self.awake_since = -math.inf  # monotonic time this process last resumed after a stall
        self.bridge_seen, self.bridge_seen_ros, self.bridge_status = math.nan, math.nan, (0, "")
        # The bridge's stream interruptions (ROS s from, to; why), to mark the trial one cut.
        self.bridge_interruptions: dict[int, tuple[float, float, str]] = {}
        self.create_subscription(DiagnosticArray, "diagnostics", self.on_diagnostics, 10)
        self.stop_event = threading.Event()
        self.pending_close: Future | None = None
        self.rest_pub = self.create_publisher(Float64, REST_TOPIC, LOCKSTEP_QOS)
        self.idle_pub = self.create_publisher(Float64, IDLE_TOPIC, LOCKSTEP_QOS)
        self.schedule_answer: dict[str, Any] | None = None  # how the lab began the schedule
        self.create_subscription(String, SCHEDULED_TOPIC, self.on_scheduled, LOCKSTEP_QOS)
        self.active_drive: Any = None  # goal handle of the running drive
        self._mocap_raw: bytes | None = None
        self._mocap_recent: deque[tuple[float, bytes]] = deque(maxlen=MOCAP_HISTORY)  # pose_at
        self._mocap_lock = threading.Lock()
        self._pose_of: tuple[tuple[str, ...], str] = (), ""

    def track_pose(self, bodies: tuple[str, ...], yaw_reference: str,
                   topic: str = "mocap/rigid_bodies") -> None:
        """Keep the newest mocap frame of ``topic`` for :meth:`latest_pose` (decoded on demand)."""
        if yaw_reference not in bodies:
            raise ValueError(f"yaw_reference {yaw_reference!r} is not one of bodies {list(bodies)}")
        self._pose_of = tuple(bodies), yaw_reference
        self.create_subscription(RigidBodyArray, topic, self._on_mocap_raw,
                                 qos_profile_sensor_data, raw=True)  # fmt: skip

    def _on_mocap_raw(self, raw: bytes) -> None:
        sec, nanosec = struct.unpack_from("<iI", raw, 4)  # CDR: 4-byte header, header.stamp
        with self._mocap_lock:  # 300 Hz stream; a pose is needed once per step
            self._mocap_raw = raw
            self._mocap_recent.append((sec + nanosec * 1e-9, raw))

    def pose_at(self, t: float, timeout: float = 10.0) -> tuple[float, float, float] | None:
        """(x, y, yaw) of the first mocap frame stamped at or after ``t`` (ROS clock, s).

        Waits up to ``timeout`` wall s for it (LabStopped on shutdown); None when that frame
        (or, when it is not fully tracked, every later one kept) has no valid pose, or none came.
        Deterministic mode: that frame is one of the physics on the schedule, the same each run.
        """
        def later() -> list[bytes]:
            with self._mocap_lock:
                return [raw for stamp, raw in self._mocap_recent if stamp >= t - 1e-6]

        try:
            self.until(lambda: bool(later()), time.monotonic() + timeout, "mocap frame", poll=0.01)
        except TimeoutError:
            return None
        for raw in later():
            pose = pose_from_frame(deserialize_message(raw, RigidBodyArray), *self._pose_of)
            if pose is not None:
                return pose.x, pose.y, pose.yaw
        return None

    def latest_pose(self) -> MocapPose | None:
        """Pose in the newest mocap frame if every body is tracked in it (see track_pose)."""
        with self._mocap_lock:
            raw = self._mocap_raw
        if raw is None:
            return None
        return pose_from_frame(deserialize_message(raw, RigidBodyArray), *self._pose_of)

    def on_motor_state(self, msg: MotorState) -> None:
        """Pre-flight: the driver reports every strut connected."""
        self.ready["motors"] = bool(msg.all_connected)
        self.motor_state_seen = time.monotonic()

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Remember the bridge's last QTM stream status (level, message)."""
        for status in msg.status:
            if status.name.startswith("qtm_bridge"):
                self.bridge_seen, self.bridge_seen_ros = time.monotonic(), self.now()
                self.bridge_status = (int.from_bytes(status.level, "little")
                                      if isinstance(status.level, bytes) else int(status.level),
                                      status.message)  # fmt: skip
                values = {kv.key: kv.value for kv in status.values}
                with contextlib.suppress(KeyError, ValueError):
                    count = int(values["interruptions"])
                    start, end, why = values["last_interruption"].split(" ", 2)
                    self.bridge_interruptions[count] = (float(start), float(end), why)

    # -- abort causes ---------------------------------------------------------------------
    def stop_cause(self, what: str) -> str:
        """Why the lab stopped while waiting for ``what``, naming the component.

        The supervisor's word first (``graph``/``demo`` write which node exited, and how, to the
        file named by ``TQD_STOP_REPORT`` before they stop the rest), then a part the planner
        sees gone or silent, else the planner's own interruption.
        """
        return (supervisor_report() or self.failed_part() or PLANNER_INTERRUPTED) + (
            f" (while waiting for the {what})"
        )

    def silent(self, seen: float, now: float) -> float:
        """Wall s a part has been silent since ``seen`` (NaN: never heard, never silent).

        Counted from this process's last resumption (:meth:`note_awake`) when that is later: a
        planner stopped or starved for seconds has the parts' messages still in its queues.
        """
        return now - max(seen, self.awake_since) if not math.isnan(seen) else math.nan

    def note_awake(self, last: float) -> float:
        """A wait loop's tick: ``last`` tick more than STALL_S ago means this process stalled."""
        now = time.monotonic()
        if now - last > STALL_S:
            self.awake_since = now
        return now

    def failed_part(self, silent_after: float = PART_SILENT_S) -> str:
        """The first part that is gone or silent ("" when every part looks up)."""
        now = time.monotonic()
        if not self.drive_client.server_is_ready():
            return "driver: the /motors/drive action server is gone"
        if self.silent(self.motor_state_seen, now) > silent_after:
            return f"driver: no /motors/state for {now - self.motor_state_seen:.1f} s"
        # The bridge's diagnostics timer runs on the ROS clock: silent in wall AND ROS time (a
        # slow simulated lab is not a dead bridge).
        if (self.silent(self.bridge_seen, now) > silent_after
                and self.now() - self.bridge_seen_ros > silent_after):  # fmt: skip
            return f"mocap bridge: no qtm_bridge diagnostics for {now - self.bridge_seen:.1f} s"
        level, message = self.bridge_status
        if level >= 2:  # DiagnosticStatus.ERROR
            return f"mocap bridge: {message}"
        if not self.compute.service_is_ready():
            return "descriptor: the /behavior/compute service is gone"
        if self.record and not self.recorder.service_is_ready():
            return "recorder: the /recorder/trial service is gone"
        return ""

    def on_mocap(self, msg: RigidBodyArray) -> None:
        """Pre-flight: mocap frames with every body tracked arrive."""
        self.ready["mocap"] = bool(msg.bodies) and all(b.tracked for b in msg.bodies)

    def on_intervention(self, msg: String) -> None:
        """Count a human intervention (the lab assistant's reset of the robot)."""
        self.interventions.append(msg.data)
        self.get_logger().warning(f"human intervention {len(self.interventions)}: {msg.data}")

    def on_sim_fault(self, msg: String) -> None:
        """Remember simulated-lab faults (ROS-clock time) to fail the trial they hit."""
        self.sim_faults.append((self.now(), msg.data))

    # -- waiting on the graph -------------------------------------------------------------
    def call(
        self,
        request: Callable[[], Future],
        timeout: float,
        what: str,
        component: str = "",
        watch_driver: bool = False,
        cancel: threading.Event | None = None,
    ) -> Any:
        """Send a request from the executor's thread (closes rclpy's action-client race), wait.

        LabStopped on shutdown names the cause (:meth:`stop_cause`), also when, with
        ``watch_driver``, the driver's /motors/state went silent (it would never answer);
        TimeoutError after ``timeout`` names the part that failed, else ``component``; None as
        soon as ``cancel`` is set.
        """
        executor, done = self.executor, threading.Event()
        future = request() if executor is None else self._in_executor(executor, request)
        future.add_done_callback(lambda _f: done.set())
        deadline = tick = time.monotonic()
        deadline += timeout
        while not done.wait(0.05):
            tick = self.note_awake(tick)
            if self.stop_event.is_set():
                raise LabStopped(self.stop_cause(what))
            if cancel is not None and cancel.is_set():
                return None
            if time.monotonic() > deadline:
                part = self.failed_part() or f"{component}: no answer within {timeout:.0f} s"
                raise TimeoutError(f"{part} (while waiting for the {what})")
            if watch_driver and self.silent(self.motor_state_seen, tick) > DRIVER_SILENT_S:
                raise LabStopped(self.stop_cause(what))  # a dead driver never answers
        return future.result()

    @staticmethod
    def _in_executor(executor: Any, request: Callable[[], Future]) -> Future:
        task, ran = executor.create_task(request), threading.Event()
        task.add_done_callback(lambda _t: ran.set())
        if not ran.wait(10.0) or task.result() is None:
            raise TimeoutError(f"the executor did not send {request}: {task.exception()}")
        return task.result()  # type: ignore[no-any-return]

    def until(
        self, ready: Callable[[], bool], deadline: float, what: str, poll: float = 0.05,
        budget: float | None = None,
    ) -> None:
        """Wait until ``ready()``; LabStopped on shutdown, TimeoutError naming ``what``.

        ``budget``: the wait's whole time, for the message (default ``server_timeout``).
        """
        while not ready():
            if self.stop_event.is_set():
                raise LabStopped(self.stop_cause(what))
            if time.monotonic() > deadline:
                waited = self.server_timeout if budget is None else budget
                raise TimeoutError(f"no {what} after {waited:.0f} s")
            time.sleep(poll)

    def wait_for_servers(self, timeout: float | None = None) -> None:
        """Driver, descriptor (and recorder) up; mocap fully tracked; every strut connected.

        Within ``timeout`` wall s (default ``server_timeout``); TimeoutError names what is not.
        """
        budget = self.server_timeout if timeout is None else timeout
        deadline = time.monotonic() + budget
        self.ready["mocap"] = False  # a fresh frame (a pre-flight again: a robot joining)
        self.until(self.drive_client.server_is_ready, deadline, "/motors/drive action server",
                   budget=budget)
        self.until(self.compute.service_is_ready, deadline, "/behavior/compute service", budget=budget)
        if self.record:
            self.until(self.recorder.service_is_ready, deadline, "/recorder/trial service",
                       budget=budget)
        probe = helper_node(self, "preflight")  # keeps 300 Hz
        probe.create_subscription(RigidBodyArray, "mocap/rigid_bodies", self.on_mocap,
                                  qos_profile_sensor_data)  # off the planner's executor  # fmt: skip
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(probe)
        try:
            self.until(lambda: executor.spin_once(timeout_sec=0.05) or self.ready["mocap"],
                       deadline, "fully tracked mocap frame on /mocap/rigid_bodies",
                       budget=budget)  # fmt: skip
        finally:
            executor.shutdown()
            probe.destroy_node()
        self.until(lambda: self.ready["motors"], deadline, "motors (all struts connected)",
                   budget=budget)

    # -- the Lab port -----------------------------------------------------------------------
    def now(self) -> float:
        """ROS-clock seconds."""
        return float(self.get_clock().now().nanoseconds) * 1e-9

    def sleep(self, seconds: float) -> None:
        """Sleep on the ROS clock, interruptible by shutdown."""
        end = self.now() + seconds
        self.until(lambda: self.now() >= end, time.monotonic() + 1e9, "cooldown", poll=0.01)

    def flush_recording(self, timeout: float = 30.0) -> None:
        """Wait for the previous trial's bag to be closed (also while stopping)."""
        future, self.pending_close = self.pending_close, None
        deadline = time.monotonic() + timeout
        if future is not None and not future.done():  # woken by the answer, not a 20 ms poll
            closed = threading.Event()
            future.add_done_callback(lambda _f: closed.set())
            while not future.done() and (left := deadline - time.monotonic()) > 0:
                closed.wait(min(left, 0.1))
        if future is None or not future.done():
            if future is not None:
                self.get_logger().error(f"trial_recorder close: no answer within {timeout:.0f} s")
            return
        if not future.result().success:
            self.get_logger().error(f"trial_recorder: {future.result().message}")

    def open_recording(
        self, spec: TrialSpec, path: Path, metadata: dict[str, str]
    ) -> float | None:
        """OPEN the trial's bag (after the previous one is closed); its first frame's stamp."""
        return self.start_recording(spec, path, metadata)()

    def start_recording(
        self, spec: TrialSpec, path: Path, metadata: dict[str, str]
    ) -> Callable[[], float | None]:
        """Send the OPEN (after the previous bag is closed); the call returned waits for its answer.

        The deterministic schedule drives right after the OPEN is sent: a lab held at the
        scheduled start streams the bag's first frame only once the drive begins.
        """
        self.flush_recording()
        request = RecordTrial.Request(command=RecordTrial.Request.OPEN, experiment_id=self.experiment_id,
                                      trial_id=spec.trial_id, bag_path=str(path),
                                      parameters=list(spec.parameters),
                                      metadata_json=json.dumps({**metadata, INTERVENTIONS_KEY:
                                                                str(len(self.interventions))}))  # fmt: skip
        executor = self.executor
        try:
            future = self._in_executor(executor, lambda: self.recorder.call_async(request)) \
                if executor is not None else self.recorder.call_async(request)  # fmt: skip
        except TimeoutError as exc:  # a missing bag must not stop a run
            self.get_logger().error(str(exc))
            return lambda: None

        def answer() -> float | None:
            deadline = time.monotonic() + 30.0
            while not future.done():
                if self.stop_event.is_set():
                    raise LabStopped(self.stop_cause("trial_recorder"))
                if time.monotonic() > deadline:
                    part = self.failed_part() or "recorder: no answer within 30 s"
                    self.get_logger().error(f"{part} (while waiting for the trial_recorder)")
                    return None
                time.sleep(0.005)
            response = future.result()
            if not response.success:
                self.get_logger().error(f"trial_recorder: {response.message}")
                return None
            first = bag_io.first_frame_of(response.message)
            return None if first is None else first * 1e-9

        return answer

    def schedule_starts(self, rest: float) -> bool:
        """Deterministic mode: every drive starts ``rest`` s after the previous one's end.

        The simulated lab holds its physics for it (0: no schedule). False (nothing sent) when no
        lab listens.
        """
        if self.rest_pub.get_subscription_count() == 0:
            return False
        self.schedule_answer = None
        self.rest_pub.publish(Float64(data=float(rest)))
        return True

    def starts_idle(self) -> None:
        """Deterministic fleet: this robot's next drive waits for the others (IDLE_TOPIC).

        The simulated lab no longer holds every robot's physics at its scheduled start.
        """
        self.idle_pub.publish(Float64(data=-1.0))

    def starts_pending(self, at: float | None) -> None:
        """A drive of this robot is pending again: the lab holds for its start from lab time ``at``.

        ``at`` (lab s): the next start of the robot that ended the wait (None: at once).
        """
        self.idle_pub.publish(Float64(data=max(0.0, float(at)) if at is not None else 0.0))

    def on_scheduled(self, msg: String) -> None:
        """The simulated lab began a schedule (SCHEDULED_TOPIC): start pose or a snapshot."""
        with contextlib.suppress(ValueError):
            answer = json.loads(msg.data)
            if isinstance(answer, dict):
                self.schedule_answer = answer

    def schedule_begun(self, timeout: float = 10.0) -> dict[str, Any] | None:
        """How the lab began the schedule last sent: ``{"restored": bool, "start": lab s}``.

        ``restored``: the robot is where a resumed experiment's snapshot left it, the next drive
        starts at ``start``; None when the lab said nothing within ``timeout`` wall s.
        """
        deadline = time.monotonic() + timeout
        while self.schedule_answer is None:
            if self.stop_event.is_set():
                raise LabStopped(self.stop_cause("the lab's schedule"))
            if time.monotonic() > deadline:
                return None
            time.sleep(0.01)
        return self.schedule_answer

    def close_recording(self, spec: TrialSpec, status: int, reason: str = "") -> None:
        """CLOSE the bag (with the abort cause); it overlaps the cooldown (the next OPEN waits)."""
        request = RecordTrial.Request(command=RecordTrial.Request.CLOSE, trial_id=spec.trial_id,
                                      experiment_id=self.experiment_id, reason=reason,
                                      status=int(status))  # fmt: skip
        executor = self.executor
        self.pending_close = self._in_executor(executor, lambda: self.recorder.call_async(request)) \
            if executor is not None else self.recorder.call_async(request)  # fmt: skip

    def drive(self, spec: TrialSpec, cancel: threading.Event | None = None) -> DriveResult:
        """Run the drive action; on shutdown or ``cancel`` cancel it (the driver stops the motors).

        A drive canceled through ``cancel`` ends CANCELED with the driver's stamps.
        """
        goal = DriveMotors.Goal(speeds=list(spec.parameters),
                                duration=Duration(seconds=spec.duration).to_msg())  # fmt: skip
        try:
            handle = self.call(lambda: self.drive_client.send_goal_async(goal), 30.0, "drive goal",
                               "driver")  # fmt: skip
        except TimeoutError as exc:
            raise LabStopped(str(exc)) from exc
        if not handle.accepted:
            return DriveResult(DriveStatus.REJECTED)
        self.active_drive = handle
        try:
            timeout = spec.duration * 50 + self.drive_margin
            response = self.call(handle.get_result_async, timeout, "drive result", "driver",
                                 watch_driver=True, cancel=cancel)  # fmt: skip
            if response is None:  # the caller canceled: stop the motors now, wait for the driver
                self._in_executor(self.executor, handle.cancel_goal_async)
                response = self.call(handle.get_result_async, 10.0, "drive cancel", "driver")
            result = response.result
        except (LabStopped, TimeoutError) as exc:
            self._in_executor(self.executor, handle.cancel_goal_async)  # the driver stops them
            if isinstance(exc, TimeoutError):
                raise LabStopped(str(exc)) from exc
            raise
        finally:
            self.active_drive = None
        return DriveResult(DriveStatus(result.status), stamp_seconds(result.motors_on),
                           stamp_seconds(result.motors_off), result.message)  # fmt: skip

    def cancel_active_drive(self) -> None:
        """Cancel the running drive goal, if any (the driver stops every motor); any thread."""
        handle = self.active_drive
        if handle is not None:
            handle.cancel_goal_async()

    def measure(self, start: float, end: float) -> Measurement:
        """Call /behavior/compute for the window."""
        request = ComputeBehavior.Request()
        request.start, request.end = to_stamp(start), to_stamp(end)
        try:
            r = self.call(lambda: self.compute.call_async(request), 30.0, "behavior compute",
                          "descriptor")  # fmt: skip
        except TimeoutError as exc:
            raise LabStopped(str(exc)) from exc
        b = r.behavior
        return Measurement(r.success, b.dx, b.dy, b.dpsi, b.tracking_quality, b.frames,
                           stamp_seconds(b.start), stamp_seconds(b.end), r.message,
                           int(b.dropped_frames))  # fmt: skip

    def faults(self, start: float, end: float) -> list[str]:
        """Simulated-lab faults reported in the window, and mocap stream interruptions in it."""
        cut = [f"mocap bridge: {why} (stream interrupted from {a:.2f} s"
               + (f" to {b:.2f} s)" if math.isfinite(b) else ")")
               for a, b, why in self.bridge_interruptions.values()
               if a <= end and (not math.isfinite(b) or b >= start)]  # fmt: skip
        return cut + [m for t, m in self.sim_faults if start <= t <= end]



class RobotClient(GraphLab):
    """One robot's client in a fleet's planner: a node under the robot's namespace.

    Its relative names resolve there (``/robot_1/motors/drive``, ``/robot_1/behavior/compute``,
    ``/robot_1/recorder/trial``, ...); the experiment's names stay absolute. Global ``--ros-args``
    (the planner's ``__node``/``__ns`` remaps, its parameters) do not apply to it.
    """

    def __init__(self, namespace: str, name: str, use_sim_time: bool, record: bool,
                 server_timeout: float, drive_margin: float) -> None:  # fmt: skip
        super().__init__(name, namespace=namespace, use_global_arguments=False,
                         start_parameter_services=False,
                         parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])  # fmt: skip
        self.setup_lab(record, server_timeout, drive_margin)
