"""A peer on the run's domain that forges segment traffic, for tests/ros/test_segment_nodes.py.

    python segment_intruder.py K REPORT_FILE

Publishes, until SIGINT, plausible messages (the right sizes, epochs 0-3, periods counting
up, wrong numbers) on segment K's four topics: neighbour messages on ``segment_<K>/forward``
and ``segment_<K>/backward``, a request on ``segment_<K>/request`` and a reply on
``segment_<K>/reply``, without the run key (an outsider). Writes REPORT_FILE once it has
published its first round, then how many it published when it stops.
"""

from __future__ import annotations

import array
import signal
import sys
import time


def main() -> int:
    k, report = int(sys.argv[1]), sys.argv[2]
    import rclpy
    from redlink_msgs.msg import SegmentMessage, SegmentReply, SegmentRequest

    from redlink_nodes.segments import SEGMENT_QOS, topic

    rclpy.init()
    node = rclpy.create_node("segment_intruder")
    pubs = {what: node.create_publisher(t, topic(k, what), SEGMENT_QOS) for what, t in
            (("forward", SegmentMessage), ("backward", SegmentMessage), ("request", SegmentRequest),
             ("reply", SegmentReply))}
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    sent, period = 0, 0
    while not stop:
        for epoch in range(4):
            m = SegmentMessage(epoch=epoch, sent_period=period, rounds=["position"], kinds=array.array("B", [0]),
                               periods=array.array("q", [period]), sizes=array.array("I", [15]),
                               values=array.array("d", [1.0] * 15))
            pubs["forward"].publish(m)
            pubs["backward"].publish(m)
            pubs["request"].publish(SegmentRequest(epoch=epoch, period=period, q=array.array("d", [3.0] * 7),
                                                   qd=array.array("d", [0.0] * 7),
                                                   weights=array.array("d", [1.0] * 7), dt=0.001))
            pubs["reply"].publish(SegmentReply(epoch=epoch, period=period, q=array.array("d", [3.0] * 7),
                                               qd=array.array("d", [0.0] * 7), qdd=array.array("d", [0.0] * 7)))
            sent += 4
        if period == 0:
            with open(report, "w") as fh:
                fh.write("started\n")
        period += 1
        time.sleep(0.002)
    with open(report, "w") as fh:
        fh.write(f"published {sent}\n")
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
