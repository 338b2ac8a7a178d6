"""Several arms in one domain (issue 13): relative names, namespaces, remaps, QoS in bags,
and the claim of an explicit ``--domain-id``.

Two *different* arms (the lecture's 4R arm on trajectory B and the report's two-link arm)
run at the same time in one domain, each with ``redlink run --namespace``; each bag is
the same, payload for payload, as the same arm run alone in a domain of its own, once the
topic prefix and the MACs are set aside (the MAC covers the topic's resolved name, so
``/arm1/joint_states`` carries another one than ``/joint_states``; the namespaced bag's
MACs are checked under their own names). A remap of one topic moves it, with the
simulator waiting for the remapped name. An explicit domain id where this arm's nodes
already run is refused in one line. Real processes over real DDS; no wall-clock asserts.
"""

from __future__ import annotations

import concurrent.futures
import re
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

from redlink.analysis.loaders import bag_namespace, load_bag
from redlink.config import load_scenario, to_ros_parameters_yaml
from redlink_nodes import provenance
from stack_runs import TEST_RUN_KEY, find_bag, plain, raw_by_topic, run_cli, start_long_run

SHORT = {"trajectory.duration": 0.5, "trajectory.hold": 0.1}
ARMS = {"/arm1": "lecture_4r_B", "/arm2": "report_two_link"}
#: Per-period topics with a MAC in their tag (provenance.TAG_OFFSET).
SEALED = {"/cp_target", "/joint_setpoint", "/joint_states", "/effort_command"}
PIPELINE = ["/cp_target", "/joint_setpoint", "/resolver_state", "/effort_command", "/controller_state",
            "/joint_states", "/ee_pose", "/clock"]
_MAC = re.compile(rb"mac:[0-9a-f]{16}")


def unsealed(buf: bytes) -> bytes:
    """The payload with its MAC's 16 hex digits zeroed (same length, same layout)."""
    return _MAC.sub(b"mac:" + b"0" * 16, buf)


def same_bytes(x: bytes, y: bytes) -> bool:
    """Bit-identical up to the trailing alignment padding (as test_stack's ``same_cdr``)."""
    short, long_ = sorted((x, y), key=len)
    return long_.startswith(short) and len(long_) - len(short) < 4 and not any(long_[len(short):])


def bag_span(bag: Path) -> tuple[int, int]:
    """(first, last) wall-clock receive time of the bag's messages (ns), from its metadata."""
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    start = info["starting_time"]["nanoseconds_since_epoch"]
    return start, start + info["duration"]["nanoseconds"]


@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    """Both arms at once in one leased domain, each under its namespace; then each arm alone
    (the root namespace, a domain of its own). {namespace: (together, alone)}."""
    from redlink_nodes.ros_env import lease_domain_id
    base = tmp_path_factory.mktemp("arms")
    with lease_domain_id() as lease, concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        together = {ns: pool.submit(run_cli, base / f"together{ns.replace('/', '_')}", scenario, SHORT,
                                    domain_id=lease.domain_id, namespace=ns.strip("/"))
                    for ns, scenario in ARMS.items()}
        together = {ns: f.result() for ns, f in together.items()}
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        alone = {ns: pool.submit(run_cli, base / f"alone{ns.replace('/', '_')}", scenario, SHORT)
                 for ns, scenario in ARMS.items()}
        alone = {ns: f.result() for ns, f in alone.items()}
    return {ns: (together[ns], alone[ns]) for ns in ARMS}


def test_two_arms_in_one_domain_at_once_each_equal_to_the_arm_alone(arms):
    spans = {}
    for ns, (together, alone) in arms.items():
        assert together.returncode == 0, together.explain()
        assert alone.returncode == 0, alone.explain()
        bag = together.bag
        assert bag.name.endswith("_" + ns.strip("/")), bag.name          # the arm is in the run folder's name
        spans[ns] = bag_span(bag)
        a, b = raw_by_topic(bag), raw_by_topic(alone.bag)
        # Every topic of the arm under its namespace, its own clock and diagnostics included.
        assert all(t.startswith(ns + "/") for t in a), sorted(a)
        assert {t[len(ns):] for t in a} == set(b), (sorted(a), sorted(b))
        assert len(b["/joint_states"]) == alone.steps
        for topic in sorted(set(b) - {"/diagnostics"}):
            mine, theirs = a[ns + topic], b[topic]
            assert len(mine) == len(theirs), f"{ns}{topic}: {len(mine)} vs {len(theirs)} messages"
            if topic == "/resolver_state":   # solve_time is a wall-clock measurement
                continue
            if topic in SEALED:
                bad = [i for i, (x, y) in enumerate(zip(mine, theirs)) if not same_bytes(unsealed(x), unsealed(y))]
            else:
                bad = [i for i, (x, y) in enumerate(zip(mine, theirs)) if not same_bytes(x, y)]
            assert not bad, f"{ns}{topic}: {len(bad)} of {len(mine)} payloads differ, first at message {bad[0]}"
            if topic in SEALED and mine:
                # The MAC covers the resolved name: valid for /armN/topic, not for the root's.
                assert all(provenance.verify(x, bytes.fromhex(TEST_RUN_KEY), ns + topic) is None for x in mine)
                assert provenance.verify(mine[0], bytes.fromhex(TEST_RUN_KEY), topic) == "bad MAC"
        resolver = [plain(m) for _, m in together.data.get(ns + "/resolver_state", [])]
        reference = [plain(m) for _, m in alone.data.get("/resolver_state", [])]
        for r in resolver + reference:
            r.pop("solve_time")
        assert resolver == reference
        # The simulator's final word is in the arm's own /armN/diagnostics, under the usual name.
        finals = [st for _, m in together.data[ns + "/diagnostics"] for st in m.status
                  if st.name == "redlink/manipulator_sim"]
        assert finals and finals[-1].message == "finished"
    # At the same time: each arm's messages were received while the other's were.
    (s1, e1), (s2, e2) = spans.values()
    assert max(s1, s2) < min(e1, e2), spans


def test_analyze_reads_a_namespaced_bag_like_the_arm_alone(arms):
    for ns, (together, alone) in arms.items():
        assert bag_namespace(together.bag) == ns and bag_namespace(alone.bag) == "/"
        mine, theirs = load_bag(together.bag), load_bag(alone.bag)
        assert not mine.missing and mine.sim_status == theirs.sim_status == "finished"
        for field in ("t", "q", "qd", "q_des", "tau", "t_sp", "q_sp"):
            assert np.array_equal(getattr(mine, field), getattr(theirs, field)), field
        # And from the topics alone, for a bag whose metadata does not name the namespace.
        meta = together.bag / "metadata.yaml"
        text = meta.read_text()
        meta.write_text(re.sub(r"\n\s*redlink\.recorder\.namespace: \S+", "", text))
        try:
            assert bag_namespace(together.bag) == ns
        finally:
            meta.write_text(text)


def test_bags_carry_the_offered_qos_in_rosbag2_format(arms):
    """metadata.yaml lists, for every topic, the QoS its publishers offered (rosbag2 Jazzy,
    version 9: a list of dicts); rosbags parses them and the player replays with them, so
    transient-local durability comes back."""
    from mcap.reader import make_reader
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosReliability

    from redlink_nodes.player import offered_qos, replay_qos
    together, alone = arms["/arm1"]
    keys = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
    for bag, ns in ((together.bag, "/arm1"), (alone.bag, "")):
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert info["version"] == 9
        topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
        for topic in PIPELINE + ["/joint_modes", "/diagnostics"]:
            profiles = topics[ns + topic]["offered_qos_profiles"]
            assert isinstance(profiles, list) and profiles, (topic, profiles)
            for q in profiles:
                assert set(q) == keys, q
                assert (q["reliability"], q["durability"]) == ("reliable", "transient_local"), (topic, q)
                # History and depth do not travel in DDS discovery: the graph says unknown, 0
                # (what ros2 bag record writes for a publisher in another process too).
                assert (q["history"], q["depth"]) in {("unknown", 0), ("keep_last", 1000)}, (topic, q)
            # One per publisher known when the channel was written (/diagnostics: 1 to 4 nodes).
            assert len(profiles) == 1 or topic == "/diagnostics", (topic, profiles)
        with AnyReader([bag]) as reader:
            parsed = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        for topic in PIPELINE:
            (q,) = parsed[ns + topic]
            assert q.durability == QosDurability.TRANSIENT_LOCAL and q.reliability == QosReliability.RELIABLE
            qos = replay_qos(offered_qos(bag)[ns + topic])
            assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.reliability == ReliabilityPolicy.RELIABLE
        # The MCAP channels carry the same lists (where ros2 bag play reads them from); rosbags
        # pairs metadata and channel by topic, type and QoS: a mismatch reads as an empty topic.
        with next(bag.glob("*.mcap")).open("rb") as fh:
            channels = {c.topic: c.metadata for c in make_reader(fh).get_summary().channels.values()}
        for name, meta in topics.items():
            assert yaml.safe_load(channels[name]["offered_qos_profiles"]) == meta["offered_qos_profiles"], name
        for topic in PIPELINE:
            assert "transient_local" in channels[ns + topic]["offered_qos_profiles"], channels[ns + topic]


def test_a_remapped_topic_moves_and_the_simulator_waits_for_it(procs, run_dir, wait_until):
    """Started by hand (``ros2 run``), the controller and the simulator with
    ``-r effort_command:=torque``: the torques go over /torque, nothing over /effort_command,
    and the simulator, which looks for the controller under the remapped name, runs to the end."""
    cfg = load_scenario("report_two_link", dict(SHORT, **{"sim.wait_for_subscribers": 2}))
    params = run_dir / "params.yaml"
    params.write_text(to_ros_parameters_yaml(cfg))
    env = dict(procs.env, **{provenance.KEY_ENV: TEST_RUN_KEY})
    bag = run_dir / "bag"
    recorder = procs.start_python(["-m", "redlink_nodes.recorder", "--ros-args", "-p", f"output:={bag}",
                                   "-p", "topics:=[torque,effort_command,joint_states]",
                                   "-p", "types:=[torque=std_msgs/msg/Float64MultiArray,"
                                         "effort_command=std_msgs/msg/Float64MultiArray,"
                                         "joint_states=sensor_msgs/msg/JointState]"], env=env)
    wait_until(bag.exists, timeout=60, message="the recorder's bag")
    remap = ["-r", "effort_command:=torque"]
    nodes = [procs.start_python(["-m", module, "--ros-args", "--params-file", params, *(remap if moved else [])],
                                env=env)
             for module, moved in (("redlink_nodes.computed_torque_controller", True),
                                   ("redlink_nodes.trajectory_generator", False))]
    sim = procs.start_python(["-m", "redlink_sim.manipulator_sim", "--ros-args", "--params-file", params, *remap],
                             env=env)
    assert sim.wait(timeout=180) == 0, sim.output() + "".join(n.output() for n in nodes)
    for n in nodes:
        n.stop(signal.SIGINT, timeout=30)
    assert recorder.stop(signal.SIGINT, timeout=30) == 0, recorder.output()
    raw = raw_by_topic(bag)
    steps = 600
    assert len(raw["/torque"]) == steps and len(raw["/joint_states"]) == steps, {t: len(v) for t, v in raw.items()}
    assert not raw.get("/effort_command"), "nothing may go over the name as written"
    # The MAC covers the name on the wire, which writer and reader share.
    start = provenance.TAG_OFFSET["effort_command"]
    assert all(provenance.verify(x, bytes.fromhex(TEST_RUN_KEY), "/torque", start) is None for x in raw["/torque"])
    assert provenance.verify(raw["/torque"][0], bytes.fromhex(TEST_RUN_KEY), "/effort_command") == "bad MAC"


def test_an_explicit_domain_id_where_this_arm_runs_is_refused(procs, run_dir, domain_id, wait_until):
    """Two launches on one id: the second, with the same (root) namespace, is refused in one
    line with exit code 2 before it starts anything; the first runs on undisturbed."""
    launcher, bags, _ = start_long_run(procs, run_dir, domain_id, wait_until, "/joint_states")
    second = run_cli(run_dir / "second", "report_two_link", SHORT, domain_id=domain_id)
    assert second.returncode == 2, second.explain()
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1, second.stderr
    assert lines[0].startswith(f"redlink: invalid parameter: --domain-id = {domain_id} is not allowed: "
                               f"the domain is busy"), lines[0]
    # Whichever of the first run's nodes discovery showed first (the claim stops at the first).
    assert re.search(r"busy, (/(recorder|redundancy_resolver|computed_torque_controller|trajectory_generator|"
                     r"manipulator_sim|redlink_run)(, )?)+ already run there", lines[0]), lines[0]
    assert "--namespace" in lines[0], lines[0]
    assert not (run_dir / "second" / "bags").exists() or not [
        p for p in (run_dir / "second" / "bags").iterdir() if not p.name.startswith(".")]
    assert launcher.alive(), launcher.output()
    launcher.stop(signal.SIGINT, timeout=60)
    bag = find_bag(bags)
    finals = [st.message for _, m in load_bag_diagnostics(bag) for st in m.status if st.name == "redlink/manipulator_sim"]
    assert finals and "stopped at step" in finals[-1], finals    # interrupted by us, not disturbed


def load_bag_diagnostics(bag: Path):
    from redlink.analysis.bag import read_bag
    return read_bag(bag, ["/diagnostics"]).get("/diagnostics", [])


def test_an_invalid_namespace_is_one_line(run_dir):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "run", "lecture_4r_B", "--namespace", "arm-1",
                        "--bags", str(run_dir / "bags")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip() == ("redlink: invalid parameter: --namespace = 'arm-1' is not allowed: expected a ROS "
                                "namespace: names of letters, digits and _ (not starting with a digit, no __) "
                                "separated by /, e.g. arm1 or /cell2/arm1"), r.stderr
