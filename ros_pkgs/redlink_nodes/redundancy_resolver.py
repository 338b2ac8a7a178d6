"""``redundancy_resolver``: CP targets in (``/cp_target``), optimal joint setpoints out.

Publishes ``/joint_setpoint`` (trajectory_msgs/JointTrajectory, one point with positions,
velocities and accelerations; the header stamp is the target's) and ``/resolver_state``
for every target. An unreachable or non-finite target keeps the last feasible setpoint,
which is published again with zero velocity, and the state says why; NaN never leaves
the node. ``resolver.objective`` (and its exponent/terms), ``resolver.gain`` and
``resolver.tau_threshold`` may be changed while it runs.
"""

from __future__ import annotations

from redlink import scenario as sc
from redlink_msgs.msg import CartesianTarget, ResolverState
from trajectory_msgs.msg import JointTrajectory

from redlink.redundancy import ResolverStatus
from redlink.trajectory import CartesianSample
import numpy as np

from . import conversions as cv
from .base import PIPELINE_QOS, RedlinkNode, ShutdownMixin, spin_node

DIAGNOSTICS_EVERY = 500  # targets


class RedundancyResolverNode(ShutdownMixin, RedlinkNode):
    def __init__(self, **kwargs):
        super().__init__("redundancy_resolver", sections=("scenario", "mechanism", "trajectory", "resolver", "sim"),
                         **kwargs)
        cfg = self.cfg
        self.mechanism = self.build("mechanism", lambda: sc.build_mechanism(cfg))
        self.trajectory = self.build("trajectory", lambda: sc.build_trajectory(cfg))
        self.resolver = self.build("resolver", lambda: sc.build_resolver(cfg, self.mechanism))
        q0, _ = self.build("start", lambda: sc.initial_state(cfg, self.mechanism, self.trajectory))
        self.resolver.reset(q0)
        self.dt = cfg["sim.dt"]
        self.names = cv.joint_names(self.mechanism.n)
        self.setpoint_pub = self.create_publisher(JointTrajectory, "/joint_setpoint", PIPELINE_QOS)
        self.state_pub = self.create_publisher(ResolverState, "/resolver_state", PIPELINE_QOS)
        self.sub = self.create_subscription(CartesianTarget, "/cp_target", self._on_target, PIPELINE_QOS)
        self.last_status = ResolverStatus.OK
        self.get_logger().info(f"{self.resolver.method} resolver, objective {self.resolver.objective.name}")

    def apply_parameters(self, cfg, changes):
        if any(k.startswith("resolver.objective") for k in changes):
            self.resolver.set_objective(sc.build_objective(cfg))
        if "resolver.gain" in changes and hasattr(self.resolver, "gain"):
            self.resolver.gain = changes["resolver.gain"]
        if "resolver.tau_threshold" in changes:
            self.resolver.tau_threshold = changes["resolver.tau_threshold"]

    def _on_target(self, msg: CartesianTarget) -> None:
        stamp = cv.from_time(msg.header.stamp)
        sample = cv.msg_to_target(msg)
        if sample is None:
            self.count("dropped_non_finite")
            # The core reports it as an invalid target and keeps the last setpoint.
            sample = CartesianSample(t=stamp / cv.NS, x=np.full(2, np.nan), xd=np.zeros(2),
                                     xdd=np.zeros(2), index=msg.index, final=msg.final)
        step = self.resolver.step(sample, self.dt)
        self.count("targets")
        if step.status != ResolverStatus.OK:
            self.count(f"status_{step.status.name.lower()}")
        if step.has_setpoint:
            self.setpoint_pub.publish(cv.setpoint_to_msg(step.q, step.qd, step.qdd, stamp, self.names, msg.index))
        self.state_pub.publish(cv.resolver_state_to_msg(step, stamp))
        changed = step.status != self.last_status
        self.last_status = step.status
        if changed or msg.final or msg.index % DIAGNOSTICS_EVERY == 0:
            level = "ok" if step.status in (ResolverStatus.OK, ResolverStatus.AT_LIMIT) else "warn"
            self.publish_diagnostics(stamp, level, step.status_text, index=msg.index, status=step.status.name)


def main(args=None) -> int:
    return spin_node(RedundancyResolverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
