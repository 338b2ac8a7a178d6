"""Benchmark (not a test): how long the nodes take to answer service requests under load.

A real-time run of the stack (4R, trajectory B, gradient projection, ``--duration`` s)
with ``--hogs`` CPU hogs beside it (``python -c 'while 1: pass'`` processes this script
starts and stops by PID), while a client in this process calls, every ``--every`` s in
turn, ``get_parameters`` and ``set_parameters`` (``resolver.gain``, alternating between
two values) of ``/redundancy_resolver``, ``get_parameters`` of
``/computed_torque_controller`` and ``/manipulator_sim``, and ``fail_joint`` of the
simulator with a request it refuses (joint 99: the run is not changed). Each answer's
round trip (request sent to answer received, wall clock) is printed per service:
count, median, p99, largest, and how many took longer than 100 ms, the issue's bound.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_services.py [--duration 20] [--hogs 2] [--every 0.1]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated (= wall) seconds of the run")
    parser.add_argument("--hogs", type=int, default=2, help="CPU hog processes beside the run")
    parser.add_argument("--every", type=float, default=0.1, help="seconds between two requests")
    args = parser.parse_args(argv)

    from redlink_nodes.ros_env import lease_domain_id, ros_environment
    run_dir = Path(tempfile.mkdtemp(prefix="redlink-bench-services-"))
    lease = lease_domain_id()
    env = ros_environment(run_dir, domain_id=lease.domain_id)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        os.environ[key] = env[key]
    sets = {"sim.mode": "realtime", "resolver.method": "gradient_projection", "resolver.objective": "manipulability",
            "trajectory.duration": args.duration, "trajectory.hold": 0.0}
    cmd = [sys.executable, "-m", "redlink_nodes.cli", "run", "lecture_4r_B", "--bags", str(run_dir / "bags"),
           "--domain-id", str(lease.domain_id)]
    for k, v in sets.items():
        cmd += ["--set", f"{k}={v}"]
    hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(args.hogs)]
    run = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           start_new_session=True)
    try:
        times = measure(run, args.every)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    out, _ = run.communicate(timeout=120)
    print(f"{args.duration:g} s real-time run with {args.hogs} CPU hog(s), a request every {args.every:g} s; "
          f"run exit code {run.returncode}")
    print(next((line for line in out.splitlines() if "real time:" in line), "").strip())
    print("| service | answers | median (ms) | p99 (ms) | largest (ms) | over 100 ms |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, t in times.items():
        a = 1e3 * np.array(t) if t else np.array([np.nan])
        print(f"| {name} | {len(t)} | {np.median(a):.2f} | {np.percentile(a, 99):.2f} | {a.max():.2f} | "
              f"{int((a > 100.0).sum())} |")
    lease.release()
    return 0


def measure(run, every: float) -> dict[str, list[float]]:
    import rclpy
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from redlink_msgs.srv import FailJoint

    # The client is the measuring instrument: under SCHED_FIFO (where permitted), so that
    # the figures are the servers' delays, not this process waiting for a core.
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (PermissionError, AttributeError):
        print("client: SCHED_FIFO not permitted, its own delays are in the figures")
    rclpy.init()
    node = rclpy.create_node("bench_services")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    calls = {
        "resolver get_parameters": (GetParameters, "/redundancy_resolver/get_parameters",
                                    lambda i: GetParameters.Request(names=["resolver.gain"])),
        "resolver set_parameters": (SetParameters, "/redundancy_resolver/set_parameters",
                                    lambda i: SetParameters.Request(parameters=[
                                        Parameter("resolver.gain", value=1.0 + 0.5 * (i % 2)).to_parameter_msg()])),
        "controller get_parameters": (GetParameters, "/computed_torque_controller/get_parameters",
                                      lambda i: GetParameters.Request(names=["controller.omega_n"])),
        "simulator get_parameters": (GetParameters, "/manipulator_sim/get_parameters",
                                     lambda i: GetParameters.Request(names=["sim.dt"])),
        "simulator fail_joint (refused)": (FailJoint, "/manipulator_sim/fail_joint",
                                           lambda i: FailJoint.Request(joint=99, mode="locked")),
    }
    clients = {name: node.create_client(srv, path) for name, (srv, path, _) in calls.items()}
    times: dict[str, list[float]] = {name: [] for name in calls}
    try:
        deadline = time.monotonic() + 120.0
        while not all(c.service_is_ready() for c in clients.values()):
            if run.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the stack's services did not appear")
            executor.spin_once(timeout_sec=0.05)
        i = 0
        while run.poll() is None:
            name = list(calls)[i % len(calls)]
            request = calls[name][2](i // len(calls))
            sent = time.monotonic()
            future = clients[name].call_async(request)
            while not future.done() and run.poll() is None:
                executor.spin_once(timeout_sec=0.01)
            if future.done():
                times[name].append(time.monotonic() - sent)
            i += 1
            pause = sent + every - time.monotonic()
            end = time.monotonic() + max(pause, 0.0)
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=max(end - time.monotonic(), 0.0))
    finally:
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return times


if __name__ == "__main__":
    raise SystemExit(main())
