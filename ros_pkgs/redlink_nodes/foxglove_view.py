"""``redlink view``: watch the arm in Foxglove, live from a running stack (or from a bag).

    redlink view [--domain-id N] [--namespace NS] [--rate HZ] [--port P] [--host H]
                 [--scenario NAME|YAML] [--set K=V ...]
    ros2 run redlink foxglove_view --domain-id N      # the same, as an executable

An rclpy node on the stack's domain that serves what it sees on the Foxglove WebSocket
protocol with the Foxglove SDK (``foxglove-sdk``): open Foxglove, connect to
``ws://localhost:8765`` and load ``docs/foxglove/redlink-layout.json``.

Where the arm comes from: the running simulator's own parameters (``mechanism.*`` of
``<NS>/manipulator_sim``, asked through its parameter services, as ``redlink param dump``
does), or ``--scenario`` (then nothing is asked). The forward kinematics is the core's
(:mod:`redlink.mechanisms`), as everywhere in the project.

What it subscribes to (raw CDR, best effort: the publishers never wait for it): 
``joint_states``, ``resolver_state``, ``controller_state`` (keep-last 1), ``cp_target``
(keep-last 200: the path, and the target of each step) and ``joint_modes`` (reliable,
transient-local: a change is never missed). No callback runs per message: the queued
messages are taken once per display frame (``--rate``, 30 Hz), see :class:`Poller`. The end
effector is the forward kinematics of ``joint_states`` (``/ee_pose`` is not needed).

Channels (docs/interfaces.md, "Foxglove view", lists every field):

- ``/redlink/scene`` ``foxglove.SceneUpdate``: entity ``arm`` (links as one line strip per
  leg, a sphere per joint coloured by its mode: healthy, locked, limp; the base; the end
  effector with its posture as an arrow; a closed chain's pin P), ``target``, ``trail``
  (the end effector's last positions), ``target_trail``, ``path`` (the CP targets seen).
- ``/redlink/tf`` ``foxglove.FrameTransforms``: ``world`` -> ``<link>`` per link (origin
  at the link's first joint, x along the link) and ``world`` -> ``end_effector``.
- JSON plot channels: ``/redlink/joints``, ``/redlink/resolver``, ``/redlink/tracking``,
  ``/redlink/torques``.

Message log times are the stack's simulated time (the messages' stamps), and the server
broadcasts that time (``Capability.Time``), so Foxglove's timeline is the run's time.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from redlink.validation import ParameterError

#: Display rate (Hz) and its allowed range.
DEFAULT_RATE = 30.0
RATE_RANGE = (0.5, 200.0)
DEFAULT_PORT = 8765
#: Points kept in the end effector's and the target's trails, and in the CP path.
TRAIL_POINTS = 300
PATH_POINTS = 2000
#: m: a CP target closer than this to the last kept path point is not kept.
PATH_SPACING = 1e-4
#: Targets kept by stamp to pair the end effector with the target of its own step.
TARGETS_BY_STAMP = 4096

# Colours (r, g, b, a) of the drawing.
LINK_COLOR = (0.20, 0.45, 0.85, 1.0)
JOINT_COLORS = {0: (0.85, 0.85, 0.85, 1.0),   # healthy
                1: (0.90, 0.15, 0.15, 1.0),   # locked
                2: (1.00, 0.60, 0.00, 1.0)}   # limp
MODE_NAMES = {0: "healthy", 1: "locked", 2: "limp"}
BASE_COLOR = (0.3, 0.3, 0.3, 1.0)
EE_COLOR = (0.1, 0.7, 0.2, 1.0)
PIN_COLOR = (0.6, 0.2, 0.8, 1.0)
TARGET_COLOR = (0.95, 0.2, 0.6, 1.0)
TRAIL_COLOR = (0.1, 0.7, 0.2, 0.8)
TARGET_TRAIL_COLOR = (0.95, 0.2, 0.6, 0.6)
PATH_COLOR = (0.5, 0.5, 0.5, 0.7)

TOPICS = ("joint_states", "cp_target", "resolver_state", "controller_state", "joint_modes")
TYPES = {"joint_states": "sensor_msgs/msg/JointState",
         "cp_target": "redlink_msgs/msg/CartesianTarget", "resolver_state": "redlink_msgs/msg/ResolverState",
         "controller_state": "redlink_msgs/msg/ControllerState", "joint_modes": "redlink_msgs/msg/JointModes"}


# --------------------------------------------------------------------------- geometry (no ROS, no SDK)

@dataclass
class ArmGeometry:
    """Where every part of the arm is at one configuration, in the base plane (m, rad).

    ``legs``: one polyline per leg, from its base outward (a serial arm has one, ending
    at the end effector; a closed chain two, each ending at the pin P). ``links``: (name,
    x, y, angle) per link, the link's first joint and its absolute angle. ``joints``:
    the actuated joints' positions, in the order of ``q``. ``ee``: (x, y, φ); φ is NaN
    for a closed chain (no posture). ``pin``: P of a closed chain, else None.
    """

    legs: list[np.ndarray]
    links: list[tuple[str, float, float, float]]
    joints: np.ndarray
    ee: tuple[float, float, float]
    pin: tuple[float, float] | None = None


def _links_of(points: np.ndarray, names: list[str]) -> list[tuple[str, float, float, float]]:
    d = np.diff(points, axis=0)
    return [(name, float(p[0]), float(p[1]), float(math.atan2(v[1], v[0])))
            for name, p, v in zip(names, points[:-1], d)]


def arm_geometry(mechanism, q) -> ArmGeometry:
    """The drawing of ``mechanism`` at joint angles ``q`` (rad), from the core's forward
    kinematics (``joint_positions``; raises the core's ClosureError where a closed chain
    cannot close)."""
    q = np.asarray(q, dtype=float)
    points = mechanism.joint_positions(q)
    if hasattr(mechanism, "k_a"):        # a closed chain: [leg a..., P, leg b reversed...]
        ka, kb = mechanism.k_a, mechanism.k_b
        leg_a = points[: ka + 2]                       # base_a .. A, P
        leg_b = points[ka + 1:][::-1]                  # base_b .. B, P
        names_a = [f"a{i}" for i in range(ka)] + ["a_distal"]
        names_b = [f"b{i}" for i in range(kb)] + ["b_distal"]
        joints = np.vstack((leg_a[:ka], leg_b[:kb]))
        px, py = (float(v) for v in points[ka + 1])
        return ArmGeometry([leg_a, leg_b], _links_of(leg_a, names_a) + _links_of(leg_b, names_b), joints,
                           (px, py, math.nan), (px, py))
    n = len(q)
    x, y = (float(v) for v in points[-1])
    return ArmGeometry([points], _links_of(points, [f"link{i}" for i in range(n)]), points[:n],
                       (x, y, float(np.sum(q))))


@dataclass
class ViewState:
    """What the viewer knows of the stack: the latest decoded messages and the histories."""

    joints: object = None           # the latest JointState record
    ee_pose: object = None
    resolver: object = None
    controller: object = None
    modes: list[int] = field(default_factory=list)
    mode_reason: str = ""
    mode_changes: list = field(default_factory=list)   # (stamp ns, modes, reason) not yet reached
    targets: dict[int, tuple[float, float, float, bool]] = field(default_factory=dict)   # stamp ns -> x, y, φ, φ given
    path: list[tuple[float, float]] = field(default_factory=list)
    trail: deque = field(default_factory=lambda: deque(maxlen=TRAIL_POINTS))
    target_trail: deque = field(default_factory=lambda: deque(maxlen=TRAIL_POINTS))

    def add_target(self, stamp_ns: int, x: float, y: float, phi: float, phi_given: bool) -> None:
        self.targets[stamp_ns] = (x, y, phi, phi_given)
        if len(self.targets) > TARGETS_BY_STAMP:
            for old in sorted(self.targets)[: len(self.targets) - TARGETS_BY_STAMP]:
                del self.targets[old]
        if not self.path or math.hypot(x - self.path[-1][0], y - self.path[-1][1]) >= PATH_SPACING:
            self.path.append((x, y))
            if len(self.path) > PATH_POINTS:
                del self.path[::2]        # halve the resolution, keep the whole path


# --------------------------------------------------------------------------- Foxglove messages

class FoxgloveOutput:
    """The channels of the view on a Foxglove SDK WebSocket server, and the messages on them."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, name: str = "redlink",
                 playback_time_range: tuple[int, int] | None = None, server_listener=None):
        import foxglove
        import foxglove.schemas
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
        from foxglove.websocket import Capability

        self.fg = foxglove
        self.scene = SceneUpdateChannel("/redlink/scene")
        self.tf = FrameTransformsChannel("/redlink/tf")
        self.joints = foxglove.Channel("/redlink/joints", schema=_JOINTS_SCHEMA)
        self.resolver = foxglove.Channel("/redlink/resolver", schema=_RESOLVER_SCHEMA)
        self.tracking = foxglove.Channel("/redlink/tracking", schema=_TRACKING_SCHEMA)
        self.torques = foxglove.Channel("/redlink/torques", schema=_TORQUES_SCHEMA)
        kwargs = {}
        if playback_time_range is not None:
            kwargs["playback_time_range"] = playback_time_range
        self.server = foxglove.start_server(name=name, host=host, port=port, capabilities=[Capability.Time],
                                            server_listener=server_listener, **kwargs)

    @property
    def port(self) -> int:
        return self.server.port

    def stop(self) -> None:
        self.server.stop()

    # -- building blocks (foxglove.schemas)
    def _color(self, rgba):
        return self.fg.schemas.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])

    def _point(self, x, y):
        return self.fg.schemas.Point3(x=float(x), y=float(y), z=0.0)

    def _quat(self, angle):
        """The rotation by ``angle`` (rad) about z."""
        return self.fg.schemas.Quaternion(x=0.0, y=0.0, z=math.sin(angle / 2), w=math.cos(angle / 2))

    def _pose(self, x, y, angle=0.0):
        s = self.fg.schemas
        return s.Pose(position=s.Vector3(x=float(x), y=float(y), z=0.0), orientation=self._quat(angle))

    def _sphere(self, x, y, d, rgba):
        s = self.fg.schemas
        return s.SpherePrimitive(pose=self._pose(x, y), size=s.Vector3(x=d, y=d, z=d), color=self._color(rgba))

    def _strip(self, points, thickness, rgba):
        s = self.fg.schemas
        return s.LinePrimitive(type=s.LinePrimitiveLineType.LineStrip, pose=self._pose(0.0, 0.0),
                               thickness=thickness, scale_invariant=False,
                               points=[self._point(x, y) for x, y in points], color=self._color(rgba))

    def publish(self, geometry: ArmGeometry, state: ViewState, t_ns: int, scale: float) -> None:
        """One display frame at simulated time ``t_ns``: the scene and the frames; ``scale``
        the arm's total link length (m), to which the drawing's sizes are proportional."""
        s = self.fg.schemas
        ts = s.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)
        thick, joint_d = 0.035 * scale, 0.06 * scale     # link width and joint diameter (m)
        modes = state.modes or [0] * len(geometry.joints)
        arm = s.SceneEntity(
            timestamp=ts, frame_id="world", id="arm",
            lines=[self._strip(leg, thick, LINK_COLOR) for leg in geometry.legs],
            spheres=[self._sphere(x, y, joint_d, JOINT_COLORS.get(m, JOINT_COLORS[0]))
                     for (x, y), m in zip(geometry.joints, modes)]
                    + ([self._sphere(*geometry.pin, joint_d, PIN_COLOR)] if geometry.pin else []),
            cubes=[s.CubePrimitive(pose=self._pose(leg[0][0], leg[0][1]),
                                   size=s.Vector3(x=2 * joint_d, y=2 * joint_d, z=joint_d), color=self._color(BASE_COLOR))
                   for leg in geometry.legs],
            arrows=[] if math.isnan(geometry.ee[2]) else [s.ArrowPrimitive(
                pose=self._pose(geometry.ee[0], geometry.ee[1], geometry.ee[2]), shaft_length=2.5 * joint_d,
                shaft_diameter=0.3 * joint_d, head_length=joint_d, head_diameter=0.7 * joint_d,
                color=self._color(EE_COLOR))],
            metadata=[s.KeyValuePair(key="modes", value=",".join(MODE_NAMES.get(m, str(m)) for m in modes))]
                     + ([s.KeyValuePair(key="mode_change", value=state.mode_reason)] if state.mode_reason else []))
        entities = [arm]
        target = state.targets.get(t_ns)
        if target is not None:
            entities.append(s.SceneEntity(
                timestamp=ts, frame_id="world", id="target",
                spheres=[self._sphere(target[0], target[1], 0.6 * joint_d, TARGET_COLOR)],
                arrows=[s.ArrowPrimitive(pose=self._pose(target[0], target[1], target[2]), shaft_length=2 * joint_d,
                                         shaft_diameter=0.2 * joint_d, head_length=0.8 * joint_d,
                                         head_diameter=0.5 * joint_d, color=self._color(TARGET_COLOR))]
                if target[3] else []))
        for name, points, rgba, width in (("trail", state.trail, TRAIL_COLOR, 0.3 * thick),
                                          ("target_trail", state.target_trail, TARGET_TRAIL_COLOR, 0.3 * thick),
                                          ("path", state.path, PATH_COLOR, 0.2 * thick)):
            if len(points) >= 2:
                entities.append(s.SceneEntity(timestamp=ts, frame_id="world", id=name,
                                              lines=[self._strip(list(points), width, rgba)]))
        self.scene.log(s.SceneUpdate(entities=entities), log_time=t_ns)

        transforms = [s.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=name,
                                       translation=s.Vector3(x=x, y=y, z=0.0),
                                       rotation=self._quat(angle))
                      for name, x, y, angle in geometry.links]
        ee_angle = 0.0 if math.isnan(geometry.ee[2]) else geometry.ee[2]
        transforms.append(s.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id="end_effector",
                                           translation=s.Vector3(x=geometry.ee[0], y=geometry.ee[1], z=0.0),
                                           rotation=self._quat(ee_angle)))
        self.tf.log(s.FrameTransforms(transforms=transforms), log_time=t_ns)
        self.server.broadcast_time(t_ns)

    def publish_plots(self, state: ViewState, t_ns: int, geometry: ArmGeometry) -> None:
        t = t_ns * 1e-9
        js = state.joints
        self.joints.log({"t": t, "stamp_ns": t_ns, "position": _floats(js.position),
                         "velocity": _floats(js.velocity), "effort": _floats(js.effort),
                         "modes": list(state.modes) or [0] * len(js.position)}, log_time=t_ns)
        target = state.targets.get(t_ns)
        if target is not None:
            err = math.hypot(geometry.ee[0] - target[0], geometry.ee[1] - target[1])
            posture = (_wrap(geometry.ee[2] - target[2]) if target[3] and not math.isnan(geometry.ee[2])
                       else None)
            self.tracking.log({"t": t, "stamp_ns": t_ns, "position_error": err, "posture_error": posture,
                               "ee": list(geometry.ee[:2]), "target": list(target[:2])}, log_time=t_ns)
        r = state.resolver
        if r is not None:
            rt = int(r.stamp_ns)
            self.resolver.log({"t": rt * 1e-9, "stamp_ns": rt, "objective": r.objective,
                               "objective_value": _num(r.objective_value), "w": _num(r.w), "w_p": _num(r.w_p),
                               "tau": _num(r.tau), "condition_number": _num(r.condition_number),
                               "null_space_velocity": _num(r.null_space_velocity), "iterations": int(r.iterations),
                               "solve_time": _num(r.solve_time), "status": int(r.status),
                               "status_text": r.status_text, "index": int(r.index)}, log_time=rt)
        c = state.controller
        if c is not None:
            ct = int(c.stamp_ns)
            self.torques.log({"t": ct * 1e-9, "stamp_ns": ct, "torque": _floats(c.output),
                              "saturated": [bool(v) for v in c.saturated], "joint_error": _floats(c.error),
                              "joint_error_max": float(np.max(np.abs(c.error))) if len(c.error) else 0.0},
                             log_time=ct)


def _num(v) -> float | None:
    """JSON has no NaN/inf: None (null) instead, which Foxglove's plots skip."""
    v = float(v)
    return v if math.isfinite(v) else None


def _floats(values) -> list:
    return [_num(v) for v in values]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _schema(title: str, props: dict) -> dict:
    return {"title": title, "type": "object", "properties": props}


_NUM = {"type": ["number", "null"]}
_ARR = {"type": "array", "items": _NUM}
_JOINTS_SCHEMA = _schema("redlink.Joints", {"t": _NUM, "stamp_ns": {"type": "integer"}, "position": _ARR,
                                            "velocity": _ARR, "effort": _ARR,
                                            "modes": {"type": "array", "items": {"type": "integer"}}})
_RESOLVER_SCHEMA = _schema("redlink.Resolver", {k: _NUM for k in (
    "t", "objective_value", "w", "w_p", "tau", "condition_number", "null_space_velocity", "solve_time")}
    | {"objective": {"type": "string"}, "status": {"type": "integer"}, "status_text": {"type": "string"},
       "iterations": {"type": "integer"}, "index": {"type": "integer"}, "stamp_ns": {"type": "integer"}})
_TRACKING_SCHEMA = _schema("redlink.Tracking", {"t": _NUM, "stamp_ns": {"type": "integer"},
                                                "position_error": _NUM, "posture_error": _NUM,
                                                "ee": _ARR, "target": _ARR})
_TORQUES_SCHEMA = _schema("redlink.Torques", {"t": _NUM, "stamp_ns": {"type": "integer"}, "torque": _ARR,
                                              "saturated": {"type": "array", "items": {"type": "boolean"}},
                                              "joint_error": _ARR, "joint_error_max": _NUM})


# --------------------------------------------------------------------------- the view: state -> frames

class View:
    """Turns decoded messages into display frames (shared by the live node and the bag player)."""

    def __init__(self, mechanism, output: FoxgloveOutput, decoders: dict | None = None):
        """``decoders``: {topic: raw CDR -> message} (default: the project's generated ones,
        :func:`redlink.messages.decoder`; a bag brings its own schemas)."""
        from redlink import messages
        self.mechanism = mechanism
        self.out = output
        self.state = ViewState()
        self.decode = {topic: messages.decoder(msgtype) for topic, msgtype in TYPES.items()}
        self.decode.update(decoders or {})
        # Drawing sizes scale with the arm: its total link length (m).
        lengths = getattr(mechanism, "link_lengths", None)
        self.scale = float(np.sum(mechanism.lengths if lengths is None else lengths))
        self.frames = 0
        self.last_stamp = -1

    def reset(self) -> None:
        """Forget everything seen (a bag's seek rebuilds the histories from the start)."""
        self.state = ViewState()
        self.last_stamp = -1

    def on_target(self, raw: bytes) -> None:
        t = self.decode["cp_target"](raw)
        if t is not None:
            self.state.add_target(int(t.stamp_ns), float(t.x), float(t.y), float(t.phi), bool(t.phi_specified))

    def on_modes(self, raw: bytes) -> None:
        """A mode change holds from its own step on: kept until a frame reaches that step (the
        message comes before the step's /joint_states, and may be taken a frame earlier)."""
        m = self.decode["joint_modes"](raw)
        if m is not None:
            self.state.mode_changes.append((int(m.stamp_ns), [int(v) for v in m.modes], m.reason))
            self.state.mode_changes.sort(key=lambda c: c[0])

    def _apply_modes(self, t_ns: int) -> None:
        st = self.state
        while st.mode_changes and st.mode_changes[0][0] <= t_ns:
            _, st.modes, st.mode_reason = st.mode_changes.pop(0)

    def frame(self, latest: dict[str, bytes]) -> bool:
        """Publish one frame from the latest raw message per topic; False when there is no
        new joint state since the last frame."""
        raw = latest.get("joint_states")
        if raw is None:
            return False
        js = self.decode["joint_states"](raw)
        if js is None:
            return False
        t_ns = int(js.stamp_ns)
        if t_ns == self.last_stamp:
            return False
        self.last_stamp = t_ns
        st = self.state
        st.joints = js
        self._apply_modes(t_ns)
        for topic, attr in (("resolver_state", "resolver"), ("controller_state", "controller")):
            if latest.get(topic) is not None:
                setattr(st, attr, self.decode[topic](latest[topic]))
        try:
            geometry = arm_geometry(self.mechanism, js.position)
        except ValueError:       # a closed chain that cannot close at these angles: skip the frame
            return False
        st.trail.append(geometry.ee[:2])
        target = st.targets.get(t_ns)
        if target is not None:
            st.target_trail.append(target[:2])
        self.out.publish(geometry, st, t_ns, self.scale)
        self.out.publish_plots(st, t_ns, geometry)
        self.frames += 1
        return True


# --------------------------------------------------------------------------- the arm of a running stack

def mechanism_from_parameters(params: dict):
    """The mechanism of a flat parameter dict (only ``mechanism.*`` is used)."""
    from redlink.config import validate
    from redlink.scenario import build_mechanism
    return build_mechanism(validate({k: v for k, v in params.items() if k.startswith("mechanism.")}, strict=False))


def ask_mechanism(node, executor, namespace: str, timeout: float):
    """The running simulator's mechanism (its parameters, as ``redlink param dump``)."""
    from redlink.config import flatten
    from .param_dump import dump
    target = (namespace.rstrip("/") + "/manipulator_sim") if namespace not in ("", "/") else "/manipulator_sim"
    tree = dump(node, executor, target, timeout)
    return mechanism_from_parameters(flatten(next(iter(tree.values()))["ros__parameters"]))


def mechanism_from_arguments(args):
    """The arm named on the command line (``--scenario`` and ``--set``, or ``--set`` alone on
    the defaults), or None: then it is asked from the running simulator. Raises
    ParameterError for a bad value."""
    from redlink.config import load_scenario, validate
    from redlink.scenario import build_mechanism
    from .cli import _overrides
    overrides = _overrides(args.set)   # a bad pair: its one line, exit 2
    if args.scenario:
        return build_mechanism(load_scenario(args.scenario, overrides))
    if overrides:
        return build_mechanism(validate(overrides))
    return None


def add_arguments(p) -> None:
    p.add_argument("--domain-id", type=int, default=None, help="the stack's ROS_DOMAIN_ID (default $ROS_DOMAIN_ID)")
    p.add_argument("--namespace", default=None, metavar="NS", help="the arm's namespace (redlink run --namespace)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE, help=f"display rate (Hz, default {DEFAULT_RATE:g}; "
                   f"{RATE_RANGE[0]:g} to {RATE_RANGE[1]:g})")
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT}; "
                   "0: any free port, printed)")
    p.add_argument("--scenario", default=None, help="the arm from this scenario (name or YAML) instead of asking "
                   "the running simulator")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="with --scenario: override a parameter")
    p.add_argument("--param-timeout", type=float, default=60.0, metavar="S",
                   help="s to wait for the simulator's parameter services")


def _bad(name, value, allowed) -> int:
    print(f"redlink view: invalid parameter: {name} = {value!r} is not allowed: expected {allowed}", file=sys.stderr)
    return 2


def check_arguments(args) -> int:
    """0 when the common arguments are valid; else the one-line message and 2."""
    if not (math.isfinite(args.rate) and RATE_RANGE[0] <= args.rate <= RATE_RANGE[1]):
        return _bad("--rate", args.rate, f"a display rate in [{RATE_RANGE[0]:g}, {RATE_RANGE[1]:g}] Hz")
    if not 0 <= args.port <= 65535:
        return _bad("--port", args.port, "a TCP port in 0 … 65535 (0: any free port)")
    return 0


def run_live(args) -> int:
    """The live view (see the module docstring); runs until SIGINT/SIGTERM (exit 0)."""
    import os
    import signal

    from .ros_env import join_stack

    code = check_arguments(args)
    if code:
        return code
    try:
        mechanism = mechanism_from_arguments(args)
        namespace = join_stack(args.domain_id, args.namespace, "redlink_view_")
    except (ValueError, ParameterError) as err:
        print(f"redlink view: invalid parameter: {err}", file=sys.stderr)
        return 2
    domain = os.environ["ROS_DOMAIN_ID"]

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    rclpy.init(args=None)
    node = Node("foxglove_view", namespace=namespace, start_parameter_services=False)
    # The subscriptions live on a second node that no executor spins: their messages wait in
    # Fast DDS's own history (keep-last) and are taken once per frame, so a message costs
    # this process nothing until then (no callback per message).
    poll_node = Node("_foxglove_view_subscriptions", namespace=namespace, start_parameter_services=False)
    executor = EventsExecutor()
    executor.add_node(node)
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.append(s))
    output = None
    try:
        if mechanism is None:
            try:
                mechanism = ask_mechanism(node, executor, node.get_namespace(), args.param_timeout)
            except RuntimeError as err:
                print(f"redlink view: {err} (or give --scenario)", file=sys.stderr)
                return 4
        try:
            output = FoxgloveOutput(host=args.host, port=args.port, name=f"redlink {node.get_namespace()}")
        except Exception as err:    # the SDK raises its own error types (port in use, bad address)
            print(f"redlink view: invalid parameter: --port = {args.port} (--host {args.host}) is not allowed: "
                  f"the server could not start: {err}", file=sys.stderr)
            return 2
        view = View(mechanism, output)
        poller = Poller(poll_node)
        latest: dict[str, bytes] = {}

        def tick():
            for topic, raws in poller.take().items():
                if topic == "cp_target":
                    for raw in raws:
                        view.on_target(raw)
                elif topic == "joint_modes":
                    for raw in raws:
                        view.on_modes(raw)
                else:
                    latest[topic] = raws[-1]
            view.frame(latest)
        node.create_timer(1.0 / args.rate, tick)
        print(f"redlink view: serving {node.get_namespace()} of ROS_DOMAIN_ID {domain} on "
              f"ws://{args.host}:{output.port} at {args.rate:g} Hz", file=sys.stderr, flush=True)
        print(f"port {output.port}", flush=True)
        while not stop:
            executor.spin_once(timeout_sec=0.05)
        print(f"redlink view: stopped after {view.frames} frames", file=sys.stderr)
        return 0
    finally:
        if output is not None:
            output.stop()
        executor.shutdown()
        poll_node.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()


class Poller:
    """The view's subscriptions, read by taking their queued messages once per frame (raw CDR).

    QoS: ``joint_states``, ``resolver_state``, ``controller_state`` best effort, volatile,
    keep-last 1 (only the newest matters); ``cp_target`` best effort, keep-last 200 (the
    path and the target of each step; the generator runs ahead of the clock);
    ``joint_modes`` reliable, transient-local, keep-last 10 (a change is never missed). No
    publisher waits for a best-effort reader."""

    DEPTHS = {"joint_states": 1, "resolver_state": 1, "controller_state": 1, "cp_target": 200}

    def __init__(self, node):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        types = _message_classes()
        self.subs = {}
        for topic, depth in self.DEPTHS.items():
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
            self.subs[topic] = node.create_subscription(types[topic], topic, lambda _m: None, qos, raw=True)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.subs["joint_modes"] = node.create_subscription(types["joint_modes"], "joint_modes", lambda _m: None,
                                                            latched, raw=True)

    def take(self) -> dict[str, list[bytes]]:
        """Every queued message per topic, oldest first (topics with none left out)."""
        out: dict[str, list[bytes]] = {}
        for topic, sub in self.subs.items():
            with sub.handle:
                while True:
                    taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    out.setdefault(topic, []).append(taken[0])
        return out


def _message_classes() -> dict:
    from redlink_msgs.msg import CartesianTarget, ControllerState, JointModes, ResolverState
    from sensor_msgs.msg import JointState
    return {"joint_states": JointState, "cp_target": CartesianTarget,
            "resolver_state": ResolverState, "controller_state": ControllerState, "joint_modes": JointModes}


def main(argv: list[str] | None = None) -> int:
    """``ros2 run redlink foxglove_view`` / ``redlink view`` (ROS arguments after --ros-args are ignored)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_sets: list[str] = []
    if "--ros-args" in argv:     # `ros2 run redlink foxglove_view --ros-args -p K:=V`: -p K:=V is --set K=V
        ros = argv[argv.index("--ros-args") + 1:]
        argv = argv[: argv.index("--ros-args")]
        ros_sets = [ros[i + 1].replace(":=", "=", 1) for i, a in enumerate(ros[:-1]) if a == "-p"]
    parser = argparse.ArgumentParser(prog="redlink view", description=__doc__.splitlines()[0])
    parser.add_argument("bag", nargs="?", default=None, help="a recorded bag to serve instead of a live stack")
    add_arguments(parser)
    bag = parser.add_argument_group("with BAG")
    bag.add_argument("--speed", type=float, default=1.0, help="playback speed, a factor of the run's pace "
                     "(default 1; 0.01 to 100)")
    bag.add_argument("--start", type=float, default=None, metavar="T", help="start at T s of simulated time")
    bag.add_argument("--loop", action="store_true", help="start over at the end instead of pausing")
    args = parser.parse_args(argv)
    args.set = (args.set or []) + ros_sets
    if args.bag:
        from .foxglove_bag import run_bag
        return run_bag(args)
    return run_live(args)


if __name__ == "__main__":
    sys.exit(main())
