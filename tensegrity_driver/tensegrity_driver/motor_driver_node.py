"""`motor_driver` node: drives the BLE motor struts (bleak) safely.

Interfaces: action /motors/drive (DriveMotors), topic /motors/command (MotorCommand, manual),
service /motors/stop (std_srvs/Trigger), /motors/state (MotorState: on every change, checked
state_rate Hz, and at least every state_heartbeat s),
/motors/telemetry (StrutTelemetry), /diagnostics. Safety: every strut is commanded to 0 at the
end of a drive, on cancel, on /motors/stop, when a link drops (from inside the BLE loop), on any
exception and at shutdown (SIGINT/SIGTERM). A drive starts only when every strut is connected.
While a motor runs the driver sends keep-alives that feed the strut firmware's watchdog, so a
driver killed with SIGKILL leaves the motors running for at most `watchdog_timeout` (the strut
safety contract, README). The BLE links and keep-alives run in a child process
(`link_process`, bus_process.py) whose loop runs at real-time priority `link_priority`: it stops
every strut when this node dies or does not answer it for `link_lease_timeout`. /motors/stop
succeeds only when every strut acknowledged its 0, and /motors/state separates commanded from
confirmed speeds.

The same code runs against real BlueZ and the simulated lab; the sim is reached through
DBUS_SYSTEM_BUS_ADDRESS only.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from typing import Any

import rclpy
from action_msgs.msg import GoalStatus
from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.time import Time
from std_srvs.srv import Trigger

from tensegrity_common import (
    SideSpinner,
    init_without_signal_handlers,
    install_stop_handlers,
    make_executor,
    relay_sim_clock,
    shutdown_executor,
    spin_until_stopped,
)
from tensegrity_driver.ble_link import LinkState, LinkTiming, MotorBus, StrutWriteError
from tensegrity_driver.bus_process import PING_PERIOD_S, MotorBusProcess
from tensegrity_driver.sim_lockstep import SimLockstep, write_stats
from tensegrity_driver.strut_protocol import (
    COMMAND_UUID,
    DEFAULT_STRUT_NAMES,
    MAX_SPEED,
    SERVICE_UUID,
    TELEMETRY_UUID,
    ConfigError,
    StrutConfig,
    build_struts,
    check_drive_goal,
    check_speeds,
    parse_telemetry,
)
from tensegrity_msgs.action import DriveMotors
from tensegrity_msgs.msg import MotorCommand, MotorState, StrutTelemetry

SHARED_DEFAULTS: dict[str, Any] = {
    "service_uuid": SERVICE_UUID,
    "command_uuid": COMMAND_UUID,
    "telemetry_uuid": TELEMETRY_UUID,
    "encoding": "ascii",
    "terminator": "",
    "write_with_response": True,
    "min_effective_speed": 0,
    "kick_speed": MAX_SPEED,
    "kick_duration": 0.0,
    "telemetry_speed_field": 0,
}
FEEDBACK_PERIOD_S = 0.1


def _duration_s(msg: DurationMsg) -> float:
    return float(msg.sec) + float(msg.nanosec) * 1e-9


CLOCK_WAIT_S = 2.0  # how long a goal waits for the first /clock under use_sim_time


class MotorDriverNode(Node):
    """Thin ROS shell around MotorBus (BLE) and strut_protocol (pure logic)."""

    def __init__(self) -> None:
        super().__init__("motor_driver")
        self.struts = self._read_struts()
        self.names = [s.name for s in self.struts]
        p = self.declare_parameter
        timing = LinkTiming(
            scan_timeout=float(p("scan_timeout", 5.0).value),
            connect_timeout=float(p("connect_timeout", 5.0).value),
            write_timeout=float(p("write_timeout", 1.0).value),
            backoff_initial=float(p("reconnect_backoff_initial", 0.5).value),
            backoff_max=float(p("reconnect_backoff_max", 5.0).value),
            keepalive_period=float(p("keepalive_period", 0.1).value),
            name_scan_window=float(p("name_scan_window", 1.0).value),
        )
        self.firmware_watchdog = bool(p("firmware_watchdog", True).value)
        watchdog_timeout = float(p("watchdog_timeout", 0.5).value)
        if not (0 < timing.keepalive_period <= watchdog_timeout / 2):
            raise ConfigError(
                f"keepalive_period must be in (0, watchdog_timeout/2 = {watchdog_timeout / 2:g}] s,"
                f" got {timing.keepalive_period:g} s"
            )
        if timing.name_scan_window < 0:
            raise ConfigError(f"name_scan_window must be >= 0, got {timing.name_scan_window}")
        self.max_duration = float(p("max_drive_duration", 120.0).value)
        state_rate = float(p("state_rate", 10.0).value)
        # An unchanged state goes out at most every `state_heartbeat` s (0: every state_rate
        # tick, as before): a MotorState to every reliable subscriber (planner, viz, recorder)
        # 10 times a second was the driver's largest cost at real time, for the same content.
        self.state_heartbeat = float(p("state_heartbeat", 1.0).value)
        diag_period = float(p("diagnostics_period", 1.0).value)
        if state_rate <= 0 or diag_period <= 0 or self.max_duration <= 0:
            raise ConfigError("state_rate, diagnostics_period and max_drive_duration must be > 0")
        if not (0 <= self.state_heartbeat <= 2.0):
            raise ConfigError(
                f"state_heartbeat must be in [0, 2] s (the planner gives a drive up after 5 s "
                f"without /motors/state), got {self.state_heartbeat:g}"
            )

        self._lock = threading.Lock()
        self._driving = False
        self._fault: str | None = None
        self._stop_requested = False
        self._shutting_down = False
        self._wake = threading.Event()
        self._state_lock = threading.Lock()
        self._last_state: tuple[Any, ...] | None = None  # content of the last /motors/state
        self._last_state_sent = -math.inf  # monotonic time it went out

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # Simulated lab only: hold its physics at motors-on and motors-off, so a drive is as
        # long in the physics as stamped at any speed-up (sim_lockstep.py). Off in the real lab.
        # `sim_lockstep_timeout`: wall s a hold may take to be confirmed (a lab on a schedule
        # first runs up to the drive's scheduled start; sim_lab.yaml gives it more).
        lockstep_timeout = float(p("sim_lockstep_timeout", 1.0).value)
        self.lockstep = (
            SimLockstep(self, lockstep_timeout) if bool(p("sim_lockstep", False).value) else None
        )
        # `stats_file`: JSON of the lockstep's hold counts (holds_unconfirmed: drives started
        # unheld, the run not exact), written at start and after every drive's hold-now.
        self.stats_file = str(p("stats_file", "").value)
        self._write_stats()
        self.state_pub = self.create_publisher(MotorState, "motors/state", reliable)
        self.telemetry_pub = self.create_publisher(
            StrutTelemetry, "motors/telemetry", qos_profile_sensor_data
        )
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", reliable)

        # The BLE links and their keep-alives run in a process of their own by default, its loop
        # at a real-time priority (bus_process.py: in this process they shared the GIL with the
        # executor, and on a loaded host every strut's watchdog tripped at once).
        lease = float(p("link_lease_timeout", 3.0).value)
        if not (PING_PERIOD_S < lease <= 10.0):
            raise ConfigError(
                f"link_lease_timeout must be in ({PING_PERIOD_S:g}, 10] s, got {lease:g}"
            )
        priority = int(p("link_priority", 10).value)
        if not (0 <= priority <= 99):
            raise ConfigError(f"link_priority must be in [0, 99] (0 = normal), got {priority}")
        callbacks: dict[str, Any] = {
            "on_state": self._publish_state,
            "on_telemetry": self._on_telemetry,
            "on_link_lost": self._on_link_lost,
        }
        self.bus: MotorBus | MotorBusProcess = (
            MotorBusProcess(
                self.struts, timing, lease_timeout=lease, realtime_priority=priority, **callbacks
            )
            if bool(p("link_process", True).value)
            else MotorBus(self.struts, timing, realtime_priority=priority, **callbacks)
        )

        group = ReentrantCallbackGroup()
        self.action = ActionServer(
            self,
            DriveMotors,
            "motors/drive",
            execute_callback=self._execute,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=self._on_cancel,
            callback_group=group,
        )
        self.create_subscription(
            MotorCommand, "motors/command", self._on_command, reliable, callback_group=group
        )
        self.create_service(Trigger, "motors/stop", self._on_stop, callback_group=group)
        # What wakes often runs on a hidden helper node (`_motor_driver_clock`) spun by the
        # EventsExecutor on a thread of its own: /clock under use_sim_time (every clock_period of
        # sim time: 50 Hz at real time) and the state and diagnostics timers. This node's
        # MultiThreadedExecutor (the drive blocks in its action callback) rebuilds its wait set
        # in Python on every wake; woken by all of them it was most of the driver's CPU
        # (tests/benchmarks/bench_fleet.py, README). A helper callback that raises stops the
        # node as one raising in its own executor did (main: `running=node.side.ok`).
        self.side = SideSpinner(self, "clock")
        relay_sim_clock(self, self.side.node)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.side.node.create_timer(1.0 / state_rate, self._refresh_state, clock=wall)
        self.side.node.create_timer(diag_period, self._publish_diagnostics, clock=wall)
        self.context.on_shutdown(self._stop_nowait)
        self.side.start()
        self.bus.start()
        if isinstance(self.bus, MotorBusProcess):
            self.get_logger().info(f"BLE links served by process {self.bus.pid}")
        self.get_logger().info(
            "motor_driver: struts "
            + ", ".join(
                f"{s.name}={f'address {s.address}' if s.address else f'name {s.ble_name!r}'}"
                f" ({s.encoding})"
                for s in self.struts
            )
        )
        if self.firmware_watchdog:
            self.get_logger().info(
                f"strut firmware watchdog declared: motors stop {watchdog_timeout:g} s after the "
                f"last command; keep-alive every {timing.keepalive_period:g} s while a motor runs"
            )
        else:
            self.get_logger().warning(
                "\n" + "!" * 78 + "\n"
                "UNSAFE: firmware_watchdog is false: the struts' firmware does NOT stop its motor\n"
                "when keep-alives stop. If this driver dies (crash, SIGKILL, this computer loses\n"
                "power or Bluetooth) the motors keep running until someone switches the robot\n"
                "off. Implement the strut safety contract in the firmware (README, 'Strut safety\n"
                "contract') and set firmware_watchdog: true.\n" + "!" * 78
            )

    # ------------------------------------------------------------ configuration
    def _read_struts(self) -> list[StrutConfig]:
        names = list(self.declare_parameter("strut_names", list(DEFAULT_STRUT_NAMES)).value)
        shared = {k: self.declare_parameter(k, v).value for k, v in SHARED_DEFAULTS.items()}
        overrides: dict[str, dict[str, Any]] = {}
        for i, name in enumerate(names):
            prefix = f"struts.{name}."
            values = {
                "ble_name": self.declare_parameter(prefix + "ble_name", f"TQD-Strut-{i + 1}").value,
                "address": self.declare_parameter(prefix + "address", "").value,
            }
            for key, default in shared.items():
                values[key] = self.declare_parameter(prefix + key, default).value
            overrides[name] = values
        return build_struts(names, {}, overrides)

    # ------------------------------------------------------------ BLE callbacks (loop thread)
    def _on_link_lost(self, index: int, reason: str) -> None:
        self.get_logger().error(f"{reason}; all other struts commanded to 0; reconnecting")
        with self._lock:
            if self._driving:
                self._add_fault(reason)
        self._wake.set()

    def _add_fault(self, reason: str) -> None:
        """Record why the running drive failed (every strut that failed is named once)."""
        if self._fault is None:
            self._fault = reason
        elif reason not in self._fault:
            self._fault = f"{self._fault}; {reason}"

    def _on_telemetry(self, index: int, payload: bytes) -> None:
        if self._shutting_down or not self.context.ok():
            return  # BLE notifications keep coming while the node shuts down
        text, values = parse_telemetry(payload)
        msg = StrutTelemetry()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = self.names[index]
        msg.raw = text
        msg.values = values
        with contextlib.suppress(Exception):  # the context may go away between check and publish
            self.telemetry_pub.publish(msg)

    def _stop_nowait(self) -> None:
        """Context shutdown (SIGINT/SIGTERM): wake a running drive, which stops the motors."""
        self._shutting_down = True
        self._wake.set()

    def _write_stats(self) -> None:
        if not self.stats_file or self.lockstep is None:
            return
        try:
            write_stats(self.stats_file, self.lockstep.stats())
        except OSError as exc:
            self.get_logger().error(f"cannot write {self.stats_file}: {exc}")

    # ------------------------------------------------------------ publishing
    def _refresh_state(self) -> None:
        """The state_rate timer: publish the state if it changed (or the heartbeat is due)."""
        self._publish_state(only_changed=True)

    def _publish_state(self, only_changed: bool = False) -> None:
        """Publish /motors/state (every change; unchanged only once the heartbeat is due).

        Called on every change the bus reports, after a drive's start and end, and by the
        state_rate timer, which also catches a change no callback announced.
        """
        if self._shutting_down or not self.context.ok():
            return
        status = self.bus.status()
        driving = self._driving
        content = (
            tuple((s.speed, int(s.state), s.address, s.confirmed, int(s.confirmed_by))
                  for s in status),
            driving,
        )  # fmt: skip
        with self._state_lock:
            now = time.monotonic()
            if (
                only_changed
                and content == self._last_state
                and now - self._last_state_sent < self.state_heartbeat
            ):
                return
            self._last_state, self._last_state_sent = content, now
        msg = MotorState()
        msg.names = self.names
        msg.speeds = [s.speed for s in status]
        msg.link_states = [int(s.state) for s in status]
        msg.addresses = [s.address for s in status]
        msg.driving = driving
        msg.all_connected = all(s.state == LinkState.CONNECTED for s in status)
        msg.confirmed_speeds = [-1 if s.confirmed is None else s.confirmed for s in status]
        msg.confirmed_by = [int(s.confirmed_by) for s in status]
        msg.firmware_watchdog = self.firmware_watchdog
        try:
            msg.header.stamp = self.get_clock().now().to_msg()
            self.state_pub.publish(msg)
        except Exception:  # context shutting down
            return

    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        for s in self.bus.status():
            st = DiagnosticStatus()
            st.name = f"motor_driver: {s.name}"
            st.hardware_id = s.address
            if s.state == LinkState.CONNECTED:
                st.level, st.message = DiagnosticStatus.OK, "connected"
            elif s.state == LinkState.CONNECTING:
                st.level, st.message = DiagnosticStatus.WARN, "connecting"
            else:
                st.level, st.message = DiagnosticStatus.ERROR, "disconnected"
            if s.last_error:
                st.message += f": {s.last_error}"
            st.values = [
                KeyValue(key=k, value=str(v))
                for k, v in (
                    ("speed", s.speed),
                    ("writes", s.writes),
                    ("write_errors", s.write_errors),
                    ("confirmed_speed", "unknown" if s.confirmed is None else s.confirmed),
                    ("confirmed_by", s.confirmed_by.name.lower()),
                    ("keepalives", s.keepalives),
                    ("connects", s.connects),
                    ("drops", s.drops),
                    ("driving", self._driving),
                )
            ]
            arr.status.append(st)
        with contextlib.suppress(Exception):  # context shutting down
            self.diag_pub.publish(arr)

    # ------------------------------------------------------------ manual command / stop
    def _on_command(self, msg: MotorCommand) -> None:
        names = list(msg.names) or list(self.names)
        speeds = [int(s) for s in msg.speeds]
        reason = None
        if self._driving:
            reason = "a drive holds the motors (cancel it or call /motors/stop)"
        elif len(names) != len(speeds):
            reason = f"{len(names)} names but {len(speeds)} speeds"
        elif len(set(names)) != len(names) or not set(names) <= set(self.names):
            reason = f"names must be distinct strut names from {self.names}, got {names}"
        else:
            reason = check_speeds(speeds, len(speeds))
        if reason is None:
            status = {s.name: s.state for s in self.bus.status()}
            down = [n for n in names if status[n] != LinkState.CONNECTED]
            if down:
                reason = f"not connected: {down}"
        if reason is not None:
            self.get_logger().warning(f"/motors/command rejected: {reason}")
            return
        vector: list[int | None] = [None] * len(self.names)
        for n, s in zip(names, speeds, strict=True):
            vector[self.names.index(n)] = s
        try:
            self.bus.command(vector)
        except StrutWriteError as exc:
            self.get_logger().error(f"/motors/command failed, all struts stopped: {exc}")

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        del request
        with self._lock:
            self._stop_requested = self._driving
        self._wake.set()
        try:
            failed = self.bus.stop_all()
        except Exception as exc:  # the BLE loop is gone or timed out: nothing is confirmed
            failed = {n: f"stop not confirmed: {exc!r}" for n in self.names}
        response.success = not failed
        if failed:
            response.message = f"NOT stopped: {len(failed)} of {len(self.names)} struts " + (
                "unconfirmed: " + "; ".join(f"{n}: {r}" for n, r in failed.items())
            )
            self.get_logger().error(f"/motors/stop: {response.message}")
        else:
            response.message = "every strut acknowledged 0"
        self._publish_state()
        return response

    # ------------------------------------------------------------ drive action
    def _on_cancel(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        del goal_handle
        self._wake.set()
        return CancelResponse.ACCEPT

    def _execute(self, goal_handle: ServerGoalHandle) -> DriveMotors.Result:
        goal = goal_handle.request
        speeds = [int(s) for s in goal.speeds]
        duration = _duration_s(goal.duration)
        result = DriveMotors.Result()
        # Just started under use_sim_time, the first /clock may still be on its way (discovery):
        # wait a moment for it rather than refuse a drive the lab could run.
        deadline = time.monotonic() + CLOCK_WAIT_S
        while self.get_clock().now().nanoseconds == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        with self._lock:
            reason = check_drive_goal(
                speeds,
                duration,
                len(self.struts),
                self.max_duration,
                self._driving,
                self.bus.all_connected(),
                self.bus.link_summary(),
            )
            if reason is None and self.get_clock().now().nanoseconds == 0:
                reason = "the ROS clock is not running yet (use_sim_time and no /clock received)"
            if reason is None:
                self._driving = True
                self._fault = None
                self._stop_requested = False
                self._wake.clear()
        if reason is not None:
            self.get_logger().warning(f"drive rejected: {reason}")
            result.status = DriveMotors.Result.STATUS_REJECTED
            result.message = reason
            goal_handle.abort()
            return result
        try:
            return self._run_drive(goal_handle, speeds, duration, result)
        finally:
            failed: dict[str, str] = {}
            try:
                failed = self.bus.stop_all()
            except Exception as exc:  # bus already closed at shutdown
                self.get_logger().error(f"stop after drive failed: {exc!r}")
            with self._lock:
                self._driving = False
            if failed:
                self.get_logger().error(f"could not stop after drive: {failed}")
            self._publish_state()

    def _run_drive(
        self,
        goal_handle: ServerGoalHandle,
        speeds: list[int],
        duration: float,
        result: DriveMotors.Result,
    ) -> DriveMotors.Result:
        clock = self.get_clock()
        lockstep = self.lockstep
        held = True
        if lockstep is not None:
            # An unconfirmed hold: the drive runs unheld (its record kept), counted: not exact.
            held = lockstep.hold_now()  # the start lands at the sim time stamped as motors-on
            self._write_stats()
        try:
            applied = self.bus.start_drive(speeds)
        except StrutWriteError as exc:
            result.status = DriveMotors.Result.STATUS_DRIVER_FAULT
            result.message = f"start failed, all struts stopped: {exc}"
            result.motors_off = clock.now().to_msg()
            if lockstep is not None:
                lockstep.release()
            goal_handle.abort()
            return result
        on = clock.now()
        end = on + Duration(seconds=duration)
        if lockstep is not None:
            lockstep.hold_at(end)  # the physics stops at the end until the stop is written
        result.speeds = applied
        result.motors_on = on.to_msg()
        self._publish_state()
        try:
            outcome = self._hold(goal_handle, end, on)
            if outcome == "done":
                # A strut stopped by its watchdog or a reset during the drive fails it, even
                # when this process was too busy to see its telemetry before the drive's end.
                stopped = self.bus.verify_running()
                if stopped:
                    with self._lock:
                        for reason in stopped.values():
                            self._add_fault(reason)
                if self._fault is not None:
                    outcome = "fault"
            failed = self.bus.stop_all()
            off = clock.now()
        finally:
            if lockstep is not None:
                lockstep.release()
        result.motors_off = off.to_msg()
        if failed and outcome == "done":
            outcome = "fault"
            self._add_fault(f"could not stop {failed}")
        if outcome == "done":
            result.status = DriveMotors.Result.STATUS_SUCCEEDED
            if not held:
                result.message = "started unheld: the simulated lab confirmed no hold (not exact)"
            goal_handle.succeed()
        elif outcome == "canceled":
            result.status = DriveMotors.Result.STATUS_CANCELED
            result.message = "canceled by the client; motors stopped"
            goal_handle.canceled()
        elif outcome == "stopped":
            result.status = DriveMotors.Result.STATUS_CANCELED
            result.message = "stopped by /motors/stop"
            goal_handle.abort()
        else:
            result.status = DriveMotors.Result.STATUS_DRIVER_FAULT
            result.message = f"{self._fault or 'shutdown'}; all struts commanded to 0"
            if self.context.ok() and goal_handle.status == GoalStatus.STATUS_EXECUTING:
                try:
                    goal_handle.abort()
                except Exception as exc:  # the node is shutting down
                    self.get_logger().debug(f"abort at shutdown: {exc!r}")
        self.get_logger().info(
            f"drive {applied} for {duration:.3f} s ended: {outcome} "
            f"(held {(off - on).nanoseconds * 1e-9:.3f} s on the ROS clock)"
        )
        return result

    def _hold(self, goal_handle: ServerGoalHandle, end: Time, on: Time) -> str:
        """Wait on the ROS clock until `end`, a cancel, a fault, a stop or shutdown."""
        clock = self.get_clock()
        threshold = JumpThreshold(
            min_forward=Duration(nanoseconds=1), min_backward=None, on_clock_change=True
        )

        def on_jump(_: Any) -> None:
            if clock.now() >= end:
                self._wake.set()

        last_feedback = 0.0
        with clock.create_jump_callback(threshold, post_callback=on_jump):
            while True:
                now = clock.now()
                # A fault first: one seen late (after a stall of this process) still counts.
                if self._fault is not None or self._shutting_down or not self.context.ok():
                    return "fault"
                if now >= end:
                    return "done"
                if self._stop_requested:
                    return "stopped"
                if goal_handle.is_cancel_requested:
                    return "canceled"
                if time.monotonic() - last_feedback >= FEEDBACK_PERIOD_S:
                    last_feedback = time.monotonic()
                    fb = DriveMotors.Feedback()
                    fb.elapsed = (now - on).nanoseconds * 1e-9
                    fb.remaining = (end - now).nanoseconds * 1e-9
                    goal_handle.publish_feedback(fb)
                remaining = (end - now).nanoseconds * 1e-9
                # Under system time the ROS clock is the wall clock: sleep exactly to `end`;
                # under sim time the jump callback wakes us on the /clock message that passes it.
                self._wake.wait(min(remaining, FEEDBACK_PERIOD_S))
                self._wake.clear()

    def end_drive(self, executor: Executor, timeout: float = 1.0) -> None:
        """At shutdown: end a running drive (it stops the motors) and let its result leave."""
        self._shutting_down = True
        self._wake.set()
        deadline = time.monotonic() + timeout
        while self._driving and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        for _ in range(5):  # the aborted goal's result and status go out while the context works
            executor.spin_once(timeout_sec=0.01)

    def close(self) -> dict[str, str]:
        """Stop every motor and disconnect (at shutdown, also after exceptions).

        Returns {strut: reason} of the struts that did not acknowledge their 0.
        """
        self._shutting_down = True
        self._wake.set()
        failed: dict[str, str] = {n: "not confirmed (BLE loop gone)" for n in self.names}
        try:
            failed = self.bus.stop_all()
        except Exception as exc:
            self.get_logger().error(f"final stop failed: {exc!r}")
        self.bus.close()
        self.side.close()  # the motors first: the clock and the timers after
        return failed


def main(args: list[str] | None = None) -> None:
    """Start the node; spin until SIGINT/SIGTERM; always leave the motors at 0.

    The signal only sets a flag; the executor spins in short steps, so on a stop the motors are
    commanded to 0 and confirmed while the context still works (a running drive ends aborted,
    its result delivered), then the executor, the node and the context go.
    """
    stop = install_stop_handlers()
    init_without_signal_handlers(args)
    node: MotorDriverNode | None = None
    executor: Executor | None = None
    try:
        node = MotorDriverNode()
        executor = make_executor(threads=4)  # the drive blocks in its action callback
        executor.add_node(node)
        spin_until_stopped(executor, stop, running=node.side.ok)
        if node.side.error is not None:  # the motors stop in `finally`, the process exits 1
            raise RuntimeError("the driver's clock and timer thread failed") from node.side.error
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        print(f"motor_driver: configuration error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    finally:
        if node is not None and executor is not None:
            node.end_drive(executor)
        if node is not None:
            failed = node.close()  # motors at 0 (and confirmed) before anything else goes
            if failed:
                node.get_logger().error(
                    "motor_driver stopped; NOT confirmed at 0: "
                    + "; ".join(f"{n}: {r}" for n, r in failed.items())
                    + (" (their firmware watchdog stops them)" if node.firmware_watchdog else "")
                )
            else:
                node.get_logger().info(
                    "motor_driver stopped; all struts commanded to 0 and acknowledged"
                )
        if executor is not None:
            shutdown_executor(executor, 2.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
