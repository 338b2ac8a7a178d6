"""The domain is closed to the network by default (issue 12, "loopback only, for real").

Trial against the old profile: every participant bound its UDP sockets on 0.0.0.0, and a
participant naming the machine's external address as its unicast peer found every node
and received ``/clock``. Now:

- every process of a ``redlink run`` binds its sockets on 127.0.0.1 only (read from
  ``/proc/<pid>/net/{udp,tcp}`` and the process's socket inodes, as ``ss -lunp`` does);
  the same listing of a node under Fast DDS's builtin transports shows 0.0.0.0, so the
  check can fail;
- a participant in another process whose own Fast DDS profile names an address of a
  non-loopback interface as its initial peer discovers no node and gets no ``/clock``;
  with the run opened to that interface (``REDLINK_DDS_INTERFACE``) the same participant
  finds them all, so the probe can succeed. These two run in a network namespace made for
  the test (a veth pair with a TEST-NET-2 address), so that nothing reaches a real network.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from redlink_nodes.ros_env import FASTDDS_PROFILE
from stack_runs import cmdline, start_long_run

#: Nodes of report_two_link's lockstep run (no resolver) besides the recorder.
RUN_NODES = {"recorder", "trajectory_generator", "computed_torque_controller", "manipulator_sim"}
NETNS_ADDRESS = "198.51.100.1"     # TEST-NET-2 (RFC 5737): never routed anywhere


def inet_sockets(pid: int) -> list[tuple[str, str, int]]:
    """(protocol, local address, port) of every IPv4/IPv6 UDP and TCP socket ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    found = []
    for proto in ("udp", "tcp", "udp6", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if int(fields[9]) not in inodes:
                continue
            host, port = fields[1].split(":")
            if len(host) == 8:
                address = socket.inet_ntop(socket.AF_INET, struct.pack("<I", int(host, 16)))
            else:
                address = socket.inet_ntop(socket.AF_INET6, b"".join(
                    struct.pack("<I", int(host[i:i + 8], 16)) for i in range(0, 32, 8)))
            found.append((proto, address, int(port, 16)))
    return found


def module_of(command: str) -> str:
    """The ``-m`` module of a command line (the node a process runs)."""
    words = command.split()
    return words[words.index("-m") + 1] if "-m" in words[:-1] else command[:60]


def not_loopback(sockets) -> list:
    return [s for s in sockets if s[1] not in ("127.0.0.1", "::1")]


def test_every_process_of_a_run_binds_loopback_only(procs, run_dir, domain_id, wait_until):
    launcher, _bags, names = start_long_run(procs, run_dir, domain_id, wait_until, "/joint_states")
    try:
        # Recording means every participant is up and matched: its sockets are open.
        # The launcher too: it holds its claim on the domain (an explicit --domain-id) while the run lasts.
        listing = {f"{pid} {module_of(cmdline(pid))}": inet_sockets(pid) for pid in [*names, launcher.pid]}
        assert all(listing.values()), listing          # each holds sockets: the listing sees them
        wrong = {proc: not_loopback(s) for proc, s in listing.items() if not_loopback(s)}
        assert not wrong, f"sockets beyond loopback: {wrong}"
    finally:
        launcher.stop()


NODE = """
import sys, time, rclpy
rclpy.init()
node = rclpy.create_node("socket_check")
print("node up", flush=True)
time.sleep(60)
"""


def test_the_listing_sees_a_node_on_fast_dds_defaults(procs, run_dir, ros_env, wait_until):
    """The control: the old profile (timing only, builtin transports) under LOCALHOST."""
    ET.register_namespace("", "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles")
    tree = ET.parse(FASTDDS_PROFILE)
    root = tree.getroot()
    for parent in root.iter():
        for child in list(parent):
            if child.tag.split("}")[1] in ("transport_descriptors", "userTransports", "useBuiltinTransports",
                                           "metatrafficUnicastLocatorList", "initialPeersList"):
                parent.remove(child)
        if parent.get("profile_name") == "redlink_default_participant":
            parent.set("profile_name", "builtin_transports")
    old = run_dir / "old_profile.xml"
    tree.write(old)
    script = run_dir / "node.py"
    script.write_text(NODE)
    env = dict(ros_env, FASTRTPS_DEFAULT_PROFILES_FILE=str(old), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    p = procs.start_python([script], env=env)
    wait_until(lambda: "node up" in p.stdout() or not p.alive(), message="the node to start")
    assert any(s[1] == "0.0.0.0" for s in inet_sockets(p.pid)), inet_sockets(p.pid)
    p.kill()


# ------------------------------------------------------------------ outside peer
PROBE_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>probe_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>{address}</address></interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="outside_probe" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>probe_udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>{address}</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>{address}</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
"""

PROBE = """
import json, sys, time, rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
rclpy.init()
node = rclpy.create_node("outside_probe")
clock = []
node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec), QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
expected = set(json.loads(sys.argv[2]))
deadline = time.monotonic() + float(sys.argv[1])
seen = set()
while time.monotonic() < deadline and not (expected <= seen and clock):
    rclpy.spin_once(node, timeout_sec=0.1)
    seen |= {n for n in node.get_node_names() if n != "outside_probe"}
print(json.dumps({"nodes": sorted(seen), "clock_messages": len(clock)}), flush=True)
"""

#: How long the probe watches a run it cannot see: the nodes announce themselves every
#: 0.25 s and a participant that can reach them finds them in about a second.
WATCH = 8.0


@pytest.fixture
def netns():
    """A network namespace with loopback and a veth pair, one end at NETNS_ADDRESS: an
    'external' interface whose traffic never leaves the namespace. Removed afterwards."""
    name = f"rlk_test_{os.getpid()}"
    steps = [["ip", "netns", "add", name], ["ip", "-n", name, "link", "set", "lo", "up"],
             ["ip", "-n", name, "link", "add", "rlk0", "type", "veth", "peer", "name", "rlk1"],
             ["ip", "-n", name, "addr", "add", f"{NETNS_ADDRESS}/24", "dev", "rlk0"],
             ["ip", "-n", name, "link", "set", "rlk0", "up"], ["ip", "-n", name, "link", "set", "rlk1", "up"]]
    for step in steps:
        done = subprocess.run(step, capture_output=True, text=True)
        if done.returncode != 0:
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
            if step is steps[0]:
                reason = f"cannot create a network namespace ({done.stderr.strip()}); needs root / CAP_NET_ADMIN"
                print(reason, file=sys.stderr)
                pytest.skip(reason)
            pytest.fail(f"{' '.join(step)}: {done.stderr}")
    yield name
    subprocess.run(["ip", "netns", "del", name], capture_output=True)


def _probe_a_run(procs, run_dir, domain_id, wait_until, ros_env, netns, open_to: str | None):
    prefix = ["ip", "netns", "exec", netns]
    env = dict(ros_env)
    if open_to:
        env["REDLINK_DDS_INTERFACE"] = open_to
    launcher, _bags, _names = start_long_run(procs, run_dir, domain_id, wait_until, "/joint_states",
                                             start={"prefix": prefix, "env": env})
    profile = run_dir / "probe_profile.xml"
    profile.write_text(PROBE_PROFILE.format(address=NETNS_ADDRESS))
    script = run_dir / "probe.py"
    script.write_text(PROBE)
    probe_env = dict(ros_env, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    probe = procs.start_python([script, WATCH, json.dumps(sorted(RUN_NODES))], env=probe_env, prefix=prefix)
    try:
        assert probe.wait(timeout=WATCH + 60) == 0, probe.output()
        assert launcher.alive(), launcher.output()     # the run went on while the probe watched
    finally:
        launcher.stop()
    return json.loads(probe.stdout().strip().splitlines()[-1])


def test_a_peer_on_the_external_address_discovers_nothing(procs, run_dir, domain_id, wait_until, ros_env, netns):
    seen = _probe_a_run(procs, run_dir, domain_id, wait_until, ros_env, netns, open_to=None)
    assert seen == {"nodes": [], "clock_messages": 0}, seen


def test_a_run_opened_to_the_interface_is_discovered_there(procs, run_dir, domain_id, wait_until, ros_env, netns):
    """REDLINK_DDS_INTERFACE=rlk0: the multi-host profile; the same probe finds every node."""
    seen = _probe_a_run(procs, run_dir, domain_id, wait_until, ros_env, netns, open_to="rlk0")
    assert RUN_NODES <= set(seen["nodes"]) and seen["clock_messages"] > 0, seen
