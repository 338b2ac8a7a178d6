"""Closed-loop mechanisms and actuator failures through the live stack (issue 5).

Real processes, real DDS, real bags, as in ``test_stack.py``: every run goes through
``redlink run`` with a leased ``ROS_DOMAIN_ID`` (LOCALHOST discovery, logs in the run's
folder) and is read back from its bag; runs are short (0.5–2 s simulated) and made once
per module. The one-process runner (:mod:`redlink.runner`) is the oracle: with the same
scenario and the same failure schedule the stack must give the same numbers.

* five_bar_path, closed_6dof_path: to the end multi-process, no NaN, the simulator's loop
  residual < 1e-9 m, τ never below ``resolver.tau_threshold`` in /resolver_state; a
  five-bar whose path leaves τ >= 0.7 is refused (LOW_TRANSMISSION) and held there.
* 4R on trajectory B (2 s), joint 2 locked half way (``sim.failures``): /joint_modes in
  the bag, the locked joint's angle constant, the re-planning in /resolver_state and
  /diagnostics, the tracking error bounded, stack == runner.
* 2R losing a joint: TOO_FEW_JOINTS, held, no NaN; a limp → healthy → locked schedule
  (the resolver following the limp joint's measured angle) equals the runner.
* ``/manipulator_sim/fail_joint`` on a running lockstep simulator: a bad request gets
  success = false and a message, a good one success = true and /joint_modes shows it.
* A closed-chain start where the legs cannot close, or a failure entry for a joint that
  does not exist: one line at start (the launcher, and the simulator alone), exit code 2.

About 45 s of wall time in all here (each stack run 4-8 s, mostly start-up).
"""

from __future__ import annotations

import functools
import math
import signal
from pathlib import Path

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.analysis.bag import read_bag
from redlink.config import load_scenario
from stack_runs import Run, float_leaves, run_cli, set_arg

RESOLVER = "redlink/redundancy_resolver"
CLOSED_SHORT = {"trajectory.duration": 0.5, "trajectory.hold": 0.1}
#: Fields documented as NaN where undefined: w_p of a closed chain (no posture row), τ of a serial arm.
NAN_ALLOWED = {("/resolver_state", "tau"), ("/resolver_state", "w_p")}
HEALTHY, LOCKED, LIMP = 0, 1, 2

#: 4R, trajectory B in 2 s, gradient projection (k = 5, w), ω_n = 30 rad/s: the core
#: test's loop (tests/unit/test_failures.py) on a path twice as fast, joint 2 locked at
#: t = 1 s, the path's speed peak.
LOCK_4R = {"resolver.method": "gradient_projection", "resolver.objective": "manipulability",
           "resolver.gain": 5.0, "trajectory.duration": 2.0, "trajectory.hold": 0.0,
           "sim.failures": ["2:locked@1.0"], "scenario.name": "lock_4r_B"}
LOCK_TIME = 1.0
#: 2R along a short line, joint 0 locked at 0.1 s: one healthy joint is left for a 2-D task.
LOCK_2R = {"mechanism.preset": "2R", "trajectory.kind": "line", "trajectory.start": [0.3, 0.1],
           "trajectory.end": [0.35, 0.15], "trajectory.duration": 0.3, "trajectory.hold": 0.1,
           "resolver.method": "gradient_projection", "resolver.objective": "manipulability",
           "sim.failures": ["0:locked@0.1"], "scenario.name": "lock_2r"}


# ------------------------------------------------------------------- helpers
class Runs:
    def __init__(self, base: Path):
        self.base, self.cache = base, {}

    def get(self, scenario: str, sets: dict) -> Run:
        key = (scenario, repr(sorted(sets.items())))
        if key not in self.cache:
            self.cache[key] = run_cli(self.base / f"{scenario}_{len(self.cache)}", scenario, sets)
        return self.cache[key]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Runs:
    return Runs(tmp_path_factory.mktemp("closed_failures"))


@functools.lru_cache(maxsize=None)
def oracle(scenario: str, sets_repr: str):
    from redlink.runner import run
    return run(load_scenario(scenario, dict(eval(sets_repr))))  # noqa: S307 (our own repr)


def assert_no_nan(run: Run) -> None:
    nan = [(t, i, p) for t, msgs in run.data.items() for i, (_, m) in enumerate(msgs)
           for p, v in float_leaves(m) if math.isnan(v) and (t, p) not in NAN_ALLOWED]
    assert not nan, f"NaN in {len(nan)} fields, e.g. {nan[:5]}"
    for topic in ("/joint_setpoint", "/effort_command", "/controller_state", "/joint_states", "/ee_pose"):
        assert all(math.isfinite(v) for _, m in run.data[topic] for _, v in float_leaves(m)), topic


def assert_stack_equals_runner(run: Run) -> None:
    """The runner with the same scenario and schedule: the same numbers, bit for bit
    (tolerance 1e-12 as in test_stack.py; in practice exact)."""
    ref = oracle(run.scenario, repr(sorted(run.sets.items())))
    assert ref.ok
    d = run.data
    q = np.array([m.position for _, m in d["/joint_states"]])
    qd = np.array([m.velocity for _, m in d["/joint_states"]])
    tau = np.array([m.data for _, m in d["/effort_command"]])
    sp = [m.points[0] for _, m in d["/joint_setpoint"]]
    rs = [m for _, m in d["/resolver_state"]]
    tol = dict(rtol=1e-12, atol=1e-12)
    assert len(q) == ref.steps
    np.testing.assert_allclose(q, ref.q, **tol, err_msg="/joint_states position vs runner q")
    np.testing.assert_allclose(qd, ref.qd, **tol, err_msg="/joint_states velocity vs runner qd")
    np.testing.assert_allclose(tau, ref.tau, **tol, err_msg="/effort_command vs runner tau")
    np.testing.assert_allclose(np.array([p.positions for p in sp]), ref.q_des, **tol)
    np.testing.assert_allclose(np.array([p.velocities for p in sp]), ref.qd_des, **tol)
    assert [m.status for m in rs] == ref.status.tolist()
    np.testing.assert_allclose([m.w for m in rs], ref.w, **tol)
    poses = np.array([(m.pose.position.x, m.pose.position.y) for _, m in d["/ee_pose"]])
    np.testing.assert_allclose(poses, ref.x, **tol)
    print(f"{run.scenario}: stack == runner bit for bit: "
          f"{np.array_equal(q, ref.q) and np.array_equal(qd, ref.qd) and np.array_equal(tau, ref.tau)}")


def tracking_error(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """(t, |x − x_des|) at the stamps /ee_pose and /cp_target share."""
    def stamp(m):
        return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
    targets = {stamp(m): (m.x, m.y) for _, m in run.data["/cp_target"]}
    poses = {stamp(m): (m.pose.position.x, m.pose.position.y) for _, m in run.data["/ee_pose"]}
    t = np.array(sorted(set(targets) & set(poses)))
    err = np.array([math.hypot(poses[s][0] - targets[s][0], poses[s][1] - targets[s][1]) for s in t])
    return t, err


# --------------------------------------------------------- 1. closed chains
@pytest.mark.parametrize("scenario", ["five_bar_path", "closed_6dof_path"])
def test_closed_chain_runs_through_the_stack(runs, scenario):
    """The shipped closed-chain scenarios, 0.5 s + 0.1 s hold, multi-process: every topic
    complete, no NaN (w_p is NaN for a closed chain, as documented), the loop closes to
    rounding (the simulator reports < 1e-9 m; measured ~1e-16 m), τ >= the threshold at
    every step, the pin tracks the path within 0.1 mm (the runner: 0.02 mm for the
    five-bar) and the stack reproduces the runner."""
    r = runs.get(scenario, CLOSED_SHORT)
    assert r.returncode == 0, r.explain()
    steps = sc.step_count(r.cfg, sc.build_trajectory(r.cfg))
    assert steps == 600
    for topic in ("/cp_target", "/joint_setpoint", "/resolver_state", "/effort_command", "/joint_states", "/ee_pose"):
        assert len(r.data[topic]) == steps, (topic, len(r.data[topic]))
    assert_no_nan(r)
    final = r.final()
    assert final is not None and final.message == "finished" and final.level == 0, final
    assert float(r.values()["loop_residual_max_m"]) < 1e-9, r.values()
    threshold = r.cfg["resolver.tau_threshold"]
    assert threshold > 0
    taus = np.array([m.tau for _, m in r.data["/resolver_state"]])
    assert np.all(np.isfinite(taus)) and taus.min() >= threshold, taus.min()
    assert {m.status for _, m in r.data["/resolver_state"]} == {0}
    # /ee_pose: the pin, orientation the identity (a closed chain has no posture: φ = 0)
    assert all(m.pose.orientation.w == 1.0 and m.pose.orientation.z == 0.0 for _, m in r.data["/ee_pose"])
    _, err = tracking_error(r)
    assert err.max() < 1e-4, err.max()
    assert_stack_equals_runner(r)


def test_five_bar_refuses_low_transmission(runs):
    """The five-bar's path backwards, (0.08, 0.32) → (−0.05, 0.22) m, where τ falls from
    0.98 to 0.62, with tau_threshold 0.7: where τ would fall below 0.7 the setpoint is
    refused (LOW_TRANSMISSION) and the last one held, so τ in /resolver_state never goes
    below 0.7; no NaN, the run ends normally."""
    r = runs.get("five_bar_path", dict(CLOSED_SHORT, **{"resolver.tau_threshold": 0.7,
                                                        "trajectory.start": [0.08, 0.32],
                                                        "trajectory.end": [-0.05, 0.22]}))
    assert r.returncode == 0, r.explain()
    states = [m for _, m in r.data["/resolver_state"]]
    refused = [m for m in states if m.status == 6]
    assert refused, {m.status for m in states}
    assert "resolver.tau_threshold" in refused[0].status_text
    assert states[0].status == 0 and states[0].tau > 0.95
    assert min(m.tau for m in states) >= 0.7
    sp = [m.points[0] for _, m in r.data["/joint_setpoint"]]
    assert len(sp) == len(states)
    assert all(np.all(np.asarray(sp[i].velocities) == 0.0) for i, m in enumerate(states) if m.status == 6)
    assert_no_nan(r)
    assert float(r.values()["loop_residual_max_m"]) < 1e-9


# ---------------------------------------------------- 2. a scheduled failure
def test_scheduled_lock_of_a_4r_joint_half_way(runs):
    """4R, trajectory B in 2 s, joint 2 locked at t = 1 s: /joint_modes in the bag at the
    lock's step, the resolver re-plans at that step (/resolver_state text and
    /diagnostics), the locked joint's angle stays constant and gets zero torque, the
    end-effector error stays within 0.5 mm after the lock (the core test's bound; the
    runner: 0.39 mm, the lock impact's transient at the path's peak speed) and within
    0.1 mm 0.2 s later (runner: 0.036 mm; 6 µm before the lock); stack == runner."""
    r = runs.get("lecture_4r_B", LOCK_4R)
    assert r.returncode == 0, r.explain()
    k_lock = int(round(LOCK_TIME / r.cfg["sim.dt"]))
    modes = [m for _, m in r.data["/joint_modes"]]
    assert len(modes) == 1, modes
    m = modes[0]
    assert list(m.modes) == [HEALTHY, HEALTHY, LOCKED, HEALTHY] and m.index == k_lock
    assert m.header.stamp.sec == 1 and m.header.stamp.nanosec == 0
    assert "joint 2 locked" in m.reason and "sim.failures[0]" in m.reason
    states = [s for _, s in r.data["/resolver_state"]]
    assert "re-planned" in states[k_lock].status_text and "joint 2 locked" in states[k_lock].status_text
    assert all("re-planned" not in s.status_text for i, s in enumerate(states) if i != k_lock)
    replans = [st for _, d in r.data["/diagnostics"] for st in d.status
               if st.name == RESOLVER and "re-planned" in st.message]
    assert len(replans) == 1
    q = np.array([s.position for _, s in r.data["/joint_states"]])
    np.testing.assert_array_equal(q[k_lock:, 2], np.full(len(q) - k_lock, q[k_lock, 2]))
    assert np.ptp(q[:k_lock, 2]) > 1e-3            # it did move before
    tau = np.array([c.data for _, c in r.data["/effort_command"]])
    assert np.all(tau[k_lock:, 2] == 0.0) and np.any(tau[:k_lock, 2] != 0.0)
    t, err = tracking_error(r)
    assert err[t < LOCK_TIME - 1e-9].max() < 2e-5
    assert err[t >= LOCK_TIME - 1e-9].max() < 5e-4
    assert err[t >= LOCK_TIME + 0.2 - 1e-9].max() < 1e-4
    assert {s.status for s in states} == {0}
    assert r.values()["joint_modes"] == "healthy,healthy,locked,healthy"
    assert_no_nan(r)
    assert_stack_equals_runner(r)


def test_2r_losing_a_joint_has_too_few_joints(runs):
    """A 2R arm locks joint 0 at t = 0.1 s: one joint cannot hold a 2-D task, so every
    target from then on is TOO_FEW_JOINTS, the setpoint is held (zero velocity), the
    resolver says why, no NaN anywhere; stack == runner."""
    r = runs.get("lecture_4r_B", LOCK_2R)
    assert r.returncode == 0, r.explain()
    k = int(round(0.1 / r.cfg["sim.dt"]))
    states = [s for _, s in r.data["/resolver_state"]]
    assert [s.status for s in states[:k]] == [0] * k
    assert all(s.status == 5 for s in states[k:])
    assert "too few joints" in states[k].status_text and "re-planned" in states[k].status_text
    sp = [m.points[0] for _, m in r.data["/joint_setpoint"]]
    assert all(np.all(np.asarray(p.velocities) == 0.0) for p in sp[k:])
    assert all(np.array_equal(p.positions, sp[k].positions) for p in sp[k:])
    assert_no_nan(r)
    assert_stack_equals_runner(r)


def test_limp_restore_and_lock_schedule_equals_the_runner(runs):
    """Joint 3 limp at 0.3 s (a little joint friction), healthy again at 0.6 s, joint 1
    locked at 0.8 s: while a joint is limp the resolver waits for each step's measured
    state (the limp angle), and the whole run still equals the runner bit for bit; one
    /joint_modes and one re-planning per change, at its step."""
    sets = {"resolver.method": "gradient_projection", "resolver.objective": "manipulability", "resolver.gain": 5.0,
            "trajectory.duration": 1.0, "trajectory.hold": 0.0, "sim.damping": 0.005,
            "sim.failures": ["3:limp@0.3", "3:healthy@0.6", "1:locked@0.8"], "scenario.name": "limp_4r_B"}
    r = runs.get("lecture_4r_B", sets)
    assert r.returncode == 0, r.explain()
    modes = [m for _, m in r.data["/joint_modes"]]
    assert [(m.index, list(m.modes)) for m in modes] == [(300, [0, 0, 0, LIMP]), (600, [0, 0, 0, 0]),
                                                         (800, [0, LOCKED, 0, 0])]
    replanned = [m.index for _, m in r.data["/resolver_state"] if "re-planned" in m.status_text]
    assert replanned == [300, 600, 800]
    assert_no_nan(r)
    assert_stack_equals_runner(r)


# ------------------------------------------------------ 3. the service
def test_fail_joint_service_on_a_running_simulator(procs, run_dir, domain_id, wait_until, monkeypatch):
    """``/manipulator_sim/fail_joint`` while a lockstep run goes on: a joint that does not
    exist and an unknown mode get success = false with a message naming the joint and what
    is allowed, the run continues; a good request gets success = true, /joint_modes shows
    the new mode, the resolver re-plans; locking it again is refused (already locked)."""
    bags = run_dir / "bags"
    sets = {"resolver.method": "gradient_projection", "resolver.objective": "manipulability",
            "trajectory.duration": 20.0, "trajectory.hold": 0.0}
    args = ["-m", "redlink_nodes.cli", "run", "lecture_4r_B", "--bags", str(bags), "--domain-id", str(domain_id)]
    for key, value in sets.items():
        args += ["--set", set_arg(key, value)]
    launcher = procs.start_python(args, name="redlink")

    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_LOG_DIR", str(run_dir / "probe_log"))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from redlink_msgs.msg import JointModes
    from redlink_msgs.srv import FailJoint
    from sensor_msgs.msg import JointState

    from redlink_nodes.base import PIPELINE_QOS

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_fail_joint_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    modes, stamps = [], []
    node.create_subscription(JointModes, "/joint_modes", modes.append, PIPELINE_QOS)
    node.create_subscription(JointState, "/joint_states", lambda m: stamps.append(m.header.stamp.sec
                                                                                   + 1e-9 * m.header.stamp.nanosec),
                             PIPELINE_QOS)
    client = node.create_client(FailJoint, "/manipulator_sim/fail_joint")

    def spin_until(cond, timeout=60.0, what=""):
        def step():
            if not launcher.alive():
                pytest.fail(f"redlink run ended early\n{launcher.output()}")
            executor.spin_once(timeout_sec=0.05)
            return cond()
        return wait_until(step, timeout=timeout, interval=0.0, message=what)

    def call(joint, mode):
        future = client.call_async(FailJoint.Request(joint=joint, mode=mode))
        spin_until(future.done, timeout=20.0, what=f"the answer to fail_joint({joint}, {mode!r})")
        return future.result()

    try:
        def sim_time():
            return max(stamps, default=-1.0)

        spin_until(client.service_is_ready, what="the fail_joint service")
        spin_until(lambda: sim_time() > 0.05, what="the run to be stepping")
        bad = call(7, "locked")
        assert not bad.success
        assert "joint 7" in bad.message and "0 … 3" in bad.message, bad.message
        unknown = call(1, "broken")
        assert not unknown.success and "joint 1" in unknown.message and "'limp'" in unknown.message, unknown.message
        t_before = sim_time()
        spin_until(lambda: sim_time() > t_before + 0.05, what="the run to go on after the refused requests")
        assert not modes
        good = call(3, "locked")
        assert good.success, good.message
        assert "joint 3" in good.message and "locked" in good.message
        spin_until(lambda: modes, timeout=20.0, what="/joint_modes")
        assert list(modes[0].modes) == [HEALTHY, HEALTHY, HEALTHY, LOCKED], modes[0]
        assert "fail_joint" in modes[0].reason
        again = call(3, "locked")
        assert not again.success and "already locked" in again.message, again.message
        t_lock = modes[0].index * 1e-3
        spin_until(lambda: sim_time() > t_lock + 0.1, what="the run to go on after the failure")
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    launcher.signal_group(signal.SIGINT)
    launcher.wait(timeout=60)
    bag = [p for p in bags.iterdir() if p.is_dir() and not p.name.startswith(".")][0]
    data = read_bag(bag, recover=True)
    assert len(data["/joint_modes"]) == 1
    k = data["/joint_modes"][0][1].index
    texts = {m.index: m.status_text for _, m in data["/resolver_state"]}
    replanned = [i for i, txt in texts.items() if "re-planned" in txt]
    assert len(replanned) == 1 and replanned[0] >= k, (replanned, k)
    q = np.array([m.position for _, m in data["/joint_states"] if m.header.stamp.sec * 10**9
                  + m.header.stamp.nanosec >= sc.stamp_ns(k, 1e-3)])
    assert len(q) > 90 and np.all(q[:, 3] == q[0, 3])
    assert all(math.isfinite(v) for _, m in data["/joint_states"] for v in m.position)


# ------------------------------------------------------- 4. errors at start
@pytest.mark.parametrize("sets, words", [
    ({"sim.q0": [3.14159, 0.0]}, ["sim.q0 = [3.14159, 0.0]", "legs of five_bar close"]),
    ({"sim.failures": ["2:locked@1.0"]}, ["sim.failures[0] = '2:locked@1.0'", "joint index in 0 … 1"]),
])
def test_bad_closed_chain_start_or_failure_entry_is_one_line_at_start(procs, run_dir, domain_id, sets, words):
    """A five-bar start where the legs cannot close (|AB| = 0.6 m > la + lb = 0.5 m), or a
    failure of a joint it does not have: one line on stderr naming the parameter, exit
    code 2, no run folder."""
    bags = run_dir / "bags"
    args = ["-m", "redlink_nodes.cli", "run", "five_bar_path", "--bags", str(bags), "--domain-id", str(domain_id)]
    for key, value in sets.items():
        args += ["--set", set_arg(key, value)]
    p = procs.start_python(args, name="redlink")
    assert p.wait(timeout=60) == 2, p.output()
    err = [line for line in p.stderr().splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("redlink: invalid parameter: "), err
    for w in words:
        assert w in err[0], err[0]
    assert not bags.exists() or not [b for b in bags.iterdir() if not b.name.startswith(".")]


def test_simulator_alone_rejects_a_closed_chain_start_that_cannot_close(procs, wait_until):
    from redlink.config import SCENARIO_DIR
    p = procs.start_python(["-m", "redlink_sim.manipulator_sim", "--ros-args", "--params-file",
                            str(SCENARIO_DIR / "five_bar_path.yaml"), "-p", "sim.q0:=[3.14159, 0.0]"], name="sim")
    assert p.wait(timeout=60) == 2, p.output()
    err = [line for line in p.stderr().splitlines() if line.strip()]
    assert len(err) == 1 and "invalid parameter: sim.q0" in err[0] and "close" in err[0], err
