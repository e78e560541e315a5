r"""Fast DDS profile of a lab network: this host's address and an explicit list of peer hosts.

The lab variant of ``config/fastdds_localhost.xml`` (README, "Networking"), ROS-free::

    lab_dds_profile --host 192.168.10.11 --peer 192.168.10.12 --peer 192.168.10.13 \
        -o ~/fastdds_lab.xml
    export FASTRTPS_DEFAULT_PROFILES_FILE=~/fastdds_lab.xml   # before sourcing .tqd-env.sh
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT        # the profile defines the range

What the profile promises (``tests/foundation/test_lab_dds_profile.py`` checks each point with
every "host" on its own loopback address):

* every UDP socket of the process is bound to ``host`` (``interfaceWhiteList``; the builtin
  transports, whose sockets bind the wildcard address, are off; no shared memory, so processes
  of two "hosts" on one machine still meet through their addresses);
* discovery is unicast (Simple Participant Discovery with ``initialPeersList``): announcements
  go to ``host`` itself (the other nodes of this host) and to each listed peer, to participant
  ids ``0..max_participants-1``; no multicast group is joined, no address outside the list is
  contacted;
* it meets the participants of listed peers and of hosts that list it, and no other: a host
  neither listing nor listed by this one never discovers it (unicast discovery has no
  broadcast to be heard by).

The peer list is not access control: a host that lists this one is answered. Authentication
needs SROS2 (README), which the PyPI wheels cannot provide.
"""

from __future__ import annotations

import argparse
import ipaddress
import sys
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import escape

DEFAULT_MAX_PARTICIPANTS = 40


def _address(role: str, text: str) -> ipaddress.IPv4Address:
    try:
        address = ipaddress.IPv4Address(text.strip())
    except ValueError as exc:
        raise ValueError(f"{role} {text!r} is not an IPv4 address") from exc
    if address.is_multicast or address.is_unspecified or str(address) == "255.255.255.255":
        raise ValueError(f"{role} {address} must be one host's unicast address")
    return address


def check_addresses(host: str, peers: Sequence[str]) -> tuple[str, list[str]]:
    """Validated ``host`` and ``peers`` (ValueError naming the bad one, before any file)."""
    own = _address("host", host)
    seen: list[ipaddress.IPv4Address] = []
    for text in peers:
        peer = _address("peer", text)
        if peer == own:
            raise ValueError(f"peer {peer} is this host's own address")
        if peer in seen:
            raise ValueError(f"peer {peer} is listed twice")
        seen.append(peer)
    return str(own), [str(p) for p in seen]


def _locator(address: str) -> str:
    return f"<locator><udpv4><address>{escape(address)}</address></udpv4></locator>"


def lab_dds_profile(
    host: str, peers: Sequence[str], max_participants: int = DEFAULT_MAX_PARTICIPANTS
) -> str:
    """The profile's XML for ``host`` meeting ``peers`` (see the module docstring)."""
    own, others = check_addresses(host, peers)
    if not 1 <= max_participants <= 120:
        raise ValueError(f"max_participants must be 1..120, got {max_participants}")
    peer_locators = "\n".join(f"            {_locator(a)}" for a in [own, *others])
    listed = ", ".join(others) if others else "none"
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the lab host {own} (peers: {listed}), written by
  tensegrity_bringup.dds_profile (lab_dds_profile). Every UDP socket is bound to {own};
  discovery is unicast to this host and the listed peers only (no multicast); no shared memory.
  Use with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (LOCALHOST or SUBNET make rmw_fastrtps
  add sockets of its own on the wildcard address).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>tqd_udp_lab</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>{max_participants}</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>{escape(own)}</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="tqd_lab" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>tqd_udp_lab</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            {_locator(own)}
          </metatrafficUnicastLocatorList>
          <initialPeersList>
{peer_locators}
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          {_locator(own)}
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def main(argv: list[str] | None = None) -> None:
    """Command line: write the profile of one lab host."""
    parser = argparse.ArgumentParser(prog="lab_dds_profile", description=__doc__.split("\n")[0])
    parser.add_argument("--host", required=True, help="this host's address on the lab network")
    parser.add_argument(
        "--peer", action="append", default=[], help="another lab host's address (repeatable)"
    )
    parser.add_argument(
        "--max-participants",
        type=int,
        default=DEFAULT_MAX_PARTICIPANTS,
        help="participant ids probed per host (ROS nodes per process: one participant each)",
    )
    parser.add_argument("-o", "--output", type=Path, help="file to write (default: stdout)")
    args = parser.parse_args(argv)
    try:
        text = lab_dds_profile(args.host, args.peer, args.max_participants)
    except ValueError as exc:
        parser.exit(2, f"lab_dds_profile: {exc}\n")
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
        print(f"wrote {args.output} (host {args.host}, peers {', '.join(args.peer) or 'none'})")


if __name__ == "__main__":
    main()
