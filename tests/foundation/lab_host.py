"""One rclpy process on one "lab host" (tests/foundation/test_lab_dds_profile.py).

    python lab_host.py ROLE RESULT_JSON STOP_FILE

ROLE ``server`` publishes /lab/chatter and serves /lab/set (std_srvs/SetBool); ``client``
subscribes and calls the service once it is ready; ``outsider`` does what a client does and
publishes /lab/outsider. Each spins until STOP_FILE exists, then writes what it saw: messages
received, the service's answer, every node name it discovered.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from std_msgs.msg import String
from std_srvs.srv import SetBool


def main() -> None:
    role, result_path, stop_file = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node(f"lab_{role}")
    seen: set[str] = set()
    got: list[str] = []
    answer: dict[str, Any] = {}
    host = os.environ.get("TQD_LAB_HOST", "?")
    if role == "server":
        pub = node.create_publisher(String, "/lab/chatter", 10)
        node.create_timer(0.1, lambda: pub.publish(String(data=f"chatter from {host}")))

        def serve(request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
            response.success = bool(request.data)
            response.message = f"set by {host}"
            return response

        node.create_service(SetBool, "/lab/set", serve)
    else:
        node.create_subscription(String, "/lab/chatter", lambda m: got.append(m.data), 10)
        client = node.create_client(SetBool, "/lab/set")
        if role == "outsider":
            out = node.create_publisher(String, "/lab/outsider", 10)
            node.create_timer(0.1, lambda: out.publish(String(data=f"outsider {host}")))
    future = None
    deadline = time.monotonic() + 120.0
    while not stop_file.exists() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
        seen.update(node.get_node_names())
        if role != "server" and future is None and client.service_is_ready():
            future = client.call_async(SetBool.Request(data=True))
        if future is not None and future.done() and not answer:
            res = future.result()
            answer = {"success": bool(res.success), "message": str(res.message)}
        if role != "server":
            Path(f"{result_path}.progress").write_text(
                json.dumps({"messages": len(got), "answer": answer})
            )
    result = {"role": role, "host": host, "messages": got[:5], "n_messages": len(got),
              "answer": answer, "service_seen": future is not None, "nodes": sorted(seen)}  # fmt: skip
    result_path.write_text(json.dumps(result))
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
