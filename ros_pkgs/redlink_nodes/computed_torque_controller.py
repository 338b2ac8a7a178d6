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
it is applied at exactly its step (:mod:`redlink_nodes.joint_modes`); a state produced
after any change (its ``frame_id`` says ``modes:<m>``) waits until the controller has m
``/joint_modes`` messages, so a change requested at run time, or one in real time, is
applied at exactly its step too.
A closed chain is controlled in its actuated coordinates.

Inputs are claims to check (issue 12). A state counts only when it carries the run's MAC
(with a run key, :mod:`redlink_nodes.provenance`), is finite, has a stamp k·dt and comes
after the last state answered; a setpoint only when authenticated, finite, with
``frame_id`` ``step:<k>`` and stamp k·dt, and the first for its step. The rest is dropped
and counted (``dropped_states_<why>``, ``dropped_setpoints_<why>``); unexpected publishers
are named once (``intruder_joint_states``, ``intruder_joint_setpoint``). Each command says
which step it answers: ``layout.dim[0].label`` = ``step:<k>`` (and the MAC).

Real time, when the setpoints fall behind (:class:`redlink.control.setpoint_hold.SetpointHold`):
a setpoint more than a few periods older than the state is held at rest (zero velocity and
acceleration; ``held_setpoint_periods``), and when fresh ones come back the reference
approaches them over a stated time instead of jumping (``approached_setpoints``).
"""

from __future__ import annotations

import bisect
import functools

from rclpy.qos import HistoryPolicy, QoSProfile

from redlink import scenario as sc
from redlink.control.setpoint_hold import HOLD_AFTER, SetpointHold
from redlink_msgs.msg import ControllerState
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from . import conversions as cv
from . import provenance
from . import wire
from .base import PIPELINE_QOS, spin_node
from .joint_modes import ModeFollower
from .lifecycle import ManagedNode

DIAGNOSTICS_EVERY = 1000  # control periods
#: s: the longest the first real-time answer waits for the resolver to get its lead.
PRIME_WAIT = 1.0


class SetpointBuffer:
    """The setpoints received and not yet superseded, ``(stamp_ns, q, qd, qdd)`` by stamp.

    Real time asks every period for the newest one not after the state's stamp, while the
    resolver may be hundreds of periods ahead of the clock (a standing stack's targets, a
    loop that overran): scanning the whole store each period took a third of the composed
    loop's thread on a slow machine, which then overran and braked the arm. The stamps are
    kept sorted (they arrive in order; a late one is inserted by bisection), so the query
    and the pruning are bisections.
    """

    def __init__(self):
        self.by_stamp: dict[int, tuple] = {}
        self.stamps: list[int] = []

    def __contains__(self, stamp: int) -> bool:
        return stamp in self.by_stamp

    def __len__(self) -> int:
        return len(self.stamps)

    def get(self, stamp: int):
        return self.by_stamp.get(stamp)

    def add(self, setpoint: tuple) -> None:
        stamp = setpoint[0]
        self.by_stamp[stamp] = setpoint
        if not self.stamps or stamp > self.stamps[-1]:
            self.stamps.append(stamp)
        else:
            bisect.insort(self.stamps, stamp)

    def newest_until(self, stamp: int):
        """The setpoint with the largest stamp ≤ ``stamp``, or None."""
        i = bisect.bisect_right(self.stamps, stamp)
        return self.by_stamp[self.stamps[i - 1]] if i else None

    def drop_before(self, stamp: int) -> None:
        """Forget the setpoints stamped before ``stamp`` (the one in use stays)."""
        i = bisect.bisect_left(self.stamps, stamp)
        for old in self.stamps[:i]:
            del self.by_stamp[old]
        del self.stamps[:i]


class ComputedTorqueControllerNode(ManagedNode):
    """A managed node (:mod:`redlink_nodes.lifecycle`): configure builds the model and the
    topics, activate starts tracking, and while inactive (deactivated, or configured and not
    yet activated) every state is answered with the holding torque: the computed torque
    to the configuration at deactivation at rest (gravity compensation + PD,
    :meth:`redlink.control.setpoint_hold.SetpointHold.hold`). Activated again, the reference
    approaches the live setpoints from that hold at rest (no jump in the torque)."""

    def __init__(self, **kwargs):
        super().__init__("computed_torque_controller", **kwargs)
        #: Composed with the simulator in one real-time thread (redlink_sim.control_loop),
        #: a function that queues the rest of an answer until the simulator has the torque.
        self.defer = None
        self.start_lifecycle()

    def configure_node(self) -> None:
        cfg = self.cfg
        self.mechanism = self.build("mechanism", lambda: sc.build_mechanism(cfg))
        self.controller = self.build("controller", lambda: sc.build_controller(cfg, self.mechanism))
        # The controller does not know the path: the failure times are checked against the
        # run's length by the simulator (and by redlink run before anything starts).
        schedule = self.build("failures", lambda: sc.build_failure_schedule(cfg, self.mechanism, None))
        self.n = self.mechanism.n
        self.dt = cfg["sim.dt"]
        self.lockstep = cfg["sim.mode"] == "lockstep"
        self.names = cv.joint_names(self.n)
        self.setpoints = SetpointBuffer()
        self.pending_state = None
        self.step_ns = sc.stamp_ns(1, self.dt)
        self.last_answered = -1            # stamp of the last state answered (ns)
        self.hold = SetpointHold(self.dt)
        # Real time: state 0's answer starts the simulator's wall clock. It waits until the
        # resolver is the controller's own hold window ahead (the setpoint of step
        # HOLD_AFTER, the generator's default lead; the controller does not know the path
        # or its lookahead), or PRIME_WAIT s after the first setpoint: a resolver still
        # warming up (its first solves, the other processes' start-up on two cores)
        # otherwise began the run behind the clock, and its late setpoints were held.
        self.prime_ns = sc.stamp_ns(HOLD_AFTER, self.dt)
        self.first_setpoint_at: float | None = None
        self.prime_timer = None if self.lockstep else self.create_timer(0.02, self._try_pending)
        self.reference_mode = "live"
        self.last_ref = None               # (q_des, qd_des) of the last answer: where a deactivation stops from
        self.modes = ModeFollower(self, self.n, self.dt, schedule, self._try_pending)
        self.pending_modes = 0             # /joint_modes messages the waiting state was produced under
        self.guard = provenance.InputGuard(self, ["joint_setpoint", "joint_states"])
        self.effort_pub = self.create_publisher(Float64MultiArray, "effort_command", PIPELINE_QOS)
        self.state_pub = self.create_publisher(ControllerState, "controller_state", PIPELINE_QOS)
        # Raw CDR in and out (redlink_nodes.wire): the rclpy message classes cost ~20 µs a message.
        self.create_subscription(JointTrajectory, "joint_setpoint", self._on_setpoint, provenance.input_qos(), raw=True)
        # Realtime: only the newest state is worth an answer; a deep queue would turn a busy
        # moment into a growing delay between the state and the torque that answers it.
        state_qos = provenance.input_qos() if self.lockstep else QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=PIPELINE_QOS.reliability,
            durability=PIPELINE_QOS.durability)
        self.create_subscription(JointState, "joint_states", self._on_state, state_qos, raw=True)
        self.get_logger().info(f"computed torque, Kp = {self.controller.kp.tolist()}, Kd = {self.controller.kd.tolist()}")

    def drop_model(self) -> None:
        self.mechanism = self.controller = self.modes = self.guard = None
        self.setpoints, self.pending_state = SetpointBuffer(), None

    def activate_node(self) -> None:
        """Track again: from a hold, the next setpoints are approached from it at rest."""
        self.hold.release()
        self._transition_status("active", "tracking the setpoints")
        self._try_pending()

    def deactivate_node(self) -> None:
        """Stop the reference from where it was (the last answer's) and hold it at rest (or
        hold the next state's configuration, if none was answered yet)."""
        if self.last_ref is not None:
            self.hold.hold(self.last_ref[0], self.last_ref[1], self.last_answered // self.step_ns)
        held = "" if self.hold.held is None else f" q = {[round(float(v), 6) for v in self.hold.held]}"
        self._transition_status("inactive", "holding" + held)
        self._try_pending()   # a state waiting for its setpoint is answered with the hold now

    def _transition_status(self, state: str, message: str) -> None:
        """A transition, once in /diagnostics (and the bag), stamped with the last state answered."""
        stamp = max(self.last_answered, 0)
        self.publish_diagnostics(stamp, "ok", f"{state}: {message}", lifecycle=state, index=stamp // self.step_ns)

    def apply_parameters(self, cfg, changes):
        # The stability bound at sim.dt was checked by base (config.check_combined); the
        # new gains come in over controller.blend_time so the torque does not jump.
        if not any(k in changes for k in ("controller.omega_n", "controller.kp", "controller.kd")):
            return
        kp = cfg["controller.kp"] or None
        kd = cfg["controller.kd"] or None
        steps = int(round(cfg["controller.blend_time"] / self.dt))
        self.controller.set_gains(omega_n=cfg["controller.omega_n"], kp=kp, kd=kd, blend_steps=steps)

    def _drop(self, what: str, why: str) -> None:
        """Count an input that is not acted on; say it once per reason."""
        self.count(f"dropped_{what}")
        key = f"dropped_{what}_{why}"
        if key not in self.counters:
            topic = "joint_setpoint" if what == "setpoints" else "joint_states"
            self.get_logger().warning(f"{self.guard.resolved(topic)}: dropped a sample ({why}); publishers: "
                                      f"{self.guard.describe_publishers(topic)}")
        self.count(key)

    def _on_setpoint(self, data: bytes) -> None:
        if not self.guard.accepts(data, "joint_setpoint", "setpoints"):
            return
        decoded = wire.decode_setpoint(data, self.n)
        if decoded is None:
            return self._drop("setpoints", "malformed")
        if not wire.finite(*decoded[2:]):
            return self._drop("setpoints", "non_finite")
        stamp, frame_id, q_des, qd_des, qdd_des = decoded
        step = provenance.parse_step(frame_id)
        if step is None or stamp != step * self.step_ns:
            return self._drop("setpoints", "wrong_step")       # frame_id step:<k> and stamp k·dt disagree
        if stamp in self.setpoints or (self.lockstep and stamp <= self.last_answered):
            return self._drop("setpoints", "duplicate")        # the first setpoint of a step stands
        sp = (stamp, q_des, qd_des, qdd_des)
        self.setpoints.add(sp)
        self._try_pending()

    def _try_pending(self) -> None:
        """Answer the waiting state once its setpoint is here: in lockstep the one with its
        stamp (and its scheduled mode changes), in real time the newest one not after it
        (the first state may arrive before any setpoint; it is answered when one comes)."""
        if self.pending_state is None:
            return
        stamp = self.pending_state[0]
        if self.modes.received < self.pending_modes:
            return                      # the state was produced under a change not here yet
        if not self.active:        # holding: no setpoint needed (a scheduled mode change still is)
            if self.lockstep and not self.modes.ready(stamp):
                return
            sp = (stamp, None, None, None)
        elif self.lockstep:
            sp = self.setpoints.get(stamp)
            if sp is None or not self.modes.ready(stamp):
                return
        else:
            sp = self.setpoints.newest_until(stamp)
            if sp is None or not self._primed():
                return
        state, self.pending_state = self.pending_state, None
        self._control(state, sp)

    def _primed(self) -> bool:
        """Real time: may the first state be answered (see ``prime_ns``)? Always after it."""
        if self.prime_timer is None:
            return True
        import time
        if self.first_setpoint_at is None:
            self.first_setpoint_at = time.monotonic()
        if self.setpoints.stamps[-1] >= self.prime_ns or time.monotonic() - self.first_setpoint_at > PRIME_WAIT:
            self.prime_timer.cancel()
            self.prime_timer = None
            return True
        return False

    def _apply_modes(self, stamp: int) -> None:
        for _, locked, limp, _q, reason in self.modes.due(stamp):
            self.controller.set_failed_joints(locked, limp)
            self.count("mode_changes")
            self.publish_diagnostics(stamp, "warn", f"joint modes changed: {reason}; zero torque to the failed "
                                     f"joint(s)", modes=",".join(self.controller.joint_modes))

    def _on_state(self, data: bytes) -> None:
        if not self.guard.accepts(data, "joint_states", "states"):
            return
        decoded = wire.decode_joint_state(data, self.n)
        if decoded is None:
            return self._drop("states", "malformed")
        if not wire.finite(decoded[1], decoded[2]):
            return self._drop("states", "non_finite")
        st = decoded[:3]                  # (stamp_ns, q, qd)
        modes = provenance.parse_modes(provenance.read_tag(data, "joint_states"))
        if st[0] % self.step_ns:
            return self._drop("states", "wrong_step")          # not a step's stamp k·dt
        if st[0] <= self.last_answered or (self.pending_state is not None and st[0] < self.pending_state[0]):
            return self._drop("states", "stale")               # answered already, or older than the waiting one
        self.pending_modes = modes
        if self.lockstep:
            self.pending_state = st  # answered as soon as its setpoint (and a scheduled change) arrived
            self._try_pending()
            return
        self.enter_realtime()
        # Zero-order hold: the newest setpoint stamped at or before t_k (the generator
        # runs ahead of the clock, so the newest one received may be for the future).
        self.pending_state = st   # replaces an older unanswered one: only the newest counts
        self._try_pending()
        if self.pending_state is not None:
            self.count("no_setpoint_yet")

    def _control(self, state, setpoint) -> None:
        stamp, q, qd = state
        sp_stamp, q_des, qd_des, qdd_des = setpoint
        self._apply_modes(stamp)
        k = stamp // self.step_ns
        self.last_answered = stamp
        if not self.active:       # inactive: the holding torque (SetpointHold.hold, set at deactivation)
            if not self.hold.forced:
                self.hold.hold(q)
            q_des = qd_des = qdd_des = q
        # Real time: hold a stale setpoint, approach fresh ones after a hold. Lockstep only
        # while a deactivation's hold or its approach lasts (else every step has its setpoint).
        if not self.lockstep or self.hold.engaged:
            q_des, qd_des, qdd_des, mode = self.hold.reference(k, sp_stamp // self.step_ns, q_des, qd_des, qdd_des)
            if not self.active:
                mode = "holding"  # on purpose, not a fall-behind ("held")
            setpoint = (sp_stamp, q_des, qd_des, qdd_des)
            if mode != self.reference_mode:
                self._reference_changed(mode, stamp, k)
        self.last_ref = (q_des, qd_des)
        out = self.controller.compute(q, qd, q_des, qd_des, qdd_des)
        self.effort_pub.publish(self.guard.seal(wire.encode_effort(out.tau, dim_label=self.guard.tag(f"step:{k}")),
                                                "effort_command"))
        self.published(self.effort_pub)
        after = functools.partial(self._after_effort, state, setpoint, out)
        if self.defer is None:
            after()
        else:
            self.defer(after)

    def _reference_changed(self, mode: str, stamp: int, k: int) -> None:
        """Real time: the setpoints fell behind (held) or came back (approach, live); any
        mode: inactive (holding) and back (approach from rest)."""
        old, self.reference_mode = self.reference_mode, mode
        if mode == "approach" or (mode == "live" and old == "held"):
            self.count("approached_setpoints")
        if mode == "held" and "held_setpoint_periods" not in self.counters:
            self.get_logger().warning(f"step {k}: the setpoints fell more than {self.hold.hold_after} periods "
                                      f"behind; holding the last one at rest")
        if mode == "held":
            self.publish_diagnostics(stamp, "warn", f"setpoints behind at step {k}: holding the last one at rest",
                                     index=k)

    def _after_effort(self, state, setpoint, out) -> None:
        """What answers a state besides the torque: ``/controller_state``, the counters,
        the periodic status."""
        stamp, q, qd = state
        sp_stamp, q_des, qd_des, qdd_des = setpoint
        k = int(round(stamp / (self.dt * cv.NS)))
        self.state_pub.publish(wire.encode_controller_state(stamp, self.names, q_des, qd_des, qdd_des, q, qd, out, k))
        self.published(self.state_pub)
        self.count("commands")
        if self.reference_mode == "held":
            self.count("held_setpoint_periods")
        elif self.reference_mode == "holding":
            self.count("holding_periods")   # inactive (lifecycle)
        if out.saturated.any():
            self.count("saturated_periods")
        # Keep the setpoint just used (realtime holds it until a newer one is due).
        self.setpoints.drop_before(sp_stamp)
        if k % DIAGNOSTICS_EVERY == 0:
            self.publish_diagnostics(stamp, "ok", "tracking", index=k)


def main(args=None) -> int:
    return spin_node(ComputedTorqueControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
