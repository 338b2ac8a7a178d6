"""Issue 12's parameter trials against real processes.

* a node started with a bad value (two-sided ranges rclpy used to check itself, a misspelt
  name, a malformed params file, a gain beyond the stability bound) exits 2 with one line;
* a parameter client in its own process (this test) changes ``resolver.objective`` on the
  running stack's /redundancy_resolver: the setpoints blend (no jump) and the run
  finishes; ``controller.omega_n = 1e6`` is refused with the stability bound as reason;
* ``mechanism.tau_max`` too small with gravity: the run stops "tracking impossible" with
  the simulator's exit code 6 instead of "finished";
* a gradient-projection gain whose self-motion step is unstable for the arm (issue 16: the
  1000-link arm at gain 5; here a 20-link arm at 10000, limit 6.38e3) is refused at start
  by the launcher and by the node, and at run time.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from redlink.analysis.bag import read_bag
from redlink.config import SCENARIO_DIR, load_scenario
from stack_runs import RUN_TIMEOUT, cli_args, find_bag, final_status
from test_node_behaviour import Probe, probe  # noqa: F401  (the probe fixture: the test's own rclpy node)

PARAMS = SCENARIO_DIR / "lecture_4r_B.yaml"


@pytest.mark.parametrize("module, args, name", [
    ("computed_torque_controller", ["-p", "sim.dt:=0.0"], "sim.dt"),
    ("redundancy_resolver", ["-p", "mechanism.n:=1001", "-p", "mechanism.preset:=uniform"], "mechanism.n"),
    ("redundancy_resolver", ["-p", "resolver.elbow:=2"], "resolver.elbow"),
    ("computed_torque_controller", ["-p", "controller.omega_n:=1e6"], "controller.omega_n"),
    ("redundancy_resolver", ["-p", "mechanism.preset:=uniform", "-p", "mechanism.n:=20", "-p",
                             "resolver.method:=gradient_projection", "-p", "resolver.gain:=10000.0"], "resolver.gain"),
    ("computed_torque_controller", ["-p", "controller.omega:=20.0"], "controller.omega"),
    ("trajectory_generator", ["-p", "trajectory.duraton:=2.0"], "trajectory.duraton"),
])
def test_bad_start_parameter_is_one_line_and_exit_2(procs, module, args, name):
    p = procs.start_python(["-m", f"redlink_nodes.{module}", "--ros-args", "--params-file", str(PARAMS), *args])
    assert p.wait(timeout=120) == 2, p.output()
    lines = [line for line in p.stderr().splitlines() if line.strip()]
    assert len(lines) == 1 and f"{name} = " in lines[0] and "expected" in lines[0], lines
    assert "Traceback" not in p.output()
    if name.endswith(("omega", "duraton")):         # the nearest valid name is given
        assert "did you mean controller.omega_n?" in lines[0] or "did you mean trajectory.duration?" in lines[0]


def test_malformed_params_file_is_one_line_and_exit_2(procs, run_dir):
    bad = run_dir / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    sim: {dt: [\n")
    p = procs.start_python(["-m", "redlink_sim.manipulator_sim",
                            "--ros-args", "--params-file", str(bad)])
    assert p.wait(timeout=120) == 2, p.output()
    lines = [line for line in p.stderr().splitlines() if line.strip()]
    assert len(lines) == 1 and str(bad) in lines[0] and "line 4" in lines[0], lines


@pytest.mark.parametrize("argv, what", [
    (["run", "lecture_4r_B", "--domain-id", "200"], "--domain-id = 200"),
    (["run", "BAD_YAML"], "not allowed: expected valid YAML"),
    (["run", "lecture_4r_B", "--set", "sim.dt=[1,"], "sim.dt = '[1,'"),
    (["run", "lecture_4r_B", "--set", "controller.omega_n=1e6"], "omega_n*dt"),
    (["run", "lecture_4r_B", "--set", "mechanism.preset=uniform", "--set", "mechanism.n=20", "--set",
      "resolver.method=gradient_projection", "--set", "resolver.gain=10000"], "k·dt·μ must stay below 2"),
    (["record", "-o", "BAGDIR"], None),
])
def test_cli_bad_input_is_one_line_and_exit_2(run_dir, ros_env, argv, what):
    bad = run_dir / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    sim: {dt: [\n")
    argv = [str(bad) if a == "BAD_YAML" else a for a in argv]
    if argv[0] == "record":   # the recorder's own parameters: a misspelt one through --ros-args
        cmd = [sys.executable, "-m", "redlink_nodes.recorder", "--ros-args", "-p", f"output:={run_dir / 'bag'}",
               "-p", "discovery_perod:=1.0"]
        what = "did you mean discovery_period?"
    else:
        cmd = [sys.executable, "-m", "redlink_nodes.cli", *argv]
    out = subprocess.run(cmd, capture_output=True, text=True, env=ros_env, cwd=run_dir, timeout=120)
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    assert len(lines) == 1 and what in lines[0], lines


def _setpoints(bag):
    msgs = read_bag(bag, ["/joint_setpoint", "/resolver_state"])
    q = np.array([np.asarray(m.points[0].positions) for _, m in msgs["/joint_setpoint"]])
    return q, [m for _, m in msgs["/resolver_state"]]


#: The trials' path: lecture_4r_B over 12 s (the change lands at 2 s, early on the path).
LONG = {"trajectory.duration": 12.0}


def test_run_time_objective_change_blends_and_unstable_gain_is_refused(procs, probe, run_dir, domain_id):
    """The trials: `ros2 param set /redundancy_resolver resolver.objective manipulability`
    while lecture_4r_B runs jumped the setpoints 0.9 rad in one step and diverged; blended,
    set as soon as the clock passed 2 s of the path over 12 s, it still diverged (3 runs of
    3: the optimum resolver's warm starts cycled among the new objective's optima,
    tests/unit/test_parameter_safety.py)."""
    from rosgraph_msgs.msg import Clock

    from redlink_nodes.base import PIPELINE_QOS
    bags = run_dir / "bags"
    run = procs.start_python(cli_args("lecture_4r_B", LONG, bags, domain_id), name="redlink")
    clock = probe.listen(Clock, "/clock", PIPELINE_QOS)
    probe.spin_until(lambda: clock and clock[-1].clock.sec >= 2 or not run.alive(), timeout=RUN_TIMEOUT,
                     message="2 s of simulated time")
    assert run.alive(), run.output()
    res = probe.set_parameter("redundancy_resolver", "resolver.objective", "manipulability")
    assert res.successful, res.reason
    changed_at = clock[-1].clock.sec + 1e-9 * clock[-1].clock.nanosec
    assert changed_at < 4.0, "the change came too late to be seen in the run"
    res = probe.set_parameter("computed_torque_controller", "controller.omega_n", 1e6)
    assert not res.successful and "controller.omega_n" in res.reason and "omega_n*dt" in res.reason, res.reason
    assert probe.get_parameter("computed_torque_controller", "controller.omega_n") == 30.0
    assert run.wait(timeout=RUN_TIMEOUT) == 0, run.output()
    q, states = _setpoints(find_bag(bags))
    assert [s.objective for s in states[-5:]] == ["manipulability"] * 5
    blended = [s for s in states if "blending" in s.status_text]
    assert 400 <= len(blended) <= 501                # resolver.blend_time 0.5 s at 1 ms
    k = next(i for i, s in enumerate(states) if "blending" in s.status_text)
    step = np.abs(np.diff(q, axis=0)).max(axis=1)
    # Without the blend the change is a 0.37 rad step in one period (the unit test shows it);
    # the path itself moves up to 0.078 rad in a period (its own lecture discontinuity, at
    # 0.9 s) and above 0.03 rad until 2.57 s, so where the change lands (the probe's timing)
    # its window may hold some of the path's own steps: bounded by the path's largest.
    from redlink.runner import run as run_alone
    own = np.abs(np.diff(run_alone(load_scenario("lecture_4r_B", LONG)).q_des, axis=0)).max()
    assert step[k - 2:k + 600].max() < own + 0.02, (step[k - 2:k + 600].max(), own)


def test_too_small_torque_limit_is_tracking_impossible(procs, run_dir, domain_id):
    bags = run_dir / "bags"
    run = procs.start_python(cli_args("lecture_4r_B", {"mechanism.tau_max": [0.001] * 4, "mechanism.gravity": 9.81},
                                      bags, domain_id), name="redlink")
    rc = run.wait(timeout=RUN_TIMEOUT)
    assert rc != 0, run.output()
    assert "manipulator_sim exited with code 6" in run.stdout(), run.output()
    data = read_bag(find_bag(bags), ["/diagnostics"])
    status = final_status(data)
    assert status.message.startswith("tracking impossible at t = ") and "sim.tracking_error_max" in status.message


def test_run_time_unstable_self_motion_gain_is_refused(procs, probe, run_dir, domain_id):
    """``ros2 param set /redundancy_resolver resolver.gain 10000`` on a running 20-link arm
    (gradient projection at 50): refused, the self-motion step at the current setpoint
    being unstable; 1000 is taken (and blended in); the run finishes."""
    from rosgraph_msgs.msg import Clock

    from redlink_nodes.base import PIPELINE_QOS
    sets = {"mechanism.preset": "uniform", "mechanism.n": 20, "resolver.method": "gradient_projection",
            "resolver.objective": "manipulability", "resolver.gain": 50.0, "trajectory.kind": "lecture",
            "trajectory.name": "B", "trajectory.duration": 3.0}
    bags = run_dir / "bags"
    run = procs.start_python(cli_args("lecture_4r_B", sets, bags, domain_id), name="redlink")
    clock = probe.listen(Clock, "/clock", PIPELINE_QOS)
    probe.spin_until(lambda: clock and clock[-1].clock.sec >= 1 or not run.alive(), timeout=RUN_TIMEOUT,
                     message="1 s of simulated time")
    assert run.alive(), run.output()
    res = probe.set_parameter("redundancy_resolver", "resolver.gain", 10000.0)
    assert not res.successful and "resolver.gain = 10000" in res.reason, res.reason
    assert "k·dt·μ must stay below 2" in res.reason, res.reason
    assert probe.get_parameter("redundancy_resolver", "resolver.gain") == 50.0
    res = probe.set_parameter("redundancy_resolver", "resolver.gain", 1000.0)
    assert res.successful, res.reason
    assert run.wait(timeout=RUN_TIMEOUT) == 0, run.output()
    _, states = _setpoints(find_bag(bags))
    assert any("blending" in s.status_text for s in states)
