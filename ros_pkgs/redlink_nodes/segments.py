"""The segmented method with one node per segment (``resolver.segment_nodes``, issue 16 part 2).

Topics, each relative to the arm's namespace, one publisher each:

* ``segment_<k>/request`` (redlink_msgs/SegmentRequest), resolver → segment k: the
  segment's own joints' setpoint and health, the target and the settings, once a period;
* ``segment_<k>/reply`` (redlink_msgs/SegmentReply), segment k → resolver: its joints' new
  setpoint and its view of the chain's sums; period −1 says "ready" before the first request;
* ``segment_<k>/forward`` and ``segment_<k>/backward`` (redlink_msgs/SegmentMessage),
  segment k → k + 1 and k → k − 1: what :func:`redlink.redundancy.segmented.segment_period`
  passes on, one message per round and period, at most 16 numbers whatever n.

:class:`SegmentHost` runs one segment's periods on a node: a request starts the segment's
generator, which advances as the neighbours' messages it asks for arrive (the ones sent
``resolver.segment_delay`` periods before: with d >= 1 they are all there when the request
comes, and the segments of one period compute side by side). The segment node
(:mod:`redlink_nodes.segment_resolver`) is one host; :class:`RemoteExchange` is the
resolver's side, the ``exchange`` of :class:`~redlink.redundancy.segmented.SegmentedResolver`.

A segment that stops answering (its process killed): the resolver waits
``resolver.segment_timeout`` s of wall time, restarts the exchange once (a new epoch: every
segment forgets its memory and the first period's messages go within the period, which
also repairs a lost message), and if the segment is still silent takes it as dead: it asks
the simulator to lock the segment's joints (``~/fail_joint``, "locked") and runs the
segment itself, with weight 0 on its joints (so it only relays the chain's kinematics),
on the same topics; its neighbours go on as before, the others carry its share of the
task. In lockstep the whole stack waits meanwhile, so no simulated time passes.

Every message is sealed with the run key (:class:`Seal`, as the control path is): what a
process without the key publishes on these topics is dropped and counted.
"""

from __future__ import annotations

import array
import dataclasses
import functools
import threading
import time

import numpy as np
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from redlink_msgs.msg import SegmentMessage, SegmentReply, SegmentRequest

from redlink.redundancy.segmented import (PartialSum, SegmentReply as CoreReply, SegmentRequest as CoreRequest,
                                          LocalExchange, make_segment, message_from_values, message_values,
                                          segment_period)

from . import provenance

#: Reliable, every message kept until acknowledged: a period's exchange must not lose one.
SEGMENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: How often a segment says "ready" until its first request (s).
READY_EVERY = 0.2
#: How long the resolver waits for every segment to say ready before its first period (s).
READY_TIMEOUT = 120.0
#: What a segment node logs once it says ready (the launcher waits for it in every segment's
#: log before it starts the simulator's clock: K processes starting on a busy machine took
#: longer than the simulator's sim.command_timeout for its first command).
SEGMENT_READY = "ready: the neighbours and the resolver matched"


#: Where a segment message's tag starts in its CDR: after the encapsulation (4 bytes) and the
#: string's length (4); ``tag`` is every segment message's first field.
TAG_START = 8


class Seal:
    """The run key on the segment topics, as on the control path (:mod:`redlink_nodes.provenance`):
    :meth:`publish` ends the message's ``tag`` with ``mac:<16 hex>`` over the topic's resolved
    name and the rest of the serialized message; :meth:`open` verifies it, and counts and
    drops (``dropped_<what>_unauthenticated``, said once) what a process without the key
    wrote. Without a key (``REDLINK_RUN_KEY=none``) nothing is sealed or checked.
    ``owner``: the RedlinkNode that counts and says."""

    def __init__(self, owner, key: bytes | None):
        self.owner, self.key = owner, key
        self.tag = provenance.tag_text("", key is not None)

    def publish(self, pub, msg) -> None:
        msg.tag = self.tag
        buf = serialize_message(msg)
        if self.key is not None:
            buf = provenance.seal(buf, self.key, "", TAG_START, pub.topic_name.encode())
        pub.publish(buf)

    def open(self, buf: bytes, topic_name: str, msg_type, what: str):
        """The message of ``buf`` received on ``topic_name`` (resolved), or None (counted)."""
        if self.key is not None:
            why = provenance.verify(buf, self.key, "", TAG_START, topic_name.encode())
            if why is not None:
                self.owner.count_dropped(f"dropped_{what}", "unauthenticated", lambda: (
                    f"{topic_name}: dropped a message that does not carry this run's MAC ({why})"))
                return None
        try:
            return deserialize_message(buf, msg_type)
        except Exception as err:   # noqa: BLE001 - bytes from anyone: never raise
            self.owner.count_dropped(f"dropped_{what}", "malformed", f"{topic_name}: dropped a malformed message ({err})")
            return None


def topic(k: int, what: str) -> str:
    return f"segment_{k}/{what}"


def _doubles(values) -> array.array:
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def _vector(values, n: int | None, name: str) -> np.ndarray:
    v = np.array(values, dtype=float)
    if n is not None and v.shape != (n,):
        raise ValueError(f"{name} has {v.shape[0]} values, expected {n}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name} is not finite")
    return v


# ------------------------------------------------------------- conversions
def request_to_msg(req: CoreRequest, epoch: int, epoch_start: int) -> SegmentRequest:
    m = SegmentRequest()
    m.epoch, m.period, m.epoch_start = int(epoch), int(req.period), int(epoch_start)
    m.q, m.qd, m.weights = _doubles(req.q), _doubles(req.qd), _doubles(req.weights)
    m.resolved_for, m.target = [float(v) for v in req.resolved_for], [float(v) for v in req.target]
    m.task_rate, m.task_acceleration = _doubles(req.task_rate), _doubles(req.task_acceleration)
    m.posture, m.posture_objective = bool(req.posture), bool(req.posture_objective)
    m.dt, m.gain, m.damping, m.singular_epsilon = req.dt, req.gain, req.damping, req.singular_epsilon
    m.newton_iterations = int(req.newton_iterations)
    return m


def msg_to_request(m: SegmentRequest, n: int) -> CoreRequest:
    """The core request of a message for a segment of n joints; ValueError naming what does not fit."""
    m_task = 3 if m.posture else 2
    if not (m.dt > 0.0 and np.isfinite([m.dt, m.gain, m.damping, m.singular_epsilon]).all()):
        raise ValueError(f"dt = {m.dt}, gain = {m.gain}: not finite (dt > 0)")
    return CoreRequest(period=int(m.period), q=_vector(m.q, n, "q"), qd=_vector(m.qd, n, "qd"),
                       weights=_vector(m.weights, n, "weights"),
                       resolved_for=tuple(_vector(m.resolved_for, 3, "resolved_for")),
                       target=tuple(_vector(m.target, 3, "target")),
                       task_rate=_vector(m.task_rate, m_task, "task_rate"),
                       task_acceleration=_vector(m.task_acceleration, m_task, "task_acceleration"),
                       posture=bool(m.posture), posture_objective=bool(m.posture_objective), dt=float(m.dt),
                       gain=float(m.gain), damping=float(m.damping), singular_epsilon=float(m.singular_epsilon),
                       newton_iterations=max(int(m.newton_iterations), 1))


def reply_to_msg(reply: CoreReply | None, epoch: int, period: int) -> SegmentReply:
    """The message of a reply; ``reply`` None: the segment could not solve the period
    (error NaN), or, with period −1, "ready"."""
    m = SegmentReply()
    m.epoch, m.period = int(epoch), int(period)
    if reply is None:
        m.error = float("nan")
        return m
    m.q, m.qd, m.qdd = _doubles(reply.q), _doubles(reply.qd), _doubles(reply.qdd)
    m.error, m.view_period, m.damped = float(reply.error), int(reply.view_period), bool(reply.damped)
    m.totals = _doubles(reply.totals.values)
    m.totals_maximum, m.totals_joint_rate = float(reply.totals.maximum), float(reply.totals.joint_rate)
    m.task_gradient = _doubles(reply.task_gradient if reply.task_gradient is not None else [])
    m.end_effector = [float(v) for v in reply.end_effector]
    m.w, m.w_p, m.condition_number = float(reply.w), float(reply.w_p), float(reply.condition_number)
    m.null_squared = float(reply.null_squared)
    m.free_step = _doubles(reply.free_step)
    return m


def msg_to_reply(m: SegmentReply, n: int) -> CoreReply | None:
    """The core reply (None: the segment said it could not solve); ValueError when it does not fit."""
    if not np.isfinite(m.error):
        return None
    values = np.array(m.totals, dtype=float)
    return CoreReply(period=int(m.period), q=_vector(m.q, n, "q"), qd=_vector(m.qd, n, "qd"),
                     qdd=_vector(m.qdd, n, "qdd"), error=float(m.error), view_period=int(m.view_period),
                     damped=bool(m.damped), totals=PartialSum(values, float(m.totals_maximum),
                                                              float(m.totals_joint_rate)),
                     task_gradient=np.array(m.task_gradient, dtype=float) if len(m.task_gradient) else None,
                     end_effector=tuple(float(v) for v in m.end_effector), w=float(m.w), w_p=float(m.w_p),
                     condition_number=float(m.condition_number), null_squared=float(m.null_squared),
                     free_step=_vector(m.free_step, n, "free_step"))


# -------------------------------------------------------------------- host
class SegmentHost:
    """Runs segment k's periods on ``node`` (:func:`~redlink.redundancy.segmented.segment_period`):
    :meth:`start` with a period's request; the neighbours' messages arrive on their topics,
    its own go out on ``segment_<k>/forward|backward``; ``on_reply(epoch, period, reply)``
    gets the result (reply None: the segment could not solve the period, said in the log).
    Thread-safe (a lock around the generator): the resolver starts an adopted segment from
    its own thread while its messages arrive on the exchange's."""

    def __init__(self, node, seal: Seal, k: int, count: int, segment, delay: int, on_reply):
        self.node, self.k, self.last, self.segment, self.delay = node, k, count - 1, segment, delay
        self.seal = seal
        self.on_reply = on_reply
        self.lock = threading.RLock()
        self.pubs = {}
        if k < self.last:
            self.pubs["forward"] = node.create_publisher(SegmentMessage, topic(k, "forward"), SEGMENT_QOS)
        if k > 0:
            self.pubs["backward"] = node.create_publisher(SegmentMessage, topic(k, "backward"), SEGMENT_QOS)
        self.subs = []
        if k > 0:
            self.subs.append(node.create_subscription(SegmentMessage, topic(k - 1, "forward"),
                                                      functools.partial(self._on_raw, "forward"), SEGMENT_QOS,
                                                      raw=True))
        if k < self.last:
            self.subs.append(node.create_subscription(SegmentMessage, topic(k + 1, "backward"),
                                                      functools.partial(self._on_raw, "backward"), SEGMENT_QOS,
                                                      raw=True))
        self.sub_names = {direction: sub.topic_name for direction, sub in
                          zip([d for d, has in (("forward", k > 0), ("backward", k < self.last)) if has], self.subs)}
        self.inbox: dict[tuple, object] = {}    # (epoch, round, direction, sent period) -> message
        self.dropped = 0                         # messages that were not a segment's
        self.epoch = None
        self._program = None
        self._wants = None
        self._period = None
        self._due = None
        self._batch = False
        self._outbox = {direction: [] for direction in self.pubs}

    def matched(self) -> bool:
        """Every neighbour this segment sends to has matched its publishers."""
        return all(p.get_subscription_count() >= 1 for p in self.pubs.values())

    def start(self, epoch: int, epoch_start: int, request: CoreRequest) -> None:
        with self.lock:
            if epoch != self.epoch:
                self.segment.forget()
                self.epoch = epoch
            for key in [key for key in self.inbox if key[0] < epoch or
                        (key[0] == epoch and key[3] < request.period - self.delay)]:
                del self.inbox[key]
            self._period = request.period
            self._due = max(request.period - self.delay, epoch_start)
            # No neighbour reads this period's messages within it: one batch per direction.
            self._batch = self._due < request.period
            self._program = segment_period(self.segment, self.k, self.last, self.delay, request, self._send)
            self._wants = None
            self._advance()

    def _send(self, name: str, direction: str, message) -> None:
        self._outbox[direction].append((name, *message_values(message)))
        if not self._batch:
            self._flush()

    def _flush(self) -> None:
        """Publish what waits in the outbox, one SegmentMessage per direction."""
        for direction, entries in self._outbox.items():
            if not entries:
                continue
            m = SegmentMessage()
            m.epoch, m.sent_period = self.epoch, self._period
            m.rounds = [e[0] for e in entries]
            m.kinds = array.array("B", [e[1] for e in entries])
            m.periods = array.array("q", [int(e[2]) for e in entries])
            m.sizes = array.array("I", [len(e[3]) for e in entries])
            m.values = array.array("d", [v for e in entries for v in e[3]])
            self.seal.publish(self.pubs[direction], m)
            entries.clear()

    def _on_raw(self, direction: str, buf: bytes) -> None:
        m = self.seal.open(buf, self.sub_names[direction], SegmentMessage, "segment_messages")
        if m is not None:
            self._on_message(direction, m)

    def _on_message(self, direction: str, m: SegmentMessage) -> None:
        try:
            if not len(m.rounds) == len(m.kinds) == len(m.periods) == len(m.sizes) or sum(m.sizes) != len(m.values):
                raise ValueError("entries and values do not match")
            received, start = [], 0
            for name, kind, period, size in zip(m.rounds, m.kinds, m.periods, m.sizes):
                received.append((name, message_from_values(kind, period, m.values[start:start + size])))
                start += size
        except (ValueError, TypeError):
            self.dropped += 1
            return
        with self.lock:
            if self.epoch is not None and m.epoch < self.epoch:
                return                                  # a dead epoch's (restarted since)
            for name, message in received:   # the first of a key stands (a replay changes nothing)
                self.inbox.setdefault((int(m.epoch), name, direction, int(m.sent_period)), message)
            self._advance()

    def _advance(self) -> None:
        while self._program is not None:
            message = None
            if self._wants is not None:
                key = (self.epoch, *self._wants)
                if key not in self.inbox:
                    return
                message = self.inbox[key]
            try:
                name, direction = self._program.send(message)
            except StopIteration as done:
                self._finish(done.value)
                return
            except Exception as err:     # noqa: BLE001 - one bad period must not end the segment
                self.node.get_logger().error(f"segment {self.k}: period {self._period} failed "
                                             f"({type(err).__name__}: {err})")
                self._finish(None)
                return
            self._wants = (name, direction, self._due)

    def _finish(self, reply) -> None:
        self._program = None
        self._flush()
        self.on_reply(self.epoch, self._period, reply)


# ---------------------------------------------------------------- exchange
class SegmentsUnavailable(RuntimeError):
    """The segment nodes did not come up."""


class RemoteExchange:
    """The resolver's side of the segment nodes (module docstring): one
    :class:`SegmentRequest` per segment out, the :class:`SegmentReply` of each back, on a
    helper node (``_<resolver>_segments``) spun in a thread of its own, so that the resolver
    can wait for the replies inside its target callback.

    ``period(requests) -> replies`` and ``reset()`` are what
    :class:`~redlink.redundancy.segmented.SegmentedResolver` asks of an exchange.
    """

    def __init__(self, node, mechanism, blocks, delay: int, timeout: float, key: bytes | None):
        import rclpy
        self.node, self.mechanism, self.blocks, self.delay, self.timeout = node, mechanism, blocks, delay, timeout
        self.seal = Seal(node, key)
        self.count = len(blocks)
        self.helper = rclpy.create_node(f"_{node.get_name()}_segments", namespace=node.get_namespace(),
                                        context=node.context, use_global_arguments=False, enable_rosout=False,
                                        start_parameter_services=False)
        self.request_pubs = [self.helper.create_publisher(SegmentRequest, topic(k, "request"), SEGMENT_QOS)
                             for k in range(self.count)]
        self.reply_subs = [self.helper.create_subscription(SegmentReply, topic(k, "reply"),
                                                           functools.partial(self._on_reply_raw, k), SEGMENT_QOS,
                                                           raw=True)
                           for k in range(self.count)]
        self.fail_joint = None
        self.cond = threading.Condition()
        self.ready: set[int] = set()
        self.replies: dict[int, CoreReply | None] = {}
        self.adopted: dict[int, SegmentHost] = {}
        self.epoch = 0
        self.epoch_start = None
        self._current = None          # (epoch, period) being waited for
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(self.helper)
        self.thread = threading.Thread(target=self._spin, name="segments exchange", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except (ExternalShutdownException, RuntimeError):
            pass

    def stop(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:   # noqa: BLE001 - the context may be gone first
            pass
        self.thread.join(timeout=2.0)
        try:
            self.helper.destroy_node()
        except Exception:   # noqa: BLE001
            pass

    def __deepcopy__(self, memo):
        """A run-time change's copy of the resolver (it follows the old solution during the
        blend) runs its segments in its own process, from a fresh start."""
        return LocalExchange([make_segment(self.mechanism, self.blocks, k) for k in range(self.count)], self.delay)

    # -------------------------------------------------------------- replies
    def _on_reply_raw(self, k: int, buf: bytes) -> None:
        m = self.seal.open(buf, self.reply_subs[k].topic_name, SegmentReply, "segment_replies")
        if m is not None:
            self._on_reply_msg(k, m)

    def _on_reply_msg(self, k: int, m: SegmentReply) -> None:
        if m.period == -1:
            with self.cond:
                self.ready.add(k)
                self.cond.notify_all()
            return
        try:
            reply = msg_to_reply(m, len(self.blocks[k]))
        except ValueError as err:
            self.node.count("dropped_segment_replies")
            self.node.get_logger().warning(f"segment {k}: dropped a reply ({err})")
            return
        self._on_reply(k, int(m.epoch), int(m.period), reply)

    def _on_reply(self, k: int, epoch: int, period: int, reply) -> None:
        with self.cond:
            if (epoch, period) == self._current:
                self.replies[k] = reply
                self.cond.notify_all()

    # --------------------------------------------------------------- period
    def reset(self) -> None:
        with self.cond:
            self.epoch += 1
            self.epoch_start = None

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT
        with self.cond:
            while True:
                missing = [k for k in range(self.count) if k not in self.adopted and
                           (k not in self.ready or self.request_pubs[k].get_subscription_count() < 1)]
                if not missing:
                    return
                if time.monotonic() > deadline:
                    raise SegmentsUnavailable(
                        f"segment node(s) {missing} not ready within {READY_TIMEOUT:g} s: start "
                        f"{', '.join(f'segment_resolver_{k}' for k in missing)} (redlink run starts them with "
                        f"resolver.segment_nodes: true)")
                self.cond.wait(0.05)

    def period(self, requests: list[CoreRequest]) -> list[CoreReply]:
        if self.epoch_start is None:
            self._wait_ready()
            self.epoch_start = requests[0].period
        silent = {}
        while True:
            missing = self._exchange(requests)
            if not missing:
                break
            for k in missing:
                silent[k] = silent.get(k, 0) + 1
            dead = [k for k in missing if silent[k] >= 2]
            for k in dead:
                self._adopt(k)
            quiet = ", ".join(f"segment {k}" for k in missing)
            self.node.get_logger().warning(
                f"{quiet}: no answer for period {requests[0].period} within resolver.segment_timeout = "
                f"{self.timeout:g} s; " + (f"taking segment(s) {dead} as dead (their joints locked)" if dead
                                            else "restarting the exchange"))
            self.node.count("segment_exchange_restarts")
            with self.cond:
                self.epoch += 1
                self.epoch_start = requests[0].period
        failed = [k for k, r in self.replies.items() if r is None]
        if failed:
            raise FloatingPointError(f"segment(s) {failed} could not solve period {requests[0].period}")
        return [self.replies[k] for k in range(self.count)]

    def _exchange(self, requests) -> list[int]:
        """Send one period's requests and wait; the segments that did not answer in time."""
        period = requests[0].period
        with self.cond:
            self._current = (self.epoch, period)
            self.replies = {}
            epoch, epoch_start = self.epoch, self.epoch_start
        for k, req in enumerate(requests):
            if k in self.adopted:
                # A dead segment's joints are locked: weight 0, it only relays the kinematics.
                self.adopted[k].start(epoch, epoch_start, dataclasses.replace(req, weights=np.zeros_like(req.weights)))
            else:
                self.seal.publish(self.request_pubs[k], request_to_msg(req, epoch, epoch_start))
        deadline = time.monotonic() + self.timeout
        with self.cond:
            while len(self.replies) < self.count:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return [k for k in range(self.count) if k not in self.replies]
                self.cond.wait(left)
        return []

    def _adopt(self, k: int) -> None:
        """Run dead segment k here (its joints locked) and ask the simulator to lock them."""
        from redlink_msgs.srv import FailJoint
        host = SegmentHost(self.helper, self.seal, k, self.count, make_segment(self.mechanism, self.blocks, k),
                           self.delay, lambda epoch, period, reply: self._on_reply(k, epoch, period, reply))
        deadline = time.monotonic() + 5.0
        while not host.matched() and time.monotonic() < deadline:
            time.sleep(0.01)
        self.adopted[k] = host
        self.node.count("dead_segments")
        if self.fail_joint is None:
            ns = self.node.get_namespace().rstrip("/")
            self.fail_joint = self.helper.create_client(FailJoint, f"{ns}/manipulator_sim/fail_joint")
        for joint in self.blocks[k]:
            request = FailJoint.Request(joint=int(joint), mode="locked")
            self.fail_joint.call_async(request).add_done_callback(
                lambda future, j=joint: self._said(j, future))

    def _said(self, joint: int, future) -> None:
        try:
            response = future.result()
            text = response.message if response is not None else "no answer"
        except Exception as err:   # noqa: BLE001 - said, not raised: the simulator may be gone
            text = str(err)
        self.node.get_logger().info(f"dead segment: joint {joint}: {text}")
