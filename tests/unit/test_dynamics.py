"""Planar-chain dynamics: numpy reference vs an independent Pinocchio model, the report's
two-link closed form, energy, and the Plant."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from redlink.dynamics import (DynamicsModel, Plant, TwoLinkDynamics, bias_forces, coriolis_forces,
                              forward_dynamics, gravity_forces, integrate_reference, inverse_dynamics,
                              kinetic_energy, make_dynamics, mass_matrix, mechanical_ode, potential_energy,
                              report_absolute_matrix, report_adjugate, report_bias_forces, report_chain,
                              report_delta_inverse, report_determinant, report_mass_matrix, rk4_step,
                              total_energy)
from redlink.mechanisms import SerialChain, make_mechanism
from redlink.validation import ParameterError, UnknownNameError

NS = [2, 3, 5, 10, 20, 50, 100]
CONFIGS = [(0.0, 0.0), (9.81, 0.0), (0.0, 0.7), (9.81, 0.7)]  # (gravity, tip mass per unit link mass)


def random_chain(n: int, gravity: float, tip: float, seed: int = 0) -> SerialChain:
    """A chain with every parameter different, physical sizes ~ 1 m reach, ~ 1 kg."""
    rng = np.random.default_rng(seed + 1000 * n)
    lengths = rng.uniform(0.5, 1.5, n) / n
    masses = rng.uniform(0.5, 1.5, n) / n
    com = lengths * rng.uniform(0.2, 0.8, n)
    gyration = lengths * rng.uniform(0.1, 0.4, n)
    return SerialChain(lengths=lengths, masses=masses, com=com, gyration=gyration, tip_mass=tip / n,
                       gravity=gravity, base=rng.uniform(-1, 1, 2), name=f"random{n}")


def pinocchio_reference(chain: SerialChain):
    """Independent Pinocchio model: RZ joints along x; the tip mass added to the last link's
    inertia (our backend instead appends it as a separate body)."""
    model = pin.Model()
    parent = 0
    placement = pin.SE3(np.eye(3), np.array([chain.base[0], chain.base[1], 0.0]))
    for i in range(chain.n):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"j{i}")
        izz = chain.inertias[i]
        body = pin.Inertia(chain.masses[i], np.array([chain.com[i], 0.0, 0.0]), np.diag([1e-3, izz, izz]))
        if i == chain.n - 1:
            body = body + pin.Inertia(chain.tip_mass, np.array([chain.lengths[i], 0.0, 0.0]), np.zeros((3, 3)))
        model.appendBodyToJoint(jid, body, pin.SE3.Identity())
        placement = pin.SE3(np.eye(3), np.array([chain.lengths[i], 0.0, 0.0]))
        parent = jid
    model.gravity = pin.Motion(np.array([0.0, -chain.gravity, 0.0]), np.zeros(3))
    return model, model.createData()


def random_state(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-math.pi, math.pi, n), rng.uniform(-2.0, 2.0, n), rng.uniform(-1.0, 1.0, n),
            rng.uniform(-3.0, 3.0, n))


def close(a, b, rel=1e-9):
    """|a - b| <= rel * max(1, |b|_inf), elementwise over arrays of the same shape."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(a - b)))
    assert err <= rel * scale, f"max error {err:.3e} > {rel:g} × scale {scale:.3e}"


# ------------------------------------------------------------ vs Pinocchio
@pytest.mark.parametrize("n", NS)
@pytest.mark.parametrize("gravity,tip", CONFIGS)
def test_numpy_model_matches_pinocchio(n, gravity, tip):
    chain = random_chain(n, gravity, tip)
    model = DynamicsModel(chain)
    pm, pd = pinocchio_reference(chain)
    for seed in range(3):
        q, qd, tau, qdd = random_state(n, seed)
        M_ref = pin.crba(pm, pd, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        M = model.mass_matrix(q)
        close(M, M_ref)
        close(model.bias_forces(q, qd), pin.nonLinearEffects(pm, pd, q, qd))
        close(model.gravity_forces(q), pin.computeGeneralizedGravity(pm, pd, q))
        close(model.inverse_dynamics(q, qd, qdd), pin.rnea(pm, pd, q, qd, qdd))
        qdd_ref = pin.aba(pm, pd, q, qd, tau)
        qdd_ours = model.forward_dynamics(q, qd, tau)
        close(qdd_ours, qdd_ref)
        # Backward error as well (independent of the conditioning of M).
        close(M_ref @ qdd_ours + pin.nonLinearEffects(pm, pd, q, qd), tau)
        close(model.kinetic_energy(q, qd), pin.computeKineticEnergy(pm, pd, q, qd))
        close(model.potential_energy(q), pin.computePotentialEnergy(pm, pd, q))


@pytest.mark.parametrize("n", [2, 3, 10, 100])
@pytest.mark.parametrize("gravity,tip", [(0.0, 0.0), (9.81, 0.7)])
def test_backends_agree(n, gravity, tip):
    chain = random_chain(n, gravity, tip, seed=7)
    ref = make_dynamics(chain, "numpy")
    others = [make_dynamics(chain, "pinocchio"), make_dynamics(chain, "compiled")]
    others += [make_dynamics(chain, "two_link")] if n == 2 else []
    q, qd, tau, qdd = random_state(n, 11)
    for m in others:
        close(m.mass_matrix(q), ref.mass_matrix(q))
        close(m.bias_forces(q, qd), ref.bias_forces(q, qd))
        close(m.coriolis_forces(q, qd), ref.coriolis_forces(q, qd))
        close(m.gravity_forces(q), ref.gravity_forces(q))
        close(m.forward_dynamics(q, qd, tau), ref.forward_dynamics(q, qd, tau))
        close(m.inverse_dynamics(q, qd, qdd), ref.inverse_dynamics(q, qd, qdd))
        close(m.total_energy(q, qd), ref.total_energy(q, qd))
        # Fused RK4 of each backend = textbook RK4 on the reference accelerations, with a
        # torque giving moderate accelerations (random torques on 1 cm links do not).
        tau_rk = ref.inverse_dynamics(q, 0.1 * qd, 0.1 * qdd)
        qa, va = m.rk4_step(q, 0.1 * qd, tau_rk, 1e-3)
        qb, vb = rk4_step(lambda x, v: ref.forward_dynamics(x, v, tau_rk), q, 0.1 * qd, 1e-3)
        close(qa, qb, 1e-12)
        close(va, vb, 1e-11)


def test_auto_backend_choice():
    # numba is a core dependency: "auto" is the compiled backend (the fallback without numba
    # is tested in test_compiled_dynamics.py).
    assert make_dynamics(report_chain(0.5), "auto").backend == "compiled"
    assert make_dynamics(make_mechanism("4R"), "auto").backend == "compiled"
    assert make_dynamics(make_mechanism("4R"), "numpy").backend == "numpy"
    assert make_dynamics(make_mechanism("4R"), "pinocchio").backend == "pinocchio"


def test_module_functions_use_the_reference():
    chain = random_chain(4, 9.81, 0.5)
    model = DynamicsModel(chain)
    q, qd, tau, qdd = random_state(4, 3)
    np.testing.assert_array_equal(mass_matrix(chain, q), model.mass_matrix(q))
    np.testing.assert_array_equal(bias_forces(chain, q, qd), model.bias_forces(q, qd))
    np.testing.assert_allclose(bias_forces(chain, q, qd), coriolis_forces(chain, q, qd) + gravity_forces(chain, q),
                               rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(forward_dynamics(chain, q, qd, tau), model.forward_dynamics(q, qd, tau))
    np.testing.assert_array_equal(inverse_dynamics(chain, q, qd, qdd), model.inverse_dynamics(q, qd, qdd))
    assert total_energy(chain, q, qd) == pytest.approx(kinetic_energy(chain, q, qd) + potential_energy(chain, q))
    np.testing.assert_allclose(gravity_forces(chain, q), bias_forces(chain, q, np.zeros(4)), atol=1e-14)


# ------------------------------------------------------- structural checks
@pytest.mark.parametrize("n", [2, 5, 20, 100])
def test_mass_matrix_spd_and_round_trips(n):
    chain = random_chain(n, 9.81, 0.7, seed=3)
    model = DynamicsModel(chain)
    for seed in range(3):
        q, qd, tau, qdd = random_state(n, seed + 20)
        M = model.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0
        np.linalg.cholesky(M)
        # Kinetic energy is the quadratic form of M.
        assert model.kinetic_energy(q, qd) == pytest.approx(0.5 * qd @ M @ qd, rel=1e-12)
        # inverse(forward(tau)) = tau and forward(inverse(qdd)) = qdd
        close(model.inverse_dynamics(q, qd, model.forward_dynamics(q, qd, tau)), tau, 1e-9)
        close(model.forward_dynamics(q, qd, model.inverse_dynamics(q, qd, qdd)), qdd, 1e-9)
        # h = M qdd + h - M qdd: inverse dynamics at zero acceleration is h.
        close(model.inverse_dynamics(q, qd, np.zeros(n)), model.bias_forces(q, qd), 1e-12)


def test_gravity_is_the_gradient_of_the_potential():
    chain = random_chain(6, 9.81, 0.5, seed=5)
    model = DynamicsModel(chain)
    q = random_state(6, 1)[0]
    h = 1e-6
    grad = np.array([(model.potential_energy(q + h * e) - model.potential_energy(q - h * e)) / (2 * h)
                     for e in np.eye(6)])
    np.testing.assert_allclose(model.gravity_forces(q), grad, rtol=1e-7, atol=1e-8)


def test_coriolis_from_christoffel_symbols():
    """h - g = (dM/dt) qd - 1/2 d(qd^T M qd)/dq, with the derivatives of M by finite differences."""
    n = 4
    chain = random_chain(n, 0.0, 0.5, seed=9)
    model = DynamicsModel(chain)
    q, qd, _, _ = random_state(n, 2)
    h = 1e-6
    dM = [(model.mass_matrix(q + h * e) - model.mass_matrix(q - h * e)) / (2 * h) for e in np.eye(n)]
    Mdot = sum(dM[j] * qd[j] for j in range(n))
    c = Mdot @ qd - 0.5 * np.array([qd @ dM[k] @ qd for k in range(n)])
    np.testing.assert_allclose(model.coriolis_forces(q, qd), c, rtol=1e-6, atol=1e-8)


# ------------------------------------------------------------------ energy
def _energy_drift(model, q0, qd0, steps, dt):
    E0 = model.total_energy(q0, qd0)
    q, qd = q0, qd0
    zero = np.zeros(model.n)
    worst = 0.0
    for _ in range(steps):
        q, qd = model.rk4_step(q, qd, zero, dt)
        worst = max(worst, abs(model.total_energy(q, qd) - E0))
    return worst


def _energy_scale(model, qd0):
    """|E| can be near zero, so drift is relative to K0 + m_total g reach (the energy swing)."""
    chain = model.chain
    return model.kinetic_energy(np.zeros(chain.n), qd0) + model.total_mass * chain.gravity * chain.reach + 1e-12


def metre_chain(n: int, seed: int = 4) -> SerialChain:
    """Links about 1 m and 1 kg each, gravity and a tip mass (time scale ~ 0.3 s)."""
    rng = np.random.default_rng(seed + 1000 * n)
    lengths, masses = rng.uniform(0.5, 1.5, n), rng.uniform(0.5, 1.5, n)
    return SerialChain(lengths=lengths, masses=masses, com=lengths * rng.uniform(0.2, 0.8, n),
                       gyration=lengths * rng.uniform(0.1, 0.4, n), tip_mass=0.7, gravity=9.81)


@pytest.mark.parametrize("backend,n,bound", [("two_link", 2, 5e-9), ("numpy", 3, 5e-9), ("pinocchio", 10, 5e-5),
                                             ("compiled", 10, 5e-5)])
def test_energy_conserved_rk4(backend, n, bound):
    """Zero torque, gravity, tip mass, 2 s from a random state: RK4 at dt = 1 ms keeps the
    relative energy drift below ``bound`` (measured 5e-10, 7e-10, 6e-6: the falling 10-link
    chain whips its distal links), and the drift is truncation error: halving dt divides
    it by about 2^4."""
    model = make_dynamics(metre_chain(n), backend)
    rng = np.random.default_rng(5)
    q0, qd0 = rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n)
    coarse = _energy_drift(model, q0, qd0, steps=2000, dt=1e-3)
    fine = _energy_drift(model, q0, qd0, steps=4000, dt=5e-4)
    assert coarse / _energy_scale(model, qd0) < bound
    assert 8.0 < coarse / fine < 32.0


def test_energy_conserved_solve_ivp():
    """DOP853 at rtol = 1e-11: relative energy drift over 3 s below 1e-8."""
    n = 5
    model = make_dynamics(metre_chain(n), "pinocchio")
    rng = np.random.default_rng(8)
    q0, qd0 = rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n)
    zero = np.zeros(n)
    sol = integrate_reference(mechanical_ode(lambda q, qd: model.forward_dynamics(q, qd, zero)), (0.0, 3.0),
                              np.concatenate((q0, qd0)), rtol=1e-11, atol=1e-12, t_eval=np.linspace(0, 3, 31))
    E = [model.total_energy(x[:n], x[n:]) for x in sol.y.T]
    assert max(abs(e - E[0]) for e in E) / _energy_scale(model, qd0) < 1e-8


def test_work_of_constant_torque_and_damping_loss():
    """E(T) - E(0) = tau . (q(T) - q(0)) for a constant torque; damping only removes energy."""
    chain = metre_chain(3, seed=12)
    plant = Plant(chain, dt=1e-3, backend="numpy")
    rng = np.random.default_rng(4)
    q0, qd0 = rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)
    tau = np.array([2.0, -1.0, 0.5])
    plant.reset(q0, 0.3 * qd0)
    E0 = plant.model.total_energy(q0, 0.3 * qd0)
    for _ in range(500):
        s = plant.step(tau)
    work = tau @ (s.q - q0)
    assert plant.model.total_energy(s.q, s.qd) - E0 == pytest.approx(work, abs=1e-9 * _energy_scale(plant.model, qd0))

    damped = Plant(chain, dt=1e-3, damping=[0.05, 0.02, 0.01])
    damped.reset(q0, qd0)
    energies = [damped.model.total_energy(q0, qd0)]
    for _ in range(300):
        s = damped.step(np.zeros(3))
        energies.append(damped.model.total_energy(s.q, s.qd))
    assert np.all(np.diff(energies) < 1e-12)
    assert energies[-1] < energies[0] - 1e-3


# ------------------------------------------------- the report's closed form
@pytest.mark.parametrize("mu", [0.0, 0.5, 2.0])
@pytest.mark.parametrize("gravity", [0.0, 9.81])
def test_two_link_closed_form_equals_general_model(mu, gravity):
    chain = report_chain(mu, gravity)
    closed, general = TwoLinkDynamics(chain), DynamicsModel(chain)
    for seed in range(5):
        q, qd, tau, qdd = random_state(2, 100 + seed)
        close(closed.mass_matrix(q), general.mass_matrix(q), 1e-13)
        close(closed.bias_forces(q, qd), general.bias_forces(q, qd), 1e-13)
        close(closed.forward_dynamics(q, qd, tau), general.forward_dynamics(q, qd, tau), 1e-12)
        close(closed.inverse_dynamics(q, qd, qdd), general.inverse_dynamics(q, qd, qdd), 1e-13)
        close(closed.total_energy(q, qd), general.total_energy(q, qd), 1e-13)
        assert closed.determinant(q) == pytest.approx(np.linalg.det(general.mass_matrix(q)), rel=1e-12)


def test_two_link_general_parameters():
    chain = SerialChain(lengths=[0.7, 0.4], masses=[2.0, 0.6], com=[0.3, 0.25], inertias=[0.09, 0.01],
                        tip_mass=0.3, gravity=9.81)
    closed, general = TwoLinkDynamics(chain), DynamicsModel(chain)
    for seed in range(5):
        q, qd, tau, _ = random_state(2, seed)
        close(closed.forward_dynamics(q, qd, tau), general.forward_dynamics(q, qd, tau), 1e-12)
        close(closed.bias_forces(q, qd), general.bias_forces(q, qd), 1e-13)


@pytest.mark.parametrize("mu", [0.0, 0.5, 1.0, 3.0])
def test_report_formulas(mu):
    """The brief's M, h and Delta; the report's A = T^T D, adj(A), and the delta-inverse form."""
    model = DynamicsModel(report_chain(mu))
    T = np.tril(np.ones((2, 2)))
    for seed in range(5):
        q, qd, tau, _ = random_state(2, 40 + seed)
        th1d, th2d = qd
        th2 = q[1]
        M = model.mass_matrix(q)
        c2 = math.cos(th2)
        np.testing.assert_allclose(M, [[5 / 3 + 2 * mu + (1 + 2 * mu) * c2, 1 / 3 + mu + (0.5 + mu) * c2],
                                       [1 / 3 + mu + (0.5 + mu) * c2, 1 / 3 + mu]], rtol=1e-13)
        np.testing.assert_allclose(report_mass_matrix(mu, th2), M, rtol=1e-13)
        s = (0.5 + mu) * math.sin(th2)
        h = [-s * (2 * th1d * th2d + th2d ** 2), s * th1d ** 2]
        np.testing.assert_allclose(model.bias_forces(q, qd), h, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(report_bias_forces(mu, q, qd), h, rtol=1e-13, atol=1e-15)
        delta = 7 / 36 + 2 * mu / 3 + (mu + 0.5) ** 2 * math.sin(th2) ** 2
        assert report_determinant(mu, th2) == pytest.approx(delta, rel=1e-14)
        assert np.linalg.det(M) == pytest.approx(delta, rel=1e-12)
        A = report_absolute_matrix(mu, th2)
        np.testing.assert_allclose(A, T.T @ model.absolute_mass_matrix(q), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(A @ T, M, rtol=1e-13)  # M = [[I11 + I12, I12], [I21 + I22, I22]]
        np.testing.assert_allclose(report_adjugate(mu, th2) @ A, delta * np.eye(2), atol=1e-13)
        # Corrected delta-inverse gives the absolute accelerations omega_dot = T qdd.
        qdd = model.forward_dynamics(q, qd, tau)
        np.testing.assert_allclose(report_delta_inverse(mu, q, qd, tau), T @ qdd, rtol=1e-11, atol=1e-12)


def test_report_slips_are_slips():
    """Three of the report's printed lines (documented in two_link.py) disagree with the
    derivation at a generic state; the corrected ones agree (test_report_formulas)."""
    mu = 0.5
    model = DynamicsModel(report_chain(mu))
    q, qd, tau = np.array([0.3, 0.9]), np.array([0.7, -1.1]), np.array([0.4, -0.2])
    T = np.tril(np.ones((2, 2)))
    w1, w2 = qd[0], qd[0] + qd[1]
    s = (mu + 0.5) * math.sin(q[1])
    # (3) Coriolis vector outside adj(A) in the delta-inverse form:
    printed = (report_adjugate(mu, q[1]) @ tau - s * np.array([w1 ** 2 - w2 ** 2, w1 ** 2])) / report_determinant(mu, q[1])
    assert np.max(np.abs(printed - T @ model.forward_dynamics(q, qd, tau))) > 1e-2
    # (5) numeric I22 = 1/4 + 1/2 + mu instead of 1/3 + mu:
    assert 0.25 + 0.5 + mu != pytest.approx(model.mass_matrix(q)[1, 1])
    assert 0.25 + 1 / 12 + mu == pytest.approx(model.mass_matrix(q)[1, 1])
    # (6) T1 Coriolis term (1/2 + mu) sin th2 (-th2d + 2 th1d) instead of h1:
    assert s * (-qd[1] + 2 * qd[0]) != pytest.approx(model.bias_forces(q, qd)[0], abs=1e-3)


# --------------------------------------------------------------- bad input
def test_bad_inputs_name_the_parameter():
    chain = report_chain(0.5)
    model = DynamicsModel(chain)
    with pytest.raises(ParameterError, match="q"):
        model.mass_matrix([0.1, 0.2, 0.3])
    with pytest.raises(ParameterError, match="tau"):
        model.forward_dynamics([0.0, 0.0], [0.0, 0.0], [1.0])
    with pytest.raises(ParameterError, match="qdd"):
        inverse_dynamics(chain, [0.0, 0.0], [0.0, 0.0], np.zeros((2, 2)))
    with pytest.raises(ParameterError, match="chain"):
        DynamicsModel("two_link")
    with pytest.raises(UnknownNameError, match="dynamics.backend"):
        make_dynamics(chain, "bullet")
    with pytest.raises(ParameterError, match="chain.n"):
        TwoLinkDynamics(make_mechanism("3R"))
    singular = SerialChain(lengths=[1.0, 1.0], masses=[1.0, 0.0], inertias=[0.1, 0.0], tip_mass=1.0)
    with pytest.raises(ParameterError, match=r"chain.inertias\[1\]"):
        DynamicsModel(singular)


# ------------------------------------------------------------------- plant
def test_plant_matches_generic_integration_and_substeps():
    chain = random_chain(3, 9.81, 0.5, seed=2)
    q0, qd0, _, _ = random_state(3, 6)
    tau = np.array([0.1, -0.05, 0.02])
    ref = DynamicsModel(chain)
    fast = Plant(chain, dt=1e-3)                       # fused compiled RK4
    fine = Plant(chain, dt=1e-2, substeps=10, backend="numpy")
    assert fast.model.backend == "compiled"
    fast.reset(q0, qd0)
    fine.reset(q0, qd0)
    q, qd = q0, qd0
    for _ in range(10):
        q, qd = rk4_step(lambda x, v: ref.forward_dynamics(x, v, tau), q, qd, 1e-3)
        s = fast.step(tau)
    f = fine.step(tau)
    for state in (s, f):
        close(state.q, q, 1e-12)
        close(state.qd, qd, 1e-12)
        assert state.t == pytest.approx(0.01, abs=1e-15)
    close(s.qdd, ref.forward_dynamics(s.q, s.qd, tau), 1e-12)
    assert s.steps == 10 and f.steps == 1
    assert fast.step(tau, dt=0.002).t == pytest.approx(0.012)
    with pytest.raises(ValueError):
        s.q[0] = 1.0  # snapshots are read-only


def test_plant_semi_implicit_euler_and_damping_paths():
    chain = report_chain(0.5, 9.81)
    p = Plant(chain, integrator="semi_implicit_euler", dt=1e-3, damping=0.1)
    p.reset([0.2, 0.1], [0.0, 0.0])
    s = p.step([0.0, 0.0])
    ref = DynamicsModel(chain)
    qdd = ref.forward_dynamics([0.2, 0.1], [0.0, 0.0], [0.0, 0.0])
    close(s.qd, 1e-3 * qdd, 1e-14)
    close(s.q, [0.2, 0.1] + 1e-3 * s.qd, 1e-14)
    close(s.qdd, ref.forward_dynamics(s.q, s.qd, -0.1 * s.qd), 1e-12)


def test_plant_saturation():
    chain = report_chain(0.5).replace(tau_max=[1.0, 0.5])
    p = Plant(chain)
    s = p.step([5.0, -0.1])
    np.testing.assert_array_equal(s.tau_applied, [1.0, -0.1])
    np.testing.assert_array_equal(s.tau_commanded, [5.0, -0.1])
    np.testing.assert_array_equal(s.saturated, [True, False])
    s = p.step([-3.0, -3.0])
    np.testing.assert_array_equal(s.tau_applied, [-1.0, -0.5])
    assert s.saturated.all()


@pytest.mark.parametrize("backend", ["two_link", "numpy", "pinocchio", "compiled"])
def test_plant_divergence_flag(backend):
    # Non-finite: an enormous (but finite) torque overflows the state.
    p = Plant(report_chain(0.5), dt=1e-3, backend=backend)
    p.reset([0.1, 0.2])
    good = p.step([1.0, 0.0])
    s = p.step([1e300, -1e300])
    assert s.diverged and p.diverged
    assert "t = " in s.reason
    np.testing.assert_array_equal(s.q, good.q)
    assert np.isfinite(s.q).all() and np.isfinite(s.qd).all() and np.isfinite(s.qdd).all()
    again = p.step([0.0, 0.0])
    assert again.t == good.t and again.diverged
    assert not p.reset([0.0, 0.0]).diverged

    # Far above qd_max: 100 x qd_max is the divergence threshold.
    p = Plant(report_chain(0.5).replace(qd_max=[0.05, 0.05]), dt=1e-3, backend=backend)
    for _ in range(200):
        s = p.step([50.0, 0.0])
        if s.diverged:
            break
    assert s.diverged and "qd_max" in s.reason
    assert np.all(np.abs(s.qd) <= 5.0)


def test_plant_bad_inputs():
    chain = report_chain(0.5)
    p = Plant(chain)
    with pytest.raises(ParameterError, match="tau"):
        p.step([np.nan, 0.0])
    with pytest.raises(ParameterError, match="tau"):
        p.step([1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="tau"):
        p.step(["a", 0.0])
    with pytest.raises(ParameterError, match="dt"):
        p.step([0.0, 0.0], dt=-1.0)
    with pytest.raises(ParameterError, match="q0"):
        p.reset([np.inf, 0.0])
    with pytest.raises(UnknownNameError, match="integrator"):
        Plant(chain, integrator="euler_forward")
    with pytest.raises(ParameterError, match="plant.dt"):
        Plant(chain, dt=0.0)
    with pytest.raises(ParameterError, match="plant.substeps"):
        Plant(chain, substeps=0)
    with pytest.raises(ParameterError, match="plant.damping"):
        Plant(chain, damping=-1.0)


@pytest.mark.parametrize("n, gravity, damping", [(2, 9.81, 0.0), (5, 9.81, 0.2), (20, 0.0, 0.0)])
def test_brake_torque_stops_the_arm_and_holds_it(n, gravity, damping):
    """The controlled stop of a real-time simulator without commands (sim.command_hold).
    At the state it is computed for, the brake torque gives exactly qdd = -qd/T (the
    plant's own inverse dynamics). Held over each period (a zero-order hold, as every
    command) from a moving state, it takes the energy out: the speed falls to about
    exp(-1) of its start in one T, the arm is at rest after 20 T and then holds its pose
    against gravity."""
    chain = random_chain(n, gravity, 0.3)
    T, dt = 0.05, 1e-3
    p = Plant(chain, dt=dt, damping=damping)
    rng = np.random.default_rng(n)
    q0, qd0 = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)
    p.reset(q0, qd0)
    qdd = p.model.forward_dynamics(q0, qd0, p.brake_torque(T))
    close(qdd, -qd0 / T, 1e-9)          # the damping (the plant's friction) acts on top
    steps = int(round(T / dt))
    for _ in range(steps):
        s = p.step(p.brake_torque(T))
    ratio = np.linalg.norm(s.qd) / np.linalg.norm(qd0)
    # exp(-1) to first order in dt/T; faster with the plant's damping on top.
    assert ratio < math.exp(-1.0) + 0.02 and (damping > 0 or abs(ratio - math.exp(-1.0)) < 0.02), ratio
    for _ in range(20 * steps):          # 20 time constants more: at rest, and held there
        s = p.step(p.brake_torque(T))
    assert np.abs(s.qd).max() < 1e-7
    q_rest = s.q.copy()
    for _ in range(500):
        s = p.step(p.brake_torque(T))
    np.testing.assert_allclose(s.q, q_rest, atol=1e-9)
    with pytest.raises(ParameterError, match="brake_time"):
        p.brake_torque(0.0)

