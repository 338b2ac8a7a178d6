"""``computed_torque_controller``: joint setpoints + joint states in, torques out.

τ = M̂(q) v + ĥ(q, q̇), v = q̈_d + Kd (q̇_d − q̇) + Kp (q_d − q) (redlink.control). It answers
every ``/joint_states`` message with one ``/effort_command`` (std_msgs/Float64MultiArray,
one torque per joint, N·m) and one ``/controller_state``.

* lockstep: the answer to the state stamped t_k uses the setpoint stamped t_k, waiting
  for it if it has not arrived yet, so a run is deterministic;
* realtime: the newest setpoint not later than t_k (zero-order hold).

``controller.omega_n``, ``controller.kp`` and ``controller.kd`` may be changed while it runs.

Actuator failures (``/joint_modes``): the controller is a
:class:`~redlink.dynamics.FaultTolerantController` (the plain computed torque while every
joint is healthy); from the step of a change on it sends zero torque to the failed joints
and the torque that is exact for the failed arm to the others. In lockstep the answer to a
state at or after a scheduled change (``sim.failures``) waits for the change's message, so
it is applied at exactly its step (:mod:`redlink_nodes.joint_modes`); in real time and for
changes requested at run time, from the first state answered after the message arrived.
A closed chain is controlled in its actuated coordinates.
"""

from __future__ import annotations

import functools

from rclpy.qos import HistoryPolicy, QoSProfile

from redlink import scenario as sc
from redlink_msgs.msg import ControllerState
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from . import conversions as cv
from . import wire
from .base import PIPELINE_QOS, RedlinkNode, ShutdownMixin, realtime_scheduling, spin_node
from .joint_modes import ModeFollower

DIAGNOSTICS_EVERY = 1000  # control periods


class ComputedTorqueControllerNode(ShutdownMixin, RedlinkNode):
    def __init__(self, **kwargs):
        super().__init__("computed_torque_controller",
                         sections=("scenario", "mechanism", "trajectory", "resolver", "controller", "sim"), **kwargs)
        cfg = self.cfg
        self.mechanism = self.build("mechanism", lambda: sc.build_mechanism(cfg))
        self.controller = self.build("controller", lambda: sc.build_controller(cfg, self.mechanism))
        trajectory = self.build("trajectory", lambda: sc.build_trajectory(cfg))
        steps = sc.step_count(cfg, trajectory)
        schedule = self.build("failures", lambda: sc.build_failure_schedule(cfg, self.mechanism, steps))
        self.n = self.mechanism.n
        self.dt = cfg["sim.dt"]
        self.lockstep = cfg["sim.mode"] == "lockstep"
        self.names = cv.joint_names(self.n)
        self.setpoints: dict[int, tuple] = {}
        self.latest_setpoint = None
        self.pending_state = None
        #: None: the rest of an answer (:meth:`_after_effort`) follows the torque at once.
        #: Composed with the simulator in one real-time thread (redlink_sim.control_loop),
        #: a function that queues it until the simulator has taken the torque in.
        self.defer = None
        self.modes = ModeFollower(self, self.n, self.dt, schedule, self._try_pending)
        self.effort_pub = self.create_publisher(Float64MultiArray, "/effort_command", PIPELINE_QOS)
        self.state_pub = self.create_publisher(ControllerState, "/controller_state", PIPELINE_QOS)
        # Raw CDR in and out (redlink_nodes.wire): the rclpy message classes cost ~20 µs a message.
        self.create_subscription(JointTrajectory, "/joint_setpoint", self._on_setpoint, PIPELINE_QOS, raw=True)
        # Realtime: only the newest state is worth an answer; a deep queue would turn a busy
        # moment into a growing delay between the state and the torque that answers it.
        state_qos = PIPELINE_QOS if self.lockstep else QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=PIPELINE_QOS.reliability,
            durability=PIPELINE_QOS.durability)
        self.create_subscription(JointState, "/joint_states", self._on_state, state_qos, raw=True)
        self.get_logger().info(f"computed torque, Kp = {self.controller.kp.tolist()}, Kd = {self.controller.kd.tolist()}")

    def apply_parameters(self, cfg, changes):
        # The stability bound at sim.dt was checked by base (config.check_combined); the
        # new gains come in over controller.blend_time so the torque does not jump.
        if not any(k in changes for k in ("controller.omega_n", "controller.kp", "controller.kd")):
            return
        kp = cfg["controller.kp"] or None
        kd = cfg["controller.kd"] or None
        steps = int(round(cfg["controller.blend_time"] / self.dt))
        self.controller.set_gains(omega_n=cfg["controller.omega_n"], kp=kp, kd=kd, blend_steps=steps)

    def _on_setpoint(self, data: bytes) -> None:
        decoded = wire.decode_setpoint(data, self.n)
        if decoded is None or not wire.finite(*decoded[2:]):
            self.count("dropped_setpoints")
            return
        stamp, _frame_id, q_des, qd_des, qdd_des = decoded
        sp = (stamp, q_des, qd_des, qdd_des)
        self.setpoints[stamp] = sp
        if self.latest_setpoint is None or stamp >= self.latest_setpoint[0]:
            self.latest_setpoint = sp
        self._try_pending()

    def _try_pending(self) -> None:
        """Answer the waiting state once its setpoint is here: in lockstep the one with its
        stamp (and its scheduled mode changes), in real time the newest one not after it
        (the first state may arrive before any setpoint; it is answered when one comes)."""
        if self.pending_state is None:
            return
        stamp = self.pending_state[0]
        if self.lockstep:
            sp = self.setpoints.get(stamp)
            if sp is None or not self.modes.ready(stamp):
                return
        else:
            sp = self._newest_setpoint_until(stamp)
            if sp is None:
                return
        state, self.pending_state = self.pending_state, None
        self._control(state, sp)

    def _apply_modes(self, stamp: int) -> None:
        for _, locked, limp, _q, reason in self.modes.due(stamp):
            self.controller.set_failed_joints(locked, limp)
            self.count("mode_changes")
            self.publish_diagnostics(stamp, "warn", f"joint modes changed: {reason}; zero torque to the failed "
                                     f"joint(s)", modes=",".join(self.controller.joint_modes))

    def _on_state(self, data: bytes) -> None:
        decoded = wire.decode_joint_state(data, self.n)
        if decoded is None or not wire.finite(decoded[1], decoded[2]):
            self.count("dropped_states")
            return
        st = decoded[:3]                  # (stamp_ns, q, qd)
        if self.lockstep:
            self.pending_state = st  # answered as soon as its setpoint (and a scheduled change) arrived
            self._try_pending()
            return
        if "realtime_scheduling" not in self.status_values:
            # At the first state, not at start-up: a FIFO process importing numpy would
            # hold a core from the nodes still starting.
            self.status_values["realtime_scheduling"] = realtime_scheduling(self.cfg["sim.realtime_priority"])
            self.get_logger().info(f"real time: {self.status_values['realtime_scheduling']}")
        # Zero-order hold: the newest setpoint stamped at or before t_k (the generator
        # runs ahead of the clock, so the newest one received may be for the future).
        self.pending_state = st   # replaces an older unanswered one: only the newest counts
        self._try_pending()
        if self.pending_state is not None:
            self.count("no_setpoint_yet")

    def _newest_setpoint_until(self, stamp: int):
        best = None
        for s, sp in self.setpoints.items():
            if s <= stamp and (best is None or s > best[0]):
                best = sp
        return best

    def _control(self, state, setpoint) -> None:
        stamp, q, qd = state
        sp_stamp, q_des, qd_des, qdd_des = setpoint
        self._apply_modes(stamp)
        out = self.controller.compute(q, qd, q_des, qd_des, qdd_des)
        self.effort_pub.publish(wire.encode_effort(out.tau))
        after = functools.partial(self._after_effort, state, setpoint, out)
        if self.defer is None:
            after()
        else:
            self.defer(after)

    def _after_effort(self, state, setpoint, out) -> None:
        """What answers a state besides the torque: ``/controller_state``, the counters,
        the periodic status."""
        stamp, q, qd = state
        sp_stamp, q_des, qd_des, qdd_des = setpoint
        k = int(round(stamp / (self.dt * cv.NS)))
        self.state_pub.publish(wire.encode_controller_state(stamp, self.names, q_des, qd_des, qdd_des, q, qd, out, k))
        self.count("commands")
        if out.saturated.any():
            self.count("saturated_periods")
        # Keep the setpoint just used (realtime holds it until a newer one is due).
        for old in [s for s in self.setpoints if s < sp_stamp]:
            del self.setpoints[old]
        if k % DIAGNOSTICS_EVERY == 0:
            self.publish_diagnostics(stamp, "ok", "tracking", index=k)


def main(args=None) -> int:
    return spin_node(ComputedTorqueControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
