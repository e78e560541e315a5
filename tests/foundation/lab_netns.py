"""A simulated lab network of private network namespaces (run under ``unshare``).

    unshare --net --map-root-user python lab_netns.py WORKDIR

Each "lab PC" is a network namespace of its own whose one network interface (a veth on a bridge,
the lab's switch, in the outer namespace) carries a loopback address: 127.0.0.2 ``server``
(peers: 127.0.0.3), 127.0.0.3 ``client`` (peers: 127.0.0.2), 127.0.0.4 ``outsider`` (the lab
profile with a peer list naming neither: 127.0.0.5). On the server's host a fourth process,
``local``, has the default localhost profile (127.0.0.1). Separate namespaces because Fast DDS
treats every address of its own machine as local (its whitelist then drops a peer's address):
one address per machine, as in a lab. The namespaces have no route beyond 127.0.0.0/8 and no
interface but these (``route_localnet`` lets the veths carry 127.0.0.0/8).

Each host's profile comes from ``tensegrity_bringup.dds_profile`` exactly as the README tells a
lab to make it. Every 0.3 s the sockets of every process are read from /proc (fd inodes matched
against /proc/PID/net/{udp,tcp,udp6,tcp6}); WORKDIR/report.json gets them with each process's
result and each namespace's addresses.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tensegrity_bringup.dds_profile import lab_dds_profile
from tensegrity_bringup.graph import localhost_dds_profile

HERE = Path(__file__).resolve().parent
HOSTS = {
    "server": ("127.0.0.2", ["127.0.0.3"]),
    "client": ("127.0.0.3", ["127.0.0.2"]),
    "outsider": ("127.0.0.4", ["127.0.0.5"]),
}


def _hex_address(text: str) -> str:
    """``0100007F:1F90`` (or the IPv6 form) → ``127.0.0.1:8080``."""
    addr, port = text.split(":")
    if len(addr) == 8:
        ip = ".".join(str(int(addr[i : i + 2], 16)) for i in (6, 4, 2, 0))
    else:
        words = [addr[i : i + 8] for i in range(0, 32, 8)]
        raw = b"".join(bytes.fromhex(w)[::-1] for w in words)
        ip = raw.hex(":", 2)
    return f"{ip}:{int(port, 16)}"


def sockets_of(pid: int) -> list[dict[str, str]]:
    """Every inet socket ``pid`` holds: protocol, local and remote address."""
    try:
        inodes = set()
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
        out = []
        for proto in ("udp", "tcp", "udp6", "tcp6"):
            lines = Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]
            for line in lines:
                f = line.split()
                if f[9] in inodes:
                    out.append({"proto": proto, "local": _hex_address(f[1]),
                                "remote": _hex_address(f[2])})  # fmt: skip
        return out
    except (FileNotFoundError, ProcessLookupError):
        return []


def _runner(pid: int | None = None) -> Any:
    """``run("ip ...")`` in this namespace, or in the network namespace of ``pid``."""

    def run(command: str) -> str:
        prefix = ["nsenter", "-t", str(pid), "-n"] if pid is not None else []
        done = subprocess.run([*prefix, *command.split()], check=True, capture_output=True)
        return done.stdout.decode()

    return run


def _udp_reaches(sender: int, receiver: int, address: str) -> bool:
    """A datagram from ``sender``'s namespace arrives at ``address`` in ``receiver``'s."""
    listen = ("import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); "
              f"s.bind(('{address}', 7399)); s.settimeout(5); print(s.recvfrom(64)[0].decode())")  # fmt: skip
    server = subprocess.Popen(
        ["nsenter", "-t", str(receiver), "-n", sys.executable, "-c", listen],
        stdout=subprocess.PIPE,
        text=True,
    )
    time.sleep(0.5)
    send = ("import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); "
            f"s.sendto(b'probe', ('{address}', 7399))")  # fmt: skip
    subprocess.run(["nsenter", "-t", str(sender), "-n", sys.executable, "-c", send], check=True)
    out, _ = server.communicate(timeout=10)
    return out.strip() == "probe"


def main() -> None:
    work = Path(sys.argv[1])
    work.mkdir(parents=True, exist_ok=True)
    run = _runner()
    run("ip link set lo up")
    run("ip link add br0 type bridge")
    run("ip link set br0 up")
    stop = work / "stop"
    procs: dict[str, subprocess.Popen[bytes]] = {}
    interfaces: dict[str, str] = {}
    roles = {**HOSTS, "local": ("127.0.0.1", [])}
    for role, (host, peers) in roles.items():
        if role == "local":
            profile = localhost_dds_profile()
            assert profile is not None, "the localhost profile is not installed"
        else:
            profile = work / f"fastdds_{role}.xml"
            profile.write_text(lab_dds_profile(host, peers))
        env = dict(os.environ)
        env.update(
            FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
            FASTDDS_DEFAULT_PROFILES_FILE=str(profile),
            ROS_AUTOMATIC_DISCOVERY_RANGE="SYSTEM_DEFAULT",
            TQD_LAB_HOST=host,
        )
        argv = [sys.executable, str(HERE / "lab_host.py"), role, str(work / f"{role}.json"),
                str(stop)]  # fmt: skip
        ready = work / f"{role}.ready"
        if role == "local":  # a second process on the server's host
            argv = ["nsenter", "-t", str(procs["server"].pid), "-n", *argv]
        else:  # its own namespace; DDS starts once the interface is up
            wait = f'while [ ! -e "{ready}" ]; do sleep 0.05; done; exec "$@"'
            argv = ["unshare", "--net", "sh", "-c", wait, "sh", *argv]
        log = (work / f"{role}.log").open("wb")
        procs[role] = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT)
        if role == "local":
            continue
        pid, veth = procs[role].pid, f"h{host.rsplit('.', 1)[1]}"
        time.sleep(0.2)  # the namespace exists
        run(f"ip link add {veth} type veth peer name b{veth}")
        run(f"ip link set b{veth} master br0")
        run(f"ip link set b{veth} up")
        run(f"ip link set {veth} netns {pid}")
        inside = _runner(pid)
        inside("ip link set lo up")
        inside("ip addr del 127.0.0.1/8 dev lo")
        inside("ip addr add 127.0.0.1/32 dev lo")
        inside("sysctl -qw net.ipv4.conf.all.route_localnet=1")
        inside(f"sysctl -qw net.ipv4.conf.{veth}.route_localnet=1")
        inside(f"ip addr add {host}/24 scope global dev {veth}")
        inside(f"ip link set {veth} up")
        interfaces[role] = inside("ip -o -4 addr")
    interfaces["switch"] = run("ip -o -4 addr")
    # the control: the outsider's namespace does reach the server's address (UDP), so what it
    # does not see it is kept from by the profile, not by a broken network
    reach = _udp_reaches(procs["outsider"].pid, procs["server"].pid, "127.0.0.2")
    for role in HOSTS:
        (work / f"{role}.ready").touch()
    seen: dict[str, set[tuple[str, str, str]]] = {r: set() for r in procs}
    deadline = time.monotonic() + 90.0
    done_at = None
    while time.monotonic() < deadline:
        for role, proc in procs.items():
            for s in sockets_of(proc.pid):
                seen[role].add((s["proto"], s["local"], s["remote"]))
        progress = work / "client.json.progress"
        if done_at is None and progress.exists():
            try:
                p = json.loads(progress.read_text())
            except ValueError:
                p = {}
            if p.get("messages", 0) >= 5 and p.get("answer"):
                done_at = time.monotonic()
        # the outsiders get as long as the client took, and 5 s more, to hear anything
        if done_at is not None and time.monotonic() > done_at + 5.0:
            break
        time.sleep(0.3)
    stop.touch()
    results: dict[str, Any] = {}
    for role, proc in procs.items():
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        path = work / f"{role}.json"
        results[role] = json.loads(path.read_text()) if path.exists() else None
    report = {
        "interfaces": interfaces,
        "hosts": {r: h for r, (h, _) in roles.items()},
        "results": results,
        "sockets": {r: sorted(list(s)) for r, s in seen.items()},
        "returncodes": {r: p.returncode for r, p in procs.items()},
        "outsider_reaches_server": reach,
    }
    (work / "report.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
