"""Benchmark (not a test): how long a standing stack takes to accept or reject a goal.

Brings up ``redlink up SCENARIO`` (real time, a leased domain, no recorder), then one rclpy
ActionClient in this process sends ``--goals`` goals in turn: short lines back and forth
(accepted, each waited for to its result) and, between them, a goal that leaves the
workspace (rejected after the whole reachability check). Printed per kind: count, median,
p90 and largest time from sending the goal to the server's answer (wall clock, the
client's side: the plan, the reachability check through the resolver's copy and two DDS
hops; and the server's own check time, ``check_ms`` of its ``/path_events`` event), and the
stack's down with SIGINT.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_goals.py [--scenario lecture_4r_B_posture] [--goals 20]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: The two kinds of goal sent: short lines back and forth, and one that leaves the workspace.
GOALS = {"accepted": dict(kind="line", points=[0.2, -0.3], duration=0.5, posture="constant", phi_start=float("nan")),
         "rejected": dict(kind="line", points=[0.9, 0.1], duration=2.0, posture="constant", phi_start=float("nan"))}


def in_process_check_ms(scenario: str, goals: dict, repeats: int = 20) -> dict:
    """The reference measured in the same run: the server's work for each goal (``plan_goal``
    + ``check_reachable``, as ``path_server._on_goal`` calls them) in this process, from the
    scenario's start configuration (where ``redlink up`` holds), median ms of ``repeats``."""
    from redlink import scenario as sc
    from redlink.config import load_scenario
    from redlink.goals import GoalLimits, GoalRequest, check_reachable, hold_sample, plan_goal
    from redlink.validation import ParameterError
    cfg = load_scenario(scenario, {})
    mech = sc.build_mechanism(cfg)
    resolver, limits, traj = sc.build_resolver(cfg, mech), GoalLimits.from_config(cfg), sc.build_trajectory(cfg)
    q0, _ = sc.initial_state(cfg, mech, traj)
    s0 = traj.sample(0.0, index=0)
    start = hold_sample(s0.x, s0.phi, s0.phi_specified)
    out = {}
    for kind, fields in goals.items():
        request, times = GoalRequest(**fields), []
        for _ in range(repeats):
            t0 = time.perf_counter()
            try:
                check_reachable(plan_goal(request, start, limits), resolver, q0, limits.check_samples)
            except ParameterError:
                pass
            times.append((time.perf_counter() - t0) * 1e3)
        out[kind] = float(np.median(times))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="lecture_4r_B_posture")
    ap.add_argument("--goals", type=int, default=20, help="accepted goals (as many rejected ones)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="for redlink up")
    args = ap.parse_args()
    reference = in_process_check_ms(args.scenario, GOALS)   # before the stack takes the cores
    from redlink_nodes.ros_env import lease_domain_id, ros_environment
    work = Path(tempfile.mkdtemp(prefix="bench_goals_"))
    lease = lease_domain_id()
    env = ros_environment(work, lease.domain_id)
    up = subprocess.Popen([sys.executable, "-m", "redlink_nodes.cli", "up", args.scenario, "--domain-id",
                           str(lease.domain_id), "--bags", str(work / "bags"),
                           *[a for kv in args.set for a in ("--set", kv)]],
                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True,
                          env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    try:
        line = up.stdout.readline().strip()
        print(f"stack: {line}")
        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR", "FASTRTPS_DEFAULT_PROFILES_FILE"):
            os.environ[key] = env[key]
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.experimental import EventsExecutor
        from std_msgs.msg import String

        from redlink_msgs.action import FollowCartesianPath
        from redlink_nodes.goal_client import EVENTS_QOS
        rclpy.init()
        node = rclpy.create_node("bench_goals")
        events = []
        node.create_subscription(String, "path_events", lambda m: events.append(m), EVENTS_QOS)
        client = ActionClient(node, FollowCartesianPath, "follow_cartesian_path")
        ex = EventsExecutor()
        ex.add_node(node)

        def spin_until(cond, timeout=60.0):
            end = time.monotonic() + timeout
            while not cond() and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)
            return cond()
        assert spin_until(lambda: client.server_is_ready() and events), "no server"
        times = {"accepted": [], "rejected": []}
        checks = {"accepted": [], "rejected": []}    # the server's own check_ms (/path_events)

        def check_ms(kind):
            """The server's check time of the newest goal of this kind, from its event."""
            def newest():
                for m in reversed(events):
                    e = json.loads(m.data)
                    if e.get("event") == kind and id(m) not in seen:
                        return m, e
                return None
            spin_until(lambda: newest() is not None, timeout=5.0)
            got = newest()
            if got is None:
                return math.nan
            seen.add(id(got[0]))
            return float(got[1].get("check_ms", math.nan))
        seen = {id(m) for m in events}
        ends = [(0.2, -0.3), (0.144, -0.407)]
        for i in range(args.goals):
            for kind, fields in (("accepted", dict(GOALS["accepted"], points=list(ends[i % 2]))),
                                 ("rejected", GOALS["rejected"])):
                goal = FollowCartesianPath.Goal(**fields)
                sent = time.monotonic()
                f = client.send_goal_async(goal)
                spin_until(f.done)
                times[kind].append((time.monotonic() - sent) * 1e3)
                handle = f.result()
                assert handle.accepted == (kind == "accepted"), kind
                checks[kind].append(check_ms(kind))
                if handle.accepted:
                    r = handle.get_result_async()
                    spin_until(r.done)
        for kind, t in times.items():
            t = np.array(t)
            print(f"{kind}: {len(t)} goals, goal sent -> answer: median {np.median(t):.1f} ms, "
                  f"p90 {np.percentile(t, 90):.1f} ms, largest {t.max():.1f} ms; the server's own check "
                  f"(plan + reachability, its check_ms) median {np.nanmedian(checks[kind]):.1f} ms, "
                  f"largest {np.nanmax(checks[kind]):.1f} ms; the same work in this process "
                  f"{reference[kind]:.1f} ms")
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    finally:
        os.killpg(up.pid, signal.SIGINT)
        up.wait(timeout=60)
        lease.release()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
