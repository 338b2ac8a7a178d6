"""Safe by construction, whatever the parameters (issue 12), in the core.

* the gains' stability bound at sim.dt (redlink.control.stability): derived for the
  sampled double integrator; checked against the real plant and controller just inside
  (converges) and just beyond (diverges) the exact bound, and the margin redlink keeps;
* gain changes blend (ComputedTorqueController.set_gains(blend_steps=...));
* a run-time objective change blends (RedundancyResolver.change): the 0.9 rad one-step jump
  of the trial becomes a continuous setpoint; no setpoint beyond a joint limit;
* tracking impossible (redlink.control.tracking) and the config's one-line errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario, parse_ros_parameters_yaml, validate
from redlink.control import ComputedTorqueController
from redlink.control.stability import OMEGA_DT_MAX, closed_loop_matrix, gain_problem, omega_n_max
from redlink.control.tracking import TrackingMonitor
from redlink.dynamics import Plant
from redlink.mechanisms import make_mechanism
from redlink.objectives import make_objective
from redlink.redundancy import ResolverStatus
from redlink.validation import ParameterError

DT = 1e-3


# ------------------------------------------------------------ the bound
def _track_error(omega_dt: float, steps: int = 400) -> np.ndarray:
    """|q_d - q| of the report's two-link arm (exact model, RK4, torque held over dt)
    holding a setpoint 0.01 rad away, with omega_n = omega_dt / dt."""
    mech = make_mechanism("two_link_report", mu=0.5)
    plant = Plant(mech, dt=DT)
    q_des = np.array([0.5, 0.8])
    plant.reset(q_des - 0.01, np.zeros(2))
    ctl = ComputedTorqueController(mech, omega_n=omega_dt / DT)   # no dt: the core check is off
    errors = []
    with np.errstate(over="ignore", invalid="ignore"):   # the diverging case overflows
        return _track(plant, ctl, q_des, steps, errors)


def _track(plant, ctl, q_des, steps, errors):
    for _ in range(steps):
        s = plant.state
        out = ctl.compute(s.q, s.qd, q_des)
        new = plant.step(out.tau)
        errors.append(float(np.abs(q_des - new.q).max()))
        if new.diverged or not math.isfinite(errors[-1]):
            break
    return np.array(errors)


def test_sampled_loop_is_stable_just_inside_the_exact_bound_and_diverges_beyond():
    inside = _track_error(0.95)
    beyond = _track_error(1.05)
    assert inside[-1] < 1e-6, "omega_n*dt = 0.95 should converge"
    assert not (beyond[-1] < 1.0), f"omega_n*dt = 1.05 should diverge, error {beyond[-1]}"
    at_margin = _track_error(OMEGA_DT_MAX, steps=100)
    assert at_margin[-1] < 1e-9


def test_the_bound_matches_the_closed_loop_matrix():
    def rho(x):
        return max(abs(np.linalg.eigvals(closed_loop_matrix(x * x / DT ** 2, 2 * x / DT, DT))))
    assert rho(0.99) < 1.0 < rho(1.01)


def test_accepted_gains_stay_stable_with_either_gain_doubled():
    rng = np.random.default_rng(1)
    accepted = 0
    for _ in range(2000):
        kp, kd = rng.uniform(0, 2e6), rng.uniform(0, 1.5e3)
        if gain_problem([kp], [kd], DT) is not None:
            continue
        accepted += 1
        for fp, fd in ((1, 1), (2, 1), (1, 2), (2, 2)):
            eig = np.linalg.eigvals(closed_loop_matrix(fp * kp, fd * kd, DT))
            assert max(abs(eig)) < 1.0 + 1e-9, (kp, kd, fp, fd)
    assert accepted > 100


@pytest.mark.parametrize("sets, name", [
    ({"controller.omega_n": 1e6}, "controller.omega_n"),
    ({"controller.omega_n": omega_n_max(DT) * 1.01}, "controller.omega_n"),
    ({"controller.kd": [1500.0] * 4}, "controller.kd[0]"),
    ({"controller.kp": [900.0] * 4, "controller.kd": [0.0] * 4}, "controller.kp[0]"),
    ({"sim.dt": 0.02}, "controller.omega_n"),       # omega_n 30 at dt 20 ms: 0.6 > 0.5
])
def test_config_refuses_gains_beyond_the_bound_naming_the_parameter(sets, name):
    with pytest.raises(ParameterError) as err:
        load_scenario("lecture_4r_B", sets)
    assert err.value.name == name
    assert "\n" not in str(err.value)


def test_config_accepts_gains_at_the_bound():
    cfg = load_scenario("lecture_4r_B", {"controller.omega_n": omega_n_max(DT)})
    assert cfg["controller.omega_n"] == pytest.approx(500.0)


def test_controller_with_dt_refuses_and_keeps_its_gains():
    mech = make_mechanism("two_link_report", mu=0.5)
    ctl = ComputedTorqueController(mech, omega_n=30.0, dt=DT)
    with pytest.raises(ParameterError, match="kd\\*dt <= 1"):
        ctl.set_gains(omega_n=1e6)
    assert ctl.kp.tolist() == [900.0, 900.0]


def test_gain_change_blends_over_the_given_steps():
    mech = make_mechanism("two_link_report", mu=0.5)
    ctl = ComputedTorqueController(mech, omega_n=10.0, dt=DT)
    ctl.set_gains(omega_n=20.0, blend_steps=100)
    q = np.zeros(2)
    kps = []
    for _ in range(120):
        ctl.compute(q, q, q + 0.01)
        kps.append(ctl.kp[0])
    steps = np.abs(np.diff([100.0] + kps))
    assert kps[-1] == 400.0 and not ctl.blending
    assert steps.max() < 300.0 / 100 * 2        # quintic peak slope 15/8 of the mean
    assert kps[0] < 100.0 + 1.0                 # starts at the old gain


# ------------------------------------------------------ objective blend
def _resolve_with_change(blend_time: float, *, scenario="lecture_4r_B", at=3.0, objective="manipulability",
                         overrides=None):
    cfg = load_scenario(scenario, overrides or {})
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    res = sc.build_resolver(cfg, mech)
    q0, _ = sc.initial_state(cfg, mech, traj)
    res.reset(q0)
    dt = cfg["sim.dt"]
    k_change = int(round(at / dt))
    out = []
    for k in range(k_change + int(round((blend_time + 0.2) / dt))):
        if k == k_change:
            new = make_objective(objective)
            res.change(lambda r: r.set_objective(new), blend_time)
        out.append(res.resolve(traj.sample(k * dt), dt))
    return mech, traj, dt, k_change, out


def test_objective_change_without_blend_jumps_and_with_blend_is_continuous():
    mech, traj, dt, k0, jump = _resolve_with_change(0.0)
    q = np.array([s.q for s in jump])
    jump_dq = np.abs(np.diff(q, axis=0))[k0 - 1].max()
    assert jump_dq > 0.3           # the trial: the setpoint jumps in one step

    mech, traj, dt, k0, out = _resolve_with_change(0.5)
    q = np.array([s.q for s in out])
    qd = np.array([s.qd for s in out])
    qdd = np.array([s.qdd for s in out])
    window = slice(k0 - 5, len(out) - 1)
    before = slice(k0 - 600, k0 - 5)           # the same path without a change, for scale
    dq, dqd, dqdd = (np.abs(np.diff(a, axis=0)).max(axis=1) for a in (q, qd, qdd))
    # The new objective's track itself moves fast here (up to 17 rad/s): what the blend adds
    # is at most 15/(8 T) * pi * dt = 0.012 rad per period on top, never a jump.
    assert dq[window].max() < 0.1 * jump_dq
    assert dqd[window].max() < 2.0 * max(dqd[before].max(), 1.0)
    assert dqdd[window].max() < 2.0 * max(dqdd[before].max(), 100.0)
    # velocities are the setpoint's derivative: the difference quotient agrees with them
    fd = np.diff(q[k0 - 5:], axis=0) / dt
    mid = 0.5 * (qd[k0 - 5:-1] + qd[k0 - 4:])
    assert np.abs(fd - mid).max() < 0.05 * max(np.abs(qd).max(), 1.0)
    # on the path all along, and the new objective's own solution at the end
    for k in range(k0, len(out)):
        x = mech.forward_kinematics(q[k])[:2]
        assert np.hypot(*(x - traj.sample(k * dt).x)) < 1e-6
    assert out[-1].objective == "manipulability"
    assert "blending" in out[k0 + 10].status_text
    assert "blending" not in out[-1].status_text


def test_an_objective_change_to_a_far_optimum_does_not_cycle_among_optima():
    """The trial (issue 12): `resolver.objective manipulability` set at 2.05 s of
    lecture_4r_B's path over 12 s diverged the stack (3 runs of 3, exit 3). There the new
    objective's optimum lies far along the self-motion; the optimum resolver's warm start
    extrapolated its last three optima across that jump, and its solutions cycled among
    optima every 3 periods, 1.5 rad apart, which the blend passed on as 0.3-2.4 rad steps
    per period (OptimumConfigurationResolver.PREDICTOR_RESET: the predictor starts again
    after a jump)."""
    mech, traj, dt, k0, out = _resolve_with_change(0.5, at=2.046, overrides={"trajectory.duration": 12.0})
    q = np.array([s.q for s in out])
    dq = np.abs(np.diff(q, axis=0)).max(axis=1)
    own = dq[: k0 - 5].max()                   # the path's own largest step before the change
    assert dq[k0 - 5:].max() < own + 0.01, (dq[k0 - 5:].max(), own)
    assert np.abs([s.qd for s in out[k0:]]).max() < 10.0   # rad/s (the trial: 100-970)
    assert "blending" in out[k0 + 100].status_text and out[-1].objective == "manipulability"


def test_setpoint_never_beyond_a_joint_limit():
    cfg = load_scenario("lecture_4r_B", {"mechanism.q_max": [math.pi, math.pi, math.pi, 0.5]})
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    res = sc.build_resolver(cfg, sc.build_mechanism(load_scenario("lecture_4r_B")))  # solves without the limit
    q0, _ = sc.initial_state(load_scenario("lecture_4r_B"), res.mechanism, traj)
    res.reset(q0)
    res.mechanism = mech                       # but must publish within the tighter one
    dt = cfg["sim.dt"]
    clamped = 0
    for k in range(0, 4000, 10):
        out = res.resolve(traj.sample(k * dt), dt)
        assert (out.q <= mech.q_max).all() and (out.q >= mech.q_min).all()
        if "clamped" in out.status_text:
            clamped += 1
            assert out.status == ResolverStatus.AT_LIMIT and "joint(s) 3" in out.status_text
            assert out.qd[3] == 0.0 and out.qdd[3] == 0.0
    assert clamped > 0


#: Gradient projection, central and by two segments with messages one period late; and
#: the optimum method with joint 2 locked at step 100, planned by its fault-tolerant
#: fallback (gradient projection on the remaining joints).
LIMITED_METHODS = {"gradient_projection": {"resolver.method": "gradient_projection"},
                   "segmented": {"resolver.method": "segmented", "resolver.segments": 2, "resolver.segment_delay": 1},
                   "optimum, joint 2 locked": {"resolver.method": "optimum"}}


def _limited_run(method: str, limits_by_redundancy: bool):
    """Gradient projection on the lecture's 4R arm along B, joint 3 limited to
    q_max = -0.6 rad: from its start at -0.71 rad the path takes it to -0.46 rad."""
    cfg = load_scenario("lecture_4r_B", {"mechanism.q_max": [math.pi, math.pi, math.pi, -0.6],
                                         "resolver.gain": 5.0, **LIMITED_METHODS[method]})
    mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
    q0, _ = sc.initial_state(cfg, mech, traj)
    resolver = sc.build_resolver(cfg, mech)
    resolver.limits_by_redundancy = limits_by_redundancy
    if "locked" in method:
        resolver.fallback.limits_by_redundancy = limits_by_redundancy
    resolver.reset(q0)
    dt = cfg["sim.dt"]
    q, path_error, texts = [], [], []
    for k in range(sc.step_count(cfg, traj)):
        if k == 100 and "locked" in method:
            resolver.set_failed_joints(locked=[2], q=resolver.q)
        target = traj.sample(k * dt, index=k)
        out = resolver.resolve(target, dt)
        q.append(out.q)
        path_error.append(float(np.hypot(*(mech.forward_kinematics(out.q)[:2] - target.x))))
        texts.append((out.status, out.status_text, out.qd[3], out.qdd[3]))
    return mech, np.array(q), np.array(path_error), texts


@pytest.mark.parametrize("method, bound", [("gradient_projection", 1e-9), ("segmented", 1e-4),
                                           ("optimum, joint 2 locked", 1e-9)])
def test_a_joint_at_its_limit_is_held_and_the_others_carry_the_task(method, bound):
    """Joint limits kept by the redundancy (resolver.base, "joint limits"): central
    gradient projection solves a step that would carry joint 3 past its limit again with
    joint 3 held where it was; the segmented method clamps it and holds it from the next
    period. The setpoint stays on the path (1e-12 m central, 35 µm segmented with its late
    correction) where clamping alone left it by 8.6 and 7.2 mm, and joint 3 moves again
    once the step takes it back inside. With joint 2 locked, the optimum method's fallback
    does the same (1e-12 m; 12.5 mm clamped only)."""
    mech, q, path_error, texts = _limited_run(method, True)
    assert (q <= mech.q_max).all() and (q >= mech.q_min).all()
    assert path_error.max() < bound, path_error.max()
    held = [k for k, (status, text, qd3, qdd3) in enumerate(texts) if "joint(s) 3 held" in text]
    assert held, "joint 3 never reached its limit"
    assert all(texts[k][0] == ResolverStatus.AT_LIMIT and texts[k][2] == 0.0 for k in held)
    released = [k for k in range(held[0], len(q)) if "held inside" not in texts[k][1] and q[k, 3] < q[held[0], 3] - 1e-3]
    assert released, "joint 3 stayed held to the end"
    _, q_clamped, error_clamped, texts_clamped = _limited_run(method, False)
    assert (q_clamped <= mech.q_max).all()
    assert error_clamped.max() > 1e-3, error_clamped.max()      # what the loop is for
    assert any("clamped to the limit" in text for _, text, _, _ in texts_clamped)


def test_a_joint_that_starts_beyond_its_limit_is_clamped_not_held():
    """Holding it would keep it beyond: the published setpoint is at the limit."""
    cfg = load_scenario("lecture_4r_B", {"resolver.method": "gradient_projection", "resolver.gain": 5.0})
    mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
    q0, _ = sc.initial_state(cfg, mech, traj)            # joint 3 at -0.71 rad
    limited = sc.build_mechanism(load_scenario("lecture_4r_B", {"mechanism.q_max": [math.pi, math.pi, math.pi, -0.8]}))
    resolver = sc.build_resolver(cfg, mech)
    resolver.reset(q0)
    resolver.mechanism = limited
    out = resolver.resolve(traj.sample(0.0, index=0), cfg["sim.dt"])
    assert out.q[3] == -0.8 and "clamped to the limit" in out.status_text, (out.q, out.status_text)


# --------------------------------------------------- tracking impossible
class _Sample:
    def __init__(self, x):
        self.x = np.asarray(x, dtype=float)


def test_tracking_monitor_needs_saturation_and_error_for_the_whole_time():
    mon = TrackingMonitor(lambda q: (q[0], q[1]), lambda t: _Sample([0.0, 0.0]), 0.05, 0.01, DT, [1.0, 1.0])
    sat, free = np.array([1.0, 0.3]), np.array([0.5, -0.5])     # joint 0 at its limit / no joint
    far, near = np.array([0.1, 0.0]), np.array([0.01, 0.0])
    assert all(mon.update(k * DT, far, sat) is None for k in range(9))
    assert mon.update(0.0, far, free) is None           # the saturation ended: start again
    assert all(mon.update(k * DT, far, -sat) is None for k in range(9))
    assert mon.update(0.0, near, sat) is None           # within the bound: start again
    reasons = [mon.update(k * DT, far, sat) for k in range(10)]
    assert reasons[:9] == [None] * 9 and "tracking impossible" in reasons[9]
    assert "joint torque(s) 0" in reasons[9] and "0.1 m" in reasons[9]
    assert not TrackingMonitor(None, None, 0.05, 0.01, DT, [math.inf, math.inf]).enabled


def test_runner_stops_tracking_impossible_with_the_trial_torque_limit():
    """The trial: tau_max 0.001 N·m with gravity "finished" with the tip 0.9 m off; the
    runner (the same monitor as the simulator node) stops with the reason, and the same
    path with torque to spare finishes."""
    from redlink.runner import run
    short = {"trajectory.duration": 1.0, "trajectory.hold": 0.0, "mechanism.gravity": 9.81}
    result = run(load_scenario("lecture_4r_B", {"mechanism.tau_max": [0.001] * 4, **short}))
    assert not result.ok and result.reason.startswith("tracking impossible at t = ")
    assert result.steps < 1000
    assert run(load_scenario("lecture_4r_B", {"mechanism.tau_max": [50.0] * 4, **short})).ok


# ----------------------------------------------------------- one line
def test_malformed_yaml_is_one_parameter_error():
    with pytest.raises(ParameterError) as err:
        parse_ros_parameters_yaml("/**:\n  ros__parameters:\n    sim: {dt: [\n")
    assert err.value.name == "scenario file" and "line 4" in str(err.value) and "\n" not in str(err.value)


def test_blend_time_is_a_checked_parameter():
    with pytest.raises(ParameterError, match="resolver.blend_time"):
        validate({"resolver.blend_time": -1.0})
