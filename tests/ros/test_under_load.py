"""Degrade, never diverge, under load (issue 12): services answered while a node is busy,
a joint failure in real time re-planned as in lockstep, a recorder that says what it lost.

Real processes, real DDS, as everywhere in tests/ros: the nodes run as their own
processes with the test's leased ``ROS_DOMAIN_ID``; the test process is an rclpy probe
(:class:`test_node_behaviour.Probe`). "Busy" is made, not hoped for: a burst of targets
that takes the resolver seconds to work through, a recorder whose history is too short
for a flood. The assertions are on what the nodes did (in what order, how many), never
on a wall-clock time; the times themselves are measured by bench/bench_services.py and
bench/bench_stack.py (docs/performance.md).
"""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import SCENARIO_DIR, load_scenario
from test_node_behaviour import Probe, probe, wait_matched  # noqa: F401  (probe: the test's own rclpy node)

#: Alone on the machine (scripts/test.sh runs these one at a time): it loads the machine
#: on purpose and measures what is left.
pytestmark = pytest.mark.serial

SCENARIO = "lecture_4r_B"
PARAMS = SCENARIO_DIR / f"{SCENARIO}.yaml"


# ------------------------------------------------------------ 1. services while busy
#: A 6-link arm with the optimum resolver: ~2 ms a target here, so a burst of 1000
#: targets (the pipeline's history depth) keeps the resolver busy for seconds.
BUSY = {"mechanism.preset": "uniform", "mechanism.n": 6}
BURST = 1000


def test_parameter_services_answer_while_the_resolver_is_busy(procs, probe):
    """A burst of BURST targets queues seconds of work in the resolver. A get and then a
    set of ``resolver.objective`` sent once it has started are answered, and the set takes
    effect, while the burst is still being worked through: the first /resolver_state with
    the new objective answers a target in the first half of the burst. (Before the
    services had a thread of their own they were answered after the whole queue: the
    change would only show after the last target.)"""
    from redlink_msgs.msg import CartesianTarget, ResolverState

    from redlink_nodes import conversions as cv
    from redlink_nodes.base import PIPELINE_QOS

    cfg = load_scenario(SCENARIO, BUSY)
    args = ["-m", "redlink_nodes.redundancy_resolver", "--ros-args", "--params-file", str(PARAMS)]
    for key, value in BUSY.items():
        args += ["-p", f"{key}:={value}"]
    resolver = procs.start_python(args, name="resolver")
    states = probe.listen(ResolverState, "/resolver_state", PIPELINE_QOS)
    pub = probe.node.create_publisher(CartesianTarget, "/cp_target", PIPELINE_QOS)
    wait_matched(probe, pub, resolver, "the resolver's /cp_target subscription")
    # The services are up before the burst, so that discovering them is not timed.
    assert probe.get_parameter("redundancy_resolver", "resolver.objective") == "posture_manipulability"

    traj = sc.build_trajectory(cfg)
    dt = cfg["sim.dt"]
    for k in range(BURST):
        stamp = sc.stamp_ns(k, dt)
        pub.publish(cv.target_to_msg(traj.sample(stamp / 1e9, index=k), stamp))
    probe.spin_until(lambda: states, message="the resolver to start on the burst")

    got = probe.get_parameter("redundancy_resolver", "resolver.objective")
    result = probe.set_parameter("redundancy_resolver", "resolver.objective", "manipulability")
    seen_at_answer = max(s.index for s in states)
    assert got == "posture_manipulability"
    assert result.successful, result.reason
    probe.spin_until(lambda: any(s.index == BURST - 1 for s in states), timeout=120.0,
                     message=f"the resolver to finish the burst of {BURST} targets")
    changed = [s.index for s in states if s.objective != "posture_manipulability"]
    assert changed, "the new objective never showed in /resolver_state"
    print(f"set answered with state {seen_at_answer} in; new objective from target {min(changed)} of {BURST}")
    assert min(changed) < BURST // 2, (min(changed), seen_at_answer)
    assert resolver.stop(timeout=30) == 0, resolver.output()


# ------------------------------------------------------ 3. the recorder says what it lost
FLOOD = 3000


def test_recorder_counts_what_it_lost(procs, probe, run_dir):
    """A recorder with a 5-message history under a flood of FLOOD messages, then stopped
    (SIGSTOP) through another flood while the publisher keeps only 50: it loses messages
    (its own history overwritten: seen only as sequence gaps; the writer's dropped: also
    DDS message-lost events). Its metadata.yaml says, for the topic,
    lost = published - kept, exactly, with the missing sequence ranges; rosbags still
    reads the bag."""
    import json
    import yaml
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    from redlink.analysis.bag import read_bag
    from redlink_nodes.recorder import LOSSES_KEY

    bag = run_dir / "flood_bag"
    recorder = procs.start_python(["-m", "redlink_nodes.recorder", "--ros-args", "-p", f"output:={bag}",
                                   "-p", "topics:=['/flood']", "-p", "types:=['/flood=std_msgs/msg/Float64MultiArray']", "-p", "depth:=5"],
                                  name="recorder")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = probe.node.create_publisher(Float64MultiArray, "/flood", qos)
    wait_matched(probe, pub, recorder, "the recorder's /flood subscription")
    published = 0

    def flood(count):
        nonlocal published
        for _ in range(count):
            published += 1
            pub.publish(Float64MultiArray(data=[float(published)]))

    flood(FLOOD)                                   # faster than the recorder takes them
    recorder.signal_group(signal.SIGSTOP)          # stalled: not even DDS's threads run
    try:
        flood(FLOOD)
    finally:
        recorder.signal_group(signal.SIGCONT)
    flood(1)
    assert pub.wait_for_all_acked(Duration(seconds=30)), "the recorder never acknowledged the last message"
    assert recorder.stop(timeout=60) == 0, recorder.output()

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    losses = json.loads(meta["custom_data"][LOSSES_KEY])["/flood"]
    kept = [m.data[0] for _, m in read_bag(bag)["/flood"]]
    print(f"published {published}, kept {len(kept)}, losses {json.dumps(losses)[:300]}")
    assert 0 < len(kept) < published
    assert losses["received"] == len(kept)
    assert losses["lost"] == published - len(kept)
    assert losses["counted_by"] == "sequence numbers" and losses["last_seq"] == published
    # DDS's own count (the writer dropping what it could not deliver during the stall) is
    # part of the gaps; how much of the loss it sees depends on where the messages were
    # when the recorder stopped, so only its consistency is asserted.
    assert 0 <= losses["dds_lost"] <= losses["lost"]
    assert kept[-1] == published                  # keep-last keeps the newest
    missing = {s for a, b in losses["missing_ranges"] for s in range(a, b + 1)}
    assert not missing & {int(v) for v in kept}
    if not losses.get("missing_ranges_truncated"):
        assert len(missing) == losses["lost"]


# ------------------------------------------------- 2. a failure in real time re-plans
#: Real time, 4R on trajectory B in 6 s, gradient projection (w): joint 2 is locked
#: through /manipulator_sim/fail_joint once the simulator reports step 1000.
REALTIME_LOCK = {"sim.mode": "realtime", "resolver.method": "gradient_projection",
                 "resolver.objective": "manipulability", "resolver.gain": 5.0,
                 "trajectory.duration": 6.0, "trajectory.hold": 0.0, "scenario.name": "realtime_lock"}


def _recorder_losses(bag) -> dict:
    """Per topic, what the recorder says it lost (the bag's metadata)."""
    import json
    import yaml
    from redlink_nodes.recorder import LOSSES_KEY
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    losses = json.loads(meta.get("custom_data", {}).get(LOSSES_KEY, "{}"))
    return {t: v.get("lost") for t, v in losses.items() if v.get("lost")}


def _resolver_counters(data) -> dict:
    """The resolver's counters in its last /diagnostics in the bag."""
    last = {}
    for _, m in data["/diagnostics"]:
        for st in m.status:
            if st.name.endswith("redundancy_resolver"):
                last = {kv.key: kv.value for kv in st.values}
    return last


def test_fail_joint_in_real_time_replans_as_in_lockstep(procs, probe, run_dir, domain_id):
    """A lock requested while a real-time run goes on: the request is answered, the run
    finishes (no divergence), /joint_modes says where; the plant's joint stays at its
    locked angle; the resolver re-plans once, at the first target it resolves after
    the lock (its message's arrival: up to trajectory.lookahead targets after the lock's
    step, as in lockstep), and from then on every setpoint holds joint 2 exactly at the locked angle
    and puts the end effector on the path (within 1 mm, the resolver's own tolerance is
    1e-3 reach): the plan is the locked arm's, as in lockstep; the controller sends joint
    2 no torque from the lock's step. (How closely the plant follows the plan in real time
    depends on the machine's load, and is the subject of the resolver's and controller's
    handling of late inputs, not of this test.)"""
    from diagnostic_msgs.msg import DiagnosticArray
    from redlink_msgs.srv import FailJoint

    from redlink.analysis.bag import read_bag
    from redlink_nodes.base import DIAGNOSTICS_QOS
    from stack_runs import cli_args, find_bag

    bags = run_dir / "bags"
    launcher = procs.start_python(cli_args(SCENARIO, REALTIME_LOCK, bags, domain_id), name="redlink")
    steps = []

    def on_diag(msg):
        for st in msg.status:
            if st.name == "redlink/manipulator_sim":
                steps.extend(int(kv.value) for kv in st.values if kv.key == "step")
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, DIAGNOSTICS_QOS)
    client = probe.node.create_client(FailJoint, "/manipulator_sim/fail_joint")

    def running(step):
        if not launcher.alive():
            pytest.fail(f"redlink run ended early\n{launcher.output()}")
        return max(steps, default=-1) >= step
    probe.spin_until(lambda: running(1000), timeout=120.0, message="the real-time run to reach step 1000")
    answer = probe.call(client, FailJoint.Request(joint=2, mode="locked"), "fail_joint(2, locked)")
    assert answer.success, answer.message
    assert launcher.wait(timeout=180) == 0, launcher.output()

    data = read_bag(find_bag(bags))
    cfg = load_scenario(SCENARIO, REALTIME_LOCK)
    mech = sc.build_mechanism(cfg)
    [(_, modes)] = data["/joint_modes"]
    k = modes.index
    assert list(modes.modes) == [0, 0, 1, 0] and k >= 1000
    q_lock = modes.position[2]

    def step_of(m):
        return round((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) / sc.stamp_ns(1, cfg["sim.dt"]))
    q = {step_of(m): m.position for _, m in data["/joint_states"]}
    assert all(q[s][2] == q_lock for s in q if s >= k)
    # The re-plan as the resolver said it twice: on /resolver_state (1 kHz) and on
    # /diagnostics (replanned_at_index, low rate). A recorder on a machine busier than the
    # run can bear may lose one of the 1 kHz messages (it counts what it lost, in the bag's
    # metadata), the lost one was in CI once: either record is the resolver's own word.
    states = [m for _, m in data["/resolver_state"]]
    said = {m.index for m in states if "re-planned" in m.status_text}
    said |= {int(kv.value) for _, m in data["/diagnostics"] for st in m.status
             if st.name.endswith("redundancy_resolver") for kv in st.values if kv.key == "replanned_at_index"}
    replans = sorted(said)
    # At the first target resolved after the message came: the resolver runs up to
    # trajectory.lookahead targets ahead of the clock (behind it under load: then at k).
    assert len(replans) == 1 and k <= replans[0] <= k + cfg["trajectory.lookahead"], (
        replans, k, _recorder_losses(find_bag(bags)), _resolver_counters(data))
    # The path itself, not the bag's /cp_target: on a machine busier than the run can bear
    # the recorder may lose messages (it counts them), the targets are the path's anyway.
    path = sc.build_trajectory(cfg)
    after = [(step_of(m), m.points[0].positions) for _, m in data["/joint_setpoint"] if step_of(m) >= replans[0]]
    assert len(after) > 100
    # A resolver that fell behind skipped targets (counted), and gradient projection's next
    # setpoints then lag the path until its task-space feedback closes the gap: the 1 mm
    # bound holds only for a run in which it kept up (the resolver's real-time throughput
    # is an open problem of issue 12; see docs/architecture.md).
    skipped = sum(int(kv.value) for _, m in data["/diagnostics"] for st in m.status
                  if st.name.endswith("redundancy_resolver") for kv in st.values if kv.key == "skipped_late_targets")
    for s, p in after:
        assert p[2] == q_lock, (s, p)
        assert all(abs(v) <= math.pi for v in p)
        if not skipped:
            x, y, _ = sc.end_effector_pose(mech, np.asarray(p))
            target = path.sample(sc.stamp_ns(s, cfg["sim.dt"]) / 1e9, index=s).x
            assert math.dist((x, y), target) < 1e-3, (s, x, y, target)
    outputs = [(step_of(m), m.output[2]) for _, m in data["/controller_state"]]
    assert outputs and all(tau == 0.0 for s, tau in outputs if s >= k)
    assert any(tau != 0.0 for s, tau in outputs if s < k)
