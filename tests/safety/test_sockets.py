"""Nothing of a running simulated graph listens or sends beyond 127.0.0.1 (psutil over every
process of the graph, with the environment file's Fast DDS profile)."""

from __future__ import annotations

import ipaddress
import subprocess
import time

import psutil
import pytest
from harness import reserve_domain_id, resolve_executable, ros_environment, wait_until
from sim.sim_clients import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def inet_sockets(pids: set[int]) -> dict[int, list]:
    out: dict[int, list] = {}
    for pid in pids:
        try:
            out[pid] = psutil.Process(pid).net_connections(kind="inet")
        except psutil.NoSuchProcess:
            continue
    return out


def beyond_loopback(address: str) -> bool:
    return not ipaddress.ip_address(address).is_loopback


def test_no_socket_of_the_simulated_graph_is_bound_beyond_loopback(tmp_path):
    exe = resolve_executable("tensegrity_bringup", "graph")
    qtm, live = free_port(), free_port()
    argv = [
        str(exe),
        "--log-dir", str(tmp_path / "logs"),
        "-p", f"sim_lab.qtm_port:={qtm}", "-p", f"qtm_bridge.port:={qtm}",
        "-p", f"live_view.port:={live}",
        "-p", f"map_elites.results_dir:={tmp_path / 'results'}",
        "-p", "map_elites.experiment_id:=sockets", "-p", "map_elites.duration:=2.0",
    ]  # fmt: skip
    with reserve_domain_id() as domain:
        env = ros_environment(domain)
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
        assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_localhost.xml")
        graph = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True
        )
        try:
            root = psutil.Process(graph.pid)
            # Running for real: the planner finished a trial (every node took part in it).
            logs = tmp_path / "logs" / "map_elites.log"
            assert wait_until(
                lambda: logs.exists() and "[1/" in logs.read_text(errors="replace"), 150.0
            ), graph.poll()
            pids = {graph.pid} | {c.pid for c in root.children(recursive=True)}
            names = {psutil.Process(p).name() for p in pids if psutil.pid_exists(p)}
            assert "dbus-daemon" in names and len(pids) >= 9, names
            sockets = inet_sockets(pids)
            wide = [
                (psutil.Process(pid).cmdline()[0].rsplit("/", 1)[-1], s.type.name, s.laddr, s.raddr)
                for pid, conns in sockets.items()
                for s in conns
                if (s.laddr and beyond_loopback(s.laddr.ip))
                or (s.raddr and beyond_loopback(s.raddr.ip))
            ]
            total = sum(len(c) for c in sockets.values())
            print(f"{total} inet sockets in {len(sockets)} processes; beyond 127.0.0.1: {wide}")
            assert total > 20  # DDS, QTM RT, live view: the check saw the real sockets
            assert wide == []
        finally:
            graph.send_signal(2)
            try:
                graph.wait(90)
            except subprocess.TimeoutExpired:
                graph.kill()
                graph.wait(10)
            time.sleep(0.1)
