"""redlink_nodes.wire: the struct-based CDR codec against rclpy's and rosbags' own.

For every type and n in (2, 4, 10, 100), random values (empty and non-ASCII strings and
names, NaN / ±inf / -0.0 among the floats, edge stamps):

* **Byte for byte.** ``wire.encode_*`` equals rosbags' serializer exactly, and equals
  ``rclpy.serialization.serialize_message`` of the message built by ``conversions`` at
  every byte that is not alignment padding (rclpy leaves padding, and the extra trailing
  bytes it appends after some empty float64 sequences, uninitialised; the padding
  positions come from an independent walk of the message's fields, and wire's padding
  must be zero).
* **Every field.** ``deserialize_message`` of wire's bytes equals the conversions
  message field by field (floats bit for bit); wire's decoders give back the inputs
  from rclpy's bytes (trailing garbage included) and from rosbags' bytes.
* **Malformed input.** Every truncation, a wrong encapsulation, too many trailing bytes,
  a wrong n, missing string terminators, invalid UTF-8, bool bytes > 1, huge counts,
  0 or 2 trajectory points → None; random garbage and byte flips never raise.

No node runs here. ``test_speed_report`` prints µs per message (never asserted); run
this file as a script for a longer measurement.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import sys
import timeit
import zlib
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import PoseStamped
from redlink_msgs.msg import CartesianTarget, ControllerState, ResolverState
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from redlink.control.computed_torque import ControlOutput
from redlink.redundancy.base import ResolverStatus, ResolverStep
from redlink.trajectory.cp import CartesianSample
from redlink_nodes import conversions as cv
from redlink_nodes import wire

ROOT = Path(__file__).resolve().parents[2]
NS = cv.NS
SIZES = (2, 4, 7, 8, 10, 100)
REPEATS = 6                       # random instances per (type, n)
WORDS = ["", "a", "ab", "abc", "abcd", "base", "joint_0", "Φ", "ünïcödé ✓", "x" * 9, "step:12"]
SPECIAL = [math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1.7976931348623157e308]
STAMPS = [0, 1, NS - 1, NS, 1_234_567_890_123, (2**31 - 1) * NS + NS - 1, -1, -(2**31) * NS]


# ============================================================== independent references

@pytest.fixture(scope="module")
def store():
    """rosbags' Jazzy typestore plus redlink_msgs from msgs/ (as redlink.analysis.bag)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    st = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted((ROOT / "msgs" / "redlink_msgs" / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), f"redlink_msgs/msg/{path.stem}"))
    st.register(types)
    return st


PRIMITIVES = {"double": 8, "float": 4, "int64": 8, "uint64": 8, "int32": 4, "uint32": 4,
              "int16": 2, "uint16": 2, "int8": 1, "uint8": 1, "octet": 1, "boolean": 1, "char": 1}
NUMPY = {"double": np.float64, "float": np.float32, "int64": np.int64, "uint64": np.uint64,
         "int32": np.int32, "uint32": np.uint32, "int16": np.int16, "uint16": np.uint16,
         "int8": np.int8, "uint8": np.uint8, "octet": np.uint8, "boolean": np.bool_}


def cdr_padding(msg) -> tuple[int, set[int]]:
    """(serialized length incl. the 4-byte header, buffer offsets of alignment padding),
    from the rclpy message's own field list: plain CDR, offsets relative to the body, no
    padding for the elements of an empty sequence."""
    o = 0
    pads: set[int] = set()

    def align(a: int) -> None:
        nonlocal o
        p = -o % a
        pads.update(range(4 + o, 4 + o + p))
        o += p

    def scalar(typ: str, v) -> None:
        nonlocal o
        if typ in PRIMITIVES:
            align(PRIMITIVES[typ])
            o += PRIMITIVES[typ]
        elif typ == "string":
            align(4)
            o += 4 + len(v.encode()) + 1
        else:
            walk(v)

    def walk(m) -> None:
        nonlocal o
        for name, typ in m.get_fields_and_field_types().items():
            v = getattr(m, name)
            if typ.startswith("sequence<"):
                inner = typ[len("sequence<"):-1]
                align(4)
                o += 4
                for e in v:
                    scalar(inner, e)
            else:
                scalar(typ, v)

    walk(msg)
    return 4 + o, pads


def type_name(msg) -> str:
    cls = type(msg)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def to_rosbags(st, msg):
    """The rosbags dataclass equal to an rclpy message."""
    kwargs = {}
    for name, typ in msg.get_fields_and_field_types().items():
        v = getattr(msg, name)
        if typ.startswith("sequence<"):
            inner = typ[len("sequence<"):-1]
            if inner == "string":
                v = list(v)
            elif inner in NUMPY:
                v = np.array(list(v), dtype=NUMPY[inner])
            else:
                v = [to_rosbags(st, e) for e in v]
        elif "/" in typ:
            v = to_rosbags(st, v)
        kwargs[name] = v
    return st.types[type_name(msg)](**kwargs)


def flatten(msg, prefix: str = "") -> list:
    """(path, value) of every leaf of an rclpy message; floats as their 8 bytes."""
    out = []
    for name, typ in msg.get_fields_and_field_types().items():
        v = getattr(msg, name)
        path = prefix + name
        if typ.startswith("sequence<"):
            inner = typ[len("sequence<"):-1]
            out.append((path + ".len", len(v)))
            for i, e in enumerate(v):
                out.extend(leaf(f"{path}.{i}", inner, e))
        else:
            out.extend(leaf(path, typ, v))
    return out


def leaf(path: str, typ: str, v) -> list:
    if typ in ("double", "float"):
        return [(path, struct.pack("<d", v))]
    if typ in PRIMITIVES or typ == "string":
        return [(path, v)]
    return flatten(v, path + ".")


def bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def assert_wire_equal(ours: bytes, msg, st) -> None:
    """ours == rosbags' bytes; == rclpy's bytes off the padding; padding zero; and rclpy
    deserializes ours to msg, every field."""
    assert isinstance(ours, bytes)
    assert ours == bytes(st.serialize_cdr(to_rosbags(st, msg), type_name(msg)))
    length, pads = cdr_padding(msg)
    assert len(ours) == length
    ref = serialize_message(msg)
    assert len(ref) >= len(ours)                       # rclpy may append (garbage) bytes
    mine = np.frombuffer(ours, np.uint8)
    theirs = np.frombuffer(ref, np.uint8, len(ours))
    keep = np.ones(len(ours), bool)
    keep[sorted(pads)] = False
    assert np.array_equal(mine[keep], theirs[keep]), "differs from serialize_message off the padding"
    assert not mine[~keep].any(), "padding not zero"
    assert flatten(deserialize_message(ours, type(msg))) == flatten(msg)


# ================================================================ random inputs

def rng_for(*key) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(str(k).encode()) for k in key])


def floats(rng, n: int, special: bool = True) -> np.ndarray:
    a = rng.normal(scale=10.0 ** rng.integers(-3, 4), size=n)
    if special and n and rng.random() < 0.5:
        for i in rng.integers(0, n, size=max(1, n // 5)):
            a[i] = SPECIAL[int(rng.integers(len(SPECIAL)))]
    return a


def word(rng) -> str:
    return WORDS[int(rng.integers(len(WORDS)))]


def stamp(rng) -> int:
    if rng.random() < 0.3:
        return STAMPS[int(rng.integers(len(STAMPS)))]
    return int(rng.integers(0, 2**40)) * 1000 + int(rng.integers(1000))


def names(rng, n: int) -> list[str]:
    return cv.joint_names(n) if rng.random() < 0.5 else [word(rng) for _ in range(n)]


def cases(rng, n: int, special: bool = True) -> dict:
    """One random instance of every type: (wire bytes, conversions message, inputs)."""
    out = {}
    t, nm, fr = stamp(rng), names(rng, n), word(rng)
    q, qd = floats(rng, n, special), floats(rng, n, special)
    eff = floats(rng, n, special) if rng.random() < 0.7 else np.empty(0)
    m = cv.joint_state_to_msg(t, nm, q, qd, eff)
    m.header.frame_id = fr
    out["JointState"] = (wire.encode_joint_state(t, fr, nm, q, qd, eff), m, (t, fr, nm, q, qd, eff))

    tau = floats(rng, n, special)
    out["Float64MultiArray"] = (wire.encode_effort(tau), cv.effort_to_msg(tau), (tau,))

    t, nm, k = stamp(rng), names(rng, n), int(rng.integers(0, 10 ** int(rng.integers(0, 10))))
    a = [floats(rng, n, special) for _ in range(3)]
    out["JointTrajectory"] = (wire.encode_setpoint(*a, t, nm, k), cv.setpoint_to_msg(*a, t, nm, k), (t, nm, k, *a))

    t = stamp(rng)
    out["Clock"] = (wire.encode_clock(t), Clock(clock=cv.to_time(t)), (t,))

    t, fr = stamp(rng), word(rng)
    x, y, phi = floats(rng, 3, special)
    out["PoseStamped"] = (wire.encode_pose(t, x, y, phi, fr), cv.pose_to_msg(t, x, y, phi, fr), (t, fr, x, y, phi))

    t, fr = stamp(rng), word(rng)
    v = floats(rng, 9, special)
    sample = CartesianSample(t=t / NS, x=v[0:2], xd=v[2:4], xdd=v[4:6], phi=v[6], phid=v[7], phidd=v[8],
                             phi_specified=bool(rng.random() < 0.5), index=int(rng.integers(0, 2**32)),
                             final=bool(rng.random() < 0.5))
    out["CartesianTarget"] = (wire.encode_target(sample, t, fr), cv.target_to_msg(sample, t, fr), (t, fr, sample))

    t, nm, k = stamp(rng), names(rng, n), int(rng.integers(0, 2**32))
    qs = [floats(rng, n, special) for _ in range(5)]
    ctl = ControlOutput(tau=floats(rng, n, special), tau_unsaturated=floats(rng, n), error=floats(rng, n, special),
                        error_rate=floats(rng, n, special), saturated=rng.random(n) < 0.3, v=floats(rng, n))
    out["ControllerState"] = (wire.encode_controller_state(t, nm, *qs, ctl, k),
                              cv.controller_state_to_msg(t, nm, *qs, ctl, k), (t, nm, qs, ctl, k))

    t = stamp(rng)
    s = floats(rng, 6, special)
    step = ResolverStep(q=np.zeros(n), qd=np.zeros(n), qdd=np.zeros(n), objective=word(rng),
                        objective_value=s[0], w=s[1], w_p=s[2], tau=s[3], condition_number=s[4],
                        redundant_parameters=floats(rng, int(rng.integers(0, n + 1)), special),
                        iterations=int(rng.integers(0, 2**32)), solve_time=s[5],
                        status=ResolverStatus(int(rng.integers(0, 7))), status_text=word(rng),
                        index=int(rng.integers(0, 2**32)))
    out["ResolverState"] = (wire.encode_resolver_state(step, t), cv.resolver_state_to_msg(step, t), (t, step))
    return out


TYPES = ["JointState", "Float64MultiArray", "JointTrajectory", "Clock", "PoseStamped",
         "CartesianTarget", "ControllerState", "ResolverState"]

DECODERS = {
    "JointState": wire.decode_joint_state, "Float64MultiArray": wire.decode_effort,
    "JointTrajectory": wire.decode_setpoint, "Clock": wire.decode_clock,
    "PoseStamped": wire.decode_pose, "CartesianTarget": wire.decode_target,
    "ControllerState": wire.decode_controller_state, "ResolverState": wire.decode_resolver_state,
}


def check_decoded(kind: str, buf, msg, inputs) -> None:
    """wire's decoder on ``buf`` gives back ``inputs`` (and what conversions reads)."""
    if kind == "JointState":
        t, fr, nm, q, qd, eff = inputs
        got = wire.decode_joint_state(buf, len(q), with_names=True)
        assert got is not None
        assert got[0] == t and got[4] == list(nm)
        assert bits(got[1]) == bits(q) and bits(got[2]) == bits(qd) and bits(got[3]) == bits(eff)
        for a in got[1:4]:
            assert a.dtype == np.float64 and a.flags.writeable
        assert wire.decode_joint_state(buf)[0] == t
        if wire.finite(q, qd):
            ref = cv.msg_to_joint_state(msg, len(q))
            assert ref[0] == got[0] and bits(ref[1]) == bits(got[1]) and bits(ref[2]) == bits(got[2])
    elif kind == "Float64MultiArray":
        (tau,) = inputs
        got = wire.decode_effort(buf, len(tau))
        assert got is not None and bits(got) == bits(tau) and got.flags.writeable
        if wire.finite(tau):
            assert bits(cv.msg_to_effort(msg, len(tau))) == bits(got)
    elif kind == "JointTrajectory":
        t, nm, k, q, qd, qdd = inputs
        got = wire.decode_setpoint(buf, len(q))
        assert got is not None
        assert got[0] == t and got[1] == f"step:{k}"
        assert bits(got[2]) == bits(q) and bits(got[3]) == bits(qd) and bits(got[4]) == bits(qdd)
        if wire.finite(q, qd, qdd):
            ref = cv.msg_to_setpoint(msg, len(q))
            assert ref[0] == got[0] and all(bits(a) == bits(b) for a, b in zip(ref[1:], got[2:]))
    elif kind == "Clock":
        assert wire.decode_clock(buf) == inputs[0]
    elif kind == "PoseStamped":
        t, fr, x, y, phi = inputs
        got = wire.decode_pose(buf)
        assert got is not None and got[:2] == (t, fr)
        p, o = msg.pose.position, msg.pose.orientation
        assert bits(got[2] + got[3]) == bits([p.x, p.y, p.z, o.x, o.y, o.z, o.w])
        assert bits(got[2][:2]) == bits([x, y])
    elif kind == "CartesianTarget":
        t, fr, s = inputs
        got = wire.decode_target(buf)
        assert got is not None
        assert (got.stamp_ns, got.frame_id, got.phi_specified, got.index, got.final) == (
            t, fr, s.phi_specified, s.index, s.final)
        assert bits(got[2:11]) == bits([s.x[0], s.x[1], s.phi, s.xd[0], s.xd[1], s.phid,
                                        s.xdd[0], s.xdd[1], s.phidd])
        mine, ref = wire.target_sample(got), cv.msg_to_target(msg)
        assert (mine is None) == (ref is None)
        if ref is not None:
            assert mine.t == ref.t and (mine.phi_specified, mine.index, mine.final) == (
                ref.phi_specified, ref.index, ref.final)
            assert bits([*mine.x, *mine.xd, *mine.xdd, mine.phi, mine.phid, mine.phidd]) == bits(
                [*ref.x, *ref.xd, *ref.xdd, ref.phi, ref.phid, ref.phidd])
    elif kind == "ControllerState":
        t, nm, qs, ctl, k = inputs
        got = wire.decode_controller_state(buf)
        assert got is not None
        assert (got.stamp_ns, got.frame_id, got.joint_names, got.index) == (t, "", list(nm), k)
        for a, b in zip(got[3:11], [*qs, ctl.error, ctl.error_rate, ctl.tau]):
            assert bits(a) == bits(b)
        assert got.saturated.dtype == bool and np.array_equal(got.saturated, ctl.saturated)
    elif kind == "ResolverState":
        t, s = inputs
        got = wire.decode_resolver_state(buf)
        assert got is not None
        assert (got.stamp_ns, got.frame_id, got.objective, got.iterations, got.status, got.status_text,
                got.index) == (t, "", s.objective, s.iterations, int(s.status), s.status_text, s.index)
        assert bits([got.objective_value, got.w, got.w_p, got.tau, got.condition_number, got.solve_time]) == bits(
            [s.objective_value, s.w, s.w_p, s.tau, s.condition_number, s.solve_time])
        assert bits(got.redundant_parameters) == bits(s.redundant_parameters)


# ====================================================================== tests

@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("kind", TYPES)
def test_encode_is_byte_exact_and_field_exact(store, kind, n):
    for r in range(REPEATS):
        ours, msg, _inputs = cases(rng_for("enc", kind, n, r), n)[kind]
        assert_wire_equal(ours, msg, store)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("kind", TYPES)
def test_decode_rclpy_and_rosbags_bytes(store, kind, n):
    for r in range(REPEATS):
        ours, msg, inputs = cases(rng_for("dec", kind, n, r), n)[kind]
        check_decoded(kind, serialize_message(msg), msg, inputs)      # trailing garbage included
        check_decoded(kind, bytes(store.serialize_cdr(to_rosbags(store, msg), type_name(msg))), msg, inputs)
        check_decoded(kind, ours, msg, inputs)
        check_decoded(kind, memoryview(bytearray(ours)), msg, inputs)


def test_empty_sequences_and_serialize_message_padding(store):
    """n = 0 and empty effort: rclpy appends up to 32 bytes here; wire decodes them."""
    ctl = ControlOutput(*(np.empty(0),) * 4, saturated=np.empty(0, bool), v=np.empty(0))
    msgs = [
        (wire.encode_joint_state(7, "", [], [], [], []), cv.joint_state_to_msg(7, [], [], [], [])),
        (wire.encode_joint_state(7, "", ["a"], [1.0], [2.0], []), cv.joint_state_to_msg(7, ["a"], [1.0], [2.0], [])),
        (wire.encode_effort([]), cv.effort_to_msg([])),
        (wire.encode_setpoint([], [], [], 7, [], 3), cv.setpoint_to_msg([], [], [], 7, [], 3)),
        (wire.encode_controller_state(7, [], [], [], [], [], [], ctl, 1),
         cv.controller_state_to_msg(7, [], [], [], [], [], [], ctl, 1)),
    ]
    grew = 0
    for ours, msg in msgs:
        assert_wire_equal(ours, msg, store)
        ref = serialize_message(msg)
        grew = max(grew, len(ref) - len(ours))
        assert DECODERS[type_name(msg).split("/")[-1]](ref) is not None
    assert grew > 0                  # the trap is real: rclpy's bytes are longer
    assert wire.decode_joint_state(serialize_message(cv.joint_state_to_msg(7, [], [], [], [])), 0) is not None
    got = wire.decode_setpoint(wire.encode_setpoint([1.0, 2.0], [], [], 5, ["a", "b"]), 2)
    assert bits(got[3]) == bits([0, 0]) and bits(got[4]) == bits([0, 0])      # as msg_to_setpoint


def test_dim_label():
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label="axis ✓", size=3, stride=3)]
    m.data = [1.0, 2.0, 3.0]
    assert wire.encode_effort(np.array([1.0, 2.0, 3.0]), dim_label="axis ✓") == \
        wire.encode_effort([1.0, 2.0, 3.0], "axis ✓")
    b = wire.encode_effort([1.0, 2.0, 3.0], "axis ✓")
    assert flatten(deserialize_message(b, Float64MultiArray)) == flatten(m)
    # several dimensions and a data_offset are walked over, not interpreted
    m.layout.dim = [MultiArrayDimension(label=w, size=i, stride=2 * i) for i, w in enumerate(WORDS)]
    m.layout.data_offset = 9
    assert bits(wire.decode_effort(serialize_message(m), 3)) == bits([1, 2, 3])


def test_decoded_arrays_are_independent_copies():
    buf = bytearray(wire.encode_joint_state(1, "", cv.joint_names(4), [1.0] * 4, [2.0] * 4, [3.0] * 4))
    _, q, qd, eff = wire.decode_joint_state(buf, 4)
    q[:] = 9.0
    assert bits(qd) == bits([2.0] * 4) and bits(eff) == bits([3.0] * 4)
    buf[-8:] = struct.pack("<d", 5.0)
    assert eff[-1] == 3.0


@pytest.mark.parametrize("kind", TYPES)
def test_truncated_wrong_header_and_trailing(kind):
    dec = DECODERS[kind]
    for n in (2, 4, 10):
        ours, _msg, _ = cases(rng_for("trunc", kind, n), n)[kind]
        assert dec(ours) is not None
        for cut in range(len(ours)):
            assert dec(ours[:cut]) is None, (kind, n, cut)
        for head in (b"\x00\x00", b"\x01\x00", b"\x00\x02", b"\x00\x03", b"\xff\xff"):
            assert dec(head + ours[2:]) is None
        assert dec(ours + bytes(3)) is not None            # padding to a multiple of 4
        assert dec(ours + bytes(128)) is None              # more than any padding
        assert dec(bytearray(ours)) is not None and dec(memoryview(ours)) is not None


def test_wrong_n():
    nm = cv.joint_names(4)
    js = wire.encode_joint_state(1, "", nm, [0.0] * 4, [0.0] * 4, [0.0] * 4)
    assert wire.decode_joint_state(js, 4) is not None
    assert wire.decode_joint_state(js, 3) is None and wire.decode_joint_state(js, 5) is None
    assert wire.decode_joint_state(wire.encode_joint_state(1, "", nm, [0.0] * 4, [0.0] * 3, []), 4) is None
    assert wire.decode_joint_state(wire.encode_joint_state(1, "", nm, [0.0] * 4, [0.0] * 4, [0.0] * 3), 4) is None
    empty_effort = wire.decode_joint_state(wire.encode_joint_state(1, "", nm, [0.0] * 4, [0.0] * 4, []), 4)
    assert empty_effort is not None and len(empty_effort[3]) == 0
    assert wire.decode_effort(wire.encode_effort([1.0] * 4), 3) is None
    sp = wire.encode_setpoint([0.0] * 4, [0.0] * 4, [0.0] * 4, 1, nm)
    assert wire.decode_setpoint(sp, 4) is not None and wire.decode_setpoint(sp, 5) is None
    assert wire.decode_setpoint(wire.encode_setpoint([0.0] * 4, [0.0] * 3, [0.0] * 4, 1, nm), 4) is None
    assert wire.decode_setpoint(wire.encode_setpoint([0.0] * 4, [0.0] * 4, [0.0] * 5, 1, nm)) is None


def test_trajectory_point_count():
    def traj(k: int) -> bytes:
        m = JointTrajectory()
        m.joint_names = ["a", "b"]
        m.points = [JointTrajectoryPoint(positions=[1.0, 2.0], time_from_start=Duration(sec=1)) for _ in range(k)]
        return serialize_message(m)

    assert wire.decode_setpoint(traj(1), 2) is not None
    assert wire.decode_setpoint(traj(0), 2) is None
    assert wire.decode_setpoint(traj(2), 2) is None


def test_bad_strings_and_bools():
    nm = ["a", "bc"]
    sp = bytearray(wire.encode_setpoint([1.0, 2.0], [0.0, 0.0], [0.0, 0.0], 1, nm, 7))
    assert wire.decode_setpoint(bytes(sp))[1] == "step:7"
    bad = bytearray(sp)
    bad[16 + 6] = 0x41                                  # frame_id "step:7" loses its NUL
    assert wire.decode_setpoint(bytes(bad)) is None
    bad = bytearray(sp)
    bad[16] = 0xFF                                      # invalid UTF-8 in the frame_id
    assert wire.decode_setpoint(bytes(bad)) is None
    bad = bytearray(sp)
    bad[12:16] = struct.pack("<I", 0)                   # a string of length 0 (no NUL)
    assert wire.decode_setpoint(bytes(bad)) is None
    js = bytearray(wire.encode_joint_state(1, "", ["name_a", "b"], [1.0, 2.0], [0.0, 0.0], []))
    i = js.index(b"name_a") + 6
    assert js[i] == 0
    js[i] = 0x41                                        # a joint name loses its NUL
    assert wire.decode_joint_state(bytes(js)) is None
    assert wire.decode_joint_state(bytes(js), with_names=True) is None

    s = CartesianSample(t=0, x=np.zeros(2), xd=np.zeros(2), xdd=np.zeros(2), phi_specified=True, final=True)
    ct = bytearray(wire.encode_target(s, 5, "base"))
    assert wire.decode_target(bytes(ct)) is not None
    for off in (len(ct) - 1, len(ct) - 9):              # final, phi_specified
        assert ct[off] == 1
        bad = bytearray(ct)
        bad[off] = 2
        assert wire.decode_target(bytes(bad)) is None
    ctl = ControlOutput(*(np.zeros(2),) * 4, saturated=np.array([True, False]), v=np.zeros(2))
    cs = bytearray(wire.encode_controller_state(1, nm, *(np.zeros(2),) * 5, ctl, 3))
    i = len(cs) - 4 - 4                                 # saturated[0] (2 bools + 2 padding + uint32)
    assert cs[i] == 1 and wire.decode_controller_state(bytes(cs)) is not None
    cs[i] = 7
    assert wire.decode_controller_state(bytes(cs)) is None


def test_huge_counts_and_garbage():
    head = wire.ENCAPSULATION
    huge = head + struct.pack("<iII", 1, 2, 1) + b"\0" + b"\0" * 3 + struct.pack("<I", 0xFFFFFFFF) + bytes(64)
    for dec in DECODERS.values():
        assert dec(b"") is None and dec(b"\x00") is None and dec(head) is None
        assert dec(head + b"\xff" * 40) is None
        assert dec(huge) is None
    rng = np.random.default_rng(7)
    for _ in range(3000):                               # random bytes: never raise
        buf = head + rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
        for dec in DECODERS.values():
            dec(buf)


@pytest.mark.parametrize("kind", TYPES)
def test_byte_flips_never_raise(kind):
    dec = DECODERS[kind]
    rng = np.random.default_rng(11)
    ours = bytearray(cases(rng_for("flip", kind), 4)[kind][0])
    for _ in range(3000):
        buf = bytearray(ours)
        for i in rng.integers(0, len(buf), size=int(rng.integers(1, 4))):
            buf[i] = int(rng.integers(0, 256))
        got = dec(bytes(buf))
        if kind == "JointState" and got is not None:
            assert all(isinstance(a, np.ndarray) for a in got[1:])


def test_finite():
    assert wire.finite()
    assert wire.finite(np.array([1.0, -2.0]), [3.0], (4.0,), 5.0, np.float64(6.0), np.empty(0), [])
    for bad in (math.nan, math.inf, -math.inf):
        assert not wire.finite(np.array([1.0, bad]))
        assert not wire.finite([1.0], [bad])
        assert not wire.finite(bad)
        assert not wire.finite(np.array([0.0]), np.float64(bad))
    assert wire.finite(np.array([1e308, 1e308]))        # no sum that overflows
    # Long arrays take numpy's path: the same answers, wherever the bad value sits.
    long = np.ones(wire.FINITE_LOOP_MAX + 1)
    assert wire.finite(long, long.copy()) and wire.finite(np.full(1000, 1e308))
    for bad in (math.nan, math.inf, -math.inf):
        for where in (0, wire.FINITE_LOOP_MAX):
            spoilt = long.copy()
            spoilt[where] = bad
            assert not wire.finite(spoilt) and not wire.finite(long, spoilt) and not wire.finite(spoilt, 1.0)


def test_layout_caches_are_bounded():
    # a ResolverStep (every field of the .msg, the later ones with their defaults)
    base = ResolverStep(q=np.zeros(2), qd=np.zeros(2), qdd=np.zeros(2), objective="", objective_value=0.0, w=0.0,
                        w_p=0.0, tau=0.0, condition_number=1.0, redundant_parameters=[], iterations=0,
                        solve_time=0.0, status=ResolverStatus.OK, status_text="")
    for i in range(wire._CACHE_MAX + 10):
        wire.encode_resolver_state(dataclasses.replace(base, objective="o" * (i % 50),
                                                       redundant_parameters=[0.0] * (i // 50)), i)
    assert len(wire._RS) <= wire._CACHE_MAX


# ====================================================================== speed

def measure(number: int = 2000, repeat: int = 5, n: int = 4) -> list[tuple[str, float, float, float, float]]:
    """(type, µs encode conversions+serialize_message, µs encode wire, µs decode
    deserialize_message+conversions, µs decode wire), best of ``repeat``."""
    def us(f) -> float:
        return min(timeit.repeat(f, number=number, repeat=repeat)) / number * 1e6

    rng = np.random.default_rng(3)
    nm, t = cv.joint_names(n), 1_234_567_890_123
    q, qd, qdd, tau = (rng.normal(size=n) for _ in range(4))
    sample = CartesianSample(t=t / NS, x=rng.normal(size=2), xd=rng.normal(size=2), xdd=rng.normal(size=2),
                             phi=0.3, phid=0.1, phidd=0.0, phi_specified=True, index=12, final=False)
    ctl = ControlOutput(tau=tau, tau_unsaturated=tau, error=q - qd, error_rate=qd - qdd,
                        saturated=np.zeros(n, bool), v=qdd)
    step = ResolverStep(q=q, qd=qd, qdd=qdd, objective="manipulability", objective_value=0.5, w=0.5, w_p=0.4,
                        tau=0.9, condition_number=3.0, redundant_parameters=rng.normal(size=2), iterations=3,
                        solve_time=1e-4, status=ResolverStatus.OK, status_text="", index=12)
    rows = [
        ("JointState", lambda: serialize_message(cv.joint_state_to_msg(t, nm, q, qd, tau)),
         lambda: wire.encode_joint_state(t, "", nm, q, qd, tau), JointState,
         lambda m: cv.msg_to_joint_state(m, n), lambda b: wire.decode_joint_state(b, n)),
        ("Float64MultiArray", lambda: serialize_message(cv.effort_to_msg(tau)), lambda: wire.encode_effort(tau),
         Float64MultiArray, lambda m: cv.msg_to_effort(m, n), lambda b: wire.decode_effort(b, n)),
        ("JointTrajectory", lambda: serialize_message(cv.setpoint_to_msg(q, qd, qdd, t, nm, 12)),
         lambda: wire.encode_setpoint(q, qd, qdd, t, nm, 12), JointTrajectory,
         lambda m: cv.msg_to_setpoint(m, n), lambda b: wire.decode_setpoint(b, n)),
        ("Clock", lambda: serialize_message(Clock(clock=cv.to_time(t))), lambda: wire.encode_clock(t), Clock,
         lambda m: cv.from_time(m.clock), wire.decode_clock),
        ("PoseStamped", lambda: serialize_message(cv.pose_to_msg(t, 0.1, 0.2, 0.3)),
         lambda: wire.encode_pose(t, 0.1, 0.2, 0.3), PoseStamped, lambda m: m.pose.position.x, wire.decode_pose),
        ("CartesianTarget", lambda: serialize_message(cv.target_to_msg(sample, t)),
         lambda: wire.encode_target(sample, t), CartesianTarget, cv.msg_to_target,
         lambda b: wire.target_sample(wire.decode_target(b))),
        ("ControllerState", lambda: serialize_message(cv.controller_state_to_msg(t, nm, q, qd, qdd, q, qd, ctl, 12)),
         lambda: wire.encode_controller_state(t, nm, q, qd, qdd, q, qd, ctl, 12), ControllerState,
         lambda m: m.index, wire.decode_controller_state),
        ("ResolverState", lambda: serialize_message(cv.resolver_state_to_msg(step, t)),
         lambda: wire.encode_resolver_state(step, t), ResolverState, lambda m: m.index, wire.decode_resolver_state),
    ]
    out = []
    for name, enc_ref, enc, cls, read_ref, dec in rows:
        b = enc()
        assert dec(b) is not None
        out.append((name, us(enc_ref), us(enc), us(lambda: read_ref(deserialize_message(b, cls))), us(lambda: dec(b))))
    return out


def format_table(rows, n: int) -> str:
    lines = [f"µs per message, n = {n} (before = conversions + rclpy.serialization, after = wire)",
             f"{'type':<18} {'enc before':>10} {'enc after':>10} {'dec before':>10} {'dec after':>10}"]
    lines += [f"{r[0]:<18} {r[1]:>10.2f} {r[2]:>10.2f} {r[3]:>10.2f} {r[4]:>10.2f}" for r in rows]
    return "\n".join(lines)


def test_speed_report(capsys):
    rows = measure(number=500, repeat=3)
    with capsys.disabled():
        print("\n" + format_table(rows, 4))


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 4
    print(format_table(measure(number=20000, repeat=7, n=n), n))
