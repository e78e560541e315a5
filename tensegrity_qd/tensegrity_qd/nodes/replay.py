"""`replay` node: play trial bags back onto their original topics with their original timing.

    replay BAG_OR_EXPERIMENT [...] [--rate R] [--loop] [--start-offset S] [--topics T ...]
           [--exclude-topics T ...] [--trials IDS] [--no-clock] [--clock-hz HZ] [--max-gap S]
           [--delay S] [--max-lag S] [--wait-for-subscribers N] [--wait-topic T]
           [--wait-timeout S]
           [--ros-args ...]

Each path is one trial bag, an experiment folder (its ``bags/``) or a folder of bags; unreadable
bags are reported and skipped. Messages are published as raw CDR (exactly the recorded bytes) with
the message type and QoS offered when they were recorded (best effort for the high-rate mocap and
sim streams, transient-local for /qd/trial and /qd/archive_status); ``/clock`` is published from
the messages' log times (the recorder's ROS clock, i.e. sim time), so nodes started with
``use_sim_time:=true`` run against the recording. Every flag is also a ROS parameter of the node
(``bags``, ``rate``, ``loop``, ``start_offset``, ``topics``, ``exclude_topics``, ``trials``,
``clock``, ``clock_hz``, ``max_gap``, ``delay``, ``max_lag``, ``wait_for_subscribers``,
``wait_topic``, ``wait_timeout``), so a ``--params-file`` works too; flags win.

Pacing keeps the recording's spacing: when the replay falls behind its schedule by more than
``max_lag`` seconds (a busy machine starved it), it continues from there, the rest of the
playlist shifted later, instead of publishing the overdue messages in one burst that a
subscriber with a shallow best-effort queue (sensor-data QoS, depth 5) would mostly lose.
``/clock`` follows the log times either way, so nodes on sim time see the recording's times.

Bags of a list or experiment play back to back in the order given (trial order within a folder),
the original gap between two bags kept up to ``--max-gap`` seconds. Time jumps back when a loop
restarts or the next bag is older: nodes under sim time see /clock go backwards (the descriptor
drops frames older than its newest). Exits 0 after the last message (never with ``--loop``), 2 on
bad input or when no bag is readable.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from tensegrity_qd.io import Pacer, TrialBag, collect_bags, playlist
from tensegrity_qd.nodes.common import run_node

NODE_NAME = "replay"
CLOCK_TOPIC = "/clock"


class ReplayStoppedError(Exception):
    """SIGINT/SIGTERM during playback."""


def parse_trials(text: str) -> set[int]:
    """'3,5-7' -> {3, 5, 6, 7} (ValueError naming the bad item)."""
    out: set[int] = set()
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        lo, sep, hi = item.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValueError(f"trials: {item!r} is not N or N-M") from None
        if a < 0 or b < a:
            raise ValueError(f"trials: bad range {item!r}")
        out.update(range(a, b + 1))
    return out


def _enum_value(value: Any) -> int:
    """A rosbags Qos enum (or int) as its rmw integer value."""
    return int(getattr(value, "value", value))


def qos_from_bag(offered: Sequence[Any], topic: str) -> QoSProfile:
    """Publisher QoS from the offered profiles recorded for a topic (rosbag2 play's rule).

    Reliable only when every recorded publisher was reliable, transient-local only when every
    one was; KEEP_LAST depth 100 (transient-local: 10, enough for late joiners of records).
    Without recorded profiles: reliable, volatile.
    """
    rel = {_enum_value(q.reliability) for q in offered}
    dur = {_enum_value(q.durability) for q in offered}
    best_effort = int(ReliabilityPolicy.BEST_EFFORT) in rel
    latched = bool(dur) and dur == {int(DurabilityPolicy.TRANSIENT_LOCAL)}
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10 if latched else 100,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def recorded_qos(bag: TrialBag) -> dict[str, tuple[str, list[Any]]]:
    """Map each topic to (msgtype, offered QoS profiles) from the bag's connections."""
    from rosbags.rosbag2 import Reader

    out: dict[str, tuple[str, list[Any]]] = {}
    with Reader(bag.path) as reader:
        for conn in reader.connections:
            profiles = list(getattr(conn.ext, "offered_qos_profiles", []) or [])
            known = out.get(conn.topic, (conn.msgtype, []))[1]
            out[conn.topic] = (conn.msgtype, known + profiles)
    return out


def message_class(msgtype: str) -> Any:
    """The generated Python class of 'pkg/msg/Type' (ImportError/AttributeError if not built)."""
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class ReplayNode(Node):
    """Paces a playlist of raw messages with a steady clock and publishes /clock from log time."""

    def __init__(self, overrides: list[Parameter]) -> None:
        super().__init__(NODE_NAME, parameter_overrides=overrides)
        self.paths: list[str] = list(self.declare_parameter("bags", [""]).value)
        self.rate = float(self.declare_parameter("rate", 1.0).value)
        self.loop = bool(self.declare_parameter("loop", False).value)
        self.start_offset = float(self.declare_parameter("start_offset", 0.0).value)
        self.topics = [t for t in self.declare_parameter("topics", [""]).value if t]
        self.exclude = [t for t in self.declare_parameter("exclude_topics", [""]).value if t]
        trials_text = str(self.declare_parameter("trials", "").value)
        self.clock = bool(self.declare_parameter("clock", True).value)
        self.clock_hz = float(self.declare_parameter("clock_hz", 100.0).value)
        self.max_gap = float(self.declare_parameter("max_gap", 1.0).value)
        self.delay = float(self.declare_parameter("delay", 0.5).value)
        self.max_lag = float(self.declare_parameter("max_lag", 0.01).value)
        self.wait_subs = int(self.declare_parameter("wait_for_subscribers", 0).value)
        self.wait_topic = str(self.declare_parameter("wait_topic", "/mocap/rigid_bodies").value)
        self.wait_timeout = float(self.declare_parameter("wait_timeout", 10.0).value)
        self.paths = [p for p in self.paths if p]
        if not self.paths:
            raise ValueError("no bags given (positional paths or parameter 'bags')")
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")
        if self.start_offset < 0 or self.max_gap < 0 or self.delay < 0 or self.max_lag < 0:
            raise ValueError("start_offset, max_gap, delay and max_lag must be >= 0")
        if not self.clock_hz > 0:
            raise ValueError(f"clock_hz must be > 0, got {self.clock_hz}")
        self.trials = parse_trials(trials_text) if trials_text else None
        self.stop_requested = False

        bags, problems = collect_bags(self.paths)
        for p in problems:
            self.get_logger().warning(f"skipping {p}")
        if self.trials is not None:
            bags = [b for b in bags if b.trial_id in self.trials]
        if not bags:
            raise ValueError("no readable trial bag to play")
        self.bags = bags
        self.publishers_by_topic: dict[str, Any] = {}
        for bag in bags:
            for topic, (msgtype, offered) in recorded_qos(bag).items():
                if topic in self.publishers_by_topic or topic == CLOCK_TOPIC:
                    continue
                if not (not self.topics or topic in self.topics) or topic in self.exclude:
                    continue
                try:
                    cls = message_class(msgtype)
                except (ImportError, AttributeError, ValueError) as exc:
                    self.get_logger().warning(f"not playing {topic}: type {msgtype} ({exc})")
                    self.exclude.append(topic)
                    continue
                self.publishers_by_topic[topic] = self.create_publisher(
                    cls, topic, qos_from_bag(offered, topic)
                )
        missing = [t for t in self.topics if t not in self.publishers_by_topic]
        if missing:
            self.get_logger().warning(f"requested topics not in any bag: {missing}")
        self.clock_pub = None
        if self.clock:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = self.create_publisher(
                Clock, CLOCK_TOPIC, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            )
            self._clock_msg = Clock()
        self.last_clock_ns = -1
        self._segment_wall = time.monotonic()
        self.counts: Counter[str] = Counter()
        self.slips = 0  # times the schedule was shifted because the replay fell behind
        self.slipped_s = 0.0
        self.get_logger().info(
            f"replay: {len(bags)} bag(s), {len(self.publishers_by_topic)} topics, rate "
            f"{self.rate}x, loop={self.loop}, start_offset={self.start_offset}s, clock={self.clock}"
        )

    def publish_clock(self, log_ns: int) -> None:
        """Publish /clock = log_ns (a jump back is published and warned)."""
        if self.clock_pub is None or log_ns == self.last_clock_ns:
            return
        if log_ns < self.last_clock_ns:
            self.get_logger().warning(
                f"/clock jumps back {1e-9 * (self.last_clock_ns - log_ns):.3f} s"
            )
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(log_ns, 1_000_000_000)
        self.clock_pub.publish(self._clock_msg)
        self.last_clock_ns = log_ns

    def wait_ready(self) -> None:
        """Optional wait for subscribers on `wait_topic`, then the start delay."""
        if self.wait_subs > 0:
            pub = self.publishers_by_topic.get(self.wait_topic)
            if pub is None:
                raise ValueError(f"wait_topic {self.wait_topic} is not played")
            deadline = time.monotonic() + self.wait_timeout
            while pub.get_subscription_count() < self.wait_subs:
                if self.stop_requested:
                    raise ReplayStoppedError
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"{pub.get_subscription_count()} of {self.wait_subs} subscriber(s) on "
                        f"{self.wait_topic} after {self.wait_timeout} s"
                    )
                time.sleep(0.02)
        self.sleep_until(time.monotonic() + self.delay, None, 0)

    def sleep_until(self, wall: float, clock_from: int | None, clock_to: int) -> None:
        """Sleep to `wall`; with `clock_from`, tick /clock at clock_hz towards `clock_to`."""
        period = 1.0 / self.clock_hz
        while True:
            if self.stop_requested:
                raise ReplayStoppedError
            now = time.monotonic()
            left = wall - now
            if left <= 0:
                return
            time.sleep(min(left, period))
            if clock_from is not None and self.clock_pub is not None:
                now = time.monotonic()
                self.publish_clock(
                    min(clock_to, clock_from + round((now - self._segment_wall) * 1e9 * self.rate))
                )

    def play_once(self) -> int:
        """One pass over the playlist; returns the number of messages published."""
        n = 0
        pacer = Pacer(time.monotonic(), self.rate, self.max_lag)
        current_bag = -1
        items = playlist(self.bags, self.topics or None, self.exclude, self.start_offset,
                         self.max_gap)  # fmt: skip
        for item in items:
            pub = self.publishers_by_topic.get(item.topic)
            if pub is None:
                continue
            if item.bag != current_bag:
                current_bag = item.bag
                bag = self.bags[item.bag]
                self.get_logger().info(
                    f"playing {bag.path} (trial {bag.trial_id}, {bag.duration_s:.2f} s)"
                )
            now = time.monotonic()
            wait = pacer.wait(item.play_ns * 1e-9, now)  # late beyond max_lag: no burst
            if wait > 0:
                # /clock keeps running between messages, from the last log time towards this one
                self._segment_wall = now
                last = self.last_clock_ns if self.last_clock_ns >= 0 else item.log_ns
                base = last if last <= item.log_ns else item.log_ns
                self.sleep_until(now + wait, base, item.log_ns)
            elif self.stop_requested:
                raise ReplayStoppedError
            self.publish_clock(item.log_ns)
            pub.publish(item.raw)
            self.counts[item.topic] += 1
            n += 1
        self.slips += pacer.slips
        self.slipped_s += pacer.slipped
        return n

    def flush(self, timeout_s: float = 3.0) -> None:
        """Wait until reliable subscribers acknowledged everything (the last /clock included)."""
        deadline = time.monotonic() + timeout_s
        pubs = [*self.publishers_by_topic.values(), *([self.clock_pub] if self.clock_pub else [])]
        for pub in pubs:
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(seconds=left)):
                self.get_logger().warning(f"{pub.topic_name}: not every subscriber acknowledged")

    def run(self) -> None:
        """Wait for subscribers, play (loop), flush reliable publishers, log the counts."""
        self.wait_ready()
        t0 = time.monotonic()
        passes = 0
        while True:
            n = self.play_once()
            passes += 1
            if n == 0:
                self.get_logger().warning("nothing to play (topic filter or start offset)")
                break
            if not self.loop:
                break
        self.flush()
        wall = time.monotonic() - t0
        counts = ", ".join(f"{t}={c}" for t, c in sorted(self.counts.items()))
        self.get_logger().info(
            f"replay done: {sum(self.counts.values())} messages in {wall:.2f} s "
            f"({passes} pass(es)): {counts}"
        )
        if self.slips:
            self.get_logger().info(
                f"replay fell behind {self.slips} time(s), {self.slipped_s:.3f} s in all: "
                "continued from there instead of bursting (max_lag "
                f"{self.max_lag} s)"
            )


def build_parser() -> argparse.ArgumentParser:
    """Command-line flags (each maps onto the node parameter of the same name)."""
    p = argparse.ArgumentParser(
        prog="replay", description=__doc__.split("\n\n")[0] if __doc__ else None
    )
    p.add_argument("bags", nargs="*", help="trial bag, experiment folder or folder of bags")
    p.add_argument("--rate", type=float, help="playback rate factor (default 1.0)")
    p.add_argument("--loop", action="store_true", default=None, help="play again and again")
    p.add_argument("--start-offset", type=float, help="skip the first S seconds of the playlist")
    p.add_argument("--topics", nargs="+", help="play only these topics")
    p.add_argument("--exclude-topics", nargs="+", help="do not play these topics")
    p.add_argument("--trials", help="play only these trial ids, e.g. '3,5-7'")
    p.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    p.add_argument("--clock-hz", type=float, help="/clock ticks between messages (default 100)")
    p.add_argument("--max-gap", type=float, help="longest gap kept between bags, s (default 1)")
    p.add_argument("--delay", type=float, help="wait before playing, s (default 0.5)")
    p.add_argument("--max-lag", type=float,
                   help="behind schedule by more than S: go on from there, no burst (0.01)")  # fmt: skip
    p.add_argument("--wait-for-subscribers", type=int,
                   help="wait until N subscribers match --wait-topic before playing")  # fmt: skip
    p.add_argument("--wait-topic", help="topic of --wait-for-subscribers (/mocap/rigid_bodies)")
    p.add_argument("--wait-timeout", type=float, help="give up waiting after S seconds (10)")
    return p


def overrides_from_args(args: argparse.Namespace) -> list[Parameter]:
    """Parameters for the flags that were given."""
    out: list[Parameter] = []

    def add(name: str, value: Any) -> None:
        if value is not None:
            out.append(Parameter(name, value=value))

    add("bags", [str(Path(b)) for b in args.bags] or None)
    add("clock", False if args.no_clock else None)
    for name in ("rate", "loop", "start_offset", "topics", "exclude_topics", "trials", "clock_hz",
                 "max_gap", "delay", "max_lag", "wait_for_subscribers", "wait_topic",
                 "wait_timeout"):  # fmt: skip
        add(name, getattr(args, name))
    return out


def main(argv: list[str] | None = None) -> None:
    """Entry point: parse flags, play, exit (2 on bad input)."""
    argv = list(sys.argv if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(argv)[1:])

    def stop(node: ReplayNode) -> None:
        node.stop_requested = True

    def play(node: ReplayNode) -> None:
        try:
            node.run()
        except ReplayStoppedError:
            node.get_logger().info("replay stopped")

    run_node(NODE_NAME, lambda: ReplayNode(overrides_from_args(args)), argv, work=play,
             on_stop=stop, usage_errors=(ValueError, TimeoutError))  # fmt: skip


if __name__ == "__main__":
    main()
