"""``trajectory_generator``: publishes the scenario's CP targets on ``/cp_target``.

For the report's joint-space demand (``trajectory.kind: demand_filter``) it publishes
the joint setpoints on ``/joint_setpoint`` directly (there is no redundancy to resolve).

Targets do not depend on the arm's state, so the generator runs ahead of the simulated
clock by up to ``trajectory.lookahead`` samples (it learns the clock from ``/clock``,
read as raw bytes: only the stamp is needed, so nothing is deserialized): the pipeline stays full and the only round trip per control period
is simulator ↔ controller. Target k carries the stamp k·dt exactly, and with a run key
its frame_id ends with a MAC (``base mac:…``, :mod:`redlink_nodes.provenance`), as does a
joint-space setpoint's (``step:<k> mac:…``).
"""

from __future__ import annotations

from redlink import scenario as sc

from rclpy.qos import HistoryPolicy, QoSProfile
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from redlink_msgs.msg import CartesianTarget

from . import conversions as cv
from . import provenance
from . import wire
from .base import PIPELINE_PRIORITY_BELOW, PIPELINE_QOS, RedlinkNode, ShutdownMixin, spin_node


class TrajectoryGenerator(ShutdownMixin, RedlinkNode):
    def __init__(self, **kwargs):
        super().__init__("trajectory_generator", **kwargs)
        cfg = self.cfg
        self.trajectory = self.build("trajectory", lambda: sc.build_trajectory(cfg))
        self.joint_space = sc.is_joint_space(cfg)
        # The generator does not know the arm: a joint demand has one angle per joint of
        # trajectory.theta_final, which the simulator checks against the arm's joints.
        n = len(cfg["trajectory.theta_final"]) if self.joint_space else 0
        self.dt = cfg["sim.dt"]
        self.total = sc.step_count(cfg, self.trajectory)
        self.lookahead = cfg["trajectory.lookahead"]
        self.lockstep = cfg["sim.mode"] == "lockstep"
        self.names = cv.joint_names(n)
        self.guard = provenance.InputGuard(self, [])     # signs; /clock is its only input
        self.target_tag = self.guard.tag("base")
        if self.joint_space:
            self.pub = self.create_publisher(JointTrajectory, "joint_setpoint", PIPELINE_QOS)
        else:
            self.pub = self.create_publisher(CartesianTarget, "cp_target", PIPELINE_QOS)
        self.next_index = 0
        # Only the newest tick paces the generator: a queue of ticks (the pipeline's depth of
        # 1000) made a starved generator work through stale ones in real time, releasing
        # target k only when the clock was at k already. Transient-local still hands a late
        # joiner the last tick.
        clock_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=PIPELINE_QOS.reliability,
                               durability=PIPELINE_QOS.durability)
        self.sub = self.create_subscription(Clock, "/clock", self._on_clock, clock_qos, raw=True)
        # The first window goes out as soon as the node is up; the rest follows the clock.
        self._publish_until(self.lookahead)
        self.get_logger().info(f"{self.total} targets, dt = {self.dt} s, lookahead {self.lookahead}")

    def _on_clock(self, data: bytes) -> None:
        clock = wire.decode_clock(data)
        if clock is None:
            self.count("dropped_clock")
            return
        k = int(round(clock / (self.dt * cv.NS)))
        if not self.lockstep:
            self.enter_realtime(below=PIPELINE_PRIORITY_BELOW)   # as the resolver it feeds
        self._publish_until(k + self.lookahead)

    def _publish_until(self, last: int) -> None:
        last = min(last, self.total - 1)
        while self.next_index <= last:
            k = self.next_index
            stamp = sc.stamp_ns(k, self.dt)
            final = k == self.total - 1
            sample = self.trajectory.sample(stamp / cv.NS, index=k, final=final)
            if self.joint_space:
                self.pub.publish(self.guard.seal(wire.encode_setpoint(
                    sample.q, sample.qd, sample.qdd, stamp, self.names, k, frame_id=self.guard.tag(f"step:{k}")),
                    "joint_setpoint"))
                self.published(self.pub)
            else:
                self.pub.publish(self.guard.seal(wire.encode_target(sample, stamp, self.target_tag), "cp_target"))
                self.published(self.pub)
            self.count("published")
            self.next_index += 1
            if final:
                self.publish_diagnostics(stamp, "ok", "trajectory complete", targets=self.total)


def main(args=None) -> int:
    return spin_node(TrajectoryGenerator, args)


if __name__ == "__main__":
    raise SystemExit(main())
