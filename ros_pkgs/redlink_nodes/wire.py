"""CDR encoders and decoders for the hot-path messages, without rclpy message objects.

Why
---
Profiling the live stack showed ~40 % of each node's main-thread CPU in rclpy's Python
message classes (per-field setter checks on construction, ``convert_from_py`` /
``convert_to_py``). rclpy publishes ``bytes`` as they are (``Publisher.publish(bytes)``)
and hands a ``raw=True`` subscription the CDR bytes, so these functions replace
"build message → serialize" and "deserialize → read fields" with one precompiled
layout per shape (cached by the lengths of strings and sequences: a :class:`struct.Struct`,
with long float64 sequences written as blocks by ``ndarray.tobytes``) and
:func:`numpy.frombuffer`. Measured here (JointState, 4 joints, CPython 3.11, 2 busy cores):
encode ≈ 1.3 µs against 13–21 µs for ``conversions.joint_state_to_msg`` +
``serialize_message``, decode ≈ 2 µs against 20–28 µs for ``deserialize_message`` +
``msg_to_joint_state`` (``python tests/ros/test_wire.py`` prints the table for every
type). The bytes are the ones rmw_fastrtps sends for the equivalent message. Importing this module
imports no ROS module.

Layouts
-------
Every layout comes from the ``.msg`` files through :mod:`redlink.messages` (the CDR
rules are stated there): the encoders pack with ``messages.layout(type, lengths)``, and
the redlink messages' decoders (and the ResolverState encoder) are the ones it generates
from the fields. What stays hand-written here is the speed of the per-period common
interfaces' decoders (a float64 run read with one copy, the joint names skipped whole).

Decoders
--------
Each ``decode_*`` takes the bytes (``bytes``, ``bytearray`` or ``memoryview``) and returns
the values, or ``None`` for anything malformed: a wrong encapsulation header, a truncated
buffer, a string without its terminator or with invalid UTF-8 (strings that are only
skipped are checked for length and terminator), a bool byte other than 0/1, a sequence
count that does not fit in the buffer, arrays of the wrong size (``n``). They never
raise for bad input. Float arrays come back as writable float64 copies, never views of
the buffer (the arrays of one message may be disjoint views of one such copy).

Trailing bytes after the last field are accepted up to a per-type bound: the bytes that
``rclpy.serialization.serialize_message`` appends to some messages (its size estimate
counts alignment padding for the elements of empty float64 sequences, and the extra bytes
are uninitialised) plus padding to a multiple of 4. Exactly one point is required in a
JointTrajectory. Non-finite numbers are the caller's concern: see :func:`finite`.
"""

from __future__ import annotations

import math
import struct
from operator import itemgetter
from typing import Sequence

import numpy as np

from redlink import messages
from redlink.messages import ENCAPSULATION, NS
from redlink.messages import _string_seq  # the joint-name block, cached per tuple of names
from redlink.trajectory.cp import CartesianSample

__all__ = [
    "NS", "ENCAPSULATION", "finite",
    "encode_joint_state", "decode_joint_state",
    "encode_effort", "decode_effort",
    "encode_setpoint", "decode_setpoint",
    "encode_clock", "decode_clock",
    "encode_pose", "decode_pose",
    "encode_target", "decode_target", "TargetData", "target_sample",
    "encode_controller_state", "decode_controller_state", "ControllerStateData",
    "encode_resolver_state", "decode_resolver_state", "ResolverStateData",
]

_U32 = struct.Struct("<I")
_HDR = struct.Struct("<iII")          # stamp sec, nanosec, frame_id length (body offset 0)
_CACHE_MAX = 4096                     # layouts per type; cleared when exceeded
_F8 = np.dtype("<f8")


class _Malformed(ValueError):
    """Internal: raised by the readers, turned into ``None`` by every decoder."""


_BAD = (struct.error, ValueError, IndexError, OverflowError)


# =============================================================== helpers (encode)

def _cached(cache: dict, msgtype: str, key) -> "struct.Struct | messages.Layout":
    """``messages.layout(msgtype, key)`` through a per-type dict (cheaper than lru_cache);
    either has ``pack`` and ``size``."""
    s = cache.get(key)
    if s is None:
        if len(cache) >= _CACHE_MAX:
            cache.clear()
        s = cache[key] = messages.layout(msgtype, key)
    return s


def _stamp(stamp_ns) -> tuple[int, int]:
    return divmod(int(stamp_ns), NS)


# =============================================================== helpers (decode)
# ``p`` is an offset into the buffer; the body starts at 4, so 4-alignment is the same in
# both frames and 8-alignment of the body is ``p % 8 == 4``.

def _check_encapsulation(b) -> None:
    if b[0] != 0 or b[1] != 1:          # CDR_LE only (rmw_fastrtps on little-endian hosts)
        raise _Malformed("encapsulation")


def _read_header(b) -> tuple[int, int, int, int]:
    """(sec, nanosec, frame_id start, frame_id length incl. NUL); checks the frame_id."""
    _check_encapsulation(b)
    sec, nsec, L = _HDR.unpack_from(b, 4)
    e = 16 + L
    if L < 1 or e > len(b) or b[e - 1] != 0:
        raise _Malformed("frame_id")
    return sec, nsec, 16, L


def _read_str(b, p) -> tuple[str, int]:
    p += -p & 3
    (L,) = _U32.unpack_from(b, p)
    e = p + 4 + L
    if L < 1 or e > len(b) or b[e - 1] != 0:
        raise _Malformed("string")
    return str(b[p + 4:e - 1], "utf-8"), e


_LAST_SKIPPED = [b""]   # the last string sequence _skip_strs parsed (already validated)


def _skip_strs(b, p) -> int:
    """Skip a string sequence (length and terminator of every string checked). The joint
    names repeat in every message: a block equal to the last one parsed is skipped whole
    (it is self-delimiting, so equal bytes parse to the same end)."""
    p += -p & 3
    last = _LAST_SKIPPED[0]
    if last and b[p:p + len(last)] == last:
        return p + len(last)
    start = p
    (c,) = _U32.unpack_from(b, p)
    p += 4
    size = len(b)
    if p + 4 * c > size:
        raise _Malformed("string sequence count")
    unpack = _U32.unpack_from
    for _ in range(c):
        p += -p & 3
        (L,) = unpack(b, p)
        p += 4 + L
        if L < 1 or p > size or b[p - 1] != 0:
            raise _Malformed("string")
    _LAST_SKIPPED[0] = bytes(b[start:p])
    return p


def _read_strs(b, p) -> tuple[list[str], int]:
    p += -p & 3
    (c,) = _U32.unpack_from(b, p)
    if p + 4 + 4 * c > len(b):
        raise _Malformed("string sequence count")
    p += 4
    out = []
    for _ in range(c):
        s, p = _read_str(b, p)
        out.append(s)
    return out, p


def _read_f64s(b, p) -> tuple[np.ndarray, int]:
    """A float64 sequence as a writable copy; (array, offset after it)."""
    p += -p & 3
    (c,) = _U32.unpack_from(b, p)
    p += 4
    if not c:
        return np.empty(0), p
    p += (4 - p) & 7
    e = p + 8 * c
    if e > len(b):
        raise _Malformed("float64 sequence count")
    return np.frombuffer(b, _F8, c, p).copy(), e


_RUNS: dict = {}


def _run_layout(key):
    """For k float64 sequences of c > 0 elements each, from the first element on: the
    span in float64 slots, a Struct reading the k - 1 later counts, the k slices."""
    c, k = key
    step = c + 1                       # each next count + its 4 padding bytes: one slot
    counts = struct.Struct(f"<{8 * step - 8}xI" + f"{8 * step - 4}xI" * (k - 2))
    return k * step - 1, counts, (c,) * (k - 1), itemgetter(*(slice(i * step, i * step + c) for i in range(k)))


def _read_f64_run(b, p, k: int):
    """``k`` (≥ 2) consecutive float64 sequences; (tuple of arrays, offset after them).

    Fast path for the usual case of k sequences of one length c > 0: the data then sit at
    fixed distances, so one copy of the whole span serves all k arrays (disjoint views of
    that copy, none of the buffer)."""
    p += -p & 3
    (c,) = _U32.unpack_from(b, p)
    if c:
        d = p + 4
        d += (4 - d) & 7
        run = _RUNS.get((c, k))
        if run is None:
            if len(_RUNS) >= _CACHE_MAX:
                _RUNS.clear()
            run = _RUNS[(c, k)] = _run_layout((c, k))
        span, counts, expect, slices = run
        e = d + 8 * span
        if e <= len(b) and counts.unpack_from(b, d) == expect:
            return slices(np.frombuffer(b, _F8, span, d).copy()), e
    out = []
    for _ in range(k):
        a, p = _read_f64s(b, p)
        out.append(a)
    return out, p


def _end(b, p, trailing: int) -> None:
    if not 0 <= len(b) - p <= trailing:
        raise _Malformed("length")


def _trail(n_f64_sequences: int) -> int:
    """Accepted trailing bytes: padding to 4, plus what serialize_message's size estimate
    may add (alignment for the elements of each empty float64 sequence, rounded to 8)."""
    return 3 + 8 * n_f64_sequences


_TRAIL_JS = _trail(3)
_TRAIL_FMA = _trail(1)
_TRAIL_JT = _trail(4)


#: Arrays longer than this are checked by numpy: ``math.isfinite`` over the values is
#: faster for a few numbers (0.46 against 2.5 µs for two of 4), numpy for many (14 against
#: 122 µs for two of 1000: a 1000-link arm's state).
FINITE_LOOP_MAX = 64


def finite(*arrays) -> bool:
    """True when every number in ``arrays`` (floats, sequences or 1-D ndarrays) is finite.

    ``math.isfinite`` over the values for the few numbers of most messages (no temporary
    arrays, no ufunc dispatch); one numpy reduction per array beyond
    :data:`FINITE_LOOP_MAX` values."""
    isfinite = math.isfinite
    for a in arrays:
        if isinstance(a, np.ndarray):
            if a.size > FINITE_LOOP_MAX:
                if not np.isfinite(a).all():
                    return False
                continue
            a = a.tolist()
        elif not isinstance(a, (list, tuple)):
            if not isfinite(a):
                return False
            continue
        for v in a:
            if not isfinite(v):
                return False
    return True


# =============================================================== sensor_msgs/JointState

_JS: dict = {}
_JS_T = "sensor_msgs/msg/JointState"


def encode_joint_state(stamp_ns: int, frame_id: str, names: Sequence[str], q, qd, effort) -> bytes:
    """sensor_msgs/msg/JointState as ``conversions.joint_state_to_msg`` builds it (which
    leaves frame_id empty: pass ``""``)."""
    sec, nsec = _stamp(stamp_ns)
    fb = frame_id.encode()
    nb = _string_seq(names)
    key = (len(fb) + 1, len(nb), len(q), len(qd), len(effort))
    s = _JS.get(key) or _cached(_JS, _JS_T, key)
    return s.pack(ENCAPSULATION, sec, nsec, len(fb) + 1, fb, nb, len(q), q, len(qd), qd, len(effort), effort)


def decode_joint_state(buf, n: int | None = None, with_names: bool = False):
    """(stamp_ns, q, qd, effort), plus the joint names last when ``with_names``; or None.

    With ``n``: position and velocity must have n entries, effort n or none (an empty
    effort comes back as an empty array)."""
    try:
        sec, nsec, p, L = _read_header(buf)
        p += L
        if with_names:
            names, p = _read_strs(buf, p)
        else:
            p = _skip_strs(buf, p)
        (q, qd, eff), p = _read_f64_run(buf, p, 3)
        _end(buf, p, _TRAIL_JS)
    except _BAD:
        return None
    if n is not None and (len(q) != n or len(qd) != n or len(eff) not in (0, n)):
        return None
    stamp = sec * NS + nsec
    return (stamp, q, qd, eff, names) if with_names else (stamp, q, qd, eff)


# =============================================================== std_msgs/Float64MultiArray

_FMA: dict = {}
_FMA_T = "std_msgs/msg/Float64MultiArray"


def encode_effort(data, dim_label: str = "joint") -> bytes:
    """std_msgs/msg/Float64MultiArray as ``conversions.effort_to_msg``: one dimension
    (``dim_label``, size n, stride n), data_offset 0, the n values."""
    n = len(data)
    lb = dim_label.encode()
    key = (1, len(lb) + 1, n)
    s = _FMA.get(key) or _cached(_FMA, _FMA_T, key)
    return s.pack(ENCAPSULATION, 1, len(lb) + 1, lb, n, n, 0, n, data)


def decode_effort(buf, n: int | None = None, with_label: bool = False):
    """The data of a Float64MultiArray as a float64 array (n entries if ``n``), or None;
    with ``with_label``, (first dimension's label or "", data).

    The dimensions are walked (to find the data) but not interpreted, nor is
    data_offset, as in ``conversions.msg_to_effort``. The controller's label says which
    step the command answers (``"step:<k>"``, :mod:`redlink_nodes.provenance`)."""
    label = ""
    try:
        _check_encapsulation(buf)
        (c,) = _U32.unpack_from(buf, 4)
        p = 8
        if p + 12 * c > len(buf):
            raise _Malformed("dimension count")
        unpack = _U32.unpack_from
        size = len(buf)
        for i in range(c):
            p += -p & 3
            (L,) = unpack(buf, p)
            p += 4 + L
            if L < 1 or p > size or buf[p - 1] != 0:
                raise _Malformed("label")
            if i == 0 and with_label:
                label = str(buf[p - L:p - 1], "utf-8")
            p += (-p & 3) + 8                    # size, stride
        p += -p & 3
        if p + 4 > size:
            raise _Malformed("data_offset")
        data, p = _read_f64s(buf, p + 4)         # after data_offset
        _end(buf, p, _TRAIL_FMA)
    except _BAD:
        return None
    if n is not None and len(data) != n:
        return None
    return (label, data) if with_label else data


# =============================================================== trajectory_msgs/JointTrajectory

_JT: dict = {}
_JT_T = "trajectory_msgs/msg/JointTrajectory"


def encode_setpoint(q, qd, qdd, stamp_ns: int, names: Sequence[str], index: int = 0,
                    frame_id: str | None = None) -> bytes:
    """trajectory_msgs/msg/JointTrajectory as ``conversions.setpoint_to_msg``: frame_id
    ``"step:<index>"`` (or ``frame_id``: the same with a MAC, :mod:`redlink_nodes.provenance`),
    one point (positions, velocities, accelerations, no effort, time_from_start 0)."""
    sec, nsec = _stamp(stamp_ns)
    fb = (f"step:{int(index)}" if frame_id is None else frame_id).encode()
    nb = _string_seq(names)
    key = (len(fb) + 1, len(nb), 1, len(q), len(qd), len(qdd), 0)
    s = _JT.get(key) or _cached(_JT, _JT_T, key)
    return s.pack(ENCAPSULATION, sec, nsec, len(fb) + 1, fb, nb, 1,
                  len(q), q, len(qd), qd, len(qdd), qdd, 0, (), 0, 0)


def decode_setpoint(buf, n: int | None = None):
    """(stamp_ns, frame_id, q, qd, qdd) of a one-point JointTrajectory, or None.

    As ``conversions.msg_to_setpoint``: exactly one point; positions of n entries
    (n = its length when not given), velocities and accelerations of n entries or none
    (then zeros). The point's effort and time_from_start are read, not returned."""
    try:
        sec, nsec, p, L = _read_header(buf)
        frame_id = str(buf[p:p + L - 1], "utf-8")
        p = _skip_strs(buf, p + L)
        p += -p & 3
        (points,) = _U32.unpack_from(buf, p)
        if points != 1:
            return None
        (q, qd, qdd), p = _read_f64_run(buf, p + 4, 3)
        _eff, p = _read_f64s(buf, p)
        p += (-p & 3) + 8                          # time_from_start
        _end(buf, p, _TRAIL_JT)
    except _BAD:
        return None
    if n is None:
        n = len(q)
    elif len(q) != n:
        return None
    if len(qd) != n:
        if len(qd):
            return None
        qd = np.zeros(n)
    if len(qdd) != n:
        if len(qdd):
            return None
        qdd = np.zeros(n)
    return sec * NS + nsec, frame_id, q, qd, qdd


# =============================================================== rosgraph_msgs/Clock

_CLOCK = messages.layout("rosgraph_msgs/msg/Clock")
_decode_clock = messages.decoder("rosgraph_msgs/msg/Clock")


def encode_clock(stamp_ns: int) -> bytes:
    sec, nsec = _stamp(stamp_ns)
    return _CLOCK.pack(ENCAPSULATION, sec, nsec)


def decode_clock(buf):
    """The clock in ns, or None."""
    c = _decode_clock(buf)
    return None if c is None else c.clock_sec * NS + c.clock_nanosec


# =============================================================== geometry_msgs/PoseStamped

_POSE: dict = {}
_POSE_T = "geometry_msgs/msg/PoseStamped"
_decode_pose = messages.decoder(_POSE_T)


def encode_pose(stamp_ns: int, x: float, y: float, phi: float, frame_id: str = "base") -> bytes:
    """geometry_msgs/msg/PoseStamped as ``conversions.pose_to_msg``: position (x, y, 0),
    orientation a rotation by φ about z (identity when φ is not finite)."""
    sec, nsec = _stamp(stamp_ns)
    fb = frame_id.encode()
    s = _POSE.get(len(fb) + 1) or _cached(_POSE, _POSE_T, (len(fb) + 1,))
    phi = float(phi)
    if not math.isfinite(phi):
        phi = 0.0
    return s.pack(ENCAPSULATION, sec, nsec, len(fb) + 1, fb, float(x), float(y), 0.0,
                  0.0, 0.0, math.sin(phi / 2.0), math.cos(phi / 2.0))


def decode_pose(buf):
    """(stamp_ns, frame_id, (x, y, z), (qx, qy, qz, qw)), or None."""
    m = _decode_pose(buf)
    if m is None:
        return None
    return m.stamp_ns, m.frame_id, tuple(m[2:5]), tuple(m[5:9])


# =============================================================== redlink_msgs/CartesianTarget

_TARGET: dict = {}
_TARGET_T = "redlink_msgs/msg/CartesianTarget"
#: Every field of a CartesianTarget (``stamp_ns``, ``frame_id``, then as in the .msg).
TargetData = messages.record(_TARGET_T)
#: Every field of a CartesianTarget (non-finite numbers included), or None.
decode_target = messages.decoder(_TARGET_T)


def encode_target(sample: CartesianSample, stamp_ns: int, frame_id: str = "base") -> bytes:
    """redlink_msgs/msg/CartesianTarget as ``conversions.target_to_msg``."""
    sec, nsec = _stamp(stamp_ns)
    fb = frame_id.encode()
    s = _TARGET.get(len(fb) + 1) or _cached(_TARGET, _TARGET_T, (len(fb) + 1,))
    x, xd, xdd = sample.x, sample.xd, sample.xdd
    return s.pack(ENCAPSULATION, sec, nsec, len(fb) + 1, fb,
                  float(x[0]), float(x[1]), float(sample.phi),
                  float(xd[0]), float(xd[1]), float(sample.phid),
                  float(xdd[0]), float(xdd[1]), float(sample.phidd),
                  bool(sample.phi_specified), int(sample.index), bool(sample.final))


def target_sample(t) -> CartesianSample | None:
    """The core sample of a decoded target, or None when a number is not finite
    (as ``conversions.msg_to_target``)."""
    if not finite(t[2:11]):
        return None
    return CartesianSample(t=t.stamp_ns / NS, x=np.array([t.x, t.y]),
                           xd=np.array([t.x_dot, t.y_dot]), xdd=np.array([t.x_ddot, t.y_ddot]),
                           phi=t.phi, phid=t.phi_dot, phidd=t.phi_ddot,
                           phi_specified=t.phi_specified, index=t.index, final=t.final)


# =============================================================== redlink_msgs/ControllerState

_CS: dict = {}
_CS_T = "redlink_msgs/msg/ControllerState"
ControllerStateData = messages.record(_CS_T)
decode_controller_state = messages.decoder(_CS_T)


def encode_controller_state(stamp_ns: int, names, q_des, qd_des, qdd_des, q, qd, out, index: int) -> bytes:
    """redlink_msgs/msg/ControllerState as ``conversions.controller_state_to_msg``
    (``out`` a ControlOutput: error, error_rate, tau, saturated; frame_id empty)."""
    sec, nsec = _stamp(stamp_ns)
    nb = _string_seq(names)
    arrays = (q_des, qd_des, qdd_des, q, qd, out.error, out.error_rate, out.tau)
    sat = out.saturated
    sat = sat.tolist() if isinstance(sat, np.ndarray) else [bool(v) for v in sat]
    key = (1, len(nb), *map(len, arrays), len(sat))
    s = _CS.get(key) or _cached(_CS, _CS_T, key)
    args = [ENCAPSULATION, sec, nsec, 1, b"", nb]
    for a in arrays:
        args += (len(a), a)
    args += (len(sat), sat, int(index))
    return s.pack(*args)


# =============================================================== redlink_msgs/ResolverState
# Entirely from the .msg: the encoder reads ResolverStep's attributes of the same names.

_RS_T = "redlink_msgs/msg/ResolverState"
ResolverStateData = messages.record(_RS_T)
decode_resolver_state = messages.decoder(_RS_T)
_encode_resolver_state = messages.encoder(_RS_T)
_RS = _encode_resolver_state.cache     # its layouts, one per (string lengths, parameter count)


def encode_resolver_state(step, stamp_ns: int) -> bytes:
    """redlink_msgs/msg/ResolverState as ``conversions.resolver_state_to_msg``
    (``step`` a ResolverStep; frame_id empty)."""
    return _encode_resolver_state(step, stamp_ns)
