"""live_view and viz_publisher stop promptly and cleanly on SIGINT/SIGTERM at any moment."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
from harness import Graph, free_port


@pytest.mark.integration
@pytest.mark.timeout(120)
@pytest.mark.parametrize("moment", ["startup", "running"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("executable", ["live_view", "viz_publisher"])
def test_live_node_stops_on_signal(graph: Graph, executable: str, sig: signal.Signals, moment: str) -> None:  # fmt: skip
    params = {"port": free_port()} if executable == "live_view" else {}
    node = graph.start("tensegrity_live", executable, parameters=params)
    if moment == "startup":
        time.sleep(0.3)  # the interpreter is importing rclpy / creating the node
    else:
        ready = "live view: ws:" if executable == "live_view" else "viz_publisher: "
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and node.alive() and ready not in node.log():
            time.sleep(0.05)
        time.sleep(1.0)
    assert node.alive(), node.log()
    sent = time.monotonic()
    node.signal(sig)
    try:
        node.process.wait(timeout=10.0)  # a busy machine takes a second or two, never 10
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{executable} still running 10 s after {sig.name}\n{node.log()}") from None  # fmt: skip
    took = time.monotonic() - sent
    # 0: stopped by its handler; -sig: the signal landed while Python was still importing,
    # before main() installed the handler (nothing had started yet): the default action.
    # A SIGINT inside a C extension's module init (rclpy's pybind11 module) surfaces as that
    # import's "ImportError: initialization failed", raised from the KeyboardInterrupt: exit 1.
    log = node.log()
    in_c_import = "ImportError: initialization failed" in log and "KeyboardInterrupt" in log
    allowed = {0, -sig} if moment == "startup" else {0}
    if moment == "startup" and in_c_import:
        allowed = {1}
    assert node.process.returncode in allowed, f"rc {node.process.returncode}\n{log}"
    if moment == "startup" and "Traceback" in log:  # Python's own report of a SIGINT mid-import
        assert log.rstrip().endswith("KeyboardInterrupt") or in_c_import, log
        assert "node_main" not in log, log  # it never reached the node's main: nothing started
    else:
        assert "Traceback" not in log, log
    print(f"{executable} {sig.name} at {moment}: exited in {took:.2f} s")
