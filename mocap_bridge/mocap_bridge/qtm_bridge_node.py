"""`qtm_bridge` node: Qualisys QTM 6DOF bodies (RT protocol, `qtm-rt`) into ROS 2 at full rate.

Publishes per QTM frame a `tensegrity_msgs/RigidBodyArray` on `mocap/rigid_bodies` and, per
tracked body, a `geometry_msgs/PoseStamped` on `mocap/<body>/pose` (metres, unit quaternion);
`/diagnostics` once per `diagnostics_period`. The SDK's asyncio loop runs in its own thread and
publishes straight from the packet callback (the rclpy executor only runs timers, parameters and
the /clock subscription), which keeps frame-to-publish latency at the cost of one thread.
Frames are published as CDR bytes packed in one call by a per-session encoder
(:mod:`mocap_bridge.cdr`): the subscribers get the very messages rclpy would send, at a fifth of
the cost. Poses carry the float32 precision of QTM's RT data (``float32_precision``, see
:func:`mocap_bridge.conversion.float32_pose`).

A fleet's **shared bridge** (parameter ``robots``, e.g. ``[robot_1, robot_2]``, with each robot's
``<robot>.bodies`` and ``<robot>.rename``): one QTM connection and one decode of every robot's
bodies, published per robot exactly as that robot's own bridge would (``<robot>/mocap/rigid_bodies``,
``<robot>/mocap/<body>/pose``, ``<robot>/diagnostics``, one stats file per robot with ``{robot}``
in ``stats_file``), instead of N bridges each decoding the whole stream. Its death (or a stalled
stream) is every robot's: each robot's diagnostics report the stream's state and interruptions.

Until the first session streams, "QTM not listening yet" is expected (the lab or QTM may start
after the bridge): it is logged at INFO for `startup_grace` seconds, then as an ERROR.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from mocap_bridge.cdr import PoseStampedEncoder, RigidBodyArrayEncoder
from mocap_bridge.conversion import (
    BridgeConfigError,
    FrameGapTracker,
    LatencyWindow,
    TimestampMapper,
    TrackingStats,
    float32_pose,
    parse_rename_map,
    select_bodies,
    topic_token,
)
from mocap_bridge.qtm_client import Frame, QtmStreamClient, Session, State, StreamConfig
from tensegrity_common import (
    init_without_signal_handlers,
    install_stop_handlers,
    make_executor,
    spin_until_stopped,
)
from tensegrity_msgs.msg import RigidBodyArray

_STRING_ARRAY = ParameterDescriptor(type=ParameterType.PARAMETER_STRING_ARRAY)
_LEVEL = {
    State.STREAMING: DiagnosticStatus.OK,
    State.CONNECTING: DiagnosticStatus.WARN,
    State.NOT_MEASURING: DiagnosticStatus.WARN,
    State.DISCONNECTED: DiagnosticStatus.ERROR,
    State.ERROR: DiagnosticStatus.ERROR,
    State.STOPPED: DiagnosticStatus.STALE,
}

RELIABLE_DEPTH = 10000  # frames a reliable /mocap/rigid_bodies writer keeps for slow readers

TIME_SOURCES = ("qtm", "qtm_clock", "receive")  # see the time_source parameter (README)


_ROBOT_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def parse_robots(robots: Sequence[str]) -> tuple[str, ...]:
    """A shared bridge's robot namespaces (relative: ``robot_1``, ``lab/robot_1``), checked.

    BridgeConfigError names a robot that is not a relative ROS namespace or is listed twice.
    """
    out: list[str] = []
    for raw in robots:
        name = raw.strip().strip("/")
        if not name:
            continue
        if not all(_ROBOT_TOKEN.match(t) for t in name.split("/")):
            raise BridgeConfigError(f"robots entry {raw!r} is not a ROS namespace (robot_1)")
        if name in out:
            raise BridgeConfigError(f"robots lists {name!r} twice")
        out.append(name)
    return tuple(out)


def check_fleet_bodies(views: Sequence[tuple[str, Sequence[str]]]) -> tuple[str, ...]:
    """Every robot's QTM bodies, in robot order: the shared session's selection.

    BridgeConfigError names a robot without bodies and a QTM body two robots name (one QTM body
    is one robot's strut).
    """
    owner: dict[str, str] = {}
    for robot, bodies in views:
        if not bodies:
            raise BridgeConfigError(f"robot {robot!r} of the shared bridge has no bodies "
                                    f"(parameter {robot.replace('/', '.')}.bodies)")  # fmt: skip
        for body in bodies:
            if body in owner:
                raise BridgeConfigError(f"QTM body {body!r} named by robots {owner[body]!r} and "
                                        f"{robot!r}")  # fmt: skip
            owner[body] = robot
    return tuple(owner)


class RobotView:
    """One robot's outputs: its bodies of each frame, its topics, its diagnostics and stats.

    A single robot's bridge has one view with no prefix (every selected body, today's topics);
    a shared bridge one per robot, each under ``<robot>/`` with its own bodies and names.
    """

    def __init__(self, robot: str, bodies: Sequence[str], rename: dict[str, str]) -> None:
        self.robot = robot  # "" for a single robot's bridge
        self.prefix = f"{robot}/" if robot else ""
        self.bodies = tuple(bodies)  # QTM names wanted ((): all, a single robot only)
        self.rename = dict(rename)
        self.array_pub: Any = None
        self.diag_pub: Any = None
        self.pose_pubs: dict[str, Any] = {}
        self.names: tuple[str, ...] = ()
        self.topics: tuple[str, ...] = ()
        self.positions: tuple[int, ...] | None = None  # in the session's selection; None: all
        self.encoder = RigidBodyArrayEncoder("", ())
        self.tracking = TrackingStats(())
        self.published = 0

    def bind(self, session: Session, frame_id: str) -> bool:
        """Take a new session's bodies (BridgeConfigError when QTM lacks one); True: new names."""
        selection = session.selection
        if self.robot:  # its bodies among the shared selection, in QTM's order (as its own bridge)
            mine = select_bodies(session.parameters.body_names, self.bodies, self.rename)
            where = {index: j for j, index in enumerate(selection.indices)}
            positions: tuple[int, ...] | None = tuple(where[i] for i in mine.indices)
            names = mine.names
        else:
            positions, names = None, selection.names
        self.positions = positions
        if names == self.names:
            return False
        self.names = names
        self.topics = tuple(topic_token(n) for n in names)
        self.tracking = TrackingStats(names)
        self.encoder = RigidBodyArrayEncoder(frame_id, names)
        return True


class QtmBridgeNode(Node):
    """Thin ROS shell around `QtmStreamClient` and the pure helpers of `conversion`."""

    def __init__(self) -> None:
        super().__init__("qtm_bridge")
        p = self._declare_parameters()
        self._frame_id: str = p["frame_id"]
        self._time_source: str = p["time_source"].strip().lower()
        if self._time_source not in TIME_SOURCES:
            raise BridgeConfigError(
                f"time_source {p['time_source']!r} is not one of {', '.join(TIME_SOURCES)}"
            )
        self._qtm_time = self._time_source == "qtm"
        # qtm_clock: the camera clock is the ROS clock (the simulated lab publishes its camera
        # time on /clock), so a frame's stamp is its QTM timestamp exactly: no offset anchored on
        # the first frame's receipt, which on sim time is off by however far /clock lagged it.
        self._clock_time = self._time_source == "qtm_clock"
        self._clock = self.get_clock()
        qos_name = p["qos"].strip().lower()
        if qos_name == "sensor_data":
            qos = qos_profile_sensor_data
        elif qos_name == "reliable":
            # A reliable KEEP_LAST writer drops what a stalled reader has not acknowledged once
            # its history is full: deep enough for a reader starved for seconds at speed (with
            # 1000, a descriptor held up ~1 s on a loaded machine lost 107 frames of a trial).
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=RELIABLE_DEPTH,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.VOLATILE,
            )
        else:
            raise BridgeConfigError(f"qos {p['qos']!r} is not 'sensor_data' or 'reliable'")
        if p["diagnostics_period"] <= 0:
            raise BridgeConfigError("diagnostics_period must be > 0 s")
        if p["startup_grace"] < 0:
            raise BridgeConfigError("startup_grace must be >= 0 s")
        self._startup_grace: float = p["startup_grace"]
        self._stats_template: str = p["stats_file"]  # {robot}: a shared bridge's file per robot
        self._started = time.monotonic()
        self._streamed = False
        self._qos = qos
        self._publish_poses: bool = p["publish_poses"]
        self._float32: bool = bool(p["float32_precision"])
        robots = parse_robots(p["robots"])
        if robots:  # a shared bridge: one view per robot, the session selects all their bodies
            if p["bodies"] or p["rename"]:
                raise BridgeConfigError("a shared bridge (robots set) takes each robot's "
                                        "<robot>.bodies and <robot>.rename, not bodies/rename")  # fmt: skip
            self._views = [RobotView(r, p["robot_bodies"][r], parse_rename_map(p["robot_rename"][r]))
                           for r in robots]  # fmt: skip
            bodies = check_fleet_bodies([(v.robot, v.bodies) for v in self._views])
            rename: dict[str, str] = {}
        else:
            bodies, rename = tuple(p["bodies"] or ()), parse_rename_map(p["rename"] or ())
            self._views = [RobotView("", bodies, rename)]
        config = StreamConfig(
            host=p["host"],
            port=p["port"],
            version=p["version"],
            stream_rate=p["stream_rate"],
            component=p["component"],
            bodies=bodies,
            rename=rename,
            command_timeout=p["command_timeout"],
            first_frame_timeout=p["first_frame_timeout"],
            stall_timeout=p["stall_timeout"],
            max_held_silence=p["max_held_silence"],
            backoff_initial=p["reconnect_initial_delay"],
            backoff_max=p["reconnect_max_delay"],
            backoff_factor=p["reconnect_backoff_factor"],
        ).validate()
        self._config = config

        for view in self._views:
            view.array_pub = self.create_publisher(
                RigidBodyArray, f"{view.prefix}mocap/rigid_bodies", qos
            )
            view.diag_pub = self.create_publisher(DiagnosticArray, f"{view.prefix}diagnostics", 10)
        self._pose_encoder = PoseStampedEncoder(self._frame_id)

        self._lock = threading.Lock()
        self._mapper = TimestampMapper(max_drift_ns=int(p["max_clock_drift"] * 1e9))
        self._gaps = FrameGapTracker()
        self._latency = LatencyWindow()  # receipt -> published (s)
        self._stamp_lag = LatencyWindow()  # ROS now at publish - header stamp (s)
        self._waiting_for_clock = 0
        self._last_diag_frames = 0
        self._last_diag_dropped = 0
        self._last_diag_time = time.monotonic()
        # Stream interruptions after streaming began (stall, disconnect, not measuring): on the
        # ROS clock from the last frame's stamp to the next session's start, for the planner to
        # mark the trial it cut (diagnostics `interruptions`, `last_interruption`).
        self._last_stamp_ns = 0
        self._interruptions = 0
        self._interruption: tuple[float, float, str] | None = None
        self._last_logged: tuple[State, str] | None = None
        self._repeats = 0

        # The stall watch counts on the ROS clock too: a simulated lab holding its physics (its
        # /clock stands still) sends no frames without being stalled; real QTM: ROS = wall time.
        self._client = QtmStreamClient(
            config, self._on_frame, on_status=self._on_status, on_session=self._on_session,
            clock=lambda: self._clock.now().nanoseconds * 1e-9,
        )  # fmt: skip
        self.create_timer(p["diagnostics_period"], self._publish_diagnostics)
        fleet = (f", shared by {len(robots)} robots ({', '.join(robots)}): one connection"
                 if robots else "")  # fmt: skip
        self.get_logger().info(
            f"qtm_bridge: QTM {config.host}:{config.port} protocol {config.version}, "
            f"{config.component} {config.stream_rate}, frame '{self._frame_id}', QoS {qos_name}, "
            f"time source {self._time_source}{fleet}"
        )
        self._client.start()

    def _declare_parameters(self) -> dict[str, Any]:
        defaults: dict[str, Any] = {
            "host": "127.0.0.1",
            "port": 22223,
            "version": "1.25",
            "stream_rate": "AllFrames",
            "component": "6D",
            "frame_id": "mocap",
            "qos": "sensor_data",
            "time_source": "qtm",
            "max_clock_drift": 1.0,
            "publish_poses": True,
            "reconnect_initial_delay": 0.5,
            "reconnect_max_delay": 5.0,
            "reconnect_backoff_factor": 2.0,
            "command_timeout": 5.0,
            "first_frame_timeout": 2.0,
            "stall_timeout": 1.0,
            "max_held_silence": 30.0,
            "diagnostics_period": 1.0,
            "startup_grace": 15.0,
            "float32_precision": True,
            "stats_file": "",  # JSON figures of the stream (frame gaps, stalls) at exit
        }
        values = {
            name: self.declare_parameter(name, value).value for name, value in defaults.items()
        }

        def strings(name: str) -> list[str]:
            # [""] = empty (rclpy cannot infer a type from an empty list default)
            raw = self.declare_parameter(name, [""], _STRING_ARRAY).value or []
            return [str(v) for v in raw if str(v).strip()]

        for name in ("bodies", "rename", "robots"):
            values[name] = strings(name)
        robots = parse_robots(values["robots"])
        key = {r: r.replace("/", ".") for r in robots}  # lab/robot_1 -> lab.robot_1.bodies
        values["robot_bodies"] = {r: strings(f"{key[r]}.bodies") for r in robots}
        values["robot_rename"] = {r: strings(f"{key[r]}.rename") for r in robots}
        return values

    # ------------------------------------------------------------------ client callbacks
    def _on_status(self, state: State, message: str) -> None:
        logger = self.get_logger()
        if state == State.CONNECTING:
            logger.debug(message)
            return
        key = (state, message)
        if key == self._last_logged:  # the same problem again after a retry: keep the log short
            self._repeats += 1
            if self._repeats % 20:
                logger.debug(message)
                return
            message = f"{message} (repeated {self._repeats} times)"
        else:
            self._last_logged, self._repeats = key, 0
        ros_now = self._clock.now().nanoseconds * 1e-9
        if state in (State.ERROR, State.DISCONNECTED, State.NOT_MEASURING) and self._streamed:
            if self._interruption is None or not math.isnan(self._interruption[1]):
                self._interruptions += 1
                self._interruption = (self._last_stamp_ns * 1e-9, math.nan, message)
        elif state == State.STREAMING and self._interruption is not None:
            start, end, why = self._interruption
            if math.isnan(end):
                self._interruption = (start, ros_now, why)
        if state == State.STREAMING:
            self._streamed = True
            logger.info(message)
        elif (
            state == State.DISCONNECTED
            and not self._streamed
            and (time.monotonic() - self._started < self._startup_grace)
        ):
            logger.info(f"{message} (waiting up to {self._startup_grace:g} s for QTM to listen)")
        elif state in (State.ERROR, State.DISCONNECTED):
            logger.error(message)
        elif state == State.NOT_MEASURING:
            logger.warning(message)
        else:
            logger.info(message)

    def _on_session(self, session: Session) -> None:
        with self._lock:
            self._mapper.reset()
            self._gaps.reset_sequence()
            self._gaps.expected_step = session.frame_step
            for view in self._views:
                view.bind(session, self._frame_id)  # BridgeConfigError: the session fails
        if self._publish_poses:
            for view in self._views:
                for name, token in zip(view.names, view.topics, strict=True):
                    if token not in view.pose_pubs:
                        if token != name:
                            self.get_logger().info(
                                f"body '{name}' publishes on {view.prefix}mocap/{token}/pose"
                            )
                        view.pose_pubs[token] = self.create_publisher(
                            PoseStamped, f"{view.prefix}mocap/{token}/pose", self._qos
                        )

    def _on_frame(self, frame: Frame) -> None:
        """Publish one frame: only what its messages need runs before the arrays are out."""
        now_ns = self._clock.now().nanoseconds
        if now_ns == 0:
            self._waiting_for_clock += 1  # use_sim_time and no /clock yet: no valid stamp
            return
        if self._qtm_time:
            with self._lock:
                stamp_ns = self._mapper.map(frame.timestamp_us, now_ns)
        elif self._clock_time:
            stamp_ns = max(0, frame.timestamp_us) * 1000
        else:
            stamp_ns = now_ns
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        bodies = frame.bodies
        if self._float32:
            entries = [(*float32_pose(b.position, b.orientation), b.tracked, b.residual)
                       for b in bodies]  # fmt: skip
        else:
            entries = [(b.position, b.orientation, b.tracked, b.residual) for b in bodies]
        frame_number, qtm_us = frame.frame_number, max(0, frame.timestamp_us)
        published = []
        for view in self._views:
            positions = view.positions
            mine = entries if positions is None else [entries[j] for j in positions]
            view.array_pub.publish(view.encoder.encode(sec, nanosec, frame_number, qtm_us, mine))
            if self._publish_poses:
                pubs = view.pose_pubs
                for token, (position, orientation, tracked, _) in zip(view.topics, mine,
                                                                       strict=True):  # fmt: skip
                    if tracked:  # lost bodies get no PoseStamped in this frame
                        pubs[token].publish(
                            self._pose_encoder.encode(sec, nanosec, position, orientation)
                        )
            published.append(mine)
        done = time.monotonic_ns()
        self._last_stamp_ns = stamp_ns
        with self._lock:  # the bookkeeping, once the frame is out
            self._gaps.update(frame.frame_number)
            for view, mine in zip(self._views, published, strict=True):
                view.tracking.update([e[2] for e in mine])
                view.published += 1
            self._latency.add((done - frame.received_ns) * 1e-9)
            self._stamp_lag.add((now_ns - stamp_ns) * 1e-9)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        with self._lock:
            received, dropped = self._gaps.received, self._gaps.dropped
            period = max(now - self._last_diag_time, 1e-9)
            rate = (received - self._last_diag_frames) / period
            dropped_recent = dropped - self._last_diag_dropped
            self._last_diag_frames, self._last_diag_dropped = received, dropped
            self._last_diag_time = now
            fractions = [view.tracking.fractions() for view in self._views]
            lat50, lat99 = self._latency.percentiles(50, 99)
            lag50 = self._stamp_lag.percentile(50)
            drift = self._mapper.drift_ns
            offset = self._mapper.offset_ns
            reanchors = self._mapper.reanchors
            restarts = self._gaps.restarts
            last_frame = self._gaps.last_frame
        stamp = self.get_clock().now().to_msg()
        for view, fraction in zip(self._views, fractions, strict=True):
            array = DiagnosticArray(status=[self._status(
                view, fraction, rate, received, dropped, dropped_recent, period, last_frame,
                restarts, lat50, lat99, lag50, drift, offset, reanchors)])  # fmt: skip
            array.header.stamp = stamp
            view.diag_pub.publish(array)

    def _status(self, view: RobotView, fractions: dict[str, float], rate: float, received: int,
                dropped: int, dropped_recent: int, period: float, last_frame: int | None,
                restarts: int, lat50: float, lat99: float, lag50: float, drift: int | None,
                offset: int | None, reanchors: int) -> DiagnosticStatus:  # fmt: skip
        """One robot's status of the stream (a single robot's bridge: the one it publishes)."""
        client = self._client
        level = _LEVEL[client.state]
        message = client.message
        if client.state == State.STREAMING:
            if self._waiting_for_clock and rate == 0.0:
                level, message = DiagnosticStatus.WARN, "waiting for /clock (use_sim_time)"
            elif dropped_recent > 0:
                level = DiagnosticStatus.WARN
                message = f"{dropped_recent} frames dropped in the last {period:.1f} s"
            lost = [n for n, f in fractions.items() if not f > 0.0]
            if lost:
                level = DiagnosticStatus.WARN
                message = f"bodies not tracked: {lost}"

        def fmt(value: float, scale: float = 1.0, digits: int = 3) -> str:
            return "nan" if value is None or math.isnan(value) else f"{value * scale:.{digits}f}"

        values = [
            ("state", client.state.value),
            ("qtm", f"{self._config.host}:{self._config.port}"),
            ("component", self._config.component),
            ("stream_rate", self._config.stream_rate),
            ("rate_hz", f"{rate:.1f}"),
            ("frames_received", str(received)),
            ("frames_published", str(view.published)),
            ("frames_dropped", str(dropped)),
            ("frames_dropped_recent", str(dropped_recent)),
            ("last_frame_number", str(last_frame)),
            ("frame_number_restarts", str(restarts)),
            ("sessions", str(client.sessions)),
            ("longest_frame_gap_s", f"{client.longest_gap:.3f}"),
            ("max_frame_gap_clock_s", f"{client.gaps.max_clock:.3f}"),  # on the ROS clock
            ("max_stall_silence_s", f"{client.gaps.max_silence:.3f}"),  # what the stall watch saw
            ("stalls", str(client.stalls)),
            ("interruptions", str(self._interruptions)),
            ("last_interruption", "" if self._interruption is None else
             "{:.6f} {:.6f} {}".format(*self._interruption)),  # ROS s from, to (nan: still), why
            ("latency_receive_to_publish_p50_ms", fmt(lat50, 1e3)),
            ("latency_receive_to_publish_p99_ms", fmt(lat99, 1e3)),
            ("stamp_age_at_publish_p50_ms", fmt(lag50, 1e3)),
            ("clock_drift_ms", "nan" if drift is None else f"{drift * 1e-6:.3f}"),
            ("clock_offset_s", "nan" if offset is None else f"{offset * 1e-9:.6f}"),
            ("clock_reanchors", str(reanchors)),
            ("frames_waiting_for_clock", str(self._waiting_for_clock)),
            ("time_source", self._time_source),
        ]
        if view.robot:  # a shared bridge: whose view this is, and how many share the stream
            values += [("robot", view.robot), ("shared_by_robots", str(len(self._views)))]
        values += [(f"tracked_fraction/{name}", fmt(f)) for name, f in fractions.items()]
        return DiagnosticStatus(
            level=level,
            name="qtm_bridge: QTM stream",
            message=message,
            hardware_id=f"qtm@{self._config.host}:{self._config.port}",
            values=[KeyValue(key=k, value=v) for k, v in values],
        )

    def destroy_node(self) -> None:
        """Stop the QTM client before the publishers go away."""
        self._client.stop()
        client = self._client
        with contextlib.suppress(Exception):  # diagnostics only
            self.get_logger().info(
                f"stream: {client.frames} frames in {client.sessions} session(s), longest gap "
                f"between frames {client.gaps.max_wall:.3f} s wall, {client.gaps.max_clock:.3f} s "
                f"ROS clock, {client.gaps.max_silence:.3f} s on both (stall timeout "
                f"{self._config.stall_timeout:g} s); {client.stalls} stall(s), "
                f"{self._interruptions} interruption(s)"
            )
        stats = {"frames": client.frames, "sessions": client.sessions,
                 "stalls": client.stalls, "interruptions": self._interruptions,
                 "stall_timeout_s": self._config.stall_timeout,
                 "frames_dropped": self._gaps.dropped, **client.gaps.as_dict()}  # fmt: skip
        template = self._stats_template
        if template and not self._views[0].robot:
            self._write_stats(template, stats)
        elif template and "{robot}" in template:  # a shared bridge: a file per robot
            for view in self._views:
                self._write_stats(template.replace("{robot}", view.robot),
                                  {**stats, "robot": view.robot, "frames_published": view.published})  # fmt: skip
        elif template:  # a shared bridge's one file: its figures by robot
            self._write_stats(template, {view.robot: {**stats, "frames_published": view.published}
                                         for view in self._views})  # fmt: skip
        super().destroy_node()

    def _write_stats(self, path: str, stats: dict[str, Any]) -> None:
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(json.dumps(stats, indent=1))
        except OSError as exc:
            self.get_logger().error(f"cannot write {path}: {exc}")


def main(args: list[str] | None = None) -> None:
    """Run the bridge until SIGINT/SIGTERM (a flag; the executor spins in short steps)."""
    stop = install_stop_handlers()
    init_without_signal_handlers(args)
    node: QtmBridgeNode | None = None
    try:
        node = QtmBridgeNode()
        executor = make_executor()  # timers, parameters, /clock; frames: the SDK thread
        executor.add_node(node)
        spin_until_stopped(executor, stop)
    except BridgeConfigError as exc:
        rclpy.logging.get_logger("qtm_bridge").fatal(f"configuration error: {exc}")
        raise SystemExit(2) from exc
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
