"""``redlink view BAG``: serve a recorded run to Foxglove the way the live view serves a stack.

    redlink view BAG [--rate HZ] [--port P] [--host H] [--speed S] [--start T] [--loop]
                     [--scenario NAME|YAML] [--set K=V ...]

No ROS runs: the bag's messages are read as stored (CDR, :func:`redlink_nodes.player.read_raw`),
put in the order of their header stamps (the run's simulated time) and fed to the same
:class:`~redlink_nodes.foxglove_view.View` as the live node's subscriptions, at the display
rate, ``--speed`` times the run's own pace. The arm comes from the bag's ``scenario.yaml``
(or ``--scenario``); a namespaced bag (``redlink run --namespace arm1``) is read under its
namespace.

Playback starts when the first client subscribes to the scene (a client that connects later gets the
frame at the play head). Playback control: the server advertises the bag's time range (``playback_time_range``,
which implies Foxglove's ``PlaybackControl`` capability), so Foxglove's play/pause button,
speed and seek bar drive it (:meth:`BagPlayer.on_playback_control_request`); each answer is
a ``PlaybackState``. ``--start T`` starts at T s of simulated time, as a seek would.
At the end it pauses (status ``Ended``), or starts over with ``--loop``.
"""

from __future__ import annotations

import bisect
import math
import struct
import sys
import threading
import time
from pathlib import Path

from .foxglove_view import TOPICS, FoxgloveOutput, View, check_arguments, mechanism_from_arguments

_STAMP = struct.Struct("<iI")     # std_msgs/Header.stamp right after the 4-byte CDR encapsulation


class BagPlayer:
    """The bag's messages on a simulated-time line, and a play head moved by wall time.

    Thread-safe: Foxglove's playback requests arrive on the SDK's thread, the frames are
    published from the main loop."""

    def __init__(self, messages: list[tuple[int, str, bytes]], view: View, speed: float = 1.0):
        self.messages = messages                      # (stamp ns, topic, raw), in stamp order
        self.stamps = [m[0] for m in messages]
        self.view = view
        self.start_ns, self.end_ns = messages[0][0], messages[-1][0]
        self.speed = speed
        self.playing = False                          # until the first client subscribes
        self.head = self.start_ns                     # simulated time shown (ns)
        self.next = 0                                 # first message not yet fed
        self.latest: dict[str, bytes] = {}
        self.lock = threading.Lock()
        self.seeked = False
        self.started = False

    # -- the play head
    def seek(self, t_ns: int) -> None:
        """Show the run at ``t_ns`` (clamped to the bag): the view's histories are rebuilt from
        the start, so the trail and the path are what they were at that time."""
        with self.lock:
            t_ns = min(max(int(t_ns), self.start_ns), self.end_ns)
            self.view.reset()
            self.latest.clear()
            self.next = 0
            self.head = t_ns
            self.seeked = True
            self._feed_to(t_ns)

    def _feed_to(self, t_ns: int) -> None:
        stop = bisect.bisect_right(self.stamps, t_ns)
        for _, topic, raw in self.messages[self.next:stop]:
            if topic == "cp_target":
                self.view.on_target(raw)
            elif topic == "joint_modes":
                self.view.on_modes(raw)
            else:
                self.latest[topic] = raw
        self.next = stop

    def advance(self, wall_s: float) -> bool:
        """Move the head by ``wall_s`` s of wall time at the speed, publish a frame; False at the end."""
        with self.lock:
            if self.playing:
                self.head = min(self.head + int(wall_s * self.speed * 1e9), self.end_ns)
            self._feed_to(self.head)
            self.view.frame(self.latest)
            return self.head < self.end_ns

    def on_subscribe(self, topic: str) -> None:
        """A client subscribed to ``topic``: the first subscription of the scene starts the
        playback; every subscription gets the frame at the head again."""
        with self.lock:
            if not self.started and topic == "/redlink/scene":
                self.started = self.playing = True
            self.view.last_stamp = -1        # the next tick publishes the frame at the head again

    # -- Foxglove's playback controls (foxglove.websocket.ServerListener)
    def state(self, request_id: str | None = None):
        from foxglove.websocket import PlaybackState, PlaybackStatus
        status = (PlaybackStatus.Ended if self.head >= self.end_ns else
                  PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused)
        did_seek, self.seeked = self.seeked, False
        return PlaybackState(status=status, current_time=self.head, playback_speed=self.speed, did_seek=did_seek,
                             request_id=request_id)

    def on_playback_control_request(self, request):
        from foxglove.websocket import PlaybackCommand
        if request.seek_time is not None:
            self.seek(request.seek_time)
        with self.lock:
            if request.playback_speed and request.playback_speed > 0:
                self.speed = float(request.playback_speed)
            self.playing = request.playback_command == PlaybackCommand.Play
            if self.playing and self.head >= self.end_ns:    # play at the end: from the start
                self.head, self.next = self.start_ns, 0
                self.view.reset()
                self.latest.clear()
            return self.state(request.request_id)


class _Decoded:
    """A message decoded with the bag's own schema (mcap_ros2), read as the view reads the
    project's records: ``stamp_ns`` from the header, a field the bag's older layout lacks
    as NaN."""

    __slots__ = ("_msg", "stamp_ns")

    def __init__(self, msg):
        self._msg = msg
        self.stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)

    def __getattr__(self, name):
        return getattr(self._msg, name, math.nan)


def bag_decoders(bag: str | Path) -> dict:
    """{topic (without namespace): raw CDR -> message} from the schemas stored in the bag, so
    that a bag recorded before a field was added still plays (the project's generated
    decoders follow today's .msg files)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from .foxglove_view import TYPES
    from redlink.analysis.bag import _bag_files
    _meta, files = _bag_files(Path(bag), need_metadata=False)
    schemas = {}
    for f in files:
        with open(f, "rb") as fh:
            summary = make_reader(fh).get_summary()
        if summary is not None:
            schemas.update({sc.name: sc for sc in summary.schemas.values()})
    factory = DecoderFactory()
    out = {}
    for topic, msgtype in TYPES.items():
        if msgtype in schemas:
            decode = factory.decoder_for("cdr", schemas[msgtype])
            out[topic] = lambda raw, d=decode: _Decoded(d(raw))
    return out


def load_messages(bag: str | Path) -> tuple[list[tuple[int, str, bytes]], str]:
    """The view's topics of a bag as (stamp ns, topic without namespace, raw CDR), in stamp
    order, and the bag's namespace."""
    from redlink.analysis.loaders import bag_namespace
    from .player import read_raw
    namespace = bag_namespace(bag)
    prefix = "" if namespace in ("", "/") else namespace.rstrip("/")
    wanted = {f"{prefix}/{t}": t for t in TOPICS}
    out = []
    for m in read_raw(bag, topics=list(wanted)):
        try:
            sec, nsec = _STAMP.unpack_from(m.data, 4)
        except struct.error:
            continue
        out.append((sec * 1_000_000_000 + nsec, wanted[m.topic], m.data))
    out.sort(key=lambda m: m[0])           # stable: a step's messages keep the recorder's order
    return out, namespace


def run_bag(args) -> int:
    from redlink.analysis.bag import BagError
    from redlink.validation import ParameterError

    code = check_arguments(args)
    if code:
        return code
    if not (math.isfinite(args.speed) and 0.01 <= args.speed <= 100):
        print(f"redlink view: invalid parameter: --speed = {args.speed!r} is not allowed: expected a factor of the "
              f"run's pace in [0.01, 100]", file=sys.stderr)
        return 2
    bag = Path(args.bag)
    try:
        messages, namespace = load_messages(bag)
    except (BagError, OSError, ValueError) as err:
        print(f"redlink view: invalid parameter: BAG = {str(bag)!r} is not allowed: expected a recorded bag ({err})",
              file=sys.stderr)
        return 2
    if not any(topic == "joint_states" for _, topic, _ in messages):
        print(f"redlink view: invalid parameter: BAG = {str(bag)!r} is not allowed: expected a bag with "
              f"joint_states (it has none under {namespace})", file=sys.stderr)
        return 2
    try:
        if not args.scenario and (bag / "scenario.yaml").is_file():
            args.scenario = str(bag / "scenario.yaml")
        mechanism = mechanism_from_arguments(args)
    except ParameterError as err:
        print(f"redlink view: invalid parameter: {err}", file=sys.stderr)
        return 2
    if mechanism is None:
        print(f"redlink view: invalid parameter: --scenario = None is not allowed: expected the bag's arm (the bag "
              f"{bag} has no scenario.yaml: name its scenario)", file=sys.stderr)
        return 2

    from foxglove.websocket import ServerListener
    holder: dict = {}

    class Listener(ServerListener):       # the SDK calls it on its own thread
        def on_subscribe(self, client, channel) -> None:
            player = holder.get("player")
            if player is not None:
                player.on_subscribe(channel.topic)

        def on_playback_control_request(self, request):
            player = holder.get("player")
            return player.on_playback_control_request(request) if player else None

    start_ns, end_ns = messages[0][0], messages[-1][0]
    if args.start is not None and not (math.isfinite(args.start) and start_ns <= args.start * 1e9 <= end_ns):
        print(f"redlink view: invalid parameter: --start = {args.start!r} is not allowed: expected a time in "
              f"[{start_ns * 1e-9:g}, {end_ns * 1e-9:g}] s (the bag's simulated time)", file=sys.stderr)
        return 2
    try:
        output = FoxgloveOutput(host=args.host, port=args.port, name=f"redlink {bag.name}",
                                playback_time_range=(start_ns, end_ns), server_listener=Listener())
    except Exception as err:
        print(f"redlink view: invalid parameter: --port = {args.port} (--host {args.host}) is not allowed: "
              f"the server could not start: {err}", file=sys.stderr)
        return 2
    view = View(mechanism, output, decoders=bag_decoders(bag))
    player = BagPlayer(messages, view, speed=args.speed)
    holder["player"] = player
    if args.start is not None:
        player.seek(int(args.start * 1e9))
    print(f"redlink view: serving {bag} ({len(messages)} messages, {start_ns * 1e-9:g} to {end_ns * 1e-9:g} s) "
          f"on ws://{args.host}:{output.port} at {args.rate:g} Hz, speed {args.speed:g}", file=sys.stderr, flush=True)
    print(f"port {output.port}", flush=True)

    import signal
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.append(s))
    period = 1.0 / args.rate
    last = time.monotonic()
    try:
        while not stop:
            time.sleep(max(0.0, last + period - time.monotonic()))
            now = time.monotonic()
            more = player.advance(now - last)
            last = now
            if not more and player.playing and player.started:
                if args.loop:
                    player.seek(start_ns)
                else:
                    with player.lock:
                        player.playing = False
                    output.server.broadcast_playback_state(player.state())
        print(f"redlink view: stopped after {view.frames} frames", file=sys.stderr)
        return 0
    finally:
        output.stop()
