"""The real ROS 2 command line for tests: installed from ``../shared/ros2cli``, run like a user.

No wheels exist for ``ros2cli``, ``launch`` and ``launch_ros``; the upstream Jazzy sources are
in the ``shared/ros2cli`` folder beside the clone (CI copies it there, read-only), found at
``$TQD_ROS2CLI_DIR`` or ``<clone>/../shared/ros2cli``. :func:`install` runs its ``install.sh``
into the venv running the tests with the scratch folder ``$TQD_ROS2CLI_DEST`` (default
``<venv>/ros2cli``); a second run does nothing. Where the folder is absent the tests are skipped
with the reason, except under CI (``CI`` set), where that is a failure.

Every ``ros2`` command runs in a child process with the test's ROS domain, the workspace's
localhost DDS profile and the composition_interfaces overlay sourced, ``--no-daemon`` where the
verb takes it (no ``ros2 daemon`` left behind; :meth:`Ros2.stop_daemon` at teardown anyway).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from tensegrity_bringup.graph import dds_environment

REPO = Path(__file__).resolve().parents[2]
DIR_ENV, DEST_ENV = "TQD_ROS2CLI_DIR", "TQD_ROS2CLI_DEST"
# a node's or launch's own error line, and Python tracebacks
ERROR_LINE = re.compile(r"\[(ERROR|FATAL)\]|Traceback \(most recent call last\)")


class Unavailable(Exception):
    """The shared ros2cli folder is not here (the reason is the message)."""


def shared_dir() -> Path:
    """The shared ros2cli folder, or Unavailable naming where it was looked for."""
    given = os.environ.get(DIR_ENV, "")
    path = Path(given) if given else REPO.parent / "shared" / "ros2cli"
    if not (path / "install.sh").is_file():
        raise Unavailable(f"no ros2cli sources at {path} (set {DIR_ENV}, or put the shared "
                          "folder beside the clone: see its README.md)")  # fmt: skip
    return path


def in_ci() -> bool:
    """True under CI (``CI`` set to anything but false/0/empty)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def install(source: Path) -> Path:
    """``install.sh <venv> <dest>`` (idempotent); returns the overlay's ``local_setup.bash``."""
    venv = Path(sys.prefix)
    dest = Path(os.environ.get(DEST_ENV, "") or venv / "ros2cli")
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "COLCON_IGNORE").touch()  # never a package of a colcon build run above it
    # local_setup: the overlay alone. Its setup.bash also sources every workspace that was
    # sourced when install.sh built it: on a machine where several clones share one venv, that
    # was another clone's install/, which then shadowed this clone's packages (ros2 launch found
    # that clone's launch files).
    setup = dest / "ros2cli_ws" / "install" / "local_setup.bash"
    with (dest / ".install.lock").open("w") as lock:  # worktrees sharing one venv
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = subprocess.run(["bash", str(source / "install.sh"), str(venv), str(dest)],
                              capture_output=True, text=True, timeout=900, check=False)  # fmt: skip
    if done.returncode != 0 or not (venv / "bin" / "ros2").exists() or not setup.is_file():
        raise RuntimeError(f"{source / 'install.sh'} {venv} {dest} failed "
                           f"(exit {done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")  # fmt: skip
    return setup


def sourced_environment(setup: Path) -> dict[str, str]:
    """This process's environment after ``source setup.bash`` (the overlay's variables)."""
    out = subprocess.run(["bash", "-c", f'source "{setup}" && env -0'], capture_output=True,
                         check=True, timeout=60, env=dict(os.environ))  # fmt: skip
    pairs = (item.split("=", 1) for item in out.stdout.decode().split("\0") if "=" in item)
    return dict(pairs)


@dataclass
class Ros2:
    """Runs ``ros2 ...`` on a ROS domain."""

    base_env: dict[str, str]
    log_dir: Path

    def env(self, domain: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
        """A child environment: the overlay, ``domain``, localhost DDS, unbuffered output."""
        env = dict(self.base_env)
        env.update(ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0",
                   RCUTILS_LOGGING_BUFFERED_STREAM="0")  # fmt: skip
        env.pop("ROS_LOCALHOST_ONLY", None)
        env = dds_environment(env)  # Fast DDS confined to 127.0.0.1, as every node of the tests
        env.update(extra or {})
        env["ROS_LOG_DIR"] = str(self.log_dir / "ros_log")
        return env

    def run(self, domain: int, *args: str, timeout: float = 60.0,
            env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:  # fmt: skip
        """``ros2 args...`` to completion (stdout and stderr kept); TimeoutError names it."""
        argv = ["ros2", *args]
        with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=self.env(domain, env), start_new_session=True,
                              preexec_fn=default_sigint) as p:  # noqa: PLW1509  # fmt: skip
            try:
                out, err = p.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                kill_group(p)
                out, err = p.communicate()
                raise TimeoutError(f"`{' '.join(argv)}` did not finish in {timeout:g} s:\n"
                                   f"{out[-2000:]}\n{err[-2000:]}") from None  # fmt: skip
        return subprocess.CompletedProcess(argv, p.returncode, out, err)

    def ok(self, domain: int, *args: str, timeout: float = 60.0) -> str:
        """``ros2 args...`` must exit 0; its stdout."""
        done = self.run(domain, *args, timeout=timeout)
        assert done.returncode == 0, (f"`ros2 {' '.join(args)}` exited {done.returncode}:\n"
                                      f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}")  # fmt: skip
        return done.stdout

    def until(self, domain: int, *args: str, ready: Callable[[str], bool] = bool,
              timeout: float = 180.0) -> str:  # fmt: skip
        """``ros2 args...`` again until it exits 0 with ``ready(stdout)``; that stdout.

        Without the daemon every verb discovers the graph anew within ``--spin-time``: under
        load a node may not show in one try ("Unable to find node", a node still starting).
        """
        deadline = time.monotonic() + timeout
        last = ""
        while True:
            try:
                done = self.run(domain, *args, timeout=max(30.0, timeout / 3))
            except TimeoutError as exc:  # e.g. `topic echo --once` before the first message
                last = str(exc)
            else:
                if done.returncode == 0 and ready(done.stdout):
                    return done.stdout
                last = f"exit {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-2000:]}"
            if time.monotonic() > deadline:
                raise AssertionError(f"`ros2 {' '.join(args)}` not ready in {timeout:g} s: {last}")
            time.sleep(1.0)

    def start(self, domain: int, log: Path, *args: str,
              env: Mapping[str, str] | None = None) -> Launched:  # fmt: skip
        """``ros2 args...`` in the background, its own process group, output to ``log``."""
        handle = log.open("w")
        process = subprocess.Popen(["ros2", *args], stdout=handle, stderr=subprocess.STDOUT,
                                   env=self.env(domain, env), start_new_session=True,
                                   preexec_fn=default_sigint)  # noqa: PLW1509  # fmt: skip
        return Launched(process, log, handle)

    def stop_daemon(self, domain: int) -> None:
        """``ros2 daemon stop`` on ``domain`` (a verb run without --no-daemon may start one)."""
        with contextlib.suppress(Exception):
            self.run(domain, "daemon", "stop", timeout=30)


@dataclass
class Launched:
    """A background ``ros2`` process (``ros2 launch``, ``ros2 run``, ``ros2 topic hz``)."""

    process: subprocess.Popen[bytes]
    log_path: Path
    handle: IO[str]

    def log(self) -> str:
        """Everything it printed so far."""
        if not self.handle.closed:
            self.handle.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        """True while it runs."""
        return self.process.poll() is None

    def wait_for(self, text: str, timeout: float) -> bool:
        """Until ``text`` is in its output (False on timeout, or when it exited without it)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.log():
                return True
            if not self.alive():
                return text in self.log()
            time.sleep(0.2)
        return False

    def wait(self, timeout: float) -> int:
        """Its exit code; TimeoutError when it runs on."""
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{self.process.args} still running after {timeout:g} s") from None

    def interrupt(self, timeout: float = 60.0) -> int:
        """SIGINT to the process alone (as `kill -INT`), wait; the group is killed after."""
        if self.alive():
            self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(timeout=timeout)
        finally:
            self.close()

    def interrupt_group(self) -> None:
        """SIGINT to its whole process group, as Ctrl-C in a terminal (``ros2 run`` forwards
        nothing: its child gets the terminal's SIGINT itself)."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGINT)

    def close(self) -> None:
        """Kill whatever is left of its process group."""
        kill_group(self.process)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=10)
        self.handle.close()


def default_sigint() -> None:
    """Preexec: SIGINT back to its default (a test run from a background job inherits SIG_IGN,
    and then `ros2 launch` and the nodes ignore the SIGINT a test sends)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def kill_group(process: subprocess.Popen[str] | subprocess.Popen[bytes]) -> None:
    """SIGKILL the process group of a child started with ``start_new_session``."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)


def error_lines(text: str) -> list[str]:
    """Lines with an ERROR/FATAL log level or a Python traceback."""
    return [line for line in text.splitlines() if ERROR_LINE.search(line)]


def group_alive(pgid: int) -> bool:
    """True while any process of group ``pgid`` exists."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def running(launched: Launched, timeout: float = 60.0) -> Iterator[Launched]:
    """Interrupt (SIGINT) and reap ``launched`` on the way out."""
    try:
        yield launched
    finally:
        if launched.alive():
            with contextlib.suppress(Exception):
                launched.interrupt(timeout)
        launched.close()


def node_names(listing: str) -> list[str]:
    """Node names of ``ros2 node list`` output."""
    return [line.strip() for line in listing.splitlines() if line.strip().startswith("/")]


def graph_yaml_names(path: Path, drop: Sequence[str] = ()) -> set[str]:
    """``/name`` of every node of a graph YAML file."""
    import yaml

    nodes = yaml.safe_load(path.read_text())["nodes"]
    return {"/" + n["name"] for n in nodes if n["name"] not in drop}
