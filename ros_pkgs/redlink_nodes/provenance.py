"""Who wrote a control-path message, as far as a receiver can tell (issue 12).

Two mechanisms, because rclpy's message info in Jazzy carries timestamps and sequence
numbers but no publisher GID, and the Fast DDS of the wheels has no DDS Security:

* **A per-run key authenticates every per-period message.** ``redlink run`` draws a
  256-bit key (:func:`new_key`) and hands it to its child processes in the environment
  (``REDLINK_RUN_KEY``, hex), never in a parameter file (those are copied into the bag).
  A user of ``ros2 run`` exports the same variable or names a file holding it
  (``provenance.key_file``), or runs without one (``REDLINK_RUN_KEY=none`` makes
  ``redlink run`` do the same: benchmarks compare the two). The writer ends the message's tag string
  (``effort_command``: ``layout.dim[0].label``; ``joint_setpoint``, ``joint_states``,
  ``cp_target``: ``header.frame_id``) with ``mac:<16 hex digits>``: HMAC-SHA256 (truncated
  to 64 bits) of the topic's *resolved* name (after the namespace and remaps:
  ``/arm1/joint_states`` under ``__ns:=/arm1``, the name on the wire, which writer and
  reader share by construction) and *every other byte of the serialized message* (stamp,
  step, names, numbers, flags; trailing zero padding left out). A receiver with the key drops, and counts, every sample whose
  tag does not verify: it acts on nothing that a process without the key wrote, and a
  replayed sample of this run is refused by the step checks of the nodes (each step is
  answered once). Any ROS tool still reads the messages; only the tag text is new.
* **The graph says who else publishes.** Each node knows the expected writer of each of
  its inputs (the launcher's plan, :func:`plan_writers`, or ``provenance.writers``; a
  relative node name is in the checking node's own namespace, so another arm's generator
  is an intruder on this arm's ``cp_target``) and checks the topic's publishers
  (``get_publishers_info_by_topic`` on the resolved name: node name, namespace,
  endpoint GID) whenever a publisher matches its subscription and every few seconds of
  wall time: an unexpected one is reported once (``intruder_<topic>`` in /diagnostics, its
  identity in the status and a warning in the log). This is detection, not filtering: it
  cannot tell which sample came from whom.

What this protects against: a careless or hostile process on the same domain without the
key (a stray ``ros2 topic pub``, a second stack on the same domain id, a replay of a
recorded bag): none of its samples is acted on, and it is named. What it does not: a
process that can read the key (same user: ``/proc/<pid>/environ``, the key file), a
flood that starves the nodes of CPU (each refused sample costs a few µs), and without a
key only the step and continuity checks of the nodes stand between a forged sample and
the arm. The key proves that a node of this run wrote the sample, not which one; the
graph check covers the "which".
"""

from __future__ import annotations

import hmac
import os
import pathlib
import secrets
import struct
import time
from typing import Iterable

KEY_ENV = "REDLINK_RUN_KEY"
NO_KEY = "none"                   # REDLINK_RUN_KEY=none: run without authentication (benchmarks)
MAC_HEX = 16                      # hex digits of the tag: 64 bits of HMAC-SHA256
_MARK = b"mac:"
PLACEHOLDER = "0" * MAC_HEX
_U32 = struct.Struct("<I")

#: Offset of the tag's first character in the serialized message: after the encapsulation
#: and a Header's stamp and string length (16), or, for a Float64MultiArray, after the
#: encapsulation, the dimension count and the first label's length (12). Keyed by the
#: topic's name as the nodes write it (relative: it moves with ``__ns`` and remaps).
TAG_OFFSET = {"effort_command": 12, "joint_setpoint": 16, "joint_states": 16, "cp_target": 16}

#: Who writes each control-path input in the standard plan (``redlink run``): node names
#: relative to the namespace of the node that checks.
PLAN_WRITERS = {"cp_target": "trajectory_generator", "joint_setpoint": "redundancy_resolver",
                "joint_states": "manipulator_sim", "effort_command": "computed_torque_controller"}

def input_qos():
    """QoS of a node's control-path subscriptions: the pipeline's (reliable, transient-local)
    but KEEP_ALL. A keyless topic's reader history is shared by all writers: with KEEP_LAST
    1000, a flood of 10,000 samples from another process evicted our own writer's samples
    before the node took them, and a lockstep run stalled for the lost target. With KEEP_ALL
    a full history makes reliable writers wait and resend instead: a flood delays, it does
    not take anything away."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: The name the graph gives an endpoint whose node is not discovered yet.
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"

#: How often (wall time, s) the number of publishers of each input is read (~40 µs a
#: topic): a change has the new ones judged at once. Not a ``matched`` event callback:
#: destroying a subscription that has one while an EventsExecutor spins crashes the
#: process (InvalidHandle or SIGSEGV, rclpy#1644), which a lifecycle cleanup does.
GRAPH_POLL_PERIOD = 0.25

#: How often (wall time, s) every publisher is judged even when the count did not change
#: (one left and another came between two polls); the full query costs more (docs/performance.md).
GRAPH_CHECK_PERIOD = 2.0


# ------------------------------------------------------------------ key
def new_key() -> str:
    """A fresh run key, 64 hex digits (256 bits)."""
    return secrets.token_hex(32)


def load_key(key_file: str = "", environ=os.environ) -> tuple[bytes | None, str]:
    """(key, where it came from): ``key_file`` if given, else ``$REDLINK_RUN_KEY``, else
    (None, why). Raises ValueError with a sentence for a key that is not hex."""
    if key_file:
        text, where = pathlib.Path(key_file).read_text().strip(), f"key file {key_file}"
    elif environ.get(KEY_ENV, "").strip() == NO_KEY:
        return None, f"${KEY_ENV} = {NO_KEY}: samples are not authenticated"
    elif environ.get(KEY_ENV):
        text, where = environ[KEY_ENV].strip(), f"${KEY_ENV}"
    else:
        return None, f"no run key (neither provenance.key_file nor ${KEY_ENV}): samples are not authenticated"
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"the run key in {where} is not hexadecimal") from None
    if len(key) < 16:
        raise ValueError(f"the run key in {where} has {len(key)} bytes: at least 16 (32 hex digits) expected")
    return key, where


# -------------------------------------------------------------- tagging
def tag_text(prefix: str, keyed: bool) -> str:
    """The tag string a writer encodes: ``prefix`` and, with a key, a MAC placeholder that
    :func:`seal` overwrites (``"step:7 mac:0000…"``; ``"mac:0000…"`` for an empty prefix)."""
    if not keyed:
        return prefix
    return f"{prefix} mac:{PLACEHOLDER}" if prefix else f"mac:{PLACEHOLDER}"


def _mac(key: bytes, topic: bytes, buf, a: int) -> bytes:
    # Trailing zeros are left out: a message that crosses the wire is padded with zeros to
    # a multiple of 4 bytes, one delivered inside the process is not (either way the
    # decoders read the same values).
    tail = bytes(buf[a + MAC_HEX:]).rstrip(b"\0")
    return hmac.digest(key, b"".join((topic, buf[:a], tail)), "sha256")[:MAC_HEX // 2].hex().encode()


def tag_offset(topic: str) -> int:
    """:data:`TAG_OFFSET` of a topic given by any form of its name (``joint_states``,
    ``/joint_states``, ``/arm1/joint_states``): keyed by the last name token."""
    return TAG_OFFSET[topic.rsplit("/", 1)[-1]]


def seal(buf: bytes, key: bytes, topic: str, start: int | None = None, topic_bytes: bytes | None = None) -> bytes:
    """Write the MAC over the placeholder at the end of the tag of ``buf`` (a message
    encoded with :func:`tag_text`); returns the new bytes. ``topic``: the resolved name
    the MAC covers; ``start``/``topic_bytes``: its tag offset and encoded name, when the
    caller has them at hand (:class:`InputGuard` computes them once, not per message)."""
    if start is None:
        start = tag_offset(topic)
    (length,) = _U32.unpack_from(buf, start - 4)
    a = start + length - 1 - MAC_HEX
    return b"".join((buf[:a], _mac(key, topic_bytes or topic.encode(), buf, a), buf[a + MAC_HEX:]))


def verify(buf, key: bytes, topic: str, start: int | None = None, topic_bytes: bytes | None = None) -> str | None:
    """None when the tag of ``buf`` verifies under ``key`` for the resolved name ``topic``;
    else the reason (``"no MAC"``, ``"bad MAC"``, ``"malformed"``). Never raises."""
    if start is None:
        start = tag_offset(topic)
    try:
        if start == 12 and _U32.unpack_from(buf, 4)[0] < 1:
            return "no MAC"                         # a Float64MultiArray without dimensions
        (length,) = _U32.unpack_from(buf, start - 4)
        end = start + length - 1                    # the NUL
        a = end - MAC_HEX
        if length < MAC_HEX + len(_MARK) + 1 or end >= len(buf) or buf[a - 4:a] != _MARK:
            return "no MAC"
        mac = bytes(buf[a:end])
    except struct.error:
        return "malformed"
    return None if hmac.compare_digest(mac, _mac(key, topic_bytes or topic.encode(), buf, a)) else "bad MAC"


def strip_tag(text: str) -> str:
    """The tag without its MAC: ``"step:7 mac:…"`` -> ``"step:7"``."""
    i = text.rfind("mac:")
    return text if i < 0 else text[:i].rstrip()


def read_tag(buf, topic: str) -> str:
    """The tag string of ``buf`` (a message of ``topic`` in :data:`TAG_OFFSET`), with its
    MAC if any; "" when it cannot be read. Never raises."""
    start = tag_offset(topic)
    try:
        (length,) = _U32.unpack_from(buf, start - 4)
        return bytes(buf[start:start + length - 1]).decode("ascii") if length else ""
    except (struct.error, UnicodeDecodeError):
        return ""


def parse_modes(text: str) -> int:
    """m of a ``/joint_states`` tag ``"modes:<m>[ mac:…]"``: how many ``/joint_modes``
    messages the simulator had published when it published the state (0 when absent)."""
    if not text.startswith("modes:"):
        return 0
    digits = text[6:].split(" ", 1)[0]
    return int(digits) if digits.isdigit() else 0


def parse_step(text: str) -> int | None:
    """k of a tag ``"step:<k>[ mac:…]"``, or None."""
    if not text.startswith("step:"):
        return None
    digits = text[5:].split(" ", 1)[0]
    return int(digits) if digits.isdigit() else None


# -------------------------------------------------------------- writers
def plan_writers(cfg: dict) -> list[str]:
    """``topic=node`` for each control-path topic in the standard plan of ``cfg`` (a
    joint-space demand's setpoints come from the generator); topic and node names are
    relative, so the one plan serves an arm under any namespace."""
    from redlink import scenario as sc
    writers = dict(PLAN_WRITERS)
    if "sim.standing" in cfg and cfg["sim.standing"]:
        writers["cp_target"] = "path_server"     # a standing stack (redlink up): goals, not a path
    if "trajectory.kind" not in cfg:   # a node that does not know the path (the controller): either
        writers["joint_setpoint"] = "redundancy_resolver,trajectory_generator"
    elif sc.is_joint_space(cfg):
        writers["joint_setpoint"] = "trajectory_generator"
    return [f"{t}={n}" for t, n in writers.items()]


def parse_writers(entries: Iterable[str]) -> dict[str, set[str]]:
    """``["effort_command=computed_torque_controller", "/arm1/cp_target=/arm1/gen_a,gen_b"]``
    -> {topic: {node, ...}} as written (``a,b`` lists several; relative or absolute names,
    resolved by :class:`InputGuard`); raises ValueError naming the entry."""
    out: dict[str, set[str]] = {}
    for e in entries:
        topic, sep, nodes = e.partition("=")
        names = {n.strip() for n in nodes.split(",") if n.strip()}
        topic = topic.strip()
        if not sep or not topic or topic.strip("/") != topic.lstrip("/") or not names:
            raise ValueError(f"provenance.writers entry {e!r}: expected 'topic=node' or 'topic=node_a,node_b' "
                             f"(names relative to the node's namespace, or absolute)")
        out.setdefault(topic, set()).update(names)
    return out


def _full_name(name: str, namespace: str) -> str:
    return namespace.rstrip("/") + "/" + name


class InputGuard:
    """A node's view of the writers of its inputs: the key (sign and verify), and the
    graph watch that names unexpected publishers once each.

    ``topics``: the inputs this node subscribes to. Counters go to the node's
    ``count``; the intruders' identities to ``status_values["intruders"]``.
    """

    def __init__(self, node, topics: Iterable[str]):
        self.node = node
        cfg = node.cfg
        try:
            self.key, self.key_source = load_key(cfg.get("provenance.key_file", ""))
        except (OSError, ValueError) as err:
            from redlink.validation import ParameterError
            node._fail_start(ParameterError("provenance.key_file", cfg.get("provenance.key_file", ""),
                                            f"a readable file with the run key in hex ({err})"))
        try:
            writers = parse_writers(cfg.get("provenance.writers") or plan_writers(cfg))
        except ValueError as err:
            from redlink.validation import ParameterError
            node._fail_start(ParameterError("provenance.writers", cfg.get("provenance.writers"), str(err)))
        # Every name resolved once, here (namespace and remaps), never per message: the
        # graph is asked about, and the MACs cover, the names on the wire.
        self._resolved = {t: node.resolve_topic_name(t) for t in TAG_OFFSET}
        self._seal = {t: (TAG_OFFSET[t], self._resolved[t].encode()) for t in TAG_OFFSET}
        namespace = node.get_namespace()
        self._writers: dict[str, set[str]] = {}        # resolved topic -> full node names
        for topic, names in writers.items():
            full = {n if n.startswith("/") else _full_name(n, namespace) for n in names}
            self._writers.setdefault(self._resolve(topic), set()).update(full)
        self.topics: list[str] = []
        self.expected: dict[str, set[str]] = {}       # written name -> full names of its expected writers
        self.seen: set[bytes] = set()                 # endpoint GIDs already judged
        self._counts: dict[str, int] = {}             # written name -> publishers at the last judgement
        self._unjudged: set[str] = set()              # topics with a publisher whose node name is not known yet
        self._next_full_check = 0.0
        self.intruders: list[str] = []
        for t in topics:
            self.add_topic(t)
        node.status_values["authentication"] = ("HMAC-SHA256/64 with the run key from " + self.key_source
                                                if self.key else self.key_source)
        if self.key is None:
            node.get_logger().warning(self.key_source)
        if self.topics:
            from rclpy.clock import Clock, ClockType
            # Wall time: in lockstep the simulated clock runs much faster or slower.
            self.timer = node.create_timer(GRAPH_POLL_PERIOD, self.poll_graph,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _resolve(self, topic: str) -> str:
        name = self._resolved.get(topic)
        return name if name is not None else self.node.resolve_topic_name(topic)

    def resolved(self, topic: str) -> str:
        """The name on the wire of ``topic`` as the node writes it (``joint_states`` ->
        ``/arm1/joint_states`` under ``__ns:=/arm1``)."""
        return self._resolve(topic)

    def add_topic(self, topic: str) -> None:
        """Watch the publishers of one more input (``topic`` as the node writes it)."""
        if topic in self.expected:
            return
        self.topics.append(topic)
        self.expected[topic] = self._writers.get(self._resolve(topic)) or {
            _full_name(PLAN_WRITERS.get(topic, ""), self.node.get_namespace())}

    # ------------------------------------------------------------- key
    def tag(self, prefix: str) -> str:
        return tag_text(prefix, self.key is not None)

    def seal(self, buf: bytes, topic: str) -> bytes:
        """``buf`` with its MAC for ``topic`` (as the node writes it; the MAC covers the resolved name)."""
        if self.key is None:
            return buf
        start, name = self._seal[topic]
        return seal(buf, self.key, "", start, name)

    def accepts(self, buf, topic: str, what: str) -> bool:
        """True when ``buf`` may be acted on; else counts ``dropped_<what>``,
        ``dropped_<what>_unauthenticated`` and says it once in the log."""
        if self.key is None:
            return True
        start, name = self._seal[topic]
        why = verify(buf, self.key, "", start, name)
        if why is None:
            return True
        self.node.count(f"dropped_{what}")
        key = f"dropped_{what}_unauthenticated"
        if key not in self.node.counters:
            self.node.get_logger().warning(f"{self._resolve(topic)}: dropped a sample that does not carry this run's "
                                           f"MAC ({why}); "
                                           f"publishers: {self.describe_publishers(topic)}")
            self.check_graph()
        self.node.count(key)
        return False

    # ----------------------------------------------------------- graph
    def describe_publishers(self, topic: str) -> str:
        try:
            infos = self.node.get_publishers_info_by_topic(self._resolve(topic))
        except Exception:  # the node is going away
            return "unknown"
        return ", ".join(f"{_full_name(i.node_name, i.node_namespace)} (gid {bytes(i.endpoint_gid).hex()[:24]})"
                         for i in infos) or "none matched"

    def poll_graph(self) -> None:
        """The timer (every :data:`GRAPH_POLL_PERIOD` s): judge the publishers of an input
        whose number changed (or whose node names were not known yet), and all of them every
        :data:`GRAPH_CHECK_PERIOD` s."""
        now = time.monotonic()
        if now >= self._next_full_check:
            self._next_full_check = now + GRAPH_CHECK_PERIOD
            self.check_graph()
            return
        for topic in self.topics:
            try:
                count = self.node.count_publishers(self._resolve(topic))
            except Exception:  # the node is going away
                return
            if count != self._counts.get(topic) or topic in self._unjudged:
                self.check_graph(only=topic)

    def check_graph(self, only: str | None = None) -> None:
        """Report every publisher of our inputs that is not an expected writer, once per GID."""
        for topic in ([only] if only else self.topics):
            try:
                infos = self.node.get_publishers_info_by_topic(self._resolve(topic))
            except Exception:
                return
            self._counts[topic] = len(infos)
            self._unjudged.discard(topic)
            for info in infos:
                gid = bytes(info.endpoint_gid)
                if gid in self.seen:
                    continue
                if info.node_name == UNKNOWN_NODE:
                    self._unjudged.add(topic)   # its participant's node names not in yet: the next poll
                    continue
                self.seen.add(gid)
                full = _full_name(info.node_name, info.node_namespace)
                if full in self.expected[topic]:      # name and namespace: another arm's node is not ours
                    continue
                self._report(topic, full, gid)

    def _report(self, topic: str, full: str, gid: bytes) -> None:
        node = self.node
        key = "intruder_" + topic.strip("/").replace("/", "_")
        node.count(key)
        expected = ", ".join(sorted(self.expected[topic]))
        text = f"{self._resolve(topic)}: unexpected publisher {full} (gid {gid.hex()[:24]}), expected {expected}"
        self.intruders.append(text)
        node.status_values["intruders"] = "; ".join(self.intruders[-8:])
        node.get_logger().warning(text + (": samples without this run's MAC are dropped" if self.key else
                                          ": without a run key its samples cannot be told apart"))
        stamp = getattr(node, "diagnostics_stamp", lambda: node.get_clock().now().nanoseconds)()
        node.publish_diagnostics(stamp, "warn", text)
