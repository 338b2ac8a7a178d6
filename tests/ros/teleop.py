"""A user's teleoperation node for tests/ros/test_goals.py: plain rclpy, the message class,
no redlink code, a process of its own on the stack's domain (issue 14, "Streaming").

    python teleop.py X0 Y0 X1 Y1 PHI RAMP_SECONDS STOP_FILE REPORT_FILE

It streams redlink_msgs/CartesianTarget on /cp_command at 50 Hz, best effort (as teleop
nodes do): commands stepping from (X0, Y0) to (X1, Y1) m over RAMP_SECONDS, then holding
(X1, Y1), posture PHI specified, until STOP_FILE exists (at most 120 s). At a quarter,
half and three quarters of the ramp it also sends one command with a NaN and one out of
any arm's reach (10 m): best effort may lose a message on a loaded machine, as it may lose
any teleop command, and three tries half a second apart make losing all of a kind unlikely.
Then it stops sending and stays on the domain 1 s (the stack's watchdog fires while its
publisher is still there), writes REPORT_FILE (one JSON line: what it sent) and exits.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path


def main() -> int:
    x0, y0, x1, y1, phi, ramp = (float(v) for v in sys.argv[1:7])
    stop, report = Path(sys.argv[7]), sys.argv[8]
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from redlink_msgs.msg import CartesianTarget

    rclpy.init()
    node = rclpy.create_node("teleop")
    pub = node.create_publisher(CartesianTarget, "/cp_command",
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    sent, bad = 0, []
    start = time.monotonic()
    period, n_ramp = 0.02, max(1, int(round(ramp / 0.02)))
    i = 0
    while not stop.exists() and time.monotonic() - start < 120.0:
        s = min(1.0, i / n_ramp)
        msg = CartesianTarget(x=x0 + s * (x1 - x0), y=y0 + s * (y1 - y0), phi=phi, phi_specified=True, index=i)
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        sent += 1
        if i in (n_ramp // 4, n_ramp // 2, 3 * n_ramp // 4):
            for wrong in (CartesianTarget(x=math.nan, y=y1, phi=phi, phi_specified=True),
                          CartesianTarget(x=10.0, y=0.0, phi=phi, phi_specified=True)):
                pub.publish(wrong)
                bad.append([wrong.x, wrong.y])
        i += 1
        time.sleep(max(0.0, start + i * period - time.monotonic()))
    time.sleep(1.0)
    with open(report, "w") as f:
        f.write(json.dumps({"sent": sent, "bad": bad, "end": [x1, y1], "phi": phi,
                            "matched": pub.get_subscription_count()}) + "\n")
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
