"""Benchmark of trial_recorder: raw bag-write throughput and end-to-end recording rate.

Run ``python tests/benchmarks/bench_recorder.py`` (needs the workspace built and
``install/setup.bash`` sourced for the end-to-end part) or ``--quick`` (< 60 s). Prints:

1. ROS-free: TrialBagWriter.write of a 3-body RigidBodyArray (raw CDR) in messages/s.
2. End to end: trial_recorder as its own process; this process publishes RigidBodyArray at a
   target rate for a few seconds with sensor-data QoS; the bag's count versus published and the
   recorder's CPU use (utime+stime from /proc) during the trial.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tensegrity_bringup.graph import dds_environment

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tensegrity_qd"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tensegrity_qd.io import bag_io

RBA = "tensegrity_msgs/msg/RigidBodyArray"


def bench_writer(n: int) -> float:
    """Messages/s of TrialBagWriter.write (raw CDR in memory, to a tmp dir)."""
    from recorder.bagmaker import rigid_body_array  # type: ignore[import-not-found]

    store = bag_io.typestore()
    raw = store.serialize_cdr(rigid_body_array(store, 1.0, 0), RBA)
    with tempfile.TemporaryDirectory() as tmp:
        w = bag_io.TrialBagWriter(Path(tmp) / "b", {"experiment_id": "b", "trial_id": "0"}, store)
        w.add_topic("/mocap/rigid_bodies", RBA)
        t0 = time.perf_counter()
        for i in range(n):
            w.write("/mocap/rigid_bodies", i, raw)
        w.close(0)
        elapsed = time.perf_counter() - t0
    return n / elapsed


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_end_to_end(
    rates: list[float], seconds: float
) -> list[tuple[float, float, int, int, float]]:
    """(target Hz, achieved publish Hz, published, recorded, recorder CPU %) per rate."""
    import rclpy
    from ament_index_python.packages import get_package_prefix
    from rclpy.qos import qos_profile_sensor_data

    from tensegrity_msgs.msg import RigidBody, RigidBodyArray
    from tensegrity_msgs.srv import RecordTrial

    exe = Path(get_package_prefix("tensegrity_qd")) / "lib" / "tensegrity_qd" / "trial_recorder"
    env = dds_environment(os.environ)  # 127.0.0.1 only
    env.setdefault("ROS_DOMAIN_ID", "97")
    os.environ.update(env)
    proc = subprocess.Popen(
        [str(exe), "--ros-args", "-p", "planner_node:=''"],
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
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small run (< 60 s)")
    parser.add_argument("--no-ros", action="store_true", help="only the ROS-free writer figure")
    args = parser.parse_args()
    n = 20_000 if args.quick else 100_000
    print(f"TrialBagWriter.write (3-body RigidBodyArray, raw CDR): {bench_writer(n):,.0f} msg/s")
    if args.no_ros:
        return
    rates = [300.0, 1000.0, 3000.0] if args.quick else [300.0, 1000.0, 3000.0, 5000.0]
    seconds = 3.0 if args.quick else 6.0
    print("end to end (recorder process, sensor-data QoS publisher in this process):")
    print(
        f"{'target Hz':>10} {'pub Hz':>9} {'published':>10} {'recorded':>9} {'lost %':>7} "
        f"{'rec CPU %':>9}"
    )
    for rate, achieved, n_pub, n_rec, cpu in bench_end_to_end(rates, seconds):
        lost = 100.0 * (n_pub - n_rec) / n_pub
        print(f"{rate:>10.0f} {achieved:>9.0f} {n_pub:>10d} {n_rec:>9d} {lost:>7.2f} {cpu:>9.1f}")


if __name__ == "__main__":
    main()
