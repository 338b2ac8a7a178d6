"""The whole stack through ``redlink run``: real processes, real DDS, real bags.

Every run goes through the command line (``python -m redlink_nodes.cli run``) with a
leased ``ROS_DOMAIN_ID`` (LOCALHOST discovery, logs inside the run's folder) and is read
back with both bag readers (rosbags and mcap). Runs shared by several tests (the two
shipped scenarios, shortened to 0.5 s + 0.1 s hold) are made once per module and cached.

Nothing here asserts a wall-clock time; waits are on conditions, with timeouts.
"""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from redlink import scenario as sc
from redlink.analysis.run_summary import bag_run_summary
from redlink.config import load_scenario
from stack_runs import (Run, assert_bag_complete, assert_same_payloads, cli_args, final_status, float_leaves, gone,
                        mcap_file, plain, run_cli, start_long_run)

SHORT = {"trajectory.duration": 0.5, "trajectory.hold": 0.1}

CP_TOPICS = ["/cp_target", "/resolver_state"]
JOINT_TOPICS = ["/joint_setpoint", "/effort_command", "/controller_state", "/joint_states", "/ee_pose"]
#: Float fields documented as NaN where undefined (redlink_msgs/ResolverState.msg):
#: the transmission index tau of a serial chain and, where undefined, w_p.
NAN_ALLOWED = {("/resolver_state", "tau"), ("/resolver_state", "w_p")}


# ------------------------------------------------------------------- helpers
def stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class Runs:
    """Module-wide cache: each distinct run is made once and shared by the tests."""

    def __init__(self, base: Path):
        self.base = base
        self.cache: dict = {}

    def get(self, scenario: str, *, single: bool = False, copy: str = "a", extra: dict | None = None) -> Run:
        sets = dict(SHORT, **(extra or {}))
        key = (scenario, single, copy, tuple(sorted(sets.items())))
        if key not in self.cache:
            name = f"{scenario}_{'single' if single else 'multi'}_{copy}_{len(self.cache)}"
            self.cache[key] = run_cli(self.base / name, scenario, sets, single=single)
        return self.cache[key]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    return Runs(tmp_path_factory.mktemp("stack"))


@pytest.fixture(scope="module")
def oracle():
    """redlink.runner results for the shortened scenarios (the one-process oracle)."""
    from redlink.runner import run
    return functools.lru_cache(maxsize=None)(lambda scenario: run(load_scenario(scenario, SHORT)))


# ----------------------------------------------------------- 1. end to end
@pytest.mark.parametrize("scenario", ["lecture_4r_B", "report_two_link"])
def test_end_to_end_multi_process(runs, scenario):
    r = runs.get(scenario)
    assert r.returncode == 0, r.explain()
    assert "finished" in r.stdout, r.explain()
    bag = r.bag
    for name in ("metadata.yaml", "scenario.yaml", "version.json"):
        assert (bag / name).is_file(), f"{name} missing in {bag}: {sorted(p.name for p in bag.iterdir())}"
    mcap_file(bag)
    assert "redlink" in json.loads((bag / "version.json").read_text())
    # scenario.yaml is a --params-file that reproduces the run.
    again = load_scenario(bag / "scenario.yaml")
    assert again["scenario.name"] == scenario
    assert again["trajectory.duration"] == 0.5 and again["trajectory.hold"] == 0.1

    steps = r.steps
    assert steps == round((0.5 + 0.1) / r.cfg["sim.dt"]) == 600
    counts = r.counts()
    joint_space = sc.is_joint_space(r.cfg)
    pipeline = JOINT_TOPICS + ([] if joint_space else CP_TOPICS)
    for topic in pipeline:
        assert counts.get(topic) == steps, f"{topic}: {counts.get(topic)} messages, expected {steps}; {counts}"
    assert counts.get("/clock") == len(set(range(0, steps, r.cfg["sim.clock_every"])) | {steps - 1}), counts
    if joint_space:
        # The recorder declares every redlink topic up front, so these may be listed with 0 messages.
        for topic in CP_TOPICS:
            assert counts.get(topic, 0) == 0, f"{topic} has messages in a joint-space run: {counts}"
    assert counts.get("/diagnostics", 0) >= 1

    # metadata.yaml agrees with what the readers see.
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    meta_counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert {t: c for t, c in meta_counts.items() if c} == {t: c for t, c in counts.items() if c}

    # Time: step k is stamped k*dt exactly, on every pipeline topic that has a header.
    dt_ns = sc.stamp_ns(1, r.cfg["sim.dt"])
    for topic in pipeline:
        if topic == "/effort_command":
            continue
        stamps = [stamp_ns(m) for _, m in r.data[topic]]
        assert stamps == [k * dt_ns for k in range(steps)], f"{topic}: stamps are not k*dt in order"
    # /clock every sim.clock_every periods, and at the last one.
    every = r.cfg["sim.clock_every"]
    ticks = sorted({k for k in range(0, steps, every)} | {steps - 1})
    assert [m.clock.sec * 10**9 + m.clock.nanosec for _, m in r.data["/clock"]] == [k * dt_ns for k in ticks]

    # No NaN anywhere, except the fields documented as NaN where undefined.
    nan = [(t, i, path) for t, msgs in r.data.items() for i, (_, m) in enumerate(msgs)
           for path, v in float_leaves(m) if math.isnan(v) and (t, path) not in NAN_ALLOWED]
    assert not nan, f"NaN in {len(nan)} fields, e.g. {nan[:5]}"
    for topic in JOINT_TOPICS + ["/clock"]:
        assert all(math.isfinite(v) for _, m in r.data[topic] for _, v in float_leaves(m)), f"non-finite in {topic}"

    final = final_status(r.data)
    assert final is not None and final.message == "finished" and final.level == 0, final

    # Tracking error. lecture_4r_B: Cartesian error /ee_pose vs /cp_target at equal stamps.
    # redlink.runner gives max 0.0187 m, rms 0.0074 m for this shortened (0.5 s, hence
    # aggressive) path; the bounds leave ~30 % for the stack (which must match the runner
    # exactly, see the runner test). report_two_link: with an exact model the joint error
    # obeys e'' + 2 wn e' + wn^2 e = 0 from e(0) = 0, e'(0) = theta_d0/tau (the demand starts
    # at 10 rad/s, the arm at rest), so e(t) = (theta_d0/tau) t exp(-wn t) peaks at
    # theta_d0/(tau wn e) = 1/(0.1*10*e) = 0.368 rad on joint 0 (the runner: 0.366 rad).
    summary = bag_run_summary(bag)
    if joint_space:
        err = np.array([np.asarray(m.error) for _, m in r.data["/controller_state"]])
        peak = 1.0 / (0.1 * 10.0 * math.e)
        assert 0.9 * peak < np.abs(err[:, 0]).max() <= peak * 1.001, np.abs(err).max(axis=0)
        assert np.abs(err[:, 1]).max() <= 0.5 * peak * 1.001, np.abs(err).max(axis=0)
        assert np.abs(err[-1]).max() < 0.02     # e(0.6 s) = 10*0.6*exp(-6) = 0.015 rad
    else:
        assert summary["tracking_error_max_m"] < 0.025, summary
        assert summary["tracking_error_rms_m"] < 0.010, summary
    assert summary["non_finite_values"] == 0

    # Both readers: same topics, counts, timestamps and payload values.
    a, b = r.data, r.data_mcap
    assert {t: len(v) for t, v in a.items()} == {t: len(v) for t, v in b.items()}
    for topic in a:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]], f"{topic}: log times differ between readers"
        pa, pb = [plain(m) for _, m in a[topic]], [plain(m) for _, m in b[topic]]
        bad = [i for i, (x, y) in enumerate(zip(pa, pb)) if x != y]
        assert not bad, f"{topic}: readers disagree on message {bad[0]}:\n{a[topic][bad[0]][1]}\n{b[topic][bad[0]][1]}"


# ------------------------------------------------------------ 2. determinism
@pytest.mark.parametrize("scenario", ["lecture_4r_B", "report_two_link"])
def test_two_multi_process_runs_are_identical(runs, scenario):
    a, b = runs.get(scenario, copy="a"), runs.get(scenario, copy="b")
    assert a.returncode == 0, a.explain()
    assert b.returncode == 0, b.explain()
    assert_same_payloads(a, b)
    if not sc.is_joint_space(a.cfg):   # solve_time is a real measurement, not a constant
        assert all(m.solve_time > 0 for _, m in a.data["/resolver_state"])


# ------------------------------------------------- 3. single vs multi process
@pytest.mark.parametrize("scenario", ["lecture_4r_B", "report_two_link"])
def test_single_process_equals_multi_process(runs, scenario):
    multi, single = runs.get(scenario), runs.get(scenario, single=True)
    assert single.returncode == 0, single.explain()
    assert "one process" in single.stdout
    assert multi.returncode == 0, multi.explain()
    assert_same_payloads(multi, single)


@pytest.mark.parametrize("scenario", ["lecture_4r_B", "report_two_link"])
def test_composed_lockstep_equals_multi_process(runs, scenario):
    """``sim.lockstep_loop: composed``: the simulator and the controller in one process
    (realtime_control_loop), the states and torques passed inside it; the same payloads."""
    multi, composed = runs.get(scenario), runs.get(scenario, extra={"sim.lockstep_loop": "composed"})
    assert composed.returncode == 0, composed.explain()
    started = next(line for line in composed.stdout.splitlines() if "started" in line)
    assert "realtime_control_loop" in started and "manipulator_sim" not in started, started
    assert "simulator + controller in one" in composed.stdout, composed.stdout[:300]
    assert multi.returncode == 0, multi.explain()
    assert_same_payloads(multi, composed)


# ---------------------------------------------------- 4. stack vs the runner
@pytest.mark.parametrize("scenario", ["lecture_4r_B", "report_two_link"])
def test_stack_equals_runner(runs, oracle, scenario):
    """Same objects, same order, same float64 values on the wire: the stack must reproduce
    redlink.runner to 1e-12 (relative, 1e-12 absolute floor); in practice it is exact."""
    r = runs.get(scenario)
    assert r.returncode == 0, r.explain()
    ref = oracle(scenario)
    assert ref.ok and ref.steps == r.steps
    d = r.data
    q = np.array([m.position for _, m in d["/joint_states"]])
    qd = np.array([m.velocity for _, m in d["/joint_states"]])
    tau = np.array([m.data for _, m in d["/effort_command"]])
    out = np.array([m.output for _, m in d["/controller_state"]])
    effort = np.array([m.effort for _, m in d["/joint_states"]])
    sp = [m.points[0] for _, m in d["/joint_setpoint"]]
    tol = dict(rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q, ref.q, **tol, err_msg="/joint_states position vs runner q")
    np.testing.assert_allclose(qd, ref.qd, **tol, err_msg="/joint_states velocity vs runner qd")
    np.testing.assert_allclose(tau, ref.tau, **tol, err_msg="/effort_command vs runner tau")
    np.testing.assert_allclose(out, ref.tau, **tol, err_msg="/controller_state output vs runner tau")
    # effort in /joint_states is the torque applied over the previous period.
    np.testing.assert_allclose(effort[1:], ref.tau[:-1], **tol)
    assert not effort[0].any()
    np.testing.assert_allclose(np.array([p.positions for p in sp]), ref.q_des, **tol)
    np.testing.assert_allclose(np.array([p.velocities for p in sp]), ref.qd_des, **tol)
    np.testing.assert_allclose(np.array([p.accelerations for p in sp]), ref.qdd_des, **tol)
    if not sc.is_joint_space(r.cfg):
        rs = [m for _, m in d["/resolver_state"]]
        assert [m.status for m in rs] == ref.status.tolist()
        assert [m.iterations for m in rs] == ref.iterations.tolist()
        for name, series in (("w", ref.w), ("w_p", ref.w_p), ("objective_value", ref.objective_value),
                             ("condition_number", ref.condition_number)):
            np.testing.assert_allclose([getattr(m, name) for m in rs], series, **tol, err_msg=name)
        poses = np.array([(m.pose.position.x, m.pose.position.y) for _, m in d["/ee_pose"]])
        np.testing.assert_allclose(poses, ref.x, **tol)
    exact = (np.array_equal(q, ref.q) and np.array_equal(qd, ref.qd) and np.array_equal(tau, ref.tau))
    print(f"{scenario}: stack == runner bit for bit: {exact}; max |dq| = {np.abs(q - ref.q).max():.3g}, "
          f"max |dtau| = {np.abs(tau - ref.tau).max():.3g}")


# --------------------------------------------------------- 5. parameter errors
#: The nodes that take the arm (mechanism.*); the generator does not (its role is the path):
#: given to it by name, a mechanism parameter is refused as another role's.
NODE_MODULES = ["redlink_nodes.redundancy_resolver", "redlink_nodes.computed_torque_controller",
                "redlink_sim.manipulator_sim", "redlink_sim.control_loop"]
GENERATOR = ["redlink_nodes.trajectory_generator"]
BAD_PARAMS = {
    # case: (ros args, modules that must reject it, words the message must contain)
    "negative_length": (["-p", "mechanism.lengths:=[0.1,-0.2,0.1,0.1]"], NODE_MODULES,
                        ["mechanism.lengths[1]", "-0.2", "> 0"]),
    "wrong_size_array": (["-p", "mechanism.masses:=[0.5,0.25,0.125]"], NODE_MODULES,
                         ["mechanism.masses", "[0.5, 0.25, 0.125]", "4 values"]),
    "unknown_preset": (["-p", "mechanism.preset:=7R"], NODE_MODULES,
                       ["mechanism.preset", "'7R'", "one of", "4R", "two_link_report"]),
    "another_roles_parameter": (["-p", "mechanism.preset:=7R"], GENERATOR,
                                ["mechanism.preset = '7R' is not a parameter of trajectory_generator",
                                 "redundancy_resolver"]),
    # Only the nodes that build the objective take its name: the resolver, and the
    # simulator (its start configuration maximises the objective).
    "unknown_objective": (["-p", "resolver.objective:=no_such_objective"],
                          ["redlink_nodes.redundancy_resolver", "redlink_sim.manipulator_sim",
                           "redlink_sim.control_loop"],
                          ["resolver.objective", "'no_such_objective'", "one of", "posture_manipulability"]),
}


def _check_rejected(procs, wait_until, ros_args, modules, words):
    started = [(m, procs.start_python(["-m", m, "--ros-args", *ros_args], name=m.rsplit(".", 1)[-1]))
               for m in modules]   # concurrently: each only builds its objects and exits
    for module, p in started:
        wait_until(lambda: not p.alive(), timeout=60, message=lambda: f"{module} to exit\n{p.output()}")
        code = p.wait()
        err = [line for line in p.stderr().splitlines() if line.strip()]
        assert code == 2, f"{module}: exit code {code}\n{p.output()}"
        assert len(err) == 1, f"{module}: expected one line on stderr, got {err}"
        line = err[0]
        assert "invalid parameter" in line, line
        for w in words:
            assert w in line, f"{module}: {w!r} not in {line!r}"


@pytest.mark.parametrize("case", list(BAD_PARAMS))
def test_node_rejects_invalid_parameter(procs, wait_until, case):
    ros_args, modules, words = BAD_PARAMS[case]
    _check_rejected(procs, wait_until, ros_args, modules, words)


def test_wrong_number_of_lengths_names_lengths(procs, wait_until):
    _check_rejected(procs, wait_until, ["-p", "mechanism.lengths:=[0.1,0.2,0.1]"],
                    ["redlink_nodes.computed_torque_controller"], ["mechanism.lengths", "[0.1, 0.2, 0.1]", "4"])


def test_run_rejects_unknown_preset(procs, wait_until, run_dir, domain_id):
    bags = run_dir / "bags"
    p = procs.start_python(cli_args("lecture_4r_B", {"mechanism.preset": "7R"}, bags, domain_id), name="redlink")
    code = p.wait(timeout=60)
    assert code == 2, p.output()
    err = [line for line in p.stderr().splitlines() if line.strip()]
    assert len(err) == 1 and "mechanism.preset = '7R'" in err[0] and "one of" in err[0], err
    assert not bags.exists() or not find_bag_or_none(bags), "a run folder was created for an invalid scenario"


def find_bag_or_none(bags: Path):
    found = [p for p in bags.iterdir() if p.is_dir() and not p.name.startswith(".")]
    return found[0] if found else None


# ---------------------------------------------- 6./7. interrupts and deaths
@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
@pytest.mark.parametrize("sig, mode", [(signal.SIGINT, "lockstep"), (signal.SIGTERM, "lockstep"),
                                       (signal.SIGINT, "realtime")], ids=["SIGINT", "SIGTERM", "SIGINT-realtime"])
def test_interrupt_keeps_the_bag(procs, run_dir, domain_id, wait_until, sig, mode):
    """Stopped half way, the run leaves a complete bag; in real time the stop reaches the
    composed simulator + controller process while its real-time loop runs."""
    # report_two_link has no resolver: real time runs the recorder, the generator and the
    # composed realtime_control_loop.
    launcher, bags, names = start_long_run(procs, run_dir, domain_id, wait_until, "/joint_states",
                                            sets={"sim.mode": mode}, processes=4 if mode == "lockstep" else 3)
    if mode == "realtime":
        assert any("redlink_sim.control_loop" in c for c in names.values()), names
    launcher.signal_group(sig)
    code = launcher.wait(timeout=60)
    assert code == 130, f"an interrupted run exits 130: exit code {code}\n{launcher.output()}"
    assert f"interrupted by signal {int(sig)}" in launcher.stdout(), launcher.output()
    for pid, name in names.items():
        wait_until(lambda: gone(pid), timeout=10, message=f"child {pid} ({name}) to be gone")
    data = assert_bag_complete(bags)
    assert len(data["/joint_states"]) < 20_000    # it was stopped half way
    final = final_status(data)
    assert final is not None and final.message.startswith("stopped at step"), final


def test_dead_controller_stops_the_run(procs, run_dir, domain_id, wait_until):
    launcher, bags, names = start_long_run(procs, run_dir, domain_id, wait_until, "/effort_command")
    [controller] = [pid for pid, c in names.items() if "redlink_nodes.computed_torque_controller" in c]
    os.kill(controller, signal.SIGKILL)
    code = launcher.wait(timeout=60)
    out = launcher.stdout()
    assert code == 5, launcher.output()       # a node died
    assert "computed_torque_controller died" in out and "-9" in out, launcher.output()
    for pid, name in names.items():
        wait_until(lambda: gone(pid), timeout=10, message=f"child {pid} ({name}) to be gone")
    data = assert_bag_complete(bags)
    n = len(data["/joint_states"])
    assert 0 < n < 20_000
    # Lockstep: the simulator never stepped past the last command the controller sent
    # (what the controller had not delivered when it was killed is lost with it).
    assert 0 < len(data["/effort_command"]) <= n


# ------------------------------------------------------------- 8. divergence
def test_diverging_simulation_stops_with_an_error(runs):
    # RK4 at dt = 0.05 s, wn = 10 rad/s (wn*dt = 0.5, the largest the stability bound
    # accepts) with a controller model whose tip mass is 100 kg (the arm's is ~0.5 kg): the
    # gain margin of 2 covers a model off by a factor 2, not this; redlink.runner reports
    # "state became NaN" after 3 steps; the stack must stop the same way.
    from redlink.runner import run
    extra = {"sim.dt": 0.05, "controller.omega_n": 10.0, "controller.model_tip_mass": 100.0}
    ref = run(load_scenario("report_two_link", dict(SHORT, **extra)))
    assert not ref.ok
    r = runs.get("report_two_link", extra=extra)
    assert r.returncode == 3, r.explain()     # diverged
    assert "manipulator_sim exited with code 3" in r.stdout, r.explain()
    final = final_status(r.data)
    assert final is not None and final.level == 2, final     # DiagnosticStatus.ERROR
    assert "diverged" in final.message, final.message
    counts = {t: len(v) for t, v in r.data.items()}
    assert counts == {t: len(v) for t, v in r.data_mcap.items()}
    assert counts["/joint_states"] == ref.steps, (counts, ref.steps)    # states 0..k-1 before the blow-up
    assert all(math.isfinite(v) for _, m in r.data["/joint_states"] for _, v in float_leaves(m))


# ------------------------------------------------------------ 10. real time
@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
@pytest.mark.parametrize("loop", ["composed", "separate", "single-process"])
def test_realtime_mode_reports_timing(runs, loop):
    """Real time, with the simulator and the controller in one process (the default), in
    two, and every node in one (``--single-process``, the launcher's thread running the
    periods): every period counted once, the timing and the scheduling reported."""
    # report_two_link: the shortest shipped run. The 4R scenarios with their optimum resolver
    # run in real time too since the compiled simplex (docs/performance.md), but take longer.
    single = loop == "single-process"
    extra = {"sim.mode": "realtime", "sim.realtime_loop": "composed" if single else loop}
    if single:
        # Every node's callbacks in one thread: at 1 kHz a period's work there is about its
        # length on this (slowed) 2-core machine, 1-32 % of the periods in time; 500 Hz
        # gives 95 %. What is tested is the counting, not the machine's speed.
        extra["sim.dt"] = 0.002
    r = runs.get("report_two_link", single=single, extra=extra)
    assert r.returncode == 0, r.explain()
    started = next(line for line in r.stdout.splitlines() if "started" in line)
    assert ("realtime_control_loop" in started) == (loop == "composed"), started
    counts = r.counts()
    assert counts["/joint_states"] == r.steps, counts
    final = final_status(r.data)
    assert final is not None and final.message == "finished", final
    values = {kv.key: kv.value for kv in final.values}
    in_time, missed = int(values["commands_in_time"]), int(values["missed_periods"])
    assert in_time >= 0 and missed >= int(values["late_commands"]) >= 0, values
    assert in_time + missed == r.steps, values     # every period is counted once
    assert in_time > 0, values
    assert f"redlink: real time: {in_time} of {r.steps} periods in time" in r.stdout, r.stdout
    assert "latency_median_ms" in values and "real_time_factor" in values, values
    # Over the whole run (a histogram, LatencyStats): ordered, and the largest on the CLI line.
    median, p99, largest = (float(values[k]) for k in ("latency_median_ms", "latency_p99_ms", "latency_max_ms"))
    assert 0.0 < median <= p99 <= largest, values
    assert f"largest {values['latency_max_ms']} ms" in r.stdout, r.stdout
    # SCHED_FIFO where permitted (root, CAP_SYS_NICE), else normal scheduling and why.
    assert values["realtime_scheduling"].startswith(("SCHED_FIFO 50 on ", "normal (SCHED_FIFO not permitted")), values
    controller = [s for _, m in r.data["/diagnostics"] for s in m.status if s.name.endswith("computed_torque_controller")]
    assert any(kv.key == "realtime_scheduling" for kv in controller[-1].values), controller[-1]


@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
def test_realtime_with_the_optimum_resolver_follows_the_path(runs):
    """The default scenario in real time, its optimum resolver in the loop: every target
    resolved or counted as skipped, every period counted, the end effector on the path. The shortened path is
    fast (0.5 s), and computed torque tracks it to ~1 mm, in lockstep as in real time when
    the periods are in time; the bound is ten times that, for missed periods (the
    simulator holds the torque)."""
    r = runs.get("lecture_4r_B_posture", extra={"sim.mode": "realtime"})
    assert r.returncode == 0, r.explain()
    counts = r.counts()
    for topic in ("/cp_target", "/joint_states"):
        assert counts[topic] == r.steps, (topic, counts)
    # A target the clock has passed is skipped and counted (issue 12), not solved late.
    # A resolver still behind when the run ended says how many targets it never reached
    # (its last status, at shutdown): solved + skipped + unresolved = every target.
    resolver = r.values("redlink/redundancy_resolver")
    skipped = int(resolver.get("skipped_late_targets", 0))
    unresolved = int(resolver.get("unresolved_at_end", 0))
    for topic in ("/joint_setpoint", "/resolver_state"):
        assert counts[topic] + skipped + unresolved == r.steps, (topic, counts, skipped, unresolved)
    values = r.values()
    assert int(values["commands_in_time"]) + int(values["missed_periods"]) == r.steps, values
    summary = bag_run_summary(r.bag)
    assert summary["non_finite_values"] == 0, summary
    held = int(r.values("redlink/computed_torque_controller").get("held_setpoint_periods", 0))
    if skipped == 0 and held == 0:
        assert summary["tracking_error_max_m"] < 0.01, summary
    else:
        # The resolver fell more than 50 periods behind (a starved process): the controller
        # held the arm and approached the path again (issue 12: degrade, never diverge).
        # Every setpoint stays within the joint limits; the arm's error is what the hold
        # costs, so it is printed, not bounded.
        setpoints = np.array([m.points[0].positions for _, m in r.data["/joint_setpoint"]])
        assert np.isfinite(setpoints).all() and np.abs(setpoints).max() <= math.pi + 1e-9
        print(f"resolver behind: {skipped} targets skipped, {held} periods held; "
              f"tracking error max {summary['tracking_error_max_m']:.3g} m")


@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
def test_realtime_scheduling_all_threads_and_back(tmp_path):
    """realtime_scheduling() moves every thread of the process (those started before and
    after) to SCHED_FIFO, or none of them; normal_scheduling() moves them back."""
    script = """
import os, threading, time
from redlink_nodes.base import normal_scheduling, realtime_scheduling
stop = threading.Event()
before = threading.Thread(target=stop.wait); before.start()
text = realtime_scheduling(7, calling_thread_priority=8)
after = threading.Thread(target=stop.wait); after.start()
policies = lambda: sorted({os.sched_getscheduler(int(t)) for t in os.listdir("/proc/self/task")})
fifo = policies()
prio = os.sched_getparam(0).sched_priority
normal_scheduling()
print(repr(text), fifo, prio, policies())
stop.set()
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    line = out.stdout.strip()
    if "SCHED_FIFO 7 on" in line:
        assert f"[{os.SCHED_FIFO}] 8 [{os.SCHED_OTHER}]" in line, line
    else:
        assert "normal (SCHED_FIFO not permitted" in line and f"[{os.SCHED_OTHER}]" in line, line
