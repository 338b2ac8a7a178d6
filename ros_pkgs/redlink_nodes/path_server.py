"""``path_server``: a standing stack's source of targets, commanded by goals (issue 14).

It takes the trajectory generator's place in ``redlink up`` (``sim.standing``): it publishes
one ``/cp_target`` per control period in the sequence the resolver's
:class:`~redlink.trajectory.continuity.TargetGate` expects (index k, stamp k·dt, with the
run's MAC), up to ``trajectory.lookahead`` periods ahead of ``/clock``, as the generator
does. While no goal runs the targets hold the end effector where it is (zero velocity);
the first is the end effector of the simulator's first ``/joint_states``, and the log then
says ``ready: holding at q = [...]`` (the line ``redlink up`` prints).

Goals come through the action ``follow_cartesian_path`` (redlink_msgs/action/
FollowCartesianPath; a relative name, so it moves with the arm's namespace). A goal is
accepted or rejected at once: :func:`redlink.goals.plan_goal` checks the numbers, the
duration against the ``goals.*`` caps, the start (approach or reject), and
:func:`redlink.goals.check_reachable` samples the whole plan through a copy of the
stack's resolver from the newest setpoint. A rejection's reason goes to ``/path_events``
and the log (an action rejection itself carries no text). An accepted goal continues the
target sequence from the next unpublished index: its motion starts up to
``trajectory.lookahead`` periods after acceptance (the targets before are already out).

While it runs: feedback at ``goals.feedback_rate`` (progress, target, measured end effector
from ``/ee_pose``, tracking error, the resolver's objective and status from
``/resolver_state``); the result's metrics come from every period (the tracking error from
each ``/ee_pose`` against the target of its step, the largest joint velocity jump from
consecutive ``/joint_setpoint``s). A cancel decelerates along the path to rest
(:meth:`redlink.goals.MotionPlan.stop`), then the goal ends canceled and the arm holds
there; a new goal preempts the running one: the old ends aborted ("preempted by goal
…") and the new one starts after the old one's stop, from where it comes to rest. Every
goal's events (accepted with its plan and first index, rejected with the reason,
cancel requested, preempted, and its result) are JSON on ``/path_events``
(std_msgs/String, transient-local), recorded by ``redlink up --record``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import threading
import time
import uuid as _uuid

import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rcl_interfaces.srv import SetParameters
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from geometry_msgs.msg import PoseStamped
from redlink_msgs.action import FollowCartesianPath
from redlink_msgs.msg import CartesianTarget, ResolverState
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from redlink import scenario as sc
from redlink.goals import (GoalLimits, GoalRequest, StreamFollower, beyond_reach, check_reachable, goal_objective,
                           hold_sample, plan_goal)
from redlink.validation import ParameterError

from . import conversions as cv
from . import provenance
from . import wire
from .base import PIPELINE_PRIORITY_BELOW, PIPELINE_QOS, RedlinkNode, ShutdownMixin, spin_node
from .goal_client import EVENTS_QOS
#: The goal request fields, in the action's order (GoalRequest has the same names).
GOAL_FIELDS = tuple(GoalRequest.__dataclass_fields__)


def _normal_thread() -> None:
    """The calling action thread under normal scheduling. The process enters SCHED_FIFO at
    its first /clock, every thread with it; a goal's check (20-60 ms of CPU) at FIFO 45 then
    kept the resolver, at the same priority (no time slicing between equals), off its core,
    and its setpoints fell behind. The check yields to the control path instead."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def request_of(goal) -> GoalRequest:
    """The action's goal message as the core's plain :class:`GoalRequest`."""
    return GoalRequest(**{f: (list(getattr(goal, f)) if f in ("points", "center") else getattr(goal, f))
                          for f in GOAL_FIELDS})


class _Goal:
    """A running goal: its handle, plan, first index, and what the result will say."""

    def __init__(self, handle, plan, k0: int, request: GoalRequest, accepted_at: float):
        self.handle = handle
        self.id = _uuid.UUID(bytes=bytes(handle.goal_id.uuid)).hex[:8]
        self.plan = plan
        self.k0 = k0                      # index of plan time 0
        self.request = request
        self.accepted_at = accepted_at    # s, the stack's ROS time
        self.end_reason = ""              # "canceled" or "preempted by ..." once decided
        self.done = threading.Event()     # set with ``status`` when the goal is over
        self.status = ""
        self.err_max = 0.0
        self.err_sq = 0.0
        self.err_n = 0
        self.jump_max = 0.0

    def last_k(self, dt: float) -> int:
        return self.k0 + int(math.ceil(self.plan.duration / dt - 1e-9))


class PathServer(ShutdownMixin, RedlinkNode):
    def __init__(self, **kwargs):
        super().__init__("path_server", **kwargs)
        cfg = self.cfg
        self.mechanism = self.build("mechanism", lambda: sc.build_mechanism(cfg))
        self.resolver = self.build("resolver", lambda: sc.build_resolver(cfg, self.mechanism))
        self.limits = self.build("goals", lambda: GoalLimits.from_config(cfg))
        self.dt = cfg["sim.dt"]
        self.step_ns = sc.stamp_ns(1, self.dt)
        self.lookahead = cfg["trajectory.lookahead"]
        self.lockstep = cfg["sim.mode"] == "lockstep"
        self.n = self.mechanism.n
        self.guard = provenance.InputGuard(self, ["joint_states", "joint_setpoint"])
        self.target_tag = self.guard.tag("base")
        self.pub = self.create_publisher(CartesianTarget, "cp_target", PIPELINE_QOS)
        self.events = self.create_publisher(String, "path_events", EVENTS_QOS)
        self.next_index = 0
        self.hold = None                  # the hold target (CartesianSample) while no goal runs
        self.goal: _Goal | None = None
        self.prepared = None              # a checked goal between its acceptance and _accept
        self.finished: dict[bytes, _Goal] = {}   # goals over whose execute callback has not ended yet
        self.targets: dict[int, tuple] = {}   # index -> (x, y, phi, specified) of published goal targets
        self.q_setpoint = None            # newest setpoint's q: where the reachability check starts
        self.setpoint_raw = None          # idle: the newest setpoint as it came
        self.stopping = False
        self.qd_prev = None               # (index, qd) of the previous setpoint
        self.actual = (math.nan, math.nan, math.nan)
        self.last_error = math.nan
        self.last_target = (math.nan, math.nan, math.nan)
        self.resolver_raw = None          # newest /resolver_state, deserialized only for feedback
        self.clock_k = 0
        clock_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=PIPELINE_QOS.reliability,
                               durability=PIPELINE_QOS.durability)
        self.create_subscription(Clock, "/clock", self._on_clock, clock_qos, raw=True)
        self.state_sub = self.create_subscription(
            JointState, "joint_states", self._on_state, provenance.input_qos(), raw=True)
        self.create_subscription(JointTrajectory, "joint_setpoint", self._on_setpoint, provenance.input_qos(),
                                 raw=True)
        self.create_subscription(PoseStamped, "ee_pose", self._on_pose, PIPELINE_QOS, raw=True)
        self.create_subscription(ResolverState, "resolver_state", self._on_resolver_state, PIPELINE_QOS, raw=True)
        # The action on a helper node and threads of its own: checking a goal takes tens of
        # milliseconds, and on the node's own thread the targets stopped for that long (the
        # resolver then ran dry and skipped late targets); a goal's execute callback also
        # waits there for the goal's end. The node's state is shared under callback_lock.
        self.action_node = rclpy.create_node("_path_server_action", namespace=self.get_namespace(),
                                             context=self.context, use_global_arguments=False,
                                             enable_rosout=False, start_parameter_services=False)
        self.server = ActionServer(self.action_node, FollowCartesianPath,
                                   self.resolve_topic_name("follow_cartesian_path"),
                                   execute_callback=self._execute, goal_callback=self._on_goal,
                                   handle_accepted_callback=self._on_accepted, cancel_callback=self._on_cancel)
        # Threads: one per running execute callback (a preempting and a preempted goal) + one
        # for goal and cancel requests. Low-rate work: the 1 kHz path stays on the node's own.
        self.action_executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.action_executor.add_node(self.action_node)
        self.action_thread = threading.Thread(target=self.action_executor.spin, name="path_server action",
                                              daemon=True)
        self.action_thread.start()
        # A goal's objective override: the resolver's run-time parameter resolver.objective,
        # set for the goal's time (the resolver blends the change over resolver.blend_time)
        # and set back to the stack's own when no goal runs.
        self.default_objective = cfg["resolver.objective"]
        self.objective_now = self.default_objective
        self.objective_client = self.action_node.create_client(SetParameters, "redundancy_resolver/set_parameters")
        # The GIL passes between the 1 kHz thread and an action thread every 1 ms (not 5):
        # a goal's check holds it no longer than that at a time.
        sys.setswitchinterval(0.001)
        self.feedback_timer = self.create_timer(1.0 / cfg["goals.feedback_rate"], self._feedback)
        # Streaming (a user's teleoperation or planner) while no goal runs: best effort, so
        # that a publisher of either reliability matches; followed through StreamFollower.
        self.stream = StreamFollower(self.dt, cfg["goals.stream_timeout"], cfg["goals.stream_bandwidth"],
                                     cfg["goals.stream_speed_max"], cfg["goals.stream_acceleration_max"],
                                     cfg["goals.stream_posture_rate_max"], cfg["goals.stream_posture_acceleration_max"])
        try:
            self.stream_topic = self.resolve_topic_name(cfg["goals.stream_topic"])
        except Exception as err:   # rclpy's InvalidTopicNameException and kin
            raise ParameterError("goals.stream_topic", cfg["goals.stream_topic"],
                                 f"a ROS topic name ({' '.join(str(err).split())[:120]})") from None
        stream_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                                durability=DurabilityPolicy.VOLATILE)
        self.create_subscription(CartesianTarget, self.stream_topic, self._on_command, stream_qos, raw=True)
        self.get_logger().info(f"action {self.resolve_topic_name('follow_cartesian_path')}: waiting for the "
                               f"arm's first state")

    # ------------------------------------------------------------ events
    def _event(self, kind: str, **values) -> None:
        stamp = self.get_clock().now().nanoseconds
        self.events.publish(String(data=json.dumps({"event": kind, "t": stamp / cv.NS, **values},
                                                   allow_nan=True)))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds / cv.NS

    # ------------------------------------------------------------ inputs
    def _on_state(self, data: bytes) -> None:
        if self.hold is not None or not self.guard.accepts(data, "joint_states", "states"):
            return
        st = wire.decode_joint_state(data, self.n)
        if st is None or not wire.finite(st[1], st[2]):
            self.count("dropped_states")
            return
        q = np.asarray(st[1], dtype=float)
        x, y, phi = sc.end_effector_pose(self.mechanism, q)
        # In the scenario's posture mode: the start configuration is that mode's optimum.
        self.hold = hold_sample([x, y], phi, self.cfg["trajectory.posture"] != "free")
        self.q_setpoint = q
        self.next_index = st[0] // self.step_ns
        self.clock_k = self.next_index
        text = f"ready: holding at q = [{', '.join(f'{v:.6g}' for v in q)}]"
        self.get_logger().info(text)
        self._event("ready", q=q.tolist(), x=x, y=y, phi=phi, index=self.next_index)
        self.publish_diagnostics(st[0], "ok", text)
        # The first check of a goal compiles and warms the resolver copy's path (~1 s on a
        # loaded machine): done now, before the clock runs (it starts at the answer to this state).
        try:
            warm = plan_goal(GoalRequest(kind="line", points=[x, y + 1e-4], duration=0.1, phi_start=phi,
                                         posture="constant" if self.hold.phi_specified else "free"),
                             self.hold, self.limits)
            check_reachable(warm, self.resolver, q, 2)
        except ParameterError:
            pass
        # Only the first state is needed: later the setpoints and /ee_pose say where the arm is.
        # (The subscription stays: destroying one with event callbacks under the
        # EventsExecutor made its next spin fail, "destruction was requested".)
        self._publish_until(self.next_index + self.lookahead)

    def _on_setpoint(self, data: bytes) -> None:
        if self.goal is None:
            # Idle: kept as it came; checked and decoded only when a goal needs it (the
            # path server's idle CPU is its 1 kHz callbacks).
            self.setpoint_raw, self.qd_prev = data, None
            return
        self._setpoint(data)

    def _setpoint(self, data: bytes) -> None:
        if not self.guard.accepts(data, "joint_setpoint", "setpoints"):
            return
        sp = wire.decode_setpoint(data, self.n)
        if sp is None or not wire.finite(*sp[2:]):
            return
        stamp, _, q, qd, _ = sp
        k = stamp // self.step_ns
        self.q_setpoint = np.asarray(q, dtype=float)
        g = self.goal
        if g is not None and self.qd_prev is not None and k == self.qd_prev[0] + 1 and k > g.k0:
            g.jump_max = max(g.jump_max, float(np.max(np.abs(np.asarray(qd) - self.qd_prev[1]))))
        self.qd_prev = (k, np.asarray(qd, dtype=float))

    def _on_pose(self, data: bytes) -> None:
        g = self.goal
        if g is None:
            return                       # idle: the pose matters only during a goal
        pose = wire.decode_pose(data)
        if pose is None:
            return
        stamp, _, (x, y, _z), quat = pose
        self.actual = (x, y, cv.pose_phi(quat))
        k = stamp // self.step_ns
        target = self.targets.pop(k, None)
        if target is not None and k >= g.k0:
            for old in [i for i in self.targets if i < k]:
                del self.targets[old]
            err = math.hypot(x - target[0], y - target[1])
            self.last_error, self.last_target = err, (target[0], target[1], target[2] if target[3] else math.nan)
            g.err_max = max(g.err_max, err)
            g.err_sq += err * err
            g.err_n += 1
        if k >= g.last_k(self.dt) and self.next_index > g.last_k(self.dt):
            # Measured at or after its last target, once every target is out (a path server
            # starved behind the clock sees poses of steps it has not published yet).
            self._finish(g)

    def _on_resolver_state(self, data: bytes) -> None:
        self.resolver_raw = data

    def _on_clock(self, data: bytes) -> None:
        clock = wire.decode_clock(data)
        if clock is None:
            self.count("dropped_clock")
            return
        if not self.lockstep:
            self.enter_realtime(below=PIPELINE_PRIORITY_BELOW)   # on the control path, as the generator
        self.clock_k = int(round(clock / (self.dt * cv.NS)))
        if self.hold is not None:
            self._publish_until(self.clock_k + self.lookahead)

    # ------------------------------------------------------------ targets
    def _publish_until(self, last: int) -> None:
        while self.next_index <= last:
            k = self.next_index
            g = self.goal
            if g is None and self.stream.active:
                sample = self._stream_sample(k)
            elif g is None or k > g.last_k(self.dt):
                sample = self.hold
            else:
                sample = g.plan.sample((k - g.k0) * self.dt, index=k)
                self.targets[k] = (float(sample.x[0]), float(sample.x[1]), sample.phi, sample.phi_specified)
                if k == g.last_k(self.dt):
                    # The plan is out: from here the targets hold its end (the goal ends when
                    # the arm's pose at its last target is measured, _on_pose).
                    end = g.plan.end()
                    self.hold = hold_sample(end.x, end.phi, end.phi_specified)
            stamp = sc.stamp_ns(k, self.dt)
            self.pub.publish(self.guard.seal(wire.encode_target(_indexed(sample, k), stamp, self.target_tag),
                                             "cp_target"))
            self.count("published")
            self.next_index += 1

    # ------------------------------------------------------------ streaming
    def _on_command(self, data: bytes) -> None:
        """A streamed command (goals.stream_topic): followed while no goal runs; a command
        that is not finite, out of reach, or comes during a goal is dropped and counted."""
        target = wire.decode_target(data)
        cmd = wire.target_sample(target) if target is not None else None
        if target is None:
            return self._stream_refused("malformed", "not a CartesianTarget")
        if cmd is None:
            return self._stream_refused("non_finite", "a number is not finite")
        far = beyond_reach(self.mechanism, cmd.x)
        if far is not None:
            return self._stream_refused("unreachable", f"({cmd.x[0]:g}, {cmd.x[1]:g}) m: {far}")
        if self.hold is None:
            return self._stream_refused("not_ready", "the stack is not holding yet (no /joint_states)")
        if self.goal is not None:
            return self._stream_refused("during_goal", f"goal {self.goal.id} runs (a stream is followed only "
                                        f"while no goal runs)")
        phi_now = self.hold.phi
        if cmd.phi_specified and not self.stream.phi_specified:
            # The posture joins the task: from the arm's posture (the newest setpoint's).
            if self.setpoint_raw is not None:
                self._setpoint(self.setpoint_raw)
                self.setpoint_raw = None
            if self.q_setpoint is not None:
                phi_now = sc.end_effector_pose(self.mechanism, self.q_setpoint)[2]
        self.count("stream_commands")
        if self.stream.command(cmd.x, cmd.phi, cmd.phi_specified, self._now(), self.hold, phi_now):
            self.count("streams")
            self.get_logger().info(f"following the stream on {self.stream_topic}")
            self._event("stream_started", topic=self.stream_topic, at=[float(v) for v in self.hold.x])

    def _stream_sample(self, k: int):
        sample, fired = self.stream.sample(k * self.dt, k)
        if fired:
            self.count("stream_stale")
            text = (f"stream on {self.stream_topic}: no command for goals.stream_timeout = "
                    f"{self.stream.timeout:g} s (target {k}); coming to rest and holding")
            self.get_logger().warning(text)
            self.publish_diagnostics(sc.stamp_ns(k, self.dt), "warn", text, index=k)
            self._event("stream_stale", index=k, at=[float(v) for v in sample.x])
        if not self.stream.active:
            self.hold = hold_sample(sample.x, sample.phi, sample.phi_specified)
            self._event("stream_stopped", index=k, at=[float(v) for v in sample.x], phi=sample.phi,
                        phi_specified=sample.phi_specified)
        return sample

    def _stream_refused(self, kind: str, text: str) -> None:
        """Count a dropped streamed command; the first of each kind is said in the log and /diagnostics."""
        self.count_dropped("dropped_stream", kind, f"stream on {self.stream_topic}: command dropped: {text}")

    # ------------------------------------------------------------ goals
    def _start_point(self):
        """Where a new goal would start from, and the stop profile before it (a running goal's)."""
        g = self.goal
        if g is None:
            return self.hold, None
        stop = g.plan.stop((self.next_index - g.k0) * self.dt, self.limits.acceleration_max)
        end = stop.end()
        return hold_sample(end.x, end.phi, end.phi_specified), stop

    def _on_goal(self, goal) -> GoalResponse:
        """(action thread) Accept or reject at once: the plan and the reachability check run
        on a snapshot of where the targets are, outside the lock (the targets go on)."""
        _normal_thread()
        started = time.perf_counter()
        request = request_of(goal)
        try:
            with self.callback_lock.request():
                if self.hold is None:
                    raise ParameterError("goal", request.kind, "a goal after the stack is ready (no /joint_states "
                                         "from the simulator yet)")
                if self.stream.active:
                    raise ParameterError("goal", request.kind, f"a goal once the stream on {self.stream_topic} has "
                                         f"stopped (it moves the arm now; it stops goals.stream_timeout = "
                                         f"{self.stream.timeout:g} s after its last command, at rest)")
                start, before = self._start_point()
                if self.setpoint_raw is not None:        # the newest setpoint, kept while idle
                    self._setpoint(self.setpoint_raw)
                    self.setpoint_raw = None
                q, running = self.q_setpoint, self.goal
            objective = goal_objective(request.objective, self.cfg, self.mechanism) if request.objective else None
            plan = plan_goal(request, start, self.limits, before=before)
            check_reachable(plan, self.resolver, q, self.limits.check_samples, objective)
        except ParameterError as err:
            reason = " ".join(str(err).split())
            self.count("rejected_goals")
            self.get_logger().warning(f"goal rejected: {reason}")
            self._event("rejected", request=request.describe(), fields=dataclasses.asdict(request), reason=reason,
                        check_ms=round((time.perf_counter() - started) * 1e3, 3))
            return GoalResponse.REJECT
        self.prepared = (goal, plan, before, request, running, (time.perf_counter() - started) * 1e3)
        return GoalResponse.ACCEPT

    def _on_accepted(self, handle) -> None:
        _normal_thread()
        with self.callback_lock.request():
            self._accept(handle)
        handle.execute()

    def _accept(self, handle) -> None:
        goal, plan, before, request, running, check_ms = self.prepared
        self.prepared = None
        if running is not None or self.goal is not None:
            # Targets went on during the check: the running goal's stop (or the end of the one
            # that finished meanwhile) starts later. Plan again from there (the check stands:
            # the start moved along the old path's own stop by a few periods at most).
            start, before = self._start_point()
            plan = plan_goal(request, start, self.limits, before=before)
        old = self.goal
        new = _Goal(handle, plan, self.next_index, request, self._now())
        if old is not None and not old.done.is_set():
            old.plan = before      # its stop, the start of the new plan: its result says where it rests
            old.end_reason = f"preempted by goal {new.id}"
            self._event("preempted", goal=old.id, by=new.id)
            self._finish(old, aborted=True, restore=False)
        self.goal = new
        self._use_objective(request.objective or self.default_objective, new.id)
        self.count("accepted_goals")
        self._event("accepted", goal=new.id, request=request.describe(), first_index=new.k0,
                    last_index=new.last_k(self.dt), duration=plan.duration,
                    segments=[[s.role, s.t0, s.t1] for s in plan.segments], check_ms=round(check_ms, 3))
        self.get_logger().info(f"goal {new.id} accepted: {request.describe()}, {plan.duration:.3f} s from index "
                               f"{new.k0}")

    def _on_cancel(self, handle) -> CancelResponse:
        _normal_thread()
        with self.callback_lock.request():
            return self._cancel(handle)

    def _cancel(self, handle) -> CancelResponse:
        g = self.goal
        if g is None or bytes(g.handle.goal_id.uuid) != bytes(handle.goal_id.uuid):
            return CancelResponse.REJECT        # finished already (or being measured to its end)
        g.plan = g.plan.stop((self.next_index - g.k0) * self.dt, self.limits.acceleration_max)
        g.k0 = self.next_index
        g.end_reason = "canceled"
        self._event("cancel_requested", goal=g.id, stop_duration=g.plan.duration)
        return CancelResponse.ACCEPT

    def _execute(self, handle):
        """(an action thread) Wait for the goal's end, then its status and result."""
        _normal_thread()
        with self.callback_lock.request():
            g = self.goal if self.goal is not None and self.goal.handle is handle else None
            g = g or self.finished.get(bytes(handle.goal_id.uuid))
        if g is None:
            handle.abort()
            return FollowCartesianPath.Result(success=False, reason="preempted before it started")
        while not g.done.wait(0.1):
            if not self.context.ok() or self.stopping:
                try:
                    handle.abort()
                except RCLError:       # the server is being destroyed: no one to tell
                    pass
                return FollowCartesianPath.Result(success=False, reason="the path server stopped")
        status = g.status
        with self.callback_lock.request():
            self.finished.pop(bytes(handle.goal_id.uuid), None)
            result = self._result(g)
        if status == "succeeded":
            handle.succeed()
        elif status == "canceled" and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return result

    def _result(self, g: _Goal) -> FollowCartesianPath.Result:
        end = g.plan.end()
        rms = math.sqrt(g.err_sq / g.err_n) if g.err_n else 0.0
        success = not g.end_reason
        return FollowCartesianPath.Result(
            success=success, reason=g.end_reason, stop_x=float(end.x[0]), stop_y=float(end.x[1]),
            stop_phi=float(end.phi if end.phi_specified else self.actual[2]),
            progress=float(g.plan.progress(g.plan.duration)), max_tracking_error=g.err_max, rms_tracking_error=rms,
            max_joint_velocity_jump=g.jump_max, time_taken=self._now() - g.accepted_at)

    def _use_objective(self, name: str, goal_id: str) -> None:
        """The resolver's objective from now on (a run-time parameter change, asynchronous:
        the resolver blends it in over resolver.blend_time from when it lands)."""
        if name == self.objective_now:
            return
        self.objective_now = name
        request = SetParameters.Request(parameters=[Parameter("resolver.objective", Parameter.Type.STRING,
                                                              name).to_parameter_msg()])
        self._event("objective", goal=goal_id, objective=name)
        if not self.objective_client.service_is_ready():
            self.get_logger().warning(f"objective {name!r}: the resolver's set_parameters is not there; the resolver "
                                      f"keeps its objective")
            return
        future = self.objective_client.call_async(request)

        def answered(f):
            results = f.result().results if f.result() is not None else []
            if not results or not results[0].successful:
                why = results[0].reason if results else "no answer"
                self.get_logger().warning(f"the resolver refused objective {name!r}: {why}")
                self._event("objective_refused", goal=goal_id, objective=name, reason=why)
        future.add_done_callback(answered)

    def _finish(self, g: _Goal, aborted: bool = False, restore: bool = True) -> None:
        if g.done.is_set():
            return
        status = "aborted" if aborted else ("canceled" if g.end_reason == "canceled" else "succeeded")
        if self.goal is g:
            self.goal = None
        if restore and self.goal is None:
            self._use_objective(self.default_objective, g.id)
        r = self._result(g)
        self._event(status, goal=g.id, success=r.success, reason=r.reason, stop=[r.stop_x, r.stop_y, r.stop_phi],
                    progress=r.progress, max_tracking_error=r.max_tracking_error,
                    rms_tracking_error=r.rms_tracking_error, max_joint_velocity_jump=r.max_joint_velocity_jump,
                    time_taken=r.time_taken)
        self.get_logger().info(f"goal {g.id} {status}" + (f" ({g.end_reason})" if g.end_reason else "")
                               + f": max tracking error {r.max_tracking_error:.3g} m")
        g.status = status
        self.finished[bytes(g.handle.goal_id.uuid)] = g   # until its execute callback takes it
        g.done.set()

    def _feedback(self) -> None:
        g = self.goal
        if g is None:
            return
        k = self.clock_k
        t = max(0.0, (k - g.k0) * self.dt)
        fb = FollowCartesianPath.Feedback(progress=float(g.plan.progress(min(t, g.plan.duration))), path_time=t)
        fb.target_x, fb.target_y, fb.target_phi = self.last_target
        fb.actual_x, fb.actual_y, fb.actual_phi = self.actual
        fb.tracking_error = self.last_error
        if self.resolver_raw is not None:
            state = deserialize_message(self.resolver_raw, ResolverState)
            fb.objective, fb.objective_value = state.objective, state.objective_value
            fb.resolver_status, fb.resolver_status_text = state.status, state.status_text
        g.handle.publish_feedback(fb)

    def destroy_node(self) -> None:
        self.stopping = True                 # running execute callbacks end (aborted)
        executor = getattr(self, "action_executor", None)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
            self.action_thread.join(timeout=2.0)
            self.action_node.destroy_node()
        super().destroy_node()


def _indexed(sample, k: int):
    """``sample`` with index k (the plan's samples carry plan indices)."""
    if sample.index == k:
        return sample
    from dataclasses import replace
    return replace(sample, index=k, final=False)


def main(args=None) -> int:
    return spin_node(PathServer, args)


if __name__ == "__main__":
    raise SystemExit(main())
