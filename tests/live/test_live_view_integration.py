"""live_view + viz_publisher in the whole graph, read by the reference npm Foxglove client.

The client is `@foxglove/ws-protocol` 0.8.0 (`tests/live/js/client.mjs`, installed by
tools/setup.sh with `npm ci`), decoding CDR with `@foxglove/rosmsg2-serialization` from the schema
the server advertised. What it received is compared with the trial bags the recorder wrote.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Graph, free_port, share, wait_until

JS_DIR = Path(__file__).resolve().parent / "js"
LAB_NODES = [
    ("tensegrity_sim", "sim_lab"),
    ("tensegrity_driver", "motor_driver"),
    ("mocap_bridge", "qtm_bridge"),
    ("tensegrity_qd", "behavior_descriptor"),
    ("tensegrity_qd", "trial_recorder"),
    ("tensegrity_live", "viz_publisher"),
]
WATCHED = ["/mocap/rigid_bodies", "/qd/trial", "/viz/markers", "/viz/archive_image"]


def node_binary() -> str:
    """The Node.js binary; a missing one is a test failure (not a skip)."""
    node = shutil.which("node")
    if node is None:
        pytest.fail("node (Node 20) is not on PATH: the live-view tests need it (Debian: nodejs)")
    if not (JS_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        pytest.fail(f"npm packages missing in {JS_DIR}: run tools/setup.sh (it runs npm ci there)")
    return node


class JsClient:
    """The reference client as a child process writing JSON lines."""

    def __init__(self, url: str, topics: list[str], out: Path, abuse: bool = False) -> None:
        argv = [node_binary(), str(JS_DIR / "client.mjs"), "--url", url,
                "--topics", ",".join(topics), "--out", str(out)]  # fmt: skip
        if abuse:
            argv.append("--abuse")
        self.out = out
        self.stderr = out.with_suffix(".stderr")
        self._err = self.stderr.open("wb")
        self.process = subprocess.Popen(
            argv, cwd=JS_DIR, stdout=self._err, stderr=subprocess.STDOUT
        )

    def events(self) -> list[dict[str, Any]]:
        if not self.out.exists():
            return []
        lines = self.out.read_text().splitlines()
        out = []
        for line in lines:
            try:
                out.append(json.loads(line))
            except ValueError:  # a line being written
                continue
        return out

    def subscribed(self) -> set[str]:
        return {e["topic"] for e in self.events() if e["event"] == "subscribed"}

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._err.close()


@pytest.fixture
def clients() -> Iterator[list[JsClient]]:
    started: list[JsClient] = []
    try:
        yield started
    finally:
        for c in started:
            c.stop()


def number(value: Any) -> float:
    """A JSON number from the client; non-finite ones arrive as strings."""
    return float(value)


def write_params(tmp_path: Path, results: Path, live_port: int) -> Path:
    port = free_port()
    overrides = {
        # Real time: the live view subscribes to /qd/trial only once a client asks for it after
        # the planner appeared; at 4x the sped-up graph (50 Hz stream, /clock paced in wall time,
        # bookkeeping inside the cooldown) published all four records within ~4 s of the planner
        # starting, and 1 run in 5 the subscription matched after the last one (no record seen).
        "sim_lab": {"ros__parameters": {
            "real_time_factor": 1.0, "qtm_port": port, "dbus_socket": str(tmp_path / "bus"),
            "seed": 5}},
        "qtm_bridge": {"ros__parameters": {"port": port}},
        "live_view": {"ros__parameters": {"port": live_port}},
        # every marker array in the bags (the default caps them at 2 Hz): this test matches the
        # client's arrays with the recorded ones one by one
        "trial_recorder": {"ros__parameters": {"max_rates": ["/viz/markers:1000"]}},
        "map_elites": {"ros__parameters": {
            "protocol": "paper", "n_shared": 2, "n_arm": 1, "duration": 3.0, "cooldown": 0.5,
            "threshold": 100, "seed": 2, "results_dir": str(results), "experiment_id": "live"}},
    }  # fmt: skip
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(overrides))
    return path


@pytest.mark.integration
@pytest.mark.slow
def test_npm_client_sees_what_the_bags_recorded(
    graph: Graph, tmp_path: Path, clients: list[JsClient]
) -> None:
    from tensegrity_live.msgdefs import DefinitionCache
    from tensegrity_qd.io.bag_io import iter_with_mcap, read_trial_bag

    node_binary()
    results = tmp_path / "results"
    live_port = free_port()
    params = write_params(tmp_path, results, live_port)
    base = share("tensegrity_bringup", "config", "sim_lab.yaml")
    ros_args = ["--ros-args", "--params-file", str(base), "--params-file", str(params)]
    for package, executable in LAB_NODES:
        env = (
            {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={tmp_path / 'bus'}"}
            if executable == "motor_driver"
            else None
        )
        graph.start(package, executable, args=ros_args, env=env)
    live = graph.start("tensegrity_live", "live_view", args=ros_args)
    url = f"ws://127.0.0.1:{live_port}"
    assert live.wait_for_log(f"live view: {url}", timeout=60), live.log()

    client = JsClient(url, WATCHED, tmp_path / "client.jsonl", abuse=True)
    clients.append(client)
    assert wait_until(lambda: {"/mocap/rigid_bodies", "/viz/markers"} <= client.subscribed(), 90), (
        client.events()[:20],
        client.stderr.read_text(),
    )
    planner = graph.start("tensegrity_qd", "map_elites", args=ros_args)
    assert wait_until(lambda: not planner.alive(), timeout=420), "experiment did not finish"
    assert planner.process.returncode == 0, planner.log()[-3000:]
    time.sleep(2.0)  # the last records and markers reach the client
    assert live.alive(), live.log()
    client.stop()
    events = client.events()

    # --- protocol: advertised schemas are the complete ros2msg definitions; nothing failed
    assert not [e for e in events if e["event"] in ("schema_error", "decode_error", "error")]
    adverts = {e["topic"]: e for e in events if e["event"] == "advertise"}
    cache = DefinitionCache()
    for topic, msgtype in [("/qd/trial", "tensegrity_msgs/msg/TrialRecord"),
                           ("/mocap/rigid_bodies", "tensegrity_msgs/msg/RigidBodyArray"),
                           ("/viz/markers", "visualization_msgs/msg/MarkerArray")]:  # fmt: skip
        ad = adverts[topic]
        assert (ad["encoding"], ad["schemaEncoding"], ad["schemaName"]) == (
            "cdr",
            "ros2msg",
            msgtype,
        )
        assert ad["schema"] == cache.get(msgtype)
    assert "/parameter_events" not in adverts
    # Advertised once and kept while its publisher lives; again only right after the server
    # refused the client's subscription to that advert (the foxglove-sdk advertise race, see
    # live_view_node): live_view then advertises the topic anew and the client subscribes again.
    refused = {
        int(e["message"].rsplit(": ", 1)[1])
        for e in events
        if e["event"] == "status" and e["message"].startswith("Unknown channel ID: ")
    }
    for topic in WATCHED:
        ads = [e["id"] for e in events if e["event"] == "advertise" and e["topic"] == topic]
        assert ads and all(i in refused for i in ads[:-1]) and ads[-1] not in refused, (
            topic,
            ads,
            refused,
        )

    messages: dict[str, list[dict[str, Any]]] = {t: [] for t in WATCHED}
    for e in events:
        if e["event"] == "message":
            messages[e["topic"]].append(e)

    # --- /qd/trial: every record, equal to the record in that trial's bag
    exp_dir = results / "live"
    records = json.loads((exp_dir / "checkpoint.json").read_text())["records"]
    got = {int(m["message"]["trial_id"]): m["message"] for m in messages["/qd/trial"]}
    assert sorted(got) == [int(r["trial_id"]) for r in records]
    for trial_id, msg in got.items():
        bag = read_trial_bag(exp_dir / "bags" / f"trial_{trial_id:05d}")
        rec = bag.trial_record
        assert rec is not None
        assert msg["parameters"] == [int(p) for p in rec["parameters"]]
        for key in ("dx", "dy", "dpsi", "tracking_quality"):
            assert number(msg["behavior"][key]) == rec["behavior"][key], (trial_id, key)
        assert int(msg["status"]) == int(rec["status"]) and msg["arm"] == rec["arm"]
        fit = number(msg["fitness"])
        assert (math.isnan(fit) and math.isnan(rec["fitness"])) or fit == rec["fitness"]

    # --- /mocap/rigid_bodies: sampled frames equal the bag's frames with the same number
    bag_frames: dict[int, Any] = {}
    bag_markers: dict[tuple[int, int], Any] = {}
    frames_by_stamp: dict[tuple[int, int], Any] = {}
    for path in sorted((exp_dir / "bags").iterdir()):
        for topic, _, decoded in iter_with_mcap(path, ["/mocap/rigid_bodies", "/viz/markers"]):
            stamp = decoded.header.stamp if topic == "/mocap/rigid_bodies" else None
            if topic == "/mocap/rigid_bodies":
                bag_frames[int(decoded.frame_number)] = decoded
                frames_by_stamp[(stamp.sec, stamp.nanosec)] = decoded
            elif decoded.markers:
                s = decoded.markers[-1].header.stamp
                bag_markers[(s.sec, s.nanosec)] = decoded
    matched = 0
    for m in messages["/mocap/rigid_bodies"]:
        frame = bag_frames.get(int(m["message"]["frame_number"]))
        if frame is None:
            continue  # between two bags
        matched += 1
        assert [b["name"] for b in m["message"]["bodies"]] == [b.name for b in frame.bodies]
        for got_body, bag_body in zip(m["message"]["bodies"], frame.bodies, strict=True):
            gp, bp = got_body["pose"]["position"], bag_body.pose.position
            go, bo = got_body["pose"]["orientation"], bag_body.pose.orientation
            assert (number(gp["x"]), number(gp["y"]), number(gp["z"])) == (bp.x, bp.y, bp.z)
            assert (number(go["x"]), number(go["y"]), number(go["z"]), number(go["w"])) == (
                bo.x,
                bo.y,
                bo.z,
                bo.w,
            )
    assert matched >= 20, f"only {matched} of {len(messages['/mocap/rigid_bodies'])} frames in bags"
    # decimated for viewing: the 300 Hz stream arrives at about the 30 Hz cap. Averaged over the
    # whole run: on a busy machine the client's receive times come in bursts, the server's
    # sampling does not catch up (a late timer fires once).
    stamps_ms = sorted(int(m["t"]) for m in messages["/mocap/rigid_bodies"])
    rate = (len(stamps_ms) - 1) / max((stamps_ms[-1] - stamps_ms[0]) / 1000.0, 1e-9)
    assert rate <= 33.0, f"mocap reached the client at {rate:.1f} Hz on average (cap 30 Hz)"

    # --- /viz/markers: same as recorded; the strut cylinders sit at the mocap poses
    marker_matches = 0
    for m in messages["/viz/markers"]:
        struts = [k for k in m["message"]["markers"] if k["ns"] == "struts"]
        if not struts:
            continue
        stamp = struts[0]["header"]["stamp"]
        key = (int(stamp["sec"]), int(stamp["nanosec"]))
        frame = frames_by_stamp.get(key)
        recorded = bag_markers.get(key)
        if frame is None or recorded is None:
            continue
        marker_matches += 1
        rec_struts = [k for k in recorded.markers if k.ns == "struts"]
        assert len(rec_struts) == len(struts)
        for k, r in zip(struts, rec_struts, strict=True):
            body = frame.bodies[int(k["id"])]
            p = k["pose"]["position"]
            assert (number(p["x"]), number(p["y"]), number(p["z"])) == (
                body.pose.position.x,
                body.pose.position.y,
                body.pose.position.z,
            )
            assert (r.pose.position.x, r.type, r.scale.z) == (
                number(p["x"]),
                int(k["type"]),
                number(k["scale"]["z"]),
            )
    assert marker_matches >= 5, f"only {marker_matches} marker arrays matched a recorded frame"
    assert any(
        k["ns"] == "trail" for m in messages["/viz/markers"] for k in m["message"]["markers"]
    )

    # --- /viz/archive_image: a PNG
    from io import BytesIO

    from PIL import Image

    assert messages["/viz/archive_image"]
    last = messages["/viz/archive_image"][-1]["message"]
    assert last["format"] == "png"
    assert Image.open(BytesIO(bytes(last["data"]))).format == "PNG"

    # --- garbage and a killed client did not stop the stream
    abuse = [e for e in events if e["event"] == "abuse_done"]
    assert abuse, "the abuse sequence did not run"
    assert [e for e in events if e["event"] == "status"], (
        "the server answered no garbage with a status"
    )
    after = [m for m in messages["/mocap/rigid_bodies"] if int(m["t"]) > abuse[0]["t"] + 1000]
    assert len(after) >= 20, "the stream stopped after garbage / a killed client"


@pytest.mark.integration
def test_port_in_use_on_demand_subscription_and_unresolvable_type(
    graph: Graph, rclpy_context: Any, tmp_path: Path, clients: list[JsClient]
) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from tensegrity_msgs.action import DriveMotors

    node_binary()
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen()
    port = int(blocker.getsockname()[1])
    live = graph.start("tensegrity_live", "live_view", parameters={
        "port": port, "retry_period": 1.0, "discovery_period": 0.5})  # fmt: skip
    try:
        assert live.wait_for_log(f"cannot serve on 127.0.0.1:{port}", timeout=30), live.log()
        assert f"port {port}" in live.log()
        time.sleep(1.5)
        assert live.alive(), "a busy port must not kill the view"
    finally:
        blocker.close()
    assert live.wait_for_log(f"live view: ws://127.0.0.1:{port}", timeout=30), live.log()

    node = rclpy.create_node("live_probe", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        pub = node.create_publisher(String, "/chatter", 10)
        weird = node.create_publisher(DriveMotors.Impl.FeedbackMessage, "/weird_feedback", 10)
        count = [0]

        def tick() -> None:
            count[0] += 1
            pub.publish(String(data=f"hello {count[0]}"))
            weird.publish(DriveMotors.Impl.FeedbackMessage())

        node.create_timer(0.05, tick)

        def spin_until(pred: Any, timeout: float) -> bool:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
                if pred():
                    return True
            return False

        def live_subscribed() -> bool:
            return any(
                i.node_name.startswith("live_view")
                for i in node.get_subscriptions_info_by_topic("/chatter")
            )

        assert spin_until(lambda: "cannot be resolved" in live.log(), 20), live.log()
        spin_until(lambda: False, 2.0)  # several discovery rounds
        assert not live_subscribed(), "live_view subscribed with no client"
        client = JsClient(
            f"ws://127.0.0.1:{port}", ["/chatter", "/weird_feedback"], tmp_path / "c.jsonl"
        )
        clients.append(client)
        assert spin_until(live_subscribed, 30), client.events()[:10]
        assert spin_until(lambda: sum(e["event"] == "message" for e in client.events()) >= 10, 30)
        got = [e["message"]["data"] for e in client.events() if e["event"] == "message"]
        assert all(g.startswith("hello ") for g in got)
        client.stop()
        assert spin_until(lambda: not live_subscribed(), 30), "live_view kept its subscription"
        assert live.log().count("/weird_feedback: type") == 1, "an unresolvable type is logged once"
        advertised = {e["topic"] for e in client.events() if e["event"] == "advertise"}
        assert "/chatter" in advertised and "/weird_feedback" not in advertised
        assert live.alive()
    finally:
        executor.shutdown()
        node.destroy_node()
    assert live.stop() == 0, live.log()


@pytest.mark.integration
def test_every_new_topic_reaches_a_client_that_subscribes_at_once(
    graph: Graph, rclpy_context: Any, tmp_path: Path
) -> None:
    """60 topics appear while a raw client subscribes to each the moment it is advertised.

    The SDK's advertise race (live_view_node) refuses such a subscription now and then
    ("Unknown channel ID"); live_view must advertise that topic again so that every one of them
    reaches the client.
    """
    import sys

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    port = free_port()
    live = graph.start("tensegrity_live", "live_view", parameters={
        "port": port, "discovery_period": 0.3, "allow_topics": ["/race/*", "/rosout"]})  # fmt: skip
    url = f"ws://127.0.0.1:{port}"
    assert live.wait_for_log(f"live view: {url}", timeout=60), live.log()
    out = tmp_path / "raw.json"
    raw_client = Path(__file__).resolve().parent / "raw_client.py"
    client = subprocess.Popen([sys.executable, str(raw_client), url, str(out), "40"])
    node = rclpy.create_node("race_publisher", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    topics = [f"/race/t{k:02d}" for k in range(60)]
    pubs: list[Any] = []
    try:
        deadline = time.monotonic() + 30
        while "client subscribed to /rosout" not in live.log() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert "client subscribed to /rosout" in live.log(), live.log()

        def grow() -> None:
            if len(pubs) < len(topics):
                pubs.append(node.create_publisher(String, topics[len(pubs)], 10))

        def publish() -> None:
            for pub in pubs:
                pub.publish(String(data="x"))

        node.create_timer(0.05, grow)
        node.create_timer(0.5, publish)
        while client.poll() is None:
            executor.spin_once(timeout_sec=0.05)
    finally:
        if client.poll() is None:
            client.kill()
        client.wait()
        executor.shutdown()
        node.destroy_node()
    assert client.returncode == 0
    seen = json.loads(out.read_text())
    refused = [s for s in seen["statuses"] if s.startswith("Unknown channel ID")]
    heals = live.log().count("advertising the topic again")
    print(f"{len(refused)} subscriptions refused by the server, {heals} topics re-advertised")
    missing = [t for t in topics if seen["counts"].get(t, 0) == 0]
    assert missing == [], (missing, refused, {t: seen["adverts"].get(t) for t in missing})
    assert heals == len(refused), (refused, heals)
    assert live.alive(), live.log()
