"""`map_elites` node: the planner. Runs an experiment protocol trial by trial through the graph.

Per trial: ask the scheduler (:class:`tensegrity_qd.core.schedulers.experiment.Experiment`) for ``p``, checkpoint,
open the trial's bag (``/recorder/trial``), drive the motors (``/motors/drive`` action), compute
the behavior between the actual on/off stamps (``/behavior/compute``), tell the scheduler,
publish the trial record (``/qd/trial``) and archive status (``/qd/archive_status``), checkpoint
atomically, close the bag, cool down. Trials below the speed threshold are recorded as skipped
without robot time. After a crash, rerunning with the same ``experiment_id`` resumes: the
interrupted trial is recorded as aborted and retried under the next trial id.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.time import Time
from std_msgs.msg import String

from tensegrity_msgs.action import DriveMotors
from tensegrity_msgs.msg import ArchiveStatus, Elite, MotorState, RigidBodyArray, TrialRecord
from tensegrity_msgs.srv import ComputeBehavior, QueryArchive, RecordTrial
from tensegrity_qd.core import (
    STATUS_ABORTED,
    STATUS_DRIVER_FAULT,
    STATUS_NAMES,
    STATUS_OK,
    STATUS_SIM_FAULT,
    STATUS_TRACKING_LOST,
    EliteEntry,
    ExperimentConfig,
    GridSpec,
    RepeatabilityConfig,
    Scheduler,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
    make_config,
    new_scheduler,
)
from tensegrity_qd.io import CheckpointError, load_scheduler, save_experiment

PACKAGE_VERSION = "0.1.0"
CHECKPOINT = "checkpoint.json"


class ShutdownRequestedError(Exception):
    """The node is shutting down (SIGINT/SIGTERM) while a trial runs."""


class ConfigurationError(ValueError):
    """Bad parameters: reported before any motor turns."""


def to_stamp(seconds: float) -> Any:
    """Float seconds (NaN allowed = zero stamp) to builtin_interfaces/Time."""
    if not math.isfinite(seconds):
        return Time().to_msg()
    return Time(nanoseconds=round(seconds * 1e9)).to_msg()


def from_stamp(stamp: Any) -> float:
    """builtin_interfaces/Time to float seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def record_to_msg(record: TrialRecordData, now: Any) -> TrialRecord:
    """TrialRecordData -> tensegrity_msgs/TrialRecord."""
    msg = TrialRecord()
    msg.header.stamp = now
    msg.experiment_id = record.experiment_id
    msg.trial_id = record.trial_id
    msg.protocol = record.protocol
    msg.phase = record.phase
    msg.arm = record.arm
    msg.parameters = list(record.parameters)
    msg.duration = float(record.duration)
    msg.status = record.status
    msg.status_detail = record.status_detail
    msg.behavior.dx, msg.behavior.dy, msg.behavior.dpsi = record.dx, record.dy, record.dpsi
    msg.behavior.tracking_quality = float(record.tracking_quality)
    msg.behavior.frames = int(record.frames)
    msg.behavior.start = to_stamp(record.motors_on)
    msg.behavior.end = to_stamp(record.motors_off)
    msg.fitness = float(record.fitness)
    msg.bin = int(record.bin)
    msg.bin_index = [int(v) for v in record.bin_index]
    msg.out_of_bounds = bool(record.out_of_bounds)
    msg.new_elite = bool(record.new_elite)
    msg.motors_on = to_stamp(record.motors_on)
    msg.motors_off = to_stamp(record.motors_off)
    return msg


def elite_to_msg(elite: EliteEntry) -> Elite:
    """EliteEntry -> tensegrity_msgs/Elite."""
    msg = Elite()
    msg.bin = int(elite.bin)
    msg.bin_index = [int(v) for v in elite.bin_index]
    msg.parameters = list(elite.parameters)
    msg.behavior.dx, msg.behavior.dy, msg.behavior.dpsi = elite.dx, elite.dy, elite.dpsi
    msg.fitness = float(elite.fitness)
    msg.trial_id = int(elite.trial_id)
    return msg


def code_version() -> str:
    """Package version plus the git commit of the source tree when known."""
    version = os.environ.get("TQD_CODE_VERSION", "")
    if not version:
        try:
            version = subprocess.run(
                [
                    "git",
                    "-C",
                    str(Path(__file__).resolve().parent),
                    "describe",
                    "--always",
                    "--dirty",
                ],
                capture_output=True,
                text=True,
                timeout=5,
                check=False,
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            version = ""
    return f"{PACKAGE_VERSION}+{version}" if version else PACKAGE_VERSION


@dataclass
class Settings:
    """The node's own (non-protocol) parameters."""

    results_dir: Path
    experiment_id: str
    exit_when_done: bool
    record: bool
    server_timeout: float
    drive_timeout_margin: float
    yaw_reference: str


class MapElitesNode(Node):
    """Thin ROS shell around the experiment scheduler."""

    PROTOCOL_KEYS = (
        "protocol", "n_shared", "n_arm", "sigma", "threshold", "duration", "cooldown", "seed",
        "interleave_arms", "max_retries", "n_sets", "repeats", "durations", "parameter_sets",
    )  # fmt: skip

    def __init__(self) -> None:
        super().__init__("map_elites")
        defaults = ExperimentConfig()
        d = self.declare_parameter
        values: dict[str, Any] = {
            "protocol": d("protocol", defaults.protocol).value,
            "n_shared": d("n_shared", defaults.n_shared).value,
            "n_arm": d("n_arm", defaults.n_arm).value,
            "sigma": d("sigma", defaults.sigma).value,
            "threshold": d("threshold", defaults.threshold).value,
            "duration": d("duration", defaults.duration).value,
            "cooldown": d("cooldown", defaults.cooldown).value,
            "seed": d("seed", defaults.seed).value,
            "interleave_arms": d("interleave_arms", defaults.interleave_arms).value,
            "max_retries": d("max_retries", defaults.max_retries).value,
            # repeatability protocol only (flat [f1, f2, f3, ...] or unset = random sets)
            "n_sets": d("n_sets", RepeatabilityConfig.n_sets).value,
            "repeats": d("repeats", RepeatabilityConfig.repeats).value,
            "durations": list(d("durations", [5.0, 10.0, 15.0],
                                ParameterDescriptor(dynamic_typing=True)).value),
            "parameter_sets": d("parameter_sets", Parameter.Type.INTEGER_ARRAY).value,
        }  # fmt: skip
        grid = {
            "bins": list(d("grid_bins", list(defaults.grid.bins)).value),
            "lower": list(d("grid_lower", list(defaults.grid.lower)).value),
            "upper": list(d("grid_upper", list(defaults.grid.upper)).value),
            "fitness_mode": d("fitness_mode", defaults.grid.fitness_mode).value,
        }
        self.settings = Settings(
            results_dir=Path(d("results_dir", "results").value).expanduser(),
            experiment_id=str(d("experiment_id", "").value),
            exit_when_done=bool(d("exit_when_done", True).value),
            record=bool(d("record", True).value),
            server_timeout=float(d("server_timeout", 60.0).value),
            drive_timeout_margin=float(d("drive_timeout_margin", 60.0).value),
            yaw_reference=str(d("yaw_reference", "strut_1").value),
        )
        self._check_unknown_parameters()
        try:
            values["grid"] = GridSpec.from_mapping(grid)
            self.config = make_config(values)
        except (ValueError, TypeError) as exc:
            raise ConfigurationError(str(exc)) from exc
        self.experiment, self.exp_dir, self.resumed = self._open_experiment()

        group = ReentrantCallbackGroup()
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.trial_pub = self.create_publisher(TrialRecord, "/qd/trial", latched)
        self.status_pub = self.create_publisher(ArchiveStatus, "/qd/archive_status", latched)
        self.drive = ActionClient(self, DriveMotors, "/motors/drive", callback_group=group)
        self.compute = self.create_client(
            ComputeBehavior, "/behavior/compute", callback_group=group
        )
        self.recorder = self.create_client(RecordTrial, "/recorder/trial", callback_group=group)
        self.create_service(QueryArchive, "/qd/query", self.on_query, callback_group=group)
        self.sim_faults: list[tuple[float, str]] = []
        self.create_subscription(String, "/sim/faults", self.on_sim_fault, 10)
        self.ready = {"motors": False, "mocap": False}
        self.create_subscription(MotorState, "/motors/state", self.on_motor_state, 10)
        self.stop_event = threading.Event()
        self.active_goal: Any = None
        self.timing: list[tuple[str, float]] = []
        self.pending_close: Future | None = None
        self.finished = threading.Event()

    # -- set-up --------------------------------------------------------------------------
    def _check_unknown_parameters(self) -> None:
        declared = set(self._parameters)
        overrides = set(getattr(self, "_parameter_overrides", {}))
        unknown = sorted(overrides - declared - {"use_sim_time"})
        if unknown:
            raise ConfigurationError(
                f"unknown parameter(s) {unknown}; known: {sorted(declared - {'use_sim_time'})}"
            )

    def _open_experiment(self) -> tuple[Scheduler, Path, bool]:
        s = self.settings
        exp_id = s.experiment_id or (
            f"{self.config.protocol}-s{self.config.seed}-"
            f"{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
        )
        if "/" in exp_id or exp_id in (".", ".."):
            raise ConfigurationError(f"experiment_id {exp_id!r} must be a plain folder name")
        exp_dir = s.results_dir / exp_id
        try:
            (exp_dir / "bags").mkdir(parents=True, exist_ok=True)
            probe = exp_dir / ".write-test"
            probe.write_text("ok")
            probe.unlink()
        except OSError as exc:
            raise ConfigurationError(f"results folder {exp_dir} is not writable: {exc}") from exc
        checkpoint = exp_dir / CHECKPOINT
        if checkpoint.exists():
            try:
                experiment = load_scheduler(checkpoint)
            except (CheckpointError, ValueError) as exc:
                raise ConfigurationError(f"cannot resume from {checkpoint}: {exc}") from exc
            if experiment.config != self.config:
                frozen, asked = experiment.config.to_dict(), self.config.to_dict()
                diff = sorted(k for k in frozen if frozen[k] != asked.get(k))
                self.get_logger().warn(
                    f"resuming {exp_id} with its frozen config; ignoring differing "
                    f"parameter(s) {diff}"
                )
            return experiment, exp_dir, True
        experiment = new_scheduler(self.config, exp_id)
        frozen = {
            "experiment_id": exp_id,
            "created": datetime.now(UTC).isoformat(),
            "code_version": code_version(),
            "config": self.config.to_dict(),
            "planner": {
                "results_dir": str(s.results_dir), "record": s.record,
                "yaw_reference": s.yaw_reference,
                "use_sim_time": bool(self.get_parameter("use_sim_time").value),
            },
        }  # fmt: skip
        (exp_dir / "config.json").write_text(json.dumps(frozen, indent=1) + "\n")
        save_experiment(checkpoint, experiment)
        return experiment, exp_dir, False

    # -- callbacks -------------------------------------------------------------------------
    def on_motor_state(self, msg: MotorState) -> None:
        """Pre-flight: the driver reports every strut connected."""
        self.ready["motors"] = bool(msg.all_connected)

    def on_mocap(self, msg: RigidBodyArray) -> None:
        """Pre-flight: mocap frames with every body tracked arrive."""
        self.ready["mocap"] = bool(msg.bodies) and all(b.tracked for b in msg.bodies)

    def spin_preflight_probe(self, deadline: float) -> None:
        """Wait for a fully tracked mocap frame on a short-lived node of its own.

        A separate node (own executor, destroyed afterwards) keeps the 300 Hz stream off the
        planner's executor for the rest of the experiment, without destroying a subscription
        that another thread's wait set may hold.
        """
        probe = rclpy.create_node("map_elites_preflight", context=self.context)
        probe.create_subscription(
            RigidBodyArray, "/mocap/rigid_bodies", self.on_mocap, qos_profile_sensor_data
        )
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(probe)
        try:
            while not self.ready["mocap"]:
                if self.stop_event.is_set():
                    raise ShutdownRequestedError("pre-flight")
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        "pre-flight: no fully tracked mocap frame on /mocap/rigid_bodies"
                    )
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.shutdown()
            probe.destroy_node()

    def on_sim_fault(self, msg: String) -> None:
        """Remember simulated-lab faults (time on the ROS clock) to fail the trial they hit."""
        self.sim_faults.append((self.now(), msg.data))

    def on_query(
        self, request: QueryArchive.Request, response: QueryArchive.Response
    ) -> QueryArchive.Response:
        """Elite of a bin, or the elite nearest to a behavior."""
        archives = self.experiment.archives
        arm = request.arm or ("map_elites" if "map_elites" in archives else next(iter(archives)))
        archive = archives.get(arm)
        if archive is None:
            response.found, response.message = False, f"unknown arm {arm!r}; have {list(archives)}"
            return response
        elite: EliteEntry | None
        try:
            if request.query == QueryArchive.Request.QUERY_BIN:
                elite = archive.elite(tuple(int(v) for v in request.bin_index))
            elif request.query == QueryArchive.Request.QUERY_NEAREST:
                elite = archive.nearest(request.dx, request.dy, request.dpsi)
            else:
                response.found, response.message = False, f"unknown query {request.query}"
                return response
        except (ValueError, IndexError) as exc:
            response.found, response.message = False, str(exc)
            return response
        if elite is None:
            response.found, response.message = False, f"no elite ({arm} archive)"
            return response
        response.found, response.elite = True, elite_to_msg(elite)
        return response

    # -- helpers ---------------------------------------------------------------------------
    def now(self) -> float:
        """ROS-clock seconds."""
        return float(self.get_clock().now().nanoseconds) * 1e-9

    def in_executor(self, request: Callable[[], Future]) -> Future:
        """Send a service/action request from the executor's thread; return its future.

        rclpy's ActionClient registers a goal's future only after sending the request, so a
        request sent from the experiment thread can have its answer dropped by the executor
        thread in between ("Ignoring unexpected goal response") and hang. Sending from the
        executor thread closes that race.
        """
        executor = self.executor
        if executor is None:
            return request()
        task = executor.create_task(request)
        done = threading.Event()
        task.add_done_callback(lambda _t: done.set())
        if not done.wait(10.0):
            raise TimeoutError("the executor did not run a request within 10 s")
        future = task.result()
        if future is None:
            raise RuntimeError(f"request {request} returned no future: {task.exception()}")
        return future

    def wait(self, future: Future, timeout: float, what: str) -> Any:
        """Wait for a future (executor spins elsewhere); raise on shutdown or timeout."""
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        deadline = time.monotonic() + timeout
        while not done.wait(0.05):
            if self.stop_event.is_set():
                raise ShutdownRequestedError(what)
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: no answer within {timeout:.0f} s")
        return future.result()

    def sleep_ros(self, seconds: float) -> None:
        """Sleep on the ROS clock (sim time too), interruptible by shutdown."""
        if seconds <= 0:
            return
        end = self.now() + seconds
        while self.now() < end:
            if self.stop_event.is_set():
                raise ShutdownRequestedError("cooldown")
            time.sleep(0.01)

    def record_call(self, request: RecordTrial.Request) -> RecordTrial.Response | None:
        """Call the recorder; log and continue if it fails (a missing bag must not stop a run)."""
        if not self.settings.record:
            return None
        try:
            response = self.wait(
                self.in_executor(lambda: self.recorder.call_async(request)), 30.0, "trial_recorder"
            )
        except TimeoutError as exc:
            self.get_logger().error(str(exc))
            return None
        if not response.success:
            self.get_logger().error(f"trial_recorder: {response.message}")
        return response

    # -- experiment loop ---------------------------------------------------------------------
    def wait_for_servers(self) -> None:
        """Wait until the driver, the descriptor and the recorder are up."""
        timeout = self.settings.server_timeout
        deadline = time.monotonic() + timeout
        checks = [
            ("/motors/drive action server", self.drive.server_is_ready),
            ("/behavior/compute service", self.compute.service_is_ready),
        ]
        if self.settings.record:
            checks.append(("/recorder/trial service", self.recorder.service_is_ready))
        for what, ready in checks:
            while not ready():
                if self.stop_event.is_set():
                    raise ShutdownRequestedError("waiting for " + what)
                if time.monotonic() > deadline:
                    raise TimeoutError(f"no {what} after {timeout:.0f} s")
                time.sleep(0.05)
        # Pre-flight: the mocap stream flowing and every strut connected before the first trial.
        self.spin_preflight_probe(deadline)
        while not (self.ready["motors"] and self.ready["mocap"]):
            if self.stop_event.is_set():
                raise ShutdownRequestedError("pre-flight")
            if time.monotonic() > deadline:
                missing = [k for k, v in self.ready.items() if not v]
                raise TimeoutError(f"pre-flight: no {missing} after {timeout:.0f} s")
            time.sleep(0.05)

    def run(self) -> None:
        """Run the experiment to completion (or until shutdown)."""
        exp = self.experiment
        log = self.get_logger()
        try:
            self.wait_for_servers()
            interrupted = exp.pending
            if interrupted is not None:
                log.warn(f"trial {interrupted.trial_id} was interrupted: recording it as aborted")
                outcome = TrialOutcome(
                    interrupted.trial_id,
                    STATUS_ABORTED,
                    status_detail="planner interrupted (resumed)",
                )
                self.finish_trial(interrupted, outcome, close_bag=False)
            log.info(
                f"experiment {exp.experiment_id} ({exp.config.protocol}) "
                f"{'resumed at' if self.resumed else 'starting with'} {len(exp.records)} trials; "
                f"folder {self.exp_dir}"
            )
            while not self.stop_event.is_set():
                spec = exp.ask()
                if spec is None:
                    break
                self.run_trial(spec)
            self.wait_pending_close()
            if exp.done:
                self.write_report()
                log.info(f"experiment {exp.experiment_id} done: {len(exp.records)} trials")
        except ShutdownRequestedError:
            future = self.pending_close  # let the aborted trial's bag be closed and marked
            deadline = time.monotonic() + 5.0
            while future is not None and not future.done() and time.monotonic() < deadline:
                time.sleep(0.02)
            log.info("shutdown requested: experiment stopped, checkpoint kept")
        except Exception as exc:
            log.error(f"experiment stopped: {type(exc).__name__}: {exc}")
            raise
        finally:
            self.finished.set()

    def mark(self, label: str) -> None:
        """Record a software-time checkpoint of the current trial (for the overhead figures)."""
        self.timing.append((label, time.monotonic()))

    def wait_pending_close(self) -> None:
        """Wait for the previous trial's bag to be closed (logs a recorder failure)."""
        future, self.pending_close = self.pending_close, None
        if future is None:
            return
        try:
            response = self.wait(future, 30.0, "trial_recorder close")
        except TimeoutError as exc:
            self.get_logger().error(str(exc))
            return
        if not response.success:
            self.get_logger().error(f"trial_recorder: {response.message}")

    def run_trial(self, spec: TrialSpec) -> None:
        """Run one trial end to end."""
        self.wait_pending_close()
        self.timing = [("start", time.monotonic())]
        save_experiment(self.exp_dir / CHECKPOINT, self.experiment)  # pending spec is durable
        bag_path = self.exp_dir / "bags" / f"trial_{spec.trial_id:05d}"
        open_request = RecordTrial.Request(
            command=RecordTrial.Request.OPEN,
            experiment_id=self.experiment.experiment_id,
            trial_id=spec.trial_id,
            bag_path=str(bag_path),
            parameters=list(spec.parameters),
            metadata_json=json.dumps({
                "phase": spec.phase, "arm": spec.arm, "protocol": self.config.protocol,
                "skip": str(spec.skip), "duration": str(spec.duration),
                "attempt": str(spec.attempt), "slot": str(spec.slot),
            }),
        )  # fmt: skip
        self.record_call(open_request)
        self.mark("bag open")
        try:
            outcome = self.experiment.skipped_outcome(spec) if spec.skip else self.measure(spec)
        except ShutdownRequestedError:
            outcome = TrialOutcome(spec.trial_id, STATUS_ABORTED, status_detail="planner stopped")
            self.finish_trial(spec, outcome)
            raise
        self.finish_trial(spec, outcome)
        if not spec.skip:
            self.sleep_ros(self.config.cooldown)

    def measure(self, spec: TrialSpec) -> TrialOutcome:
        """Drive the motors for the trial and compute its behavior."""
        goal = DriveMotors.Goal()
        goal.speeds = list(spec.parameters)
        goal.duration = Duration(seconds=spec.duration).to_msg()
        handle = self.wait(
            self.in_executor(lambda: self.drive.send_goal_async(goal)), 30.0, "drive goal"
        )
        self.mark("goal accepted")
        if not handle.accepted:
            return TrialOutcome(
                spec.trial_id, STATUS_DRIVER_FAULT, status_detail="drive goal rejected"
            )
        self.active_goal = handle
        try:
            timeout = spec.duration * 50 + self.settings.drive_timeout_margin
            result = self.wait(
                self.in_executor(handle.get_result_async), timeout, "drive result"
            ).result
        except ShutdownRequestedError:
            self.in_executor(handle.cancel_goal_async)
            raise
        finally:
            self.active_goal = None
        self.mark("drive done")
        on, off = from_stamp(result.motors_on), from_stamp(result.motors_off)
        if result.status != DriveMotors.Result.STATUS_SUCCEEDED:
            status = (
                STATUS_ABORTED if result.status == DriveMotors.Result.STATUS_CANCELED
                else STATUS_DRIVER_FAULT
            )  # fmt: skip
            return TrialOutcome(
                spec.trial_id, status, status_detail=f"driver: {result.message}",
                motors_on=on, motors_off=off,
            )  # fmt: skip
        faults = [m for t, m in self.sim_faults if on - 0.5 <= t <= off + 1.0]
        request = ComputeBehavior.Request(start=result.motors_on, end=result.motors_off)
        response = self.wait(
            self.in_executor(lambda: self.compute.call_async(request)), 30.0, "behavior compute"
        )
        self.mark("behavior")
        b = response.behavior
        if faults:
            return TrialOutcome(
                spec.trial_id, STATUS_SIM_FAULT, b.dx, b.dy, b.dpsi, b.tracking_quality,
                status_detail=f"simulated lab: {faults[0]}", frames=b.frames,
                motors_on=on, motors_off=off,
            )  # fmt: skip
        status = STATUS_OK if response.success else STATUS_TRACKING_LOST
        return TrialOutcome(
            spec.trial_id, status, b.dx, b.dy, b.dpsi, b.tracking_quality,
            status_detail="" if response.success else response.message,
            frames=b.frames, motors_on=on, motors_off=off,
        )  # fmt: skip

    def finish_trial(self, spec: TrialSpec, outcome: TrialOutcome, close_bag: bool = True) -> None:
        """Tell the scheduler, publish, checkpoint, close the bag."""
        exp = self.experiment
        record = exp.tell(outcome)
        self.trial_pub.publish(record_to_msg(record, self.get_clock().now().to_msg()))
        for arm, archive in exp.archives.items():
            stats = archive.stats
            status = ArchiveStatus()
            status.header.stamp = self.get_clock().now().to_msg()
            status.experiment_id, status.arm = exp.experiment_id, arm
            status.trials = stats.trials
            status.elites, status.cells = stats.elites, stats.cells
            status.coverage, status.qd_score = float(stats.coverage), float(stats.qd_score)
            status.fitness_max, status.fitness_mean = (
                float(stats.fitness_max),
                float(stats.fitness_mean),
            )
            self.status_pub.publish(status)
        save_experiment(self.exp_dir / CHECKPOINT, exp)
        with (self.exp_dir / "trials.jsonl").open("a") as f:
            f.write(json.dumps(record.to_dict()) + "\n")
        self.mark("checkpoint")
        if close_bag and self.settings.record:
            # Closing overlaps the cooldown; the next trial waits for it before opening a bag.
            close = RecordTrial.Request(
                command=RecordTrial.Request.CLOSE, experiment_id=exp.experiment_id,
                trial_id=spec.trial_id, status=outcome.status,
            )  # fmt: skip
            self.pending_close = self.in_executor(lambda: self.recorder.call_async(close))
        self.mark("close sent")
        self.log_progress(record)

    def log_progress(self, r: TrialRecordData) -> None:
        """One progress line per trial: count, status, behavior, coverage and QD score per arm."""
        exp = self.experiment
        arms = "  ".join(
            f"{arm}: {a.stats.elites} bins {100 * a.stats.coverage:.1f}% QD {a.stats.qd_score:.1f}"
            for arm, a in exp.archives.items()
        )
        behavior = (
            f"b=({r.dx * 1000:+.0f} mm, {r.dy * 1000:+.0f} mm, {math.degrees(r.dpsi):+.0f} deg) "
            f"f={r.fitness:.2f}{' NEW' if r.new_elite else ''}"
            if r.status == STATUS_OK else STATUS_NAMES[r.status]
            + (f" ({r.status_detail})" if r.status_detail else "")
        )  # fmt: skip
        steps = [
            f"{label} {1000 * (t - prev):.0f}"
            for (_, prev), (label, t) in zip(self.timing, self.timing[1:], strict=False)
            if label != "drive done"
        ]
        self.get_logger().info(
            f"[{exp.slots_done}/{exp.config.total_slots}] trial {r.trial_id} {r.phase} "
            f"p={r.parameters} {behavior} | {arms} | software ms: {', '.join(steps)}"
        )

    def write_report(self) -> None:
        """Table I and figures from the trial records (the `report` command redoes it from bags)."""
        if isinstance(self.config, RepeatabilityConfig):
            from tensegrity_qd.analysis import log_study_report

            log_study_report(self.experiment.records, self.exp_dir / "report", self.config,
                             self.get_logger())  # fmt: skip
            return
        try:
            from tensegrity_qd.analysis import table_markdown, table_one, write_report

            paths = write_report(
                self.experiment.records, self.exp_dir / "report", self.config.grid,
                self.config.protocol,
            )  # fmt: skip
            rows = table_one(self.experiment.records, self.config.grid, self.config.protocol)
            self.get_logger().info("Table I\n" + table_markdown(rows))
            self.get_logger().info(f"report written: {paths.table_md.parent}")
        except Exception as exc:
            self.get_logger().error(f"report failed: {type(exc).__name__}: {exc}")

    def request_stop(self) -> None:
        """Ask the experiment loop to stop (cancels a running drive)."""
        self.stop_event.set()


def main(args: list[str] | None = None) -> None:
    """Run the planner; exits when the experiment is done (exit_when_done) or on SIGINT/SIGTERM."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = MapElitesNode()
    except (ConfigurationError, CheckpointError) as exc:
        print(f"map_elites: configuration error: {exc}", flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from exc
    executor = SingleThreadedExecutor()  # callbacks never block: the experiment has its own thread
    executor.add_node(node)

    def on_signal(_signum: int, _frame: Any) -> None:
        node.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    failed: list[BaseException] = []

    def work() -> None:
        try:
            node.run()
            while not node.settings.exit_when_done and not node.stop_event.is_set():
                time.sleep(0.2)
        except Exception as exc:
            failed.append(exc)

    worker = threading.Thread(target=work, name="experiment")
    worker.start()
    try:
        while worker.is_alive():
            executor.spin_once(timeout_sec=0.1)
    finally:
        node.request_stop()
        worker.join(timeout=30)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    raise SystemExit(1 if failed else 0)


if __name__ == "__main__":
    main()
