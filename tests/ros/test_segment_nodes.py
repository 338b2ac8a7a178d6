"""Segment nodes (issue 16, part 2): the segmented method with one ``segment_resolver``
process per segment, their messages over DDS (``resolver.segment_nodes``).

A uniform 20-link arm on trajectory B, three segments, one period per hop, lockstep:

* the run through eight processes (recorder, three segments, resolver, controller,
  generator, simulator), with a joint locked half way, equals :mod:`redlink.runner` with the
  segments inside one process, bit for bit: the processes exchange exactly what the
  in-process segments exchange;
* a segment process killed 0.3 s into the 2 s path: the resolver waits
  ``resolver.segment_timeout`` (0.5 s here), restarts the exchange, takes the silent
  segment as dead, has the simulator lock its joints and runs its messages itself
  (weight 0); the run finishes and, after a recovery window of 0.2 s of simulated time,
  the arm tracks the path within 1 mm;
* a peer without the run key forging requests, replies and neighbour messages all through
  a run changes nothing: every forgery is dropped and counted.
"""

from __future__ import annotations

import contextlib
import os
import signal
from pathlib import Path

import numpy as np

from redlink.analysis.bag import read_bag
from redlink.analysis.loaders import load_bag
from redlink.config import load_scenario
from redlink.redundancy.segmented import segment_blocks
from redlink.runner import run

from stack_runs import children, cli_args, cmdline, find_bag, final_status, flushed_count, gone, run_cli

SCENARIO = "lecture_4r_B"
SEGMENTS = {"mechanism.preset": "uniform", "mechanism.n": 20, "mechanism.reach": 0.5,
            "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 1.0,
            "trajectory.hold": 0.0, "resolver.method": "segmented", "resolver.objective": "manipulability",
            "resolver.gain": 5.0, "controller.omega_n": 30.0, "resolver.segments": 3, "resolver.segment_delay": 1,
            "resolver.segment_nodes": True, "scenario.name": "uniform20_segment_nodes"}
#: After a segment's joints lock, the rest of the arm takes over within this (s, simulated).
RECOVERY = 0.2
#: Task-space tracking bound after the recovery (m): in one process, the same joints
#: locked at 0.3-0.6 s stay within 0.25 mm after 0.2 s (bench/segment_lock_study.py).
TRACKING_AFTER_RECOVERY = 1e-3


def test_segment_nodes_in_lockstep_equal_the_segments_in_one_process(tmp_path):
    """With a joint of segment 1 locked half way (sim.failures): its health reaches the
    segment in each request, as in one process."""
    sets = {**SEGMENTS, "sim.failures": ["9:locked@0.5"]}
    r = run_cli(tmp_path / "segments", SCENARIO, sets)
    assert r.returncode == 0, r.explain()
    for k, block in enumerate(segment_blocks(20, 3)):
        log = (r.bag / "logs" / f"segment_resolver_{k}.log").read_text()
        assert f"segment {k} of 3: joints {block.start}..{block.stop - 1}" in log, log
    ref = run(load_scenario(SCENARIO, {**sets, "resolver.segment_nodes": False}))
    assert ref.ok and ref.steps == r.steps == 1000
    d = r.data
    q = np.array([m.position for _, m in d["/joint_states"]])
    tau = np.array([m.data for _, m in d["/effort_command"]])
    np.testing.assert_array_equal(q, ref.q, err_msg="/joint_states position vs the runner's q")
    np.testing.assert_array_equal(tau, ref.tau, err_msg="/effort_command vs the runner's tau")
    assert len(d["/joint_modes"]) == 1 and d["/joint_modes"][0][1].index == 500
    assert np.all(q[501:, 9] == q[501, 9])        # held where the plant locked it


def test_a_killed_segment_node_is_locked_and_the_others_carry_its_share(procs, run_dir, domain_id, wait_until):
    sets = {**SEGMENTS, "trajectory.duration": 2.0, "resolver.segment_timeout": 0.5,
            "scenario.name": "uniform20_segment_killed"}
    bags = run_dir / "bags"
    launcher = procs.start_python(cli_args(SCENARIO, sets, bags, domain_id), name="redlink")

    # Killed early enough that the lock lands before period 610 (it lands 30-150 periods
    # after the bag shows 300): locked from 610 to 850, the remaining arm takes the branch
    # of its self-motion where a joint reaches its limit before the path's end, in one
    # process too; held there, the arm still ends up to 21 mm off (docs/performance.md,
    # "Where a segment may lock").
    def under_way():
        assert launcher.alive(), launcher.output()
        return flushed_count(bags, "/joint_states") >= 300
    wait_until(under_way, timeout=240, interval=0.2, message="the run to be 0.3 s in")
    [victim] = [pid for pid in children(launcher.pid) if "__node:=segment_resolver_1" in cmdline(pid)]
    try:
        os.kill(victim, signal.SIGKILL)
        assert launcher.wait(timeout=300) == 0, launcher.output()
    finally:
        with contextlib.suppress(ProcessLookupError):
            if not gone(victim):
                os.kill(victim, signal.SIGKILL)
    out = launcher.stdout()
    assert "segment_resolver_1 died (signal 9); the resolver locks its joints and goes on" in out, out
    bag = find_bag(bags)
    resolver_log = (bag / "logs" / "redundancy_resolver.log").read_text()
    assert "taking segment(s) [1] as dead" in resolver_log, resolver_log
    data = load_bag(bag)
    assert data.sim_status == "finished", data.sim_status
    # The simulator locked segment 1's joints (7..13) at one step, and held them there.
    raw = read_bag(bag)
    modes = [m for _, m in raw["/joint_modes"]]
    locked = np.array(modes[-1].modes) == 1
    block = segment_blocks(20, 3)[1]
    assert locked.tolist() == [j in block for j in range(20)], modes[-1]
    lock_step = modes[-1].index
    assert 300 <= lock_step < 610, lock_step
    held = data.q[lock_step + 1:, block.start:block.stop]
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    # The other two segments carried the task: the end effector on the path after the recovery.
    error = np.hypot(*(data.x - data.x_des).T)
    after = data.t_x >= lock_step * 0.001 + RECOVERY
    assert after.sum() > 500, after.sum()
    assert error[after].max() < TRACKING_AFTER_RECOVERY, (error[after].max(), lock_step)
    resolver = final_status(raw, "redlink/redundancy_resolver")
    counters = {kv.key: kv.value for kv in resolver.values} if resolver is not None else {}
    print(f"segment 1 killed; joints locked from step {lock_step}; tracking error after {RECOVERY} s: "
          f"max {error[after].max() * 1e3:.3f} mm; resolver counters {counters}")


def test_forged_segment_traffic_from_a_peer_without_the_key_changes_nothing(procs, run_dir, domain_id, wait_until):
    """A peer on the domain publishes plausible requests, replies and neighbour messages on
    segment 1's topics all through the run, without the run key: every one is dropped and
    counted, and the run is still the in-process run bit for bit."""
    report = run_dir / "intruder.txt"
    here = Path(__file__).resolve().parent
    intruder = procs.start_python([str(here / "segment_intruder.py"), "1", str(report)], name="segment_intruder")
    wait_until(report.exists, timeout=60, message="the intruder to publish")
    sets = {**SEGMENTS, "trajectory.duration": 0.5, "scenario.name": "uniform20_segment_intruder"}
    r = run_cli(run_dir / "run", SCENARIO, sets, domain_id=domain_id)
    assert intruder.stop(timeout=30) == 0, intruder.output()
    assert r.returncode == 0, r.explain()
    ref = run(load_scenario(SCENARIO, {**sets, "resolver.segment_nodes": False}))
    q = np.array([m.position for _, m in r.data["/joint_states"]])
    np.testing.assert_array_equal(q, ref.q)
    dropped = {}
    for name in ("redlink/redundancy_resolver", "redlink/segment_resolver_0", "redlink/segment_resolver_1",
                 "redlink/segment_resolver_2"):
        status = final_status(r.data, name)
        assert status is not None, name
        dropped[name] = {kv.key: int(kv.value) for kv in status.values if kv.key.endswith("_unauthenticated")}
    print("forged segment traffic dropped:", dropped, report.read_text().strip())
    assert dropped["redlink/redundancy_resolver"].get("dropped_segment_replies_unauthenticated", 0) > 0, dropped
    assert dropped["redlink/segment_resolver_1"].get("dropped_requests_unauthenticated", 0) > 0, dropped
    assert dropped["redlink/segment_resolver_0"].get("dropped_segment_messages_unauthenticated", 0) > 0, dropped
    assert dropped["redlink/segment_resolver_2"].get("dropped_segment_messages_unauthenticated", 0) > 0, dropped
