"""`trial_recorder` node: one rosbag2 directory (MCAP storage) per trial.

Serves `/recorder/trial` (tensegrity_msgs/srv/RecordTrial). OPEN creates the bag at `bag_path`
(refused if it exists or its parent is not writable); while it is open, every message on the
configured topics is written as received, raw CDR. OPEN answers once the bag holds its first
mocap frame (at most `open_timeout` steady seconds) and names that frame's stamp in its message
(`bag_io.first_frame_message`): the planner starts the behavior window there at the earliest, so
the window never reaches before the bag. Log time: for a stamped message (its first
field a std_msgs/Header with a non-zero stamp) the header stamp, i.e. when the data was
published on the graph's clock; for any other message the receive time on the node's ROS clock
(sim time under use_sim_time). A recorder whose own clock lags at speed therefore still records
the stream's real pacing, and `replay` (which paces by log time) replays it as it was published.
Chunks are zstd-compressed at `compression_level` (default 14) and closed and flushed to disk
once they are `chunk_period` wall seconds old (default 2 s) or hold `chunk_size` bytes (256 KiB:
one compression holds the recorder's thread ~0.1 s at most at any rate): a killed recorder loses at most the
last `chunk_period` s of its trial (plus up to `watchdog_period` when the streams went quiet);
with `group_by_topic` (default) a chunk holds its messages topic by topic (smaller; every reader
yields log-time order from the MCAP indexes);
`repair_bag` / resume recovers the rest and marks the trial aborted. The streams
(`polled_topics`, default the best-effort ones: mocap at 300 Hz, ground truth, telemetry) wait in
the middleware's queue and are taken every `poll_period` (steady s, 20 Hz) instead of a wake-up
per message (:mod:`tensegrity_common.polling`), at once before an OPEN (what came before it is
dropped, as before) and before a CLOSE, and every `wait_poll_period` while OPEN or CLOSE waits
for the stream; the bag holds the same messages. CLOSE waits up
to `close_timeout` (steady clock) for the trial's TrialRecord on /qd/trial and for the mocap
stream written to reach the record's last frame used (a queue lagging at speed drains into the
bag), then closes the bag with the request's status in its metadata.

A bag still open is closed as aborted (status TrialRecord.STATUS_ABORTED = 4, reason in
`abort_reason`) when a new OPEN arrives, when no CLOSE came within `max_trial_seconds` (steady
clock, so an accelerated or stalled sim clock cannot hide a dead planner), when the node
`planner_node` leaves the ROS graph after it was seen during the trial, or when the recorder shuts
down (SIGINT/SIGTERM). Writing and metadata live in the ROS-free `tensegrity_qd.io.bag_io`.
"""

from __future__ import annotations

import importlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message
from rclpy.task import Future

from tensegrity_common import PolledSubscription, answer_coroutines, helper_node
from tensegrity_msgs.msg import TrialRecord
from tensegrity_msgs.srv import RecordTrial
from tensegrity_qd.io import bag_io
from tensegrity_qd.nodes.common import run_node

NODE_NAME = "trial_recorder"
TRIAL_TOPIC = bag_io.TRIAL_TOPIC

DEFAULT_TOPICS = [
    "mocap/rigid_bodies:tensegrity_msgs/msg/RigidBodyArray",
    "mocap/strut_1/pose:geometry_msgs/msg/PoseStamped",
    "mocap/strut_2/pose:geometry_msgs/msg/PoseStamped",
    "mocap/strut_3/pose:geometry_msgs/msg/PoseStamped",
    "sim/rigid_bodies:tensegrity_msgs/msg/RigidBodyArray",
    "sim/robot_pose:geometry_msgs/msg/PoseStamped",
    "motors/command:tensegrity_msgs/msg/MotorCommand",
    "motors/state:tensegrity_msgs/msg/MotorState",
    "motors/telemetry:tensegrity_msgs/msg/StrutTelemetry",
    "/qd/trial:tensegrity_msgs/msg/TrialRecord",
    "/qd/archive_status:tensegrity_msgs/msg/ArchiveStatus",
    "behavior:tensegrity_msgs/msg/Behavior",
    "diagnostics:diagnostic_msgs/msg/DiagnosticArray",
    # visualisation topics of tensegrity_live's viz_publisher (a bag shows the live picture): the
    # robot's relative (a fleet's robot_i: /robot_i/viz/markers), the archive's absolute
    "viz/markers:visualization_msgs/msg/MarkerArray",
    "viz/struts:geometry_msgs/msg/PoseArray",
    "/viz/archive_image:sensor_msgs/msg/CompressedImage",
    # the navigator's picture of an episode (target, plan, predicted vs measured step, path)
    "/viz/navigation:visualization_msgs/msg/MarkerArray",
]
# Recorded at most this often (log time). Derived visualisation topics restate the mocap stream
# the bag holds at full rate (a replay through viz_publisher redraws them at any rate); at their
# live rate they were a third of a 300 Hz trial's bag. The simulator's ground truth (full-precision
# poses, no reader of the bags uses it; a real lab has none) is sampled at 2 Hz: 21 true poses per
# 10 s trial against the full-rate mocap stream, 17 kB less per trial than its 10 Hz.
DEFAULT_MAX_RATES = [
    "viz/markers:2",
    "viz/struts:2",
    "/viz/archive_image:0.2",
    "sim/rigid_bodies:2",
    "sim/robot_pose:2",
]
DEFAULT_BEST_EFFORT = [
    "mocap/rigid_bodies",
    "mocap/strut_1/pose",
    "mocap/strut_2/pose",
    "mocap/strut_3/pose",
    "sim/rigid_bodies",
    "sim/robot_pose",
    "motors/telemetry",
]

# Taken in batches every poll_period (tensegrity_common.polling): the streams (300 Hz mocap).
DEFAULT_POLLED = list(DEFAULT_BEST_EFFORT)
DEFAULT_POLL_PERIOD = 0.05  # s, steady clock


@dataclass(frozen=True)
class TopicSpec:
    """One recorded topic."""

    topic: str  # in the bag: the robot's view, absolute ("/" + a relative name)
    msgtype: str  # 'pkg/msg/Type'
    msg_class: Any
    subscribe: str = ""  # as listed: a relative name resolves in the recorder's namespace


def bag_topic(name: str) -> str:
    """The bag's name of a listed topic: a relative name (a robot's) as seen with no namespace.

    A recorder in ``/robot_1`` records ``mocap/rigid_bodies`` (``/robot_1/mocap/rigid_bodies``)
    as ``/mocap/rigid_bodies``: every robot's bag reads like one robot's.
    """
    return "/" + name.lstrip("/")


def parse_topic_spec(spec: str) -> TopicSpec:
    """Parse '[/]topic:pkg/msg/Type' and import the message class (ValueError naming the problem).

    A relative topic (no leading '/') is a robot's: it resolves in the recorder's namespace.
    """
    topic, sep, msgtype = spec.strip().partition(":")
    parts = msgtype.split("/")
    if not sep or not topic.strip("/") or len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"topic spec {spec!r} is not '[/]topic:pkg/msg/Type'")
    try:
        msg_class = getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"topic spec {spec!r}: message type {msgtype} not found ({exc})") from exc
    return TopicSpec(bag_topic(topic), msgtype, msg_class, topic)


#: ``archive_image``: whose archive picture the bags hold as ``/viz/archive_image`` (the recorder's
#: counterpart of viz_publisher's parameter of that name)
ARCHIVE_IMAGES = ("shared", "own")
ARCHIVE_IMAGE_TOPIC = "/viz/archive_image"


def archive_image_spec(specs: list[TopicSpec], mode: str) -> list[TopicSpec]:
    """The topics with the archive picture taken from the archive ``mode`` names.

    ``shared``: the experiment's (absolute ``/viz/archive_image``, as listed). ``own``: a fleet
    robot's own archive (``archive_scope: per_robot``): the recorder subscribes the relative
    ``viz/archive_image`` (``/robot_1/viz/archive_image`` in ``/robot_1``), still named
    ``/viz/archive_image`` in its bags. ValueError naming a mode that is neither.
    """
    if mode not in ARCHIVE_IMAGES:
        raise ValueError(f"archive_image must be one of {list(ARCHIVE_IMAGES)}, got {mode!r}")
    if mode == "shared":
        return specs
    return [replace(s, subscribe=ARCHIVE_IMAGE_TOPIC.lstrip("/"))
            if s.topic == ARCHIVE_IMAGE_TOPIC else s for s in specs]  # fmt: skip


def parse_max_rates(specs: list[str], topics: set[str]) -> dict[str, int]:
    """Parse 'topic:hz' items into {topic: minimum log-time gap in ns} (ValueError naming it)."""
    gaps: dict[str, int] = {}
    for spec in specs:
        topic, sep, rate_text = str(spec).strip().rpartition(":")
        try:
            rate = float(rate_text)
        except ValueError:
            rate = math.nan
        if not sep or not topic.strip("/") or not rate > 0 or math.isinf(rate):
            raise ValueError(f"max_rates item {spec!r} is not '[/]topic:hz' with hz > 0")
        topic = bag_topic(topic)
        if topic not in topics:
            raise ValueError(f"max_rates item {spec!r}: {topic} is not in 'topics'")
        gaps[topic] = round(1e9 / rate)
    return gaps


def to_rosbags_qos(profile: QoSProfile) -> Any:
    """An rclpy QoSProfile as a rosbags Qos (same enum values as rmw)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    def qtime(duration: Any) -> Any:
        sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
        return QosTime(sec, nsec)

    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=qtime(profile.deadline),
        lifespan=qtime(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=qtime(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


@dataclass
class OpenTrial:
    """The bag currently open and what the watchdog knows about its trial."""

    bag: bag_io.TrialBagWriter
    experiment_id: str
    trial_id: int
    opened_steady: float
    planner_seen: bool = False
    planner_misses: int = 0
    closing: bool = False
    record_received: bool = False
    record_waiter: Future | None = None
    frames_until_ns: int = 0  # the record's last frame used: the bag holds the stream up to it
    latest_frame_ns: int = 0  # newest mocap frame written
    first_frame_ns: int = 0  # first mocap frame written (0: none yet)
    first_frame_waiter: Future | None = None  # the OPEN answer waits for the first frame
    last_written_ns: dict[str, int] = field(default_factory=dict)  # rate-capped topics

    @property
    def complete(self) -> bool:
        """The TrialRecord arrived and the mocap stream written reached its last frame used."""
        return self.record_received and self.latest_frame_ns >= self.frames_until_ns


class TrialRecorder(Node):
    """Per-trial MCAP recorder serving /recorder/trial."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        topics = list(self.declare_parameter("topics", DEFAULT_TOPICS).value)
        best_effort = {bag_topic(t) for t in
                       self.declare_parameter("best_effort_topics", DEFAULT_BEST_EFFORT).value}
        self.queue_depth = int(self.declare_parameter("queue_depth", 1000).value)
        self.drain_limit = int(self.declare_parameter("drain_limit", 500).value)
        polled = {bag_topic(t) for t in
                  self.declare_parameter("polled_topics", DEFAULT_POLLED).value if t}  # fmt: skip
        # s, steady clock; 0: every topic on callbacks (a wake-up per message at real time)
        self.poll_period = float(self.declare_parameter("poll_period", DEFAULT_POLL_PERIOD).value)
        self.wait_poll_period = float(self.declare_parameter("wait_poll_period", 0.002).value)
        if self.poll_period < 0 or (self.poll_period > 0 and not self.wait_poll_period > 0):
            raise ValueError(f"poll_period must be >= 0 and wait_poll_period > 0, got "
                             f"{self.poll_period} and {self.wait_poll_period}")  # fmt: skip
        if self.poll_period == 0:
            polled = set()
        self.close_timeout = float(self.declare_parameter("close_timeout", 2.0).value)
        self.open_timeout = float(self.declare_parameter("open_timeout", 2.0).value)
        self.compression = str(self.declare_parameter("compression", "zstd").value)
        self.compression_level = int(
            self.declare_parameter("compression_level", bag_io.DEFAULT_COMPRESSION_LEVEL).value
        )
        self.chunk_period = float(
            self.declare_parameter("chunk_period", bag_io.DEFAULT_CHUNK_PERIOD).value
        )
        self.group_by_topic = bool(self.declare_parameter("group_by_topic", True).value)
        self.chunk_size = int(
            self.declare_parameter("chunk_size", bag_io.DEFAULT_CHUNK_SIZE).value
        )
        if not self.chunk_period > 0:
            raise ValueError(f"chunk_period must be > 0 s, got {self.chunk_period}")
        try:
            bag_io.check_writer_options(
                self.compression, self.chunk_period, self.compression_level, ".", self.chunk_size
            )
        except bag_io.BagError as exc:
            raise ValueError(exc.problem) from None
        self.max_trial_seconds = float(self.declare_parameter("max_trial_seconds", 120.0).value)
        self.planner_node = str(self.declare_parameter("planner_node", "/map_elites").value)
        self.planner_misses_to_abort = 2
        watchdog_period = float(self.declare_parameter("watchdog_period", 0.5).value)
        service_name = str(self.declare_parameter("service", "/recorder/trial").value)
        if self.queue_depth < 1:
            raise ValueError(f"queue_depth must be >= 1, got {self.queue_depth}")
        if self.close_timeout < 0 or self.open_timeout < 0 or watchdog_period <= 0:
            raise ValueError("close_timeout, open_timeout must be >= 0 and watchdog_period > 0")
        if self.planner_node and not self.planner_node.startswith("/"):
            self.planner_node = "/" + self.planner_node

        archive_image = str(self.declare_parameter("archive_image", "shared").value)
        self.specs = archive_image_spec([parse_topic_spec(s) for s in topics], archive_image)
        seen: set[str] = set()
        for spec in self.specs:
            if spec.topic in seen:
                raise ValueError(f"topic {spec.topic} listed twice in 'topics'")
            seen.add(spec.topic)
        self.records_frames = bag_io.RIGID_BODIES_TOPIC in seen
        max_rates = list(self.declare_parameter("max_rates", DEFAULT_MAX_RATES).value)
        if max_rates == DEFAULT_MAX_RATES:  # the defaults only cap the topics recorded
            max_rates = [r for r in max_rates if bag_topic(r.rpartition(":")[0]) in seen]
        self.min_gap_ns = parse_max_rates([r for r in max_rates if r], seen)
        self.store = bag_io.typestore()
        unknown = [s.msgtype for s in self.specs if s.msgtype not in self.store.fielddefs]
        if unknown:
            raise ValueError(f"message types unknown to the rosbags typestore: {unknown}")
        if TRIAL_TOPIC not in seen:
            self.get_logger().warning(f"{TRIAL_TOPIC} is not recorded: CLOSE will not wait for it")

        self.trial: OpenTrial | None = None
        self.last_abort = ""
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._ros_clock = self.get_clock()
        self._data_group = ReentrantCallbackGroup()
        self._service_group = MutuallyExclusiveCallbackGroup()

        # (topic, subscription, writer, reliable) of the polled streams
        self._polled: list[tuple[str, PolledSubscription, Callable[[OpenTrial, bytes], bool], bool]] = []
        self._polled_seen: set[str] = set()  # polled topics that delivered (their QoS matched)
        self._qos_warned: set[str] = set()
        poll_node = helper_node(self, "polled") if polled & seen else None
        for spec in self.specs:
            reliable = spec.topic not in best_effort
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=self.queue_depth,
                reliability=ReliabilityPolicy.RELIABLE
                if reliable
                else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.VOLATILE,
            )
            writer = self._make_writer(spec)
            if poll_node is not None and spec.topic in polled:
                self._polled.append((spec.topic, PolledSubscription(
                    self, spec.msg_class, spec.subscribe or spec.topic, qos, helper=poll_node),
                    writer, reliable))  # fmt: skip
                continue
            holder: list[Any] = []  # the Subscription, for draining its queue
            callback = self._make_callback(holder, writer, spec.msg_class)
            subscription = self.create_subscription(
                spec.msg_class,
                spec.subscribe or spec.topic,
                callback,
                qos,
                callback_group=self._data_group,
                # Every event handler is one more waitable in each executor wait: only reliable
                # subscriptions (the ones a best-effort publisher cannot match) get one.
                event_callbacks=SubscriptionEventCallbacks(
                    incompatible_qos=self._make_qos_warning(spec.topic) if reliable else None,
                    use_default_callbacks=False,
                ),
                raw=True,
            )
            holder.append(subscription)
        answer_coroutines(self, self.create_service(
            RecordTrial, service_name, self._on_request, callback_group=self._service_group
        ))  # fmt: skip
        self.create_timer(
            watchdog_period, self._watchdog, callback_group=self._data_group, clock=self.steady
        )
        if self._polled:
            self.create_timer(self.poll_period, self._poll, callback_group=self._data_group,
                              clock=self.steady)  # fmt: skip
            self.create_timer(max(2.0, watchdog_period), self._check_polled_qos,
                              callback_group=self._data_group, clock=self.steady)  # fmt: skip
        self.get_logger().info(
            f"trial_recorder ready: {service_name}, {len(self.specs)} topics "
            f"({len(self._polled)} polled every {self.poll_period:g}s), "
            f"close_timeout={self.close_timeout}s, max_trial_seconds={self.max_trial_seconds}s, "
            f"chunks {self.compression}"
            f"{f' level {self.compression_level}' if self.compression == 'zstd' else ''} "
            f"every {self.chunk_period:g}s, "
            f"planner_node={self.planner_node or '(none)'}"
        )

    # ---------------------------------------------------------------- recording

    def _offered_qos(self, topic: str) -> list[Any]:
        try:
            infos = self.get_publishers_info_by_topic(topic)
        except Exception:  # graph query failure must not lose the message
            return []
        return [to_rosbags_qos(info.qos_profile) for info in infos]

    def _poll(self) -> None:
        """Write what every polled stream queued since the last poll (dropped with no bag open)."""
        for topic, polled, writer, _ in self._polled:

            def take(raw: bytes, writer: Callable[[OpenTrial, bytes], bool] = writer) -> None:
                trial = self.trial  # an OPEN or an abort in between: from then on
                if trial is not None:
                    writer(trial, raw)

            try:
                taken = polled.drain(take)
            except Exception:  # the context shut down under it
                continue
            if taken and topic not in self._polled_seen:
                self._polled_seen.add(topic)

    def _check_polled_qos(self) -> None:
        """The incompatible-QoS warning of a reliable polled topic (its helper is not spun).

        A reliable subscription gets nothing from a best-effort publisher: warned once per topic
        when one offers best effort and the topic never delivered.
        """
        for topic, polled, _, reliable in self._polled:
            if not reliable or topic in self._polled_seen or topic in self._qos_warned:
                continue
            try:
                infos = self.get_publishers_info_by_topic(polled.topic)
            except Exception:
                continue
            if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
                self._qos_warned.add(topic)
                self.get_logger().warning(
                    f"{topic}: a publisher offers a QoS incompatible with the recorder's "
                    f"subscription (best effort, the recorder's is reliable); list the topic in "
                    f"best_effort_topics"
                )

    def _make_callback(self, holder: list[Any], write: Callable[[OpenTrial, bytes], bool],
                       msg_class: Any) -> Callable[[bytes], None]:  # fmt: skip
        """The raw-CDR callback of one topic that is not polled.

        After the message the executor handed over, it drains what else is already queued on the
        subscription (at most `drain_limit`), so a burst costs one executor wake-up, not one each.
        """
        drain_limit = self.drain_limit

        def callback(raw: bytes) -> None:
            trial = self.trial
            if trial is not None and not write(trial, raw):
                return
            if not holder or drain_limit <= 0:
                return
            handle = holder[0].handle
            try:
                with handle:  # between trials the backlog is taken and dropped
                    for _ in range(drain_limit):
                        taken = handle.take_message(msg_class, True)
                        if taken is None:
                            break
                        trial = self.trial  # an OPEN while the backlog drains: record from then
                        if trial is not None and not write(trial, taken[0]):
                            break
            except Exception:  # subscription destroyed at shutdown
                return

        return callback

    def _make_writer(self, spec: TopicSpec) -> Callable[[OpenTrial, bytes], bool]:
        """Writes one raw message of ``spec``'s topic to a trial's bag (False: it failed)."""
        topic, msgtype = spec.topic, spec.msgtype
        is_trial_topic = topic == TRIAL_TOPIC
        is_frames_topic = topic == bag_io.RIGID_BODIES_TOPIC
        stamped = bag_io.is_stamped(self.store, msgtype)
        clock = self._ros_clock
        min_gap = self.min_gap_ns.get(topic, 0)

        def write(trial: OpenTrial, raw: bytes) -> bool:
            bag = trial.bag
            try:
                log_time = (bag_io.header_stamp_ns(raw) if stamped else 0) or clock.now().nanoseconds
                if min_gap:
                    last = trial.last_written_ns.get(topic)
                    if last is not None and 0 <= log_time - last < min_gap:
                        return True  # rate-capped: this one is not recorded
                    trial.last_written_ns[topic] = log_time
                if not bag.has_topic(topic):
                    bag.add_topic(topic, msgtype, self._offered_qos(topic))
                bag.write(topic, log_time, raw)
            except Exception as exc:
                self.get_logger().error(f"writing {topic} to {bag.path} failed: {exc}")
                self._abort(f"write failed on {topic}: {exc}")
                return False
            if is_trial_topic:
                self._on_trial_record(trial, raw)
            elif is_frames_topic and log_time > trial.latest_frame_ns:
                if not trial.first_frame_ns:
                    trial.first_frame_ns = log_time
                    opened = trial.first_frame_waiter
                    if opened is not None and not opened.done():
                        opened.set_result(True)
                trial.latest_frame_ns = log_time
                waiter = trial.record_waiter
                if waiter is not None and trial.complete and not waiter.done():
                    waiter.set_result(True)
            return True

        return write

    def _on_trial_record(self, trial: OpenTrial, raw: bytes) -> None:
        try:
            record = deserialize_message(raw, TrialRecord)
        except Exception as exc:
            self.get_logger().warning(f"undecodable TrialRecord on {TRIAL_TOPIC}: {exc}")
            return
        if record.trial_id == trial.trial_id and record.experiment_id == trial.experiment_id:
            trial.record_received = True
            end = record.behavior.end
            trial.frames_until_ns = int(end.sec) * 1_000_000_000 + int(end.nanosec)
            waiter = trial.record_waiter
            if waiter is not None and not waiter.done() and trial.complete:
                waiter.set_result(True)

    def _make_qos_warning(self, topic: str) -> Callable[[Any], None]:
        def warn(event: Any) -> None:
            self.get_logger().warning(
                f"{topic}: a publisher offers a QoS incompatible with the recorder's subscription "
                f"(policy {event.last_policy_kind}); list the topic in best_effort_topics"
            )

        return warn

    # ---------------------------------------------------------------- service

    async def _on_request(self, request: Any, response: Any) -> Any:
        if request.command == RecordTrial.Request.OPEN:
            self._open(request, response)
            if response.success and self.trial is not None and self.records_frames:
                await self._wait_for_first_frame(self.trial, response)
        elif request.command == RecordTrial.Request.CLOSE:
            await self._close(request, response)
        else:
            response.success = False
            response.message = (
                f"unknown command {request.command} (OPEN={RecordTrial.Request.OPEN}, "
                f"CLOSE={RecordTrial.Request.CLOSE})"
            )
        if not response.success:
            self.get_logger().error(f"/recorder/trial refused: {response.message}")
        return response

    def _open(self, request: Any, response: Any) -> None:
        self._poll()  # what the streams queued before this OPEN (into the bag open till now)
        if self.trial is not None:
            self._abort(
                f"new OPEN for trial {request.trial_id} of {request.experiment_id!r} "
                "while this bag was open"
            )
        response.bag_path = request.bag_path
        if not request.bag_path:
            response.success, response.message = False, "OPEN needs a bag_path"
            return
        extra: dict[str, str] = {}
        if request.metadata_json.strip():
            try:
                parsed = json.loads(request.metadata_json)
            except ValueError as exc:
                response.success = False
                response.message = f"metadata_json is not valid JSON: {exc}"
                return
            if not isinstance(parsed, dict):
                response.success = False
                response.message = "metadata_json must be a JSON object of strings"
                return
            extra = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in parsed.items()}
        path = Path(request.bag_path).expanduser().absolute()
        metadata = {
            **extra,
            "experiment_id": request.experiment_id,
            "trial_id": str(int(request.trial_id)),
            "parameters": json.dumps([int(p) for p in request.parameters]),
            "status": "",
            "recorder": "tensegrity_qd trial_recorder",
            "opened_ns": str(self._ros_clock.now().nanoseconds),
            "planner_node": self.planner_node,
        }
        try:
            bag = bag_io.TrialBagWriter(
                path, metadata, self.store, self.compression, self.chunk_period,
                self.compression_level, self.group_by_topic, self.chunk_size,
            )  # fmt: skip
        except bag_io.BagError as exc:
            response.success, response.message = False, f"cannot open bag: {exc}"
            return
        self.trial = OpenTrial(
            bag=bag,
            experiment_id=request.experiment_id,
            trial_id=int(request.trial_id),
            opened_steady=time.monotonic(),
            planner_seen=self._planner_present(),
        )
        response.success, response.message, response.bag_path = True, "", str(path)
        self.get_logger().info(
            f"opened bag of trial {request.trial_id} ({request.experiment_id}): {path}"
        )

    async def _close(self, request: Any, response: Any) -> None:
        self._poll()  # what the streams queued before this CLOSE goes into its bag
        trial = self.trial
        response.bag_path = request.bag_path
        if trial is None:
            response.success = False
            response.message = "no bag is open" + (
                f" (the last one was closed as aborted: {self.last_abort})"
                if self.last_abort
                else ""
            )
            return
        if trial.trial_id != request.trial_id or trial.experiment_id != request.experiment_id:
            response.success = False
            response.message = (
                f"the open bag is trial {trial.trial_id} of {trial.experiment_id!r}, not trial "
                f"{request.trial_id} of {request.experiment_id!r}"
            )
            return
        trial.closing = True
        if not trial.complete and self.close_timeout > 0:
            # the record, and the mocap stream up to its last frame (a lagging queue drains)
            await self._wait_for_record(trial)
        if self.trial is not trial:  # aborted while waiting (shutdown)
            response.success = False
            response.message = f"bag was closed as aborted while waiting: {self.last_abort}"
            return
        if not trial.record_received:
            self.get_logger().warning(
                f"no TrialRecord for trial {trial.trial_id} on {TRIAL_TOPIC} within "
                f"{self.close_timeout}s; closing without it"
            )
        elif not trial.complete:
            self.get_logger().warning(
                f"trial {trial.trial_id}: the bag's mocap stream ends at "
                f"{trial.latest_frame_ns * 1e-9:.3f} s, before the last frame the behavior used "
                f"({trial.frames_until_ns * 1e-9:.3f} s), after {self.close_timeout}s"
            )
        count = self._finish(trial, int(request.status), str(request.reason))
        response.success, response.message = True, ""
        response.bag_path, response.messages = str(trial.bag.path), count

    async def _wait_for_first_frame(self, trial: OpenTrial, response: Any) -> None:
        """Answer OPEN once the bag holds its first mocap frame, and name that frame's stamp.

        The planner starts the behavior window there at the earliest: a driver whose clock lags
        may stamp motors_on before the OPEN, and the frames from then to the OPEN are not in the
        bag. The motors start after this answer, so the window never loses motion by it.
        """
        if not trial.first_frame_ns and self.open_timeout > 0:
            trial.first_frame_waiter = Future()
            try:
                await self._wait(trial.first_frame_waiter, self.open_timeout)
            finally:
                trial.first_frame_waiter = None
        if self.trial is not trial:  # aborted while waiting (a new OPEN, a timeout, shutdown)
            response.success = False
            response.message = f"bag was closed as aborted while waiting: {self.last_abort}"
        elif trial.first_frame_ns:
            response.message = bag_io.first_frame_message(trial.first_frame_ns)
        else:
            response.message = f"recording; no mocap frame within {self.open_timeout:g} s"
            self.get_logger().warning(
                f"trial {trial.trial_id}: {response.message} on {bag_io.RIGID_BODIES_TOPIC}"
            )

    async def _wait_for_record(self, trial: OpenTrial) -> None:
        trial.record_waiter = Future()
        try:
            await self._wait(trial.record_waiter, self.close_timeout)
        finally:
            trial.record_waiter = None

    async def _wait(self, waiter: Future, timeout: float) -> None:
        """Until ``waiter`` is done or ``timeout`` steady seconds passed (it is then set False)."""

        def expire() -> None:
            if not waiter.done():
                waiter.set_result(False)

        timer = self.create_timer(timeout, expire, callback_group=self._data_group, clock=self.steady)
        timers = [timer]
        if self._polled:  # the polled streams as they arrive while something waits for them
            timers.append(self.create_timer(self.wait_poll_period, self._poll,
                                            callback_group=self._data_group, clock=self.steady))  # fmt: skip
        try:
            await waiter
        finally:
            for t in timers:
                t.cancel()
                self.destroy_timer(t)

    # ---------------------------------------------------------------- closing / aborting

    def _finish(self, trial: OpenTrial, status: int, reason: str) -> int:
        self.trial = None
        extra = {
            "closed_ns": str(self._ros_clock.now().nanoseconds),
            "trial_record_received": "true" if trial.record_received else "false",
        }
        try:
            count = trial.bag.close(status, reason, extra)
        except Exception as exc:
            self.get_logger().error(f"closing {trial.bag.path} failed: {exc}")
            return trial.bag.message_count
        self.get_logger().info(
            f"closed bag of trial {trial.trial_id} ({bag_io.STATUS_SLUGS.get(status, status)}"
            f"{': ' + reason if reason else ''}): {count} messages, {trial.bag.path}"
        )
        return count

    def _abort(self, reason: str) -> None:
        trial = self.trial
        if trial is None:
            return
        self.last_abort = f"trial {trial.trial_id}: {reason}"
        self.get_logger().warning(f"aborting bag of trial {trial.trial_id}: {reason}")
        waiter = trial.record_waiter
        self._finish(trial, bag_io.STATUS_ABORTED, reason)
        if waiter is not None and not waiter.done():
            waiter.set_result(False)

    def shutdown_recording(self, reason: str = "recorder shut down") -> None:
        """Close any open bag as aborted (called on exit)."""
        self._abort(reason)

    # ---------------------------------------------------------------- watchdog

    def _planner_present(self) -> bool:
        if not self.planner_node:
            return False
        for name, namespace in self.get_node_names_and_namespaces():
            full = namespace.rstrip("/") + "/" + name
            if full == self.planner_node:
                return True
        return False

    def _watchdog(self) -> None:
        trial = self.trial
        if trial is not None:
            try:  # a quiet stream still gets its last messages to disk, a chunk_period late
                trial.bag.flush_due()
            except Exception as exc:
                self.get_logger().error(f"flushing {trial.bag.path} failed: {exc}")
        if trial is None or trial.closing:
            return
        elapsed = time.monotonic() - trial.opened_steady
        if self.max_trial_seconds > 0 and elapsed > self.max_trial_seconds:
            self._abort(f"no CLOSE within max_trial_seconds={self.max_trial_seconds:g}s")
            return
        if not self.planner_node:
            return
        if self._planner_present():
            trial.planner_seen, trial.planner_misses = True, 0
        elif trial.planner_seen:
            trial.planner_misses += 1
            if trial.planner_misses >= self.planner_misses_to_abort:
                self._abort(f"planner node {self.planner_node} left the ROS graph")


def main(args: list[str] | None = None) -> None:
    """Start the recorder and spin until SIGINT/SIGTERM; an open bag is closed as aborted."""
    run_node("trial_recorder", TrialRecorder, args,
             on_stop=lambda node: node.shutdown_recording("recorder shut down (SIGINT/SIGTERM)"))  # fmt: skip


if __name__ == "__main__":
    main()
