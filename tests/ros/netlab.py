"""Several "hosts" on this machine, joined by an impaired network (issue 16, part 3).

Each host is a network namespace with its own loopback, its own ``/dev/shm`` (a private
tmpfs in its own mount namespace, so Fast DDS's shared-memory transport cannot carry data
between hosts) and its own ``/etc/machine-id``; its only way out is a TUN device with an
address on a subnet of the test's own (``10.213.<k>.<host>/24``, never routed anywhere).

The network between them is :func:`relay`: it makes the hosts, then runs the forwarder
(``netlab_relay.c``, compiled with the system's ``cc`` on first use) on their TUN devices,
which reads every IPv4 packet a host sends and writes it into the TUN device of the host
it is addressed to (multicast and broadcast to every other host, as a switch would), after
the condition's impairment: a delay, a jitter, a loss rate and a reordering rate, applied
to each packet on each crossing (each direction), with a seeded random generator.

Why not veth pairs and ``tc netem``: the kernel of this machine (and of CI, the same image)
has no ``sch_netem`` (``tc qdisc add ... netem`` answers "Specified qdisc kind is
unknown"; there is no ``modprobe`` and no module tree), so the impairment is done where
``netem`` would do it, one layer up, in user space. What that costs: every packet between
hosts crosses one more process (its packets and CPU time in :meth:`Network.stats`), so the
figures are for this emulated network, not for a wire. The forwarder runs under
SCHED_FIFO above the stack's real-time threads (a wire does not wait for the hosts' CPUs),
and is C because the same loop in Python took ~40 µs of CPU per packet: at that priority
60 % of a core, taken from the real-time control loop it was measuring.

Semantics, as ``netem``'s: ``delay_ms`` ± ``jitter_ms`` (uniform) before delivery, so jitter
reorders packets by itself; ``loss`` drops a packet with that probability; ``reorder``
sends that fraction of packets at once (no delay), ahead of the delayed ones.

Use (root only)::

    with Network(["sim", "planner", "recorder"], Condition(delay_ms=1, loss=0.01)) as net:
        subprocess.run(net.prefix("sim") + ["ip", "-brief", "address"])
        net.address("sim")      # '10.213.<k>.1'
        net.stats()             # packets forwarded / dropped per host

``python netlab.py --help`` runs the relay by hand (what :class:`Network` starts).
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

TUNSETIFF = 0x400454CA
IFF_TUN, IFF_NO_PI = 0x0001, 0x1000
NETNS_ETC = Path("/etc/netns")
#: The forwarding loop (C: the same loop in Python cost ~40 µs of CPU per packet, see there).
RELAY_SOURCE = Path(__file__).resolve().parent / "netlab_relay.c"
#: SCHED_FIFO priority of the relay: above the stack's real-time threads (redlink's
#: sim.realtime_priority is 50), as a network's own hardware is not starved by the hosts.
RELAY_PRIORITY = 70


@dataclasses.dataclass(frozen=True)
class Condition:
    """One network condition, applied to every packet on every crossing between hosts."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0        # probability of dropping a packet, [0, 1)
    reorder: float = 0.0     # probability of sending a packet at once, ahead of the delayed
    seed: int = 1

    def __post_init__(self):
        for name in ("delay_ms", "jitter_ms"):
            value = getattr(self, name)
            if not (value >= 0.0 and value < 10_000):
                raise ValueError(f"Condition.{name} = {value!r} is not allowed: expected 0 <= {name} < 10000")
        for name in ("loss", "reorder"):
            value = getattr(self, name)
            if not (0.0 <= value < 1.0):
                raise ValueError(f"Condition.{name} = {value!r} is not allowed: expected a probability in [0, 1)")

    def label(self) -> str:
        parts = [f"delay {self.delay_ms:g} ms"] if self.delay_ms else []
        parts += [f"jitter {self.jitter_ms:g} ms"] if self.jitter_ms else []
        parts += [f"loss {self.loss:.0%}"] if self.loss else []
        parts += [f"reorder {self.reorder:.0%}"] if self.reorder else []
        return ", ".join(parts) or "no impairment"


def namespaces_refused() -> str | None:
    """Why this machine cannot make the hosts (None when it can): not root, no ``ip``, no
    TUN device, or a kernel that refuses network namespaces."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    for tool in ("ip", "nsenter", "unshare", "mount", "cc"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    if not os.path.exists("/dev/net/tun"):
        return "no /dev/net/tun"
    probe = f"rlprobe{os.getpid() % 100000}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"the kernel refused a network namespace: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _run(*argv: str) -> None:
    done = subprocess.run(list(argv), capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip() or done.returncode}")


def _open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    return fd


def _make_host(tag: str, index: int, subnet: int) -> dict:
    """Namespace, private /dev/shm + machine-id, TUN device with its address; returns what
    :class:`Network` needs (the holder process's pid is the one to ``nsenter``)."""
    ns = f"rl{tag}h{index}"
    address = f"10.213.{subnet}.{index}"
    _run("ip", "netns", "add", ns)
    etc = NETNS_ETC / ns
    etc.mkdir(parents=True, exist_ok=True)
    (etc / "machine-id").write_text(os.urandom(16).hex() + "\n")   # ip netns exec binds it over /etc
    device = f"rl{tag}t{index}"
    fd = _open_tun(device)
    _run("ip", "link", "set", device, "netns", ns)
    _run("ip", "-n", ns, "link", "set", "lo", "up")
    _run("ip", "-n", ns, "addr", "add", f"{address}/24", "dev", device)
    _run("ip", "-n", ns, "link", "set", device, "up")
    _run("ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", device)
    # A mount namespace of the host's own with a private /dev/shm, held by a sleeper that
    # every process of the host joins (nsenter -n -m).
    holder = subprocess.Popen(
        ["ip", "netns", "exec", ns, "unshare", "--mount", "--propagation", "private", "sh", "-c",
         "mount -t tmpfs -o size=1g,mode=1777 tmpfs /dev/shm && echo up && exec sleep infinity"],
        stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, start_new_session=True)
    if holder.stdout.readline().strip() != "up":
        raise RuntimeError(f"host {ns}: could not mount a private /dev/shm")
    return {"ns": ns, "address": address, "device": device, "fd": fd, "holder": holder}


def _destroy_host(host: dict) -> None:
    holder = host.get("holder")
    if holder is not None and holder.poll() is None:
        holder.kill()
        holder.wait()
    subprocess.run(["ip", "netns", "del", host["ns"]], capture_output=True)
    shutil.rmtree(NETNS_ETC / host["ns"], ignore_errors=True)


def relay(tag: str, names: list[str], condition: Condition, subnet: int, stats_path: Path,
          ready=print) -> None:
    """Make the hosts, run the forwarder (:data:`RELAY_SOURCE`, compiled once) on their TUN
    devices under ``condition`` until SIGTERM or SIGINT, then remove the hosts. ``ready``
    gets one JSON line describing the hosts."""
    hosts: list[dict] = []
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    forwarder = None
    try:
        binary = build_relay()
        for i, _name in enumerate(names, start=1):
            hosts.append(_make_host(tag, i, subnet))
        try:   # the wire is not a process the hosts' real-time threads may starve (module doc)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RELAY_PRIORITY))
            scheduling = f"SCHED_FIFO {RELAY_PRIORITY}"
        except OSError as err:
            scheduling = f"normal ({err.strerror})"
        c = condition
        argv = [str(binary), str(stats_path), str(round(c.delay_ms * 1e3)), str(round(c.jitter_ms * 1e3)),
                repr(c.loss), repr(c.reorder), str(c.seed),
                *(f"{name}={h['fd']}={h['address']}" for name, h in zip(names, hosts))]
        forwarder = subprocess.Popen(argv, pass_fds=[h["fd"] for h in hosts], stdin=subprocess.DEVNULL,
                                     env=dict(os.environ, NETLAB_SCHEDULING=scheduling))
        ready(json.dumps({name: {"ns": h["ns"], "address": h["address"], "holder_pid": h["holder"].pid}
                          for name, h in zip(names, hosts)}))
        while not stop and forwarder.poll() is None:
            time.sleep(0.05)
    finally:
        if forwarder is not None and forwarder.poll() is None:
            forwarder.terminate()
            try:
                forwarder.wait(timeout=10)
            except subprocess.TimeoutExpired:
                forwarder.kill()
                forwarder.wait()
        for host in hosts:
            try:
                os.close(host["fd"])
            except OSError:
                pass
            _destroy_host(host)


def build_relay() -> Path:
    """The forwarder, compiled from :data:`RELAY_SOURCE` with the system's C compiler into
    ``tests/ros/.build/`` (once per version of the source)."""
    import hashlib
    source = RELAY_SOURCE.read_bytes()
    binary = RELAY_SOURCE.parent / ".build" / f"netlab_relay-{hashlib.sha256(source).hexdigest()[:12]}"
    if not binary.exists():
        binary.parent.mkdir(exist_ok=True)
        tmp = binary.with_suffix(f".{os.getpid()}")
        done = subprocess.run(["cc", "-O2", "-Wall", "-o", str(tmp), str(RELAY_SOURCE)], capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"cc could not build {RELAY_SOURCE.name}: {done.stderr.strip()}")
        os.replace(tmp, binary)
    return binary


class Network:
    """The hosts and the relay between them, for one ``with`` block (see the module doc)."""

    def __init__(self, names: list[str], condition: Condition = Condition(), folder: str | os.PathLike = "."):
        self.names = list(names)
        self.condition = condition
        self.folder = Path(folder)
        self.tag = f"{os.getpid() % 1000:03d}{len(os.listdir('/run/netns')) if os.path.isdir('/run/netns') else 0}"
        self.subnet = os.getpid() % 250 + 1
        self.stats_path = self.folder / f"netlab_{self.tag}.json"
        self.hosts: dict = {}
        self._relay: subprocess.Popen | None = None

    def __enter__(self) -> "Network":
        refused = namespaces_refused()
        if refused:
            raise RuntimeError(refused)
        self.folder.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, str(Path(__file__).resolve()), "--tag", self.tag, "--subnet", str(self.subnet),
                "--stats", str(self.stats_path), "--condition", json.dumps(dataclasses.asdict(self.condition)),
                *self.names]
        self._relay = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                       stdin=subprocess.DEVNULL, start_new_session=True)
        line = self._relay.stdout.readline()
        if not line:
            err = self._relay.stderr.read()
            self._relay.wait()
            raise RuntimeError(f"the relay could not make the hosts: {err.strip()}")
        self.hosts = json.loads(line)
        return self

    def __exit__(self, *exc) -> None:
        if self._relay is not None and self._relay.poll() is None:
            self._relay.terminate()
            try:
                self._relay.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self._relay.kill()
                self._relay.wait()

    def address(self, name: str) -> str:
        return self.hosts[name]["address"]

    def prefix(self, name: str) -> list[str]:
        """argv prefix that runs a command on host ``name`` (its network and mounts)."""
        return ["nsenter", "-t", str(self.hosts[name]["holder_pid"]), "-n", "-m", "--"]

    def stats(self) -> dict:
        try:
            return json.loads(self.stats_path.read_text())
        except (OSError, ValueError):
            return {}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Make network namespaces joined by an impaired relay "
                                                 "(prints one JSON line once the hosts exist; SIGTERM ends it).")
    parser.add_argument("names", nargs="+", help="host names")
    parser.add_argument("--tag", default=f"{os.getpid() % 1000:03d}", help="short unique tag for the names")
    parser.add_argument("--subnet", type=int, default=1, help="third octet of 10.213.<subnet>.0/24")
    parser.add_argument("--stats", default="netlab_stats.json", help="where to write the packet counts")
    parser.add_argument("--condition", default="{}", help="JSON of Condition's fields")
    args = parser.parse_args(argv)
    condition = Condition(**json.loads(args.condition))
    relay(args.tag, args.names, condition, args.subnet, Path(args.stats), ready=lambda s: print(s, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())


# ----------------------------------------------------------- a redlink run across the hosts
#: Where each process of a run goes (issue 16's split): the simulator and the controller on
#: one host, the resolver and the generator on a second, the recorder on a third. In real
#: time the simulator and the controller are one process (realtime_control_loop).
PLACEMENT = {"control": ["manipulator_sim", "computed_torque_controller", "realtime_control_loop"],
             "planner": ["redundancy_resolver", "trajectory_generator"],
             "recorder": ["recorder"]}


def run_across_hosts(net: Network, folder: Path, scenario: str, sets: dict, domain_id: int, key: str,
                     placement: dict | None = None, timeout: float = 300.0) -> dict:
    """One ``redlink run`` made of one launcher per host (``--nodes``, ``--dds-interface``
    the host's address, one domain id and run key for all), as docs/interfaces.md
    ("Multi-host") tells a user to do on real machines. Returns host -> (returncode,
    stdout, stderr, bags folder); the recorder's host holds the bag."""
    from redlink.config import load_scenario
    from redlink_nodes.launcher import processes_for
    from stack_runs import cli_args

    folder.mkdir(parents=True, exist_ok=True)
    placement = placement or PLACEMENT
    plan = ["recorder", *processes_for(load_scenario(scenario, sets))]
    parts = {host: [n for n in names if n in plan] for host, names in placement.items()}
    parts = {host: names for host, names in parts.items() if names}
    missing = [n for n in plan if not any(n in names for names in parts.values())]
    if missing:
        raise ValueError(f"placement leaves {missing} of the run's processes on no host")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "FASTRTPS_", "REDLINK_"))}
    env.update({"REDLINK_RUN_KEY": key, "PYTHONUNBUFFERED": "1"})
    started = {}
    # The control host last: its simulator waits for the recorder's subscription anyway.
    for host in sorted(parts, key=lambda h: "manipulator_sim" in parts[h] or "realtime_control_loop" in parts[h]):
        bags = folder / host / "bags"
        argv = [*net.prefix(host), sys.executable, *cli_args(scenario, sets, bags, domain_id),
                "--dds-interface", net.address(host), "--nodes", ",".join(parts[host])]
        started[host] = (subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                                          cwd=str(folder), stdin=subprocess.DEVNULL, start_new_session=True), bags)
    results = {}
    deadline = time.monotonic() + timeout
    for host, (proc, bags) in started.items():
        try:
            out, err = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            for other, _bags in started.values():
                if other.poll() is None:
                    os.killpg(other.pid, signal.SIGINT)
            out, err = proc.communicate(timeout=60)
            err += f"\n(netlab: the launcher on {host} did not finish within {timeout} s; interrupted)"
        results[host] = (proc.returncode, out, err, bags)
    return results


def recorded_run_across_hosts(folder: Path, scenario: str, sets: dict, condition: Condition, domain_id: int,
                              key: str, hosts=tuple(PLACEMENT), placement: dict | None = None):
    """:func:`run_across_hosts` on a :class:`Network` of its own under ``condition``: returns
    the recorder's host's run (``stack_runs.Run``, its bag), the relay's counts once the
    network is down, and every host's (returncode, stdout, stderr, bags). ``placement``:
    host -> processes (default :data:`PLACEMENT`; its hosts are then ``hosts``)."""
    from stack_runs import Run
    hosts = list(placement) if placement is not None else list(hosts)
    with Network(hosts, condition, folder=folder) as net:
        results = run_across_hosts(net, Path(folder) / "hosts", scenario, sets, domain_id, key, placement)
    rc, out, err, bags = results["recorder"]
    return Run(scenario, dict(sets), rc, out, err, bags), net.stats(), results
