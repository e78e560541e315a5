<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (2.14, the Jazzy wheels') profile of the simulated lab: nothing of ROS listens or sends
  beyond this machine. Every UDP socket is bound to 127.0.0.1 (interfaceWhiteList), the builtin
  transports are off (their sockets bind the wildcard address), discovery is unicast to 127.0.0.1 only (no
  multicast group is joined), shared memory carries local traffic.

  Use it with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (set by .tqd-env.sh, tests/harness.py
  and the graph/demo supervisor): with LOCALHOST, rmw_fastrtps adds a transport of its own whose
  output sockets bind the wildcard address and the host's address whatever this profile says.

  A real lab whose nodes run on several hosts uses a copy with the lab network's interface added
  to the whitelist and the other hosts as initial peers (README, "Networking").
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>tqd_udp_localhost</transport_id>
        <type>UDPv4</type>
        <!-- unicast discovery pings participant ids 0..N-1 on 127.0.0.1: room for every node
             of a graph plus tools and tests on one domain (the default 4 is too few) -->
        <maxInitialPeersRange>40</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>tqd_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="tqd_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>tqd_udp_localhost</transport_id>
          <transport_id>tqd_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <!-- a unicast metatraffic list and no multicast one: discovery without multicast -->
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
