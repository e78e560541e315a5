"""`navigator` node: serves ``navigate`` (tensegrity_msgs/action/Navigate) with a repertoire.

A thin shell over :mod:`tensegrity_nav.episode`: each goal runs :func:`run_episode` through a
:class:`GraphRobot` port. One step: open the step's bag (``/recorder/trial``, episode id and step
in its metadata), drive the elite's parameters (``/motors/drive``), compute the behavior between
the driver's on/off stamps (``/behavior/compute``), wait ``cooldown`` on the ROS clock, take the
pose from ``/mocap/rigid_bodies``, publish the step's TrialRecord (``/qd/trial``) and close the
bag; the next step is planned from that pose. The GP model of the robot persists across goals
(the damage is the robot's) unless a goal sets ``reset_adaptation``.

Bad start-up parameters (no experiment folder, no checkpoint, unknown arm, empty archive) stop
the node with the reason before anything moves. A goal while another runs is rejected; a bad goal
(outside the arena, out of reach in its budget, no tracked pose) ends REJECTED with the reason and
nothing moves; a cancel cancels the running drive goal at once (the driver stops the motors).

Process layout: node ``navigator`` (parameters, the action server) on a multi-threaded executor
(the episode blocks one of its threads; goals and cancels are answered by the others) and node
``navigator_io`` (driver/descriptor/recorder clients, mocap) on a single-threaded executor in the
main thread; every request is sent from that executor's thread by the graph client
(:class:`~tensegrity_qd.nodes.graph_lab.GraphLab`, the planner's Lab port too).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.time import Time
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from tensegrity_live.nav_markers import NavigationView
from tensegrity_live.viz_node import to_marker
from tensegrity_msgs.action import Navigate
from tensegrity_msgs.msg import TrialRecord
from tensegrity_nav.adaptation import GpSettings
from tensegrity_nav.episode import (
    EpisodeResult,
    NavigationGoal,
    Navigator,
    NavStatus,
    StepOutcome,
    StepRecord,
    run_episode,
)
from tensegrity_nav.planning import Arena, Plan, PlannerSettings, Pose2D, sequence_poses
from tensegrity_nav.repertoire import RepertoireError, load_repertoire
from tensegrity_qd.core import TrialSpec
from tensegrity_qd.lab import DriveStatus, LabStopped
from tensegrity_qd.nodes.graph_lab import GraphLab

NAV_PROTOCOL = "navigation"  # TrialRecord.protocol and the bags' "kind" of a navigation step
VIZ_TOPIC = "/viz/navigation"  # the live picture of the episode (tensegrity_live.nav_markers)


class ConfigurationError(ValueError):
    """Bad parameters: reported at start-up, before any motor turns."""


def stamp_of(seconds: float) -> Any:
    """Float seconds (NaN = zero stamp) to builtin_interfaces/Time."""
    if not math.isfinite(seconds):
        return Time().to_msg()
    return Time(nanoseconds=round(seconds * 1e9)).to_msg()


class GraphRobot:
    """The episode's :class:`~tensegrity_nav.episode.Robot` port over the graph client.

    Every request goes through :class:`~tensegrity_qd.nodes.graph_lab.GraphLab` (the planner's
    Lab port): one implementation of drive, measure, record, pose and clock.
    """

    def __init__(self, io: NavigatorIo, node: NavigatorNode) -> None:
        self.io = io
        self.node = node
        self.episode_id = ""
        self.goal: NavigationGoal | None = None
        self.cancel = threading.Event()
        self.pending_step: dict[str, str] = {}
        self.pending_plan: tuple[Pose2D, Plan] | None = None
        self.view = NavigationView()

    def show(self) -> None:
        """Publish the navigation picture (live view; the open step's bag records it)."""
        header = Header(frame_id=self.node.frame_id, stamp=self.io.get_clock().now().to_msg())
        self.io.viz_pub.publish(MarkerArray(markers=[to_marker(m, header)
                                                     for m in self.view.markers()]))  # fmt: skip

    def show_plan(self, step: int) -> None:
        """The step about to run: the plan from the pose, recorded vs GP-corrected displacement."""
        if self.pending_plan is None or self.goal is None:
            return
        pose, plan = self.pending_plan
        nav = self.node.navigator
        mean, _ = nav.model.predict()
        scale = nav.scale(self.goal)
        poses = sequence_poses(pose, plan.sequence, mean, scale)
        recorded = nav.repertoire.behaviors[plan.elite] * scale
        self.view.planned(
            (pose.x, pose.y, pose.psi), [(p.x, p.y, p.psi) for p in poses], recorded,
            plan.predicted,
            f"step {step + 1}: {pose.distance_to(self.goal.x, self.goal.y):.2f} m to go, "
            f"GP {nav.model.observations} obs",
        )  # fmt: skip
        self.show()

    # -- the port ---------------------------------------------------------------------------
    def pose(self) -> Pose2D | None:
        """Newest valid mocap pose at most ``pose_max_age`` old (ROS clock); waits up to 2 s."""
        deadline = time.monotonic() + 2.0
        while True:
            latest = self.io.latest_pose()
            if latest is not None and self.io.now() - latest.stamp <= self.node.pose_max_age:
                return Pose2D(latest.x, latest.y, latest.yaw)
            if time.monotonic() > deadline or self.io.stop_event.is_set():
                why = (
                    "no mocap frame with every body tracked"
                    if latest is None
                    else f"newest mocap pose is {self.io.now() - latest.stamp:.2f} s old"
                )
                self.io.get_logger().warning(f"no current pose: {why}")
                return None
            time.sleep(0.02)

    def wait_pose_after(self, t: float, timeout: float = 10.0) -> None:
        """Wait for a valid pose stamped at or after ``t`` (ROS clock), at most ``timeout`` s."""
        self.io.until(lambda: (p := self.io.latest_pose()) is not None and p.stamp >= t,
                      time.monotonic() + timeout, "mocap pose", poll=0.01)  # fmt: skip

    def execute(self, step: int, parameters: tuple[int, int, int], duration: float) -> StepOutcome:
        """One step through the graph, recorded to its own bag."""
        io, node = self.io, self.node
        assert self.goal is not None
        spec = TrialSpec(trial_id=step, parameters=parameters, phase="step", arm=node.arm,
                         skip=False, parent_trial_id=None, duration=duration)  # fmt: skip
        bag = node.results_dir / self.episode_id / f"step_{step:03d}"
        meta = dict(self.pending_step, step=str(step), duration=str(duration))
        io.experiment_id = self.episode_id
        if node.record:
            bag.parent.mkdir(parents=True, exist_ok=True)
            io.open_recording(spec, bag, meta)
        self.show_plan(step)
        outcome = self._drive_and_measure(spec)
        status = {
            None: TrialRecord.STATUS_OK,
            NavStatus.TRACKING_LOST: TrialRecord.STATUS_TRACKING_LOST,
            NavStatus.DRIVER_FAULT: TrialRecord.STATUS_DRIVER_FAULT,
        }.get(outcome.failure, TrialRecord.STATUS_ABORTED)
        if outcome.failure is None:
            if not self.cancel.is_set():  # the settled pose after the step ends up in its bag
                io.sleep(node.cooldown)
            with contextlib.suppress(TimeoutError):
                self.wait_pose_after(io.now() - 1e-3)
            after = io.latest_pose()
            if after is not None:
                left = math.hypot(self.goal.x - after.x, self.goal.y - after.y)
                self.view.stepped(outcome.behavior, (after.x, after.y, after.yaw),
                                  f"step {step + 1} done: {left:.2f} m to go")  # fmt: skip
                self.show()
        record = TrialRecord()
        record.header.stamp = io.get_clock().now().to_msg()
        record.experiment_id, record.trial_id = self.episode_id, step
        record.protocol, record.phase, record.arm = NAV_PROTOCOL, "step", node.arm
        record.parameters = list(parameters)
        record.duration = float(duration)
        record.status = status
        record.status_detail = outcome.message
        record.behavior.dx, record.behavior.dy, record.behavior.dpsi = outcome.behavior
        record.behavior.start = stamp_of(outcome.motors_on)
        record.behavior.end = stamp_of(outcome.motors_off)
        record.fitness, record.bin = math.nan, -1
        record.motors_on, record.motors_off = record.behavior.start, record.behavior.end
        io.trial_pub.publish(record)
        if node.record:  # closes while the next step is planned; the next OPEN waits for it
            io.close_recording(spec, status, outcome.message)
        return outcome

    def _drive_and_measure(self, spec: TrialSpec) -> StepOutcome:
        if self.cancel.is_set():
            return StepOutcome(NavStatus.CANCELED, message="canceled before the step")
        drive = self.io.drive(spec, cancel=self.cancel)
        on, off = drive.motors_on, drive.motors_off
        if drive.status == DriveStatus.REJECTED:
            return StepOutcome(NavStatus.DRIVER_FAULT, message="the driver rejected the drive goal")
        if drive.status == DriveStatus.CANCELED:
            return StepOutcome(NavStatus.CANCELED, message="canceled during a step", motors_on=on,
                               motors_off=off)  # fmt: skip
        if drive.status != DriveStatus.SUCCEEDED:
            return StepOutcome(NavStatus.DRIVER_FAULT, message=f"driver: {drive.message}",
                               motors_on=on, motors_off=off)  # fmt: skip
        m = self.io.measure(on, off)
        if not m.ok:
            return StepOutcome(NavStatus.TRACKING_LOST, (m.dx, m.dy, m.dpsi),
                               f"descriptor: {m.message}", on, off)  # fmt: skip
        return StepOutcome(None, (m.dx, m.dy, m.dpsi), "", on, off)


class NavigatorIo(GraphLab):
    """The graph client (driver, descriptor, recorder, mocap pose) and the step records."""

    def __init__(
        self, bodies: tuple[str, ...], yaw_reference: str, mocap_topic: str, use_sim_time: bool,
        record: bool, server_timeout: float,
    ) -> None:  # fmt: skip
        super().__init__(
            "navigator_io", parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)]
        )
        self.setup_lab(record, server_timeout, drive_margin=30.0)
        self.track_pose(bodies, yaw_reference, mocap_topic)
        # latched like the planner's records: viz_publisher asks for TRANSIENT_LOCAL
        records = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.trial_pub = self.create_publisher(TrialRecord, "/qd/trial", records)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.viz_pub = self.create_publisher(MarkerArray, VIZ_TOPIC, latched)


class NavigatorNode(Node):
    """Parameters and the ``navigate`` action server."""

    def __init__(self) -> None:
        super().__init__("navigator")
        d = self.declare_parameter
        experiment_dir = str(d("experiment_dir", "").value)
        self.arm = str(d("arm", "map_elites").value)
        self.corrected = bool(d("corrected", False).value)
        self.adapt = bool(d("adapt", True).value)
        self.results_dir = Path(str(d("results_dir", "results/navigation").value)).expanduser()
        self.record = bool(d("record", True).value)
        radius = float(d("arena_radius", 1.0).value)
        centre = [float(v) for v in d("arena_centre", [0.0, 0.0]).value]
        margin = float(d("edge_margin", 0.15).value)
        self.default_tolerance = float(d("tolerance", 0.10).value)
        self.default_max_steps = int(d("max_steps", 10).value)
        self.cooldown = float(d("cooldown", 2.0).value)
        self.pose_max_age = float(d("pose_max_age", 1.0).value)
        self.server_timeout = float(d("server_timeout", 60.0).value)
        horizon = int(d("horizon", 2).value)
        beam = int(d("beam", 24).value)
        step_cost = float(d("step_cost", 0.03).value)
        edge_weight = float(d("edge_weight", 4.0).value)
        edge_from_target = bool(d("edge_from_target", True).value)
        uncertainty_weight = float(d("uncertainty_weight", 0.5).value)
        length_scale = float(d("gp_length_scale", 0.2).value)
        self.bodies = tuple(str(v) for v in d("bodies", ["strut_1", "strut_2", "strut_3"]).value)
        self.yaw_reference = str(d("yaw_reference", "strut_1").value)
        self.mocap_topic = str(d("mocap_topic", "/mocap/rigid_bodies").value)
        self.frame_id = str(d("frame_id", "mocap").value)
        if not experiment_dir:
            raise ConfigurationError("parameter experiment_dir is required (an experiment folder)")
        if self.yaw_reference not in self.bodies:
            raise ConfigurationError(
                f"yaw_reference {self.yaw_reference!r} is not one of bodies {list(self.bodies)}"
            )
        if len(centre) != 2:
            raise ConfigurationError(f"arena_centre needs [x, y] in metres, got {centre}")
        if self.cooldown < 0 or self.default_tolerance <= 0 or self.default_max_steps < 1:
            raise ConfigurationError("cooldown must be >= 0, tolerance > 0 and max_steps >= 1")
        try:
            repertoire = load_repertoire(experiment_dir, self.arm, self.corrected)
            self.navigator = Navigator(
                repertoire,
                adapt=self.adapt,
                arena=Arena(radius, centre[0], centre[1], margin),
                planner=PlannerSettings(horizon, beam, step_cost, edge_weight, uncertainty_weight,
                                        edge_from_target),
                gp=GpSettings(length_scale=length_scale),
            )
        except (RepertoireError, ValueError) as exc:
            raise ConfigurationError(str(exc)) from exc
        sim_time = bool(self.get_parameter("use_sim_time").value)
        self.io = NavigatorIo(self.bodies, self.yaw_reference, self.mocap_topic, sim_time,
                              self.record, self.server_timeout)
        self.robot = GraphRobot(self.io, self)
        self.busy = threading.Lock()
        self.episodes = 0
        group = ReentrantCallbackGroup()
        self.server = ActionServer(
            self, Navigate, "navigate", execute_callback=self.execute,
            goal_callback=self.on_goal, cancel_callback=self.on_cancel, callback_group=group,
        )  # fmt: skip
        self.get_logger().info(
            f"navigator ready: {len(repertoire)} elites of arm {self.arm!r} from {experiment_dir} "
            f"(trials of {repertoire.duration:g} s, longest step {repertoire.max_step:.3f} m), "
            f"adaptation {'on' if self.adapt else 'off'}, arena radius {radius} m"
        )

    def on_goal(self, goal: Any) -> GoalResponse:
        """Reject a goal while another runs (it would fight over the motors)."""
        if self.busy.locked():
            self.get_logger().warning(
                f"rejected goal ({goal.x:.3f}, {goal.y:.3f}): another navigation goal is running"
            )
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def on_cancel(self, _handle: Any) -> CancelResponse:
        """Accept every cancel: stop the running step's motors at once."""
        self.robot.cancel.set()  # the graph client cancels the drive goal within 50 ms
        return CancelResponse.ACCEPT

    def wait_for_servers(self) -> str:
        """'' when driver, descriptor (recorder), full mocap and every strut are up; else why."""
        try:
            self.io.wait_for_servers()
        except (TimeoutError, LabStopped) as exc:
            return str(exc)
        return ""

    def execute(self, handle: Any) -> Any:
        """Run one episode (blocks this executor thread; goals/cancels use the others)."""
        with self.busy:
            try:
                return self._execute(handle)
            except Exception as exc:  # never leave a goal without a state, motors stopped
                self.io.cancel_active_drive()
                self.get_logger().error(f"navigation failed: {type(exc).__name__}: {exc}")
                handle.abort()
                return Navigate.Result(
                    status=Navigate.Result.STATUS_DRIVER_FAULT, message=f"navigator error: {exc}"
                )

    def _execute(self, handle: Any) -> Any:
        req = handle.request
        goal = NavigationGoal(
            x=float(req.x),
            y=float(req.y),
            tolerance=float(req.tolerance) or self.default_tolerance,
            max_steps=int(req.max_steps) or self.default_max_steps,
            duration=float(req.step_duration),
        )
        self.episodes += 1
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        episode_id = f"episode_{stamp}_{self.episodes:03d}"
        robot = self.robot
        robot.cancel.clear()
        robot.episode_id, robot.goal = episode_id, goal
        arena = self.navigator.arena
        robot.view.arena = (arena.centre_x, arena.centre_y, arena.radius)
        robot.view.start((goal.x, goal.y), goal.tolerance, None)
        robot.pending_plan = None
        robot.show()
        log = self.get_logger()
        result = Navigate.Result(episode_id=episode_id)
        missing = self.wait_for_servers()
        if missing:
            episode = EpisodeResult(NavStatus.REJECTED, missing, None, None, goal)
        else:
            if req.reset_adaptation:
                self.navigator.model.reset()
            nav = self.navigator

            def canceled() -> bool:
                return robot.cancel.is_set() or bool(handle.is_cancel_requested)

            def on_step(rec: StepRecord) -> None:
                handle.publish_feedback(self.feedback(rec))
                log.info(
                    f"{episode_id} step {rec.step}: p={rec.parameters} predicted "
                    f"({rec.predicted[0]:+.3f}, {rec.predicted[1]:+.3f}) m, measured "
                    f"({rec.measured[0]:+.3f}, {rec.measured[1]:+.3f}) m, "
                    f"{rec.distance:.3f} m left"
                )

            def on_plan(_step: int, pose: Pose2D, plan: Plan) -> None:
                robot.pending_step = self.step_metadata(episode_id, goal, pose, plan)
                robot.pending_plan = pose, plan

            try:
                episode = run_episode(
                    nav, robot, goal, on_step=on_step, on_plan=on_plan, canceled=canceled
                )
            except LabStopped as exc:  # shutdown, or a part of the graph failed (it is named)
                stopping = self.io.stop_event.is_set()
                episode = EpisodeResult(
                    NavStatus.CANCELED if stopping else NavStatus.DRIVER_FAULT,
                    f"navigator stopping: {exc.cause}" if stopping else exc.cause, None, None, goal,
                )  # fmt: skip
            except TimeoutError as exc:
                episode = EpisodeResult(NavStatus.DRIVER_FAULT, str(exc), None, None, goal)
            finally:
                self.io.flush_recording(5.0 if self.io.stop_event.is_set() else 30.0)
        result.status = int(episode.status)
        result.message = episode.message
        result.steps = len(episode.steps)
        final = episode.final
        result.final_error = float(episode.final_error) if final is not None else math.nan
        if final is not None:
            result.final_pose.position.x, result.final_pose.position.y = final.x, final.y
            result.final_pose.orientation.z = math.sin(final.psi / 2)
            result.final_pose.orientation.w = math.cos(final.psi / 2)
        text = f"{episode_id}: {episode.status.name} — {episode.message}"
        if episode.status == NavStatus.REACHED:
            log.info(text)
        else:
            log.warning(text)
        if episode.status == NavStatus.REACHED:
            handle.succeed()
        elif episode.status == NavStatus.CANCELED and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return result

    def step_metadata(
        self, episode_id: str, goal: NavigationGoal, pose: Pose2D, plan: Plan
    ) -> dict[str, str]:
        """What the step's bag carries besides the mocap stream (JSON object of strings)."""
        elite = plan.elite
        rep = self.navigator.repertoire
        values: dict[str, Any] = {
            "kind": NAV_PROTOCOL, "episode_id": episode_id,
            "target_x": goal.x, "target_y": goal.y, "tolerance": goal.tolerance,
            "max_steps": goal.max_steps, "adapt": self.navigator.adapt,
            "repertoire": rep.source, "arm": rep.arm, "elite_trial_id": int(rep.trial_ids[elite]),
            "recorded_dx": rep.behaviors[elite, 0], "recorded_dy": rep.behaviors[elite, 1],
            "recorded_dpsi": rep.behaviors[elite, 2],
            "predicted_dx": plan.predicted[0], "predicted_dy": plan.predicted[1],
            "predicted_dpsi": plan.predicted[2], "predicted_std_dx": plan.predicted_std[0],
            "predicted_std_dy": plan.predicted_std[1], "predicted_std_dpsi": plan.predicted_std[2],
            "pose_x": pose.x, "pose_y": pose.y, "pose_yaw": pose.psi,
            "observations": self.navigator.model.observations,
        }  # fmt: skip
        return {k: (str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, float)
                    else str(v)) for k, v in values.items()}  # fmt: skip

    def feedback(self, rec: StepRecord) -> Any:
        """Navigate feedback of one executed step."""
        fb = Navigate.Feedback()
        fb.step = rec.step
        fb.parameters = list(rec.parameters)
        fb.elite_trial_id = int(self.navigator.repertoire.trial_ids[rec.elite])
        fb.predicted = [float(v) for v in rec.predicted]
        fb.predicted_std = [float(v) for v in rec.predicted_std]
        fb.measured = [float(v) for v in rec.measured]
        fb.pose.position.x, fb.pose.position.y = rec.pose_after.x, rec.pose_after.y
        fb.pose.orientation.z = math.sin(rec.pose_after.psi / 2)
        fb.pose.orientation.w = math.cos(rec.pose_after.psi / 2)
        fb.yaw = rec.pose_after.psi
        fb.distance_left = rec.distance
        return fb


def main(args: list[str] | None = None) -> None:
    """Run the navigator until SIGINT/SIGTERM; a running step's motors are stopped on exit."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = NavigatorNode()
    except ConfigurationError as exc:
        print(f"navigator: cannot start: {exc}", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from exc
    except KeyboardInterrupt:  # SIGINT while the repertoire loads: nothing moved yet
        print("navigator: interrupted while starting", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(130) from None
    io_executor = SingleThreadedExecutor()
    server_executor = MultiThreadedExecutor(num_threads=3)
    io_executor.add_node(node.io)
    server_executor.add_node(node)

    def on_signal(_signum: int, _frame: Any) -> None:
        node.robot.cancel.set()
        node.io.stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    def serve() -> None:  # spin_once, not spin: the thread ends within 50 ms of the stop
        while not node.io.stop_event.is_set():
            server_executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=serve, name="navigate", daemon=True)
    thread.start()
    try:
        while not node.io.stop_event.is_set():
            io_executor.spin_once(timeout_sec=0.05)
    finally:
        node.io.stop_event.set()
        node.io.cancel_active_drive()  # the driver stops the motors of a running step
        deadline = time.monotonic() + 3.0  # a running episode ends (its cancel needs this spin)
        while time.monotonic() < deadline and node.busy.locked():
            io_executor.spin_once(timeout_sec=0.02)
        for _ in range(10):  # let the cancel request leave before the context goes
            io_executor.spin_once(timeout_sec=0.01)
        thread.join(timeout=1.0)
        server_executor.shutdown(timeout_sec=1.0)
        io_executor.shutdown()
        node.io.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()
    # Everything is stopped and destroyed; the interpreter's own teardown of the numerical stack
    # (pyribs/numba, scikit-learn) took 2-3 s here, past launch's 5 s SIGINT grace under load.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
