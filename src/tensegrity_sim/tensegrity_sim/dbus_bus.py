"""A private `dbus-daemon` standing in for the D-Bus system bus of the simulated lab.

The stock system bus policy refuses to let anyone own `org.bluez` (no bluez package here), so the
lab runs its own daemon with a custom config: a unix socket, EXTERNAL auth, a policy that allows
own/send/receive, and raised limits. Clients reach it through
`DBUS_SYSTEM_BUS_ADDRESS=unix:path=<socket>`.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

DBUS_DAEMON = "dbus-daemon"
PR_SET_PDEATHSIG = 1
try:  # loaded before any fork: the preexec hook only calls into it
    _LIBC: ctypes.CDLL | None = ctypes.CDLL("libc.so.6", use_errno=True)
except OSError:
    _LIBC = None


def _die_with_parent() -> None:
    """Preexec hook: the daemon is killed when the lab process dies, even by SIGKILL."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


_CONFIG = """<!DOCTYPE busconfig PUBLIC "-//freedesktop//DTD D-Bus Bus Configuration 1.0//EN"
 "http://www.freedesktop.org/standards/dbus/1.0/busconfig.dtd">
<busconfig>
  <type>custom</type>
  <listen>unix:path={socket}</listen>
  <auth>EXTERNAL</auth>
  <policy context="default">
    <allow user="*"/>
    <allow own="*"/>
    <allow send_type="method_call"/>
    <allow send_type="signal"/>
    <allow send_type="method_return"/>
    <allow send_type="error"/>
    <allow receive_type="method_call"/>
    <allow receive_type="signal"/>
    <allow receive_type="method_return"/>
    <allow receive_type="error"/>
  </policy>
  <limit name="max_incoming_bytes">1000000000</limit>
  <limit name="max_outgoing_bytes">1000000000</limit>
  <limit name="max_message_size">100000000</limit>
  <limit name="max_connections_per_user">10000</limit>
  <limit name="max_pending_service_starts">10000</limit>
  <limit name="max_names_per_connection">1000</limit>
  <limit name="max_match_rules_per_connection">100000</limit>
  <limit name="max_replies_per_connection">100000</limit>
  <limit name="reply_timeout">60000</limit>
</busconfig>
"""


class DbusDaemonError(RuntimeError):
    """The private dbus-daemon could not be started."""


class DbusDaemon:
    """A private `dbus-daemon` child process listening on a unix socket."""

    def __init__(self, socket_path: Path) -> None:
        self.socket_path = Path(socket_path)
        self._process: subprocess.Popen[bytes] | None = None
        self._config_dir: Path | None = None
        self.address = ""

    def start(self, timeout: float = 5.0) -> str:
        """Start the daemon; return its bus address (`unix:path=...`)."""
        if self._process is not None:
            return self.address
        exe = shutil.which(DBUS_DAEMON) or ("/usr/bin/" + DBUS_DAEMON)
        if not Path(exe).exists():
            raise DbusDaemonError(
                "dbus-daemon not found: install the Debian package 'dbus' (apt-get install dbus)"
            )
        if len(str(self.socket_path)) > 100:
            raise DbusDaemonError(f"unix socket path too long (> 100 chars): {self.socket_path}")
        self.socket_path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            self.socket_path.unlink()
        self._config_dir = Path(tempfile.mkdtemp(prefix="tqd_dbus_"))
        config = self._config_dir / "bus.conf"
        config.write_text(_CONFIG.format(socket=self.socket_path))
        self._process = subprocess.Popen(
            [exe, f"--config-file={config}", "--nofork", "--nopidfile", "--print-address=1"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,  # an unread pipe could fill and block the daemon
            preexec_fn=_die_with_parent,  # noqa: PLW1509 (only prctl runs in the child)
            # Its own process group: a supervisor's SIGINT to the lab's group must not end the
            # bus under the lab (the BLE struts would log a lost bus); the lab stops it last,
            # and PR_SET_PDEATHSIG still ends it when the lab dies.
            process_group=0,
        )
        assert self._process.stdout is not None
        ready, _, _ = select.select([self._process.stdout], [], [], timeout)
        line = self._process.stdout.readline().decode().strip() if ready else ""
        if not line.startswith("unix:"):
            code = self._process.poll()
            self.stop()
            raise DbusDaemonError(f"dbus-daemon did not start: {line!r} (exit code {code})")
        deadline = time.monotonic() + timeout
        while not self.socket_path.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        self.address = f"unix:path={self.socket_path}"
        return self.address

    @property
    def pid(self) -> int | None:
        """PID of the daemon while it runs."""
        return self._process.pid if self._process is not None else None

    def stop(self) -> None:
        """Kill the daemon and remove its socket and config."""
        process, self._process = self._process, None
        if process is not None:
            process.terminate()
            try:
                process.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=3.0)
            for stream in (process.stdout, process.stderr):
                if stream is not None:
                    stream.close()
        with contextlib.suppress(FileNotFoundError):
            self.socket_path.unlink()
        if self._config_dir is not None:
            shutil.rmtree(self._config_dir, ignore_errors=True)
            self._config_dir = None
        self.address = ""

    def __enter__(self) -> DbusDaemon:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def bus_environment(address: str) -> dict[str, str]:
    """Environment entries that point bleak (and any D-Bus client) at the private bus."""
    env = {"DBUS_SYSTEM_BUS_ADDRESS": address}
    if os.environ.get("DBUS_SESSION_BUS_ADDRESS") is None:
        env["DBUS_SESSION_BUS_ADDRESS"] = address
    return env
