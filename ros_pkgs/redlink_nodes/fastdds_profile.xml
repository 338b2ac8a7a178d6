<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS defaults for every redlink process: redlink_nodes.ros_env sets
  FASTRTPS_DEFAULT_PROFILES_FILE to this file unless the caller already names one. ROS QoS
  (reliability, durability, depth) still comes from the code; only discovery and repair
  timing are set here.

  With Fast DDS's defaults (a participant announces itself every 3 s after 5 initial
  announcements 100 ms apart; a reliable writer sends a heartbeat every 3 s) two processes
  started together sometimes discover each other only ~3 s later, and a message a reader
  dropped is repaired only at the writer's next heartbeat. A lockstep run publishes more
  than its 1000 messages of transient-local history in that time: the recorder lost the
  first 100-800 messages of some topics in about 3 runs in 8 on the 2 shared cores under
  load. With announcements every 250 ms and heartbeats every 50 ms: none in 26.

  Heartbeat piggyback is off: by default a reliable writer appends a HEARTBEAT to every
  DATA it sends, and every reader answers each one with an ACKNACK, so each message costs
  a second packet the other way and a wake-up of the writer's process. The periodic 50 ms
  heartbeat still repairs losses. Measured on the 4R lockstep run (bench/bench_stack.py,
  docs/performance.md): CPU over the five processes 12.0 -> 10.3 s for 4 s simulated.

  NACK suppression of 10 ms instead of 0: a reliable writer marks each sample it sends to
  a reader in another process "underway" and restarts a timer of this duration; when the
  timer fires (Fast DDS's event thread, dds.ev.0) it turns the underway samples into
  unacknowledged ones, so that a NACK for them is answered. With 0 the timer fired after
  every message to every such reader: that thread took 12 % of a core in the real-time
  control loop's process, 3 % with 10 ms. A reader only NACKs in answer to a heartbeat
  (every 50 ms, piggyback off), so a lost sample is still repaired by the next
  heartbeat. Measured in alternating pairs (docs/performance.md): 4R lockstep,
  multi-process, CPU of the five processes 9.3-9.8 -> 8.3-8.7 s for 5 s simulated.

  Loopback and shared memory only. Fast DDS's builtin transports bind every UDP socket
  on 0.0.0.0 (and a sending socket on each interface's address): any host that can reach
  the machine and names its address as a unicast peer discovers the nodes and gets their
  data, whatever ROS_AUTOMATIC_DISCOVERY_RANGE says (that variable limits where discovery
  is announced, not who may answer). Here the builtin transports are replaced by shared
  memory (same-host traffic) and a UDPv4 transport allowed on 127.0.0.1 only, and the
  discovery (metatraffic) locator and the initial peer are 127.0.0.1 too: no multicast
  locator, no socket on another address. (Fast DDS still sends its participant
  announcements to the multicast group as well, from the 127.0.0.1 sockets with
  IP_MULTICAST_IF 127.0.0.1 and TTL 1: out of lo only.) ros_env sets ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
  with this file, because LOCALHOST makes rmw_fastrtps add an "any address" discovery
  locator, for which Fast DDS opens a second, unrestricted UDP transport (0.0.0.0 and the
  external address again: checked with strace and /proc/<pid>/net/udp); with SUBNET rmw
  leaves the locators of this file alone. maxInitialPeersRange 32: the initial peer is
  tried at the discovery ports of participants 0..31 on 127.0.0.1 (a run has 6-8).
  The multi-host variant (REDLINK_DDS_INTERFACE, redlink_nodes.ros_env) is generated
  from this file: the same settings, the given address added to the allow list, and
  Fast DDS's own multicast discovery on the allowed interfaces.
  Tests: tests/ros/test_loopback_only.py.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>redlink_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>redlink_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="redlink_default_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>redlink_shm</transport_id>
        <transport_id>redlink_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
        <discovery_config>
          <leaseDuration><sec>10</sec><nanosec>0</nanosec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
          <initialAnnouncements><count>10</count><period><sec>0</sec><nanosec>100000000</nanosec></period></initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <publisher profile_name="redlink_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      <nackSupressionDuration><sec>0</sec><nanosec>10000000</nanosec></nackSupressionDuration>
    </times>
    <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
  </publisher>
</profiles>
