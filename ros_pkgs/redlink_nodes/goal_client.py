"""``redlink goal``: send one FollowCartesianPath goal to a standing stack and wait for it.

    redlink goal line --to X Y [--from X Y] --duration D [--posture linear --phi-end P]
    redlink goal lecture B --duration 4
    redlink goal arc --center X Y --radius R --start-angle A0 --end-angle A1 --duration D
    redlink goal polyline --points X0 Y0 X1 Y1 ... --peak-speed V
    common: [--scaling quintic|trapezoidal] [--blend B] [--posture free|constant|linear]
            [--phi-start P] [--phi-end P] [--objective NAME] [--domain-id N] [--namespace NS] [--feedback]
            [--cancel-after S] [--json] [--server-timeout S]

An rclpy ActionClient in this process, on the stack's domain (``--domain-id``, default
``$ROS_DOMAIN_ID``) and namespace, with the transport settings of a redlink run
(:func:`redlink_nodes.ros_env.ros_environment`). A rejection's reason is read from the
path server's ``/path_events`` (an action rejection carries no text). ``--cancel-after S``
cancels the goal S seconds after it was accepted (the arm comes to rest along the path).
Ctrl-C cancels the goal too, waits for its result and exits 130.

Exit codes: 0 the goal succeeded; 1 aborted or canceled (the reason on stderr); 2 bad input
or rejected (the reason on stderr, one line); 4 no action server answered within
``--server-timeout`` s, or it went away during the goal; 130 interrupted. ``--json`` prints one JSON line on stdout: the
acceptance time (ms from sending), the result's fields, the final status.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
import uuid

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: /path_events (path_server): every event stays for a late subscriber (a recorder, this client).
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

EXIT_OK, EXIT_FAILED, EXIT_REJECTED, EXIT_NO_SERVER, EXIT_INTERRUPTED = 0, 1, 2, 4, 130
#: s: how long a rejection's reason may take to arrive on /path_events.
REASON_WAIT = 5.0
#: s: how often the reach probe's harmless cancel request is sent again until answered.
PROBE_EVERY = 1.0
#: s: a goal's server unseen this long is gone (the stack was stopped).
SERVER_GONE = 5.0
#: s: the longest the client waits for its own ROS teardown once its result is out.
TEARDOWN_MAX = 10.0


def add_arguments(p) -> None:
    p.add_argument("kind", choices=("line", "arc", "polyline", "lecture"), help="path kind")
    p.add_argument("lecture", nargs="?", default="", help="lecture: the trajectory A-E")
    p.add_argument("--to", nargs=2, type=float, metavar=("X", "Y"), help="line: its end (m)")
    p.add_argument("--from", dest="from_", nargs=2, type=float, metavar=("X", "Y"),
                   help="line: its start (m; default the current end effector)")
    p.add_argument("--points", nargs="+", type=float, metavar="V", help="polyline: x0 y0 x1 y1 ... (m)")
    p.add_argument("--center", nargs=2, type=float, metavar=("X", "Y"), help="arc: centre (m)")
    p.add_argument("--radius", type=float, default=0.0, help="arc: radius (m)")
    p.add_argument("--start-angle", type=float, default=0.0, help="arc: first angle (rad)")
    p.add_argument("--end-angle", type=float, default=0.0, help="arc: last angle (rad)")
    p.add_argument("--duration", type=float, default=0.0, help="time to travel the path (s)")
    p.add_argument("--peak-speed", type=float, default=0.0, help="peak speed instead of a duration (m/s)")
    p.add_argument("--scaling", default="", help="quintic (default) or trapezoidal")
    p.add_argument("--blend", type=float, default=0.0, help="trapezoidal ramp fraction")
    p.add_argument("--posture", default="", help="free (default), constant or linear")
    p.add_argument("--phi-start", type=float, default=float("nan"), help="posture at the start (rad; default the "
                   "current posture)")
    p.add_argument("--phi-end", type=float, default=0.0, help="posture at the end (rad)")
    p.add_argument("--objective", default="", help="objective for this goal's time (a registered name; default the "
                   "resolver's own)")
    p.add_argument("--domain-id", type=int, default=None, help="the stack's ROS_DOMAIN_ID (default $ROS_DOMAIN_ID)")
    p.add_argument("--namespace", default=None, metavar="NS", help="the arm's namespace (redlink up --namespace)")
    p.add_argument("--feedback", action="store_true", help="print each feedback on stderr")
    p.add_argument("--cancel-after", type=float, default=None, metavar="S", help="cancel S s after acceptance")
    p.add_argument("--json", action="store_true", help="one JSON line with the outcome on stdout")
    p.add_argument("--server-timeout", type=float, default=20.0, metavar="S",
                   help="how long to wait for the action server (s)")


def goal_fields(args) -> dict:
    """The goal message's fields from the command line (checked by the server, not here:
    the reasons come from one place, redlink.goals)."""
    points: list[float] = []
    if args.kind == "line":
        points = (list(args.from_) if args.from_ else []) + (list(args.to) if args.to else [])
    elif args.kind == "polyline":
        points = list(args.points or [])
    return dict(kind=args.kind, points=points, center=list(args.center or []), radius=args.radius,
                start_angle=args.start_angle, end_angle=args.end_angle, lecture=args.lecture,
                duration=args.duration, peak_speed=args.peak_speed, scaling=args.scaling, blend=args.blend,
                posture=args.posture, phi_start=args.phi_start, phi_end=args.phi_end, objective=args.objective)


def _ours(received: dict, sent: dict) -> dict:
    """The fields of an event's goal that this client sets (the server echoes every field)."""
    return {k: received.get(k) for k in sent}


class _ReachProbe:
    """Has the action server matched this process? A cancel request for a random goal id
    (not all zeros, stamp zero: "that goal only", CancelGoal.srv) is answered with
    ERROR_UNKNOWN_GOAL_ID and cancels nothing; sent again every :data:`PROBE_EVERY` s
    until an answer comes (a response the server could not yet send is dropped)."""

    def __init__(self, node, action: str):
        from action_msgs.srv import CancelGoal
        self.client = node.create_client(CancelGoal, f"{action}/_action/cancel_goal")
        self.request = CancelGoal.Request()
        self.request.goal_info.goal_id.uuid = list(uuid.uuid4().bytes)
        self.futures: list = []
        self.sent_at = -math.inf

    def answered(self) -> bool:
        if any(f.done() for f in self.futures):
            return True
        if self.client.service_is_ready() and time.monotonic() - self.sent_at >= PROBE_EVERY:
            self.futures.append(self.client.call_async(self.request))
            self.sent_at = time.monotonic()
        return False


def run(args) -> int:
    from .ros_env import join_stack
    fields = goal_fields(args)
    try:
        namespace = join_stack(args.domain_id, args.namespace, "redlink_goal_")
    except ValueError as err:
        print(f"redlink: invalid parameter: {err}", file=sys.stderr)
        return EXIT_REJECTED
    domain = os.environ["ROS_DOMAIN_ID"]          # the one join_stack chose
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from std_msgs.msg import String

    from redlink_msgs.action import FollowCartesianPath

    sent_fields = json.dumps(fields, sort_keys=True)
    rclpy.init(args=None)
    node = Node("redlink_goal", namespace=namespace)
    events: list[dict] = []

    def on_event(msg):
        try:
            events.append(json.loads(msg.data))
        except ValueError:
            pass
    node.create_subscription(String, "path_events", on_event, EVENTS_QOS)
    client = ActionClient(node, FollowCartesianPath, "follow_cartesian_path")
    executor = EventsExecutor()
    executor.add_node(node)
    interrupted: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: interrupted.append(s))
    out: dict = {"goal": fields}

    def spin_until(done, timeout):
        end = time.monotonic() + timeout
        while not done() and time.monotonic() < end and not interrupted:
            executor.spin_once(timeout_sec=0.02)
        return done()

    def feedback(msg):
        if args.feedback:
            f = msg.feedback
            print(f"progress {f.progress:.3f}  t {f.path_time:.3f} s  error {f.tracking_error * 1e3:.3f} mm  "
                  f"{f.objective} {f.objective_value:.4g}  status {f.resolver_status}", file=sys.stderr)
    def exchange() -> int:
        # Ready when the server's goal service is seen *and* the path server has reached us:
        # rmw_fastrtps drops a service response whose client it has not matched yet
        # ("failed to send response (timeout)"), and on a loaded machine the client then
        # waited for ever. Either of two signs says it has: its transient-local /path_events
        # history arrived, or it answered a cancel request for a goal id no one holds (a
        # request that changes nothing, so it may be sent again until answered). The
        # history alone was not enough: in CI two clients in a row never got it within
        # 20 s from a server that was otherwise answering (late joiners of a reliable
        # transient-local writer are known to miss it at times: eProsima/Fast-DDS#3822).
        probe = _ReachProbe(node, "follow_cartesian_path")
        if not spin_until(lambda: client.server_is_ready() and (events or probe.answered()),
                          args.server_timeout):
            if interrupted:
                return EXIT_INTERRUPTED
            print(f"redlink: no action server {node.resolve_topic_name('follow_cartesian_path')} on ROS_DOMAIN_ID "
                  f"{domain} within {args.server_timeout:g} s (is `redlink up` running there?)" if not client.server_is_ready() else
                  f"redlink: the action server is there but has not reached this client within "
                  f"{args.server_timeout:g} s (neither its /path_events nor an answer to a request came)",
                  file=sys.stderr)
            return EXIT_NO_SERVER
        seen = len(events)
        sent = time.monotonic()
        future = client.send_goal_async(FollowCartesianPath.Goal(**fields), feedback_callback=feedback)
        spin_until(future.done, 30.0)
        if not future.done():
            print("redlink: the action server did not answer the goal within 30 s", file=sys.stderr)
            return EXIT_NO_SERVER
        handle = future.result()
        out["answer_ms"] = (time.monotonic() - sent) * 1e3
        if not handle.accepted:
            def reason():
                return next((e for e in events[seen:] if e.get("event") == "rejected"
                             and json.dumps(_ours(e.get("fields", {}), fields), sort_keys=True) == sent_fields),
                            None)
            spin_until(lambda: reason() is not None, REASON_WAIT)
            found = reason()
            text = found["reason"] if found else "(no reason received on path_events)"
            out.update(status="rejected", reason=text)
            print(f"redlink: goal rejected: {text}", file=sys.stderr)
            return EXIT_REJECTED
        accepted = time.monotonic()
        result_future = handle.get_result_async()
        canceled = False
        gone_since = None
        while not result_future.done():
            executor.spin_once(timeout_sec=0.02)
            # A stack that went down (Ctrl-C on redlink up) never answers: do not wait for ever.
            gone_since = None if client.server_is_ready() else (gone_since or time.monotonic())
            if gone_since is not None and time.monotonic() - gone_since > SERVER_GONE:
                print(f"redlink: the action server went away during the goal (no answer for {SERVER_GONE:g} s)",
                      file=sys.stderr)
                out.update(status="server gone")
                return EXIT_NO_SERVER
            late = args.cancel_after is not None and time.monotonic() - accepted >= args.cancel_after
            if (interrupted or late) and not canceled:
                canceled = True
                handle.cancel_goal_async()
            if interrupted and len(interrupted) > 1:
                break
        if not result_future.done():
            return EXIT_INTERRUPTED
        response = result_future.result()
        r = response.result
        from action_msgs.msg import GoalStatus
        status = {GoalStatus.STATUS_SUCCEEDED: "succeeded", GoalStatus.STATUS_CANCELED: "canceled",
                  GoalStatus.STATUS_ABORTED: "aborted"}.get(response.status, str(response.status))
        out.update(status=status, **{f: getattr(r, f) for f in (
            "success", "reason", "stop_x", "stop_y", "stop_phi", "progress", "max_tracking_error",
            "rms_tracking_error", "max_joint_velocity_jump", "time_taken")})
        text = (f"{status}: stopped at ({r.stop_x:.4f}, {r.stop_y:.4f}) m, progress {r.progress:.3f}, tracking "
                f"error max {r.max_tracking_error * 1e3:.3f} mm rms {r.rms_tracking_error * 1e3:.3f} mm, largest "
                f"joint velocity jump {r.max_joint_velocity_jump:.4g} rad/s, {r.time_taken:.3f} s")
        if r.success:
            print(f"redlink: goal {text}", file=sys.stderr)
            return EXIT_OK
        print(f"redlink: goal {text}; reason: {r.reason}", file=sys.stderr)
        return EXIT_INTERRUPTED if interrupted else EXIT_FAILED

    code = EXIT_INTERRUPTED
    try:
        code = exchange()
        return code
    finally:
        if args.json:
            print(json.dumps(out, allow_nan=True), flush=True)
        _bounded_teardown(code, lambda: (client.destroy(), executor.shutdown(), node.destroy_node(),
                                         rclpy.try_shutdown()))


def _bounded_teardown(code: int, teardown) -> None:
    """Run ``teardown`` (the ROS objects' destruction); should it not return within
    TEARDOWN_MAX s, exit with ``code`` anyway: the result is out by then. (Once in ~40
    goals on a loaded machine the client hung in its teardown after printing a rejection,
    until the test's 120 s timeout killed it; rclpy and Fast DDS have known teardown hangs.)
    A hang that holds the GIL, where the timer thread cannot run, is ended by faulthandler
    a little later, its tracebacks on stderr saying where it hung."""
    import faulthandler
    import threading
    sys.stdout.flush()
    sys.stderr.flush()
    timer = threading.Timer(TEARDOWN_MAX, os._exit, args=(code,))
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(TEARDOWN_MAX + 5.0, exit=True)
    try:
        teardown()
    finally:
        timer.cancel()
        faulthandler.cancel_dump_traceback_later()

