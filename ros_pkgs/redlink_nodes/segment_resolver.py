"""``segment_resolver``: one segment of the segmented method as a node (``resolver.segment_nodes``).

    ros2 run redlink segment_resolver --ros-args -r __node:=segment_resolver_1 \\
        -p segment.index:=1 -p resolver.segments:=3 -p resolver.segment_delay:=1 -p mechanism.preset:=uniform ...

Segment k (``segment.index``) of K (``resolver.segments``) owns a contiguous block of the
arm's joints (:func:`redlink.redundancy.segmented.segment_blocks`) and knows only its own
links (:func:`~redlink.redundancy.segmented.make_segment`), its own joints' setpoint (from
each period's ``segment_<k>/request``) and what its two neighbours publish on
``segment_<k-1>/forward`` and ``segment_<k+1>/backward``; no node forms the chain's
Jacobian. It answers each request on ``segment_<k>/reply`` (:mod:`redlink_nodes.segments`
has the topics and the exchange). Before its first request it says "ready" there every
0.2 s, once its neighbours and the resolver have matched its publishers. ``redlink run``
starts K of them, named ``segment_resolver_<k>``, before the resolver. The node ends with
the run, as every node does.
"""

from __future__ import annotations

from redlink_msgs.msg import SegmentReply, SegmentRequest

from redlink import scenario as sc
from redlink.mechanisms.serial_chain import SerialChain
from redlink.redundancy.segmented import make_segment, segment_blocks
from redlink.validation import ParameterError

from .base import RedlinkNode, ShutdownMixin, spin_node
from . import provenance
from .segments import READY_EVERY, SEGMENT_QOS, SEGMENT_READY, Seal, SegmentHost, msg_to_request, reply_to_msg, topic


class SegmentResolverNode(ShutdownMixin, RedlinkNode):
    def __init__(self, **kwargs):
        # Wall time: its "ready" timer must tick before the simulated clock starts.
        super().__init__("segment_resolver", use_sim_time=False, **kwargs)
        cfg = self.cfg
        mechanism = self.build("mechanism", lambda: sc.build_mechanism(cfg))
        count, k = cfg["resolver.segments"], cfg["segment.index"]
        if not isinstance(mechanism, SerialChain):
            self._fail_start(ParameterError("mechanism.preset", cfg["mechanism.preset"],
                                            "a serial chain for the segmented method"))
        if count > mechanism.n:
            self._fail_start(ParameterError("resolver.segments", count,
                                            f"an integer in [1, {mechanism.n}] (the arm's joints)"))
        self.index = k
        blocks = segment_blocks(mechanism.n, count)
        self.block = blocks[k]
        # The run key (its messages are sealed and checked as the control path's are); no
        # graph watch: the resolver's side checks nothing but the MAC either.
        self.seal = Seal(self, provenance.InputGuard(self, []).key)
        self.host = SegmentHost(self, self.seal, k, count,
                                make_segment(mechanism, blocks, k),
                                cfg["resolver.segment_delay"], self._reply)
        self.reply_pub = self.create_publisher(SegmentReply, topic(k, "reply"), SEGMENT_QOS)
        self.request_sub = self.create_subscription(SegmentRequest, topic(k, "request"), self._on_request_raw,
                                                    SEGMENT_QOS, raw=True)
        self.requests = 0
        self.said_ready = False
        self.ready_timer = self.create_timer(READY_EVERY, self._say_ready)
        self.get_logger().info(f"segment {k} of {count}: joints {self.block.start}..{self.block.stop - 1}, "
                               f"messages {cfg['resolver.segment_delay']} period(s) per hop")

    def _say_ready(self) -> None:
        if self.requests:
            self.ready_timer.cancel()
            return
        if self.host.matched() and self.reply_pub.get_subscription_count() >= 1:
            if not self.said_ready:
                self.said_ready = True
                self.get_logger().info(SEGMENT_READY)   # the launcher waits for this line
            self.seal.publish(self.reply_pub, reply_to_msg(None, 0, -1))

    def _on_request_raw(self, buf: bytes) -> None:
        m = self.seal.open(buf, self.request_sub.topic_name, SegmentRequest, "requests")
        if m is not None:
            self._on_request(m)

    def _on_request(self, m: SegmentRequest) -> None:
        try:
            request = msg_to_request(m, len(self.block))
        except ValueError as err:
            self.count_dropped("dropped_requests", "malformed", lambda: f"segment_{self.index}/request: {err}")
            return
        self.requests += 1
        self.host.start(int(m.epoch), int(m.epoch_start), request)

    def on_shutdown(self) -> None:
        """The process ends: a last status with every counter (requests answered, what was dropped)."""
        self.counters["requests"] = self.requests
        self.counters["dropped_segment_messages_unreadable"] = self.host.dropped
        self.publish_diagnostics(self.get_clock().now().nanoseconds, "ok",
                                 f"segment {self.index}: {self.requests} requests answered")

    def _reply(self, epoch: int, period: int, reply) -> None:
        self.seal.publish(self.reply_pub, reply_to_msg(reply, epoch, period))


def main(args=None) -> int:
    return spin_node(SegmentResolverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
