"""The lab network's Fast DDS profile (issue 27, "across machines"): tensegrity_bringup.dds_profile.

ROS-free checks of the generated XML, then the profile at work: rclpy processes on "lab PCs"
127.0.0.2 / 127.0.0.3 / 127.0.0.4, each a network namespace of its own (tests/foundation/
lab_netns.py, under ``unshare``), exchange a topic and a service through it when they list each
other, and a host listed by neither side, or a process with the default localhost profile, never
meets them. Every socket they open is read from /proc and must be bound to their own address.
"""

from __future__ import annotations

import ipaddress
import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from harness import reserve_domain_id, ros_environment

from tensegrity_bringup.dds_profile import lab_dds_profile, main

HERE = Path(__file__).resolve().parent
NS = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def addresses(root: ET.Element, path: str) -> list[str]:
    return [a.text or "" for a in root.findall(path, NS)]


def test_profile_binds_the_host_and_lists_its_peers() -> None:
    root = ET.fromstring(lab_dds_profile("192.168.10.11", ["192.168.10.12", "192.168.10.13"]))
    udp = root.find(".//d:transport_descriptor", NS)
    assert udp is not None and udp.findtext("d:type", namespaces=NS) == "UDPv4"
    assert addresses(udp, "d:interfaceWhiteList/d:address") == ["192.168.10.11"]
    assert len(root.findall(".//d:transport_descriptor", NS)) == 1  # no shared memory
    rtps = root.find(".//d:participant/d:rtps", NS)
    assert rtps is not None
    assert rtps.findtext("d:useBuiltinTransports", namespaces=NS) == "false"
    builtin = ".//d:builtin/"
    assert addresses(rtps, builtin + "d:metatrafficUnicastLocatorList//d:address") == [
        "192.168.10.11"
    ]
    assert addresses(rtps, builtin + "d:initialPeersList//d:address") == [
        "192.168.10.11",
        "192.168.10.12",
        "192.168.10.13",
    ]
    assert addresses(rtps, "d:defaultUnicastLocatorList//d:address") == ["192.168.10.11"]
    assert not root.findall(".//d:metatrafficMulticastLocatorList", NS)
    assert not root.findall(".//d:defaultMulticastLocatorList", NS)


@pytest.mark.parametrize(
    ("host", "peers", "message"),
    [
        ("lab-pc-1", [], "host 'lab-pc-1' is not an IPv4 address"),
        ("192.168.10.11", ["192.168.10.300"], "peer '192.168.10.300' is not an IPv4 address"),
        ("192.168.10.11", ["192.168.10.11"], "peer 192.168.10.11 is this host's own address"),
        ("192.168.10.11", ["10.0.0.2", "10.0.0.2"], "peer 10.0.0.2 is listed twice"),
        ("0.0.0.0", [], "host 0.0.0.0 must be one host's unicast address"),
        ("192.168.10.11", ["239.255.0.1"], "peer 239.255.0.1 must be one host's unicast"),
    ],
)
def test_bad_addresses_are_named(host: str, peers: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        lab_dds_profile(host, peers)


def test_command_line_writes_the_profile_or_names_the_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lab.xml"
    main(["--host", "10.1.0.5", "--peer", "10.1.0.6", "-o", str(out)])
    assert out.read_text() == lab_dds_profile("10.1.0.5", ["10.1.0.6"])
    with pytest.raises(SystemExit) as exc:
        main(["--host", "10.1.0.5", "--peer", "10.1.0.5"])
    assert exc.value.code == 2
    assert "peer 10.1.0.5 is this host's own address" in capsys.readouterr().err


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_two_lab_hosts_talk_through_the_profile_and_nobody_else(tmp_path: Path) -> None:
    unshare = shutil.which("unshare")
    if unshare is None or shutil.which("ip") is None or shutil.which("nsenter") is None:
        pytest.fail("this test needs unshare, nsenter (util-linux) and ip (iproute2)")
    work = tmp_path / "lab"
    with reserve_domain_id() as domain:
        env = ros_environment(domain)
        argv = [unshare, "--net", "--map-root-user", sys.executable, str(HERE / "lab_netns.py")]
        done = subprocess.run(
            [*argv, str(work)],
            check=False,
            env=env,
            capture_output=True,
            text=True,
            timeout=200,
        )
    assert done.returncode == 0, (done.stdout, done.stderr[-3000:])
    report = json.loads((work / "report.json").read_text())
    logs = {r: (work / f"{r}.log").read_text(errors="replace")[-2000:] for r in report["hosts"]}
    results = report["results"]
    assert all(results.values()) and set(report["returncodes"].values()) == {0}, logs

    # --- the two listed hosts: a topic and a service across "machines"
    client, server = results["client"], results["server"]
    assert client["n_messages"] >= 5, logs
    assert set(client["messages"]) == {"chatter from 127.0.0.2"}
    assert client["answer"] == {"success": True, "message": "set by 127.0.0.2"}
    assert {"lab_server", "lab_client"} <= set(server["nodes"]) & set(client["nodes"])

    # --- isolation: a host in neither list, and the default profile on the server's own host
    assert report["outsider_reaches_server"], "control: the outsider's network reaches the server"
    for role in ("outsider", "local"):
        seen = results[role]
        assert seen["nodes"] == [f"lab_{role}"], (role, seen["nodes"])
        assert seen["n_messages"] == 0 and not seen["service_seen"], role
    for role in ("server", "client"):
        assert not {"lab_outsider", "lab_local"} & set(results[role]["nodes"]), role

    # --- every socket of every process on its own host's address; nothing else anywhere
    for role, host in report["hosts"].items():
        sockets = report["sockets"][role]
        assert len(sockets) >= 2, (role, sockets)  # the check saw DDS's real sockets
        local = {s[1].rsplit(":", 1)[0] for s in sockets}
        assert local == {host}, (role, sockets)
        for _, _, remote in sockets:
            ip = ipaddress.ip_address(remote.rsplit(":", 1)[0])
            assert ip.is_unspecified or ip in ipaddress.ip_network("127.0.0.0/8"), (role, remote)
    for role, text in report["interfaces"].items():
        for line in text.splitlines():
            address = ipaddress.ip_interface(line.split()[3])
            assert address.ip in ipaddress.ip_network("127.0.0.0/8"), (role, line)
