"""Test harness: start nodes as separate processes the way `ros2 run` does, on an isolated domain.

Executables are resolved through the ament index (`get_package_prefix(PKG)/lib/PKG/EXE`), exactly
as `ros2 run PKG EXE` resolves them. Every test gets its own `ROS_DOMAIN_ID` (held by a file lock,
so concurrent test runs on one machine never share a domain) and Fast DDS confined to 127.0.0.1
(the localhost profile, see tensegrity_bringup.graph.dds_environment). Child processes are stopped by PID (process group) at
teardown, and their logs are kept so a failing test can show them.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from tensegrity_bringup.graph import dds_environment, reserve_domain_id

__all__ = ["reserve_domain_id"]


class ExecutableNotFoundError(RuntimeError):
    """An executable could not be resolved through the ament index."""


def resolve_executable(package: str, executable: str) -> Path:
    """Return `<prefix>/lib/<package>/<executable>` as `ros2 run` resolves it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as exc:
        raise ExecutableNotFoundError(
            f"package '{package}' is not in the ament index (AMENT_PREFIX_PATH="
            f"{os.environ.get('AMENT_PREFIX_PATH', '')!r}); build and source install/setup.bash"
        ) from exc
    path = prefix / "lib" / package / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise ExecutableNotFoundError(f"no executable '{executable}' in {prefix / 'lib' / package}")
    return path


def ros_environment(domain_id: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child node: isolated domain, localhost discovery, unbuffered logs."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        PYTHONUNBUFFERED="1",
        RCUTILS_LOGGING_BUFFERED_STREAM="0",
        RCUTILS_COLORIZED_OUTPUT="0",
    )
    env.pop("ROS_LOCALHOST_ONLY", None)
    # Fast DDS confined to 127.0.0.1 (the localhost profile; LOCALHOST range without it).
    env = dds_environment(env)
    if extra:
        env.update(extra)
    return env


def _param_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_param_value(v) for v in value) + "]"
    if isinstance(value, str):
        return value if value else "''"
    return str(value)


@dataclass
class NodeProcess:
    """One node started as its own process (its own process group)."""

    name: str
    argv: list[str]
    log_path: Path
    process: subprocess.Popen[bytes]
    _log: IO[bytes] = field(repr=False)

    @property
    def pid(self) -> int:
        """PID of the child."""
        return self.process.pid

    def alive(self) -> bool:
        """True while the child runs."""
        return self.process.poll() is None

    def log(self) -> str:
        """Everything the child printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for_log(self, text: str, timeout: float = 20.0) -> bool:
        """Wait until `text` appears in the child's output (False on timeout or exit)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.log():
                return True
            if not self.alive():
                return text in self.log()
            time.sleep(0.05)
        return False

    def signal(self, sig: signal.Signals) -> None:
        """Send a signal to the child (not its group)."""
        if self.alive():
            os.kill(self.process.pid, sig)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL to the child's process group; return the exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if not self.alive():
                break
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, sig)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        # Reap anything left in the group (e.g. a dbus-daemon started by the node).
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGKILL)
        self._log.close()
        return self.process.returncode


class Graph:
    """The set of node processes one test started; all stopped at teardown."""

    def __init__(self, domain_id: int, log_dir: Path) -> None:
        self.domain_id = domain_id
        self.log_dir = log_dir
        self.nodes: list[NodeProcess] = []
        self.env_extra: dict[str, str] = {}

    def env(self, extra: Mapping[str, str] | None = None) -> dict[str, str]:
        """Child environment for this graph."""
        merged = dict(self.env_extra)
        if extra:
            merged.update(extra)
        return ros_environment(self.domain_id, merged)

    def start(
        self,
        package: str,
        executable: str,
        parameters: Mapping[str, Any] | None = None,
        params_file: Path | None = None,
        args: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
        name: str | None = None,
    ) -> NodeProcess:
        """Start `ros2 run package executable [args] --ros-args -p k:=v ...` as a child."""
        path = resolve_executable(package, executable)
        argv = [str(path), *args]
        ros_args: list[str] = []
        if params_file is not None:
            ros_args += ["--params-file", str(params_file)]
        for key, value in (parameters or {}).items():
            ros_args += ["-p", f"{key}:={_param_value(value)}"]
        if ros_args:
            argv += ["--ros-args", *ros_args]
        label = name or f"{package}.{executable}"
        log_path = self.log_dir / f"{len(self.nodes):02d}_{label}.log"
        log = log_path.open("wb")
        process = subprocess.Popen(
            argv, stdout=log, stderr=subprocess.STDOUT, env=self.env(env), start_new_session=True
        )
        node = NodeProcess(label, argv, log_path, process, log)
        self.nodes.append(node)
        return node

    def stop_all(self) -> None:
        """Stop every child, last started first."""
        for node in reversed(self.nodes):
            node.stop()

    def logs(self) -> str:
        """All children's logs, for a failure report."""
        parts = []
        for node in self.nodes:
            parts.append(f"----- {node.name} (pid {node.pid}, rc {node.process.returncode}) -----")
            parts.append(" ".join(node.argv))
            parts.append(node.log()[-20000:])
        return "\n".join(parts)


def wait_until(predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    """Poll `predicate` until it holds or `timeout` seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


# ---------------------------------------------------------------- the simulated lab as a user runs it
LAB_NODES: tuple[tuple[str, str], ...] = (
    ("tensegrity_sim", "sim_lab"),
    ("tensegrity_driver", "motor_driver"),
    ("mocap_bridge", "qtm_bridge"),
    ("tensegrity_qd", "behavior_descriptor"),
    ("tensegrity_qd", "trial_recorder"),
)


def spin_executor_until(executor: Any, predicate: Callable[[], bool], timeout: float) -> bool:
    """Spin ``executor`` (50 ms steps) until ``predicate()`` or ``timeout`` s; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if predicate():
            return True
    return bool(predicate())


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def share(package: str, *parts: str) -> Path:
    """A file of a package's installed share folder (as a full install resolves it)."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(package), *parts)


def start_lab(graph: Graph, params: Path, bus: Path, nodes: Sequence[tuple[str, str]] = LAB_NODES) -> None:  # fmt: skip
    """Start the simulated lab's nodes with the shipped sim_lab.yaml, then ``params``.

    The motor driver reaches the simulated struts on the D-Bus socket ``bus``.
    """
    base = share("tensegrity_bringup", "config", "sim_lab.yaml")
    for package, executable in nodes:
        env = {"DBUS_SYSTEM_BUS_ADDRESS": f"unix:path={bus}"} if executable == "motor_driver" else None  # fmt: skip
        graph.start(package, executable, args=["--ros-args", "--params-file", str(base),
                                               "--params-file", str(params)], env=env)  # fmt: skip


# ---------------------------------------------------------------- the demo command as a user runs it
#: The per-trial record fields that one seed must reproduce exactly (trials.jsonl).
DEMO_RECORD_FIELDS = ("trial_id", "slot", "attempt", "phase", "arm", "parameters", "status", "dx",
                      "dy", "dpsi", "frames", "bin", "fitness")  # fmt: skip


def start_demo(results: Path, seed: int, exp_id: str, args: Sequence[str]) -> subprocess.Popen[bytes]:  # fmt: skip
    """Start ``demo ARGS --seed SEED`` into ``results/exp_id``; its output in ``results/../exp_id.out``.

    The demo reserves its own ROS domain, as it does for a user.
    """
    env = ros_environment(0)
    env.pop("ROS_DOMAIN_ID")
    exe = resolve_executable("tensegrity_bringup", "demo")
    argv = [str(exe), *args, "--seed", str(seed), "--results", str(results), "--experiment-id", exp_id]  # fmt: skip
    results.mkdir(parents=True, exist_ok=True)
    log = (results.parent / f"{exp_id}.out").open("ab")
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)  # fmt: skip


def finish_demo(process: subprocess.Popen[bytes], results: Path, exp_id: str, timeout: float = 420.0) -> list[dict[str, Any]]:  # fmt: skip
    """Wait for a demo (killed after ``timeout`` s), assert it exited 0; its trials.jsonl records."""
    import json

    try:
        code = process.wait(timeout)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)
    output = (results.parent / f"{exp_id}.out").read_text(errors="replace")
    assert code == 0, output[-3000:]
    lines = (results / exp_id / "trials.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def cut_in_flight(folder: Path) -> list[dict[str, Any]]:
    """The trials a killed fleet run left running: ``in_flight.json`` less the checkpoint's records.

    (The checkpoint, not trials.jsonl: a kill between the checkpoint and the trials.jsonl line
    leaves a trial told and still listed in flight; the resume copies it to trials.jsonl.)
    """
    import json

    from tensegrity_qd.io.checkpoint import load_scheduler

    told = {r.trial_id for r in load_scheduler(folder / "checkpoint.json").records}
    items: list[dict[str, Any]] = json.loads((folder / "in_flight.json").read_text())
    return [x for x in items if x["spec"]["trial_id"] not in told]


def demo_fields(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The fields of each record that one seed must reproduce (``DEMO_RECORD_FIELDS``)."""
    return [{k: r.get(k) for k in DEMO_RECORD_FIELDS} for r in records]
