"""Start a whole graph of nodes as separate processes, where the `ros2` CLI and `launch` are absent.

Each node is resolved through the ament index exactly as `ros2 run PKG EXE` does
(`<prefix>/lib/PKG/EXE`) and started with `--ros-args --params-file FILE`. Output is prefixed
with the node name. On SIGINT/SIGTERM, or when a node marked `wait: true` exits, every node is
stopped (SIGINT, then SIGTERM, then SIGKILL to its process group), last started first; the exit
code is then 130 (SIGINT) or 143 (SIGTERM).

Nothing outlives the supervisor: every node gets PR_SET_PDEATHSIG (SIGKILL when the supervisor
dies, even by SIGKILL; the motor struts' safety contract stops the robot then) and runs in its
own process group, which is killed when the node is stopped. The ROS domain lock is inherited by
every node, so the domain stays reserved until the last node is gone. With a log folder, every
run appends to `<node>.log` after a run header (nothing of an earlier run is lost), and a node
that exits on its own shows its last lines on the console.

Usage::

    graph [--graph FILE] [--params-file FILE] [--only NAME,...] [-p NODE.PARAM:=VALUE ...]

The graph file (YAML) lists the nodes::

    nodes:
      - {name: sim_lab, package: tensegrity_sim, executable: sim_lab}
      - {name: motor_driver, package: tensegrity_driver, executable: motor_driver,
         env: {DBUS_SYSTEM_BUS_ADDRESS: "unix:path=${dbus_socket}"}}
      - {name: map_elites, package: tensegrity_qd, executable: map_elites, wait: true}

A node may carry ``namespace: robot_1`` (started with ``-r __ns:=/robot_1``: a robot of a fleet,
its parameters keyed ``/robot_1/<node>`` in the params file, ``tensegrity_qd.lab.fleet``), and
``nice: N`` (0-19: started N nice levels below the supervisor's priority, every thread of it and
every process it starts; ``GraphRunner(nice=)`` sets it per node at run time).

`${VAR}` in env values expands from the `variables:` mapping of the graph file and the process
environment.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import ctypes
import fcntl
import json
import os
import re
import signal
import string
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "tensegrity_qd_domains"
DOMAIN_IDS = range(1, 102)
PR_SET_PDEATHSIG = 1
#: env var naming the file where the supervisor names the node whose exit stopped the graph
#: (read by the planner for its abort cause: tensegrity_qd.nodes.graph_lab.STOP_REPORT_ENV)
STOP_REPORT_ENV = "TQD_STOP_REPORT"
MAX_NICE = 19  # a node's ``nice``: at most this many levels below the supervisor
TAIL_LINES = 15  # lines of a node's output shown when it exits on its own
ERROR_LINE = re.compile(r"\[(ERROR|FATAL)\]|^\w+(Error|Exception): ")  # a node's own error
_held_locks: dict[int, int] = {}  # domain -> fd of its lock file, while reserve_domain_id holds it


try:  # loaded before any fork: the preexec hook only calls into it
    _LIBC: ctypes.CDLL | None = ctypes.CDLL("libc.so.6", use_errno=True)
except OSError:  # not glibc Linux: no parent-death signal, the process-group cleanup remains
    _LIBC = None


def die_with_parent(sig: int = signal.SIGKILL) -> None:
    """Preexec hook: the kernel sends `sig` to this child when its parent dies (Linux)."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)


AUTOGROUP = "/proc/self/autogroup"  # the session's scheduling group (Linux autogroup)


class ChildSetup:
    """Preexec hook of a node: :func:`die_with_parent`, then ``nice`` levels lower priority.

    A node runs in a session of its own (``start_new_session``: its process group is killed when
    it stops), and with Linux's autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``)
    every session is a scheduling group that shares the CPU with the others as an equal whatever
    its processes' nice values: a process's nice only weighs inside its own session. So the new
    session's group gets the ``nice`` too (``/proc/self/autogroup``; raising it needs no
    privilege), and the process's own threads (setpriority) for a kernel without autogroup. Each
    step is a single system call: safe in a child forked beside threads.
    """

    def __init__(self, nice: int = 0) -> None:
        self.nice = nice

    def __call__(self) -> None:
        """Run in the child, between fork and exec (after ``setsid``)."""
        die_with_parent()
        if not self.nice:
            return
        os.nice(self.nice)
        try:
            fd = os.open(AUTOGROUP, os.O_WRONLY)
        except OSError:  # no autogroup (kernel option, or not Linux): the nice above is it
            return
        try:
            os.write(fd, b"%d" % self.nice)
        except OSError:
            pass
        finally:
            os.close(fd)


def domain_lock_fd(domain: int) -> int | None:
    """The fd holding `domain`'s lock in this process (children inheriting it keep it held)."""
    return _held_locks.get(domain)


DDS_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
LOCALHOST_PROFILE = "fastdds_localhost.xml"


def localhost_dds_profile() -> Path | None:
    """The Fast DDS profile that keeps every ROS socket on 127.0.0.1 (installed share file)."""
    with contextlib.suppress(Exception):
        path = share_file("tensegrity_bringup", "config", LOCALHOST_PROFILE)
        if path.is_file():
            return path
    return None


def dds_environment(env: Mapping[str, str]) -> dict[str, str]:
    """Child environment of the simulated lab: Fast DDS confined to 127.0.0.1.

    A Fast DDS profile of the caller's own (a real lab's) is kept, with its discovery range.
    Otherwise the localhost profile is set (FASTRTPS_ for Fast DDS 2.x, FASTDDS_ for 3.x) with
    ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT: the profile defines the range (unicast
    discovery on 127.0.0.1); LOCALHOST would make rmw_fastrtps add sockets on the wildcard address and the
    host's address. Without the profile installed: LOCALHOST.
    """
    out = dict(env)
    given = next((out[v] for v in DDS_PROFILE_VARS if out.get(v)), "")
    if given and Path(given).name != LOCALHOST_PROFILE:
        out.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        return out
    profile = Path(given) if given else localhost_dds_profile()
    if profile is None:
        out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return out
    for var in DDS_PROFILE_VARS:
        out[var] = str(profile)
    out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return out


def exit_code_for(sig: int) -> int:
    """Shell convention: 128 + signal number (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + int(sig)


@contextlib.contextmanager
def reserve_domain_id(start: int | None = None) -> Iterator[int]:
    """Hold a ROS domain id that no other graph or test on this machine holds (file lock)."""
    DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    first = (os.getpid() if start is None else start) % len(DOMAIN_IDS)
    for offset in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(first + offset) % len(DOMAIN_IDS)]
        handle = (DOMAIN_LOCK_DIR / f"{domain}.lock").open("w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        _held_locks[domain] = handle.fileno()
        try:
            yield domain
        finally:
            _held_locks.pop(domain, None)
            # Closing (not LOCK_UN) keeps the lock held while a child that inherited it runs.
            handle.close()
        return
    raise GraphError("no free ROS domain id in 1..101")


class GraphError(RuntimeError):
    """A graph file or a node cannot be resolved."""


def resolve_executable(package: str, executable: str) -> Path:
    """`ros2 run` resolution: `get_package_prefix(package)/lib/package/executable`."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as exc:
        raise GraphError(f"package {package!r} not found in the ament index") from exc
    path = prefix / "lib" / package / executable
    if not os.access(path, os.X_OK):
        raise GraphError(f"executable {executable!r} not found in {prefix / 'lib' / package}")
    return path


def share_file(package: str, *parts: str) -> Path:
    """A file in a package's share directory."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(package), *parts)


@dataclass
class NodeSpec:
    """One node of a graph file."""

    name: str
    package: str
    executable: str
    env: dict[str, str] = field(default_factory=dict)
    args: list[str] = field(default_factory=list)
    wait: bool = False
    namespace: str = ""  # ROS namespace (``-r __ns:=``; "" = the root, as today)
    nice: int = 0  # nice levels below the supervisor's priority (0-19)

    def __post_init__(self) -> None:
        if isinstance(self.nice, bool) or not isinstance(self.nice, int) or not (
            0 <= self.nice <= MAX_NICE
        ):
            raise GraphError(f"graph node {self.name}: nice must be an integer 0-{MAX_NICE}, "
                             f"got {self.nice!r}")  # fmt: skip

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> NodeSpec:
        """Validate one entry of `nodes:`."""
        known = {"name", "package", "executable", "env", "args", "wait", "namespace", "nice"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise GraphError(f"graph node {d.get('name', '?')}: unknown key(s) {unknown}")
        try:
            return cls(
                name=str(d.get("name", d["executable"])),
                package=str(d["package"]),
                executable=str(d["executable"]),
                env={str(k): str(v) for k, v in (d.get("env") or {}).items()},
                args=[str(a) for a in d.get("args") or []],
                wait=bool(d.get("wait", False)),
                namespace=str(d.get("namespace") or ""),
                nice=d.get("nice", 0),
            )
        except KeyError as exc:
            raise GraphError(f"graph node {dict(d)}: missing key {exc}") from exc


def load_graph(path: Path) -> tuple[list[NodeSpec], dict[str, str]]:
    """Parse a graph file: (nodes, variables)."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise GraphError(f"cannot read graph file {path}: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list):
        raise GraphError(f"graph file {path}: expected a mapping with a 'nodes:' list")
    variables = {str(k): str(v) for k, v in (data.get("variables") or {}).items()}
    return [NodeSpec.from_mapping(n) for n in data["nodes"]], variables


@dataclass
class Running:
    """A started node."""

    spec: NodeSpec
    process: subprocess.Popen[bytes]
    pump: threading.Thread
    tail: collections.deque[str] = field(
        default_factory=lambda: collections.deque(maxlen=TAIL_LINES)
    )
    reported: bool = False


class GraphRunner:
    """Start, watch and stop a set of node processes."""

    def __init__(
        self,
        nodes: Sequence[NodeSpec],
        params_files: Sequence[Path] = (),
        overrides: Mapping[str, Sequence[str]] | None = None,
        variables: Mapping[str, str] | None = None,
        env: Mapping[str, str] | None = None,
        out: IO[str] | None = None,
        log_dir: Path | None = None,
        console_nodes: Sequence[str] | None = None,
        fleet: bool = False,
        nice: Mapping[str, int] | None = None,
    ) -> None:
        """The nodes to run with their params files, overrides, environment and log folder.

        ``fleet``: a robot's node (one with a namespace) that exits does not stop the graph (the
        planner goes on with the other robots; it records that robot's trial aborted).
        ``nice``: node name -> nice levels (0-19), instead of the graph file's; a fleet's robot
        node (``robot_1_motor_driver``) also by its graph name (``motor_driver``).
        """
        self.nice = dict(nice or {})
        for name, value in self.nice.items():
            NodeSpec(name, "", "", nice=value)  # GraphError names a bad value
        self.nodes = list(nodes)
        self.fleet = fleet
        self.console_nodes = None if console_nodes is None else set(console_nodes)
        self.params_files = [Path(p) for p in params_files]
        self.overrides = {k: list(v) for k, v in (overrides or {}).items()}
        self.variables = dict(variables or {})
        self.env = dds_environment(os.environ if env is None else env)
        self.env.setdefault("ROS_DOMAIN_ID", "0")
        self.env["PYTHONUNBUFFERED"] = "1"
        self.out = out or sys.stdout
        self.log_dir = log_dir
        self.running: list[Running] = []
        self.stopping = False
        self._write_lock = threading.Lock()
        # Where the supervisor names the node whose exit stopped the graph (read by the planner).
        self.stop_report = Path(tempfile.gettempdir()) / f"tqd_graph_{os.getpid()}_stop.json"
        self.env[STOP_REPORT_ENV] = str(self.stop_report)

    def _expand(self, value: str) -> str:
        """Expand ${VAR} from the graph variables (themselves expanded from the environment)."""
        variables = {
            k: string.Template(v).safe_substitute(self.env) for k, v in self.variables.items()
        }
        return string.Template(value).safe_substitute({**self.env, **variables})

    def _pump(
        self, name: str, stream: IO[bytes], log: IO[bytes] | None, tail: collections.deque[str]
    ) -> None:
        for raw in iter(stream.readline, b""):
            if log is not None:
                log.write(raw)
                log.flush()
            text = raw.decode(errors="replace")
            tail.append(text)
            shown = self.console_nodes is None or name in self.console_nodes
            if shown or "ERROR" in text or "FATAL" in text or "Traceback" in text:
                with self._write_lock:
                    self.out.write(f"[{name}] {text}")
                    self.out.flush()
        if log is not None:
            log.close()

    def _run_header(self, spec: NodeSpec, argv: Sequence[str]) -> bytes:
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        return (
            f"\n===== run {stamp} supervisor pid {os.getpid()} "
            f"ROS_DOMAIN_ID={self.env.get('ROS_DOMAIN_ID')} node {spec.name} =====\n"
            f"===== {' '.join(argv)}\n"
        ).encode()

    def check(self) -> dict[str, Path]:
        """Everything that can be checked before a node starts; raises GraphError.

        Returns the resolved executable of every node.
        """
        names = [n.name for n in self.nodes]
        if len(set(names)) != len(names):
            raise GraphError(f"graph has duplicate node names: {names}")
        for params in self.params_files:
            if not params.is_file():
                raise GraphError(f"params file not found: {params}")
            try:
                yaml.safe_load(params.read_text())
            except yaml.YAMLError as exc:
                raise GraphError(f"params file {params} is not valid YAML: {exc}") from exc
        unknown = sorted(set(self.overrides) - set(names))
        if unknown:
            raise GraphError(f"-p for node(s) not in the graph: {unknown}; nodes: {names}")
        return {n.name: resolve_executable(n.package, n.executable) for n in self.nodes}

    def nice_of(self, spec: NodeSpec) -> int:
        """Nice levels of a node: the runner's (by its name, then a robot node's graph name)."""
        if spec.name in self.nice:
            return self.nice[spec.name]
        if spec.namespace:
            base = spec.name.removeprefix(f"{spec.namespace.strip('/')}_")
            if base in self.nice:
                return self.nice[base]
        return spec.nice

    def start(self) -> None:
        """Start every node in order (after checking every one of them)."""
        paths = self.check()
        self.stop_report.unlink(missing_ok=True)
        lock_fd = domain_lock_fd(int(self.env.get("ROS_DOMAIN_ID", "-1") or -1))
        for spec in self.nodes:
            path = paths[spec.name]
            argv = [str(path), *spec.args, "--ros-args"]
            if spec.namespace:
                argv += ["-r", f"__ns:=/{spec.namespace.strip('/')}"]
            for params in self.params_files:
                argv += ["--params-file", str(params)]
            for assignment in self.overrides.get(spec.name, []):
                argv += ["-p", assignment]
            env = dict(self.env)
            env.update({k: self._expand(v) for k, v in spec.env.items()})
            log = None
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                log = (self.log_dir / f"{spec.name}.log").open("ab")  # earlier runs are kept
                log.write(self._run_header(spec, argv))
                log.flush()
            process = subprocess.Popen(
                argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                # preexec only calls prctl and setpriority: safe beside threads
                start_new_session=True, preexec_fn=ChildSetup(self.nice_of(spec)),  # noqa: PLW1509
                pass_fds=() if lock_fd is None else (lock_fd,),
            )  # fmt: skip
            assert process.stdout is not None
            tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
            pump = threading.Thread(
                target=self._pump, args=(spec.name, process.stdout, log, tail), daemon=True
            )
            pump.start()
            self.running.append(Running(spec, process, pump, tail))

    def _say(self, text: str) -> None:
        with self._write_lock:
            self.out.write(f"[graph] {text}\n")
            self.out.flush()

    def _log(self, r: Running, text: str) -> None:
        """A supervisor line in a node's own log file."""
        if self.log_dir is not None:
            with contextlib.suppress(OSError), (self.log_dir / f"{r.spec.name}.log").open("a") as f:
                f.write(f"===== [graph] {r.spec.name} {text}\n")

    def report_exit(self, r: Running, code: int) -> None:
        """Show a node's last output lines when it exited on its own."""
        if r.reported:
            return
        r.reported = True
        r.pump.join(timeout=1.0)
        lines = "".join(f"[{r.spec.name}] | {line}" for line in r.tail)
        where = f"; full log: {self.log_dir / (r.spec.name + '.log')}" if self.log_dir else ""
        with self._write_lock:
            self.out.write(
                f"[graph] {r.spec.name} exited with code {code}; its last lines{where}:\n{lines}"
            )
            self.out.flush()

    def write_stop_report(self, r: Running, code: int) -> None:
        """Name the node whose exit stops the graph, for the planner's abort cause.

        Written to the file every node finds in ``TQD_STOP_REPORT``: node, exit code, how it
        ended, and its last error line.
        """
        how = (f"was killed by {signal.Signals(-code).name}" if code < 0
               else f"exited with code {code}")  # fmt: skip
        # A node that failed by itself says why in its last error (a log line or an exception);
        # a killed one said nothing about it.
        errors = [line.strip() for line in r.tail if code > 0 and ERROR_LINE.search(line)]
        report = {"node": r.spec.name, "code": code, "how": how,
                  "detail": errors[-1][-300:] if errors else ""}  # fmt: skip
        with contextlib.suppress(OSError):
            tmp = self.stop_report.with_suffix(".tmp")
            tmp.write_text(json.dumps(report))
            tmp.replace(self.stop_report)

    def wait(self, stop: threading.Event) -> int:
        """Block until a `wait: true` node exits (its code is returned), any node dies, or `stop`."""
        waited = [r for r in self.running if r.spec.wait]
        while not stop.is_set():
            for r in self.running:
                code = r.process.poll()
                if code is None or (r.reported and self.fleet and r.spec.namespace):
                    continue
                if self.fleet and r.spec.namespace and not r.spec.wait:  # one robot of several
                    self.report_exit(r, code)
                    with self._write_lock:
                        self.out.write(f"[graph] {r.spec.name} (/{r.spec.namespace}) exited: the "
                                       f"other robots go on\n")  # fmt: skip
                    continue
                if r.spec.wait or not waited:
                    if code != 0:
                        self.report_exit(r, code)
                    return code
                self.report_exit(r, code)
                self.write_stop_report(r, code)  # before the planner is stopped: it names it
                self.out.write(f"[graph] {r.spec.name} exited: stopping the graph\n")
                return code if code != 0 else 1
            time.sleep(0.1)
        return 0

    def stop(self, timeout: float = 10.0) -> None:
        """Stop every node (last started first): SIGINT, SIGTERM, SIGKILL to its group."""
        self.stopping = True
        for r in reversed(self.running):
            t0 = time.monotonic()
            for sig in STOP_SIGNALS:
                if r.process.poll() is not None:
                    break
                if sig != STOP_SIGNALS[0]:
                    self._say(f"{r.spec.name} did not stop in {timeout:g} s: {sig.name}")
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(r.process.pid, sig)
                try:
                    r.process.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    continue
            if r.process.returncode is not None and time.monotonic() - t0 > 0.01:
                self._log(r, f"stopped in {time.monotonic() - t0:.2f} s")
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(r.process.pid, signal.SIGKILL)
            r.pump.join(timeout=2)
        self.stop_report.unlink(missing_ok=True)


def parse_overrides(items: Sequence[str]) -> dict[str, list[str]]:
    """`NODE.PARAM:=VALUE` items to per-node `PARAM:=VALUE` lists."""
    out: dict[str, list[str]] = {}
    for item in items:
        head, sep, value = item.partition(":=")
        node, dot, param = head.partition(".")
        if not (sep and dot and node and param):
            raise GraphError(f"bad override {item!r}; expected NODE.PARAM:=VALUE")
        out.setdefault(node, []).append(f"{param}:={value}")
    return out


class Interrupted(Exception):
    """The supervisor got SIGINT/SIGTERM; the graph was stopped in order."""

    def __init__(self, sig: int) -> None:
        super().__init__(signal.Signals(sig).name)
        self.signal = sig
        self.exit_code = exit_code_for(sig)


def run_graph(runner: GraphRunner) -> int:
    """Start the graph, wait, and always stop it; SIGINT/SIGTERM stop it too.

    Returns the waited node's exit code; raises Interrupted (after the orderly stop: the planner
    first, which cancels the drive, the recorder closing its bag, the driver last but sim_lab
    leaving every motor at 0) when a signal ended the run.
    """
    stop = threading.Event()
    received: list[int] = []

    def on_signal(sig: int, _frame: Any) -> None:
        received.append(sig)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        runner.start()
        code = runner.wait(stop)
    finally:
        # A second Ctrl-C must not cut the orderly stop short.
        for s in previous:
            signal.signal(s, lambda sig, _f: received.append(sig))
        try:
            runner.stop()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    if received:
        raise Interrupted(received[0])
    return code


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of the `graph` executable."""
    parser = argparse.ArgumentParser(prog="graph", description=__doc__.split("\n\n")[0])
    parser.add_argument("--graph", type=Path, help="graph file (default: the simulated lab)")
    parser.add_argument("--params-file", type=Path, action="append", default=[])
    parser.add_argument("--only", default="", help="comma-separated node names to start")
    parser.add_argument("-p", "--param", action="append", default=[], help="NODE.PARAM:=VALUE")
    parser.add_argument("--log-dir", type=Path)
    args = parser.parse_args(argv)
    try:
        if args.graph is not None and not args.graph.is_file():
            raise GraphError(f"graph file not found: {args.graph}")
        graph_file = args.graph or share_file("tensegrity_bringup", "config", "sim_graph.yaml")
        nodes, variables = load_graph(graph_file)
        if args.only:
            wanted = set(args.only.split(","))
            missing = wanted - {n.name for n in nodes}
            if missing:
                raise GraphError(f"--only names not in the graph: {sorted(missing)}")
            nodes = [n for n in nodes if n.name in wanted]
        params = args.params_file or [share_file("tensegrity_bringup", "config", "sim_lab.yaml")]
        runner = GraphRunner(
            nodes, params, parse_overrides(args.param), variables, log_dir=args.log_dir
        )
        raise SystemExit(run_graph(runner))
    except Interrupted as exc:
        print(f"graph: interrupted ({exc}); every node stopped", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except GraphError as exc:
        print(f"graph: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc


if __name__ == "__main__":
    main()
