"""``recorder``: record ROS topics to a rosbag2 directory with MCAP storage.

rosbag2 is not in the PyPI wheels, so redlink records with ``rosbags``: the bags are
plain rosbag2 (``metadata.yaml`` + one ``.mcap``) that ``ros2 bag`` and Foxglove read
where ROS is installed in full, and that :mod:`redlink.analysis.bag` reads with no ROS.

Run it as a process::

    python -m redlink_nodes.recorder --ros-args -p output:=runs/r1/bag \\
        -p "topics:=[/cartesian_target, /joint_states]"
    ros2 run redlink recorder --ros-args -p output:=...        # same thing

or compose :class:`Recorder` in-process on one executor with other nodes (a launcher)
and call :meth:`Recorder.close` when done.

Parameters
----------
output : string
    Bag directory to create (must not exist). Default ``redlink_<YYYYmmdd_HHMMSS>``.
topics : string[]
    Topics to record. Empty or unset: every topic discovered (hidden topics excluded),
    re-checked every ``discovery_period``. A listed topic is subscribed as soon as a
    publisher reveals its type.
exclude_topics : string[]
    Topics never recorded (only meaningful when ``topics`` is empty).
discovery_period : double
    Seconds between graph checks for new topics (default 0.5).
flush_period : double
    Seconds between flushes of the pending MCAP chunk to disk (default 1.0; 0 = only
    when closing). Bounds what a SIGKILL can lose; see ``read_bag(..., recover=True)``.
depth : integer
    History depth of every subscription (messages, default :data:`QOS_DEPTH`).

Recording details
-----------------
- Subscriptions use ``raw=True``: the serialized CDR bytes are stored as received,
  never re-serialized (``rclpy.serialization`` adds 4 bytes to messages with empty
  sequences, which rosbags then rejects).
- QoS: reliable, keep-last ``depth`` (10,000: ten seconds of a 1 kHz topic), volatile;
  if every publisher of a topic offers best-effort (resp. transient-local), the
  subscription follows (as rosbag2 does), otherwise it could never match (resp. would
  miss latched messages). The depth is what lets the recorder ride out a busy moment:
  DDS's own threads take every message into the reader's history and acknowledge it
  at once, and the Python thread that writes the bag may lag by up to ``depth``
  messages per topic before the oldest unread one is overwritten. (With 1000, a 300 s
  real-time run on a loaded machine kept only half of /joint_states.)
- Taking: the subscriptions belong to a helper node no executor spins; a timer takes
  everything waiting every ``TAKE_PERIOD`` s, each message with its info (the
  EventsExecutor cannot hand a message info to a callback: rclpy raises
  ``SystemError``), which also saves a dispatch per message.
- Offered QoS: ``offered_qos_profiles`` of every topic in ``metadata.yaml`` (rosbag2's
  Jazzy format, version 9: a list of ``{history, depth, reliability, durability, deadline,
  lifespan, liveliness, liveliness_lease_duration, avoid_ros_namespace_conventions}``, one
  per publisher known when the topic's channel was written) and, identical, in the MCAP
  channel's metadata, so that ``ros2 bag play`` and ``redlink play`` restore
  transient-local durability. A topic subscribed before any publisher exists (``types``:
  at once, so that nothing is missed) gets its MCAP channel at its first message, when
  its publisher is known. The two
  lists must stay equal: rosbags pairs metadata and channel by topic, type *and* QoS.
- Namespaces: topic names are resolved in the recorder's namespace with its remaps
  (``-r __ns:=/arm1``: ``joint_states`` is ``/arm1/joint_states``) and recorded under those
  names; the namespace goes into ``metadata.yaml`` (``custom_data``,
  ``redlink.recorder.namespace``), which ``redlink analyze`` reads.
- Message definitions: the installed ``.msg`` texts *with their comments* (the units
  of every redlink_msgs field travel inside every bag), concatenated as rosbag2 does;
  the RIHS01 hash is computed from that text (it equals the one rosidl generates).
  The rosbags typestore (``Stores.ROS2_JAZZY`` + redlink_msgs read from
  ``share/redlink_msgs/msg/*.msg``) is the fallback for types without a ``.msg`` file.

Losses
------
What the recorder still loses it counts, per topic, and writes into ``metadata.yaml``
(``custom_data``, key :data:`LOSSES_KEY`, a JSON object; rosbag2 metadata v9 has the
field, so ``ros2 bag info`` and rosbags read the file as before); ``redlink analyze``
shows it (:mod:`redlink.analysis.loaders`). Two sources, because DDS reports only one
kind of loss:

- *Sequence gaps*: every message's info carries its publication sequence number
  (1, 2, 3, ... per publisher). With one publisher on the topic, a jump from s to s + k
  means k − 1 messages are not in the bag, whoever dropped them: the reader's history
  overwriting an unread message (which DDS does silently) or the writer's history
  dropping one not yet acknowledged. The missing ranges are listed (the first
  :data:`MAX_RANGES`). On a transient-local subscription the numbers before the first
  message received count too (the history should have brought them).
- *DDS message-lost events* (rmw ``message_lost``, which rmw_fastrtps raises when a
  writer tells the reader that samples it has not received are gone): counted for
  every topic; the only count for a topic with several publishers, whose sequences
  interleave (message info in Jazzy does not say which publisher sent a message).

What is not seen by either: messages published after the last one received when the
publisher is gone before it could repair them (the launcher stops the recorder last for
that reason).

Timestamps
----------
Two choices exist for the bag (log) timestamp of a message:

1. *Receive time* (what rosbag2 does, **the default here**): when DDS received the
   message (its message info, wall clock), since it is taken up to ``TAKE_PERIOD``
   later. With ``use_sim_time:=true`` the node clock when it is taken, which follows
   ``/clock`` (the simulator is the time source), so the same scenario gives the same
   timestamps; messages received before the first ``/clock`` get timestamp 0.
2. *Header stamp*: ``header.stamp`` of messages that have one. It would need every
   message deserialized, fails for header-less types and lets publishers put the bag
   out of order; analysis code can read the stamps from the messages anyway.

Disk space
----------
Every ``SPACE_CHECK_PERIOD`` s the recorder compares the free space of the bag's file
system with what closing the bag needs (:data:`SPACE_MARGIN`, for the chunk held in memory,
the summary and ``metadata.yaml``) plus two seconds at the rate it has been writing. Below
that it stops recording and closes the bag while it still can, says so in one line
(``disk_full``), and the process exits with code 5: the bag is complete, with what it
recorded up to then, and reads with both readers. A write that fails all the same
(``ENOSPC`` from a disk filled by someone else faster than that) stops it too; the bag is
then cut, and ``read_bag(..., recover=True)`` / ``redlink analyze`` read what was written.
A bag that cannot be created at all (read-only, no permission) is one line and code 2.

Shutdown
--------
SIGINT or SIGTERM at any moment request a clean stop: pending messages are drained,
then the writer is closed (the chunk, summary, footer and ``metadata.yaml`` written),
so the bag is complete and readable. Further signals while closing are ignored (and
reported) instead of interrupting the writer. rclpy's own signal handlers are not
installed (``SignalHandlerOptions.NO``): the EventsExecutor installs asio handlers for
SIGINT/SIGTERM at construction, and those are replaced by ours after it is created.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import rclpy
from rclpy.event_handler import QoSSubscriptionEventType, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rcl_interfaces.msg import ParameterDescriptor

from redlink.validation import ParameterError
from redlink.analysis.bag import BagError, installed_typestore, message_definition
from redlink.analysis.loaders import RECORDER_LOSSES_KEY, RECORDER_NAMESPACE_KEY

from .ros_env import die_with_parent, ignore_stop_signals

#: Free space (bytes) the bag's file system must keep for the bag to close complete: the
#: pending MCAP chunk (up to 1 MiB in rosbags), the summary and metadata.yaml, with room.
SPACE_MARGIN = 4 * 2**20
#: Seconds between free-space checks.
SPACE_CHECK_PERIOD = 0.25
#: Exit code of the recorder process when it stopped for lack of disk space (the launcher
#: reports "the disk filled"; ``redlink run`` exits with 5).
EXIT_DISK_FULL = 5

#: Default history depth of the recorder's subscriptions: ten seconds of a 1 kHz topic.
QOS_DEPTH = 10_000
#: ``custom_data`` key of metadata.yaml with the losses (JSON, see the module docstring);
#: :mod:`redlink.analysis.loaders` reads it.
LOSSES_KEY = RECORDER_LOSSES_KEY
#: Missing sequence ranges listed per topic (the count is always complete).
MAX_RANGES = 20
#: Seconds between two takes of everything waiting (see Recorder._take_all): at 1 kHz
#: 20 messages a topic, far inside the history depth; 50 wake-ups a second.
TAKE_PERIOD = 0.02


def _never_called(_msg) -> None:   # the recording subscriptions are taken from, not spun
    raise AssertionError("recording subscription dispatched by an executor")


def recorder_qos(reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE,
                 durability: DurabilityPolicy = DurabilityPolicy.VOLATILE, depth: int = QOS_DEPTH) -> QoSProfile:
    """QoS of the recorder's subscriptions: keep-last ``depth``, reliable, volatile by default."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=reliability, durability=durability)


def import_message_type(msgtype: str) -> type:
    """Python class of a ROS message type name such as ``'sensor_msgs/msg/JointState'``."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        raise ValueError(f"message type {msgtype!r} is not of the form 'pkg/msg/Name'")
    pkg, kind, name = parts
    module = importlib.import_module(f"{pkg}.{kind}")
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f"{pkg}.{kind} has no message {name!r}") from None


def _is_hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/") if part)


def _type_hash_str(type_hash: Any) -> str:
    """'RIHS01_<hex>' from an rclpy TypeHash (empty when unknown)."""
    try:
        if type_hash.version != 1:
            return ""
        return "RIHS01_" + bytes(type_hash.value).hex()
    except Exception:
        return ""


def _to_rosbags_qos(profile: QoSProfile):
    """rclpy QoSProfile -> rosbags Qos for ``offered_qos_profiles`` in metadata.yaml."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def enum(cls, value):
        try:
            return cls[value.name]
        except (KeyError, AttributeError):
            return cls.UNKNOWN if hasattr(cls, "UNKNOWN") else cls.SYSTEM_DEFAULT

    def qtime(duration) -> QosTime:
        ns = int(duration.nanoseconds) if duration is not None else 0
        if ns < 0 or ns >= (2**31 - 1) * 10**9:   # infinite, as rosbag2 writes it
            return QosTime(2147483647, 4294967295)
        return QosTime(*divmod(ns, 10**9))

    return Qos(history=enum(QosHistory, profile.history), depth=int(profile.depth),
               reliability=enum(QosReliability, profile.reliability),
               durability=enum(QosDurability, profile.durability),
               deadline=qtime(profile.deadline), lifespan=qtime(profile.lifespan),
               liveliness=enum(QosLiveliness, profile.liveliness),
               liveliness_lease_duration=qtime(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


@dataclass
class _Topic:
    name: str
    msgtype: str
    connection: Any                               # None until the first message (or the close)
    subscription: Any
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    checked: bool = False
    transient_local: bool = False
    # Loss accounting (module docstring, "Losses")
    first_seq: int | None = None
    last_seq: int | None = None
    gap_count: int = 0
    gaps: list = field(default_factory=list)     # (first, last) missing sequence numbers
    restarts: int = 0                             # sequence went backwards (a new or another publisher)
    dds_lost: int = 0
    publishers: int = 0                           # most publishers seen at once
    write: Any = None                             # (data, info) -> None: the bag writer
    lost_event: Any = None                        # the subscription's message-lost handler
    definition: Any = None                        # the message definition (text, RIHS01)
    offered: Any = None                           # publishers' QoS seen before the channel was written

    def note_sequence(self, seq: int | None) -> None:
        """Account for a message with publication sequence number ``seq``."""
        if not seq:
            return                                   # the middleware did not say
        last = self.last_seq
        if last is None:
            self.first_seq = seq
        elif seq > last + 1:
            self.gap_count += seq - last - 1
            if len(self.gaps) < MAX_RANGES:
                self.gaps.append((last + 1, seq - 1))
        elif seq <= last:
            self.restarts += 1
        self.last_seq = seq

    def losses(self) -> dict:
        """This topic's entry of :data:`LOSSES_KEY`."""
        out = {"received": self.count, "dds_lost": self.dds_lost, "publishers": self.publishers}
        sequential = self.publishers <= 1 and not self.restarts
        if self.first_seq is not None and sequential:
            before = self.first_seq - 1 if self.transient_local else 0
            ranges = ([[1, before]] if before else []) + [list(g) for g in self.gaps]
            out.update(first_seq=self.first_seq, last_seq=self.last_seq, sequence_gaps=self.gap_count,
                       before_first=before, missing_ranges=ranges,
                       lost=self.gap_count + before, counted_by="sequence numbers")
            if self.gap_count > 0 and len(self.gaps) >= MAX_RANGES:
                out["missing_ranges_truncated"] = True
        else:
            why = (f"{self.publishers} publishers" if self.publishers > 1 else
                   "the sequence restarted" if self.restarts else "no sequence numbers")
            out.update(lost=self.dds_lost, counted_by=f"DDS message-lost events ({why})")
        return out


@dataclass
class RecordingSummary:
    """What a recording wrote (returned by :meth:`Recorder.close`)."""

    path: str
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)  # topic -> (type, count)
    dropped_after_close: int = 0
    lost: dict[str, int] = field(default_factory=dict)   # topic -> messages lost (see "Losses")

    @property
    def message_count(self) -> int:
        return sum(count for _type, count in self.topics.values())

    def __str__(self) -> str:
        lines = [f"recorder: {self.message_count} message(s) on {len(self.topics)} "
                 f"topic(s) written to {self.path}"]
        for topic, (msgtype, count) in sorted(self.topics.items()):
            lost = self.lost.get(topic)
            lines.append(f"  {topic:<32} {msgtype:<40} {count}" + (f"  (lost {lost})" if lost else ""))
        if self.dropped_after_close:
            lines.append(f"  ({self.dropped_after_close} message(s) arrived after closing "
                         f"and were not written)")
        return "\n".join(lines)


class Recorder(Node):
    """Node recording topics to a rosbag2 + MCAP directory (see the module docstring).

    Parameters
    ----------
    output : str, optional
        Overrides the ``output`` parameter.
    topics : iterable of str, optional
        Overrides the ``topics`` parameter (empty = every topic).
    node_name : str
        Node name (default ``recorder``).
    **node_kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``,
        ``parameter_overrides``, ...).

    The bag is created in the constructor. Call :meth:`close` exactly when recording
    should end (idempotent, thread-safe); messages arriving afterwards are counted as
    dropped. In-process users must close before destroying the node.
    """

    def __init__(self, *, output: str | None = None, topics: Iterable[str] | None = None,
                 node_name: str = "recorder", **node_kwargs: Any):
        overrides = list(node_kwargs.pop("parameter_overrides", []) or [])
        if output is not None:
            overrides.append(Parameter("output", Parameter.Type.STRING, str(output)))
        if topics is not None:
            overrides.append(Parameter("topics", Parameter.Type.STRING_ARRAY, list(topics)))
        super().__init__(node_name, parameter_overrides=overrides, **node_kwargs)

        self.declare_parameter(
            "output", "", ParameterDescriptor(
                description="bag directory to create (must not exist); "
                            "default redlink_<YYYYmmdd_HHMMSS>", read_only=True))
        self._declare_list("topics", "topics to record; empty or unset = every topic discovered")
        self._declare_list("exclude_topics", "topics never recorded (when recording every topic)")
        self.declare_parameter(
            "discovery_period", 0.5, ParameterDescriptor(
                description="seconds between graph checks for new topics (> 0)",
                read_only=True))
        self.declare_parameter(
            "flush_period", 1.0, ParameterDescriptor(
                description="seconds between flushes of the pending MCAP chunk "
                            "(0 = only at close)", read_only=True))
        self.declare_parameter(
            "depth", QOS_DEPTH, ParameterDescriptor(
                description="history depth of every subscription (messages, >= 1): how far the "
                            "writing thread may lag behind a topic before DDS overwrites a message",
                read_only=True))

        self._declare_list("types", "'topic=type' pairs (e.g. /joint_states=sensor_msgs/msg/JointState) "
                                    "subscribed at once, reliable and transient-local, without waiting for a "
                                    "publisher: nothing a pipeline publishes before the recorder discovers it is lost")
        from .base import RUN_STATUS, run_end
        self.declare_parameter(
            "finish_on", RUN_STATUS, ParameterDescriptor(
                description=f"name of a /diagnostics status (default {RUN_STATUS}, the simulator's): when it "
                            "reports 'finished', an error or an early stop, the recorder drains and stops by "
                            "itself; empty: only a signal stops it",
                read_only=True))
        self.declare_parameter(
            "realtime_priority", 0, ParameterDescriptor(
                description="SCHED_FIFO priority of the recorder's threads once recording (0: normal "
                            "scheduling); a real-time run sets it below its control path's",
                read_only=True))
        self.declare_parameter(
            "quiet_period", 0.3, ParameterDescriptor(
                description="after finish_on fired: stop once no message arrived for this long (s)",
                read_only=True))
        #: True once the status named by ``finish_on`` said the run is over.
        self.finish_requested = False
        self.finish_future = Future()   # completes with finish_requested: the main loop waits on it
        self.quiet_period = float(self.get_parameter("quiet_period").value)
        finish_on = self.get_parameter("finish_on").value
        if finish_on:
            from diagnostic_msgs.msg import DiagnosticArray

            def on_diagnostics(msg: DiagnosticArray) -> None:
                for st in msg.status:
                    if run_end(st, finish_on) is not None and not self.finish_requested:
                        self.get_logger().info(f"the run is over ({finish_on.split('/')[-1]}: {st.message}); closing the bag")
                        self.finish_requested = True
                        if not self.finish_future.done():
                            self.finish_future.set_result(True)
            self.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics,
                                     QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                                durability=DurabilityPolicy.TRANSIENT_LOCAL))

        out = self.get_parameter("output").value or time.strftime("redlink_%Y%m%d_%H%M%S")
        self.output = Path(out).expanduser().resolve()
        self._wanted = [self._resolve(t) for t in self._string_list("topics")]
        self._excluded = {self._resolve(t) for t in self._string_list("exclude_topics")}
        discovery_period = float(self.get_parameter("discovery_period").value)
        flush_period = float(self.get_parameter("flush_period").value)
        if discovery_period <= 0:
            raise ParameterError("discovery_period", discovery_period, "a number > 0 (s)")
        if flush_period < 0:
            raise ParameterError("flush_period", flush_period, "a number >= 0 (s; 0: only at close)")
        self.depth = self.get_parameter("depth").value
        realtime_priority = self.get_parameter("realtime_priority").value
        if not isinstance(realtime_priority, int) or isinstance(realtime_priority, bool) \
                or not 0 <= realtime_priority <= 98:
            raise ParameterError("realtime_priority", realtime_priority, "an integer in [0, 98] (0: normal)")
        if not isinstance(self.depth, int) or isinstance(self.depth, bool) or self.depth < 1:
            raise ParameterError("depth", self.depth, "an integer >= 1 (messages)")
        from .base import unknown_parameter
        problem = unknown_parameter(self, self._parameters, role=self.get_name())   # rclpy ignores a misspelt name
        if problem is not None:
            raise problem

        from rosbags.rosbag2 import StoragePlugin, Writer

        self.typestore = installed_typestore(("redlink_msgs",))
        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._warned: set[str] = set()
        self._dropped = 0
        self._lost: dict[str, int] = {}
        self._closed = False
        self._summary: RecordingSummary | None = None
        #: Why recording stopped early for lack of space (one line), else None.
        self.disk_full: str | None = None
        self._bytes = 0               # payload bytes handed to the writer
        self._bytes_checked = 0
        #: Owns the recording subscriptions; never added to an executor (see _take_all).
        self._taker = rclpy.create_node(f"_{self.get_name()}_taker", namespace=self.get_namespace(),
                                        context=self.context, use_global_arguments=False,
                                        start_parameter_services=False, enable_rosout=False)
        self._writer = Writer(self.output, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._writer.set_custom_data(RECORDER_NAMESPACE_KEY, self.get_namespace())

        what = ", ".join(self._wanted) if self._wanted else "every topic"
        self.get_logger().info(f"recording {what} to {self.output}")
        for pair in self._string_list("types"):
            topic, sep, msgtype = pair.partition("=")
            if not sep or not msgtype:
                raise ParameterError("types", pair, "entries 'topic=package/msg/Type'")
            self._subscribe(self._resolve(topic.strip()), msgtype.strip(), known=True)
        self._discover()
        self._discovery_timer = self.create_timer(discovery_period, self._discover)
        self._take_timer = self.create_timer(TAKE_PERIOD, self._take_all)
        self._flush_timer = (self.create_timer(flush_period, self.flush)
                             if flush_period > 0 else None)
        self._space_timer = self.create_timer(SPACE_CHECK_PERIOD, self._check_space)
        if realtime_priority:
            # Every thread made so far (the DDS ones too) and those made later.
            from .base import realtime_scheduling
            self.get_logger().info(f"real time: {realtime_scheduling(realtime_priority)}")

    def _declare_list(self, name: str, description: str) -> None:
        """A read-only string-array parameter, typed even when empty (``ros2 param dump``
        then writes ``[]``, which reloads; see :func:`redlink_nodes.base.declare_value`)."""
        from .base import declare_value
        given = self._parameter_overrides.get(name)
        value = [] if given is None else given.value
        if given is not None and (given.type_ == Parameter.Type.NOT_SET or value in ("null", "~")):
            value = []               # rcl reads a YAML [] as unset and a YAML null as "null"
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise ParameterError(name, value, "a list of strings")
        value = [str(v) for v in value]
        declare_value(self, name, value, ParameterDescriptor(description=description, read_only=True),
                      Parameter.Type.STRING_ARRAY)

    # ----------------------------------------------------------------- public API
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def recorded_topics(self) -> dict[str, str]:
        """Topics subscribed so far: topic -> type."""
        with self._lock:
            return {name: t.msgtype for name, t in self._topics.items()}

    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        with self._lock:
            return {name: t.count for name, t in self._topics.items()}

    def flush(self) -> None:
        """Write the pending MCAP chunk to disk (bounds what a SIGKILL loses)."""
        with self._lock:
            if self._closed:
                return
            storage = getattr(self._writer, "storage", None)
            chunk = getattr(storage, "chunk", None)
            # rosbags' McapWriter keeps up to 1 MiB in memory per chunk.
            try:
                if chunk is not None and hasattr(storage, "close_chunk") and chunk.bio.tell():
                    if chunk.msgs:
                        storage.close_chunk()
                    storage.bio.flush()
            except OSError as err:
                self._write_failed(err)

    def _check_space(self) -> None:
        """Stop and close the bag while the file system still has room for closing it."""
        if self._closed:
            return
        try:
            st = os.statvfs(self.output)
        except OSError:
            return
        free = st.f_bavail * st.f_frsize
        rate = (self._bytes - self._bytes_checked) / SPACE_CHECK_PERIOD
        self._bytes_checked = self._bytes
        if free < SPACE_MARGIN + 2.0 * rate:
            self._stop_for_space(f"{free / 2**20:.1f} MiB left, writing {rate / 2**20:.1f} MiB/s")

    def _stop_for_space(self, why: str, closed_ok: bool = True) -> None:
        """Stop recording for lack of space (once): close the bag if it still can be
        (``closed_ok``), say so in one line (:attr:`disk_full`), end the main loop."""
        with self._lock:
            if self.disk_full is not None:
                return
            stamp = time.strftime("%H:%M:%S")
            self.disk_full = (f"recorder: the disk of {self.output.parent} is (nearly) full ({why}): recording "
                              f"stopped at {stamp} and the bag "
                              + ("closed with what it holds" if closed_ok else
                                 "is cut (read it with redlink analyze, which recovers it)")
                              + "; free space there or record elsewhere (redlink run --bags DIR)")
            self.get_logger().error(self.disk_full)
            if closed_ok:
                self.close()
            else:
                self._closed = True
        self.finish_requested = True
        if not self.finish_future.done():
            self.finish_future.set_result(True)

    def _write_failed(self, err: OSError) -> None:
        """A write failed (ENOSPC, EIO, ...): stop writing; the file is cut at that point."""
        self._stop_for_space(f"{err.strerror or err}", closed_ok=False)

    def close(self) -> RecordingSummary:
        """Stop recording and close the bag (idempotent, thread-safe).

        Returns the :class:`RecordingSummary`. After this, the bag directory holds a
        complete ``metadata.yaml`` and ``.mcap``.
        """
        with self._lock:
            if self._summary is not None:
                return self._summary
            write_failed = self._closed and self.disk_full is not None
            self._take_all()   # what DDS already holds still goes into the bag
            self._closed = True
            for timer in (self._discovery_timer, self._flush_timer, self._take_timer, self._space_timer):
                if timer is not None:
                    timer.cancel()
            self._write_offered_qos()
            self._write_losses()
            try:
                if not write_failed:
                    self._writer.close()
            except OSError as err:    # the summary or metadata.yaml did not fit: the bag is cut
                self._stop_for_space(f"{err.strerror or err}", closed_ok=False)
            finally:
                self._summary = RecordingSummary(
                    path=str(self.output),
                    topics={n: (t.msgtype, t.count) for n, t in self._topics.items()},
                    dropped_after_close=self._dropped, lost=dict(self._lost))
            self.get_logger().info(
                f"closed {self.output}: {self._summary.message_count} message(s) on "
                f"{len(self._topics)} topic(s)")
            return self._summary

    def destroy_node(self) -> None:
        if not self._closed:
            self.close()
        self._taker.destroy_node()
        super().destroy_node()

    def _take_all(self) -> None:
        """Take every message waiting in every subscription's history and write it, with its
        publication sequence number; read the DDS message-lost counts (the take timer,
        every :data:`TAKE_PERIOD` s, and once more when closing).

        Taking in batches also saves the per-message dispatch of the executor. The
        message-lost status is read directly (the event handler is not in an executor):
        ``total_count`` is the topic's count so far.
        """
        for entry in list(self._topics.values()):
            sub = entry.subscription
            if sub is None:
                continue
            handle, cls, write = sub.handle, sub.msg_type, entry.write
            while True:
                try:
                    with handle:
                        got = handle.take_message(cls, True)
                except Exception as exc:   # the subscription is being destroyed
                    self._warn_once(entry.name + "#take", f"{entry.name}: cannot take messages: {exc}")
                    break
                if got is None:
                    break
                write(*got)            # an error writing the bag goes up, as from a callback
            h = entry.lost_event
            if h is not None:
                h._ready_to_take_data = True   # poll: no wait set marks it ready here
                status = h.take_data()
                if status is not None:
                    entry.dds_lost = int(status.total_count)

    def losses(self) -> dict[str, dict]:
        """Per topic: what was received and what was lost (module docstring, "Losses")."""
        with self._lock:
            self._count_publishers()
            return {name: t.losses() for name, t in sorted(self._topics.items())}

    def _count_publishers(self) -> None:
        for name, t in self._topics.items():
            try:
                count = self.count_publishers(name)
                t.publishers = max(t.publishers, count)
                if count and t.connection is None and t.offered is None:
                    # Once, for a topic still without a message: its channel may only be
                    # written at the close, when its publishers are gone (/joint_modes).
                    t.offered = [i.qos_profile for i in self.get_publishers_info_by_topic(name)]
            except Exception:   # the node is being torn down
                pass

    def _connect(self, t: _Topic, offered: list | None = None) -> None:
        """The topic's MCAP channel, with the QoS its publishers offer (``offered``: rclpy
        profiles; None: ask the graph now). Called with the lock held."""
        if offered is None:
            try:
                offered = [i.qos_profile for i in self.get_publishers_info_by_topic(t.name)]
            except Exception:   # the node is being torn down
                offered = []
            offered = offered or t.offered or []
        t.connection = self._writer.add_connection(
            t.name, t.msgtype, msgdef=t.definition.text, rihs01=t.definition.rihs01,
            offered_qos_profiles=[_to_rosbags_qos(q) for q in offered])

    def _write_offered_qos(self) -> None:
        """A topic that never had a message gets its channel now, with the QoS of its
        publishers (if any are left). metadata.yaml and the MCAP channel must list the *same* profiles:
        rosbags' reader pairs the two by topic, type and QoS, and a topic whose lists differ
        (a publisher that appeared after the channel was written) reads as empty. So each
        topic keeps the profiles it had when its channel was written, as rosbag2 does."""
        try:
            for t in self._topics.values():
                if t.connection is None:
                    self._connect(t)
        except Exception as exc:   # never let the QoS cost the bag
            self.get_logger().error(f"could not write the offered QoS into metadata.yaml: {exc}")

    def _write_losses(self) -> None:
        """The losses into metadata.yaml's ``custom_data`` (written when the writer closes)."""
        import json
        try:
            losses = self.losses()
            self._writer.set_custom_data(LOSSES_KEY, json.dumps(losses, sort_keys=True))
            self._lost = {k: v["lost"] for k, v in losses.items() if v["lost"]}
            if self._lost:
                self.get_logger().warning("lost " + ", ".join(f"{n} of {v['received'] + v['lost']} on {k}"
                                                              for k, v in losses.items() if (n := v["lost"])))
        except Exception as exc:   # never let the accounting cost the bag
            self.get_logger().error(f"could not write the losses into metadata.yaml: {exc}")

    # ----------------------------------------------------------------- internals
    def _string_list(self, name: str) -> list[str]:
        """Value of a string-array parameter; [] when unset (declared without default)."""
        try:
            value = self.get_parameter(name).value
        except Exception:  # ParameterUninitializedException: not given
            return []
        if value is None:
            return []
        if isinstance(value, str):
            value = [value]
        return [str(v).strip() for v in value if str(v).strip()]

    def _resolve(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception:
            return topic if topic.startswith("/") else "/" + topic

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _discover(self) -> None:
        if self._closed:
            return
        with self._lock:
            self._count_publishers()   # several publishers: sequence gaps cannot be counted
        wanted = set(self._wanted)
        if wanted and wanted.issubset(self._topics):
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._topics:
                continue
            if wanted:
                if topic not in wanted:
                    continue
            elif topic in self._excluded or _is_hidden(topic):
                continue
            if len(types) != 1:
                self._warn_once(topic, f"{topic} has several types {types}: recording {types[0]}")
            try:
                self._subscribe(topic, types[0])
            except Exception as exc:  # an unknown type must not stop the recording
                self._warn_once(topic, f"cannot record {topic} ({types[0]}): {exc}")

    def _publisher_qos(self, topic: str) -> tuple[list[QoSProfile], str]:
        infos = self.get_publishers_info_by_topic(topic)
        hashes = {h for h in (_type_hash_str(i.topic_type_hash) for i in infos) if h}
        return [i.qos_profile for i in infos], (hashes.pop() if len(hashes) == 1 else "")

    def _subscribe(self, topic: str, msgtype: str, known: bool = False) -> None:
        offered, wire_hash = self._publisher_qos(topic)
        if not offered and not known:
            self.get_logger().debug(f"{topic}: no publisher yet, subscribing later")
            # Only subscribers so far: wait for a publisher, whose QoS decides ours (a
            # transient-local publisher's history is only delivered to a transient-local reader).
            return
        msg_class = import_message_type(msgtype)
        try:
            definition = message_definition(msgtype, fallback_typestore=self.typestore)
        except BagError as exc:
            raise ImportError(str(exc)) from None
        if wire_hash and wire_hash != definition.rihs01:
            self._warn_once(topic + "#hash",
                            f"{topic}: publisher type hash {wire_hash} differs from the installed "
                            f"definition's {definition.rihs01}; recording the installed one")
        try:  # make the typestore able to decode it too (first-message sanity check)
            new = {k: v for k, v in definition.types.items() if k not in self.typestore.fielddefs}
            if new:
                self.typestore.register(new)
        except Exception:
            pass

        reliability = ReliabilityPolicy.RELIABLE
        durability = DurabilityPolicy.VOLATILE
        if offered and all(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered):
            reliability = ReliabilityPolicy.BEST_EFFORT
        if (offered and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)) or known:
            durability = DurabilityPolicy.TRANSIENT_LOCAL

        with self._lock:
            if self._closed or topic in self._topics:
                return
            entry = _Topic(topic, msgtype, None, None, definition=definition,
                           transient_local=durability == DurabilityPolicy.TRANSIENT_LOCAL)
            if offered:            # else at the first message, when its publisher is known
                self._connect(entry, offered)
            self._topics[topic] = entry

        # On the taker node, which no executor spins: _take_all takes its messages with
        # their info (the EventsExecutor cannot pass a message info to a callback).
        entry.subscription = self._taker.create_subscription(
            msg_class, topic, _never_called, recorder_qos(reliability, durability, self.depth),
            raw=True, event_callbacks=SubscriptionEventCallbacks(message_lost=lambda _info: None))
        entry.write = self._make_callback(entry)
        entry.lost_event = next((h for h in entry.subscription.event_handlers
                                 if h.event_type == QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST), None)
        self.get_logger().info(f"subscribed {topic} [{msgtype}]")

    def _make_callback(self, entry: _Topic) -> Callable[[bytes], None]:
        clock = self.get_clock()
        writer = self._writer
        lock = self._lock
        # Without sim time the node clock is the system clock: read it directly (rclpy's
        # Clock.now() builds a Time object, ~5 µs, for every message recorded).
        sim_time = self.get_parameter("use_sim_time").value
        now_ns = (lambda: clock.now().nanoseconds) if sim_time else time.time_ns

        note_sequence = entry.note_sequence

        def callback(data: bytes, info: dict) -> None:
            # Wall clock: when DDS received it (the take comes up to TAKE_PERIOD later).
            t_ns = (info.get("received_timestamp") or now_ns()) if not sim_time else now_ns()
            with lock:
                if self._closed:
                    self._dropped += 1
                    return
                try:
                    if entry.connection is None:
                        self._connect(entry)
                    writer.write(entry.connection, t_ns, data)
                except OSError as err:
                    self._write_failed(err)
                    return
                self._bytes += len(data)
                entry.count += 1
                note_sequence(info.get("publication_sequence_number"))
                if entry.first_ns is None:
                    entry.first_ns = t_ns
                entry.last_ns = t_ns
            if not entry.checked:
                entry.checked = True
                try:
                    self.typestore.deserialize_cdr(data, entry.msgtype)
                except Exception as exc:
                    self._warn_once(entry.name + "#cdr",
                                    f"{entry.name}: first message does not decode with the "
                                    f"recorded definition ({exc}); it is stored as received")

        return callback


class GracefulStop:
    """SIGINT/SIGTERM handlers that only *request* a stop (never raise).

    ``requested`` becomes True at the first signal; later signals are counted and
    reported, so a second Ctrl-C while a bag is being closed cannot corrupt it.
    Install *after* creating an EventsExecutor (it installs its own handlers).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_signal: Callable[[int], None] | None = None):
        self.requested = False
        self.count = 0
        self.last_signal: int | None = None
        self._on_signal = on_signal
        self._previous: dict[int, Any] = {}

    def install(self) -> "GracefulStop":
        """Install (or re-assert) the handlers; only main-thread callers may do this."""
        for sig in self.SIGNALS:
            previous = signal.signal(sig, self._handle)
            self._previous.setdefault(sig, previous)
        return self

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            try:
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
            except (TypeError, ValueError):
                pass
        self._previous.clear()

    def _handle(self, signum: int, _frame: Any) -> None:
        self.count += 1
        self.last_signal = signum
        first = not self.requested
        self.requested = True
        name = signal.Signals(signum).name
        if first:
            sys.stderr.write(f"recorder: {name} received, closing the bag\n")
        else:
            sys.stderr.write(f"recorder: {name} received again, still closing the bag "
                             f"(ignored so that the bag stays complete)\n")
        if self._on_signal is not None:
            self._on_signal(signum)


def drain(executor: Any, recorder: Recorder, idle: float = 0.05, timeout: float = 2.0) -> None:
    """Spin until no message arrived for ``idle`` s (at most ``timeout`` s).

    Takes what DDS already delivered (e.g. messages a publisher saw acknowledged just
    before the stop) so that the bag holds them.
    """
    deadline = time.monotonic() + timeout
    last_total, quiet_since = -1, time.monotonic()
    while time.monotonic() < deadline:
        try:
            executor.spin_once(timeout_sec=idle / 2)
        except (KeyboardInterrupt, ExternalShutdownException):
            return
        total = sum(recorder.message_counts().values())
        now = time.monotonic()
        if total != last_total:
            last_total, quiet_since = total, now
        elif now - quiet_since >= idle:
            return


def main(args: list[str] | None = None) -> int:
    """Entry point of ``python -m redlink_nodes.recorder`` / ``ros2 run redlink recorder``."""
    from rclpy.experimental import EventsExecutor

    from .base import init_ros
    failed = init_ros(args, "recorder")
    if failed is not None:
        return failed
    executor = EventsExecutor()
    stop = GracefulStop().install()   # after the EventsExecutor: replaces its handlers
    die_with_parent(signal.SIGTERM)   # a killed launcher: SIGTERM, and the bag is closed as usual
    recorder = None
    status = 0
    try:
        recorder = Recorder()
        executor.add_node(recorder)
        # Events run in C++ (one Python call per 0.1 s, not per message); the timeout lets
        # the loop see a signal.
        while not stop.requested and rclpy.ok() and not recorder.finish_requested:
            executor.spin_until_future_complete(recorder.finish_future, timeout_sec=0.1)
        if recorder.disk_full is not None:
            status = EXIT_DISK_FULL
            try:
                sys.stderr.write(recorder.disk_full + "\n")
            except OSError:   # stderr is a log file on the disk that filled: the ROS log has it
                pass
        elif rclpy.ok():
            if recorder.finish_requested and not stop.requested:
                drain(executor, recorder, idle=recorder.quiet_period, timeout=15.0)
            else:
                # Stopped from outside (Ctrl-C, or every process of a run signalled at once when
                # its launcher was killed): the nodes publish their last status as they stop, a
                # moment after the messages stop coming; a 50 ms quiet spell closed the bag
                # before the simulator's "stopped at step ..." on a clean clone's suite.
                drain(executor, recorder, idle=0.5, timeout=3.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, ParameterException) as exc:   # a bad parameter: one line, exit 2
        sys.stderr.write(f"recorder: invalid parameter: {' '.join(str(exc).split())}\n")
        status = 2
    except OSError as exc:    # the bag cannot be created: read-only, no permission, no space
        where = exc.filename or (recorder.output if recorder is not None else "the output directory")
        sys.stderr.write(f"recorder: cannot write the bag {where}: {exc.strerror or exc}; choose a writable "
                         f"directory with space (parameter output)\n")
        status = 2
    except Exception as exc:  # e.g. the output directory exists already
        sys.stderr.write(f"recorder: {exc}\n")
        status = 1
    finally:
        if recorder is not None:
            summary = recorder.close()
            try:
                print(summary, flush=True)
            except OSError:   # stdout is a log file on the disk that filled
                pass
            executor.remove_node(recorder)
            recorder.destroy_node()
        executor.shutdown()
        stop.install()   # the executor's teardown may have reset SIGINT/SIGTERM to default
        rclpy.try_shutdown()
        ignore_stop_signals()   # the bag is closed: a signal now must not kill the exit (-2)
    return status


if __name__ == "__main__":
    sys.exit(main())
