"""The stack's physical floor: a bare two-process rclpy ping-pong in lockstep.

Two processes and nothing else: ``ping`` publishes a 4-joint ``sensor_msgs/JointState``
(the simulator's message) and, when the answer arrives, the next one; ``pong`` answers
each with a 4-value ``std_msgs/Float64MultiArray`` (the controller's command). Both are
raw CDR bytes made once (no encoding, no decoding, no math), on the stack's executor
(``EventsExecutor``), QoS (``PIPELINE_QOS``) and Fast DDS profile (:func:`ros_environment`).
One round trip is the least a lockstep period of the stack costs (the simulator ↔
controller exchange), so periods per second of the stack over round trips per second here
is how close the stack gets to what rclpy and Fast DDS allow on this machine.

    python bench/pingpong.py --duration 5        # prints {"round_trips": N, "seconds": s, "rate": N/s}

:func:`measure` runs both processes and returns the rate (bench_stack uses it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

PING, PONG = "bench_ping", "bench_pong"


def _serve(role: str, duration: float) -> None:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from redlink_nodes.base import PIPELINE_QOS
    from redlink_nodes.wire import encode_effort, encode_joint_state

    rclpy.init()
    node = rclpy.create_node(f"pingpong_{role}")
    done = Future()
    if role == "pong":
        answer = encode_effort([0.1, 0.2, 0.3, 0.4])
        pub = node.create_publisher(Float64MultiArray, PONG, PIPELINE_QOS)
        node.create_subscription(JointState, PING, lambda _b: pub.publish(answer), PIPELINE_QOS, raw=True)
        node.create_subscription(JointState, PING + "_stop", lambda _b: done.set_result(True), PIPELINE_QOS,
                                 raw=True)
    else:
        state = encode_joint_state(0, "", [f"joint_{i}" for i in range(4)], [0.1] * 4, [0.2] * 4, [0.3] * 4)
        pub = node.create_publisher(JointState, PING, PIPELINE_QOS)
        stop = node.create_publisher(JointState, PING + "_stop", PIPELINE_QOS)
        count = [0, 0.0]

        def on_pong(_b) -> None:
            count[0] += 1
            if count[0] == 200:                       # warm-up done: start the clock
                count[1] = time.perf_counter()
            if count[0] > 200 and time.perf_counter() - count[1] >= duration:
                done.set_result((count[0] - 200, time.perf_counter() - count[1]))
                return
            pub.publish(state)

        node.create_subscription(Float64MultiArray, PONG, on_pong, PIPELINE_QOS, raw=True)
    executor = EventsExecutor()
    executor.add_node(node)
    if role == "ping":
        t0 = time.monotonic()
        while pub.get_subscription_count() == 0 or node.count_publishers(PONG) == 0:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - t0 > 20:
                raise SystemExit("pingpong: no pong process matched within 20 s")
        executor.spin_once(timeout_sec=0.3)           # let the pong side match its publisher too
        pub.publish(state)
    while rclpy.ok() and not done.done():
        executor.spin_until_future_complete(done, timeout_sec=0.1)
    if role == "ping":
        n, s = done.result()
        stop.publish(state)
        executor.spin_once(timeout_sec=0.2)
        print(json.dumps({"round_trips": n, "seconds": s, "rate": n / s}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def measure(duration: float = 5.0) -> dict:
    """Run ping and pong as two processes in a fresh run folder; their JSON result."""
    from redlink_nodes.ros_env import ros_environment

    with tempfile.TemporaryDirectory(prefix="redlink-pingpong-") as run_dir:
        env = ros_environment(run_dir)
        me = os.path.abspath(__file__)
        pong = subprocess.Popen([sys.executable, me, "--role", "pong", "--duration", str(duration)], env=env)
        try:
            out = subprocess.run([sys.executable, me, "--role", "ping", "--duration", str(duration)], env=env,
                                 capture_output=True, text=True, timeout=duration + 60)
        finally:
            try:
                pong.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pong.terminate()
                pong.wait(timeout=10)
        if out.returncode != 0:
            raise RuntimeError(f"pingpong failed ({out.returncode}): {out.stderr.strip()[-500:]}")
        return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=5.0, help="timed seconds (after 200 warm-up trips)")
    parser.add_argument("--role", choices=("ping", "pong"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role:
        _serve(args.role, args.duration)
    else:
        print(json.dumps(measure(args.duration)))


if __name__ == "__main__":
    main()
