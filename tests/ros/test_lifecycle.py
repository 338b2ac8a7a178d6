"""The controller and the simulator are managed (lifecycle) nodes: every transition, on real
processes over DDS, driven from the test's own rclpy node through the standard lifecycle
services (``lifecycle_msgs/srv/ChangeState``, ``GetState``, ``GetAvailableTransitions``),
as ``ros2 lifecycle set/get/list`` would (there is no ros2 CLI here).

* On a running ``redlink run`` (which configured and activated both nodes): deactivating
  the simulator stops time (no ``/clock``, no step) and re-activating it continues at the
  next step; deactivating the controller makes it hold the configuration it had (gravity
  on) and re-activating it resumes tracking without a torque jump; cleanup and shutdown end
  the simulator, and the run with it (exit code 130, interrupted).
* A controller started by hand with ``lifecycle.autostart:=false``: parameters set while
  it is unconfigured are checked at configure, which fails with the one-line reason and
  leaves it unconfigured; the same manager that ``redlink run`` uses
  (:func:`redlink_nodes.lifecycle.drive`) then shuts it down and it exits 2 with the line.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.analysis.loaders import load_bag
from redlink.config import SCENARIO_DIR, load_scenario
from redlink_nodes import lifecycle as lc

from redlink.analysis.bag import read_bag
from stack_runs import find_bag, start_long_run
from test_node_behaviour import probe  # noqa: F401  (probe: the test's own rclpy node)

CONTROLLER, SIM = "computed_torque_controller", "manipulator_sim"
TIMEOUT = 30.0
#: A joint-space run (no resolver: cheap on two shared cores) that keeps moving for 20 s
#: (the report's demand filter with a slow time constant), under gravity.
SETS = {"trajectory.time_constant": 4.0, "mechanism.gravity": 9.81}


def sim_time(clocks) -> float:
    """The newest /clock received, s (-1 before the first)."""
    return max((c.clock.sec + 1e-9 * c.clock.nanosec for c in clocks), default=-1.0)


def spin_for(probe, seconds: float) -> None:
    import time
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        probe.executor.spin_once(timeout_sec=0.02)


def change(probe, node: str, transition: str) -> bool | None:
    return lc.change_state(probe.node, probe.executor, node, transition, timeout=TIMEOUT)


def state(probe, node: str) -> str | None:
    return lc.get_state(probe.node, probe.executor, node, timeout=TIMEOUT)


def statuses(data, name: str, prefix: str) -> list:
    """/diagnostics statuses of node ``name`` whose message starts with ``prefix``."""
    return [st for _, m in data.get("/diagnostics", []) for st in m.status
            if st.name == f"redlink/{name}" and st.message.startswith(prefix)]


def value(status, key: str) -> str:
    return {kv.key: kv.value for kv in status.values}[key]


def test_every_transition_on_a_running_stack(procs, probe, run_dir, domain_id, wait_until):
    from rosgraph_msgs.msg import Clock
    from redlink_sim.manipulator_sim import CLOCK_QOS

    clocks = probe.listen(Clock, "/clock", CLOCK_QOS)
    launcher, bags, _ = start_long_run(procs, run_dir, domain_id, wait_until, "/joint_states",
                                       scenario="report_two_link", sets=SETS)

    # configure and activate at start: the launcher did both.
    assert state(probe, CONTROLLER) == "active" and state(probe, SIM) == "active"
    offered = lc.available_transitions(probe.node, probe.executor, SIM, timeout=TIMEOUT)
    assert {"deactivate", "shutdown"} <= set(offered), offered
    probe.spin_until(lambda: sim_time(clocks) > 0.05, message="the simulated clock to run")

    # The simulator stops time: after its last tick is in, no tick comes and nothing steps.
    assert change(probe, SIM, "deactivate") is True
    assert state(probe, SIM) == "inactive"
    spin_for(probe, 0.5)                       # the ticks already on their way
    stopped_at, ticks = sim_time(clocks), len(clocks)
    spin_for(probe, 1.5)                       # a running lockstep run makes ~100 ticks in that time
    assert (sim_time(clocks), len(clocks)) == (stopped_at, ticks), "the clock advanced while the simulator was inactive"

    # The controller holds (the simulator still paused), then the simulator runs under the hold.
    assert change(probe, CONTROLLER, "deactivate") is True
    assert state(probe, CONTROLLER) == "inactive"
    assert change(probe, SIM, "activate") is True
    probe.spin_until(lambda: sim_time(clocks) > stopped_at + 0.6, message="0.6 s simulated under the holding torque")
    assert change(probe, CONTROLLER, "activate") is True
    held_until = sim_time(clocks)
    probe.spin_until(lambda: sim_time(clocks) > held_until + 1.5, message="1.5 s simulated after re-activation")

    # Cleanup and shutdown of the simulator: the run stops there, interrupted.
    assert change(probe, SIM, "deactivate") is True
    assert change(probe, SIM, "cleanup") is True
    assert state(probe, SIM) == "unconfigured"
    assert set(lc.available_transitions(probe.node, probe.executor, SIM)) >= {"configure", "shutdown"}
    assert change(probe, SIM, "shutdown") is True
    code = launcher.wait(timeout=60)
    assert code == 130, launcher.output()

    check_transitions_in_bag(find_bag(bags), stopped_at)


def check_transitions_in_bag(bag, stopped_at: float) -> None:
    """What the bag of :func:`test_every_transition_on_a_running_stack` must show."""
    data = read_bag(bag)
    run = load_bag(bag)
    cfg = load_scenario("report_two_link", SETS)
    dt = cfg["sim.dt"]

    # Time stopped and went on: every step once, in order, none skipped.
    k = np.round(run.t / dt).astype(int)
    assert (np.diff(k) == 1).all() and k[0] == 0
    paused = statuses(data, SIM, "inactive: time stopped")[0]        # the second one ends the run
    k_pause = int(value(paused, "step"))
    if stopped_at is not None:   # the last tick the probe saw is the last step's, to one clock period
        assert abs(k_pause * dt - stopped_at) < cfg["sim.clock_every"] * dt + 1e-9
    # Continuous across the pause: the step after it moves the arm as any other step does.
    jumps = np.abs(np.diff(run.q, axis=0)).max(axis=1)
    assert jumps[k_pause] <= 1.5 * jumps[max(k_pause - 50, 0):k_pause + 50].max() + 1e-12

    # The hold: at deactivation the reference stops from where it was (its velocity falls to
    # zero over T_s, redlink.control.setpoint_hold) and then holds q_h at rest whatever the
    # setpoints do, until the re-activation.
    [hold] = statuses(data, CONTROLLER, "inactive: holding")
    [resume] = [s for s in statuses(data, CONTROLLER, "active:") if int(value(s, "index")) > 0]
    k_hold, k_resume = int(value(hold, "index")), int(value(resume, "index"))
    qd0 = run.qd_des[k_hold]
    assert np.abs(qd0).max() > 0.05, "the arm was moving when the controller was deactivated"
    t_stop = max(0.25, 1.875 * np.abs(qd0).max() / 2.0)
    k_rest = k_hold + int(np.ceil(t_stop / dt))
    assert k_resume > k_rest + 0.3 / dt, "at least 0.3 s simulated at rest under the hold"
    q_h = run.q_des[k_resume]
    assert np.allclose(q_h, run.q_des[k_hold] + 0.5 * t_stop * qd0, atol=1e-9)
    rest = slice(k_rest + 1, k_resume + 1)
    assert np.array_equal(run.q_des[rest], np.broadcast_to(q_h, run.q_des[rest].shape))
    assert not run.qd_des[rest].any() and not run.qdd_des[rest].any()
    # The stop is continuous: its velocity changes per step by at most the stated peak
    # deceleration (setpoint_hold.ACCELERATION = 2 rad/s²) times dt.
    dqd = np.abs(np.diff(run.qd_des, axis=0)).max(axis=1)
    assert dqd[k_hold:k_rest + 1].max() <= 2.0 * dt * 1.01, dqd[k_hold:k_rest + 1].max()
    # At rest the arm stays near q_h with gravity on. Computed torque with the exact model
    # makes each joint's error critically damped (Kp = ω², Kd = 2ω): from the error e0, ė0
    # it had when the reference came to rest, |e(t)| ≤ (1 + 1/e)|e0| + |ė0|/(e ω). Margin:
    # 50 % for the 1 ms zero-order hold and the integrator.
    omega = cfg["controller.omega_n"]
    e0 = np.abs(run.q_des[k_rest] - run.q[k_rest])
    ed0 = np.abs(run.qd_des[k_rest] - run.qd[k_rest])
    bound = 1.5 * ((1 + 1 / math.e) * e0 + ed0 / (math.e * omega)) + 1e-6
    excursion = np.abs(run.q[rest] - q_h).max(axis=0)
    assert (excursion <= bound).all(), (excursion, bound)
    # Gravity is on and held: at the end of the hold the torque is the model's gravity torque
    # at q_h (tens of N·m: without it the arm would fall).
    mechanism = sc.build_mechanism(cfg)
    zero = np.zeros(2)
    gravity = sc.build_controller(cfg, mechanism).compute(q_h, zero, q_h, zero, zero).tau
    assert np.abs(gravity).max() > 1.0
    assert np.allclose(run.tau[k_resume], gravity, atol=0.01 * np.abs(gravity).max())

    # Re-activation: the reference leaves the hold at rest and reaches the live setpoints;
    # the torque changes per step by no more than tracking changes it anyway, far less than
    # switching straight to the live setpoint would have.
    sp_k = np.round(run.t_sp / dt).astype(int)
    sp = {int(s): (q, qd) for s, q, qd in zip(sp_k, run.q_sp, run.qd_sp)}
    step_tau = np.abs(np.diff(run.tau, axis=0)).max(axis=1)      # step_tau[i]: tau[i+1] - tau[i]
    q_sp, qd_sp = sp[k_resume + 1]
    ctrl = sc.build_controller(cfg, mechanism)
    direct = ctrl.compute(run.q[k_resume + 1], run.qd[k_resume + 1], q_sp, qd_sp, np.zeros(2)).tau
    would_jump = np.abs(direct - run.tau[k_resume]).max()
    after = step_tau[k_resume:k_resume + int(1.0 / dt)]
    tracking = step_tau[:k_hold]          # the largest change tracking made in this run
    assert after.max() <= 2.0 * tracking.max(), (after.max(), tracking.max())
    assert after.max() <= 0.02 * would_jump, (after.max(), would_jump)
    # ... and so is the deactivation: only the path's acceleration feed-forward stops there.
    stop = step_tau[k_hold:k_rest + 1]
    assert stop.max() <= 2.0 * tracking.max() + np.abs(run.qdd_des[k_hold]).max() * 10.0, (stop.max(),)
    # ... and tracks the live setpoints again (the approach is over within 1 s here).
    live = [i for i in range(k_resume + int(1.0 / dt), len(k)) if i in sp]
    assert live, "no step tracked after the approach"
    assert all(np.array_equal(run.q_des[i], sp[i][0]) for i in live)
    before = slice(max(k_hold - int(0.5 / dt), 0), k_hold)
    err_before = np.abs(run.q_des[before] - run.q[before]).max()
    err_after = np.abs(run.q_des[live] - run.q[live]).max()
    assert err_after <= 2.0 * err_before + 1e-4, (err_after, err_before)

    [stopped] = statuses(data, SIM, "stopped at step")
    assert "lifecycle shutdown" in stopped.message


def start_unmanaged_controller(procs):
    params = SCENARIO_DIR / "lecture_4r_B.yaml"
    return procs.start_python(["-m", "redlink_nodes.computed_torque_controller", "--ros-args", "--params-file",
                               str(params), "-p", "lifecycle.autostart:=false"], name="controller")


def test_configure_checks_the_parameters_and_fails_with_the_reason(procs, probe):
    proc = start_unmanaged_controller(procs)
    assert state(probe, CONTROLLER) == "unconfigured", proc.output()
    offered = lc.available_transitions(probe.node, probe.executor, CONTROLLER)
    assert set(offered) == {"configure", "shutdown"}, offered
    # Unconfigured, a fixed parameter can be set; the gains' stability bound at sim.dt is
    # checked with the others at configure.
    assert probe.set_parameter(CONTROLLER, "controller.omega_n", 900.0).successful
    assert probe.set_parameter(CONTROLLER, "mechanism.first_length", 0.3).successful
    assert change(probe, CONTROLLER, "configure") is False
    assert state(probe, CONTROLLER) == "unconfigured"
    said = [line for line in proc.stderr().splitlines() if "configure failed" in line]
    assert len(said) == 1 and "controller.omega_n = 900" in said[0], proc.output()
    # Corrected, it configures; every further transition, then the process ends by itself.
    assert probe.set_parameter(CONTROLLER, "controller.omega_n", 30.0).successful
    assert change(probe, CONTROLLER, "configure") is True
    assert state(probe, CONTROLLER) == "inactive"
    assert not probe.set_parameter(CONTROLLER, "mechanism.first_length", 0.25).successful   # fixed once configured
    assert change(probe, CONTROLLER, "activate") is True and state(probe, CONTROLLER) == "active"
    assert change(probe, CONTROLLER, "deactivate") is True and state(probe, CONTROLLER) == "inactive"
    assert change(probe, CONTROLLER, "cleanup") is True and state(probe, CONTROLLER) == "unconfigured"
    assert change(probe, CONTROLLER, "configure") is True and state(probe, CONTROLLER) == "inactive"
    assert change(probe, CONTROLLER, "shutdown") is True
    assert proc.wait(timeout=20) == 0, proc.output()


def test_the_launchers_manager_shuts_down_a_node_whose_configure_fails(procs, probe, ros_env):
    proc = start_unmanaged_controller(procs)
    assert state(probe, CONTROLLER) == "unconfigured", proc.output()
    assert probe.set_parameter(CONTROLLER, "controller.omega_n", 900.0).successful
    failed = lc.drive([CONTROLLER], ros_env, alive=proc.alive, timeout=TIMEOUT)
    assert failed == (CONTROLLER, "configure", False)
    assert proc.wait(timeout=20) == 2, proc.output()
    lines = [line for line in proc.stderr().splitlines() if line.startswith(f"{CONTROLLER}: invalid parameter")]
    assert len(lines) == 1 and re.search(r"controller\.omega_n = 900", lines[0]), proc.output()


def test_cleanup_while_peers_come_and_go_keeps_the_node_alive(procs, probe, run_dir):
    """Configure and cleanup, again and again, on a simulator whose ``/effort_command`` sees
    publishers join and leave all the while: the node answers every transition and every
    query, and ends by its shutdown. (A QoS event reaching the handler of a subscription
    destroyed at cleanup while an EventsExecutor spins took the process down with
    InvalidHandle or SIGSEGV, rclpy#1644: on CI the simulator vanished after a cleanup.
    Here the events are rclpy's default incompatible-QoS ones: the churning publishers are
    volatile, the simulator's input transient-local.)"""
    from pathlib import Path
    here = Path(__file__).parent
    report = run_dir / "churn.txt"
    sim = procs.start_python(["-m", "redlink_sim.manipulator_sim", "--ros-args", "--params-file",
                              str(SCENARIO_DIR / "report_two_link.yaml"), "-p", "lifecycle.autostart:=false"], name="sim")
    assert state(probe, SIM) == "unconfigured", sim.output()
    churner = procs.start_python([here / "intruder.py", "churn", 0, report], name="churn")
    probe.spin_until(report.exists, message="the publishers' churn to begin")
    for cycle in range(12):
        assert change(probe, SIM, "configure") is True, (cycle, sim.output())
        spin_for(probe, 0.1)                # the churning publishers' QoS events come in
        assert change(probe, SIM, "cleanup") is True, (cycle, sim.output())
        assert state(probe, SIM) == "unconfigured", (cycle, sim.output())
        assert sim.alive(), (cycle, sim.output())
    churner.stop()
    assert change(probe, SIM, "shutdown") is True
    assert sim.wait(timeout=20) == 130, sim.output()     # shut down before any run: interrupted


@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
def test_real_time_pause_is_no_missed_period(procs, probe, run_dir, domain_id, wait_until):
    """Real time (the composed loop): deactivating the simulator stops its clock; the
    pause counts no period as missed, and the run goes on at the next step."""
    from rosgraph_msgs.msg import Clock
    from redlink_sim.manipulator_sim import CLOCK_QOS

    clocks = probe.listen(Clock, "/clock", CLOCK_QOS)
    launcher, bags, _ = start_long_run(procs, run_dir, domain_id, wait_until, "/joint_states",
                                       scenario="report_two_link", sets=dict(SETS, **{"sim.mode": "realtime"}),
                                       processes=3)

    probe.spin_until(lambda: sim_time(clocks) > 0.2, message="the real-time clock to run")
    assert change(probe, SIM, "deactivate") is True
    spin_for(probe, 0.5)
    stopped_at, ticks = sim_time(clocks), len(clocks)
    spin_for(probe, 1.5)                       # 1500 periods of real time
    assert (sim_time(clocks), len(clocks)) == (stopped_at, ticks), "the clock advanced while the simulator was inactive"
    assert change(probe, SIM, "activate") is True
    probe.spin_until(lambda: sim_time(clocks) > stopped_at + 0.5, message="0.5 s more of real time")
    assert launcher.stop() == 130, launcher.output()

    data = read_bag(find_bag(bags))
    # Every state once, in order (the controller's answers may skip a late one in real time).
    k = np.array([(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) // 10**6 for _, m in data["/joint_states"]])
    assert k[0] == 0 and (np.diff(k) == 1).all(), "a step skipped or repeated across the pause"
    paused = statuses(data, SIM, "inactive: time stopped")[0]
    [resumed] = [s for s in statuses(data, SIM, "active: stepping") if int(value(s, "step")) > 0]
    assert value(resumed, "step") == value(paused, "step")
    # Every status carries the counters: none of the pause's periods was counted as missed.
    assert value(resumed, "missed_periods") == value(paused, "missed_periods"), (paused.values, resumed.values)
