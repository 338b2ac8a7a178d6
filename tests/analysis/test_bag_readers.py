"""Bag readers without ROS: errors name the file, truncated bags are recovered.

The bags here are written in-process with rosbags (no DDS): definitions from the
installed redlink_msgs ``.msg`` files (the same ones the recorder embeds), messages
serialized by rosbags' own CDR serializer.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from redlink.analysis.bag import (BagError, BagTruncatedWarning, bag_summary,
                                  installed_typestore, message_definition, read_bag,
                                  read_bag_mcap)

TARGET_T = "redlink_msgs/msg/CartesianTarget"
STATE_T = "redlink_msgs/msg/ResolverState"


def write_bag(path: Path, n: int = 30) -> Path:
    """A small rosbag2+MCAP bag with CartesianTarget and ResolverState messages."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = installed_typestore()
    T = store.types[TARGET_T]
    S = store.types[STATE_T]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {}
    for topic, msgtype in (("/target", TARGET_T), ("/resolver_state", STATE_T)):
        d = message_definition(msgtype)
        conns[topic] = writer.add_connection(topic, msgtype, msgdef=d.text, rihs01=d.rihs01)
    for i in range(n):
        header = Header(stamp=Time(sec=i, nanosec=500), frame_id="base")
        t = T(header=header, x=0.1 * i, y=-0.2 * i, phi=0.3, x_dot=1.0, y_dot=2.0,
              phi_dot=3.0, x_ddot=4.0, y_ddot=5.0, phi_ddot=6.0, phi_specified=bool(i % 2),
              index=i, final=i == n - 1)
        s = S(header=header, objective="manipulability", objective_value=0.5 * i, w=0.5 * i,
              w_p=float("nan"), tau=float("nan"), condition_number=1.5,
              redundant_parameters=np.array([] if i == 0 else [0.1, 0.2 * i]),
              iterations=i, solve_time=1e-4, status=S.STATUS_OK if i else S.STATUS_AT_LIMIT,
              status_text="" if i else "joint 2 at its limit", index=i, null_space_velocity=0.01 * i)
        ts = 1_000_000_000 + i * 10_000_000
        writer.write(conns["/target"], ts, store.serialize_cdr(t, TARGET_T))
        writer.write(conns["/resolver_state"], ts + 1, store.serialize_cdr(s, STATE_T))
    writer.close()
    return path


@pytest.fixture
def bag(run_dir: Path) -> Path:
    return write_bag(run_dir / "good")


def _mcap(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def test_both_readers_agree(bag):
    a, b = read_bag(bag), read_bag_mcap(bag)
    assert set(a) == set(b) == {"/target", "/resolver_state"}
    for topic in a:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]]
        assert len(a[topic]) == 30
    for (_, ma), (_, mb) in zip(a["/resolver_state"], b["/resolver_state"]):
        assert ma.index == mb.index and ma.objective == mb.objective == "manipulability"
        assert list(ma.redundant_parameters) == list(mb.redundant_parameters)
        assert np.isnan(ma.w_p) and np.isnan(mb.w_p)
    first = a["/resolver_state"][0][1]
    assert first.status == 3 and first.status_text == "joint 2 at its limit"
    assert [m.x for _, m in b["/target"]] == [0.1 * i for i in range(30)]


def test_topic_filter_and_summary(bag):
    only = read_bag(bag, topics=["target"])
    assert list(only) == ["/target"]
    assert list(read_bag_mcap(bag, topics="/target")) == ["/target"]
    s = bag_summary(bag)
    assert s["complete"] and s["message_count"] == 60
    assert s["topics"]["/target"] == {"type": TARGET_T, "count": 30}
    assert s["duration_s"] == pytest.approx(0.29 + 1e-9)


def test_embedded_definition_keeps_unit_comments(bag):
    from mcap.reader import make_reader

    with _mcap(bag).open("rb") as fh:
        schemas = {s.name: s.data.decode() for s in make_reader(fh).get_summary().schemas.values()}
    assert "(m/s^2)" in schemas[TARGET_T]
    assert "uint8 STATUS_LOW_TRANSMISSION=6" in schemas[STATE_T]


def test_missing_directory(run_dir):
    missing = run_dir / "nope"
    for reader in (read_bag, read_bag_mcap, bag_summary):
        with pytest.raises(BagError, match=r"nope.*no such file or directory"):
            reader(missing)


def test_missing_metadata(bag):
    (bag / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"good: missing metadata\.yaml.*good\.mcap present"):
        read_bag(bag)
    assert len(read_bag_mcap(bag)["/target"]) == 30   # the .mcap is self-describing


def test_metadata_lists_a_missing_file(bag):
    _mcap(bag).unlink()
    with pytest.raises(BagError, match=r"lists good\.mcap, which does not exist"):
        read_bag(bag)


def test_empty_mcap(bag):
    _mcap(bag).write_bytes(b"")
    for reader in (read_bag, read_bag_mcap, bag_summary):
        with pytest.raises(BagError, match=r"good\.mcap is empty"):
            reader(bag)


def test_not_an_mcap(bag):
    _mcap(bag).write_bytes(b"SQLite format 3\x00" + b"\x00" * 100)
    with pytest.raises(BagError, match=r"good\.mcap is not an MCAP file"):
        read_bag_mcap(bag)


@pytest.mark.parametrize("keep", [0.3, 0.6, 0.97])
def test_truncated_mcap(bag, keep):
    f = _mcap(bag)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(BagError, match=r"good\.mcap is truncated"):
        read_bag(bag)
    with pytest.raises(BagError, match=r"good\.mcap is truncated.*recover=True"):
        read_bag_mcap(bag)
    with pytest.warns(BagTruncatedWarning, match=r"good\.mcap is truncated.*recovered \d+"):
        got = read_bag_mcap(bag, recover=True)
    # What was recovered is a prefix of the full recording, decoded correctly.
    idx = [m.index for _, m in got.get("/target", [])]
    assert idx == list(range(len(idx)))
    if keep > 0.9:
        assert len(idx) == 30
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagTruncatedWarning)
        via_rosbags_api = read_bag(bag, recover=True)
        summary = bag_summary(bag)
    assert {k: len(v) for k, v in via_rosbags_api.items()} == {k: len(v) for k, v in got.items()}
    assert summary["complete"] is False
    assert summary["message_count"] == sum(len(v) for v in got.values())


def test_truncated_bare_mcap_file(bag, run_dir):
    f = run_dir / "bare.mcap"
    shutil.copy(_mcap(bag), f)
    assert len(read_bag_mcap(f)["/target"]) == 30
    f.write_bytes(f.read_bytes()[:-100])
    with pytest.raises(BagError, match=r"bare\.mcap is truncated"):
        read_bag_mcap(f)
    with pytest.raises(BagError, match=r"bare\.mcap: expected a rosbag2 directory"):
        read_bag(f)
