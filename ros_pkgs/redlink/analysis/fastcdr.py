"""Column-wise CDR decoding of whole topics of a rosbag2 + MCAP bag (no per-message objects).

:func:`redlink.analysis.bag.read_bag` turns every message into a rosbags dataclass; for
a one-minute 1 kHz run that is ~300 000 objects and most of ``redlink analyze``'s time.
This module reads the same bytes and decodes, per topic, only the fields asked for,
straight into numpy arrays (one entry per message), with numpy operations over all the
messages of a topic at once:

* **Raw messages.** The bag is opened with rosbags' ``AnyReader`` (its checks, its
  connections and the type definitions it registers from the bag). The serialized
  messages are then located through the public ``mcap`` reader: the summary's chunk
  indexes, the chunks (decompressed and CRC-checked by ``mcap``), the message indexes
  (``(log_time, offset)`` arrays, read with :func:`numpy.frombuffer`), every indexed
  record checked (opcode, channel, length, log time, per-channel counts against the
  file's statistics). If anything does not fit (no index, no statistics, ...), the raw
  messages come from ``AnyReader.messages()`` instead. Either way they are in the order
  ``AnyReader`` yields them. No private attribute of rosbags or mcap is used.
* **Decoding.** The messages of a topic are packed into one buffer, each at an offset
  that is a multiple of 8, so every CDR primitive (aligned to its size relative to the
  start of the payload after the 4-byte encapsulation header) sits at an aligned
  address of the buffer and a field of all messages is one fancy index into a typed
  view. The layout is walked for all messages at once from the message definition
  embedded in the bag: a vector of read positions (one per message) advances over
  strings (uint32 length including the NUL, bytes), sequences (uint32 count, elements;
  struct elements one index at a time over the messages that have it), nested structs
  and fixed arrays, so messages of different sizes and layouts need no special case.
  The walk applies rosbags' own rules (an empty primitive sequence is not padded) and
  its checks (string length and terminator, UTF-8, sequence counts, bounds, at most 3
  trailing bytes), so whatever decodes here decodes there to the same values, bit for
  bit.

:func:`read_columns` returns ``None`` whenever it cannot vouch for the result (not a
complete rosbag2 directory, unknown or mismatched type, a field missing or of another
type, big-endian data, any check failed): the caller then takes the message path, which
also produces its usual errors and notes.

Pure numpy + rosbags + mcap; no rclpy, no ROS message package.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["Column", "Topic", "Spans", "read_columns", "decode_messages", "columns_from_messages", "pack"]

from ..messages import PRIMITIVES

#: CDR size and numpy dtype of each primitive (rosbags' names), from the one schema.
SIZES = {name: size for name, (_code, size, _dtype) in PRIMITIVES.items()}
DTYPES = {name: dtype for name, (_code, _size, dtype) in PRIMITIVES.items()}
_PADS = [b"\0" * k for k in range(8)]
_NODE_BASE, _NODE_NAME, _NODE_ARRAY, _NODE_SEQUENCE = 1, 2, 3, 4


class _Bail(Exception):
    """The fast path cannot vouch for the result: use the message path."""


# ----------------------------------------------------------------------------- results

@dataclass
class Column:
    """One field of every message of a topic (or of those that have it).

    ``kind``: ``"float64"`` (a primitive), ``"float64[]"`` (a primitive sequence),
    ``"float64[3]"`` (a fixed array), ``"string"``, ``"[]"`` / ``"string[]"`` (the
    element count of a struct / string sequence). ``rows``: indices of the messages that
    have the field (``None``: all; fields inside a struct sequence exist only where the
    sequence is long enough). ``values``: (M,) for primitives and counts, (M, width) for
    sequences (padded with NaN / 0 / False beyond ``counts``) and fixed arrays.
    Strings keep their byte ranges; :meth:`text` decodes one.
    """

    kind: str
    rows: np.ndarray | None
    values: np.ndarray | None = None
    counts: np.ndarray | None = None
    _buf: Any = field(default=None, repr=False)
    _starts: np.ndarray | None = field(default=None, repr=False)
    _lengths: np.ndarray | None = field(default=None, repr=False)

    def text(self, i: int) -> str:
        """The string of entry ``i`` (as rosbags decodes it)."""
        a, n = int(self._starts[i]), int(self._lengths[i])
        return bytes(self._buf[a: a + n]).decode()


@dataclass
class Topic:
    """The decoded messages of one topic, in the order rosbags' reader yields them."""

    msgtype: str
    log_times: np.ndarray                          #: (N,) int64, bag (log) time in ns
    columns: dict[str, Column] = field(default_factory=dict)
    messages: list | None = None                   #: [(t_ns, msg)] where objects were asked for

    @property
    def size(self) -> int:
        return int(self.log_times.size)


# ----------------------------------------------------------------------------- packing

@dataclass
class Packed:
    """Messages packed into one buffer, each starting at a multiple of 8."""

    buf: Any                #: bytes or a uint8 array
    u8: np.ndarray
    base: np.ndarray        #: (N,) offset of each payload (after the 4-byte header): 4 mod 8
    size: np.ndarray        #: (N,) payload length
    _views: dict = field(default_factory=dict, repr=False)

    def view(self, dtype: np.dtype) -> tuple[np.ndarray, int]:
        """A typed view of the buffer and the byte offset it starts at.

        Items of size 8 are at 4 mod 8 in the buffer (payload start 4 mod 8, offset in
        the payload 0 mod 8); smaller ones at multiples of their size.
        """
        got = self._views.get(dtype)
        if got is None:
            shift = 4 if dtype.itemsize == 8 else 0
            got = (np.frombuffer(self.buf, dtype=dtype, offset=shift,
                                 count=(len(self.buf) - shift) // dtype.itemsize), shift)
            self._views[dtype] = got
        return got

    def gather(self, dtype: np.dtype, at: np.ndarray) -> np.ndarray:
        """Values of ``dtype`` at the (aligned) buffer offsets ``at`` (any shape)."""
        v, shift = self.view(dtype)
        return v[(at - shift) // dtype.itemsize]


@dataclass
class Spans:
    """Serialized messages as byte ranges of one buffer (no per-message objects)."""

    src: Any                #: bytes-like
    starts: np.ndarray      #: (N,) int64 offset of each message (its CDR header) in ``src``
    lengths: np.ndarray     #: (N,) int64
    #: Every start a multiple of 8 and 8 readable bytes after each message's last word:
    #: ``src`` is already a :class:`Packed` layout (no copy needed).
    aligned: bool = False

    def __len__(self) -> int:
        return int(self.starts.size)

    def items(self) -> list[bytes]:
        m = memoryview(self.src)
        return [bytes(m[a: a + n]) for a, n in zip(self.starts.tolist(), self.lengths.tolist())]


def pack(raws) -> Packed:
    """Pack serialized CDR messages (with their 4-byte header) into one buffer.

    ``raws``: a list of bytes-like objects, or :class:`Spans` (used as they are when
    ``aligned``: the bag reader lays them out so). Raises ``_Bail`` unless every message
    is little-endian CDR (header ``00 01``).
    """
    if isinstance(raws, Spans) and raws.aligned:
        u8 = np.frombuffer(raws.src, dtype=np.uint8)
        packed = Packed(raws.src, u8, raws.starts + 4, raws.lengths - 4)
    else:   # a list, or byte ranges at any offset (one copy each)
        packed = _pack_list(raws.items() if isinstance(raws, Spans) else raws)
    n = packed.base.size
    if n and packed.size.min() < 0:
        raise _Bail("message shorter than its CDR header")
    if n and not ((packed.u8[packed.base - 4] == 0).all() and (packed.u8[packed.base - 3] == 1).all()):
        raise _Bail("not little-endian CDR")
    return packed


def _pack_list(raws: list) -> Packed:
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=len(raws))
    padded = (lengths + 7) & ~7
    starts = np.zeros(lengths.size, dtype=np.int64)
    if lengths.size > 1:
        np.cumsum(padded[:-1], out=starts[1:])
    pads = (padded - lengths).tolist()
    parts: list = []
    append = parts.append
    for raw, p in zip(raws, pads):
        append(raw)
        if p:
            append(_PADS[p])
    append(b"\0" * 8)                  # slack: a 4- or 8-byte read at the very end
    buf = b"".join(parts)
    return Packed(buf, np.frombuffer(buf, dtype=np.uint8), starts + 4, lengths - 4)


# ----------------------------------------------------------------------------- the walk

def _align(pos: np.ndarray, a: int) -> np.ndarray:
    return pos if a == 1 else (pos + (a - 1)) & -a


class _Walker:
    """Walks one message type over all packed messages at once, recording wanted fields."""

    def __init__(self, packed: Packed, fielddefs: Mapping[str, Any], wanted: Mapping[str, str],
                 max_sequence_length: int):
        self.p = packed
        self.fielddefs = fielddefs
        self.wanted = wanted
        self.max_seq = max_sequence_length
        self.u4 = packed.view(np.dtype("<u4"))[0]
        self.found: dict[str, tuple] = {}
        self.strings: list[tuple[np.ndarray, np.ndarray]] = []
        self.top = np.arange(packed.size.size, dtype=np.int64)
        self._rows: tuple = (self.top, packed.size, packed.base)

    def _size_base(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Payload sizes and buffer offsets of ``rows`` (cached for the last rows asked)."""
        if rows is not self._rows[0]:
            self._rows = (rows, self.p.size[rows], self.p.base[rows])
        return self._rows[1], self._rows[2]

    # -- checks and reads
    def _check(self, ok: np.ndarray, what: str) -> None:
        if not bool(np.all(ok)):
            raise _Bail(what)

    def _u32(self, at: np.ndarray) -> np.ndarray:
        return self.u4[at // 4].astype(np.int64)

    def _record(self, path: str, kind: str, rows: np.ndarray, **data) -> None:
        want = self.wanted.get(path)
        if want is None:
            return
        want = want.rstrip("?")
        if want != kind:
            raise _Bail(f"{path} is {kind}, expected {want}")
        if path in self.found:
            raise _Bail(f"{path} twice")
        self.found[path] = (kind, rows, data)

    # -- fields
    def walk(self, typename: str, rows: np.ndarray, pos: np.ndarray, prefix: str) -> np.ndarray:
        fd = self.fielddefs.get(typename)
        if fd is None:
            raise _Bail(f"no definition of {typename}")
        for fname, desc in fd[1]:
            pos = self.field(desc, rows, pos, prefix + fname)
        return pos

    def field(self, desc, rows: np.ndarray, pos: np.ndarray, path: str) -> np.ndarray:
        node, arg = int(desc[0]), desc[1]
        if node == _NODE_NAME:
            return self.walk(arg, rows, pos, path + ".")
        size, base = self._size_base(rows)
        if node == _NODE_BASE:
            t = arg[0]
            if t == "string":
                return self.string(rows, pos, path)
            s = SIZES.get(t)
            if s is None:
                raise _Bail(f"unsupported type {t}")
            pos = _align(pos, s)
            end = pos + s
            self._check(end <= size, "message too short")
            self._record(path, t, rows, at=base + pos)
            return end
        if node == _NODE_ARRAY:
            sub, n = arg
            if int(sub[0]) == _NODE_BASE and sub[1][0] != "string":
                t = sub[1][0]
                s = SIZES.get(t)
                if s is None:
                    raise _Bail(f"unsupported type {t}")
                pos = _align(pos, s)
                end = pos + n * s
                self._check(end <= size, "message too short")
                self._record(path, f"{t}[{n}]", rows, at=base + pos, n=n)
                return end
            for k in range(n):
                pos = self.field(sub, rows, pos, f"{path}.{k}")
            return pos
        if node != _NODE_SEQUENCE:
            raise _Bail(f"unsupported node {node}")
        sub = arg[0]
        pos = _align(pos, 4)
        self._check(pos + 4 <= size, "message too short")
        count = self._u32(base + pos)
        pos = pos + 4
        if int(sub[0]) == _NODE_BASE:
            t = sub[1][0]
            minimum = 5 if t == "string" else SIZES.get(t)
            if minimum is None:
                raise _Bail(f"unsupported type {t}")
        else:
            minimum = 1
        self._check((pos + count * minimum <= size) & (count <= self.max_seq),
                    "invalid sequence length")
        if int(sub[0]) == _NODE_BASE and sub[1][0] != "string":
            s = SIZES[sub[1][0]]
            if s > 4:          # rosbags pads before the elements only if there are any
                pos = np.where(count > 0, _align(pos, s), pos)
            end = pos + count * s
            self._check(end <= size, "message too short")
            self._record(path, f"{sub[1][0]}[]", rows, at=base + pos, count=count)
            return end
        self._record(path, "string[]" if int(sub[0]) == _NODE_BASE else "[]", rows, count=count)
        kmax = int(count.max()) if count.size else 0
        pos = pos.copy()
        for k in range(kmax):
            sel = count > k
            if bool(sel.all()):
                pos = self.field(sub, rows, pos, f"{path}.{k}")
            else:
                pos[sel] = self.field(sub, rows[sel], pos[sel], f"{path}.{k}")
        return pos

    def string(self, rows: np.ndarray, pos: np.ndarray, path: str) -> np.ndarray:
        size, base = self._size_base(rows)
        pos = _align(pos, 4)
        self._check(pos + 4 <= size, "message too short")
        length = self._u32(base + pos)
        end = pos + 4 + length
        self._check((length >= 1) & (end <= size), "invalid string length")
        self._check(self.p.u8[base + end - 1] == 0, "missing string terminator")
        starts, lens = base + pos + 4, length - 1
        self.strings.append((starts, lens))
        self._record(path, "string", rows, starts=starts, lengths=lens)
        return end

    # -- after the walk
    def check_strings(self) -> None:
        """Every string must decode as UTF-8 (rosbags decodes them all).

        All-ASCII strings are valid; those with a byte >= 0x80 are decoded one by one.
        A string field of one length in every message is one 2-D gather.
        """
        suspects: list[tuple[np.ndarray, np.ndarray]] = []
        u8 = self.p.u8
        for starts, lens in self.strings:
            if not lens.size:
                continue
            lo, hi = int(lens.min()), int(lens.max())
            if hi == 0:
                continue
            if lo == hi:
                high = (u8[starts[:, None] + np.arange(hi, dtype=np.int64)] >= 0x80).any(axis=1)
            else:
                ends = np.cumsum(lens)
                total = int(ends[-1])
                at = np.arange(total, dtype=np.int64) + np.repeat(starts - (ends - lens), lens)
                flags = u8[at] >= 0x80
                high = np.zeros(lens.size, dtype=bool)
                high[np.repeat(np.arange(lens.size), lens)[flags]] = True
            if high.any():
                suspects.append((starts[high], lens[high]))
        buf = self.p.buf
        for starts, lens in suspects:
            for a, n in zip(starts.tolist(), lens.tolist()):
                try:
                    bytes(buf[a: a + n]).decode()
                except UnicodeDecodeError:
                    raise _Bail("string is not UTF-8") from None

    def column(self, path: str) -> Column:
        kind, rows, data = self.found[path]
        out_rows = None if rows is self.top else rows
        if kind == "string":
            return Column(kind, out_rows, _buf=self.p.buf, _starts=data["starts"],
                          _lengths=data["lengths"])
        if kind in ("[]", "string[]"):
            return Column(kind, out_rows, values=data["count"], counts=data["count"])
        if "count" in data:                               # primitive sequence
            dtype = DTYPES[kind[:-2]]
            count = data["count"]
            width = int(count.max()) if count.size else 0
            lane = np.arange(width, dtype=np.int64) * dtype.itemsize
            if bool((count == width).all()):
                values = self.p.gather(dtype, data["at"][:, None] + lane)
            else:
                inside = lane[None, :] < (count[:, None] * dtype.itemsize)
                at = np.where(inside, data["at"][:, None] + lane, 4 if dtype.itemsize == 8 else 0)
                values = self.p.gather(dtype, at)
                values[~inside] = np.nan if dtype.kind == "f" else 0
            return Column(kind, out_rows, values=values, counts=count)
        if "n" in data:                                   # fixed array
            dtype = DTYPES[kind.split("[")[0]]
            lane = np.arange(data["n"], dtype=np.int64) * dtype.itemsize
            return Column(kind, out_rows, values=self.p.gather(dtype, data["at"][:, None] + lane))
        return Column(kind, out_rows, values=self.p.gather(DTYPES[kind], data["at"]))


def decode_messages(raws: list, msgtype: str, fielddefs: Mapping[str, Any],
                    wanted: Mapping[str, str], max_sequence_length: int = 2**32 - 1
                    ) -> dict[str, Column]:
    """Decode the fields ``wanted`` (``{path: kind}``) of serialized messages of ``msgtype``.

    ``fielddefs``: a rosbags typestore's ``fielddefs`` (every type ``msgtype`` uses).
    Paths are dotted field names; an element of a sequence or array is its index
    (``points.0.positions``); a kind ending in ``?`` is optional (no column when the bag's
    definition lacks the field: a field added to the .msg after the bag was recorded). Raises ``ValueError`` when the messages cannot be decoded
    exactly as rosbags would, or a wanted field is missing or of another kind.
    """
    try:
        packed = pack(raws)
        n = len(raws)
        walker = _Walker(packed, fielddefs, wanted, max_sequence_length)
        pos = walker.walk(msgtype, walker.top, np.zeros(n, dtype=np.int64), "")
        # rosbags: at most 3 bytes may follow the last field
        walker._check(packed.size - pos <= 3, "CDR message size mismatch")
        walker.check_strings()
        cols = {}
        for p, kind in wanted.items():
            optional, kind = kind.endswith("?"), kind.rstrip("?")
            if p in walker.found:
                cols[p] = walker.column(p)
            elif _path_exists(msgtype, fielddefs, p, kind):
                # inside a struct sequence no message is long enough to reach
                cols[p] = _empty_column(kind)
            elif not optional:         # "kind?": a field older bags' definitions may lack
                raise _Bail(f"{msgtype} has no field {p} of kind {kind}")
        return cols
    except _Bail as exc:
        raise ValueError(str(exc)) from None


_ABSENT = object()


def columns_from_messages(messages: list, wanted: Mapping[str, str]) -> dict[str, Column]:
    """The columns :func:`decode_messages` gives, from messages already decoded (rosbags'
    or the mcap reader's objects, the reader of a truncated bag or a bare ``.mcap``): the
    one form in which every reader hands a topic to the analysis, so that one computation
    turns it into a run (:func:`redlink.analysis.loaders.load_bag`). Same paths, kinds,
    ``rows`` (``None`` for a top-level field; the messages that reach it inside a struct
    sequence) and padding; a field the messages lack is no column when its kind ends in
    ``?``, else ``ValueError``."""
    n = len(messages)
    cols: dict[str, Column] = {}
    for path, kind in wanted.items():
        optional, kind = kind.endswith("?"), kind.rstrip("?")
        parts = path.split(".")
        rows, vals = [], []
        lacking = False
        for i, m in enumerate(messages):
            v = m
            for part in parts:
                if part.isdigit():
                    if int(part) >= len(v):
                        v = _ABSENT
                        break
                    v = v[int(part)]
                elif hasattr(v, part):
                    v = getattr(v, part)
                else:
                    lacking = True
                    break
            if lacking:
                break
            if v is not _ABSENT:
                rows.append(i)
                vals.append(v)
        if lacking:
            if optional:
                continue
            raise ValueError(f"a message has no field {path}")
        out_rows = None if not any(part.isdigit() for part in parts) else np.array(rows, dtype=np.int64)
        if not vals:
            cols[path] = _empty_column(kind)
            if out_rows is None:
                cols[path].rows = None
            continue
        if kind == "string":
            data = [str(v).encode() for v in vals]
            lengths = np.array([len(b) for b in data], dtype=np.int64)
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
            cols[path] = Column(kind, out_rows, _buf=b"".join(data), _starts=starts, _lengths=lengths)
        elif kind in ("[]", "string[]"):
            count = np.array([len(v) for v in vals], dtype=np.int64)
            cols[path] = Column(kind, out_rows, values=count, counts=count)
        elif kind.endswith("[]"):
            dtype = DTYPES[kind[:-2]]
            arrays = [np.asarray(v, dtype=dtype).reshape(-1) for v in vals]
            count = np.array([a.size for a in arrays], dtype=np.int64)
            width = int(count.max()) if count.size else 0
            values = np.full((len(arrays), width), np.nan if dtype.kind == "f" else 0, dtype=dtype)
            for r, a in enumerate(arrays):
                values[r, :a.size] = a
            cols[path] = Column(kind, out_rows, values=values, counts=count)
        elif "[" in kind:
            dtype = DTYPES[kind.split("[")[0]]
            cols[path] = Column(kind, out_rows, values=np.array([np.asarray(v, dtype=dtype) for v in vals]))
        else:
            cols[path] = Column(kind, out_rows, values=np.array(vals, dtype=DTYPES[kind]))
    return cols


def _empty_column(kind: str) -> Column:
    rows = np.zeros(0, dtype=np.int64)
    if kind == "string":
        return Column(kind, rows, _buf=b"", _starts=rows, _lengths=rows)
    base = kind.split("[")[0]
    dtype = DTYPES.get(base, np.dtype(np.int64))
    if kind.endswith("[]") and kind not in ("[]", "string[]"):
        return Column(kind, rows, values=np.zeros((0, 0), dtype=dtype), counts=rows)
    if kind in ("[]", "string[]"):
        return Column(kind, rows, values=rows, counts=rows)
    return Column(kind, rows, values=np.zeros(0, dtype=dtype))


def _path_exists(msgtype: str, fielddefs: Mapping[str, Any], path: str, kind: str) -> bool:
    """Does ``path`` name a field of ``kind`` in ``msgtype`` (statically)?"""
    parts = path.split(".")
    desc: Any = (_NODE_NAME, msgtype)
    for part in parts:
        node = int(desc[0])
        if node == _NODE_NAME:
            fd = fielddefs.get(desc[1])
            if fd is None:
                return False
            desc = dict(fd[1]).get(part)
            if desc is None:
                return False
        elif node in (_NODE_SEQUENCE, _NODE_ARRAY) and part.isdigit():
            desc = desc[1][0]
        else:
            return False
    node = int(desc[0])
    if node == _NODE_BASE:
        return kind == desc[1][0] or (kind == "string" and desc[1][0] == "string")
    if node == _NODE_SEQUENCE:
        sub = desc[1][0]
        if int(sub[0]) == _NODE_BASE:
            return kind == ("string[]" if sub[1][0] == "string" else f"{sub[1][0]}[]")
        return kind == "[]"
    if node == _NODE_ARRAY:
        sub, n = desc[1]
        return int(sub[0]) == _NODE_BASE and kind == f"{sub[1][0]}[{n}]"
    return False


# ----------------------------------------------------------------------------- raw messages

def _raw_from_indexes(files: list[Path], conns) -> dict[str, tuple[np.ndarray, Any]] | None:
    """Raw messages per topic through the MCAP summary and message indexes; None if the
    files lack them (then :func:`_raw_from_reader`).

    Public ``mcap`` API only: the summary (channels, chunk indexes, statistics), each
    chunk through :class:`mcap.records.Chunk` and ``get_chunk_data_stream`` (which
    decompresses and checks the CRC), each channel's MessageIndex record through
    :class:`mcap.data_stream.ReadDataStream`. The index entries (log time, offset) are read
    with one :func:`numpy.frombuffer` per record, and every indexed Message record is
    checked against its entry (opcode, channel, length, log time) and the per-channel
    counts against the statistics. The order is rosbags': files one after the other; in a
    file by log time, ties by chunk then by position in the chunk.

    The wanted messages are copied out of each chunk as it is read, each to a multiple of
    8 in one buffer for all topics (the :class:`Packed` layout, so :func:`pack` needs no
    second copy), and the chunk is dropped: a 1000-link arm's 10 s bag is 1.7 GB of
    records, and holding them all and joining them into one buffer took 16 of 35 s here
    (memory this machine hands out slowly). The buffer is reserved at the chunks'
    uncompressed size, which bounds the padded messages (each record has 31 bytes of
    header); what is not written is never touched.
    """
    try:
        from mcap.data_stream import ReadDataStream
        from mcap.opcode import Opcode
        from mcap.reader import make_reader
        from mcap.records import Chunk
        from mcap.stream_reader import get_chunk_data_stream
    except ImportError:
        return None
    by_topic = {(c.topic, c.msgtype): c for c in conns}
    parts: dict[str, list] = {c.topic: [] for c in conns}
    summaries = []
    for path in files:
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            return None
        summaries.append(summary)
    capacity = sum(ci.uncompressed_size for sm in summaries for ci in sm.chunk_indexes) + 16
    dest = np.empty(capacity, dtype=np.uint8)     # pages are touched only where written
    at = 0                                        # next free offset in dest (a multiple of 8)
    for fi, (path, summary) in enumerate(zip(files, summaries)):
        with path.open("rb") as fh:
            wanted = {}
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                conn = by_topic.get((ch.topic, schema.name if schema else ""))
                if conn is not None:
                    wanted[cid] = conn.topic
            expected = summary.statistics.channel_message_counts
            found = dict.fromkeys(wanted, 0)
            for ci in summary.chunk_indexes:
                cids = [cid for cid in wanted if cid in ci.message_index_offsets]
                if not cids:
                    continue
                fh.seek(ci.chunk_start_offset + 9)                 # after the opcode and length
                chunk = Chunk.read(ReadDataStream(fh))
                if chunk.compression:                      # decompressed and CRC-checked by mcap
                    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
                    records = stream.read(size) if size else b""
                else:                                      # the same check, without a copy
                    records = chunk.data
                    if chunk.uncompressed_crc and zlib.crc32(records) != chunk.uncompressed_crc:
                        return None
                u8 = np.frombuffer(records, dtype=np.uint8)
                for cid in cids:
                    fh.seek(ci.message_index_offsets[cid])
                    ds = ReadDataStream(fh)
                    if ds.read1() != Opcode.MESSAGE_INDEX:
                        return None
                    ds.read8()
                    if ds.read2() != cid:
                        return None
                    nbytes = ds.read4()
                    if nbytes % 16:
                        return None
                    pairs = np.frombuffer(ds.read(nbytes), dtype="<u8").reshape(-1, 2).astype(np.int64) \
                        if nbytes else np.zeros((0, 2), dtype=np.int64)
                    times, offs = pairs[:, 0], pairs[:, 1]
                    found[cid] += offs.size
                    if offs.size and (offs.min() < 0 or offs.max() + 31 > len(records)
                                      or np.unique(offs).size != offs.size):
                        return None
                    # a Message record: opcode, uint64 length, uint16 channel, uint32 sequence,
                    # uint64 log time, uint64 publish time, then the data
                    if not (u8[offs] == Opcode.MESSAGE).all():
                        return None
                    head = u8[offs[:, None] + np.arange(1, 31)]
                    rec_len = head[:, 0:8].copy().view("<u8")[:, 0].astype(np.int64)
                    chan = head[:, 8:10].copy().view("<u2")[:, 0]
                    log = head[:, 14:22].copy().view("<u8")[:, 0].astype(np.int64)
                    if not ((chan == cid).all() and (rec_len >= 22).all()
                            and (offs + 9 + rec_len <= len(records)).all() and (log == times).all()):
                        return None
                    keep = (log >= ci.message_start_time) & (log <= ci.message_end_time)
                    k = int(keep.sum())
                    lengths = rec_len[keep] - 22
                    placed = np.empty(k, dtype=np.int64)
                    for j, (a, n) in enumerate(zip((offs[keep] + 31).tolist(), lengths.tolist())):
                        dest[at: at + n] = u8[a: a + n]
                        placed[j] = at
                        at += (n + 7) & ~7
                    parts[wanted[cid]].append((np.full(k, fi), log[keep], np.full(k, ci.chunk_start_offset),
                                               offs[keep], placed, lengths))
                del u8, records
            for cid, n in found.items():
                if n != expected.get(cid, 0):
                    return None
    dest[at: at + 16] = 0          # slack: the last message's last word, and one more read
    src = dest[: at + 16]
    out: dict[str, tuple[np.ndarray, Any]] = {}
    for topic, plist in parts.items():
        if not plist:
            out[topic] = (np.zeros(0, dtype=np.int64), [])
            continue
        fis, log, cofs, offs, starts, lengths = (np.concatenate([p[i] for p in plist]) for i in range(6))
        order = np.lexsort((offs, cofs, log, fis))
        out[topic] = (log[order], Spans(src, starts[order], lengths[order], aligned=True))
    return out


def _compressed(meta: Path) -> bool:
    """Whether rosbag2 compressed every message on its own (``compression_mode``)."""
    import yaml

    info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
    return bool(info.get("compression_mode"))


def _raw_from_reader(reader, conns) -> dict[str, tuple[np.ndarray, list]]:
    times: dict[str, list] = {c.topic: [] for c in conns}
    raws: dict[str, list] = {c.topic: [] for c in conns}
    for conn, t_ns, raw in reader.messages(connections=conns):
        times[conn.topic].append(t_ns)
        raws[conn.topic].append(raw)
    return {t: (np.array(times[t], dtype=np.int64), raws[t]) for t in times}


# ----------------------------------------------------------------------------- entry point

def read_columns(path: str | Path, spec: Mapping[str, tuple[str, Mapping[str, str] | None]],
                 *, use_indexes: bool = True) -> dict[str, Topic] | None:
    """Decode topics of a complete rosbag2 + MCAP bag column-wise.

    Parameters
    ----------
    path
        The bag directory (``metadata.yaml`` and complete ``.mcap`` files; anything else,
        e.g. a truncated recording or a bare ``.mcap`` file, gives ``None``).
    spec
        ``{topic: (msgtype, {field path: kind})}``; a ``None`` field map asks for the
        messages as rosbags objects instead (for small topics such as ``/diagnostics``).
    use_indexes
        Locate the messages through the MCAP message indexes (default) or iterate
        ``AnyReader.messages()``.

    Returns
    -------
    dict or None
        ``{topic: Topic}`` for every topic of ``spec`` present in the bag (possibly with
        no messages), or ``None`` if the bag cannot be read this way (then read it with
        :func:`redlink.analysis.bag.read_bag`).
    """
    from .bag import _bag_files, _mcap_problem

    path = Path(path)
    try:
        if not path.is_dir():
            return None
        _meta, files = _bag_files(path, need_metadata=True)
        if any(_mcap_problem(f) for f in files):
            return None
        from rosbags.highlevel import AnyReader

        with AnyReader([path]) as reader:
            conns = [c for c in reader.connections if c.topic in spec]
            types: dict[str, set] = {}
            for c in conns:
                types.setdefault(c.topic, set()).add(c.msgtype)
            for topic, ts in types.items():
                if ts != {spec[topic][0]}:
                    return None
            # per-message compression (metadata.yaml): the reader decompresses, not the index path
            raw = _raw_from_indexes(files, conns) if use_indexes and not _compressed(_meta) else None
            if raw is None:
                raw = _raw_from_reader(reader, conns)
            store = reader.typestore
            out: dict[str, Topic] = {}
            for topic in types:
                msgtype, wanted = spec[topic]
                log_times, raws = raw.get(topic, (np.zeros(0, dtype=np.int64), []))
                if wanted is None:
                    items = raws.items() if isinstance(raws, Spans) else raws
                    msgs = [(int(t), reader.deserialize(bytes(r), msgtype))
                            for t, r in zip(log_times.tolist(), items)]
                    out[topic] = Topic(msgtype, log_times, messages=msgs)
                else:
                    cols = decode_messages(raws, msgtype, store.fielddefs, wanted,
                                           getattr(store, "max_sequence_length", 2**32 - 1))
                    out[topic] = Topic(msgtype, log_times, columns=cols)
            return out
    except Exception:
        return None
