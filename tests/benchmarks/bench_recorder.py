"""Benchmark of trial_recorder: write throughput, recording rate, and bag size per trial.

Run ``python tests/benchmarks/bench_recorder.py`` (needs the workspace built and
``install/setup.bash`` sourced for the end-to-end parts) or ``--quick`` (< 60 s, without
figure 3). Prints:

1. ROS-free: TrialBagWriter.write of a 3-body RigidBodyArray (raw CDR) in messages/s.
2. End to end: trial_recorder as its own process; this process publishes RigidBodyArray at a
   target rate for a few seconds with sensor-data QoS; the bag's count versus published and the
   recorder's CPU use (utime+stime from /proc) during the trial.
3. Bag size per 10 s trial at 300 Hz (``--bag-size``; ``--source-bag DIR`` names a trial bag
   recorded at full rate, else one is recorded first through the whole graph in real time with
   the before rate caps, about a minute): (a) ROS-free, the source's messages rewritten under each
   chunk setting, a chunk closed every chunk period of log time as the recorder does in real
   time: MB per trial and writer CPU s; the per-topic breakdown (messages, raw kB, kB the topic
   adds to the bag); (b) end to end, side by side in one run: the source trial replayed in real
   time (raw CDR, its own pacing) into a fresh trial_recorder per setting, before (zstd level 3,
   a chunk every 0.5 s: what the recorder wrote until its watchdog honoured chunk_period, ground
   truth at 10 Hz) and after (the defaults): bag MB, messages published / recorded, recorder CPU
   s per trial.
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from tensegrity_bringup.graph import dds_environment

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tensegrity_qd"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tensegrity_qd.io import bag_io

RBA = "tensegrity_msgs/msg/RigidBodyArray"


def bench_writer(n: int, **options: Any) -> float:
    """Messages/s of TrialBagWriter.write and close (raw CDR in memory, to a tmp dir)."""
    from recorder.bagmaker import rigid_body_array  # type: ignore[import-not-found]

    store = bag_io.typestore()
    raw = store.serialize_cdr(rigid_body_array(store, 1.0, 0), RBA)
    with tempfile.TemporaryDirectory() as tmp:
        meta = {"experiment_id": "b", "trial_id": "0"}
        w = bag_io.TrialBagWriter(Path(tmp) / "b", meta, store, **options)
        w.add_topic("/mocap/rigid_bodies", RBA)
        t0 = time.perf_counter()
        for i in range(n):
            w.write("/mocap/rigid_bodies", i, raw)
        w.close(0)
        elapsed = time.perf_counter() - t0
    return n / elapsed


def stop_recorder(proc: subprocess.Popen[Any]) -> None:
    """SIGTERM the recorder process, SIGKILL it if it has not exited within 10 s."""
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_end_to_end(
    rates: list[float], seconds: float, params: dict[str, Any] | None = None
) -> list[tuple[float, float, int, int, float]]:
    """(target Hz, achieved publish Hz, published, recorded, recorder CPU %) per rate."""
    import rclpy
    from ament_index_python.packages import get_package_prefix
    from rclpy.qos import qos_profile_sensor_data

    from tensegrity_msgs.msg import RigidBody, RigidBodyArray
    from tensegrity_msgs.srv import RecordTrial

    exe = Path(get_package_prefix("tensegrity_qd")) / "lib" / "tensegrity_qd" / "trial_recorder"
    env = dds_environment(os.environ)  # 127.0.0.1 only
    os.environ.update(env)
    argv = [str(exe), "--ros-args", "-p", "planner_node:=''"]
    for key, value in (params or {}).items():
        argv += ["-p", f"{key}:={ros_value(value)}"]
    proc = subprocess.Popen(
        argv,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    results = []
    rclpy.init()
    node = rclpy.create_node("bench_recorder_feeder")
    try:
        pub = node.create_publisher(RigidBodyArray, "/mocap/rigid_bodies", qos_profile_sensor_data)
        cli = node.create_client(RecordTrial, "/recorder/trial")
        if not cli.wait_for_service(timeout_sec=20.0):
            raise RuntimeError("trial_recorder did not come up")
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)

        def call(req: RecordTrial.Request) -> RecordTrial.Response:
            future = cli.call_async(req)
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
            return future.result()

        msg = RigidBodyArray()
        msg.bodies = [RigidBody(name=f"strut_{i + 1}", tracked=True) for i in range(3)]
        with tempfile.TemporaryDirectory() as tmp:
            for k, rate in enumerate(rates):
                path = Path(tmp) / f"rate_{k}"
                assert call(
                    RecordTrial.Request(
                        command=0, experiment_id="bench", trial_id=k, bag_path=str(path)
                    )
                ).success
                cpu0, t0 = _cpu_seconds(proc.pid), time.monotonic()
                n = int(rate * seconds)
                period, t_next = 1.0 / rate, time.monotonic()
                for i in range(n):
                    msg.frame_number = i
                    pub.publish(msg)
                    t_next += period
                    delay = t_next - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                pub_elapsed = time.monotonic() - t0
                time.sleep(0.5)
                cpu = (_cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - t0)
                resp = call(RecordTrial.Request(command=1, experiment_id="bench", trial_id=k))
                results.append((rate, n / pub_elapsed, n, int(resp.messages), 100.0 * cpu))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop_recorder(proc)
    return results


# ------------------------------------------------------------------ 3. bag size per trial

# The recorder's rate caps before: derived /viz/* only (ground truth at its published 10 Hz).
OLD_MAX_RATES = ["/viz/markers:2", "/viz/struts:2", "/viz/archive_image:0.2"]
BEFORE = (
    "before: zstd 3, 0.5 s chunks",
    {"compression_level": 3, "chunk_period": 0.5, "group_by_topic": False,
     "max_rates": OLD_MAX_RATES},
)  # fmt: skip
AFTER = (
    f"after: zstd {bag_io.DEFAULT_COMPRESSION_LEVEL}, {bag_io.DEFAULT_CHUNK_PERIOD:g} s, grouped",
    {},
)
OFFLINE_SETTINGS = [
    BEFORE,
    ("zstd 3, 2 s chunks", {"compression_level": 3, "chunk_period": 2.0}),
    ("zstd 16, 1 s chunks", {"compression_level": 16, "chunk_period": 1.0}),
    ("zstd 19, 2 s chunks", {"compression_level": 19, "chunk_period": 2.0}),
    ("zstd 16, 5 s chunks", {"compression_level": 16, "chunk_period": 5.0}),
    ("zstd 16, 2 s chunks, not grouped", {"compression_level": 16, "group_by_topic": False}),
    ("after, ground truth at 10 Hz", {"max_rates": OLD_MAX_RATES}),
    ("no compression, 2 s chunks", {"compression": "none", "chunk_period": 2.0}),
    AFTER,
]
Message = tuple[str, str, int, bytes]  # topic, msgtype, log time ns, raw CDR


def ros_list(items: list[str]) -> str:
    """A string array as a `-p name:=value` value (quoted: the items hold ':')."""
    return "[" + ",".join(f"'{item}'" for item in items) + "]"


def ros_value(value: Any) -> str:
    """A parameter value as `-p name:=value` text."""
    if isinstance(value, bool):
        return str(value).lower()
    return ros_list(value) if isinstance(value, list) else str(value)


def record_source_trial(folder: Path) -> Path:
    """A 10 s trial at full rate (300 Hz, real time) through the whole graph; its bag.

    Recorded with the `before` rate caps (ground truth at its 10 Hz), so the before rows replay
    everything the old recorder kept; the after rows cap it as the recorder now does.
    """
    from tensegrity_bringup.demo import free_port, mocap_stream_rate
    from tensegrity_bringup.graph import reserve_domain_id

    qtm, view = free_port(), free_port()
    overrides = {
        "sim_lab.real_time_factor": "1.0", "sim_lab.qtm_port": str(qtm),
        "qtm_bridge.port": str(qtm), "qtm_bridge.stream_rate": mocap_stream_rate(1.0, 1),
        "live_view.port": str(view), "map_elites.protocol": "random",
        "map_elites.n_shared": "1", "map_elites.n_arm": "1", "map_elites.duration": "10.0",
        "map_elites.results_dir": str(folder), "map_elites.experiment_id": "source",
        "trial_recorder.max_rates": ros_list(OLD_MAX_RATES),
    }  # fmt: skip
    cmd = [sys.executable, "-m", "tensegrity_bringup.graph", "--log-dir", str(folder / "logs")]
    for key, value in overrides.items():
        cmd += ["-p", f"{key}:={value}"]
    print("recording a source trial (2 trials of 10 s in real time through the graph)", flush=True)
    with reserve_domain_id() as domain:
        env = dict(dds_environment(os.environ), ROS_DOMAIN_ID=str(domain))
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, timeout=600)
    bags = sorted((folder / "source" / "bags").glob("trial_*"))
    ok = [b for b in bags if not bag_io.read_trial_bag(b).aborted]
    if not ok:
        raise RuntimeError(f"the graph recorded no complete trial bag under {folder}")
    return ok[-1]


def source_messages(bag: Path) -> tuple[bag_io.TrialBag, list[Message]]:
    """The trial bag and its messages (log-time order)."""
    trial = bag_io.read_trial_bag(bag)
    return trial, list(trial.raw_messages())


def rewrite(
    messages: list[Message], folder: Path, options: dict[str, Any], skip: str = ""
) -> tuple[int, float]:
    """(bag bytes, writer CPU s): `messages` written with `options`, one chunk per period."""
    from tensegrity_qd.nodes.recorder import DEFAULT_MAX_RATES, parse_max_rates

    options = dict(options)
    period_ns = round(float(options.pop("chunk_period", bag_io.DEFAULT_CHUNK_PERIOD)) * 1e9)
    topics = {m[0] for m in messages}
    caps = [c for c in options.pop("max_rates", DEFAULT_MAX_RATES) if c.rpartition(":")[0] in topics]
    gaps = parse_max_rates(caps, topics)
    last_written: dict[str, int] = {}
    store = bag_io.typestore()
    path = Path(tempfile.mkdtemp(dir=folder)) / "bag"
    t0 = time.process_time()
    # the period is applied on log time below (a real-time recorder's wall clock)
    writer = bag_io.TrialBagWriter(path, {"trial_id": "0"}, store, chunk_period=1e9, **options)
    chunk_start = None
    for topic, msgtype, log_time, raw in messages:
        if topic == skip:
            continue
        gap, last = gaps.get(topic, 0), last_written.get(topic)
        if gap and last is not None and 0 <= log_time - last < gap:
            continue  # rate-capped, as the recorder does
        last_written[topic] = log_time
        if not writer.has_topic(topic):
            writer.add_topic(topic, msgtype)
        if chunk_start is None:
            chunk_start = log_time
        elif log_time - chunk_start >= period_ns:
            writer.flush()
            chunk_start = log_time
        writer.write(topic, log_time, raw)
    writer.close(0)
    cpu = time.process_time() - t0
    return bag_io.mcap_file(path).stat().st_size, cpu


def bench_bag_size_offline(messages: list[Message], folder: Path) -> None:
    """Print MB per trial per setting and the per-topic breakdown at the defaults."""
    print(f"{'setting (ROS-free rewrite)':34} {'MB/trial':>9} {'writer CPU s':>12}")
    print("  (after 'before': grouped by topic and ground truth at 2 Hz unless it says not)")
    for label, options in OFFLINE_SETTINGS:
        size, cpu = rewrite(messages, folder, options)
        print(f"{label:34} {size / 1e6:>9.3f} {cpu:>12.2f}")
    full, _ = rewrite(messages, folder, AFTER[1])
    before_full, _ = rewrite(messages, folder, BEFORE[1])
    print(
        f"{'topic':28} {'msgs':>6} {'raw kB':>8} {'adds kB before':>14} {'adds kB after':>13}"
    )
    topics = sorted({m[0] for m in messages})
    rows = []
    for topic in topics:
        mine = [m for m in messages if m[0] == topic]
        before = before_full - rewrite(messages, folder, BEFORE[1], skip=topic)[0]
        after = full - rewrite(messages, folder, AFTER[1], skip=topic)[0]
        rows.append((after, topic, len(mine), sum(len(m[3]) for m in mine), before))
    for after, topic, n, raw, before in sorted(rows, reverse=True):
        print(f"{topic:28} {n:>6d} {raw / 1e3:>8.1f} {before / 1e3:>14.1f} {after / 1e3:>13.1f}")
    print(f"{'(whole bag)':28} {len(messages):>6d} {'':>8} {before_full / 1e3:>14.1f} "
          f"{full / 1e3:>13.1f}")  # fmt: skip


def replay_into_recorder(
    trial: bag_io.TrialBag, messages: list[Message], options: dict[str, Any], folder: Path, k: int
) -> tuple[int, int, int, float, dict[str, int]]:
    """(bag bytes, published, recorded, recorder CPU s, {topic: not recorded}): a live replay."""
    import rclpy
    from ament_index_python.packages import get_package_prefix
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from tensegrity_msgs.srv import RecordTrial

    exe = Path(get_package_prefix("tensegrity_qd")) / "lib" / "tensegrity_qd" / "trial_recorder"
    params = [f"{k}:={ros_value(v)}" for k, v in options.items()]
    argv = [str(exe), "--ros-args", "-p", "planner_node:=''"]
    for param in params:
        argv += ["-p", param]
    proc = subprocess.Popen(argv, env=os.environ.copy(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f"bench_recorder_replay_{k}", context=context)
    executor = MultiThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        pubs: dict[str, Any] = {}
        for topic, msgtype, _, _ in messages:
            if topic not in pubs:
                pkg, _, name = msgtype.split("/")
                cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
                pubs[topic] = node.create_publisher(cls, topic, qos)
        cli = node.create_client(RecordTrial, "/recorder/trial")
        if not cli.wait_for_service(timeout_sec=30.0):
            raise RuntimeError("trial_recorder did not come up")
        deadline = time.monotonic() + 20.0
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            if time.monotonic() > deadline:
                raise RuntimeError("the recorder did not subscribe to every replayed topic")
            time.sleep(0.05)
        path = folder / f"replay_{k}"
        ids = {"experiment_id": trial.experiment_id, "trial_id": trial.trial_id}
        cpu0 = _cpu_seconds(proc.pid)
        opened = cli.call_async(RecordTrial.Request(command=0, bag_path=str(path), **ids))
        while not (path / "metadata.yaml").is_file():  # the bag is open: replay from now
            if time.monotonic() > deadline + 10.0:
                raise RuntimeError("OPEN did not create the bag")
            time.sleep(0.01)
        time.sleep(0.2)  # OPEN has set the trial up (the bag exists a moment before)
        t0, first = time.monotonic(), messages[0][2]
        for topic, _, log_time, raw in messages:
            delay = t0 + (log_time - first) * 1e-9 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pubs[topic].publish(raw)
        while not opened.done():
            time.sleep(0.01)
        answer = opened.result()
        if answer is None or not answer.success:
            raise RuntimeError(f"OPEN failed: {answer}")
        time.sleep(0.2)  # the last messages reach the recorder before the CLOSE does
        closed = cli.call_async(RecordTrial.Request(command=1, **ids))
        while not closed.done():
            time.sleep(0.01)
        cpu = _cpu_seconds(proc.pid) - cpu0
        response = closed.result()
        assert response is not None and response.success, response
        size = bag_io.mcap_file(path).stat().st_size
        counts = bag_io.read_with_mcap(path)  # the independent reader reads it whole
        assert counts == bag_io.read_trial_bag(path).topics
        sent: dict[str, int] = {}
        for topic, _, _, _ in messages:
            sent[topic] = sent.get(topic, 0) + 1
        short = {t: n - counts.get(t, 0) for t, n in sent.items() if counts.get(t, 0) != n}
        return size, len(messages), int(response.messages), cpu, short
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        stop_recorder(proc)


def bench_bag_size_end_to_end(
    trial: bag_io.TrialBag, messages: list[Message], folder: Path
) -> None:
    """Print bag MB, counts and recorder CPU per trial, before and after, replayed live."""
    from tensegrity_bringup.graph import reserve_domain_id

    with reserve_domain_id() as domain:
        os.environ.update(dds_environment(os.environ), ROS_DOMAIN_ID=str(domain))  # 127.0.0.1
        _replay_rows(trial, messages, folder)


def _replay_rows(trial: bag_io.TrialBag, messages: list[Message], folder: Path) -> None:
    span = (messages[-1][2] - messages[0][2]) * 1e-9
    print(f"end to end: the trial replayed in real time ({len(messages)} messages, {span:.1f} s) "
          "into trial_recorder:")  # fmt: skip
    print(f"{'setting':34} {'MB/trial':>9} {'published':>9} {'recorded':>9} {'rec CPU s':>9}")
    for k, (label, options) in enumerate([BEFORE, AFTER]):
        size, n_pub, n_rec, cpu, short = replay_into_recorder(trial, messages, options, folder, k)
        print(f"{label:34} {size / 1e6:>9.3f} {n_pub:>9d} {n_rec:>9d} {cpu:>9.2f}  "
              f"not recorded: {short or 'none'}", flush=True)  # fmt: skip


def bench_bag_size(source: Path | None) -> None:
    """Figure 3: bag size per 10 s trial at 300 Hz, before / after."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bag = source if source is not None else record_source_trial(folder / "source")
        trial, messages = source_messages(bag)
        frames = trial.topics.get(bag_io.RIGID_BODIES_TOPIC, 0)
        rate = frames / max(trial.duration_s, 1e-9)
        size = bag_io.mcap_file(bag).stat().st_size
        print(f"source trial bag {bag}: {frames} mocap frames ({rate:.0f} Hz over "
              f"{trial.duration_s:.1f} s), {size / 1e6:.3f} MB as recorded")  # fmt: skip
        bench_bag_size_offline(messages, folder)
        bench_bag_size_end_to_end(trial, messages, folder)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small run (< 60 s)")
    parser.add_argument("--no-ros", action="store_true", help="only the ROS-free writer figure")
    parser.add_argument("--bag-size", action="store_true",
                        help="only figure 3: bag MB per 10 s trial at 300 Hz, before / after")  # fmt: skip
    parser.add_argument("--source-bag", type=Path, default=None,
                        help="a trial bag recorded at 300 Hz for figure 3 (else one is recorded)")  # fmt: skip
    args = parser.parse_args()
    if args.bag_size or args.source_bag is not None:
        bench_bag_size(args.source_bag)
        return
    n = 20_000 if args.quick else 100_000
    print("TrialBagWriter.write + close (3-body RigidBodyArray, raw CDR):")
    for label, options in (BEFORE, AFTER):
        writer_options = {k: v for k, v in options.items() if k != "max_rates"}
        print(f"  {label:34} {bench_writer(n, **writer_options):>9,.0f} msg/s")
    if args.no_ros:
        return
    rates = [300.0, 1000.0, 3000.0] if args.quick else [300.0, 1000.0, 3000.0, 5000.0]
    seconds = 3.0 if args.quick else 6.0
    print("end to end (recorder process, sensor-data QoS publisher in this process):")
    print(
        f"{'setting':34} {'target Hz':>10} {'pub Hz':>9} {'published':>10} {'recorded':>9} "
        f"{'lost %':>7} {'rec CPU %':>9}"
    )
    from tensegrity_bringup.graph import reserve_domain_id

    with reserve_domain_id() as domain:  # a domain no other graph or test on this machine holds
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        rows = [(label, row) for label, options in (BEFORE, AFTER)
                for row in bench_end_to_end(rates, seconds, options)]  # fmt: skip
    for label, (rate, achieved, n_pub, n_rec, cpu) in sorted(rows, key=lambda r: r[1][0]):
        lost = 100.0 * (n_pub - n_rec) / n_pub
        print(f"{label:34} {rate:>10.0f} {achieved:>9.0f} {n_pub:>10d} {n_rec:>9d} {lost:>7.2f} "
              f"{cpu:>9.1f}")  # fmt: skip
    if not args.quick:
        bench_bag_size(None)


if __name__ == "__main__":
    main()
