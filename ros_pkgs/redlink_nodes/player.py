"""``player``: replay a recorded run onto live topics (``redlink play BAG``).

Publishes the serialized bytes stored in the bag as they are (``Publisher.publish``
accepts ``bytes`` and sends them with ``publish_raw``: no deserialization, no
re-serialization, the subscribers get exactly what was recorded), paced by the bag
timestamps at the original rate or scaled (``--rate``; 0 = as fast as possible).

Clock: the recorded ``/clock`` messages are replayed with the rest when the bag has
them (they carry the simulated time of the run, so nodes with ``use_sim_time`` follow
the replay); a bag without ``/clock`` gets one ``rosgraph_msgs/Clock`` per replayed
message carrying its bag timestamp (as ``ros2 bag play --clock`` does). ``--no-clock``
publishes no clock at all.

QoS of each publisher: what the recorded publishers offered (``offered_qos_profiles`` in
the bag's metadata, :func:`offered_qos`), as ``ros2 bag play`` restores it: reliable when
every recorded publisher was, transient-local when every one was (a late subscriber of
``/joint_modes`` or a pipeline topic still gets the history), keep-last with the deepest
recorded depth (history and depth do not travel in DDS discovery, so a recorder usually
sees ``unknown``/0: then 1000, the pipeline's depth). A topic the bag has no QoS for (an older bag, a cut one) gets reliable,
transient-local, keep-last 1000 (the pipeline QoS of the redlink nodes), which matches
every kind of subscriber. ``--wait-for-subscribers``
waits until the player's writers have seen the subscribers; a subscriber can see a
writer a moment later, and a volatile one then misses what was published before, so
subscribe transient-local (as the redlink nodes do) to receive a replay from its start.

    python -m redlink_nodes.player BAG [--rate 2.0] [--topics /cp_target /ee_pose]
        [--loop] [--no-clock] [--wait-for-subscribers N] [--wait-timeout S]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from redlink.analysis.bag import BagError

CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


@dataclass
class RawMessage:
    topic: str
    msgtype: str
    t_ns: int
    data: bytes


def read_raw(path: str | Path, topics=None) -> list[RawMessage]:
    """Every message of a bag as stored (CDR bytes), in time order. A bag that did not
    close cleanly is read up to its cut (as :func:`redlink.analysis.bag.read_bag`)."""
    path = Path(path)
    wanted = None if not topics else {t if t.startswith("/") else "/" + t for t in topics}
    if not path.exists():
        raise BagError(f"bag {path}: no such file or directory")
    out: list[RawMessage] = []
    if path.is_dir() and (path / "metadata.yaml").is_file():
        from rosbags.highlevel import AnyReader, AnyReaderError
        try:
            with AnyReader([path]) as reader:
                conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
                for conn, t_ns, raw in reader.messages(connections=conns):
                    out.append(RawMessage(conn.topic, conn.msgtype, int(t_ns), bytes(raw)))
            return out
        except AnyReaderError as exc:
            raise BagError(f"bag {path}: {exc}") from None
    from redlink.analysis.bag import _bag_files, _scan_mcap   # tolerant reader of a cut file
    _meta, files = _bag_files(path, need_metadata=False)
    for f in files:
        scan = _scan_mcap(f)
        for cid, t_ns, data in scan.messages:
            ch = scan.channels.get(cid)
            schema = scan.schemas.get(ch.schema_id) if ch is not None else None
            if ch is None or schema is None or (wanted is not None and ch.topic not in wanted):
                continue
            out.append(RawMessage(ch.topic, schema.name, int(t_ns), bytes(data)))
    out.sort(key=lambda m: m.t_ns)
    return out


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def offered_qos(path: str | Path) -> dict[str, list]:
    """{topic: [rosbags Qos, ...]}: the ``offered_qos_profiles`` of a bag's metadata.yaml
    (empty lists where the recorder saw no publisher; {} for a bag without metadata)."""
    path = Path(path)
    if not (path.is_dir() and (path / "metadata.yaml").is_file()):
        return {}
    from rosbags.highlevel import AnyReader, AnyReaderError
    try:
        with AnyReader([path]) as reader:
            out: dict[str, list] = {}
            for c in reader.connections:
                out.setdefault(c.topic, []).extend(getattr(c.ext, "offered_qos_profiles", None) or [])
            return out
    except AnyReaderError:
        return {}


def replay_qos(profiles):
    """The QoS to replay a topic with, from what its recorded publishers offered (rosbags
    Qos objects; see the module docstring); the pipeline QoS when there are none."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if not profiles:
        return _qos()
    reliable = all(q.reliability.name == "RELIABLE" for q in profiles)
    latched = all(q.durability.name == "TRANSIENT_LOCAL" for q in profiles)
    depth = max([int(q.depth) for q in profiles if q.history.name == "KEEP_LAST"] or [0])
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth if depth > 0 else 1000,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _make_player_node(messages: list[RawMessage], clock: bool, qos: dict | None = None, **node_kwargs):
    from rclpy.node import Node

    from .recorder import import_message_type

    node = Node("redlink_player", **node_kwargs)
    pubs = {}
    skipped = {}
    for m in messages:
        if m.topic in pubs or m.topic in skipped:
            continue
        try:
            pubs[m.topic] = node.create_publisher(import_message_type(m.msgtype), m.topic,
                                                  replay_qos((qos or {}).get(m.topic)))
        except (ImportError, ValueError, AttributeError) as exc:
            skipped[m.topic] = f"{m.msgtype}: {exc}"
    clock_pub = None
    synth_clock = clock and "/clock" not in pubs
    if synth_clock:
        from rosgraph_msgs.msg import Clock
        clock_pub = node.create_publisher(Clock, "/clock", _qos())
    return node, pubs, clock_pub, skipped


def play(bag: str | Path, *, rate: float = 1.0, topics=None, loop: bool = False, clock: bool = True,
         wait_for_subscribers: int = 0, wait_timeout: float = 10.0, log=print, context=None) -> dict:
    """Replay ``bag``; returns counts per topic. rclpy must be initialised (``context``)."""
    from rclpy.duration import Duration

    messages = read_raw(bag, topics)
    if not clock:
        messages = [m for m in messages if m.topic != "/clock"]
    if not messages:
        raise BagError(f"bag {bag}: no messages" + (f" on {', '.join(topics)}" if topics else ""))
    kwargs = {"context": context} if context is not None else {}
    node, pubs, clock_pub, skipped = _make_player_node(messages, clock, offered_qos(bag), **kwargs)
    for topic, why in skipped.items():
        log(f"player: not replaying {topic} (message type not importable: {why})")
    messages = [m for m in messages if m.topic in pubs]
    counts = {t: 0 for t in pubs}
    try:
        if wait_for_subscribers > 0:
            deadline = time.monotonic() + wait_timeout
            while any(p.get_subscription_count() < wait_for_subscribers for p in pubs.values()):
                if time.monotonic() > deadline:
                    lacking = [t for t, p in pubs.items() if p.get_subscription_count() < wait_for_subscribers]
                    log(f"player: {', '.join(lacking)} still without {wait_for_subscribers} subscriber(s) after "
                        f"{wait_timeout:g} s; playing anyway")
                    break
                time.sleep(0.01)
        from rosgraph_msgs.msg import Clock
        from builtin_interfaces.msg import Time
        span = (messages[-1].t_ns - messages[0].t_ns) * 1e-9
        log(f"player: {len(messages)} message(s) on {len(pubs)} topic(s), {span:.3g} s of bag time"
            + (f" at rate {rate:g}" if rate > 0 else " as fast as possible"))
        while True:
            t0_bag = messages[0].t_ns
            t0 = time.monotonic()
            for m in messages:
                if rate > 0:
                    due = t0 + (m.t_ns - t0_bag) * 1e-9 / rate
                    delay = due - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                if clock_pub is not None:
                    clock_pub.publish(Clock(clock=Time(sec=m.t_ns // 1_000_000_000, nanosec=m.t_ns % 1_000_000_000)))
                pubs[m.topic].publish(m.data)
                counts[m.topic] += 1
            if not loop:
                break
        for p in pubs.values():
            p.wait_for_all_acked(Duration(seconds=5.0))
    finally:
        node.destroy_node()
    return counts


def main(argv=None) -> int:
    """Entry point of ``python -m redlink_nodes.player`` / ``redlink play``."""
    import rclpy
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="redlink play", description="replay a recorded bag onto live topics")
    parser.add_argument("bag")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1; 0 = as fast as possible)")
    parser.add_argument("--topics", nargs="+", help="replay only these topics")
    parser.add_argument("--loop", action="store_true", help="start again at the end (Ctrl-C stops)")
    parser.add_argument("--no-clock", action="store_true", help="publish no /clock")
    parser.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                        help="wait until every replayed topic has N subscribers (at most --wait-timeout s)")
    parser.add_argument("--wait-timeout", type=float, default=10.0)
    args = parser.parse_args(remove_ros_args(["player", *argv])[1:])
    if args.rate < 0:
        print("redlink play: --rate must be >= 0", file=sys.stderr)
        return 2
    rclpy.init(args=["player", *argv])
    status = 0
    try:
        counts = play(args.bag, rate=args.rate, topics=args.topics, loop=args.loop, clock=not args.no_clock,
                      wait_for_subscribers=args.wait_for_subscribers, wait_timeout=args.wait_timeout,
                      log=lambda s: print(s, flush=True))
        print("player: done: " + ", ".join(f"{t} {c}" for t, c in sorted(counts.items())), flush=True)
    except BagError as err:
        print(f"redlink play: {err}", file=sys.stderr)
        status = 2
    except KeyboardInterrupt:
        pass
    finally:
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
