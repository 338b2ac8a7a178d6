"""Following ``/joint_modes`` (actuator failures) in the resolver and the controller.

The simulator publishes ``redlink_msgs/JointModes`` when a joint's mode changes, stamped
with the control step k from which the new modes hold (before it publishes the state k).
A node that must apply a failure at exactly that step (the resolver for target k, the
controller for state k) asks :meth:`ModeFollower.ready` first: a step at or after a
*scheduled* change (``sim.failures``, which every node parses identically) is not ready
until the change's message has arrived, so lockstep runs stay deterministic and equal the
runner's. A change requested at run time (``/manipulator_sim/fail_joint``) cannot be
foreseen: the resolver applies it when its message arrives, at the first step not earlier
than its stamp that it handles after that; the controller answers no state before it has
every change the state was produced under (the state's ``modes:<m>`` tag), so it applies
the change at exactly its step, in real time too.
"""

from __future__ import annotations

from typing import Callable

from redlink import scenario as sc
from redlink_msgs.msg import JointModes

from . import conversions as cv
from .base import PIPELINE_QOS


class ModeFollower:
    """Buffers ``/joint_modes`` messages of a node and hands them out by stamp.

    ``schedule`` is the node's :func:`redlink.scenario.build_failure_schedule`;
    ``on_message`` is called after each valid message (e.g. to retry what was waiting).
    """

    def __init__(self, node, n: int, dt: float, schedule, on_message: Callable[[], None]):
        self.node = node
        self.n = n
        self.scheduled = sorted({sc.stamp_ns(f.step, dt) for f in schedule})
        self.seen: set[int] = set()
        self.waiting: dict[int, tuple] = {}   # stamp -> (stamp, locked, limp, q, reason), not handed out yet
        self.on_message = on_message
        self.sub = node.create_subscription(JointModes, "/joint_modes", self._on_msg, PIPELINE_QOS)

    def _on_msg(self, msg: JointModes) -> None:
        parsed = cv.msg_to_joint_modes(msg, self.n)
        if parsed is None:
            self.node.count("dropped_joint_modes")
            return
        self.seen.add(parsed[0])
        self.waiting[parsed[0]] = parsed + (msg.reason,)
        self.on_message()

    @property
    def received(self) -> int:
        """How many distinct ``/joint_modes`` messages (one per step with a change) arrived."""
        return len(self.seen)

    def ready(self, stamp: int) -> bool:
        """True when every scheduled change at or before ``stamp`` (ns) has arrived."""
        for s in self.scheduled:
            if s > stamp:
                return True
            if s not in self.seen:
                return False
        return True

    def due(self, stamp: int) -> list[tuple]:
        """The changes stamped at or before ``stamp`` not handed out yet, oldest first:
        ``(stamp, locked mask, limp mask, q, reason)``; each is handed out once."""
        keys = sorted(s for s in self.waiting if s <= stamp)
        return [self.waiting.pop(s) for s in keys]
