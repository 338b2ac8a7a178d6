"""``redundancy_resolver``: CP targets in (``/cp_target``), optimal joint setpoints out.

Publishes ``/joint_setpoint`` (trajectory_msgs/JointTrajectory, one point with positions,
velocities and accelerations; the header stamp is the target's) and ``/resolver_state``
for every target. An unreachable or non-finite target keeps the last feasible setpoint,
which is published again with zero velocity, and the state says why; NaN never leaves
the node. ``resolver.objective`` (and its exponent/terms), ``resolver.gain`` and
``resolver.tau_threshold`` may be changed while it runs.

Actuator failures (``/joint_modes``, :mod:`redlink_nodes.joint_modes`): the resolver
removes the failed joints from the task (``set_failed_joints`` with the angles at the
change: a locked joint is held where the plant locked it) and redistributes it over the
remaining joints; the first ``/resolver_state`` after the change and a ``/diagnostics``
status say it re-planned. With too few joints left the core holds the last setpoint with
zero velocity (status TOO_FEW_JOINTS). Targets at or after a scheduled change
(``sim.failures``) wait for its ``/joint_modes`` message, and while a joint is limp each
target k waits for ``/joint_states`` k (the limp joint's measured angle, which the healthy
joints then absorb), exactly as :mod:`redlink.runner` does; elsewhere targets are
resolved as soon as they arrive (ahead of the simulated clock).

Targets are claims to check (issue 12): before a target touches the resolver's state it
must carry the run's MAC (with a run key, :mod:`redlink_nodes.provenance`) and pass the
:class:`redlink.trajectory.continuity.TargetGate`: in sequence (index after the last
accepted one, stamp = index·dt) and within the path's own speed and acceleration of the
last accepted target. Refused targets are counted (``dropped_targets_<why>``) and said once
in the log and /diagnostics; the continuation state only moves on an accepted target.
Unexpected publishers of ``/cp_target`` are named once (``intruder_cp_target``).

Real time: a target whose setpoint would be out of the controller's window by the time it
is out (more than ``setpoint_hold.HOLD_AFTER`` periods behind the clock plus the running
mean of a solve's wall time: the controller would hold it at rest) is not worth solving;
the resolver skips it (``skipped_late_targets``, and a
warning the first time it falls behind), and the next target it solves is given the time
since the last one solved, so the rates stay consistent. Setpoints carry the MAC in their
frame_id (``step:<k> mac:…``).
"""

from __future__ import annotations

import time
from collections import deque

from redlink import scenario as sc
from redlink_msgs.msg import CartesianTarget, ResolverState
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from redlink.redundancy import ResolverStatus
from redlink.trajectory import CartesianSample
from redlink.control.setpoint_hold import HOLD_AFTER
from redlink.trajectory.continuity import TargetGate, path_limits
from redlink.goals import GoalLimits, hold_sample
import numpy as np

from . import conversions as cv
from . import provenance
from . import wire
from .base import PIPELINE_PRIORITY_BELOW, PIPELINE_QOS, RedlinkNode, ShutdownMixin, spin_node
from .joint_modes import ModeFollower

DIAGNOSTICS_EVERY = 500  # targets


class RedundancyResolverNode(ShutdownMixin, RedlinkNode):
    def __init__(self, **kwargs):
        super().__init__("redundancy_resolver", **kwargs)
        cfg = self.cfg
        self.mechanism = self.build("mechanism", lambda: sc.build_mechanism(cfg))
        self.trajectory = self.build("trajectory", lambda: sc.build_trajectory(cfg))
        self.resolver = self.build("resolver", lambda: sc.build_resolver(cfg, self.mechanism))
        q0, _ = self.build("start", lambda: sc.initial_state(cfg, self.mechanism, self.trajectory))
        steps = sc.step_count(cfg, self.trajectory)
        schedule = self.build("failures", lambda: sc.build_failure_schedule(cfg, self.mechanism, steps))
        self.resolver.reset(q0)
        # A node started on its own (ros2 run) checks its gain as the launcher does.
        self.build("resolver.gain", lambda: sc.check_self_motion_gain(cfg, self.mechanism, q0,
                                                                      self.trajectory.sample(0.0, index=0)))
        # A standing stack holds for minutes between goals: the same target at rest, answered
        # by the same setpoint at rest without a solve (RedundancyResolver.resolve).
        self.resolver.hold_at_rest = bool(cfg["sim.standing"])
        self.dt = cfg["sim.dt"]
        self.step_ns = sc.stamp_ns(1, self.dt)
        self.lockstep = cfg["sim.mode"] == "lockstep"
        # Targets lost on the way (a reader history overrun) may be skipped, at most as many
        # as the generator runs ahead; a forged far index is refused.
        # A standing stack's targets come from goals (path_server), each checked against the
        # goals.*_max caps before it is accepted: those caps are the gate's limits.
        limits = GoalLimits.from_config(cfg).gate_limits() if cfg["sim.standing"] else \
            path_limits(self.trajectory, self.dt, steps)
        # A standing stack resynchronises after targets lost on the way (a starved process on a
        # loaded machine lost 179 at once): with a gap limit, every later target was refused
        # for good. The stamps (index·dt), the caps over the gap and the MAC still apply.
        gap = steps if cfg["sim.standing"] else cfg["trajectory.lookahead"]
        self.gate = TargetGate(limits, self.dt, steps,
                               self.trajectory.sample(0.0, index=0), max_gap=gap)
        self.last_resolved = -1            # index of the last target solved
        self.last_handled = -1             # index of the last target solved or skipped late
        self.steps = None if cfg["sim.standing"] else steps   # targets of a run of known length
        self.solve_lead_ns = 0.0           # real time: running mean of a solve's wall time (ns)
        self.stale_ns = HOLD_AFTER * self.step_ns   # the controller's window (redlink.control.setpoint_hold)
        self.guard = provenance.InputGuard(self, ["cp_target"])
        self.segment_exchange = None
        if cfg["resolver.segment_nodes"]:
            # The segments as nodes (redlink_nodes.segments): this node hands each its request
            # and gathers the replies; it forms no Jacobian.
            from .segments import RemoteExchange
            self.segment_exchange = RemoteExchange(self, self.mechanism, self.resolver.blocks,
                                                   cfg["resolver.segment_delay"], cfg["resolver.segment_timeout"],
                                                   self.guard.key)
            self.resolver.use_exchange(self.segment_exchange)
        self.n = self.mechanism.n
        self.names = cv.joint_names(self.n)
        self.setpoint_pub = self.create_publisher(JointTrajectory, "joint_setpoint", PIPELINE_QOS)
        self.state_pub = self.create_publisher(ResolverState, "resolver_state", PIPELINE_QOS)
        self.pending: deque = deque()       # targets waiting for a mode change or a measured state
        self.states: dict[int, np.ndarray] = {}
        self.state_sub = None
        self.modes = ModeFollower(self, self.n, self.dt, schedule, self._drain)
        if any(f.mode == "limp" for f in schedule):
            self._follow_states()            # before the run starts: no state is missed
        # Raw CDR in and out (redlink_nodes.wire): the rclpy message classes cost ~20 µs a message.
        self.sub = self.create_subscription(CartesianTarget, "cp_target", self._on_target, provenance.input_qos(), raw=True)
        self.last_status = ResolverStatus.OK
        self.get_logger().info(f"{self.resolver.method} resolver, objective {self.resolver.objective.name}"
                               + (f", {len(schedule)} scheduled failure(s)" if schedule else ""))

    def apply_parameters(self, cfg, changes):
        # Built (and so checked) before anything changes; the setpoint then blends from the
        # old solution to the new one over resolver.blend_time (RedundancyResolver.change).
        objective = sc.build_objective(cfg) if any(k.startswith("resolver.objective") for k in changes) else None
        gain = changes.get("resolver.gain") if hasattr(self.resolver, "gain") else None
        if (objective is not None or gain is not None) and cfg["resolver.method"] == "gradient_projection" \
                and getattr(self.resolver, "q", None) is not None:
            # The new gain or objective's self-motion at the current setpoint, held there.
            x, y, phi = sc.end_effector_pose(self.mechanism, self.resolver.q)
            sc.check_self_motion_gain(cfg, self.mechanism, self.resolver.q,
                                      hold_sample([x, y], phi, cfg["trajectory.posture"] != "free"))

        def mutate(resolver):
            if objective is not None:
                resolver.set_objective(objective)
            if gain is not None:
                resolver.gain = gain
            if "resolver.tau_threshold" in changes:
                resolver.tau_threshold = changes["resolver.tau_threshold"]

        blend = objective is not None or gain is not None
        self.resolver.change(mutate, cfg["resolver.blend_time"] if blend else 0.0)
        if blend and self.resolver.blending:
            self.get_logger().info(f"blending the change in over {cfg['resolver.blend_time']:g} s")

    # ---------------------------------------------------------- inputs
    def _follow_states(self) -> None:
        """Subscribe to /joint_states (transient-local: the recent history comes too)."""
        if self.state_sub is None:
            self.guard.add_topic("joint_states")
            self.state_sub = self.create_subscription(JointState, "joint_states", self._on_state, provenance.input_qos(),
                                                      raw=True)

    def _on_state(self, data: bytes) -> None:
        if not self.guard.accepts(data, "joint_states", "states"):
            return
        st = wire.decode_joint_state(data, self.n)
        if st is None or not wire.finite(st[1], st[2]) or st[0] % self.step_ns:
            self.count("dropped_states")
            return
        self.states[st[0]] = st[1]
        self._drain()

    def _on_target(self, data: bytes) -> None:
        if not self.guard.accepts(data, "cp_target", "targets"):
            return
        target = wire.decode_target(data)
        if target is None:
            return self._refused("malformed", "not a CartesianTarget")
        why = self.gate.refuse(target.index, target.stamp_ns, self.step_ns, wire.target_sample(target))
        if why is not None:
            return self._refused("jump" if "beyond what the path allows" in why else "out_of_sequence",
                                 f"target {target.index}: {why}")
        self.pending.append(target)
        self._drain()

    def _refused(self, kind: str, text: str) -> None:
        """Count a refused target; the first of each kind is said in the log and /diagnostics."""
        self.count_dropped("dropped_targets", kind, lambda: (
            f"{text}: refused; publishers of {self.guard.resolved('cp_target')}: "
            f"{self.guard.describe_publishers('cp_target')}"))

    def _drain(self) -> None:
        """Resolve the waiting targets in order, as far as modes and states allow."""
        while self.pending:
            msg = self.pending[0]
            stamp = msg.stamp_ns
            if not self.modes.ready(stamp):
                return                       # a scheduled failure at or before this target: wait for it
            replanned = []
            for _, locked, limp, q, reason in self.modes.due(stamp):
                self.resolver.set_failed_joints(locked, limp, q=q)
                replanned.append(reason)
                if limp.any():
                    self._follow_states()
            failed = self.resolver.failed_joints
            if failed is not None and failed.limp.any() and not replanned:
                q = self.states.get(stamp)
                if q is None:
                    return                   # the limp joint's measured angle at this step is not here yet
                self.resolver.update_failed_positions(q)
            for s in [s for s in self.states if s <= stamp]:
                del self.states[s]
            self.pending.popleft()
            self._resolve(msg, stamp, replanned)

    # ------------------------------------------------------------ solve
    def _resolve(self, msg: wire.TargetData, stamp: int, replanned: list) -> None:
        if msg.index > self.last_handled + 1:
            # Targets that never came (a reader history overrun on a starved process): the
            # gate lets the next one through, and they are counted, not solved.
            self.count("lost_targets", msg.index - self.last_handled - 1)
        if (not self.lockstep and not replanned and not msg.final
                and stamp + self.stale_ns < self.get_clock().now().nanoseconds + self.solve_lead_ns):
            # Real time: by the time its setpoint could be out (the clock plus what a solve
            # takes) it would be older than the controller tracks (it holds it at rest):
            # solving it would only delay the targets still ahead.
            if "skipped_late_targets" not in self.counters:
                text = (f"falling behind: target {msg.index} (t = {stamp / cv.NS:.6g} s) is more than "
                        f"{HOLD_AFTER} periods behind the clock; skipping late targets")
                self.get_logger().warning(text)
                self.publish_diagnostics(stamp, "warn", text, index=msg.index)
            self.count("skipped_late_targets")
            self.last_handled = max(self.last_handled, msg.index)
            return
        if not self.lockstep:
            # On the control path (one setpoint a period), so under SCHED_FIFO too, below the
            # simulator and the controller, whose periods come first. At normal priority, on a
            # busy machine it waited for a core behind every other process: 12-37 % of the
            # targets solved, the rest skipped late, the arm 0.6-0.8 m off the path.
            self.enter_realtime(below=PIPELINE_PRIORITY_BELOW)
        started = time.monotonic()
        sample = wire.target_sample(msg)
        if sample is None:
            self.count("dropped_non_finite")
            # The core reports it as an invalid target and keeps the last setpoint.
            sample = CartesianSample(t=stamp / cv.NS, x=np.full(2, np.nan), xd=np.zeros(2),
                                     xdd=np.zeros(2), index=msg.index, final=msg.final)
        # The time since the last target solved (more than dt after skipped or lost targets).
        gap = msg.index - self.last_resolved if self.last_resolved >= 0 else 1
        self.last_resolved = msg.index
        self.last_handled = max(self.last_handled, msg.index)
        step = self.resolver.resolve(sample, self.dt * max(gap, 1))   # step + run-time blends + joint limits
        self.count("targets")
        if step.status != ResolverStatus.OK:
            self.count(f"status_{step.status.name.lower()}")
        if replanned:
            self.count("replans")
            text = self._replan_text(replanned)
            step.status_text = text if step.status == ResolverStatus.OK else f"{text}; {step.status_text}"
        if step.has_setpoint:
            self.setpoint_pub.publish(self.guard.seal(wire.encode_setpoint(
                step.q, step.qd, step.qdd, stamp, self.names, msg.index,
                frame_id=self.guard.tag(f"step:{msg.index}")), "joint_setpoint"))
            self.published(self.setpoint_pub)
        self.state_pub.publish(wire.encode_resolver_state(step, stamp))
        self.published(self.state_pub)
        if not self.lockstep:   # real time: how far ahead of the clock a target must be to be solved in time
            took = (time.monotonic() - started) * cv.NS
            # At most half the controller's window: one slow solve (a start-up one, a busy
            # core) once made the mean exceed the lead the targets come with, and every later
            # target looked late and was skipped, for good (a standing stack held for ever).
            self.solve_lead_ns = min(self.solve_lead_ns + 0.1 * (took - self.solve_lead_ns), 0.5 * self.stale_ns)
        changed = step.status != self.last_status
        self.last_status = step.status
        if replanned:
            self.publish_diagnostics(stamp, "warn", step.status_text, index=msg.index, status=step.status.name,
                                     replanned_at_index=msg.index)
            self.get_logger().warning(step.status_text)
        elif changed or msg.final or msg.index % DIAGNOSTICS_EVERY == 0:
            level = "ok" if step.status in (ResolverStatus.OK, ResolverStatus.AT_LIMIT) else "warn"
            self.publish_diagnostics(stamp, level, step.status_text, index=msg.index, status=step.status.name)

    def on_shutdown(self) -> None:
        """The process ends: a last status with every counter. A run of known length ended
        while this resolver was behind the clock (real time, a starved process) leaves
        targets it neither solved nor skipped: they are counted as
        ``unresolved_at_end`` (the ones after the last it handled), so that every target
        of the run is accounted for: ``targets`` (solved) + ``skipped_late_targets`` +
        ``lost_targets`` + ``unresolved_at_end`` = the run's steps."""
        values = {}
        if self.steps is not None and self.last_handled < self.steps - 1:
            values["unresolved_at_end"] = self.steps - 1 - self.last_handled
            self.get_logger().warning(f"the run ended with {values['unresolved_at_end']} target(s) after index "
                                      f"{self.last_handled} not resolved (this resolver was behind the clock)")
        self.publish_diagnostics(self.get_clock().now().nanoseconds, "warn" if values else "ok",
                                 "stopped" + (f": {values['unresolved_at_end']} target(s) not resolved"
                                              if values else ""), index=self.last_handled, **values)

    def _replan_text(self, reasons: list) -> str:
        failed = self.resolver.failed_joints
        after = "; ".join(reasons)
        if failed is None:
            return f"re-planned after {after}: every joint healthy, the resolver's own method again"
        healthy = ", ".join(str(i) for i in np.flatnonzero(failed.healthy))
        return f"re-planned after {after}: {failed.text()}, the task goes to joint(s) {healthy or 'none'}"


    def destroy_node(self) -> None:
        if getattr(self, "segment_exchange", None) is not None:
            self.segment_exchange.stop()
        super().destroy_node()


def main(args=None) -> int:
    return spin_node(RedundancyResolverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
