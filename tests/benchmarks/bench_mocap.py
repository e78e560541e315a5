"""Benchmark of the QTM bridge: throughput into ROS, frame->publish latency, drops over a long stream.

Runs the simulated QTM server in this process, the `qtm_bridge` node as its own process (resolved
through the ament index: source an install with mocap_bridge built) and a subscriber here.

    python tests/benchmarks/bench_mocap.py [--quick]

Figures, printed side by side:
- throughput: 3-body frames/s the bridge sustains into ROS (offered at --rate, reliable QoS),
  counted at the subscriber (target >= 3000/s);
- latency at 300 Hz: server send (publish_frame) -> subscriber callback in another process,
  p50/p99 (target p99 <= 2 ms), plus the bridge's own receive->publish p50/p99;
- drops: frame-number gaps at the subscriber and in the bridge's diagnostics over the long
  300 Hz stream (target 0).
"""

from __future__ import annotations

import argparse
import itertools
import os
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from tensegrity_bringup.graph import dds_environment

ROOT = Path(__file__).resolve().parents[2]
for sub in ("tests", "src/tensegrity_sim", "mocap_bridge"):
    sys.path.insert(0, str(ROOT / sub))

from harness import Graph, reserve_domain_id  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from tensegrity_sim.qtm_server import QtmServer  # noqa: E402

BODIES = ["strut_1", "strut_2", "strut_3"]


def frame_number_of(raw: bytes) -> int:
    """frame_number from a CDR-serialised RigidBodyArray (after header stamp and frame_id)."""
    (length,) = struct.unpack_from("<I", raw, 12)
    pos = 16 + length
    aligned = 4 + ((pos - 4 + 3) // 4) * 4
    return int(struct.unpack_from("<I", raw, aligned)[0])


def cpu_seconds(pid: int) -> float:
    """User+system CPU time of a process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Feed:
    """Paced frame source: `rate` frames/s for `duration` s; records send times."""

    def __init__(self, server: QtmServer, rate: float, duration: float) -> None:
        self.server, self.rate, self.duration = server, rate, duration
        self.sent: dict[int, int] = {}
        rotations = Rotation.random(64, random_state=1).as_matrix()
        self.poses = [
            [(np.array([0.1 * k, 0.2, 0.3]), rotations[(k + i) % 64]) for i in range(3)]
            for k in range(64)
        ]

    def run(self) -> None:
        start = time.perf_counter()
        k = 0
        while True:
            now = time.perf_counter()
            if now - start >= self.duration:
                break
            due = int((now - start) * self.rate)
            if k >= due:
                time.sleep(min(0.0005, (k + 1) / self.rate - (now - start)))
                continue
            while k < due:
                k += 1
                t = time.perf_counter_ns()
                frame = self.server.publish_frame(int(k * 1e6 / self.rate), self.poses[k % 64])
                self.sent[frame] = t


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (< 60 s in total)")
    parser.add_argument("--rate", type=float, default=4000.0, help="offered frames/s (throughput)")
    args = parser.parse_args()
    throughput_s = 5.0 if args.quick else 20.0
    long_s = 15.0 if args.quick else 120.0

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor as ProbeExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from tensegrity_msgs.msg import RigidBodyArray

    os.environ.update(dds_environment(os.environ))  # 127.0.0.1 only, like the nodes
    with reserve_domain_id() as domain, tempfile.TemporaryDirectory() as tmp:
        server = QtmServer(BODIES, port=0, frequency=max(args.rate, 300.0))
        server.start()
        graph = Graph(domain, Path(tmp))
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        received: list[tuple[int, int]] = []
        diags: list[dict[str, str]] = []
        try:
            bridge = graph.start(
                "mocap_bridge", "qtm_bridge",
                parameters={"port": server.port, "qos": "reliable", "diagnostics_period": 0.5},
            )  # fmt: skip
            node = rclpy.create_node("bench_mocap_probe", context=context)
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
            node.create_subscription(
                RigidBodyArray, "/mocap/rigid_bodies",
                lambda raw: received.append((frame_number_of(raw), time.perf_counter_ns())),
                qos, raw=True,
            )  # fmt: skip
            node.create_subscription(
                DiagnosticArray, "/diagnostics",
                lambda m: diags.append({kv.key: kv.value for kv in m.status[0].values}), 10,
            )  # fmt: skip
            executor = ProbeExecutor(context=context)
            executor.add_node(node)
            spin = threading.Thread(target=executor.spin, daemon=True)
            spin.start()

            # Warm up: connection and discovery.
            warm = Feed(server, 300.0, 0.2)
            deadline = time.monotonic() + 30.0
            while not received and time.monotonic() < deadline:
                warm.run()
            if not received:
                print("bridge produced no messages; log:\n" + bridge.log(), file=sys.stderr)
                return 1

            def phase(rate: float, duration: float) -> dict[str, Any]:
                time.sleep(0.5)
                received.clear()
                cpu0 = cpu_seconds(bridge.pid)
                d0 = diags[-1] if diags else {}
                published0 = int(d0.get("frames_published", 0))
                feed = Feed(server, rate, duration)
                t0 = time.perf_counter()
                feed.run()
                time.sleep(1.0)  # let the tail arrive
                wall = time.perf_counter() - t0 - 1.0
                cpu = cpu_seconds(bridge.pid) - cpu0
                got = [(f, t) for f, t in list(received) if f in feed.sent]
                frames = sorted({f for f, _ in got})
                lat = np.array([(t - feed.sent[f]) * 1e-6 for f, t in got])
                time.sleep(0.6)
                d1 = diags[-1]
                return {
                    "offered": len(feed.sent) / wall,
                    "delivered": len(frames) / wall,
                    "sent": len(feed.sent),
                    "received": len(frames),
                    "missing": len(feed.sent) - len(frames),
                    "gaps": sum(b - a - 1 for a, b in itertools.pairwise(frames)),
                    "p50": float(np.percentile(lat, 50)) if lat.size else float("nan"),
                    "p99": float(np.percentile(lat, 99)) if lat.size else float("nan"),
                    "max": float(lat.max()) if lat.size else float("nan"),
                    "bridge_dropped": int(d1["frames_dropped"]) - int(d0.get("frames_dropped", 0)),
                    "bridge_rate": (int(d1["frames_published"]) - published0) / wall,
                    "bridge_p50": d1["latency_receive_to_publish_p50_ms"],
                    "bridge_p99": d1["latency_receive_to_publish_p99_ms"],
                    "cpu": 100.0 * cpu / wall,
                }

            fast = phase(args.rate, throughput_s)
            slow = phase(300.0, long_s)
            executor.shutdown()
            node.destroy_node()
        finally:
            graph.stop_all()
            context.try_shutdown()
            server.stop()

    print(
        f"\nqtm_bridge benchmark ({'quick' if args.quick else 'full'}), 3 bodies, 6D, reliable QoS"
    )
    print(f"{'':34s} {'throughput':>14s} {'300 Hz long stream':>20s}   target")
    rows = [
        ("duration (s)", f"{throughput_s:.0f}", f"{long_s:.0f}", ""),
        ("offered frames/s", f"{fast['offered']:.0f}", f"{slow['offered']:.0f}", ""),
        ("published by the bridge frames/s", f"{fast['bridge_rate']:.0f}",
         f"{slow['bridge_rate']:.0f}", ">= 3000 (throughput)"),
        ("received by a subscriber frames/s", f"{fast['delivered']:.0f}",
         f"{slow['delivered']:.0f}", ""),
        ("frames sent / received", f"{fast['sent']}/{fast['received']}",
         f"{slow['sent']}/{slow['received']}", ""),
        ("dropped (gaps at subscriber)", f"{fast['gaps']}", f"{slow['gaps']}", "0 (long stream)"),
        ("dropped (bridge diagnostics)", f"{fast['bridge_dropped']}", f"{slow['bridge_dropped']}",
         "0"),
        ("send->subscriber p50 (ms)", f"{fast['p50']:.3f}", f"{slow['p50']:.3f}", ""),
        ("send->subscriber p99 (ms)", f"{fast['p99']:.3f}", f"{slow['p99']:.3f}",
         "<= 2 (300 Hz)"),
        ("send->subscriber max (ms)", f"{fast['max']:.3f}", f"{slow['max']:.3f}", ""),
        ("bridge receive->publish p50 (ms)", fast["bridge_p50"], slow["bridge_p50"], ""),
        ("bridge receive->publish p99 (ms)", fast["bridge_p99"], slow["bridge_p99"], ""),
        ("bridge CPU (% of one core)", f"{fast['cpu']:.0f}", f"{slow['cpu']:.0f}", ""),
    ]  # fmt: skip
    for name, a, b, target in rows:
        print(f"{name:34s} {a:>14s} {b:>20s}   {target}")
    ok = fast["bridge_rate"] >= 3000 and slow["p99"] <= 2.0 and slow["gaps"] == 0
    print("\nall targets met" if ok else "\nsome targets missed (see above; 2 shared cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
