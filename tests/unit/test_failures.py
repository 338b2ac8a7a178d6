"""Joint failures (lecture §1.1 (3): "no problem if a few actuators will be broken down"):
locked and limp joints in the plant (against an independent Pinocchio model of the
reduced chain), the fault-tolerant computed-torque controller, the resolvers
redistributing the task over the remaining joints, and the whole loop
resolver → controller → plant with joints failing during a run."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from redlink.analysis.failure_experiment import FailureEvent, actuator_failure_experiment, simulate_with_failures
from redlink.control import ComputedTorqueController
from redlink.dynamics import FaultTolerantController, JointModes, Plant, make_dynamics
from redlink.mechanisms import SerialChain, make_mechanism
from redlink.objectives import make_objective
from redlink.redundancy import FaultTolerantResolver, OptimumConfigurationResolver, ResolverStatus, make_resolver
from redlink.trajectory import CartesianSample, trajectory_from_config
from redlink.validation import ParameterError

DT = 1e-3
HELD = (int(ResolverStatus.UNREACHABLE), int(ResolverStatus.TOO_FEW_JOINTS))


def target(x, y, xd=(0.0, 0.0), phi=None, index=0):
    return CartesianSample(t=index * DT, x=np.array([x, y]), xd=np.array(xd), xdd=np.zeros(2),
                           phi=0.0 if phi is None else phi, phi_specified=phi is not None, index=index)


def start_configuration(mech, traj, objective="manipulability"):
    return OptimumConfigurationResolver(mech, make_objective(objective), mode="global").step(
        traj.sample(0.0), DT).q


def run_loop(mech, traj, events=(), gain=5.0, omega_n=30.0, resolver="gradient_projection", damping=0.0):
    """The runner's loop (trajectory → resolver → controller → plant) with failure events
    (t, joint, mode) applied to all three; returns per-step arrays."""
    obj = make_objective("manipulability")
    res = make_resolver(resolver, mech, obj, **({"gain": gain} if resolver == "gradient_projection" else {}))
    res = res if res.native_failed_joints else FaultTolerantResolver(res)   # as scenario.build_resolver
    ctl = FaultTolerantController(ComputedTorqueController(mech, omega_n=omega_n))
    plant = Plant(mech, dt=DT, damping=damping)
    q0 = start_configuration(mech, traj)
    plant.reset(q0)
    res.reset(q0)
    pending = sorted(events)
    steps = int(round(traj.duration / DT))
    rec = {k: [] for k in ("t", "x", "x_des", "q", "tau", "tau_ctl", "status", "text", "qd_des")}
    setpoint = (q0, np.zeros(mech.n), np.zeros(mech.n))
    for k in range(steps):
        tk = k * DT
        while pending and pending[0][0] <= tk + 1e-12:
            _, j, mode = pending.pop(0)
            plant.set_joint_mode(j, mode)
            ctl.set_joint_mode(j, mode)
            res.set_failed_joints(plant.locked_mask, plant.limp_mask, q=plant.state.q)
        state = plant.state
        if plant.limp_mask.any():
            res.update_failed_positions(state.q)
        s = traj.sample(tk, index=k)
        rs = res.step(s, DT)
        if rs.has_setpoint:
            setpoint = (rs.q, rs.qd, rs.qdd)
        out = ctl.compute(state.q, state.qd, *setpoint)
        new = plant.step(out.tau)
        assert not new.diverged, new.reason
        for key, v in (("t", tk), ("x", mech.forward_kinematics(state.q)[:2]), ("x_des", s.x), ("q", state.q),
                       ("tau", new.tau_applied), ("tau_ctl", out.tau), ("status", int(rs.status)),
                       ("text", rs.status_text), ("qd_des", rs.qd)):
            rec[key].append(v)
    out = {k: np.array(v) if k != "text" else v for k, v in rec.items()}
    out["error"] = np.hypot(*(out["x"] - out["x_des"]).T)
    for key in ("q", "tau", "tau_ctl", "qd_des"):
        assert np.isfinite(out[key]).all()
    return out


TRAJ_B = trajectory_from_config({"kind": "lecture", "name": "B", "duration": 4.0})


# ------------------------------------------------------------- the whole loop
@pytest.mark.parametrize("joint", [2, 3])
def test_4r_keeps_trajectory_b_with_a_distal_joint_locked_half_way(joint):
    """4R, gradient projection (k = 5, w), computed torque ω = 30 rad/s, joint locked at
    t = 2 s (peak path speed): the end effector stays within 0.5 mm of the path after the
    lock (measured 0.19 / 0.15 mm, the lock impact's transient) and within 0.05 mm once
    0.2 s have passed (measured 9 / 6 µm), never held; the locked joint does not move and
    gets no torque."""
    r = run_loop(make_mechanism("4R"), TRAJ_B, [(2.0, joint, "locked")])
    after = r["t"] >= 2.0
    assert r["error"][~after].max() < 1e-5
    assert r["error"][after].max() < 5e-4
    assert r["error"][r["t"] >= 2.2].max() < 5e-5
    assert not np.isin(r["status"], HELD).any()
    q_locked = r["q"][after, joint]
    assert np.all(q_locked == q_locked[0])
    assert np.all(r["tau"][after, joint] == 0.0) and np.all(r["tau_ctl"][after, joint] == 0.0)
    assert np.all(r["qd_des"][after][1:, joint] == 0.0)
    assert "gradient" not in r["text"][-1]  # the native resolver, no fallback


@pytest.mark.parametrize("joint", [0, 1])
def test_4r_with_a_proximal_joint_locked_holds_only_where_the_path_leaves_the_reduced_workspace(joint):
    """Locking joint 0 or 1 of the 4R arm half way shrinks the workspace so that the rest of
    trajectory B leaves it (the remaining links are 0.25 m long in all). The reduced
    workspace is known in closed form: joint 0 locked, a disc of radius L1 + L2 + L3 =
    0.25 m about the fixed elbow; joint 1 locked, the annulus | |x| − |L0 + L1 e^{iq1}| |
    <= L2 + L3. The resolver never holds while the target is inside it (margin > 1 mm),
    always holds once it is 5 mm outside, and tracks within 3 mm while the target is 10 mm
    inside (measured 1.9 mm, 0.5 mm: the lock transient near the workspace boundary)."""
    mech = make_mechanism("4R")
    L = mech.lengths
    r = run_loop(mech, TRAJ_B, [(2.0, joint, "locked")])
    after = r["t"] >= 2.0
    q_lock = r["q"][np.flatnonzero(after)[0]]
    if joint == 0:
        elbow = L[0] * np.array([math.cos(q_lock[0]), math.sin(q_lock[0])])
        margin = L[1:].sum() - np.hypot(*(r["x_des"] - elbow).T)
    else:
        rigid = abs(L[0] + L[1] * np.exp(1j * q_lock[1]))
        margin = L[2:].sum() - np.abs(np.hypot(*r["x_des"].T) - rigid)
    held = np.isin(r["status"], HELD)
    assert not held[after & (margin > 1e-3)].any()
    assert held[after & (margin < -5e-3)].all() and (after & (margin < -5e-3)).sum() > 100
    assert r["error"][after & (margin > 1e-2)].max() < 3e-3
    assert all("reach" in text for text, h in zip(r["text"], held) if h)


def test_4r_with_a_limp_distal_joint_and_a_little_friction_stays_near_the_path():
    """Joint 3 goes limp half way (zero motor torque; joint friction b = 0.005 N·m·s/rad in
    the plant, unknown to the controller): the healthy joints, re-planned each step around
    the measured limp angle, keep the end effector within 5 mm of the path (measured
    2.1 mm max; 1.0 mm before the failure, from the friction the controller does not
    model), never held. (Without any friction the free link spins up and
    the path is lost: see redlink.analysis.failure_experiment.)"""
    r = run_loop(make_mechanism("4R"), TRAJ_B, [(2.0, 3, "limp")], damping=0.005)
    after = r["t"] >= 2.0
    assert r["error"][~after].max() < 2e-3  # the friction the controller does not know: 1.0 mm
    assert r["error"][after].max() < 5e-3
    assert not np.isin(r["status"], HELD).any()
    assert np.all(r["tau"][after, 3] == 0.0) and np.all(r["tau_ctl"][after, 3] == 0.0)
    assert np.ptp(r["q"][after, 3]) > 0.05  # the limp joint does move


def test_10_link_arm_losing_three_joints_still_tracks():
    """10 equal links (reach 0.5 m) on trajectory B; joints 2, 5, 8 lock at 1.2 s, 2.0 s,
    2.8 s: with 7 joints left the path is kept within 0.2 mm throughout (measured 0.04 mm)
    and the resolver never holds."""
    mech = make_mechanism("uniform", n=10, reach=0.5)
    r = run_loop(mech, TRAJ_B, [(1.2, 2, "locked"), (2.0, 5, "locked"), (2.8, 8, "locked")])
    assert r["error"].max() < 2e-4
    assert not np.isin(r["status"], HELD).any()
    last = r["t"] >= 2.8
    for j in (2, 5, 8):
        assert np.all(r["tau"][last, j] == 0.0)
        assert np.ptp(r["q"][last, j]) == 0.0


def test_optimum_resolver_falls_back_to_gradient_projection_and_resumes():
    """The optimum-configuration resolver with a locked joint switches to gradient projection
    on the remaining joints (it says so) and keeps the path within 0.2 mm (measured 0.06 mm).
    Once the joint is healthy again it resumes its own method from the current setpoint;
    the optimum of the full arm lies elsewhere, so its setpoint moves there at once (as the
    lecture's per-point optimum does) and the tracking error recovers below 0.2 mm within
    0.3 s (measured peak 14 mm, 0.08 mm after 0.3 s); it is never held."""
    mech = make_mechanism("4R")
    traj = trajectory_from_config({"kind": "lecture", "name": "B", "duration": 1.6})
    r = run_loop(mech, traj, [(0.4, 3, "locked"), (0.9, 3, "healthy")], resolver="optimum")
    t = r["t"]
    fallback = (t >= 0.4) & (t < 0.9)
    assert all("gradient projection on the remaining joints" in r["text"][k] for k in np.flatnonzero(fallback))
    assert all("gradient projection" not in r["text"][k] for k in np.flatnonzero(t >= 0.9))
    assert r["error"][t < 0.4].max() < 2e-5
    assert r["error"][fallback].max() < 2e-4
    assert r["error"][t >= 1.2].max() < 2e-4
    assert not np.isin(r["status"], HELD).any()


# ----------------------------------------------------------------- resolvers
def test_2r_with_a_locked_joint_has_too_few_joints():
    mech = make_mechanism("2R")
    res = make_resolver("gradient_projection", mech, make_objective("manipulability"))
    q0 = np.array([0.3, 1.2])
    res.reset(q0)
    x0 = mech.forward_kinematics(q0)[:2]
    ok = res.step(target(*x0, xd=(0.01, 0.0)), DT)
    res.set_failed_joints(locked=[1])
    st = res.step(target(x0[0] + 1e-5, x0[1], xd=(0.01, 0.0), index=1), DT)
    assert st.status == ResolverStatus.TOO_FEW_JOINTS and st.held and st.has_setpoint
    assert "too few joints" in st.status_text and "joint 1 locked" in st.status_text
    assert "needs 2" in st.status_text
    np.testing.assert_array_equal(st.q, ok.q)
    assert np.all(st.qd == 0.0) and np.all(st.qdd == 0.0)
    assert all(np.isfinite(v).all() for v in (st.q, st.qd, st.qdd))
    # the whole loop: the arm is held where it is, no NaN
    r = run_loop(mech, trajectory_from_config({"kind": "line", "start": [0.3, 0.1], "end": [0.35, 0.15],
                                               "duration": 0.3}), [(0.1, 0, "locked")])
    assert np.all(r["status"][r["t"] >= 0.1] == int(ResolverStatus.TOO_FEW_JOINTS))


def test_posture_task_needs_three_healthy_joints():
    mech = make_mechanism("3R")
    res = make_resolver("gradient_projection", mech, make_objective("posture_manipulability"))
    q0 = np.array([0.2, 0.9, 0.8])
    res.reset(q0)
    x, y, phi = mech.forward_kinematics(q0)
    res.set_failed_joints(limp=[2])
    st = res.step(target(x, y, phi=phi), DT)
    assert st.status == ResolverStatus.TOO_FEW_JOINTS and "needs 3" in st.status_text
    st = res.step(target(x, y, xd=(0.0, 0.01), index=1), DT)  # position only: 2 joints suffice
    assert st.status in (ResolverStatus.OK, ResolverStatus.NEAR_SINGULAR)
    assert st.qd[2] == 0.0
    np.testing.assert_allclose(mech.jacobian(st.q) @ st.qd, [0.0, 0.01], atol=1e-12)


def test_gradient_projection_redistributes_the_task_over_the_remaining_joints():
    """Failed joints' rates are exactly zero, J q̇ = ẋ with the remaining joints, and the
    setpoint keeps the failed joints at the angles given (the measured ones)."""
    n = 10
    mech = make_mechanism("uniform", n=n, reach=0.5)
    res = make_resolver("gradient_projection", mech, make_objective("manipulability"), gain=2.0)
    q0 = np.full(n, 0.5 * math.pi / n) + 0.02
    res.reset(q0)
    measured = q0.copy()
    measured[[3, 7]] += [0.01, -0.02]
    res.set_failed_joints(locked=[3], limp=[7], q=measured)
    x0 = mech.forward_kinematics(q0)[:2]
    for k in range(100):
        s = target(*x0, xd=(0.01, -0.02), index=k)
        st = res.step(s, DT)
        assert st.qd[3] == 0.0 and st.qd[7] == 0.0 and st.qdd[3] == 0.0 and st.qdd[7] == 0.0
        assert st.q[3] == measured[3] and st.q[7] == measured[7]
        np.testing.assert_allclose(mech.jacobian(st.q) @ st.qd, s.xd, atol=1e-10)
        np.testing.assert_allclose(mech.forward_kinematics(st.q)[:2], x0, atol=1e-9)
    assert res.describe()["failed_joints"] == {"locked": [3], "limp": [7]}
    res.set_failed_joints()
    assert res.failed_joints is None and "failed_joints" not in res.describe()


# ------------------------------------------------------------------- plant
def reduced_pinocchio(chain: SerialChain, q: np.ndarray, locked: np.ndarray):
    """Independent model: the chain with each locked joint replaced by a rigid connection at its
    angle (the link's body appended to the previous joint's body)."""
    model = pin.Model()
    parent = 0
    placement = pin.SE3(np.eye(3), np.array([chain.base[0], chain.base[1], 0.0]))
    for i in range(chain.n):
        izz = chain.inertias[i]
        inertia = pin.Inertia(chain.masses[i], np.array([chain.com[i], 0.0, 0.0]), np.diag([1e-3, izz, izz]))
        if locked[i]:
            c, s = math.cos(q[i]), math.sin(q[i])
            frame = placement * pin.SE3(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.zeros(3))
            model.appendBodyToJoint(parent, inertia, frame)
        else:
            parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"j{i}")
            model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
            frame = pin.SE3.Identity()
        placement = frame * pin.SE3(np.eye(3), np.array([chain.lengths[i], 0.0, 0.0]))
    model.gravity = pin.Motion(np.array([0.0, -chain.gravity, 0.0]), np.zeros(3))
    return model


@pytest.mark.parametrize("locked_joints", [[0], [2], [4], [1, 3]])
def test_locked_plant_matches_an_independent_reduced_model(locked_joints):
    """With gravity and non-zero rates of the free joints, the plant's accelerations of the
    free joints equal Pinocchio's ABA on the chain with the locked joints made rigid (1e-10);
    locked joints have exactly zero rate and acceleration."""
    rng = np.random.default_rng(4)
    n = 5
    L = rng.uniform(0.1, 0.3, n)
    chain = SerialChain(lengths=L, masses=rng.uniform(0.2, 1.0, n), com=L * rng.uniform(0.2, 0.8, n),
                        gyration=L * rng.uniform(0.1, 0.4, n), gravity=9.81)
    locked = np.zeros(n, dtype=bool)
    locked[locked_joints] = True
    for backend in ("numpy", "pinocchio"):
        plant = Plant(chain, backend=backend)
        q, qd = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
        qd[locked] = 0.0
        plant.reset(q, qd)
        plant.set_failed_joints(locked=locked_joints)
        tau = rng.uniform(-1, 1, n)
        free = np.flatnonzero(~locked)
        ref = reduced_pinocchio(chain, q, locked)
        a_ref = pin.aba(ref, ref.createData(), q[free], qd[free], tau[free])
        a = plant._accel(q, qd, tau)
        np.testing.assert_allclose(a[free], a_ref, atol=1e-10 * max(1.0, np.abs(a_ref).max()))
        assert np.all(a[locked] == 0.0)
        s = plant.step(tau)
        assert np.all(s.q[locked] == q[locked]) and np.all(s.qd[locked] == 0.0)
        assert np.all(s.tau_applied[locked] == 0.0) and np.all(s.qdd[locked] == 0.0)
        assert not s.diverged


def test_locking_a_moving_joint_is_an_impact_that_keeps_the_free_momenta():
    chain = make_mechanism("4R")
    plant = Plant(chain)
    q, qd = np.array([0.3, -0.5, 0.8, 0.2]), np.array([1.0, -2.0, 0.5, 1.5])
    plant.reset(q, qd)
    model = make_dynamics(chain, "numpy")
    M = model.mass_matrix(q)
    s = plant.set_joint_mode(1, "locked")
    assert s.qd[1] == 0.0 and s.joint_modes[1] == "locked"
    free = [0, 2, 3]
    np.testing.assert_allclose((M @ s.qd)[free], (M @ qd)[free], atol=1e-14)
    assert model.kinetic_energy(q, s.qd) < model.kinetic_energy(q, qd)
    # whatever the torque, it stays put
    for _ in range(50):
        s = plant.step([5.0, 50.0, -5.0, 1.0])
    assert s.q[1] == q[1] and s.qd[1] == 0.0 and s.tau_applied[1] == 0.0
    assert s.tau_commanded[1] == 50.0
    # repaired: it moves again
    plant.set_joint_mode(1, "healthy")
    assert plant.step([0.0, 1.0, 0.0, 0.0]).qd[1] != 0.0


def test_limp_joint_gets_zero_torque_and_the_others_follow_their_demand_exactly():
    """Limp joint 1 of a 4R arm under gravity: the controller's and the plant's torque for it
    are exactly 0, and (collocated linearisation, exact model) the healthy joints'
    accelerations are the commanded v to 1e-9 while the limp joint's is the predicted one."""
    chain = make_mechanism("4R", gravity=9.81)
    plant = Plant(chain, dt=DT)
    ctl = FaultTolerantController(ComputedTorqueController(chain, omega_n=20.0))
    q0 = np.array([0.4, 0.6, -0.3, 0.2])
    plant.reset(q0, [0.1, 0.3, -0.2, 0.0])
    plant.set_joint_mode(1, "limp")
    ctl.set_joint_mode(1, "limp")
    assert ctl.joint_modes == ("healthy", "limp", "healthy", "healthy")
    q_des = q0 + 0.05
    for k in range(200):
        s = plant.state
        out = ctl.compute(s.q, s.qd, q_des, np.zeros(4), np.zeros(4))
        assert out.tau[1] == 0.0 and out.tau_unsaturated[1] == 0.0
        np.testing.assert_allclose(plant._accel(s.q, s.qd, out.tau), out.v, atol=1e-9)
        np.testing.assert_allclose(out.error, q_des - s.q)
        s = plant.step(out.tau)
        assert s.tau_applied[1] == 0.0 and not s.diverged
    assert np.abs(s.q[[0, 2, 3]] - q_des[[0, 2, 3]]).max() < 0.01  # healthy joints converge
    assert abs(s.q[1] - q0[1]) > 0.05                              # the limp one swings
    # a limp joint still gets zero motor torque from the plant whatever is commanded
    assert plant.step([1.0, 1.0, 1.0, 1.0]).tau_applied[1] == 0.0


def test_controller_with_every_joint_healthy_is_the_plain_controller():
    chain = make_mechanism("4R", gravity=9.81)
    base = ComputedTorqueController(chain, omega_n=20.0)
    ctl = FaultTolerantController(base)
    args = (np.array([0.4, 0.6, -0.3, 0.2]), np.array([0.1, 0.3, -0.2, 0.0]), np.zeros(4), np.ones(4), np.ones(4))
    np.testing.assert_array_equal(ctl.compute(*args).tau, base.compute(*args).tau)
    ctl.set_joint_mode(2, "locked")
    locked = ctl.compute(*args)
    assert locked.tau[2] == 0.0 and locked.v[2] == 0.0 and not locked.saturated[2]
    ctl.set_failed_joints()
    np.testing.assert_array_equal(ctl.compute(*args).tau, base.compute(*args).tau)
    assert ctl.kp.tolist() == base.kp.tolist()


def test_closed_chain_with_a_locked_actuator():
    """The 6-DOF closed chain with actuator 2 locked: the loop still closes exactly, the locked
    joint stays put, the others move (5 DOF left)."""
    chain = make_mechanism("closed_6dof")
    plant = Plant(chain, dt=DT)
    q0 = chain.det_u_argmax
    plant.reset(q0, 0.2 * np.ones(chain.n))
    plant.set_joint_mode(2, "locked")
    for _ in range(200):
        s = plant.step(0.01 * np.ones(chain.n))
        assert not s.diverged, s.reason
        assert np.abs(plant.loop_residual()).max() < 1e-12
    assert s.q[2] == q0[2] and s.qd[2] == 0.0
    assert np.abs(s.q - q0).max() > 0.01


# ------------------------------------------------------------- bad requests
def test_bad_failure_requests_raise_with_a_clear_message():
    plant = Plant(make_mechanism("4R"))
    with pytest.raises(ParameterError, match=r"joint = 7 .*0 … 3 \(the chain has 4 actuated joints\)"):
        plant.set_joint_mode(7, "locked")
    with pytest.raises(ParameterError, match=r"joint = -1"):
        plant.set_joint_mode(-1, "locked")
    with pytest.raises(ParameterError, match=r"joint = True"):
        plant.set_joint_mode(True, "locked")
    with pytest.raises(ParameterError, match=r"joint_mode\[2\] = 'broken' .*'healthy', 'locked', 'limp' for joint 2"):
        plant.set_joint_mode(2, "broken")
    plant.set_joint_mode(2, "locked")
    with pytest.raises(ParameterError, match=r"joint 2 is already locked \(allowed now: 'healthy', 'limp'\)"):
        plant.set_joint_mode(2, "locked")
    with pytest.raises(ParameterError, match=r"joint 0 is already healthy"):
        plant.set_joint_mode(0, "healthy")
    assert plant.joint_modes == ("healthy", "healthy", "locked", "healthy")  # unchanged by the bad requests
    res = make_resolver("gradient_projection", make_mechanism("4R"), make_objective("manipulability"))
    with pytest.raises(ParameterError, match=r"locked_joints .*0 … 3"):
        res.set_failed_joints(locked=[4])
    with pytest.raises(ParameterError, match=r"limp_joints .*joint 1 is in both lists"):
        res.set_failed_joints(locked=[1], limp=[1])
    with pytest.raises(ParameterError, match=r"locked_joints .*mask of 4"):
        res.set_failed_joints(locked=np.array([True, False]))
    with pytest.raises(ParameterError, match="controller"):
        FaultTolerantController(object())
    modes = JointModes(3)
    with pytest.raises(ParameterError, match="joint"):
        modes.set(1.5, "limp")


# ---------------------------------------------------------------- experiment
def test_failure_experiment_table():
    """A small version of the study: the 3R arm, locked and limp in turn, a 6-link arm losing
    two joints; the table has every case with the errors before and after."""
    table = actuator_failure_experiment(arms=("3R",), duration=0.5, many_links=6, many_failures=(1, 4),
                                        limp_damping=(0.0,))
    assert set(table) == {"parameters", "3R", "uniform6"}
    rows = table["3R"]["cases"]
    assert [(r["joint"], r["mode"]) for r in rows] == [(j, m) for m in ("locked", "limp") for j in range(3)]
    assert all(r["damping"] == 0.0 for r in rows)
    for r in rows + [table["3R"]["healthy"]]:
        for w in ("before", "after", "after_settled"):
            assert set(r[w]) == {"max_m", "rms_m", "held_steps", "steps"}
    assert table["3R"]["healthy"]["after"]["max_m"] < 1e-3  # a fast run: 0.8 m in 0.5 s
    assert [c["mode"] for c in table["uniform6"]["cases"]] == ["locked", "limp"]
    assert [s["lost"] for s in table["uniform6"]["cases"][0]["stages"]] == [1, 2]
    run = simulate_with_failures(make_mechanism("3R"), trajectory_from_config({"kind": "lecture", "name": "B",
                                                                               "duration": 0.5}),
                                 [FailureEvent(0.25, 2, "locked")])
    assert run.ok and run.window(0.25)["steps"] == 250
