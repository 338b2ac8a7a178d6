"""Reading redlink bags (rosbag2 directories with MCAP storage) with no ROS install.

Pure Python: ``rosbags`` and ``mcap`` / ``mcap-ros2-support`` only, never rclpy. Two
independent readers decode the same bag, so a test can cross-check them:

- :func:`read_bag` uses ``rosbags.highlevel.AnyReader``; the message types are
  registered from the definitions embedded in the bag, so custom ``redlink_msgs``
  decode without the package being installed.
- :func:`read_bag_mcap` uses ``mcap`` with ``mcap_ros2.decoder.DecoderFactory``
  (schemas embedded in the ``.mcap`` file); it does not need ``metadata.yaml``.

Both return ``{topic: [(t_ns, msg), ...]}`` with ``t_ns`` the bag (log) timestamp in
nanoseconds, in time order. Problems raise :class:`BagError` whose message names the
file and what is wrong.

A run killed with SIGKILL leaves no ``metadata.yaml`` and an ``.mcap`` without its
summary and footer, possibly cut inside a record. ``recover=True`` reads the file
sequentially (MCAP records are length-prefixed, so the stream can be followed up to
the cut, as mcap's non-seeking reader does), salvages the complete messages of a cut,
uncompressed chunk, and emits a :class:`BagTruncatedWarning` saying what was skipped.

The module also builds message definitions the way rosbag2 does (the installed
``.msg`` texts with their comments, dependencies appended after ``MSG:`` separators),
used by the recorder so that the unit comments of every field travel inside each bag.
"""

from __future__ import annotations

import io
import os
import struct
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

__all__ = [
    "BagError",
    "BagTruncatedWarning",
    "MessageDefinition",
    "bag_summary",
    "find_msg_file",
    "installed_typestore",
    "message_definition",
    "msg_search_prefixes",
    "read_bag",
    "read_bag_mcap",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
MSGDEF_SEPARATOR = "=" * 80 + "\n"

Messages = dict[str, list[tuple[int, Any]]]


class BagError(Exception):
    """A bag is missing, incomplete or unreadable; the message names the file and why."""


class BagTruncatedWarning(UserWarning):
    """A truncated bag was read partially; the message says what was skipped."""


# --------------------------------------------------------------------------- message definitions

def msg_search_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>/msg/<Type>.msg``.

    The entries of ``AMENT_PREFIX_PATH`` then ``sys.prefix`` (the venv is the ROS
    prefix with the PyPI wheels), without duplicates.
    """
    seen: list[Path] = []
    for entry in [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]:
        if entry and Path(entry) not in seen:
            seen.append(Path(entry))
    return seen


def _split_type(msgtype: str) -> tuple[str, str, str]:
    parts = msgtype.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"message type {msgtype!r} is not of the form 'pkg/msg/Name'")


def find_msg_file(msgtype: str, prefixes: Iterable[Path] | None = None) -> Path | None:
    """Installed ``.msg`` file of ``msgtype`` ('pkg/msg/Name'), or None if not found."""
    pkg, kind, name = _split_type(msgtype)
    for prefix in msg_search_prefixes() if prefixes is None else prefixes:
        candidate = Path(prefix) / "share" / pkg / kind / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def _referenced_types(typesdict: dict) -> set[str]:
    """Message type names referenced by the fields of every type in a rosbags Typesdict."""
    from rosbags.typesys.base import Nodetype

    found: set[str] = set()

    def walk(node: tuple) -> None:
        kind, arg = node
        if kind == Nodetype.NAME:
            found.add(arg)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            walk(arg[0])

    for _consts, fields in typesdict.values():
        for _name, node in fields:
            walk(node)
    return found


@dataclass(frozen=True)
class MessageDefinition:
    """A message definition as rosbag2 stores it: text, format and type hash."""

    msgtype: str
    text: str            #: ros2msg text: the type's .msg, then 'MSG: pkg/Name' sections
    rihs01: str          #: RIHS01 type hash computed from ``text``
    types: dict = field(repr=False, default_factory=dict)  #: rosbags Typesdict of all types
    from_installed_files: bool = True  #: False when rebuilt from a typestore (no comments)


def message_definition(msgtype: str, prefixes: Iterable[Path] | None = None,
                       fallback_typestore: Any = None) -> MessageDefinition:
    """Definition of ``msgtype`` built from the installed ``.msg`` files, with comments.

    The format is rosbag2's ``ros2msg`` concatenation: the main ``.msg`` text, then for
    every (transitive) dependency a line of 80 ``=``, ``MSG: pkg/Name`` and its text.
    The RIHS01 hash is computed by rosbags from that very text, so ``AnyReader``'s
    consistency check accepts it.

    If a ``.msg`` file is missing and ``fallback_typestore`` knows the type, the
    definition is rebuilt from the typestore (without comments).

    Raises
    ------
    BagError
        When the type (or one of its dependencies) is neither installed nor known.
    """
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores

    prefixes = list(msg_search_prefixes() if prefixes is None else prefixes)
    order: list[str] = []
    texts: dict[str, str] = {}
    types: dict = {}
    missing: list[str] = []

    def visit(name: str) -> None:
        if name in texts or name in missing:
            return
        path = find_msg_file(name, prefixes)
        if path is None:
            missing.append(name)
            return
        text = path.read_text(encoding="utf-8")
        texts[name] = text
        order.append(name)
        parsed = get_types_from_msg(text, name)
        types.update(parsed)
        for dep in sorted(_referenced_types(parsed)):
            visit(dep)

    visit(msgtype)
    if missing:
        if fallback_typestore is not None and msgtype in fallback_typestore.fielddefs:
            text, _ = fallback_typestore.generate_msgdef(msgtype, ros_version=2)
            parsed = get_types_from_msg(text, msgtype)
            store = get_typestore(Stores.EMPTY)
            store.register(parsed)
            return MessageDefinition(msgtype, text, store.hash_rihs01(msgtype), parsed,
                                     from_installed_files=False)
        where = ", ".join(str(p) for p in prefixes) or "(none)"
        raise BagError(f"no message definition for {', '.join(missing)} (needed by "
                       f"{msgtype}): no share/<pkg>/msg/<Name>.msg under {where}")

    parts = []
    for i, name in enumerate(order):
        body = texts[name] if texts[name].endswith("\n") else texts[name] + "\n"
        if i == 0:
            parts.append(body)
        else:
            pkg, _kind, short = _split_type(name)
            parts.append(f"{MSGDEF_SEPARATOR}MSG: {pkg}/{short}\n{body}")
    text = "".join(parts)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, msgtype))
    return MessageDefinition(msgtype, text, store.hash_rihs01(msgtype), types)


def installed_typestore(packages: Iterable[str] = ("redlink_msgs",),
                        prefixes: Iterable[Path] | None = None):
    """A rosbags ROS 2 Jazzy typestore extended with the installed ``packages``' messages.

    Reads every ``share/<pkg>/msg/*.msg`` found (first prefix that has the package).
    A package that is not installed is skipped silently: bags carry their own
    definitions, so reading never depends on this.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    prefixes = list(msg_search_prefixes() if prefixes is None else prefixes)
    typs: dict = {}
    for pkg in packages:
        for prefix in prefixes:
            msgdir = Path(prefix) / "share" / pkg / "msg"
            if msgdir.is_dir():
                for path in sorted(msgdir.glob("*.msg")):
                    typs.update(get_types_from_msg(path.read_text(encoding="utf-8"),
                                                   f"{pkg}/msg/{path.stem}"))
                break
    new = {k: v for k, v in typs.items() if k not in store.fielddefs}
    if new:
        store.register(new)
    return store


# --------------------------------------------------------------------------- locating files

def _bag_files(path: Path, need_metadata: bool) -> tuple[Path | None, list[Path]]:
    """Return (metadata.yaml or None, [.mcap files]) of a bag directory or an .mcap file."""
    if not path.exists():
        raise BagError(f"bag {path}: no such file or directory")
    if path.is_file():
        if need_metadata:
            raise BagError(f"bag {path}: expected a rosbag2 directory (with metadata.yaml), "
                           f"got a file; use read_bag_mcap() for a bare .mcap file")
        return None, [path]
    meta = path / "metadata.yaml"
    if meta.is_file():
        import yaml

        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            rel = info.get("relative_file_paths") or []
            storage = info.get("storage_identifier", "")
        except Exception as exc:
            raise BagError(f"bag {path}: unreadable {meta}: {exc}") from None
        if storage and storage != "mcap":
            raise BagError(f"bag {path}: storage '{storage}' in {meta}; only mcap is supported")
        files = [path / r for r in rel]
        for f in files:
            if not f.is_file():
                raise BagError(f"bag {path}: {meta} lists {f.name}, which does not exist")
        return meta, files
    files = sorted(path.glob("*.mcap"))
    if need_metadata:
        hint = (f"; the recording did not close cleanly ({', '.join(f.name for f in files)} "
                f"present): read_bag(..., recover=True) reads what was written") if files else ""
        raise BagError(f"bag {path}: missing metadata.yaml{hint}")
    if not files:
        raise BagError(f"bag {path}: no metadata.yaml and no .mcap file in the directory")
    return None, files


def _mcap_problem(f: Path) -> str | None:
    """None if ``f`` looks like a complete MCAP file, else what is wrong with it."""
    size = f.stat().st_size
    if size == 0:
        return "is empty (0 bytes)"
    with f.open("rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC[: len(head)] or len(head) < len(MCAP_MAGIC):
            if head == MCAP_MAGIC[: len(head)]:
                return f"is truncated ({size} bytes, shorter than the MCAP magic)"
            return f"is not an MCAP file (starts with {head!r})"
        if size < 2 * len(MCAP_MAGIC):
            return f"is truncated ({size} bytes: header magic only)"
        fh.seek(size - len(MCAP_MAGIC))
        if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return (f"is truncated ({size} bytes, no MCAP footer/closing magic: the recording "
                    f"was probably killed before it closed the file)")
    return None


# --------------------------------------------------------------------------- tolerant scan

@dataclass
class _Scan:
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    messages: list = field(default_factory=list)     # (channel_id, log_time, data)
    complete: bool = False
    notes: list = field(default_factory=list)


def _record_name(opcode: int | None) -> str:
    from mcap.opcode import Opcode
    try:
        return Opcode(opcode).name.replace("_", " ").title().replace(" ", "")
    except ValueError:
        return hex(opcode)


def _read_records(data: bytes, scan: _Scan, *, top_level: bool) -> tuple[int, int | None, int]:
    """Follow the records of ``data`` with mcap's :class:`~mcap.stream_reader.StreamReader`
    (a whole file, magic included, or the records of a chunk); keep schemas, channels and
    messages, chunks broken up with mcap's ``breakup_chunk``.

    Returns (bytes read up to the last complete record, opcode of the record cut by the end
    of ``data`` or None, full size of that record or 0 if unknown). A record that is
    complete but does not parse raises :class:`BagError`.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Chunk, Footer, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    def keep(rec) -> None:
        if isinstance(rec, Schema):
            scan.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            scan.channels[rec.id] = rec
        elif isinstance(rec, Message):
            scan.messages.append((rec.channel_id, rec.log_time, rec.data))

    stream = io.BytesIO(data)
    used = len(MCAP_MAGIC) if top_level else 0
    try:
        for rec in StreamReader(stream, skip_magic=not top_level, emit_chunks=True,
                                record_size_limit=None).records:
            if isinstance(rec, Chunk):
                if top_level:
                    for inner in breakup_chunk(rec, validate_crc=True):
                        keep(inner)
            else:
                keep(rec)
            used = stream.tell()
            if isinstance(rec, Footer):
                scan.complete = True
    except Exception as exc:
        rest = data[used:]
        if scan.complete:                          # only the closing magic is missing or cut
            return used, None, 0
        if not rest:
            return used, None, 0
        head = ReadDataStream(io.BytesIO(rest))
        try:
            opcode, length = head.read1(), head.read8()
        except (EndOfFile, struct.error):          # not even the record's opcode and length
            return used, rest[0], 0
        if 9 + length > len(rest):
            return used, opcode, 9 + length
        if isinstance(exc, (EndOfFile, struct.error)) and not top_level:
            return used, opcode, 9 + length
        raise BagError(f"corrupt MCAP record at byte {used} ({type(exc).__name__}: {exc})") from None
    return used, None, 0


def _salvage_chunk(record: bytes, scan: _Scan) -> str:
    """The complete records of a chunk cut by the end of the file (``record``: the chunk
    record after its opcode and length), read with mcap's :class:`~mcap.records.Chunk`."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(record)))
    except Exception:
        return "the cut chunk's header is incomplete: nothing salvaged from it"
    if chunk.compression:
        return f"the cut chunk is {chunk.compression}-compressed: its messages could not be salvaged"
    before = len(scan.messages)
    used, cut, _size = _read_records(chunk.data, scan, top_level=False)
    got = len(scan.messages) - before
    tail = (f"; the incomplete {_record_name(cut)} record after them "
            f"({len(chunk.data) - used} bytes) was skipped") if cut is not None else ""
    return f"{got} complete message(s) salvaged from the cut chunk{tail}"


def _scan_mcap(f: Path) -> _Scan:
    """Every complete record of an MCAP file, up to where it was cut (a recording killed
    before it closed the file), with notes saying what was skipped."""
    from mcap.opcode import Opcode

    data = f.read_bytes()
    scan = _Scan()
    if not data.startswith(MCAP_MAGIC):
        raise BagError(f"bag file {f}: not an MCAP file")
    try:
        at, cut, size = _read_records(data, scan, top_level=True)
    except BagError as exc:
        raise BagError(f"bag file {f}: {exc}") from None
    if not scan.complete:
        if cut is None:
            scan.notes.append(f"the file ends after a complete record at byte {at}: "
                              f"no summary, footer or closing magic")
        else:
            name = _record_name(cut)
            full = f" of {size}" if size else ""
            scan.notes.append(f"the file ends inside a {name} record starting at byte {at} "
                              f"({len(data) - at}{full} bytes present)")
            if cut == Opcode.CHUNK and len(data) - at > 9:
                scan.notes.append(_salvage_chunk(data[at + 9:], scan))
            elif cut != Opcode.FOOTER:
                scan.notes.append(f"that {name} record was skipped")
    else:
        scan.notes.append("data, summary and footer are intact; only the closing magic "
                          "is missing")
    return scan


# --------------------------------------------------------------------------- readers

def _norm_topics(topics: Iterable[str] | str | None) -> set[str] | None:
    if topics is None:
        return None
    if isinstance(topics, str):
        topics = [topics]
    return {t if t.startswith("/") else "/" + t for t in topics}


def read_bag(path: str | os.PathLike[str], topics: Iterable[str] | str | None = None, *,
             recover: bool = False) -> Messages:
    """Read a rosbag2 directory with ``rosbags.highlevel.AnyReader``.

    Parameters
    ----------
    path : path
        The bag directory (with ``metadata.yaml`` and the ``.mcap`` file).
    topics : iterable of str, optional
        Only these topics (default: every topic).
    recover : bool
        If the bag did not close cleanly (no ``metadata.yaml``, truncated ``.mcap``),
        read what is there with :func:`read_bag_mcap` (``recover=True``) instead of
        raising; a :class:`BagTruncatedWarning` says what was skipped.

    Returns
    -------
    dict
        ``{topic: [(t_ns, msg), ...]}``: bag timestamp (ns) and the message decoded by
        rosbags (dataclass; ``float64[]`` fields are numpy arrays). Every requested topic
        present in the bag has an entry, possibly empty.

    Raises
    ------
    BagError
        Missing directory, missing metadata, empty or truncated file, undecodable data.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    path = Path(path)
    try:
        _meta, files = _bag_files(path, need_metadata=True)
        for f in files:
            problem = _mcap_problem(f)
            if problem:
                raise BagError(f"bag file {f} {problem}"
                               + ("" if recover else "; read_bag(..., recover=True) reads "
                                  "the messages before the cut"))
    except BagError:
        if recover and path.is_dir():
            return read_bag_mcap(path, topics, recover=True)
        raise

    wanted = _norm_topics(topics)
    out: Messages = {}
    try:
        with AnyReader([path]) as reader:
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for c in conns:
                out.setdefault(c.topic, [])
            for conn, t_ns, raw in reader.messages(connections=conns):
                out[conn.topic].append((t_ns, reader.deserialize(raw, conn.msgtype)))
    except AnyReaderError as exc:
        raise BagError(f"bag {path}: {exc}") from None
    return out


def read_bag_mcap(path: str | os.PathLike[str], topics: Iterable[str] | str | None = None, *,
                  recover: bool = False) -> Messages:
    """Read a bag with ``mcap`` + ``mcap_ros2`` (independent of rosbags and of metadata.yaml).

    Parameters
    ----------
    path : path
        A rosbag2 directory, or one ``.mcap`` file.
    topics : iterable of str, optional
        Only these topics (default: every topic).
    recover : bool
        For a truncated ``.mcap`` (no footer: the writer was killed), read sequentially
        up to the cut and warn (:class:`BagTruncatedWarning`) with what was skipped,
        instead of raising :class:`BagError`.

    Returns
    -------
    dict
        ``{topic: [(t_ns, msg), ...]}`` with ``t_ns`` the MCAP log time (ns) and ``msg``
        decoded from the schema embedded in the file (sequences are lists).
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    _meta, files = _bag_files(path, need_metadata=False)
    wanted = _norm_topics(topics)
    out: Messages = {}
    for f in files:
        problem = _mcap_problem(f)
        if problem is None:
            try:
                with f.open("rb") as fh:
                    reader = make_reader(fh, decoder_factories=[DecoderFactory()])
                    summary = reader.get_summary()
                    if summary is not None:
                        for ch in summary.channels.values():
                            if wanted is None or ch.topic in wanted:
                                out.setdefault(ch.topic, [])
                    for _schema, channel, message, decoded in reader.iter_decoded_messages(
                            topics=sorted(wanted) if wanted is not None else None):
                        out.setdefault(channel.topic, []).append((message.log_time, decoded))
            except BagError:
                raise
            except Exception as exc:
                raise BagError(f"bag file {f}: cannot read ({type(exc).__name__}: {exc})") from None
            continue
        if not recover or problem.startswith(("is empty", "is not an MCAP")):
            hint = ("; read_bag_mcap(..., recover=True) reads the messages before the cut"
                    if "truncated" in problem else "")
            raise BagError(f"bag file {f} {problem}{hint}")
        out_f, report = _recover_file(f, wanted)
        for topic, items in out_f.items():
            out.setdefault(topic, []).extend(items)
        warnings.warn(BagTruncatedWarning(f"bag file {f} {problem}; {report}"), stacklevel=2)
    for items in out.values():
        items.sort(key=lambda item: item[0])
    return out


def _recover_file(f: Path, wanted: set[str] | None) -> tuple[Messages, str]:
    from mcap_ros2.decoder import DecoderFactory

    scan = _scan_mcap(f)
    factory = DecoderFactory()
    out: Messages = {}
    for ch in scan.channels.values():
        if wanted is None or ch.topic in wanted:
            out.setdefault(ch.topic, [])
    skipped: dict[str, int] = {}
    undecodable = 0
    for channel_id, log_time, data in scan.messages:
        ch = scan.channels.get(channel_id)
        if ch is None:
            skipped[f"channel {channel_id}"] = skipped.get(f"channel {channel_id}", 0) + 1
            continue
        if wanted is not None and ch.topic not in wanted:
            continue
        decoder = factory.decoder_for(ch.message_encoding, scan.schemas.get(ch.schema_id))
        if decoder is None:
            skipped[ch.topic] = skipped.get(ch.topic, 0) + 1
            continue
        try:
            msg = decoder(data)
        except Exception:
            undecodable += 1
            continue
        out[ch.topic].append((log_time, msg))
    kept = sum(len(v) for v in out.values())
    parts = [f"recovered {kept} message(s) on {len(out)} topic(s)"]
    parts += scan.notes
    if skipped:
        parts.append("skipped messages without a usable schema: "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(skipped.items())))
    if undecodable:
        parts.append(f"skipped {undecodable} undecodable message(s)")
    parts.append("messages still buffered by the writer when it died are lost")
    return out, "; ".join(parts)


def bag_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Topics, types, message counts and time span of a bag.

    Returns
    -------
    dict
        ``{"path", "files", "complete", "topics": {topic: {"type", "count"}},
        "message_count", "start_ns", "end_ns", "duration_s"}``. ``complete`` is False
        for a bag that did not close cleanly; its counts then come from a sequential
        scan of what is there.
    """
    from mcap.reader import make_reader

    path = Path(path)
    meta, files = _bag_files(path, need_metadata=False)
    topics: dict[str, dict[str, Any]] = {}
    start, end = None, None
    complete = meta is not None

    def span(lo: int, hi: int) -> None:
        nonlocal start, end
        start = lo if start is None else min(start, lo)
        end = hi if end is None else max(end, hi)

    for f in files:
        problem = _mcap_problem(f)
        if problem and problem.startswith(("is empty", "is not an MCAP")):
            raise BagError(f"bag file {f} {problem}")
        if problem is None:
            with f.open("rb") as fh:
                summary = make_reader(fh).get_summary()
            if summary is None or summary.statistics is None:
                raise BagError(f"bag file {f}: MCAP file has no summary statistics")
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                entry = topics.setdefault(ch.topic, {"type": schema.name if schema else "", "count": 0})
                entry["count"] += summary.statistics.channel_message_counts.get(cid, 0)
            if summary.statistics.message_count:
                span(summary.statistics.message_start_time, summary.statistics.message_end_time)
        else:
            complete = False
            scan = _scan_mcap(f)
            for ch in scan.channels.values():
                schema = scan.schemas.get(ch.schema_id)
                topics.setdefault(ch.topic, {"type": schema.name if schema else "", "count": 0})
            for cid, t, _ in scan.messages:
                ch = scan.channels.get(cid)
                if ch is not None:
                    topics[ch.topic]["count"] += 1
                    span(t, t)
    count = sum(v["count"] for v in topics.values())
    return {
        "path": str(path),
        "files": [str(f) for f in files],
        "complete": complete,
        "topics": dict(sorted(topics.items())),
        "message_count": count,
        "start_ns": start,
        "end_ns": end,
        "duration_s": (end - start) * 1e-9 if start is not None else 0.0,
    }
