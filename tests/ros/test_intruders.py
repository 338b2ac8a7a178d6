"""Nothing on the domain can knock the arm over (issue 12): the trials of the issue, each
against a real ``redlink run`` (five processes over DDS) with an outside rclpy publisher
in a process of its own (``intruder.py``), on the same domain.

Each run must finish (exit code 0) and give exactly what ``redlink.runner`` gives for the
scenario, as if nobody had interfered (the setpoints, the torques and the states to
1e-12), and the node the intruder aimed at must have counted what it dropped and named
the intruder once in /diagnostics. The intruder fires at a simulated time (3 s of the
4.5 s run) and writes a report file when it did; a trial whose intruder never fired
fails.
"""

from __future__ import annotations

import functools
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from redlink.config import load_scenario
from redlink_nodes import provenance, wire

from stack_runs import TEST_RUN_KEY, run_cli

HERE = Path(__file__).resolve().parent
SCENARIO = "lecture_4r_B"
AT = 3.0          # s of simulated time at which the intruder publishes


@functools.lru_cache(maxsize=None)
def oracle():
    from redlink.runner import run
    return run(load_scenario(SCENARIO))


def assert_equals_runner(r) -> None:
    """The run is the runner's to 1e-12 (in practice bit for bit): no step was shifted, no
    state corrupted. The torque compared is the one the simulator *applied* (``effort`` of
    /joint_states: the torque over the previous period), and the controller's output; the
    bag's /effort_command holds the intruder's messages too."""
    ref = oracle()
    d = r.data
    tol = dict(rtol=1e-12, atol=1e-12)
    q = np.array([m.position for _, m in d["/joint_states"]])
    applied = np.array([m.effort for _, m in d["/joint_states"]])
    out = np.array([m.output for _, m in d["/controller_state"]])
    sp = np.array([m.points[0].positions for _, m in d["/joint_setpoint"]])
    assert q.shape == ref.q.shape and out.shape == ref.tau.shape and sp.shape == ref.q_des.shape
    np.testing.assert_allclose(q, ref.q, **tol, err_msg="/joint_states vs runner")
    np.testing.assert_allclose(applied[1:], ref.tau[:-1], **tol, err_msg="applied torque vs runner")
    np.testing.assert_allclose(out, ref.tau, **tol, err_msg="/controller_state output vs runner")
    np.testing.assert_allclose(sp, ref.q_des, **tol, err_msg="/joint_setpoint vs runner")
    # The controller's commands, those with the run's MAC and the controller's size, name their steps.
    key = bytes.fromhex(TEST_RUN_KEY)
    labels = [wire.decode_effort(b, with_label=True)[0] for b in r.raw["/effort_command"]
              if provenance.verify(b, key, "/effort_command") is None and wire.decode_effort(b, 4) is not None]
    steps = [provenance.parse_step(label) for label in labels]
    assert set(range(len(ref.tau))) <= set(steps), "a step without its command"


def intruded_run(procs, run_dir, domain_id, kind: str, key: str = TEST_RUN_KEY, intruder_key: str | None = None):
    """A run of SCENARIO with the intruder ``kind`` on its domain (``a+b``: two kinds from
    one process, on different topics); (run, {kind: (messages sent, simulated time)})."""
    from redlink_nodes.provenance import KEY_ENV
    report = run_dir / "intruder.txt"
    env = dict(procs.env)
    env.pop(KEY_ENV, None)
    if intruder_key:
        env[KEY_ENV] = intruder_key
    intruder = procs.start_python([HERE / "intruder.py", kind, AT, report], name="intruder", env=env)
    r = run_cli(run_dir / "stack", SCENARIO, {}, key=key, domain_id=domain_id)
    assert intruder.alive(), intruder.output()
    intruder.stop()
    assert report.exists(), f"the intruder never published (it follows /clock)\n{intruder.output()}"
    sent = {what: (int(count), float(t)) for what, count, t in (line.split() for line in report.read_text().splitlines())}
    assert sorted(sent) == sorted(kind.split("+")), sent
    return r, sent


def values(r, node: str) -> dict:
    """The counters of ``node``'s last /diagnostics status."""
    return r.values(f"redlink/{node}")


def intruder_statuses(r, node: str) -> list[str]:
    return [st.message for _, m in r.data["/diagnostics"] for st in m.status
            if st.name == f"redlink/{node}" and "unexpected publisher /intruder" in st.message]


# ------------------------------------------------------- targets and commands
# One run per pair: a stray target (on /cp_target, the resolver's input) and a stray
# command (on /effort_command, the simulator's) go to different nodes, whose counters are
# separate, so two trials share a run. The flood has a run of its own (the reader may
# overrun under it).
@pytest.mark.parametrize("target, command", [("target_far", "effort_huge"), ("target_nan_huge", "effort_zeros"),
                                             ("target_flood", None)])
def test_stray_targets_and_commands_leave_the_run_untouched(procs, run_dir, domain_id, target, command):
    """Targets: a reachable target far ahead (x = -0.3, y = 0.1, stamp 6 s while the run is
    at 3 s), a NaN target with a huge index, 10,000 targets in a second: the resolver
    refuses them before they touch its continuation (no run key on them). Commands: one
    of 1e9 N·m, or of zeros, from another process: not applied, the pairing of states and
    commands not shifted. Each dropped, counted, the intruder named once; the run is the
    runner's."""
    r, sent = intruded_run(procs, run_dir, domain_id, "+".join(k for k in (target, command) if k))
    assert r.returncode == 0, r.explain()
    assert all(t < 4.5 for _, t in sent.values()), f"the intruder fired after the run: {sent}"
    assert_equals_runner(r)
    v = values(r, "redundancy_resolver")
    assert int(v["dropped_targets_unauthenticated"]) >= 1, v
    if target != "target_flood":
        assert int(v["dropped_targets_unauthenticated"]) == sent[target][0] == 1, v
    else:   # the reader may overrun under the flood, but never at our own targets' expense
        assert sent[target][0] == 10_000
    assert v["intruder_cp_target"] == "1", v
    assert len(intruder_statuses(r, "redundancy_resolver")) == 1
    assert "HMAC" in v["authentication"], v
    sim = values(r, "manipulator_sim")
    if command is None:
        assert "dropped_commands" not in sim and "intruder_effort_command" not in sim, sim
        return
    assert sim["dropped_commands_unauthenticated"] == "1" and sim["dropped_commands"] == "1", sim
    assert sim["intruder_effort_command"] == "1" and "/intruder" in sim["intruders"], sim
    assert len(intruder_statuses(r, "manipulator_sim")) == 1


def test_dropped_commands_never_advance_the_step(procs, run_dir, domain_id):
    """An insider with the run key sends a NaN command, a wrong-size one, one for the step
    before and one 500 steps ahead: all four dropped for their reason, none advances the
    step, and the run is still the runner's."""
    r, sent = intruded_run(procs, run_dir, domain_id, "effort_garbage", intruder_key=TEST_RUN_KEY)
    assert r.returncode == 0, r.explain()
    assert_equals_runner(r)
    v = values(r, "manipulator_sim")
    assert v["dropped_commands"] == "4" and sent["effort_garbage"][0] == 4, v
    assert v["dropped_commands_non_finite"] == "1" and v["dropped_commands_malformed"] == "1", v
    assert v["dropped_commands_stale"] == "1" and v["dropped_commands_future"] == "1", v
    assert "dropped_commands_unauthenticated" not in v
    assert v["intruder_effort_command"] == "1", v


def test_launcher_draws_a_key_and_bags_carry_macs(tmp_path):
    """Without a key of the caller's, ``redlink run`` draws one per run: every per-period
    message carries a MAC, and two runs' MACs differ (while their numbers are equal)."""
    runs = [run_cli(tmp_path / f"r{i}", SCENARIO, {"trajectory.duration": 0.2, "trajectory.hold": 0.0}, key=None)
            for i in range(2)]
    for r in runs:
        assert r.returncode == 0, r.explain()
    a, b = (r.data for r in runs)
    for topic, tag in (("/effort_command", lambda m: m.layout.dim[0].label),
                       ("/joint_setpoint", lambda m: m.header.frame_id),
                       ("/joint_states", lambda m: m.header.frame_id),
                       ("/cp_target", lambda m: m.header.frame_id)):
        ta, tb = [tag(m) for _, m in a[topic]], [tag(m) for _, m in b[topic]]
        assert all(" mac:" in t or t.startswith("mac:") for t in ta), (topic, ta[:3])
        assert ta != tb, topic
    assert [list(m.data) for _, m in a["/effort_command"]] == [list(m.data) for _, m in b["/effort_command"]]
    # The key never lands in the bag: it travels in the nodes' environment only.
    for r in runs:
        saved = load_scenario(r.bag / "scenario.yaml")
        assert saved["provenance.key_file"] == "" and "effort_command=computed_torque_controller" in \
            saved["provenance.writers"]

# ------------------------------------------------------------ falling behind
def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def frozen_run(procs, run_dir, domain_id, wait_until, sets: dict, node: str, seconds: float, latest: float):
    """A real-time run of SCENARIO whose ``node`` process is stopped (SIGSTOP) for
    ``seconds`` of wall time from 1.5 s of simulated time, as a busy machine would starve
    it; (run, the simulated time the freeze began). A freeze later than ``latest`` leaves
    nothing to judge: the test fails."""
    from stack_runs import cli_args, Run
    bags = run_dir / "bags"
    launcher = procs.start_python(cli_args(SCENARIO, sets, bags, domain_id), name="launcher")

    def node_pid():
        for c in _children(launcher.pid):
            if node in Path(f"/proc/{c}/cmdline").read_text(errors="replace"):
                return c
        return None
    pid = wait_until(node_pid, timeout=60, message=f"the {node} process")
    report = run_dir / "freeze.txt"
    freezer = procs.start_python([HERE / "intruder.py", "freeze", 1.5, report, pid, seconds], name="freezer")
    code = launcher.wait(timeout=240)
    freezer.stop()
    assert report.exists(), f"the freeze never happened\n{freezer.output()}\n{launcher.output()}"
    frozen_at = float(report.read_text().split()[2])
    assert frozen_at < latest, f"the freezer came late (at t = {frozen_at} s, asked for 1.5 s): nothing to judge"
    r = Run(SCENARIO, sets, code, launcher.stdout(), launcher.stderr(), bags)
    assert code == 0, r.explain()
    final = r.final()
    if final is None or final.message != "finished":
        # The simulator finished (exit 0, the launcher's line), but its last status is not in
        # the bag: the starved recorder did not acknowledge it, and the simulator says so in
        # its log (a real-time run on two cores; the recorder counts its losses).
        # (The simulator's log: its own process, or the composed real-time loop's.)
        logs = [r.bag / "logs" / f"{name}.log" for name in ("manipulator_sim", "realtime_control_loop")]
        sim_log = "".join(log.read_text() for log in logs if log.exists())
        assert "redlink: finished;" in r.stdout and \
            "/diagnostics: a subscriber did not acknowledge the last messages" in sim_log, \
            (final and final.message, r.explain())
    return r, frozen_at


@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
def test_realtime_resolver_falling_behind_degrades(procs, run_dir, domain_id, wait_until):
    """Real time, the resolver starved for 0.4 s of wall time (SIGSTOP, as a busy machine
    would): it says it fell behind and skips the targets too late to be tracked, counting
    each; the controller holds the last setpoint at rest rather than jumping; the run
    finishes, nothing diverges, no joint beyond its limits, the reference never jumps."""
    r, _ = frozen_run(procs, run_dir, domain_id, wait_until, {"sim.mode": "realtime"}, "redundancy_resolver", 0.4,
                      latest=2.0)
    res = values(r, "redundancy_resolver")
    assert int(res["skipped_late_targets"]) >= 100, res        # 0.4 s at 1 kHz, less the lookahead
    # Every target of the run accounted for by the resolver's last status (at its shutdown):
    # solved, skipped late, lost on the way, or not reached when the run ended.
    accounted = sum(int(res.get(k, 0)) for k in ("targets", "skipped_late_targets", "lost_targets",
                                                 "unresolved_at_end"))
    assert r.final("redlink/redundancy_resolver").message.startswith("stopped"), res
    assert accounted == r.steps, (accounted, r.steps, res)
    assert [st for _, m in r.data["/diagnostics"] for st in m.status
            if st.name == "redlink/redundancy_resolver" and st.message.startswith("falling behind")]
    ctl = {}
    for _, m in r.data["/diagnostics"]:
        for st in m.status:
            if st.name == "redlink/computed_torque_controller":
                ctl.update({kv.key: kv.value for kv in st.values})
    # (Whether fresh setpoints come back, and are approached, depends on the resolver keeping
    # up at 1 kHz at all, which a loaded 2-core machine does not grant: not asserted.)
    assert int(ctl["held_setpoint_periods"]) >= 100, ctl
    q = np.array([m.position for _, m in r.data["/joint_states"]])
    assert np.isfinite(q).all() and np.abs(q).max() <= math.pi + 1e-6
    # The reference the controller tracked never jumps from the held position to the fresh
    # setpoints: its largest step per period stays near the undisturbed path's own (0.078
    # rad: this objective's ridge, docs/architecture.md) plus the approach's share.
    # (Between consecutive steps only: on a machine busier than the run can bear the
    # recorder may lose messages, and counts them.)
    ref = {m.index: np.asarray(m.reference) for _, m in r.data["/controller_state"]}
    steps = [np.abs(ref[k + 1] - ref[k]).max() for k in ref if k + 1 in ref]
    own = np.abs(np.diff(oracle().q_des, axis=0)).max()
    assert len(steps) > 1000 and max(steps) < 1.5 * own + 0.05, (len(steps), max(steps), own)


@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
def test_a_starved_controller_gets_the_arm_braked_not_driven(procs, run_dir, domain_id, wait_until):
    """Real time with the controller in a process of its own, stopped (SIGSTOP) for 0.5 s
    of wall time: no command answers the simulator's periods. It holds the last one for
    sim.command_hold (20 ms), then brakes the arm to rest on its own model (time constant
    sim.brake_time, 50 ms) and says so, instead of driving it for 0.5 s with a torque
    computed for a state long gone; the controller then takes over again and the run
    finishes, no joint beyond its limits."""
    r, frozen_at = frozen_run(procs, run_dir, domain_id, wait_until,
                              {"sim.mode": "realtime", "sim.realtime_loop": "separate"}, "computed_torque_controller",
                              0.5, latest=2.5)
    assert "the simulator braked the arm for" in r.stdout, r.stdout
    sim = values(r, "manipulator_sim")
    assert int(sim["brakes"]) >= 1 and int(sim["braked_periods"]) >= 300, sim   # 0.5 s less the 20 ms hold
    assert [st for _, m in r.data["/diagnostics"] for st in m.status
            if st.name == "redlink/manipulator_sim" and "braking the arm to rest" in st.message]
    q = np.array([m.position for _, m in r.data["/joint_states"]])
    assert np.isfinite(q).all() and np.abs(q).max() <= math.pi + 1e-6
    # Braked: when the controller answers again (0.5 s into the freeze, ten time constants
    # after the hold) the arm is nearly at rest, where a held torque would have kept
    # accelerating it. Judged from the simulator's own log line, not from states in the
    # bag: on two cores the real-time recorder (the lowest FIFO priority) loses 40-75 % of
    # such a run in bursts, counted in metadata.yaml, and a burst over the window judged
    # here failed the test in 3 of 7 runs on main.
    log = (r.bag / "logs" / "manipulator_sim.log").read_text()
    brakes = [(int(m.group(1)), float(m.group(2)), float(m.group(3))) for m in re.finditer(
        r"after (\d+) periods without: control resumed; \|qd\| max (\S+) rad/s when the brake began, (\S+) "
        r"rad/s when it ended", log)]
    freeze = [b for b in brakes if b[0] >= 300]          # the 0.5 s freeze (other brakes: a busy machine)
    assert freeze, brakes
    _, began, ended = max(freeze)
    assert ended < 0.05 * began + 1e-3, freeze


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-x", "-v"]))
