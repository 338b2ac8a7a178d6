"""redlink_msgs and the recorder, with real processes and real DDS.

The recorder runs as its own process (``python -m redlink_nodes.recorder``), a second
process publishes CartesianTarget and sensor_msgs/JointState messages once the
recorder's subscriptions have matched, the recorder is stopped with a signal sent to
its process group, and the bag is read back with both readers (rosbags and mcap) and
compared field by field with what the publisher reports it sent.
"""

from __future__ import annotations

import json
import re
import signal
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

from redlink.analysis.bag import (BagError, BagTruncatedWarning, bag_summary, read_bag,
                                  read_bag_mcap)
from test_node_behaviour import probe  # noqa: F401  (probe: the test's own rclpy node)

N = 40
DISCOVERY_TIMEOUT = 10.0   # s, for the publisher's wait on the recorder's subscriptions
TARGET = "/cartesian_target"
JOINTS = "/joint_states"

# A publisher process: waits for the recorder's subscriptions, publishes N messages on
# each topic (JointState #0 has an empty effort array: the serialization trap), waits
# until every message is acknowledged, and writes what it sent as JSON. An empty joint
# topic name publishes CartesianTarget only.
PUBLISHER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from redlink_msgs.msg import CartesianTarget
    from sensor_msgs.msg import JointState

    n, target_topic, joint_topic, out, timeout = (int(sys.argv[1]), sys.argv[2], sys.argv[3],
                                                  sys.argv[4], float(sys.argv[5]))
    rclpy.init()
    node = Node("test_publisher")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub_t = node.create_publisher(CartesianTarget, target_topic, qos)
    pub_j = node.create_publisher(JointState, joint_topic, qos) if joint_topic else None
    pubs = [p for p in (pub_t, pub_j) if p is not None]
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() < 1 for p in pubs):
        if time.monotonic() > deadline:
            print("no subscriber matched", file=sys.stderr)
            sys.exit(3)
        time.sleep(0.01)
    sent = {"target": [], "joints": []}
    for i in range(n):
        stamp = node.get_clock().now().to_msg()
        t = CartesianTarget()
        t.header.stamp = stamp
        t.header.frame_id = "base"
        t.x, t.y, t.phi = 0.1 * i + 1 / 3, -0.05 * i, 0.01 * i - 1.0
        t.x_dot, t.y_dot, t.phi_dot = 1.5 + i, -2.5, 1e-3 * i
        t.x_ddot, t.y_ddot, t.phi_ddot = -0.25 * i, 7.0, 1 / 7
        t.phi_specified = i % 2 == 0
        t.index = i
        t.final = i == n - 1
        pub_t.publish(t)
        j = JointState()
        j.header.stamp = stamp
        j.name = ["j0", "j1", "j2"]
        j.position = [0.1 * i, 0.2 * i + 1 / 3, -0.3 * i]
        j.velocity = [1.0, -1.0, 0.5 * i]
        j.effort = [] if i == 0 else [0.01 * i, 0.02, -0.03]
        if pub_j is not None:
            pub_j.publish(j)
        sent["target"].append({
            "sec": stamp.sec, "nanosec": stamp.nanosec, "frame_id": t.header.frame_id,
            **{k: getattr(t, k) for k in ("x", "y", "phi", "x_dot", "y_dot", "phi_dot",
                                          "x_ddot", "y_ddot", "phi_ddot", "phi_specified",
                                          "index", "final")}})
        sent["joints"].append({"sec": stamp.sec, "nanosec": stamp.nanosec, "name": list(j.name),
                               "position": list(j.position), "velocity": list(j.velocity),
                               "effort": list(j.effort)})
    acked = all(p.wait_for_all_acked(Duration(seconds=timeout)) for p in pubs)
    with open(out, "w") as f:
        json.dump(sent, f)
    print("published", n, "acked" if acked else "NOT ACKED", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(0 if acked else 4)
''')

# The in-process API: Recorder composed with a publisher node on one EventsExecutor.
IN_PROCESS = textwrap.dedent('''
    import sys, time
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from redlink_msgs.msg import CartesianTarget
    from redlink_nodes.recorder import Recorder, recorder_qos

    n, out = int(sys.argv[1]), sys.argv[2]
    rclpy.init()
    executor = EventsExecutor()
    recorder = Recorder(output=out, topics=["/inproc"], node_name="inproc_recorder")
    pub_node = Node("inproc_pub")
    pub = pub_node.create_publisher(CartesianTarget, "/inproc", recorder_qos())
    executor.add_node(recorder)
    executor.add_node(pub_node)
    deadline = time.monotonic() + 20
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for i in range(n):
        pub.publish(CartesianTarget(index=i, x=float(i)))
    while recorder.message_counts().get("/inproc", 0) < n and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    summary = recorder.close()
    print(summary, flush=True)
    executor.shutdown()
    recorder.destroy_node()
    pub_node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(0 if summary.message_count == n else 5)
''')


def _start_recorder(procs, bag: Path, topics: list[str] | None, *extra: str):
    args = ["-m", "redlink_nodes.recorder", "--ros-args", "-p", f"output:={bag}"]
    if topics is not None:
        args += ["-p", f"topics:=[{','.join(topics)}]"]
    for item in extra:
        args += ["-p", item]
    return procs.start_python(args, name="recorder")


def _publish(procs, run_dir: Path, n: int = N, joints: str = JOINTS) -> dict:
    script = run_dir / "publisher.py"
    script.write_text(PUBLISHER)
    sent_path = run_dir / "sent.json"
    pub = procs.start_python([script, n, TARGET, joints, sent_path, DISCOVERY_TIMEOUT],
                             name="publisher")
    rc = pub.wait(timeout=60)
    assert rc == 0, pub.output()
    return json.loads(sent_path.read_text())


def _field(msg, name):
    value = getattr(msg, name)
    return [float(v) for v in value] if not isinstance(value, (str, bool, int, float)) else value


def _check_messages(received: dict, sent: dict) -> None:
    """Compare one reader's decoded messages with what the publisher sent."""
    assert set(received) >= {TARGET, JOINTS}, sorted(received)
    targets = [m for _t, m in received[TARGET]]
    joints = [m for _t, m in received[JOINTS]]
    assert len(targets) == len(sent["target"]) == N
    assert len(joints) == len(sent["joints"]) == N
    for msg, exp in zip(targets, sent["target"]):
        assert msg.header.stamp.sec == exp["sec"] and msg.header.stamp.nanosec == exp["nanosec"]
        assert msg.header.frame_id == exp["frame_id"]
        for key in ("x", "y", "phi", "x_dot", "y_dot", "phi_dot", "x_ddot", "y_ddot",
                    "phi_ddot", "phi_specified", "index", "final"):
            assert getattr(msg, key) == exp[key], (key, getattr(msg, key), exp[key])
    for msg, exp in zip(joints, sent["joints"]):
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (exp["sec"], exp["nanosec"])
        assert list(msg.name) == exp["name"]
        for key in ("position", "velocity", "effort"):
            assert _field(msg, key) == exp[key], (key, _field(msg, key), exp[key])
    times = [t for t, _m in received[TARGET]]
    assert times == sorted(times) and all(t > 0 for t in times)


def _check_bag(bag: Path, sent: dict) -> None:
    assert (bag / "metadata.yaml").is_file()
    assert len(list(bag.glob("*.mcap"))) == 1
    by_rosbags = read_bag(bag)
    by_mcap = read_bag_mcap(bag)
    assert set(by_rosbags) == set(by_mcap) == {TARGET, JOINTS}
    _check_messages(by_rosbags, sent)
    _check_messages(by_mcap, sent)
    for topic in (TARGET, JOINTS):   # the two readers agree on the log times too
        assert [t for t, _ in by_rosbags[topic]] == [t for t, _ in by_mcap[topic]]
    summary = bag_summary(bag)
    assert summary["complete"]
    assert summary["topics"] == {
        JOINTS: {"type": "sensor_msgs/msg/JointState", "count": N},
        TARGET: {"type": "redlink_msgs/msg/CartesianTarget", "count": N},
    }
    assert summary["message_count"] == 2 * N


# ----------------------------------------------------------------------------- messages

def test_interfaces_import_and_constants():
    from redlink_msgs.msg import CartesianTarget, ControllerState, ResolverState
    from redlink_msgs.srv import FailJoint

    assert [ResolverState.STATUS_OK, ResolverState.STATUS_UNREACHABLE,
            ResolverState.STATUS_NEAR_SINGULAR, ResolverState.STATUS_AT_LIMIT,
            ResolverState.STATUS_INVALID_TARGET, ResolverState.STATUS_TOO_FEW_JOINTS,
            ResolverState.STATUS_LOW_TRANSMISSION] == list(range(7))
    target = CartesianTarget(x=1.0, phi_specified=True, index=3, final=True)
    assert (target.x, target.phi_specified, target.index, target.final) == (1.0, True, 3, True)
    fields = ControllerState.get_fields_and_field_types()
    assert fields["output"] == "sequence<double>" and fields["saturated"] == "sequence<boolean>"
    from redlink_msgs.msg import JointModes
    assert (JointModes.HEALTHY, JointModes.LOCKED, JointModes.LIMP) == (0, 1, 2)
    assert JointModes.get_fields_and_field_types()["modes"] == "sequence<uint8>"
    assert FailJoint.Request.get_fields_and_field_types() == {"joint": "int32", "mode": "string"}
    assert FailJoint.Response.get_fields_and_field_types() == {"success": "boolean",
                                                               "message": "string"}


# Unit expected in the comment of each numeric field (the comments travel in every bag).
EXPECTED_UNITS = {
    "msg/CartesianTarget": {
        "x": "(m)", "y": "(m)", "phi": "(rad)", "x_dot": "(m/s)", "y_dot": "(m/s)",
        "phi_dot": "(rad/s)", "x_ddot": "(m/s^2)", "y_ddot": "(m/s^2)",
        "phi_ddot": "(rad/s^2)", "index": "dimensionless"},
    "msg/ResolverState": {
        "w": "m^2", "w_p": "m^2", "tau": "dimensionless", "condition_number": "dimensionless",
        "redundant_parameters": "(rad)", "solve_time": "(s)", "iterations": "dimensionless",
        "index": "dimensionless"},
    "msg/ControllerState": {
        "reference": "(rad)", "reference_velocity": "(rad/s)",
        "reference_acceleration": "(rad/s^2)", "feedback": "(rad)",
        "feedback_velocity": "(rad/s)", "error": "(rad)", "error_velocity": "(rad/s)",
        "output": "(N*m)", "index": "dimensionless"},
    "msg/JointModes": {"position": "(rad)", "index": "dimensionless"},
    "srv/FailJoint": {"joint": "0-based"},
}


def _idl_field_comments(idl: str) -> dict[str, str]:
    """field name -> the @verbatim comment text rosidl generated just before it."""
    pattern = re.compile(
        r'@verbatim \(language="comment", text=\s*((?:"(?:[^"\\]|\\.)*"\s*)+)\)\s*'
        r'(?:@\w+ \([^)]*\)\s*)*[\w:<>, ]+?\s(\w+)(?:\[\d+\])?;')
    return {m.group(2): "".join(re.findall(r'"((?:[^"\\]|\\.)*)"', m.group(1)))
            for m in pattern.finditer(idl)}


@pytest.mark.parametrize("iface", sorted(EXPECTED_UNITS))
def test_generated_definitions_carry_unit_comments(iface):
    import redlink_msgs
    from redlink.analysis.bag import find_msg_file

    kind, name = iface.split("/")
    share = Path(sys.prefix) / "share" / "redlink_msgs"
    assert Path(redlink_msgs.__file__).is_file()
    src = (share / kind / f"{name}.{kind}").read_text()
    idl = (share / kind / f"{name}.idl").read_text()     # generated by rosidl_adapter
    comments = _idl_field_comments(idl)
    # Every field in the source has a comment in the generated IDL ...
    declared = re.findall(r"^\s*[\w/]+(?:\[\d*\])?\s+(\w+)\s*(?:#|$)", src, flags=re.M)
    assert declared, src
    for fld in declared:
        assert comments.get(fld, "").strip(), f"{iface}.{fld} has no comment in {name}.idl"
    # ... and the numeric ones name their unit.
    for fld, unit in EXPECTED_UNITS[iface].items():
        assert unit in comments[fld], f"{iface}.{fld}: {comments[fld]!r} lacks {unit!r}"
    if kind == "msg":
        assert find_msg_file(f"redlink_msgs/msg/{name}") == share / "msg" / f"{name}.msg"


# ----------------------------------------------------------------------------- recorder

@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "SIGINT twice"])
def test_recorder_process_records_what_was_published(procs, run_dir, how):
    bag = run_dir / "bag"
    rec = _start_recorder(procs, bag, [TARGET, JOINTS])
    sent = _publish(procs, run_dir)
    assert rec.alive(), rec.output()
    if how == "SIGINT twice":   # a second signal while closing must not corrupt the bag
        rec.signal_group(signal.SIGINT)
        rec.signal_group(signal.SIGINT)
        rc = rec.wait()
    else:
        rc = rec.stop(getattr(signal, how))
    assert rc == 0, rec.output()
    assert f"{2 * N} message(s) on 2 topic(s)" in rec.stdout(), rec.output()
    _check_bag(bag, sent)

    # The embedded definitions are the installed .msg texts, unit comments included.
    from mcap.reader import make_reader

    with next(bag.glob("*.mcap")).open("rb") as fh:
        schemas = {s.name: s.data.decode() for s in make_reader(fh).get_summary().schemas.values()}
    target_def = schemas["redlink_msgs/msg/CartesianTarget"]
    assert "float64 x_dot             # x velocity (m/s)" in target_def
    assert "MSG: std_msgs/Header" in target_def
    metadata = (bag / "metadata.yaml").read_text()
    assert "RIHS01_" in metadata and "redlink_msgs/msg/CartesianTarget" in metadata


def test_recorder_records_every_topic_when_none_given(procs, run_dir):
    bag = run_dir / "bag_all"
    rec = _start_recorder(procs, bag, None, "discovery_period:=0.2")
    sent = _publish(procs, run_dir)
    assert rec.stop(signal.SIGINT) == 0, rec.output()
    got = read_bag(bag, topics=[TARGET, JOINTS])
    _check_messages(got, sent)
    assert {TARGET, JOINTS} <= set(bag_summary(bag)["topics"])


def test_recorder_killed_with_sigkill_leaves_a_recoverable_bag(procs, run_dir, wait_until):
    bag = run_dir / "bag_killed"
    rec = _start_recorder(procs, bag, [TARGET, JOINTS], "flush_period:=0.1")
    sent = _publish(procs, run_dir)

    def flushed_everything():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)
            try:
                got = read_bag_mcap(bag, recover=True)
            except BagError:
                return False
        return all(len(got.get(t, [])) == N for t in (TARGET, JOINTS))

    wait_until(flushed_everything, message=lambda: "the recorder to flush\n" + rec.output())
    rec.signal_group(signal.SIGKILL)
    assert rec.wait() == -signal.SIGKILL

    with pytest.raises(BagError, match="missing metadata.yaml"):
        read_bag(bag)
    with pytest.raises(BagError, match=r"bag_killed\.mcap is truncated"):
        read_bag_mcap(bag)
    with pytest.warns(BagTruncatedWarning, match=r"recovered 80 message\(s\)"):
        got = read_bag(bag, recover=True)
    _check_messages(got, sent)
    assert bag_summary(bag)["complete"] is False


def test_a_signal_while_the_recorder_ends_by_itself_is_no_kill(procs, run_dir, probe):
    """The recorder ends by itself at the simulator's final status (``finish_on``), and SIGINT
    keeps coming while it ends (a launcher stops every process at the end of a run): it
    exits 0 with a complete bag. (While the interpreter finalizes, Python puts its signal
    handlers back to the default action, and a SIGINT then killed a recorder that had
    already closed its bag: exit -2.)"""
    import os
    import time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from redlink_nodes.base import DIAGNOSTICS_QOS, RUN_STATUS
    bag = run_dir / "bag_ends"
    # Subscribed at once, as a run's recorder is (the launcher names every topic's type):
    # else its own finish_on subscription could see the status before the recording one exists.
    rec = _start_recorder(procs, bag, ["/diagnostics"], "types:=[/diagnostics=diagnostic_msgs/msg/DiagnosticArray]")
    probe.spin_until(bag.exists, message="the recorder's bag")
    pub = probe.node.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
    pub.publish(DiagnosticArray(status=[DiagnosticStatus(name=RUN_STATUS, level=DiagnosticStatus.OK,
                                                         message="finished")]))
    probe.spin_until(lambda: "closing the bag" in rec.stderr() or not rec.alive(),
                     message="the recorder to see the run's end")
    signals = 0
    while rec.alive():
        os.kill(rec.pid, signal.SIGINT)
        signals += 1
        time.sleep(0.01)
    assert rec.wait() == 0, (signals, rec.output())
    assert bag_summary(bag)["complete"] is True
    assert [st.message for _, m in read_bag(bag)["/diagnostics"] for st in m.status] == ["finished"]


def test_recorder_refuses_an_existing_output(procs, run_dir):
    bag = run_dir / "exists"
    bag.mkdir()
    rec = _start_recorder(procs, bag, [TARGET])
    assert rec.wait() == 1
    assert "exists already" in rec.stderr()


def test_recorder_class_in_process(procs, run_dir):
    script = run_dir / "in_process.py"
    script.write_text(IN_PROCESS)
    bag = run_dir / "bag_inproc"
    proc = procs.start_python([script, 25, bag], name="in_process")
    assert proc.wait(timeout=60) == 0, proc.output()
    got = read_bag_mcap(bag)
    assert [m.index for _t, m in got["/inproc"]] == list(range(25))
    assert [m.x for _t, m in read_bag(bag)["/inproc"]] == [float(i) for i in range(25)]


def test_cartesian_target_crosses_two_processes(procs, run_dir):
    """A plain publisher/subscriber pair of CartesianTarget in two processes."""
    sub = run_dir / "sub.py"
    sub.write_text(textwrap.dedent('''
        import json, sys, time
        import rclpy
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from redlink_msgs.msg import CartesianTarget
        rclpy.init()
        node = Node("sub")
        got = []
        node.create_subscription(CartesianTarget, "/cartesian_target",
                                 lambda m: got.append((m.index, m.x, m.final)), 100)
        ex = EventsExecutor(); ex.add_node(node)
        deadline = time.monotonic() + 30
        while not (got and got[-1][2]) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        print(json.dumps(got), flush=True)
        sys.exit(0 if got and got[-1][2] else 1)
    '''))
    subscriber = procs.start_python([sub], name="sub")
    sent = _publish(procs, run_dir, joints="")
    assert subscriber.wait(timeout=30) == 0, subscriber.output()
    got = json.loads(subscriber.stdout().strip().splitlines()[-1])
    assert got == [[t["index"], t["x"], t["final"]] for t in sent["target"]]
