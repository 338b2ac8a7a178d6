"""``manipulator_sim``: the simulated arm, and the owner of time.

It integrates the scenario's true dynamics (redlink.dynamics.Plant) and publishes
``/joint_states`` (position, velocity and the effort applied over the last period) and
``/ee_pose`` at every control period, ``/clock`` every ``sim.clock_every`` periods; it
applies ``/effort_command``.

* lockstep (default): state k is published, then the simulator waits for the command
  that answers it before integrating to k+1 — as fast as the pipeline allows and
  deterministic. A command missing for ``sim.command_timeout`` s of wall time stops the
  run with an error (a stalled pipeline).
* realtime: a loop paced by the wall clock (absolute deadlines, not timer periods)
  integrates every period with the newest command (zero-order hold, for at most
  ``sim.command_hold``: past that, with no answer still, it brakes the arm to rest on the
  plant's own model, ``Plant.brake_torque``, and counts ``braked_periods``). A period is in
  time when the command answering its state arrived before the period's deadline;
  otherwise it is missed (``late_commands`` counts the missed ones whose command came
  after the deadline but before the simulator woke, and was still applied). The latency
  from publishing a state to receiving the answer is measured; all go to ``/diagnostics``.
  The loop runs in its own thread, or, composed with the controller in one process
  (:mod:`redlink_sim.control_loop`), in the thread that spins both nodes; composed, the
  step after the answer is integrated as soon as the answer is in, and ``/clock``,
  ``/ee_pose`` and the periodic status go out then, so that only the state itself is
  published at the deadline.

Commands are answers, by their step (issue 12): the controller's command carries the step
it answers (``layout.dim[0].label`` = ``"step:<k>"``) and, with a run key, a MAC
(:mod:`redlink_nodes.provenance`). Only the command that answers the published state k,
authenticated, of the right size and finite, is applied; every other one is dropped and
counted (``dropped_commands`` and ``dropped_commands_<why>``: ``unauthenticated``,
``malformed``, ``unstepped``, ``non_finite``, ``stale`` (an earlier step: late in real time, or
a replay), ``duplicate`` (a second answer to k), ``future``), and a dropped command never
advances the step: lockstep keeps waiting for the real answer, real time holds the last
applied one (and brakes past ``sim.command_hold``). Publishers of ``/effort_command`` other than the expected controller are
named once in /diagnostics (``intruder_effort_command``). A diverging
simulation (non-finite state, speeds far beyond the limits) stops with an error status
and exit code 3, a stalled pipeline (no command within ``sim.command_timeout``) with exit
code 4; the launcher then closes the bag. A torque limit that makes the path
impossible to follow (saturated for ``sim.saturation_time`` with the end effector more
than ``sim.tracking_error_max`` from the path: redlink.control.tracking) stops with an
error status and exit code 6, "tracking impossible", instead of running to "finished".

Closed chains (five-bar, 6-DOF closed chain) are integrated in their actuated coordinates;
``/ee_pose`` carries the pin P with the identity orientation (a closed chain has no
posture: φ = 0 in the message, NaN in :mod:`redlink.runner`), and the largest loop-closure
residual of the run goes into every ``/diagnostics`` status (``loop_residual_max_m``).

Actuator failures: ``sim.failures`` (scheduled, e.g. ``"2:locked@2.0"``) and the service
``~/fail_joint`` (``redlink_msgs/srv/FailJoint``: joint, mode "locked" | "limp" |
"healthy") change joint modes at a step boundary: the change is applied to the plant
before the state of that step is published (a lock is an impact: the state's velocities
change), and ``/joint_modes`` (``redlink_msgs/JointModes``, transient-local) announces it,
stamped with that step, before ``/joint_states``; from then on every state's ``frame_id``
says how many such messages preceded it (``modes:<m>``). A service request applies from the next
step; a bad one (no such joint, unknown mode, already in that mode, the run is over) gets
``success = false`` with a message naming the joint and what is allowed, and the run goes on.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from redlink_msgs.msg import JointModes
from redlink_msgs.srv import FailJoint
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Float64MultiArray

from redlink import scenario as sc
from redlink.control.tracking import TrackingMonitor
from redlink.dynamics import JointModes as CoreJointModes
from redlink.validation import ParameterError
from redlink_nodes import conversions as cv
from redlink_nodes import provenance
from redlink_nodes import wire
from redlink_nodes.base import PIPELINE_QOS, STOPPED_EARLY, normal_scheduling, realtime_scheduling, spin_node
from redlink_nodes.lifecycle import ManagedNode
from rclpy.duration import Duration
from rclpy.task import Future
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from rclpy.qos import DurabilityPolicy

from .latency import LatencyStats

# Transient-local like every redlink topic, so the recorder's one QoS matches all of them;
# as deep as the pipeline's, or a recorder lagging by more than the depth loses clock ticks.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PIPELINE_QOS.depth,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_EVERY = 1000  # periods
#: s: ``sim.wait_for_subscribers = -1`` (auto) waits this long with the /joint_states
#: subscribers unchanged (discovery usually takes 0.1 s here, sometimes seconds).
AUTO_SETTLE = 1.0


#: Latencies behind the median and p99 of the periodic /diagnostics (the final one uses
#: every period's, from a histogram): sorting 10^5 values in the middle of a 1 ms period
#: costs a missed period.
PERIODIC_LATENCY_WINDOW = 1000
#: s: how often a paused real-time loop looks whether it was activated again.
PAUSE_POLL = 0.005
#: Real time: the loop's own thread waking this many periods after a deadline is a stall of
#: the simulator itself (the host held it), and the clock is re-based (:meth:`_run_periods`).
STALL_PERIODS = 5
#: s: how long the simulator waits, at its end, for every subscriber (the recorder) to
#: acknowledge its final status (a busy machine's recorder may take seconds).
FINAL_STATUS_ACK_TIMEOUT = 15.0


class ManipulatorSim(ManagedNode):
    """``loop_in_thread`` (real time): the periods run in a thread of their own (the
    node alone in its process); False: :meth:`run_realtime_loop` is called by the thread
    that spins the executor, once :attr:`realtime_started` completes.

    A managed node (:mod:`redlink_nodes.lifecycle`): configure builds the plant at the start
    configuration and the topics, activate starts (or resumes) stepping, deactivate stops
    time: no step, no ``/clock``, no ``/joint_states`` until activated again; the answer to
    the state published last is kept and applied then, so the run continues exactly where it
    stopped (in real time the wall clock is re-based: the pause is no missed period).
    Cleanup drops the plant (a new configure starts the run over); shutdown before the end
    stops the run with the status "stopped at step k" and exit code 130 (interrupted).
    """

    ends_with_run = False     # its own final status ends the run

    def __init__(self, *, loop_in_thread: bool = True, **kwargs):
        super().__init__("manipulator_sim", use_sim_time=False, **kwargs)
        self.loop_in_thread = loop_in_thread
        self.lock = threading.Lock()
        self.paused_tau = None          # inactive: the answer to the published state, applied when active
        self.plant = None               # built at configure
        # Read by the composed real-time loop (redlink_sim.control_loop) before configure.
        self.lockstep = self.cfg["sim.mode"] == "lockstep"
        self.realtime_running = False
        self.realtime_started = Future()
        self.start_lifecycle()

    def configure_node(self) -> None:
        cfg = self.cfg
        self.mechanism = self.build("mechanism", lambda: sc.build_mechanism(cfg))
        self.trajectory = self.build("trajectory", lambda: sc.build_trajectory(cfg))
        self.plant = self.build("plant", lambda: sc.build_plant(cfg, self.mechanism))
        q0, qd0 = self.build("start", lambda: sc.initial_state(cfg, self.mechanism, self.trajectory))
        self.build("start", lambda: self.plant.reset(q0, qd0))
        self.n = self.mechanism.n
        self.dt = cfg["sim.dt"]
        self.clock_every = cfg["sim.clock_every"]
        self.total = sc.step_count(cfg, self.trajectory)
        self.schedule = list(self.build("failures", lambda: sc.build_failure_schedule(cfg, self.mechanism,
                                                                                     self.total)))
        # A torque limit the path cannot be followed with stops the run (exit code 6).
        # A standing stack (sim.standing) follows goals, not the scenario's path: the path
        # server reports tracking per goal.
        self.tracking = None if sc.is_joint_space(cfg) or cfg["sim.standing"] else TrackingMonitor(
            lambda q: sc.end_effector_pose(self.mechanism, q), self.trajectory.sample,
            cfg["sim.tracking_error_max"], cfg["sim.saturation_time"], cfg["sim.dt"], self.mechanism.tau_max)
        if self.tracking is not None and not self.tracking.enabled:
            self.tracking = None     # no torque limit: nothing to watch per period
        self.requests: list[tuple[int, str, str]] = []   # service requests for the next step
        self.last_published = -1
        self.closed_chain = sc.is_closed_chain(self.mechanism)
        self.loop_residual = 0.0
        self.lockstep = cfg["sim.mode"] == "lockstep"
        self.names = cv.joint_names(self.n)
        self.k = 0
        self.started = False
        self.awaiting = False
        self.paused_tau = None
        self.last_tau = np.zeros(self.n)
        self.applied = np.zeros(self.n)
        # Real time: periods in a row without an answer; past hold_periods the arm is braked.
        self.unanswered = 0
        self.brake_start_speed = 0.0   # max |q̇| when the current brake began (rad/s)
        self.hold_periods = int(round(cfg["sim.command_hold"] / self.dt))
        # q̇ decaying as exp(-t/T) is resolved by the integrator only for T of a few periods.
        self.brake_time = max(cfg["sim.brake_time"], 2.0 * self.dt)
        self.rest_pending = False   # clock, pose and status of the published step still to go
        self.next_ready = False     # real time: the step after the published one is integrated
        self.deadline = math.inf    # real time: when the answer to the published state is due
        self.latencies = LatencyStats(window=PERIODIC_LATENCY_WINDOW)
        self.published_at = 0.0
        self.wait_since = time.monotonic()
        self.clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS)
        self.state_pub = self.create_publisher(JointState, "joint_states", PIPELINE_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, "ee_pose", PIPELINE_QOS)
        self.modes_pub = self.create_publisher(JointModes, "joint_modes", PIPELINE_QOS)
        # On the service thread (redlink_nodes.services): answered while the loop is busy.
        self.own(self.service_thread.helper.destroy_service,
                 self.service_thread.create_service(FailJoint, "~/fail_joint", self._on_fail_joint))
        self.guard = provenance.InputGuard(self, ["effort_command"])
        # frame_id of /joint_states: the MAC alone (the stamp is k·dt), after the first mode
        # change "modes:<m>" too: how many /joint_modes messages came before this state, so a
        # controller answers a state only under the modes it was produced with (a change
        # requested at run time is applied at its step in real time as in lockstep).
        self.modes_published = 0
        self.state_tag = self.guard.tag("")
        # Raw CDR in and out (redlink_nodes.wire): the rclpy message classes cost ~20 µs a message.
        self.create_subscription(Float64MultiArray, "effort_command", self._on_command, provenance.input_qos(), raw=True)
        self.start_timer = self.create_timer(0.01, self._try_start)
        self.watchdog = self.create_timer(0.25, self._watch)
        self.get_logger().info(f"{self.mechanism.name}: {self.total} periods of {self.dt} s, {cfg['sim.mode']}")

    def drop_model(self) -> None:
        self.mechanism = self.trajectory = self.plant = self.tracking = self.guard = None

    def activate_node(self) -> None:
        """Start stepping (the start handshake, :meth:`_try_start`), or resume: apply the
        answer kept while inactive and go on with the next step."""
        with self.lock:
            self.wait_since = time.monotonic()      # sim.command_timeout counts from now
            self._lifecycle_status("active", f"stepping from step {self.k}")
            tau, self.paused_tau = self.paused_tau, None
            if tau is None or self.done:
                return
            if self.lockstep:
                if self._advance(tau):
                    self._publish_state()
            elif not self.realtime_running:         # the first answer came while inactive
                self._start_clock(tau, time.monotonic())
            else:                                   # the real-time loop applies it (_pause)
                self.paused_tau = tau

    def deactivate_node(self) -> None:
        """Stop time: the published state stays the last one until activated again."""
        with self.lock:
            self._lifecycle_status("inactive", f"time stopped at step {self.k} (t = {self.k * self.dt:.6g} s)")

    def shutdown_node(self) -> None:
        """Before the run's end (cleaned up or not), the run is interrupted: exit code 130."""
        if self.done:
            return
        self.exit_code = 130   # interrupted (docs/interfaces.md, Exit codes)
        if getattr(self, "started", False):
            with self.lock:
                self.publish_diagnostics(sc.stamp_ns(self.k, self.dt), "warn",
                                         f"stopped at step {self.k} of {self.total} by the lifecycle shutdown",
                                         step=self.k, **(self._timing() if self.plant is not None else {}))

    def _lifecycle_status(self, state: str, message: str) -> None:
        self.publish_diagnostics(sc.stamp_ns(self.k, self.dt), "ok", f"{state}: {message}", lifecycle=state,
                                 step=self.k)

    # -------------------------------------------------------------- start
    def _try_start(self) -> None:
        if self.started or not self.active:
            return
        ready = self._subscribers_ready() and self.count_publishers(self.guard.resolved("effort_command")) >= 1
        if not ready:
            if time.monotonic() - self.wait_since > 60.0:
                self._stop("error", "no controller or listeners appeared within 60 s", code=4)
            return
        self.started = True
        self.start_timer.cancel()
        self.t_start = time.monotonic()
        # Both modes begin alike: state 0 out, wait for its command. Real time then starts
        # its clock, so that the periods the pipeline needs to deliver its first setpoint
        # (discovery, a first solve) are not counted as missed.
        self._publish_state()
        if not self.lockstep:
            # Reported even when zero (a counter only appears in /diagnostics once counted).
            for key in ("commands_in_time", "missed_periods", "late_commands", "overruns"):
                self.counters.setdefault(key, 0)

    def _subscribers_ready(self) -> bool:
        """``sim.wait_for_subscribers`` N >= 0: N matched /joint_states subscribers. -1
        (auto, the default): at least one (the controller), every one the graph knows of
        matched, and no new one for :data:`AUTO_SETTLE` s, so that a recorder started before
        the simulator is matched before state 0 (started later, the pipeline's
        transient-local history of 1000 messages still hands it what it missed, as long as
        it comes within about a second of lockstep)."""
        wanted = self.cfg["sim.wait_for_subscribers"]
        matched = self.state_pub.get_subscription_count()
        if wanted >= 0:
            return matched >= wanted
        now = time.monotonic()
        seen = (matched, self.count_subscribers(self.state_pub.topic_name))
        if seen != getattr(self, "_auto_seen", None):
            self._auto_seen, self._auto_since = seen, now
        return matched >= 1 and matched >= seen[1] and now - self._auto_since >= AUTO_SETTLE

    # -------------------------------------------------------- publication
    def _publish_state(self) -> None:
        """State k out (after the mode changes due at k), then the rest of step k: at once
        in lockstep; in real time once the answer is in (:meth:`_publish_rest`), so that
        nothing but the state lies between the deadline and the controller's answer."""
        stamp = sc.stamp_ns(self.k, self.dt)
        if (self.schedule and self.schedule[0].step == self.k) or self.requests:
            self._change_modes(stamp)
        s = self.plant.state
        self.last_published = self.k
        self.state_pub.publish(self.guard.seal(wire.encode_joint_state(stamp, self.state_tag, self.names, s.q, s.qd,
                                                                       self.applied), "joint_states"))
        self.published(self.state_pub)
        self.published_at = time.monotonic()
        self.awaiting = True
        self.wait_since = self.published_at
        self.rest_pending = True
        if not (self.realtime_running and self.step_on_answer):
            self._publish_rest()

    def _publish_rest(self) -> None:
        """``/clock`` (every ``sim.clock_every`` steps and the last), ``/ee_pose`` and the
        periodic status of the published step k."""
        self.rest_pending = False
        stamp = sc.stamp_ns(self.k, self.dt)
        if self.k % self.clock_every == 0 or self.k == self.total - 1:
            self.clock_pub.publish(wire.encode_clock(stamp))
        x, y, phi = sc.end_effector_pose(self.mechanism, self.plant.state.q)
        self.pose_pub.publish(wire.encode_pose(stamp, x, y, phi))
        self.published(self.pose_pub)
        if self.closed_chain:
            self.loop_residual = max(self.loop_residual, sc.loop_closure_error(self.plant))
        if self.k % DIAGNOSTICS_EVERY == 0:
            self.publish_diagnostics(stamp, "ok", "running", step=self.k,
                                     **self._timing(recent=True))

    def _advance(self, tau: np.ndarray) -> bool:
        """Integrate one period with ``tau``; False when the run is over."""
        new = self.plant.step(tau)
        self.applied = new.tau_applied
        self.k += 1
        if new.diverged:
            self._stop("error", f"simulation diverged at t = {new.t:.6g} s: {new.reason}", code=3)
            return False
        if self.tracking is not None:
            impossible = self.tracking.update(new.t, new.q, new.tau_applied)
            if impossible is not None:
                self._stop("error", impossible, code=6)
                return False
        if self.k >= self.total:
            self._stop("ok", "finished")
            return False
        return True

    # ------------------------------------------------------------ failures
    def _change_modes(self, stamp: int) -> None:
        """Apply the scheduled changes of step k, then the service requests, and announce them."""
        reasons = []
        while self.schedule and self.schedule[0].step == self.k:
            f = self.schedule.pop(0)
            self.plant.set_joint_mode(f.joint, f.mode)
            reasons.append(f.describe())
        for joint, mode, who in self.requests:
            try:
                self.plant.set_joint_mode(joint, mode)
            except ParameterError as err:  # a scheduled change of the same step came first
                self.count("rejected_mode_changes")
                self.get_logger().warning(f"{who}: not applied: {err}")
                continue
            reasons.append(f"joint {joint} {mode} by {who}")
        self.requests = []
        if not reasons:
            return
        self.count("mode_changes", len(reasons))
        reason = "; ".join(reasons)
        s = self.plant.state
        self.modes_pub.publish(cv.joint_modes_to_msg(stamp, self.names, self.plant.joint_modes, s.q, self.k, reason))
        self.modes_published += 1
        self.state_tag = self.guard.tag(f"modes:{self.modes_published}")
        self.publish_diagnostics(stamp, "warn", f"joint modes changed at step {self.k}: {reason}", step=self.k,
                                 joint_modes=",".join(self.plant.joint_modes))
        self.get_logger().warning(f"step {self.k}: {reason}")

    def _on_fail_joint(self, request, response):
        """``~/fail_joint``: validate against the modes the next step will have, queue it."""
        with self.lock:
            step = self.last_published + 1
            if self.done:
                response.success, response.message = False, (f"joint {request.joint}: not changed, the run is over "
                                                             f"(step {self.k} of {self.total})")
                return response
            future = CoreJointModes(self.n)
            future.set_masks(self.plant.locked_mask, self.plant.limp_mask)
            try:
                for joint, mode, _ in self.requests:
                    future.set(joint, mode)
                old = future.set(int(request.joint), request.mode)
            except ParameterError as err:
                self.count("rejected_mode_requests")
                response.success, response.message = False, f"joint {request.joint}: not changed: {err}"
                return response
            self.requests.append((int(request.joint), request.mode, "service ~/fail_joint"))
            response.success = True
            response.message = (f"joint {request.joint}: {old} -> {request.mode} from step {step} "
                                f"(t = {step * self.dt:.6g} s)")
        self.get_logger().info(response.message)
        return response

    # ----------------------------------------------------------- lockstep
    def _drop(self, why: str) -> None:
        """Count a command that is not applied (and never advances the step); say it once per reason."""
        self.count("dropped_commands")
        key = f"dropped_commands_{why}"
        if key not in self.counters and why not in ("stale", "unauthenticated"):   # those say it themselves
            self.get_logger().warning(f"{self.guard.resolved('effort_command')}: dropped a command ({why}) while at step {self.k}; "
                                      f"publishers: {self.guard.describe_publishers('effort_command')}")
        self.count(key)

    def _on_command(self, data: bytes) -> None:
        now = time.monotonic()
        if not self.guard.accepts(data, "effort_command", "commands"):
            return
        decoded = wire.decode_effort(data, self.n, with_label=True)
        if decoded is None:
            return self._drop("malformed")
        label, tau = decoded
        step = provenance.parse_step(label)
        if step is None:
            return self._drop("unstepped")
        if not wire.finite(tau):
            return self._drop("non_finite")
        with self.lock:
            if self.done:
                return
            if step != self.last_published or not self.awaiting:
                # Real time: an answer that came after its period was stepped past. Else a
                # replay, a second answer or a command for a state not published yet.
                return self._drop("stale" if step < self.last_published else
                                  "duplicate" if step == self.last_published else "future")
            self.last_tau = tau
            if self.published_at and (self.lockstep or self.realtime_running):
                self.latencies.add(now - self.published_at)
            if not self.active:      # time stands still: kept, applied at activation
                self.awaiting = False
                self.paused_tau = tau
                return
            if self.lockstep:
                self.awaiting = False
                self.count("commands")
                if self._advance(tau):
                    self._publish_state()
                return
            if not self.realtime_running:
                return self._start_clock(tau, now)
            self._answered(tau, now)

    def _start_clock(self, tau: np.ndarray, now: float) -> None:
        """Real time: the answer to state 0 (under ``lock``) starts the clock now."""
        self.realtime_running = True
        self.t_start = now
        self._answered(tau, now)
        if self.loop_in_thread:
            threading.Thread(target=self.run_realtime_loop, daemon=True).start()
        self.realtime_started.set_result(True)

    @property
    def step_on_answer(self) -> bool:
        """Composed (the loop in the executor's thread): step as soon as the answer is in."""
        return not self.loop_in_thread

    def _answered(self, tau: np.ndarray, at: float | None = None) -> None:
        """Real time: the answer to the published state k came at ``at`` (None: its
        deadline passed without one, ``tau`` is the held command, and the period is already
        counted as missed).

        The period is counted here, in time if the answer came before the deadline of state
        k, so that the final status, sent when the last step is done, holds every period.
        Composed (``step_on_answer``): the rest of step k goes out and k+1 is integrated
        now, so that at the deadline only the state is left to publish. In a process of its
        own the clock thread does both at the deadline instead, as it always has: the answer
        arrives on the executor's thread there, and stepping on that thread would contend
        with the clock thread for the lock and the GIL.
        """
        self.awaiting = False
        if at is not None:
            if self.unanswered > self.hold_periods:
                # The brake's effect, said where no lost message can hide it (the log).
                self.get_logger().info(f"commands answer again at step {self.k} after {self.unanswered} periods "
                                       f"without: control resumed; |qd| max {self.brake_start_speed:.6g} rad/s when "
                                       f"the brake began, {_speed(self.plant.state.qd):.6g} rad/s when it ended")
            self.unanswered = 0
            if at <= self.deadline:
                self.count("commands_in_time")
            else:                  # after the deadline, before the clock thread took the lock
                self.count("missed_periods")
                self.count("late_commands")
        if self.step_on_answer:
            if self.rest_pending:
                self._publish_rest()
            self.next_ready = self._advance(tau)

    def _watch(self) -> None:
        # Lockstep waits for every command; real time only for the first (its clock has not
        # started yet), then it holds the last one.
        waiting = self.lockstep or not self.realtime_running
        if waiting and self.started and self.awaiting and not self.done and self.active:
            if time.monotonic() - self.wait_since > self.cfg["sim.command_timeout"]:
                self._stop("error", f"no command for step {self.k} within sim.command_timeout = "
                           f"{self.cfg['sim.command_timeout']} s: the pipeline stalled", code=4)

    def _held_command(self) -> np.ndarray:
        """Real time, no answer for this period: the last command again for up to
        ``sim.command_hold``, then the plant's controlled stop (``Plant.brake_torque``,
        time constant ``sim.brake_time``) until an answer comes. A held torque is right for a
        period or two; held for long it drives a moving arm with a torque computed for a
        state long gone (a starved controller let a real-time run diverge that way, with
        2128 N·m on a joint)."""
        self.unanswered += 1
        if self.unanswered <= self.hold_periods:
            return self.last_tau
        if self.unanswered == self.hold_periods + 1:
            self.count("brakes")
            self.brake_start_speed = _speed(self.plant.state.qd)
            text = (f"no command answered the last {self.hold_periods} periods (sim.command_hold = "
                    f"{self.cfg['sim.command_hold']:g} s) at step {self.k}: braking the arm to rest "
                    f"(sim.brake_time = {self.brake_time:g} s) until commands answer again")
            self.get_logger().warning(text)
            self.publish_diagnostics(sc.stamp_ns(self.k, self.dt), "warn", text, step=self.k)
        self.count("braked_periods")
        return self.plant.brake_torque(self.brake_time)

    # ----------------------------------------------------------- realtime
    def run_realtime_loop(self, wait_until=None, keep_going=lambda: True) -> None:
        """The real-time periods, from the answer to state 0 to the end of the run.

        ``wait_until(deadline)`` returns at the ``time.monotonic()`` deadline; by default it
        sleeps. Composed with the controller, it spins the executor until then, so the
        state, the controller's answer and its arrival all run in this one thread.
        ``keep_going()`` False stops the loop early (a signal).
        """
        priority = self.cfg["sim.realtime_priority"]
        self.status_values["realtime_scheduling"] = realtime_scheduling(
            priority, calling_thread_priority=priority + 1 if priority else None)
        # The clock starts now: locking the memory can take 0.1 s, which is no period's fault.
        with self.lock:
            self.t_start = time.monotonic()
        self.get_logger().info(f"real-time loop: {self.status_values['realtime_scheduling']}")
        try:
            self._run_periods(wait_until or _sleep_until, keep_going)
        finally:
            if priority:
                normal_scheduling()

    def _run_periods(self, wait_until, keep_going) -> None:
        """Period k: state k is out (state 0 before the loop started); wait for its
        deadline, count whether its command came before it, integrate, publish state k+1."""
        period = self.dt
        with self.lock:   # state 0's answer started the loop (and counted as in time)
            deadline = self.deadline = self.t_start + period
        while not self.done and keep_going():
            if not self.active:
                deadline = self._pause(wait_until, keep_going)
                continue
            late = time.monotonic() - deadline
            if late >= 0:
                self.count("overruns")
                if late >= STALL_PERIODS * period:
                    # The simulator's own thread woke this late: the host held it, no
                    # controller was late. Caught up, the lost periods ran back to back,
                    # each missed (the answer to a state just published cannot be in yet),
                    # the arm was braked after sim.command_hold, and on a machine where the
                    # catch-up's work took about a period it never caught up: braked to the
                    # end of the run (the starved-controller test, CI and 1 clean run in 6).
                    # The clock is re-based instead; the real-time factor shows the time lost.
                    self.count("stalls")
                    self.count("stalled_periods", int(late / period))
                    deadline = time.monotonic()
                    late = 0.0
            if late < 0:
                wait_until(deadline)
            elif self.step_on_answer and late < period:
                # Composed, less than a period late: the controller's answer is one pass
                # over the ready events away; taken late, it is the torque for the state
                # that is (control_loop.spin_until), where a held one is not.
                wait_until(deadline)
            with self.lock:
                if not self.active:        # deactivated while waiting: this step waits too
                    continue
                if self.awaiting:          # no answer: zero-order hold on the last command
                    if self.done:          # stopped from outside meanwhile
                        break
                    self.count("missed_periods")
                    self.last_tau = self._held_command()
                    self._answered(self.last_tau)
                if not self.step_on_answer and not self.done:
                    if self.rest_pending:
                        self._publish_rest()
                    self.next_ready = self._advance(self.last_tau)
                if self.done or not self.next_ready:    # the run is over (finished, diverged, stopped)
                    break
                deadline += period
                self.deadline = deadline   # for the answer to the state published now
                self._publish_state()

    def _pause(self, wait_until, keep_going) -> float:
        """Real time, inactive: wait (spinning, when composed) until active again, then
        re-base the clock so that the pause is no period's; returns the next deadline."""
        paused = time.monotonic()
        while not self.active and not self.done and keep_going():
            wait_until(time.monotonic() + PAUSE_POLL)
        with self.lock:
            now = time.monotonic()
            self.t_start += now - paused           # the real-time factor counts running time only
            self.deadline = now + self.dt
            tau, self.paused_tau = self.paused_tau, None
            if tau is not None and not self.done:  # the answer that came while inactive
                self._answered(tau)
            return self.deadline

    def diagnostics_stamp(self) -> int:
        """The stamp of a status sent between steps (the provenance guard's reports)."""
        return sc.stamp_ns(self.k, self.dt)

    # ------------------------------------------------------------ the end
    def _timing(self, recent: bool = False) -> dict:
        """Latency median, p99 and largest (of the last PERIODIC_LATENCY_WINDOW periods if
        ``recent``, else of the whole run), the real-time factor so far, and what else the
        status carries."""
        out = {}
        lat = self.latencies
        if len(lat):
            out = {"latency_median_ms": f"{1e3 * lat.percentile(50, recent):.3f}",
                   "latency_p99_ms": f"{1e3 * lat.percentile(99, recent):.3f}",
                   "latency_max_ms": f"{1e3 * lat.percentile(100, recent):.3f}"}
        if self.started:
            wall = time.monotonic() - self.t_start
            if wall > 0:
                out["real_time_factor"] = f"{self.k * self.dt / wall:.3f}"
        if self.closed_chain:
            out["loop_residual_max_m"] = f"{self.loop_residual:.3g}"
        if self.counters.get("mode_changes"):
            out["joint_modes"] = ",".join(self.plant.joint_modes)
        return out

    def on_process_end(self) -> None:
        """Stopped from outside (SIGINT/SIGTERM) before the end: the last status says so."""
        if not self.done and self.plant is not None:
            with self.lock:
                self.publish_diagnostics(sc.stamp_ns(self.k, self.dt), "warn",
                                         f"{STOPPED_EARLY} {self.k} of {self.total} before the end",
                                         step=self.k, **self._timing())

    def _stop(self, level: str, message: str, code: int = 0) -> None:
        if self.done:
            return
        stamp = sc.stamp_ns(self.k, self.dt)
        s = self.plant.state
        self.publish_diagnostics(stamp, level, message, step=self.k, final_q=np.round(s.q, 9).tolist(),
                                 **self._timing())
        # Let every subscriber (the recorder) have the last messages before this process ends:
        # the final status longest (a bag without it says the run never ended).
        for pub, wait in ((self.diagnostics_pub, FINAL_STATUS_ACK_TIMEOUT), (self.state_pub, 5.0), (self.pose_pub, 5.0)):
            if not pub.wait_for_all_acked(Duration(seconds=wait)):
                self.get_logger().warning(f"{pub.topic_name}: a subscriber did not acknowledge the last messages "
                                          f"within {wait:g} s; they may be missing from its record")
        self.get_logger().info(message) if level == "ok" else self.get_logger().error(message)
        self.exit_code = code
        self.done = True


def _speed(qd) -> float:
    """max |q̇| (rad/s)."""
    return float(np.max(np.abs(qd), initial=0.0))


def _sleep_until(deadline: float) -> None:
    delay = deadline - time.monotonic()
    if delay > 0:
        time.sleep(delay)


def main(args=None) -> int:
    return spin_node(ManipulatorSim, args)


if __name__ == "__main__":
    raise SystemExit(main())
