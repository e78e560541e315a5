"""Benchmark of the motor driver against the simulated BLE struts (bleak's real BlueZ backend).

Prints: drive command latency (goal sent -> write seen by the strut, p50/p99, through the
motor_driver process and DDS), and the sustained write rate per strut (MotorBus direct, with and
without response; and /motors/command through the node).

    source <install>/setup.bash && python tests/benchmarks/bench_driver.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from tensegrity_bringup.graph import dds_environment

ROOT = Path(__file__).resolve().parents[2]
for sub in ("tests", "tensegrity_driver", "src/tensegrity_sim"):
    sys.path.insert(0, str(ROOT / sub))

import numpy as np  # noqa: E402
from harness import Graph, reserve_domain_id, wait_until  # noqa: E402

from tensegrity_driver.ble_link import LinkTiming, MotorBus  # noqa: E402
from tensegrity_driver.strut_protocol import build_struts  # noqa: E402
from tensegrity_sim.ble_struts import BleStrutLab, default_struts  # noqa: E402
from tensegrity_sim.dbus_bus import DbusDaemon  # noqa: E402

NAMES = ["TQD-Strut-1", "TQD-Strut-2", "TQD-Strut-3"]


def pct(values: list[float]) -> str:
    a = np.asarray(values) * 1e3
    return f"p50 {np.percentile(a, 50):6.2f} ms  p99 {np.percentile(a, 99):6.2f} ms  (n={a.size})"


def bench_bus(lab: BleStrutLab, seconds: float, response: bool) -> dict[str, float]:
    """Back-to-back writes to all three struts in parallel through MotorBus (no ROS)."""
    struts = build_struts(["strut_1", "strut_2", "strut_3"], {"write_with_response": response}, {})
    bus = MotorBus(struts, LinkTiming(scan_timeout=2.0))
    bus.start()
    try:
        assert wait_until(bus.all_connected, 15.0), bus.link_summary()
        lab.clear_writes()
        t0 = time.monotonic()
        i = 0
        while time.monotonic() - t0 < seconds:
            s = 1 + i % 200
            bus.command([s, s, s])
            i += 1
        elapsed = time.monotonic() - t0
    finally:
        bus.close()
    return {n: sum(1 for _ in lab.writes(n)) / elapsed for n in NAMES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="finish in < 60 s")
    args = parser.parse_args()
    goals = 30 if args.quick else 200
    rate_s = 2.0 if args.quick else 5.0

    folder = Path(tempfile.mkdtemp(prefix="tqd_bench_", dir="/tmp"))
    daemon = DbusDaemon(folder / "bus.sock")
    address = daemon.start()
    os.environ["DBUS_SYSTEM_BUS_ADDRESS"] = address
    lab = BleStrutLab(default_struts(), address, lambda i, s: None)
    lab.start()
    try:
        print("== MotorBus direct (bleak -> D-Bus -> simulated struts, 3 struts in parallel)")
        for response in (True, False):
            rates = bench_bus(lab, rate_s, response)
            kind = "with response   " if response else "without response"
            print(f"  {kind}: " + "  ".join(f"{n} {r:7.0f} writes/s" for n, r in rates.items()))
        run_node_benchmarks(lab, address, folder, goals, rate_s)
    finally:
        lab.stop()
        daemon.stop()


def run_node_benchmarks(
    lab: BleStrutLab, address: str, folder: Path, goals: int, rate_s: float
) -> None:
    """Latency and /motors/command throughput through the motor_driver process."""
    import rclpy
    from rclpy.context import Context

    sys.path.insert(0, str(ROOT / "tests"))
    from driver.ros_client import DriverClient, Result

    with reserve_domain_id() as domain:
        os.environ.update(dds_environment(os.environ))  # 127.0.0.1 only, like the nodes
        graph = Graph(domain, folder)
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        client = None
        try:
            graph.start(
                "tensegrity_driver",
                "motor_driver",
                parameters={"scan_timeout": 2.0},
                env={"DBUS_SYSTEM_BUS_ADDRESS": address},
            )
            client = DriverClient(context, "bench_client")
            assert client.wait_connected(20.0), graph.logs()
            first: list[float] = []
            last: list[float] = []
            accepted_to_last: list[float] = []
            for i in range(goals):
                lab.clear_writes()
                s = 20 + i % 200
                t0 = time.monotonic()
                handle = client.send([s, s, s], 0.02)
                t_acc = time.monotonic()
                result = client.result(handle)
                assert result.status == Result.STATUS_SUCCEEDED, result.message
                seen = [lab.writes(n)[0][0] for n in NAMES]
                first.append(min(seen) - t0)
                last.append(max(seen) - t0)
                accepted_to_last.append(max(seen) - t_acc)
            print("== motor_driver node (ROS action over Fast DDS, localhost)")
            print(f"  goal sent -> first strut write : {pct(first)}")
            print(f"  goal sent -> last strut write  : {pct(last)}")
            print(
                "  client saw 'accepted' -> last write: "
                f"{pct(accepted_to_last)}  (negative = write before the acceptance arrived)"
            )
            lab.clear_writes()
            t0 = time.monotonic()
            sent = 0
            while time.monotonic() - t0 < rate_s:
                s = 1 + sent % 200
                client.command([s, s, s])
                sent += 1
                time.sleep(0.001)
            time.sleep(0.5)
            elapsed = time.monotonic() - t0
            rates = {n: len(lab.writes(n)) / rate_s for n in NAMES}
            print(
                f"  /motors/command at {sent / rate_s:.0f} msg/s for {rate_s:g} s: "
                + "  ".join(f"{n} {r:6.0f} writes/s" for n, r in rates.items())
                + f"  (delivered {min(len(lab.writes(n)) for n in NAMES)}/{sent})"
            )
            del elapsed
        finally:
            if client is not None:
                client.close()
            graph.stop_all()
            context.try_shutdown()


if __name__ == "__main__":
    main()
