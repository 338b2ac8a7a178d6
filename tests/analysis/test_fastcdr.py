"""The column-wise CDR path (redlink.analysis.fastcdr) gives what the message path gives.

* ``load_bag`` (column path) and ``load_bag(fast=False)`` (every message decoded by
  rosbags) must produce the same :class:`RunData`, every field, floats bit for bit: on
  the recorded fixture, on bags written by ``write_run_bag`` (all topics, topics left
  out so that the forward-kinematics fallbacks run, joint-space, compressed chunks,
  message-compressed bags), on a bag of irregular messages (duplicate stamps, strings of
  every length and non-ASCII, sequences of other lengths, several chunks, log times out
  of stamp order) and on a truncated bag (which takes the message path).
* The decoder itself: every field of random messages of a type with every primitive,
  fixed arrays, strings, sequences of primitives / strings / structs (empty and not),
  nested structs, equals rosbags' deserialization; what rosbags rejects it rejects too.
"""

from __future__ import annotations

import dataclasses
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from redlink.analysis import fastcdr
from redlink.analysis.bag import (BagTruncatedWarning, installed_typestore, message_definition)
from redlink.analysis.loaders import (COLUMN_SPEC, RunData, SIM_STATUS, _load_bag_columns, load_bag,
                                      write_run_bag)

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "bags" / "fixtures" / "fixture_4r_B"


# ----------------------------------------------------------------------------- helpers

def schema_defaults(msgtype: str, **values) -> dict:
    """``values`` with the scalar numeric fields of the .msg that they do not name set to 1.5
    (1 for integers): a field added to the message later needs no edit here."""
    from redlink import messages
    for f in messages.fields(msgtype):
        if f.type in messages.PRIMITIVES and not f.seq and f.count is None:
            values.setdefault(f.name, 1.5 if f.type.startswith("float") else 1)
    return values


def assert_same_run(a: RunData, b: RunData) -> None:
    """Every field of two RunData equal; arrays in dtype, shape and every byte."""
    diff = []
    for f in dataclasses.fields(RunData):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            ok = (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                  and x.shape == y.shape and x.tobytes() == y.tobytes())
        elif f.name == "mechanism":
            ok = type(x) is type(y) and (x is None or x.n == y.n)
        elif f.name == "resolver":       # the ResolverState series: one array per field
            ok = x.keys() == y.keys() and all(
                x[k].dtype == y[k].dtype and x[k].shape == y[k].shape and x[k].tobytes() == y[k].tobytes()
                for k in x)
        else:
            ok = x == y
        if not ok:
            diff.append(f"{f.name}: {x!r} != {y!r}")
    assert not diff, "\n".join(diff)


def both_paths(bag: Path, *, expect_fast: bool = True) -> RunData:
    """load_bag on both paths; they must agree. Returns the fast one."""
    fast_run = _load_bag_columns(bag)
    assert (fast_run is not None) == expect_fast
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagTruncatedWarning)
        slow = load_bag(bag, fast=False)
        default = load_bag(bag)
    assert_same_run(default, slow)
    if fast_run is not None:
        assert_same_run(fast_run, slow)
    return default


@pytest.fixture(scope="module")
def fixture_data() -> RunData:
    return load_bag(FIXTURE, fast=False)


# ----------------------------------------------------------------------------- whole bags

def test_fixture_bag(fixture_data):
    run = both_paths(FIXTURE)
    assert run.has_control and run.has_cartesian and run.has_resolver and run.saturated is not None
    assert run.t.size == 70 and run.q.shape == (70, 4)


@pytest.mark.parametrize("variant", ["all", "no_cartesian", "no_setpoints", "no_resolver_no_diag",
                                     "joint_space", "zstd_chunks", "message_compression"])
def test_written_bags(fixture_data, tmp_path, variant):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer

    topics = {
        "all": None,
        "no_cartesian": ["/controller_state", "/joint_setpoint", "/resolver_state", "/diagnostics"],
        "no_setpoints": ["/controller_state", "/ee_pose", "/cp_target", "/resolver_state", "/diagnostics"],
        "no_resolver_no_diag": ["/controller_state", "/joint_setpoint", "/ee_pose", "/cp_target"],
    }.get(variant)
    kwargs = {"joint_space": True} if variant == "joint_space" else {}
    compression = {"zstd_chunks": CompressionMode.STORAGE,
                   "message_compression": CompressionMode.MESSAGE}.get(variant)
    if compression is not None:
        original_open = Writer.open

        def open_compressed(self):
            self.set_compression(compression, CompressionFormat.ZSTD)
            original_open(self)

        Writer.open = open_compressed
        try:
            bag = write_run_bag(fixture_data, tmp_path / variant, topics=topics, **kwargs)
        finally:
            Writer.open = original_open
    else:
        bag = write_run_bag(fixture_data, tmp_path / variant, topics=topics,
                            sim_values={"commands_in_time": 69, "missed_periods": 1}, **kwargs)
    run = both_paths(bag)
    assert run.has_control
    if variant == "no_cartesian":
        assert run.has_cartesian and "/ee_pose" in run.missing        # forward kinematics
    if variant == "no_setpoints":
        assert "/joint_setpoint" in run.missing and run.q_sp is run.q_des


def test_without_controller_state_both_paths_read_joint_states(fixture_data, tmp_path):
    bag = write_run_bag(fixture_data, tmp_path / "js", topics=["/joint_states", "/joint_setpoint", "/ee_pose"])
    run = both_paths(bag)
    assert "/controller_state" in run.missing and run.q is not None
    assert run.q.tobytes() == fixture_data.q.tobytes() and run.tau.tobytes() == fixture_data.tau.tobytes()


def test_truncated_bag_takes_the_message_path(fixture_data, tmp_path):
    bag = write_run_bag(fixture_data, tmp_path / "full")
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    (cut / "metadata.yaml").unlink()
    mcap = next(cut.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size * 2 // 3])
    assert fastcdr.read_columns(cut, COLUMN_SPEC) is None
    assert fastcdr.read_columns(mcap, COLUMN_SPEC) is None          # a bare file, too
    run = both_paths(cut, expect_fast=False)
    assert run.truncated and 0 < run.t.size < 70


def test_index_and_reader_sources_agree(fixture_data, tmp_path):
    bag = write_run_bag(fixture_data, tmp_path / "b")
    a = fastcdr.read_columns(bag, COLUMN_SPEC, use_indexes=True)
    b = fastcdr.read_columns(bag, COLUMN_SPEC, use_indexes=False)
    assert a is not None and b is not None and set(a) == set(b) == set(COLUMN_SPEC)
    for topic in a:
        assert a[topic].log_times.tolist() == b[topic].log_times.tolist()
        for path, col in a[topic].columns.items():
            other = b[topic].columns[path]
            if col.kind == "string":
                assert [col.text(i) for i in range(a[topic].size)] == [other.text(i) for i in range(b[topic].size)]
            else:
                assert col.values.tobytes() == other.values.tobytes(), (topic, path)


# ----------------------------------------------------------------------------- irregular bag

def write_irregular_bag(path: Path) -> Path:
    """Analysis topics with every irregularity the loader handles, over several chunks."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = installed_typestore()
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    rng = np.random.default_rng(7)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {}
    types = {**{t: v[0] for t, v in COLUMN_SPEC.items()}, "/padding": "std_msgs/msg/Float64MultiArray"}
    for topic, msgtype in types.items():
        d = message_definition(msgtype, fallback_typestore=store)
        conns[topic] = writer.add_connection(topic, msgtype, msgdef=d.text, rihs01=d.rihs01)

    def header(stamp, frame):
        return Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame)

    frames = ["", "b", "base", "Φ-frame", "x" * 13]
    out = []                          # (log time, topic, message)
    n = 3
    steps = 400
    for k in range(steps):
        stamp = 10**9 + (k - (k % 7 == 3)) * 1_000_000      # every 7th step repeats a stamp
        log = 5 + k * 1000 + int(rng.integers(0, 3000))       # log order != stamp order
        f = frames[k % len(frames)]
        names = [f"j{i}" * (1 + (k + i) % 3) for i in range(n)]
        ref = rng.normal(size=2 if k == 11 else n)           # one reference of the wrong length
        sat = rng.integers(0, 2, size=n).astype(bool)
        out.append((log, "/controller_state", T["redlink_msgs/msg/ControllerState"](
            header=header(stamp, f), joint_names=names, reference=ref,
            reference_velocity=rng.normal(size=n), reference_acceleration=rng.normal(size=n),
            feedback=rng.normal(size=n), feedback_velocity=np.full(n, np.nan) if k == 5 else rng.normal(size=n),
            error=rng.normal(size=k % 4), error_velocity=np.zeros(0), output=rng.normal(size=n),
            saturated=sat, index=k)))
        npts = 0 if k % 11 == 4 else 2 if k % 13 == 6 else 1
        vel = rng.normal(size=n) if k % 5 else (np.zeros(0) if k % 2 else rng.normal(size=n + 1))
        pts = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.zeros(0) if k == 17 else rng.normal(size=n), velocities=vel,
            accelerations=rng.normal(size=k % 3), effort=np.zeros(0),
            time_from_start=T["builtin_interfaces/msg/Duration"](sec=k, nanosec=7)) for _ in range(npts)]
        out.append((log + 1, "/joint_setpoint", T["trajectory_msgs/msg/JointTrajectory"](
            header=header(stamp, f"step:{k}"), joint_names=names[: k % 4], points=pts)))
        if k % 9 != 2:
            P = T["geometry_msgs/msg/Point"](x=float(rng.normal()), y=float(rng.normal()), z=0.5)
            Q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
            out.append((log + 2, "/ee_pose", T["geometry_msgs/msg/PoseStamped"](
                header=header(stamp, f), pose=T["geometry_msgs/msg/Pose"](position=P, orientation=Q))))
        if k % 10 != 3:
            out.append((log + 2, "/cp_target", T["redlink_msgs/msg/CartesianTarget"](
                header=header(stamp, f), x=float(rng.normal()), y=float(rng.normal()), phi=0.1,
                x_dot=0.0, y_dot=0.0, phi_dot=0.0, x_ddot=0.0, y_ddot=0.0, phi_ddot=0.0,
                phi_specified=bool(k % 2), index=k, final=False)))
        out.append((log + 3, "/resolver_state", T["redlink_msgs/msg/ResolverState"](**schema_defaults(
            "redlink_msgs/msg/ResolverState",
            header=header(stamp, f), objective="Φ-objective" if k > steps - 30 else "manipulability",
            objective_value=float(rng.normal()), w=float(rng.random()), w_p=float("nan"),
            tau=float(rng.random()), condition_number=float("inf") if k == 8 else 1.0 + k,
            redundant_parameters=rng.normal(size=k % 3), iterations=k % 17, solve_time=1e-5 * k,
            status=k % 7, status_text="" if k % 3 else f"status {k} ✓", index=k))))
        if k % 40 == 0:               # big messages of another topic: several chunks
            layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
            out.append((log, "/padding", T["std_msgs/msg/Float64MultiArray"](
                layout=layout, data=rng.normal(size=30_000))))
    St, KV = T["diagnostic_msgs/msg/DiagnosticStatus"], T["diagnostic_msgs/msg/KeyValue"]
    for j, msg in enumerate(["running", "finished"]):
        status = [St(level=0, name="other", message="x", hardware_id="", values=[]),
                  St(level=0, name=SIM_STATUS, message=msg, hardware_id="redlink",
                     values=[KV(key="commands", value=str(j)), KV(key="missed_periods", value="2")])]
        out.append((10**7 * (j + 1) * 40, "/diagnostics", T["diagnostic_msgs/msg/DiagnosticArray"](
            header=header(10**9, ""), status=status)))
    out.sort(key=lambda item: item[0])
    for log, topic, msg in out:
        writer.write(conns[topic], log, store.serialize_cdr(msg, types[topic]))
    writer.close()
    return path


def test_irregular_bag(tmp_path):
    bag = write_irregular_bag(tmp_path / "irregular")
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        assert len(r.readers[0].storage.storages[0].chunks) > 2
    run = both_paths(bag)
    assert run.saturated is not None and np.isnan(run.q_des).any()      # the short reference
    assert run.objective_name == "Φ-objective" and run.sim_status == "finished"
    assert run.t.size < 400 and np.all(np.diff(run.t) > 0)
    assert np.isnan(run.qd_sp).any() and not np.isnan(run.qd_sp).all()


def test_ragged_setpoints_keep_the_first_ones_length_on_both_paths(fixture_data, tmp_path):
    """Setpoints of different lengths (not one arm's): both paths keep those as long as
    the first one, with a note saying how many were used."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = write_run_bag(fixture_data, tmp_path / "b", topics=["/controller_state"])
    store = installed_typestore()
    T = store.types
    ragged = tmp_path / "ragged"
    writer = Writer(ragged, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {}
    for topic, msgtype in (("/controller_state", "redlink_msgs/msg/ControllerState"),
                           ("/joint_setpoint", "trajectory_msgs/msg/JointTrajectory")):
        d = message_definition(msgtype, fallback_typestore=store)
        conns[topic] = writer.add_connection(topic, msgtype, msgdef=d.text, rihs01=d.rihs01)
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        for c, t, raw in r.messages():
            writer.write(conns["/controller_state"], t, raw)
    for k in range(4):
        h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=k), frame_id="")
        p = T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.zeros(3 + k % 2), velocities=np.zeros(0), accelerations=np.zeros(0),
            effort=np.zeros(0), time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0))
        writer.write(conns["/joint_setpoint"], 10 + k, store.serialize_cdr(
            T["trajectory_msgs/msg/JointTrajectory"](header=h, joint_names=[], points=[p]),
            "trajectory_msgs/msg/JointTrajectory"))
    writer.close()
    # Once a crash on the message path (numpy refused the ragged rows) and the column path
    # declined: now both keep the setpoints as long as the first one, and say so.
    run = both_paths(ragged)
    assert run.q_sp.shape == (2, 3) and run.t_sp.tolist() == [1.0, 1.000000002]
    assert any("2 lengths" in note and "the 2 of 3 joints" in note for note in run.notes), run.notes


# ----------------------------------------------------------------------------- the decoder

INNER = """string name
float64[] values
uint8 flag
int16[2] pair
"""
OUTER = """std_msgs/Header header
bool b
float64 d
uint8 u8
float32 f
int64 i64
string s
uint16 u16
float64[] maybe_empty
uint8[] octets
float64 after_octets
int32[3] fixed
string[] names
test_msgs/Inner[] inners
test_msgs/Inner single
bool[] flags
char c
int8 i8
uint64 big
float64[2] tail_fixed
uint32 last
"""
LEAVES = {
    "header.stamp.sec": "int32", "header.stamp.nanosec": "uint32", "header.frame_id": "string",
    "b": "bool", "d": "float64", "u8": "uint8", "f": "float32", "i64": "int64", "s": "string",
    "u16": "uint16", "maybe_empty": "float64[]", "octets": "uint8[]", "after_octets": "float64",
    "fixed": "int32[3]", "names": "string[]", "names.0": "string", "names.1": "string",
    "inners": "[]", "inners.0.name": "string", "inners.0.values": "float64[]", "inners.0.flag": "uint8",
    "inners.0.pair": "int16[2]", "inners.1.values": "float64[]", "inners.2.name": "string",
    "single.name": "string", "single.values": "float64[]", "single.pair": "int16[2]",
    "flags": "bool[]", "i8": "int8", "big": "uint64", "tail_fixed": "float64[2]", "last": "uint32",
}


@pytest.fixture(scope="module")
def test_store():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    types.update(get_types_from_msg(INNER, "test_msgs/msg/Inner"))
    types.update(get_types_from_msg(OUTER, "test_msgs/msg/Outer"))
    store.register(types)
    return store


def random_outer(store, rng, k: int):
    T = store.types
    Inner = T["test_msgs/msg/Inner"]
    words = ["", "a", "ab", "abc", "abcd", "Φ", "ünïcödé ✓", "x" * 9]

    def word():
        return words[int(rng.integers(len(words)))]

    def inner():
        return Inner(name=word(), values=rng.normal(size=int(rng.integers(0, 4))),
                     flag=int(rng.integers(256)), pair=rng.integers(-300, 300, size=2).astype(np.int16))

    special = np.array([np.nan, -0.0, np.inf, 1e-310])
    return T["test_msgs/msg/Outer"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=int(rng.integers(-2**31, 2**31)), nanosec=int(rng.integers(0, 10**9))), frame_id=word()),
        b=bool(k % 2), d=float(special[k % 4]) if k % 5 == 0 else float(rng.normal()),
        u8=int(rng.integers(256)), f=float(np.float32(rng.normal())), i64=int(rng.integers(-2**62, 2**62)),
        s=word(), u16=int(rng.integers(2**16)),
        maybe_empty=rng.normal(size=int(rng.integers(0, 3))), octets=rng.integers(0, 256, size=int(rng.integers(0, 6))).astype(np.uint8),
        after_octets=float(rng.normal()), fixed=rng.integers(-9, 9, size=3).astype(np.int32),
        names=[word() for _ in range(int(rng.integers(0, 4)))], inners=[inner() for _ in range(int(rng.integers(0, 4)))],
        single=inner(), flags=rng.integers(0, 2, size=int(rng.integers(0, 5))).astype(bool),
        c=int(rng.integers(128)), i8=int(rng.integers(-128, 128)), big=int(rng.integers(0, 2**63)),
        tail_fixed=rng.normal(size=2), last=int(rng.integers(2**32)))


def _get(msg, path):
    for part in path.split("."):
        msg = msg[int(part)] if part.isdigit() else getattr(msg, part)
    return msg


def test_columns_from_messages_equal_the_decoders_on_every_field(test_store):
    """The message path's columns (built from rosbags' objects) equal the decoder's (built
    from the bytes) on every leaf of the test type: rows, counts, values and their padding,
    dtypes, strings; so one computation can take either."""
    rng = np.random.default_rng(5)
    msgtype = "test_msgs/msg/Outer"
    msgs = [random_outer(test_store, rng, k) for k in range(200)]
    raws = [bytes(test_store.serialize_cdr(m, msgtype)) for m in msgs]
    ref = [test_store.deserialize_cdr(r, msgtype) for r in raws]
    decoded = fastcdr.decode_messages(raws, msgtype, test_store.fielddefs, LEAVES)
    built = fastcdr.columns_from_messages(ref, LEAVES)
    assert set(built) == set(decoded)
    for path, kind in LEAVES.items():
        a, b = decoded[path], built[path]
        assert a.kind == b.kind and (a.rows is None) == (b.rows is None), path
        if a.rows is not None:
            assert a.rows.tolist() == b.rows.tolist(), path
        if kind == "string":
            assert [a.text(j) for j in range(len(a._starts))] == [b.text(j) for j in range(len(b._starts))], path
            continue
        assert a.values.dtype == b.values.dtype and a.values.shape == b.values.shape, path
        assert a.values.tobytes() == b.values.tobytes(), path      # padding (NaN / 0) included
        if a.counts is not None:
            assert a.counts.tolist() == b.counts.tolist(), path
    # A field the messages lack: no column when optional, an error when not.
    assert "nope" not in fastcdr.columns_from_messages(ref, {"nope": "float64?"})
    with pytest.raises(ValueError, match="nope"):
        fastcdr.columns_from_messages(ref, {"nope": "float64"})


def test_decoder_equals_rosbags_on_every_field(test_store):
    rng = np.random.default_rng(3)
    msgtype = "test_msgs/msg/Outer"
    msgs = [random_outer(test_store, rng, k) for k in range(300)]
    raws = [bytes(test_store.serialize_cdr(m, msgtype)) for m in msgs]
    ref = [test_store.deserialize_cdr(r, msgtype) for r in raws]
    # as a list, and as byte ranges of one buffer (starts at every offset mod 8)
    src, starts = bytearray(), []
    for k, r in enumerate(raws):
        src += b"\xee" * (k % 5)
        starts.append(len(src))
        src += r
    spans = fastcdr.Spans(bytes(src), np.array(starts), np.array([len(r) for r in raws]))
    assert len(set((spans.starts % 8).tolist())) == 8
    for source in (raws, spans):
        cols = fastcdr.decode_messages(source, msgtype, test_store.fielddefs, LEAVES)
        for path, kind in LEAVES.items():
            col = cols[path]
            rows = range(len(msgs)) if col.rows is None else col.rows.tolist()
            # the messages that have the field are those where rosbags reaches it
            have = []
            for i, m in enumerate(ref):
                try:
                    _get(m, path)
                    have.append(i)
                except IndexError:
                    pass
            assert list(rows) == have, path
            for j, i in enumerate(rows):
                v = _get(ref[i], path)
                if kind == "string":
                    assert col.text(j) == v, path
                elif kind in ("[]", "string[]"):
                    assert col.counts[j] == len(v), path
                elif kind.endswith("[]"):
                    assert col.counts[j] == len(v), path
                    assert np.asarray(v).tobytes() == col.values[j, : len(v)].tobytes(), path
                else:
                    assert np.asarray(v, dtype=col.values.dtype).tobytes() == col.values[j].tobytes(), path


def test_decoder_on_standard_messages():
    """DiagnosticArray: sequences of structs with strings and sequences of structs."""
    store = installed_typestore()
    T = store.types
    rng = np.random.default_rng(5)
    msgtype = "diagnostic_msgs/msg/DiagnosticArray"
    St, KV = T["diagnostic_msgs/msg/DiagnosticStatus"], T["diagnostic_msgs/msg/KeyValue"]
    msgs = []
    for k in range(50):
        status = [St(level=int(rng.integers(0, 3)), name=f"n{k}" * (j + 1), message="m" * k,
                     hardware_id="", values=[KV(key=f"k{i}", value="v" * i) for i in range(int(rng.integers(0, 4)))])
                  for j in range(int(rng.integers(0, 3)))]
        msgs.append(T[msgtype](header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=k, nanosec=0), frame_id="f" * (k % 6)), status=status))
    raws = [bytes(store.serialize_cdr(m, msgtype)) for m in msgs]
    ref = [store.deserialize_cdr(r, msgtype) for r in raws]
    wanted = {"status": "[]", "status.0.name": "string", "status.1.values": "[]",
              "status.1.values.0.key": "string", "status.1.values.2.value": "string", "header.stamp.sec": "int32"}
    cols = fastcdr.decode_messages(raws, msgtype, store.fielddefs, wanted)
    assert cols["status"].counts.tolist() == [len(m.status) for m in ref]
    assert cols["header.stamp.sec"].values.tolist() == list(range(50))
    for path in ("status.0.name", "status.1.values.0.key", "status.1.values.2.value"):
        col = cols[path]
        expect = []
        for m in ref:
            try:
                expect.append(_get(m, path))
            except IndexError:
                pass
        assert [col.text(j) for j in range(len(expect))] == expect
    with pytest.raises(ValueError, match="no field"):
        fastcdr.decode_messages(raws, msgtype, store.fielddefs, {"status.0.nope": "string"})
    with pytest.raises(ValueError, match="expected"):
        fastcdr.decode_messages(raws, msgtype, store.fielddefs, {"header.stamp.sec": "uint32"})


def test_decoder_rejects_what_rosbags_rejects(test_store):
    rng = np.random.default_rng(11)
    msgtype = "test_msgs/msg/Outer"
    msg = random_outer(test_store, rng, 1)
    msg.s = "abc"
    good = bytes(test_store.serialize_cdr(msg, msgtype))
    at = good.index(b"\x04\x00\x00\x00abc\x00")
    bad = {
        "cut": good[:-9],
        "trailing bytes": good + b"\0" * 8,
        "no terminator": good[: at + 7] + b"x" + good[at + 8:],
        "zero length": good[:at] + b"\0\0\0\0" + good[at + 4:],
        "not UTF-8": good[: at + 4] + b"\xff\xfe\xfd" + good[at + 7:],
        "huge length": good[:at] + b"\xff\xff\xff\x7f" + good[at + 4:],
    }
    for name, raw in bad.items():
        with pytest.raises(Exception):
            test_store.deserialize_cdr(raw, msgtype)
        with pytest.raises(ValueError):
            fastcdr.decode_messages([good, raw], msgtype, test_store.fielddefs, {"last": "uint32"})
    # up to 3 bytes of padding after the last field are accepted, as by rosbags
    test_store.deserialize_cdr(good + b"\0\0\0", msgtype)
    cols = fastcdr.decode_messages([good + b"\0\0\0"], msgtype, test_store.fielddefs, {"last": "uint32"})
    assert cols["last"].values[0] == msg.last
    # big-endian CDR (rosbags reads it; the column path leaves it to rosbags)
    with pytest.raises(ValueError):
        fastcdr.decode_messages([b"\0\0" + good[2:]], msgtype, test_store.fielddefs, {"last": "uint32"})


# ----------------------------------------------------------------------------- run summary

@pytest.mark.parametrize("variant", ["fixture", "written", "no_cartesian", "joint_space", "irregular", "truncated"])
def test_run_summary_is_the_same_on_both_paths(fixture_data, tmp_path, variant, monkeypatch):
    """bag_run_summary (printed by `redlink run`) column-wise equals decoding every message."""
    from redlink.analysis import run_summary
    if variant == "fixture":
        bag = FIXTURE
    elif variant == "irregular":
        bag = write_irregular_bag(tmp_path / "irregular")
    else:
        topics = ["/controller_state", "/joint_setpoint", "/resolver_state", "/diagnostics"] \
            if variant == "no_cartesian" else None
        bag = write_run_bag(fixture_data, tmp_path / "full", topics=topics, joint_space=variant == "joint_space",
                            sim_values={"commands_in_time": 69, "missed_periods": 1})
    if variant == "truncated":
        cut = tmp_path / "cut"
        shutil.copytree(bag, cut)
        (cut / "metadata.yaml").unlink()
        mcap = next(cut.glob("*.mcap"))
        mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size * 2 // 3])
        bag = cut
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagTruncatedWarning)
        slow = run_summary.bag_run_summary(bag, fast=False)
        # The column path must not fall back to the messages where it can read the bag.
        took_messages = []
        real = run_summary._from_messages
        monkeypatch.setattr(run_summary, "_from_messages", lambda p, *rest: took_messages.append(p) or real(p, *rest))
        fast = run_summary.bag_run_summary(bag)
    assert fast == slow
    assert bool(took_messages) == (variant == "truncated")
    if variant in ("fixture", "written"):
        assert {"tracking_error_rms_m", "joint_error_max_rad", "torque_peak_Nm", "sim_values"} <= set(fast)
