"""Benchmark (not a test): what a lifecycle publisher costs per message on the 1 kHz path.

rclpy's ``LifecyclePublisher.publish`` checks the node's activation (a decorator and an
attribute test) before ``Publisher.publish``. redlink's managed nodes publish through plain
publishers (the controller must publish its holding torque while inactive anyway); this
measures what the check would have cost: the same serialized /effort_command (raw CDR,
4 joints) published N times through each, no subscriber, one process.

Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_lifecycle_publisher.py [N]
"""

from __future__ import annotations

import sys
import time


def main(n: int = 100_000) -> None:
    import numpy as np
    import rclpy
    from rclpy.lifecycle import LifecycleNode
    from std_msgs.msg import Float64MultiArray

    from redlink_nodes import wire
    from redlink_nodes.base import PIPELINE_QOS

    rclpy.init()
    node = LifecycleNode("bench_lifecycle_publisher")
    plain = node.create_publisher(Float64MultiArray, "/bench_plain", PIPELINE_QOS)
    managed = node.create_lifecycle_publisher(Float64MultiArray, "/bench_managed", PIPELINE_QOS)
    node.trigger_configure()
    node.trigger_activate()
    data = wire.encode_effort(np.arange(4.0), dim_label="step:1")
    rows = []
    for name, pub in (("plain Publisher", plain), ("LifecyclePublisher (active)", managed)) * 2:
        for _ in range(1000):
            pub.publish(data)
        start = time.perf_counter()
        for _ in range(n):
            pub.publish(data)
        rows.append((name, (time.perf_counter() - start) / n * 1e6))
    print(f"{n} publishes of a raw /effort_command (4 joints), no subscriber")
    print("| publisher | µs per publish |")
    print("| --- | --- |")
    for name, us in rows:
        print(f"| {name} | {us:.2f} |")
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100_000)
