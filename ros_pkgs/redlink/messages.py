"""The message schema of the data path: the ``.msg`` files, parsed once.

As :data:`redlink.config.SCHEMA` is the one source of the parameters, the ``.msg`` files
(``msgs/redlink_msgs/msg/*.msg``, and the common interfaces' definitions) are the one
source of every message layout. This module reads them with rosbags' typesys (the
common interfaces from ``Stores.ROS2_JAZZY``, redlink_msgs from their ``.msg`` text, the
installed copy or the source tree's) and derives, per message type:

* :func:`fields` the field order and types; :func:`constants` the constants;
* :func:`layout` the packed CDR layout for given string and sequence lengths (what the
  node codec :mod:`redlink_nodes.wire` packs with): a :class:`struct.Struct`, or runs
  of one and the float64 blocks of long sequences written with ``ndarray.tobytes``;
* :func:`decoder` / :func:`encoder` a codec generated from the fields (a header, then
  primitives, strings, primitive and string sequences, nested structs), and
  :func:`record` the NamedTuple a decoder returns (fields named as in the message);
* :func:`columns` the column spec the bag reader (:mod:`redlink.analysis.fastcdr`)
  decodes of a topic, and :func:`numeric_fields` the series :class:`RunData` keeps.

Adding a field to a message is then an edit of its ``.msg`` file and of the code that
fills it: encoders, decoders, bag columns and RunData follow.

CDR rules (plain CDR / XCDR1, little-endian, as rmw_fastrtps and rosbag2 write it): a
4-byte encapsulation header ``00 01 00 00``; every primitive aligned to its size relative
to the first body byte; a string is a uint32 length counting the NUL, the bytes, the NUL;
a sequence a uint32 count then the elements (no padding before an empty float64
sequence's missing elements); nested structs inline. Pure Python (rosbags for parsing);
no rclpy, no message package.
"""

from __future__ import annotations

import os
import struct
import sys
from collections import namedtuple
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["PRIMITIVES", "Field", "definitions", "fields", "constants", "Layout", "layout", "BLOCK_MIN", "record", "decoder",
           "encoder", "columns", "numeric_fields", "ENCAPSULATION", "NS"]

NS = 1_000_000_000
ENCAPSULATION = b"\x00\x01\x00\x00"   # CDR_LE, options 0

#: CDR primitive -> (struct code, size in bytes, numpy dtype as rosbags decodes arrays of it).
PRIMITIVES = {
    "bool": ("?", 1, np.dtype(np.bool_)), "byte": ("B", 1, np.dtype(np.uint8)),
    "char": ("B", 1, np.dtype(np.uint8)), "int8": ("b", 1, np.dtype("<i1")),
    "uint8": ("B", 1, np.dtype("<u1")), "int16": ("h", 2, np.dtype("<i2")),
    "uint16": ("H", 2, np.dtype("<u2")), "int32": ("i", 4, np.dtype("<i4")),
    "uint32": ("I", 4, np.dtype("<u4")), "int64": ("q", 8, np.dtype("<i8")),
    "uint64": ("Q", 8, np.dtype("<u8")), "float32": ("f", 4, np.dtype("<f4")),
    "float64": ("d", 8, np.dtype("<f8")),
}
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4    # rosbags' Nodetype values


class Field(NamedTuple):
    """One field of a message: ``type`` a primitive, ``"string"`` or ``pkg/msg/Name``;
    ``seq`` True for a sequence (``T[]``); ``count`` the length of a fixed array (``T[n]``)
    or None."""

    name: str
    type: str
    seq: bool = False
    count: int | None = None

    @property
    def kind(self) -> str:
        """The column kind of the bag reader: ``float64``, ``float64[]``, ``float64[3]``,
        ``string``, ``string[]``, ``[]`` (a struct sequence)."""
        base = self.type if self.type in PRIMITIVES or self.type == "string" else ""
        if self.seq:
            return f"{base}[]"
        if self.count is not None:
            return f"{base}[{self.count}]"
        return base


# ----------------------------------------------------------------------------- parsing

def _msg_file(msgtype: str) -> Path | None:
    """The ``.msg`` file of ``pkg/msg/Name``: the installed one (``AMENT_PREFIX_PATH``, the
    venv, which is the ROS prefix with the wheels), else the source tree's
    (``msgs/<pkg>/msg`` beside ``ros_pkgs``, for redlink_msgs)."""
    pkg, _, name = msgtype.split("/")
    prefixes = [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]
    for d in [Path(p) / "share" / pkg / "msg" for p in prefixes if p] + \
             [Path(__file__).resolve().parents[2] / "msgs" / pkg / "msg"]:
        f = d / f"{name}.msg"
        if f.is_file():
            return f
    return None


_DEFS: dict = {}


def _load(msgtype: str) -> None:
    """Parse ``msgtype`` and what it references into :data:`_DEFS` (once per type): its
    ``.msg`` text where installed, else rosbags' ROS 2 Jazzy store (slower to load: ~1 s)."""
    if msgtype in _DEFS:
        return
    from rosbags.typesys import get_types_from_msg

    f = _msg_file(msgtype)
    if f is not None:
        parsed = get_types_from_msg(f.read_text(encoding="utf-8"), msgtype)
    else:
        from rosbags.typesys import Stores, get_typestore
        store = get_typestore(Stores.ROS2_JAZZY)
        if msgtype not in store.fielddefs:
            raise KeyError(f"message type {msgtype!r} is not in the schema: no installed .msg file and not a "
                           f"ROS 2 Jazzy common interface")
        parsed = {msgtype: store.fielddefs[msgtype]}
    _DEFS.update(parsed)
    for _name, desc in parsed[msgtype][1]:
        node, arg = int(desc[0]), desc[1]
        if node == _NAME:
            _load(arg)
        elif node in (_ARRAY, _SEQUENCE) and int(arg[0][0]) == _NAME:
            _load(arg[0][1])


def definitions(*msgtypes: str) -> dict:
    """rosbags ``fielddefs`` (name -> (constants, fields)) of ``msgtypes`` and every type
    they use, parsed from the ``.msg`` files once."""
    for t in msgtypes:
        _load(t)
    return _DEFS


def _field(name: str, desc) -> Field:
    node, arg = int(desc[0]), desc[1]
    if node == _BASE:
        return Field(name, arg[0])
    if node == _NAME:
        return Field(name, arg)
    sub = arg[0]
    t = sub[1][0] if int(sub[0]) == _BASE else sub[1]
    if node == _ARRAY:
        return Field(name, t, count=int(arg[1]))
    return Field(name, t, seq=True)


@lru_cache(maxsize=None)
def fields(msgtype: str) -> tuple[Field, ...]:
    """The fields of ``msgtype`` (``pkg/msg/Name``) in wire order."""
    defs = definitions(msgtype)
    return tuple(_field(n, d) for n, d in defs[msgtype][1])


def constants(msgtype: str) -> dict:
    """The constants of ``msgtype``: name -> value."""
    return {c[0]: c[2] for c in definitions(msgtype)[msgtype][0]}


def _is_struct(t: str) -> bool:
    return t not in PRIMITIVES and t != "string"


def _flat(msgtype: str, prefix: str = "") -> list[tuple[str, Field]]:
    """The fields with nested (non-sequence) structs expanded: (dotted path, field)."""
    out = []
    for f in fields(msgtype):
        if _is_struct(f.type) and not f.seq and f.count is None:
            out += _flat(f.type, f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, f))
    return out


# ----------------------------------------------------------------------------- layouts

class _Builder:
    """A little-endian struct format with CDR alignment (offsets relative to the body,
    the encapsulation header ``4s`` in front)."""

    def __init__(self) -> None:
        self.parts, self.o = ["<4s"], 0

    def align(self, a: int) -> None:
        p = -self.o % a
        if p:
            self.parts.append(f"{p}x")
            self.o += p

    def prim(self, code: str, size: int, count: int = 1) -> None:
        if count:
            self.align(size)
            self.parts.append(f"{count}{code}")
            self.o += size * count

    def raw(self, nbytes: int) -> None:
        self.parts.append(f"{nbytes}s")
        self.o += nbytes

    def seq(self, code: str, size: int, count: int) -> None:
        """The elements of a primitive sequence (its count already written)."""
        self.prim(code, size, count)


#: A float64 sequence at least this long is packed as one block (``ndarray.tobytes``), not
#: element by element through ``struct``: a JointState of 1000 joints packs in ~3–4 µs
#: against ~90–120 µs; the two break even near 4–8 floats (bench/bench_wire.py --block-min).
BLOCK_MIN = 8


class _PackBuilder(_Builder):
    """A :class:`_Builder` that splits the format into pieces: struct runs with the names
    of the arguments they take, and float64 blocks between them; a sequence's elements are
    one argument (expanded inside a run, an ndarray through ``tolist``; a block as it is)."""

    def __init__(self) -> None:
        super().__init__()
        self.args, self.pieces, self.n, self.sequences = ["a0"], [], 1, False

    def _take(self, k: int) -> None:
        self.args += [f"a{self.n + i}" for i in range(k)]
        self.n += k

    def prim(self, code: str, size: int, count: int = 1) -> None:
        super().prim(code, size, count)
        self._take(count)

    def raw(self, nbytes: int) -> None:
        super().raw(nbytes)
        self._take(1)

    def seq(self, code: str, size: int, count: int) -> None:
        self.sequences = True
        if not count:
            self.n += 1
            return
        if code != "d" or count < BLOCK_MIN:
            _Builder.prim(self, code, size, count)
            self.args.append(f"*(a{self.n}.tolist() if type(a{self.n}) is nd else a{self.n})")
        else:
            self.align(size)
            self.close()
            self.pieces.append(("block", f"a{self.n}"))
            self.o += size * count
        self.n += 1

    def close(self) -> None:
        if self.args or self.parts != ["<"]:
            self.pieces.append(("run", "".join(self.parts), self.args))
        self.parts, self.args = ["<"], []


def _build(b: _Builder, msgtype: str, shape) -> None:
    for f in fields(msgtype):
        if f.type == "string":
            if f.seq:                  # a pre-encoded block: count and strings (see wire._string_seq)
                b.align(4)
                b.raw(next(shape))
            else:                      # length, bytes (the struct's 's' adds the NUL)
                b.prim("I", 4)
                b.raw(next(shape))
        elif f.type in PRIMITIVES:
            code, size, _ = PRIMITIVES[f.type]
            if f.seq:
                b.prim("I", 4)
                b.seq(code, size, next(shape))
            else:
                b.prim(code, size, f.count or 1)
        elif f.seq:
            b.prim("I", 4)
            for _ in range(next(shape)):
                _build(b, f.type, shape)
        else:
            for _ in range(f.count or 1):
                _build(b, f.type, shape)


class Layout(NamedTuple):
    """The packed CDR layout of one message shape: ``pack(*args)`` -> bytes, ``size`` bytes."""

    pack: object
    size: int
    source: str


@lru_cache(maxsize=4096)
def layout(msgtype: str, shape: tuple = ()) -> "struct.Struct | Layout":
    """The packed CDR layout of one ``msgtype`` message, with ``pack(*args)`` and ``size``.

    ``shape``: the variable lengths in wire order: for a string its byte length with the
    NUL, for a primitive or struct sequence its count (then the shapes of its elements),
    for a string sequence the byte length of its encoded block. Pack with the
    encapsulation header, then per field: a primitive's value, a string's (length,
    bytes), a sequence's count and then **its elements as one argument** (a list or a 1-D
    array), a string sequence's block. A message without sequences is one
    :class:`struct.Struct`; otherwise a generated function joins struct runs and the
    float64 blocks of long sequences (:data:`BLOCK_MIN`).
    """
    b = _PackBuilder()
    it = iter(shape)
    _build(b, msgtype, it)
    if next(it, None) is not None:
        raise ValueError(f"{msgtype}: shape {shape!r} has more lengths than the message has variable fields")
    b.close()
    size = 4 + b.o
    if not b.sequences:
        return struct.Struct(b.pieces[0][1])
    env = {"join": b"".join, "D": np.ascontiguousarray, "F8": np.dtype("<f8"), "nd": np.ndarray}
    exprs = []
    for i, piece in enumerate(b.pieces):
        if piece[0] == "block":
            exprs.append(f"D({piece[1]}, F8).tobytes()")
        else:
            env[f"S{i}"] = struct.Struct(piece[1]).pack
            exprs.append(f"S{i}({', '.join(piece[2])})")
    params = ", ".join(f"a{i}" for i in range(b.n))
    body = exprs[0] if len(exprs) == 1 else f"join(({', '.join(exprs)},))"
    src = f"def pack({params}):\n    return {body}"
    exec(compile(src, f"<layout {msgtype} {shape}>", "exec"), env)
    return Layout(env["pack"], size, src)


# ----------------------------------------------------------------------------- bag columns

def columns(msgtype: str, names=None) -> dict[str, str]:
    """``{field path: kind}`` of ``msgtype`` for the bag's column reader: every primitive,
    string and primitive-sequence field (nested structs as dotted paths; a struct
    sequence as its element count ``[]``), or only those in ``names``."""
    out = {p: f.kind for p, f in _flat(msgtype)}
    if names is not None:
        missing = [n for n in names if n not in out]
        if missing:
            raise KeyError(f"{msgtype} has no field {', '.join(missing)}")
        out = {n: out[n] for n in names}
    return out


def numeric_fields(msgtype: str) -> tuple[str, ...]:
    """The scalar numeric fields of ``msgtype`` outside its header: one value per message,
    the series :class:`redlink.analysis.loaders.RunData` keeps of a topic."""
    return tuple(p for p, f in _flat(msgtype)
                 if f.type in PRIMITIVES and not f.seq and f.count is None and not p.startswith("header."))


# ----------------------------------------------------------------------------- generated codec

def _ident(path: str) -> str:
    return path.replace(".", "_")


@lru_cache(maxsize=None)
def record(msgtype: str) -> type:
    """The NamedTuple a :func:`decoder` returns: ``stamp_ns`` and ``frame_id`` for a
    ``std_msgs/Header``, then every other field in wire order (nested structs flattened,
    ``pose.position.x`` -> ``pose_position_x``)."""
    names = []
    for path, f in _flat(msgtype):
        if path == "header.stamp.sec":
            names.append("stamp_ns")
        elif path == "header.stamp.nanosec":
            continue
        elif path == "header.frame_id":
            names.append("frame_id")
        else:
            names.append(_ident(path))
    return namedtuple(msgtype.rsplit("/", 1)[-1] + "Data", names)


class Malformed(ValueError):
    """Raised inside a generated decoder; the decoder returns None instead."""


def _runs(flat):
    """Group the flat fields into runs of fixed-size primitives and single variable fields."""
    out, run = [], []
    for path, f in flat:
        if f.type in PRIMITIVES and not f.seq:
            run.append((path, f))
            continue
        if run:
            out.append(("run", run))
            run = []
        out.append(("var", (path, f)))
    if run:
        out.append(("run", run))
    return out


def _run_structs(run) -> list[struct.Struct]:
    """For a run of fixed primitives: one Struct per phase (offset mod 8) of its start."""
    structs = []
    for phase in range(8):
        b = _Builder()
        b.parts, b.o = ["<"], phase
        for _, f in run:
            code, size, _ = PRIMITIVES[f.type]
            b.prim("B" if f.type == "bool" else code, size, f.count or 1)   # bool bytes checked as ints
        structs.append(struct.Struct("".join(b.parts)))
    return structs


@lru_cache(maxsize=None)
def decoder(msgtype: str):
    """A function ``bytes -> record(msgtype) | None`` generated from the fields.

    Checks what the node codec always checked: the encapsulation header, every bound,
    string lengths, terminators and UTF-8, bool bytes 0/1, and at most the trailing bytes
    rclpy's serializer may append (padding to 4, plus 8 per float64 sequence). Float
    sequences come back as writable float64 copies; struct sequences are not supported
    (the hot types that have them have their own readers in :mod:`redlink_nodes.wire`).
    """
    flat = _flat(msgtype)
    if any(_is_struct(f.type) for _, f in flat):
        raise TypeError(f"{msgtype}: no generated decoder for a struct sequence or array")
    Rec = record(msgtype)
    env = {"Rec": Rec, "Malformed": Malformed, "np": np, "U32": struct.Struct("<I"), "F8": np.dtype("<f8"),
           "BAD": (struct.error, ValueError, IndexError, OverflowError), "NS": NS}
    lines = ["def decode(b):", "    try:", "        if b[0] != 0 or b[1] != 1: raise Malformed('encapsulation')",
             "        p = 4", "        size = len(b)"]
    out: list[str] = []
    bools: list[str] = []
    n_f64_seqs = 0
    for i, (what, item) in enumerate(_runs(flat)):
        if what == "run":
            structs = _run_structs(item)
            env[f"R{i}"] = structs
            first = PRIMITIVES[item[0][1].type][1]
            names = [f"v{i}_{k}" for k in range(sum(f.count or 1 for _, f in item))]
            lines.append(f"        p += -(p - 4) & {first - 1}")
            lines.append(f"        r = R{i}[(p - 4) & 7]")
            lines.append(f"        {', '.join(names)}, = r.unpack_from(b, p)")
            lines.append("        p += r.size")
            k = 0
            for path, f in item:
                c = f.count or 1
                vals = names[k:k + c]
                k += c
                if f.type == "bool":
                    bools += vals
                    vals = [f"{x} == 1" for x in vals]
                expr = vals[0] if f.count is None else f"({', '.join(vals)},)"
                if path == "header.stamp.sec":
                    out.append(f"{vals[0]} * NS + {names[k]}")
                elif path != "header.stamp.nanosec":
                    out.append(expr)
            continue
        path, f = item
        v = f"x{i}"
        if f.type == "string" and not f.seq:
            lines += ["        p += -p & 3", "        (L,) = U32.unpack_from(b, p)", "        e = p + 4 + L",
                      "        if L < 1 or e > size or b[e - 1] != 0: raise Malformed('string')",
                      f"        {v} = str(b[p + 4:e - 1], 'utf-8')", "        p = e"]
        elif f.type == "string":
            lines += ["        p += -p & 3", "        (c,) = U32.unpack_from(b, p)",
                      "        if p + 4 + 4 * c > size: raise Malformed('string sequence count')",
                      "        p += 4", f"        {v} = []", "        for _ in range(c):",
                      "            p += -p & 3", "            (L,) = U32.unpack_from(b, p)", "            e = p + 4 + L",
                      "            if L < 1 or e > size or b[e - 1] != 0: raise Malformed('string')",
                      f"            {v}.append(str(b[p + 4:e - 1], 'utf-8'))", "            p = e"]
        else:
            code, s, dtype = PRIMITIVES[f.type]
            env[f"D{i}"] = dtype
            lines += ["        p += -p & 3", "        (c,) = U32.unpack_from(b, p)", "        p += 4"]
            if s > 4:                  # no padding when there are no elements
                n_f64_seqs += 1
                lines.append(f"        if c: p += -(p - 4) & {s - 1}")
            elif s > 1:
                lines.append(f"        p += -(p - 4) & {s - 1}")
            lines += [f"        e = p + {s} * c", "        if e > size: raise Malformed('sequence count')"]
            if f.type == "bool":
                lines += ["        raw = bytes(b[p:e])",
                          "        if raw.translate(None, b'\\x00\\x01'): raise Malformed('bool')",
                          f"        {v} = np.frombuffer(raw, np.bool_).copy()"]
            else:
                lines.append(f"        {v} = np.frombuffer(b, D{i}, c, p).copy() if c else np.empty(0, D{i})")
            lines.append("        p = e")
        out.append(v)
    trailing = 3 + 8 * n_f64_seqs
    lines.append(f"        if not 0 <= size - p <= {trailing}: raise Malformed('length')")
    lines.append("    except BAD:")
    lines.append("        return None")
    if bools:
        lines.append(f"    if {' or '.join(f'{x} > 1' for x in bools)}: return None   # bool bytes are 0 or 1")
    lines.append(f"    return Rec({', '.join(out)})")
    src = "\n".join(lines)
    code = compile(src, f"<decoder {msgtype}>", "exec")
    exec(code, env)
    fn = env["decode"]
    fn.__doc__ = f"Decode a {msgtype} (CDR bytes) into {Rec.__name__}, or None when malformed."
    fn.source = src
    return fn


@lru_cache(maxsize=None)
def encoder(msgtype: str):
    """A function ``(obj, stamp_ns, frame_id="") -> bytes`` generated from the fields: the
    header from the arguments, every other field read from ``obj``'s attribute of the same
    name (a float sequence as a list or a 1-D array; strings as str).

    For messages without struct sequences or nested structs besides the header (the
    redlink messages whose core dataclasses name their fields as the message does, e.g.
    ``ResolverState`` from :class:`redlink.redundancy.ResolverStep`).
    """
    top = fields(msgtype)
    if not top or top[0].type != "std_msgs/msg/Header":
        raise TypeError(f"{msgtype}: the generated encoder needs a std_msgs/Header first")
    body = top[1:]
    if any(_is_struct(f.type) or f.count is not None for f in body):
        raise TypeError(f"{msgtype}: no generated encoder for nested structs or fixed arrays")
    env = {"layout": layout, "ENC": ENCAPSULATION, "np": np, "NS": NS, "T": msgtype, "cache": {},
           "strseq": _string_seq}
    pre, key, args = [], ["len(fb) + 1"], ["ENC", "sec", "nsec", "len(fb) + 1", "fb"]
    for i, f in enumerate(body):
        a = f"o.{f.name}"
        if f.type == "string" and not f.seq:
            pre.append(f"    s{i} = {a}.encode()")
            key.append(f"len(s{i}) + 1")
            args += [f"len(s{i}) + 1", f"s{i}"]
        elif f.type == "string":
            pre.append(f"    s{i} = strseq({a})")
            key.append(f"len(s{i})")
            args.append(f"s{i}")
        elif f.seq:
            conv = "bool" if f.type == "bool" else ("int" if PRIMITIVES[f.type][0] in "bBhHiIqQ" else "float")
            pre.append(f"    s{i} = {a}")
            pre.append(f"    s{i} = s{i} if isinstance(s{i}, np.ndarray) else [{conv}(v) for v in s{i}]")
            key.append(f"len(s{i})")
            args += [f"len(s{i})", f"s{i}"]
        else:
            conv = "bool" if f.type == "bool" else ("int" if PRIMITIVES[f.type][0] in "bBhHiIqQ" else "float")
            args.append(f"{conv}({a})")
    src = "\n".join([
        "def encode(o, stamp_ns, frame_id=''):",
        "    sec, nsec = divmod(int(stamp_ns), NS)",
        "    fb = frame_id.encode()",
        *pre,
        f"    k = ({', '.join(key)},)",
        "    s = cache.get(k)",
        "    if s is None:",
        "        if len(cache) >= 4096: cache.clear()",
        "        s = cache[k] = layout(T, k)",
        f"    return s.pack({', '.join(args)})",
    ])
    exec(compile(src, f"<encoder {msgtype}>", "exec"), env)
    fn = env["encode"]
    fn.__doc__ = f"Encode a {msgtype} from the attributes of an object of the same field names."
    fn.source, fn.cache = src, env["cache"]
    return fn


_NAMES: dict = {}
_U32 = struct.Struct("<I")


def _string_seq(names) -> bytes:
    """A string sequence as it sits in the body at a 4-aligned offset: uint32 count, then
    each string (length, bytes, NUL), each length 4-aligned. Cached per tuple of names."""
    key = tuple(names)
    b = _NAMES.get(key)
    if b is None:
        out = bytearray(_U32.pack(len(key)))
        for s in key:
            e = s.encode()
            out += bytes(-len(out) % 4)
            out += _U32.pack(len(e) + 1) + e + b"\0"
        if len(_NAMES) >= 4096:
            _NAMES.clear()
        b = _NAMES[key] = bytes(out)
    return b
