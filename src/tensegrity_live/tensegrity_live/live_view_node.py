"""`live_view` node: the ROS graph over the Foxglove WebSocket protocol (foxglove-sdk).

Every ``discovery_period`` seconds the node lists the graph's topics; each new one that has a
publisher, passes ``allow_topics`` / ``deny_topics`` and has exactly one type is advertised as a Foxglove channel
with its complete ROS 2 message definition (schema encoding ``ros2msg``, the format rosbag2 stores
in MCAP) and message encoding ``cdr``. A type whose definition or Python class cannot be
resolved is logged once and skipped. The node subscribes to a topic (raw CDR, QoS matched to the
publishers) only while at least one client subscribes to its channel, and forwards each message
as is, with the receive time on the node's ROS clock (sim time under ``use_sim_time``) as log
time; the server's clock (Foxglove's ``Time`` capability) follows the ROS clock too.

Topics matching ``rate_limits`` (``/pattern:HZ``) are sampled instead: a depth-1 subscription on
a helper node that no executor spins, read every ``1/HZ`` s of the steady clock, so a 300 Hz
mocap stream costs the view ``HZ`` wake-ups per second, not 300 (recording is unaffected: the
recorder has its own subscription).

The server binds ``host`` (127.0.0.1) : ``port`` (8765). If the port is taken, the error names it
and the node keeps retrying every ``retry_period`` s without ever exiting, so the experiment runs
on (the view is optional). Client mistakes (unknown channel, garbage frames, a disconnect
mid-stream) are the SDK's to refuse; nothing in them reaches the graph. The SDK's own log records
(its Rust ``log`` bridged to Python's ``logging`` by pyo3-log) go to this node's ROS logger.

foxglove-sdk race (0.26 source, reproduced on 0.30.3): a channel created while a client is
connected is advertised to it (``ConnectedClient::advertise_channels`` queues the advertise
message) *before* the server enters it in that client's channel map; a client that answers the
advertise at once can be refused ("Unknown channel ID: N", logged as "attempted to subscribe to
unknown channel: N") and never hears of it again: no sink, no ``on_subscribe``, no data. The node
spots that log record for a channel it serves and advertises the topic anew (unadvertise +
advertise: every Foxglove client subscribes again to a re-advertised topic it shows).
"""

from __future__ import annotations

import importlib
import logging
import queue
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import foxglove
import rclpy
from foxglove.websocket import Capability, ChannelView, Client, ServerListener
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from tensegrity_common import helper_node
from tensegrity_live.channels import TopicFilter, parse_rate_limits, rate_for, robot_namespaces
from tensegrity_live.msgdefs import DefinitionCache, MessageDefinitionError
from tensegrity_live.node_main import run

NODE_NAME = "live_view"
# "*/": the same cap for every robot's namespace (/robot_1/mocap/rigid_bodies) and none
DEFAULT_RATE_LIMITS = [
    "*/mocap/rigid_bodies:30",
    "*/sim/rigid_bodies:30",
    "*/mocap/*/pose:30",
    "/clock:10",
]
DEFAULT_DENY = ["/parameter_events", "*/_action/*"]
VANISHED_CYCLES = 3
SDK_LOGGER = "foxglove"
REFUSED_SUBSCRIPTION = re.compile(r"attempted to subscribe to unknown channel: (\d+)")


def import_message_class(msgtype: str) -> Any:
    """``pkg/msg/Type`` → the generated Python class (ImportError / AttributeError if absent)."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


@dataclass
class Served:
    """One advertised topic."""

    topic: str
    msgtype: str
    msg_class: Any
    channel: foxglove.Channel
    max_hz: float
    clients: set[int] = field(default_factory=set)
    subscription: Any = None
    timer: Any = None
    forwarded: int = 0
    missing_cycles: int = 0


class _Listener(ServerListener):
    """Foxglove server callbacks (server thread): queue them for the executor thread."""

    def __init__(
        self, requests: queue.SimpleQueue[tuple[str, int, int]], wake: Callable[[], None]
    ) -> None:
        self.requests = requests
        self.wake = wake

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.requests.put(("subscribe", int(client.id), int(channel.id)))
        self.wake()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.requests.put(("unsubscribe", int(client.id), int(channel.id)))
        self.wake()


class _SdkLog(logging.Handler):
    """The SDK's log records (server threads) → the node's logger; refused subscriptions queued.

    Runs while the SDK holds its client locks: it only logs and queues, never calls the SDK.
    """

    def __init__(
        self,
        node_logger: Any,
        requests: queue.SimpleQueue[tuple[str, int, int]],
        wake: Callable[[], None],
    ) -> None:
        super().__init__(logging.INFO)
        self.node_logger = node_logger
        self.requests = requests
        self.wake = wake

    def emit(self, record: logging.LogRecord) -> None:
        text = f"foxglove-sdk: {record.getMessage()}"
        if record.levelno >= logging.ERROR:
            self.node_logger.error(text)
        elif record.levelno >= logging.WARNING:
            self.node_logger.warning(text)
        else:
            self.node_logger.debug(text)
        if match := REFUSED_SUBSCRIPTION.search(record.getMessage()):
            self.requests.put(("refused", 0, int(match.group(1))))
            self.wake()


class LiveView(Node):
    """Foxglove WebSocket server over the ROS graph."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        d = self.declare_parameter
        self.host = str(d("host", "127.0.0.1").value)
        self.port = int(d("port", 8765).value)
        self.server_name = str(d("server_name", "tensegrity_qd").value)
        allow = [str(t) for t in d("allow_topics", [""]).value if str(t)]
        deny = [str(t) for t in d("deny_topics", DEFAULT_DENY).value if str(t)]
        limits = [str(t) for t in d("rate_limits", DEFAULT_RATE_LIMITS).value]
        self.default_max_rate = float(d("default_max_rate", 0.0).value)
        discovery_period = float(d("discovery_period", 1.0).value)
        self.retry_period = float(d("retry_period", 5.0).value)
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be 0..65535, got {self.port}")
        if discovery_period <= 0 or self.retry_period <= 0 or self.default_max_rate < 0:
            raise ValueError("discovery_period and retry_period must be > 0, default_max_rate >= 0")
        self.filter = TopicFilter.from_lists(allow, deny)
        self.rate_limits = parse_rate_limits(limits)

        self.definitions = DefinitionCache()
        self.served: dict[str, Served] = {}
        self.by_channel: dict[int, Served] = {}
        self.skipped: set[tuple[str, str]] = set()
        self.robots: list[str] = []  # namespaces holding a robot (a fleet), in order of discovery
        self.server: Any = None
        self._bind_error_logged = False
        self._requests: queue.SimpleQueue[tuple[str, int, int]] = queue.SimpleQueue()
        self._wake = self.create_guard_condition(self._drain_requests)
        self._listener = _Listener(self._requests, self._wake.trigger)
        self._sdk_log = _SdkLog(self.get_logger(), self._requests, self._wake.trigger)
        logging.getLogger(SDK_LOGGER).addHandler(self._sdk_log)
        # Sampled topics live on a node no executor spins: DDS keeps their newest sample only.
        self.sampler = helper_node(self, "sampler")
        self.steady = rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME)

        self._start_server()
        self.create_timer(discovery_period, self._discover, clock=self.steady)
        self.create_timer(self.retry_period, self._retry_server, clock=self.steady)
        self.create_timer(0.1, self._broadcast_time, clock=self.steady)
        self._discover()

    # ---------------------------------------------------------------- server

    @property
    def url(self) -> str:
        """The address clients open."""
        port = self.server.port if self.server is not None else self.port
        return f"ws://{self.host}:{port}"

    def _start_server(self) -> None:
        try:
            self.server = foxglove.start_server(
                name=self.server_name,
                host=self.host,
                port=self.port,
                capabilities=[Capability.Time],
                server_listener=self._listener,
                supported_encodings=["cdr"],
            )
        except RuntimeError as exc:
            if not self._bind_error_logged:
                self.get_logger().error(
                    f"live view unavailable: cannot serve on {self.host}:{self.port} ({exc}); "
                    f"is another live_view or foxglove_bridge using port {self.port}? Set the "
                    f"'port' parameter. The experiment is unaffected; retrying every "
                    f"{self.retry_period:g} s"
                )
                self._bind_error_logged = True
            return
        if self._bind_error_logged:
            self.get_logger().info(f"port {self.port} is free again")
        self.get_logger().info(
            f"live view: {self.url} (Foxglove or Lichtblick: Open connection → Foxglove "
            f"WebSocket → {self.url}); rate limits {self.rate_limits or 'none'}"
        )

    def _retry_server(self) -> None:
        if self.server is None:
            self._start_server()

    def _broadcast_time(self) -> None:
        if self.server is not None:
            self.server.broadcast_time(self.get_clock().now().nanoseconds)

    # ---------------------------------------------------------------- discovery

    def _discover(self) -> None:
        present: set[str] = set()
        for topic, types in self.get_topic_names_and_types():
            if not self.filter.accepts(topic) or self.count_publishers(topic) == 0:
                continue  # a topic only subscribed to has nothing to show
            present.add(topic)
            if topic in self.served:
                continue
            key = (topic, ",".join(types))
            if key in self.skipped:
                continue
            if len(types) != 1:
                self.skipped.add(key)
                self.get_logger().warning(f"{topic}: several types {types}; not served")
                continue
            self._advertise(topic, types[0], key)
        for robot in robot_namespaces(present):
            if robot not in self.robots:
                self.robots.append(robot)
                self.get_logger().info(
                    f"robot /{robot}: its topics are served (/{robot}/mocap/rigid_bodies, "
                    f"/{robot}/viz/markers, ...); layout with every robot: live_layout --robots "
                    f"{','.join(self.robots)}"
                )
        for topic, served in list(self.served.items()):
            served.missing_cycles = 0 if topic in present else served.missing_cycles + 1
            if served.missing_cycles >= VANISHED_CYCLES:
                self._remove(served)
        self._reconcile()

    def _reconcile(self) -> None:
        """Match each ROS subscription to the server's own view of its channel (``has_sinks``).

        Heals a subscribe or unsubscribe whose callback never reached the executor (seen in
        tests: a client subscribed to /mocap/rigid_bodies, the server listed it, no request
        arrived, and the client got nothing for the whole run).
        """
        for served in list(self.served.values()):
            wanted = served.channel.has_sinks()
            if wanted and served.subscription is None:
                self.get_logger().warning(
                    f"{served.topic}: a client is subscribed but its subscribe request never "
                    f"arrived; subscribing now"
                )
                self._subscribe_ros(served)
            elif not wanted and served.subscription is not None:
                served.clients.clear()
                self._unsubscribe_ros(served)

    def _advertise(self, topic: str, msgtype: str, key: tuple[str, str]) -> None:
        try:
            definition = self.definitions.get(msgtype)
            msg_class = import_message_class(msgtype)
        except (MessageDefinitionError, ImportError, AttributeError, ValueError) as exc:
            self.skipped.add(key)
            self.get_logger().warning(
                f"{topic}: type {msgtype} cannot be resolved ({exc}); skipped"
            )
            return
        channel = foxglove.Channel(
            topic,
            schema=foxglove.Schema(name=msgtype, encoding="ros2msg", data=definition.encode()),
            message_encoding="cdr",
        )
        hz = rate_for(topic, self.rate_limits, self.default_max_rate)
        served = Served(topic, msgtype, msg_class, channel, hz)
        self.served[topic] = served
        self.by_channel[channel.id()] = served
        self.get_logger().debug(f"advertised {topic} [{msgtype}]")

    def _remove(self, served: Served) -> None:
        self._unsubscribe_ros(served)
        self.by_channel.pop(served.channel.id(), None)
        self.served.pop(served.topic, None)
        served.channel.close()
        self.get_logger().debug(f"{served.topic}: unadvertised")

    def _readvertise(self, served: Served) -> None:
        """A fresh channel for ``served.topic``: heals a subscription the server refused."""
        self.get_logger().warning(
            f"{served.topic}: the server refused a client's subscription to channel "
            f"{served.channel.id()} it had just advertised (foxglove-sdk advertise race); "
            f"advertising the topic again"
        )
        self._remove(served)
        self._advertise(served.topic, served.msgtype, (served.topic, served.msgtype))

    # ---------------------------------------------------------------- client subscriptions

    def _drain_requests(self) -> None:
        while True:
            try:
                kind, client, channel_id = self._requests.get_nowait()
            except queue.Empty:
                return
            served = self.by_channel.get(channel_id)
            if served is None:
                self.get_logger().debug(f"{kind} request for unknown channel {channel_id}")
                continue
            if kind == "refused":
                self._readvertise(served)
            elif kind == "subscribe":
                served.clients.add(client)
                if served.subscription is None:
                    self._subscribe_ros(served)
            else:
                served.clients.discard(client)
                if not served.clients:
                    self._unsubscribe_ros(served)

    def _qos_for(self, topic: str, depth: int) -> QoSProfile:
        """Reliable + transient-local only when every publisher offers it (as rosbag2 does)."""
        infos = self.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos
        )
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
        )
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )

    def _subscribe_ros(self, served: Served) -> None:
        clock = self.get_clock()
        channel = served.channel
        if served.max_hz > 0:
            sub = self.sampler.create_subscription(
                served.msg_class,
                served.topic,
                lambda _: None,
                self._qos_for(served.topic, 1),
                raw=True,
            )
            handle, msg_class = sub.handle, served.msg_class

            def sample() -> None:
                newest = None
                try:
                    with handle:
                        while (taken := handle.take_message(msg_class, True)) is not None:
                            newest = taken[0]
                except Exception:  # destroyed while unsubscribing
                    return
                if newest is not None:
                    channel.log(newest, log_time=clock.now().nanoseconds)
                    served.forwarded += 1

            served.subscription = sub
            served.timer = self.create_timer(1.0 / served.max_hz, sample, clock=self.steady)
        else:

            def forward(raw: bytes) -> None:
                channel.log(raw, log_time=clock.now().nanoseconds)
                served.forwarded += 1

            served.subscription = self.create_subscription(
                served.msg_class, served.topic, forward, self._qos_for(served.topic, 50), raw=True
            )
        self.get_logger().info(
            f"client subscribed to {served.topic}"
            + (f" (sampled at {served.max_hz:g} Hz)" if served.max_hz > 0 else "")
        )

    def _unsubscribe_ros(self, served: Served) -> None:
        if served.timer is not None:
            self.destroy_timer(served.timer)
            served.timer = None
        if served.subscription is not None:
            owner = self.sampler if served.max_hz > 0 else self
            owner.destroy_subscription(served.subscription)
            served.subscription = None
            self.get_logger().info(f"no client on {served.topic} any more: unsubscribed")

    def close(self) -> None:
        """Stop the server, close every channel."""
        logging.getLogger(SDK_LOGGER).removeHandler(self._sdk_log)
        if self.server is not None:
            self.server.stop()
            self.server = None
        for served in list(self.served.values()):
            served.channel.close()
        self.sampler.destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of the `live_view` executable."""
    run("live_view", LiveView, args, events=False)  # its guard condition: not with events


if __name__ == "__main__":
    main()
