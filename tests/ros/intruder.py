"""An outside publisher for tests/ros/test_intruders.py: a process of its own on the run's
domain, as a careless or hostile peer on the same machine would be (issue 12).

    python intruder.py KIND[+KIND...] AT_SECONDS REPORT_FILE [PID SECONDS]

It follows the run's ``/clock``; once the simulated time reaches AT_SECONDS it publishes
what each KIND says (several kinds on different topics share one run: a target and a
command intruder at once), writes REPORT_FILE (one line ``<kind> <messages> <simulated
time>`` per kind) and waits for SIGINT. It builds its messages with the project's own codec, so that they are exactly
what a node would send, except for what the trial changes. With ``$REDLINK_RUN_KEY`` set
it seals them with that key (an insider sending garbage); without, it is an outsider. KIND ``freeze`` publishes
nothing: it stops process PID (SIGSTOP) for SECONDS of wall time, as a busy machine
would starve it, and lets it go on (SIGCONT). KIND ``churn`` (AT_SECONDS ignored) makes and
destroys publishers of ``/effort_command`` every few milliseconds until SIGINT, as peers
joining and leaving the domain do, and writes REPORT_FILE once it has begun.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time

import numpy as np

#: s between two looks at the newest /clock tick while waiting for the moment to act.
CLOCK_POLL = 0.002


def main() -> int:
    kind, at, report = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from redlink_msgs.msg import CartesianTarget
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    from redlink import scenario as sc
    from redlink.config import load_scenario
    from redlink_nodes import provenance

    rclpy.init()
    node = rclpy.create_node("intruder")
    if kind == "churn":
        return churn(node, report)
    if kind == "freeze":
        # Above the stack's SCHED_FIFO threads (the loop's 51): a starved freezer on a busy
        # machine stopped the resolver at 4.49 s instead of 1.5 s, near the run's end.
        try:
            for tid in os.listdir("/proc/self/task"):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(60))
        except (PermissionError, OSError):
            pass
    key = bytes.fromhex(os.environ[provenance.KEY_ENV]) if os.environ.get(provenance.KEY_ENV) else None
    # Transient-local like the pipeline's readers (a volatile writer does not even match them).
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    kinds = kind.split("+")

    def topic_of(kind):
        return "/cp_target" if kind.startswith("target") else "/effort_command"
    pubs = {topic_of(k): node.create_publisher(CartesianTarget if topic_of(k) == "/cp_target" else Float64MultiArray,
                                               topic_of(k), qos) for k in kinds if k != "freeze"}
    now = [-1]
    # Only the newest tick matters, looked at every CLOCK_POLL s: taking each of the
    # 1000 ticks a second, the freezer (at FIFO 60) took 40 % of a core for the whole run
    # and overloaded the two cores the stack it tests runs on.
    clock_sub = node.create_subscription(Clock, "/clock",
                                         lambda m: now.__setitem__(0, m.clock.sec * 10**9 + m.clock.nanosec),
                                         QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    cfg = load_scenario("lecture_4r_B")
    dt = cfg["sim.dt"]
    path = sc.build_trajectory(cfg)
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    while not stop and now[0] < at * 1e9:
        rclpy.spin_once(node, timeout_sec=0.0)
        time.sleep(CLOCK_POLL)
    if stop:
        return 0
    k = int(now[0] // sc.stamp_ns(1, dt))
    node.destroy_subscription(clock_sub)     # the ticks are no longer needed
    if kind == "freeze":
        pid, seconds = int(sys.argv[4]), float(sys.argv[5])
        os.kill(pid, signal.SIGSTOP)
        time.sleep(seconds)
        os.kill(pid, signal.SIGCONT)
        with open(report, "w") as fh:
            fh.write(f"{kind} {seconds} {now[0] / 1e9}\n")
        while not stop:
            time.sleep(0.05)
        return 0

    lines = []
    for kind in kinds:
        topic = topic_of(kind)
        out = messages(kind, k, key, topic, dt, path)
        if out is None:
            print(f"intruder: unknown kind {kind!r}", file=sys.stderr)
            return 2
        start = time.monotonic()
        for i, buf in enumerate(out):
            pubs[topic].publish(buf)
            if kind == "target_flood" and i % 100 == 99:     # spread over about a second
                while time.monotonic() < start + (i + 1) / len(out):
                    rclpy.spin_once(node, timeout_sec=0.001)
        lines.append(f"{kind} {len(out)} {now[0] / 1e9}\n")
    with open(report, "w") as fh:
        fh.writelines(lines)
    while not stop:              # the publishers stay (transient-local: a late reader still gets them)
        time.sleep(0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def churn(node, report: str) -> int:
    """Publishers of ``/effort_command`` made and destroyed, five at a time, until SIGINT:
    every one a matched and an unmatched event at each subscriber of the topic."""
    import rclpy
    from std_msgs.msg import Float64MultiArray
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    rounds = 0
    while not stop:
        pubs = [node.create_publisher(Float64MultiArray, "/effort_command", 10) for _ in range(5)]
        rclpy.spin_once(node, timeout_sec=0.005)
        for pub in pubs:
            node.destroy_publisher(pub)
        rounds += 1
        if rounds == 1:
            with open(report, "w") as fh:
                fh.write("churn 0 0\n")
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def messages(kind: str, k: int, key: bytes | None, topic: str, dt: float, path) -> list[bytes] | None:
    """What intruder ``kind`` sends on ``topic`` once the simulator is at step ``k`` (sealed
    with ``key`` when one is given; None: no such kind)."""
    from redlink import scenario as sc
    from redlink.trajectory import CartesianSample
    from redlink_nodes import provenance, wire

    def seal(buf: bytes) -> bytes:
        return provenance.seal(buf, key, topic) if key else buf

    def target(x, y, index, stamp):
        s = CartesianSample(t=stamp / 1e9, x=np.array([x, y]), xd=np.zeros(2), xdd=np.zeros(2), index=index)
        return seal(wire.encode_target(s, stamp, provenance.tag_text("base", key is not None)))

    def effort(values, step):
        return seal(wire.encode_effort(values, dim_label=provenance.tag_text(f"step:{step}", key is not None)))

    if kind == "target_far":           # the trial: reachable, stamp 6 s while the run is at 3 s
        return [target(-0.3, 0.1, 6000, sc.stamp_ns(6000, dt))]
    if kind == "target_nan_huge":      # NaN with a huge index
        return [target(math.nan, 0.1, 2**32 - 1, sc.stamp_ns(6000, dt))]
    if kind == "target_flood":         # 10,000 in a second: the path's own targets from now on, re-sent
        out = []
        for i in range(10_000):
            j = k + 1 + i % 1000
            s = path.sample(sc.stamp_ns(j, dt) / 1e9, index=j)
            out.append(seal(wire.encode_target(s, sc.stamp_ns(j, dt), provenance.tag_text("base", key is not None))))
        return out
    if kind == "effort_huge":          # 1e9 N·m, labelled with the step the simulator is at
        return [effort([1e9] * 4, k + 1)]
    if kind == "effort_zeros":         # zeros, which used to shift the pairing for the rest of the run
        return [effort([0.0] * 4, k + 1)]
    if kind == "effort_garbage":       # sealed with the run key: NaN, wrong size, stale, far future
        return [effort([math.nan] * 4, k + 1), effort([0.0] * 3, k + 1), effort([0.0] * 4, k - 1),
                effort([0.0] * 4, k + 500)]
    return None


if __name__ == "__main__":
    raise SystemExit(main())
