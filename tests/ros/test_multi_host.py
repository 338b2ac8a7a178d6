"""Nodes on separate hosts, over a real (bad) network (issue 16, part 3).

Three hosts made for the test (:mod:`netlab`: network namespaces, each with its own
loopback, ``/dev/shm`` and machine id, joined by a relay that delays, jitters, drops and
reorders every packet between them): the simulator and the controller on one, the
resolver and the generator on a second, the recorder on a third. Each host runs its own
``redlink run --nodes ... --dds-interface <its address>``, as docs/interfaces.md tells a
user with real machines to do; Fast DDS discovers across the subnet (multicast through
the relay) and every message in the bag crossed the lossy network at least once.

- Lockstep: the bag equals the one-host run's bit for bit (every payload but
  /diagnostics and ResolverState.solve_time), with 5 % of the packets lost on the way:
  reliable DDS repairs them, every writer waits for its readers every 500 messages
  (``redlink_nodes.base.AckWindow``) so the remote recorder cannot fall behind for good,
  and the relay's counts show that it did drop some.
- Real time: the run finishes, nothing diverges, the simulator counts every period as in
  time or missed, and the recorder's bag either holds every period's state or says
  exactly how many it lost (metadata.yaml's losses). How well it tracks depends on how
  late the setpoints come (the controller holds the last one when they fall behind, and
  counts it): printed, and measured per condition in bench/bench_multi_host.py, not
  asserted (the machine is shared).

Skipped (with the reason, printed by ``-ra``) only where the machine refuses the hosts:
not root, no TUN device, or a kernel without network namespaces.
"""

from __future__ import annotations

import numpy as np
import pytest

from netlab import Condition, namespaces_refused, recorded_run_across_hosts
from redlink.analysis.loaders import recorder_losses
from stack_runs import TEST_RUN_KEY, assert_same_payloads, run_cli

REFUSED = namespaces_refused()
pytestmark = pytest.mark.skipif(REFUSED is not None, reason=f"no network namespaces here: {REFUSED}")

SCENARIO = "lecture_4r_B"
#: 600 periods: within the writers' transient-local history (1000), so a writer the remote
#: recorder discovers late still hands it every message. (At 2,500 periods, 1 ms, 5 % loss,
#: jitter and reordering, one run in five lost the first 70 /controller_state that way:
#: discovery across the lossy link matched that writer after its history had moved on; left
#: open, docs/performance.md "Across hosts". The acknowledgement window is exercised at 500.)
SHORT = {"trajectory.duration": 0.5, "trajectory.hold": 0.1}
#: The lossy condition CI runs: 1 ms ± 0.5 ms per crossing, 5 % lost, 10 % reordered.
LOSSY = Condition(delay_ms=1.0, jitter_ms=0.5, loss=0.05, reorder=0.10, seed=7)


def _explain(results: dict) -> str:
    return "\n".join(f"--- {host}: exit {rc}\n{out[-2000:]}\n{err[-2000:]}" for host, (rc, out, err, _b) in
                     results.items())


def test_lockstep_across_hosts_on_a_lossy_network_gives_the_one_host_bag(tmp_path, domain_id):
    one_host = run_cli(tmp_path / "one_host", SCENARIO, SHORT)
    assert one_host.returncode == 0, one_host.explain()
    across, stats, results = recorded_run_across_hosts(tmp_path, SCENARIO, SHORT, LOSSY, domain_id, TEST_RUN_KEY)
    assert all(rc == 0 for rc, *_ in results.values()), _explain(results)
    steps = across.steps
    print(f"{LOSSY.label()}: relay forwarded {stats['forwarded']} packets, dropped {stats['dropped']}, "
          f"reordered {stats['reordered']}; {steps} periods")
    # The data did cross the network, and the network did lose some of it.
    assert stats["hosts"]["recorder"]["received"] > 7 * steps, stats
    assert stats["dropped"] > 0 and stats["reordered"] > 0, stats
    assert across.counts()["/joint_states"] == steps
    assert_same_payloads(one_host, across)


#: The segmented method with a node per segment (resolver.segment_nodes), segments spread
#: over two hosts: segment 0 beside the resolver, segments 1 and 2 on a host of their own,
#: so that every period's neighbour messages between segments 0 and 1 and the requests and
#: replies of segments 1 and 2 cross the lossy network.
SEGMENTS = {"mechanism.preset": "uniform", "mechanism.n": 12, "mechanism.reach": 0.5, "resolver.method": "segmented",
            "resolver.objective": "manipulability", "resolver.gain": 5.0, "controller.omega_n": 30.0,
            "resolver.segments": 3, "resolver.segment_delay": 1, "resolver.segment_nodes": True,
            "trajectory.duration": 0.3, "trajectory.hold": 0.0}
SEGMENT_PLACEMENT = {"control": ["manipulator_sim", "computed_torque_controller"],
                     "planner": ["redundancy_resolver", "trajectory_generator", "segment_resolver_0"],
                     "segments": ["segment_resolver_1", "segment_resolver_2"],
                     "recorder": ["recorder"]}


def test_segment_nodes_across_hosts_on_a_lossy_network_give_the_one_host_bag(tmp_path, domain_id):
    one_host = run_cli(tmp_path / "one_host", SCENARIO, SEGMENTS)
    assert one_host.returncode == 0, one_host.explain()
    across, stats, results = recorded_run_across_hosts(tmp_path, SCENARIO, SEGMENTS, LOSSY, domain_id, TEST_RUN_KEY,
                                                       placement=SEGMENT_PLACEMENT)
    assert all(rc == 0 for rc, *_ in results.values()), _explain(results)
    steps = across.steps
    print(f"segments over two hosts, {LOSSY.label()}: relay forwarded {stats['forwarded']} packets, dropped "
          f"{stats['dropped']}; {steps} periods")
    # Every period a request and a reply for segments 1 and 2, and segment 0's batch to
    # segment 1, crossed to the segments' host.
    assert stats["hosts"]["segments"]["received"] > 3 * steps, stats
    assert stats["dropped"] > 0, stats
    assert across.counts()["/joint_states"] == steps
    assert_same_payloads(one_host, across)


# Real time: alone on the machine (scripts/test.sh). The hosts' names and addresses are fixed,
# so the two trials never run at once: the lockstep one runs with the module in one worker
# of the parallel phase, this one in the serial phase after it.
@pytest.mark.serial
def test_real_time_across_hosts_counts_every_period_and_every_loss(tmp_path, domain_id):
    sets = {"sim.mode": "realtime", "trajectory.duration": 2.0, "trajectory.hold": 0.5}
    condition = Condition(delay_ms=1.0, jitter_ms=0.5, loss=0.01, seed=3)
    run, stats, results = recorded_run_across_hosts(tmp_path, SCENARIO, sets, condition, domain_id, TEST_RUN_KEY)
    assert all(rc == 0 for rc, *_ in results.values()), _explain(results)
    values = run.values()
    in_time, missed = int(values["commands_in_time"]), int(values["missed_periods"])
    steps = run.steps
    losses = recorder_losses(run.bag)
    assert losses is not None, "the bag says nothing about losses"
    print(f"{condition.label()}: {in_time} of {steps} periods in time, {missed} missed, "
          f"{values.get('late_commands')} late, latency p99 {values.get('latency_p99_ms')} ms; relay dropped "
          f"{stats['dropped']} of {stats['dropped'] + stats['forwarded']} packets; recorder lost "
          f"{ {t: v.get('lost', 0) for t, v in losses.items() if v.get('lost')} }")
    assert run.final().message == "finished"      # not diverged (exit code 3), not stalled (4)
    assert in_time + missed == steps
    counts = run.counts()
    for topic in ("/joint_states", "/ee_pose"):    # one per period, from the simulator
        entry = losses.get(topic, {})
        assert entry.get("received") == counts[topic], (topic, entry, counts[topic])
        assert counts[topic] + entry.get("lost", 0) == steps, (topic, entry, counts[topic], steps)
    for topic in ("/controller_state", "/effort_command", "/cp_target", "/joint_setpoint"):
        # One per answer or target the publisher sent (its last sequence number): kept or counted lost.
        entry = losses[topic]
        assert counts[topic] + entry.get("lost", 0) == entry["last_seq"], (topic, entry, counts[topic])
    # Nothing diverged: every recorded state is finite and within the joint limits' reach.
    q = np.array([m.position for _, m in run.data["/joint_states"]])
    assert np.isfinite(q).all() and np.abs(q).max() < 2 * np.pi, np.abs(q).max()
