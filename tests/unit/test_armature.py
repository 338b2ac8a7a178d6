"""Rotor inertia (``mechanism.armature``): every backend against Pinocchio's and MuJoCo's own
armature, the mass matrix it adds, energy, the parameter's checks, and why the long arms
need it (issue 16: the 500-link arm on B over 1 s diverges without and finishes with it).

A joint's armature ``J`` (a motor's rotor inertia times its gear ratio squared) adds
``1/2 J qd_i²`` to the kinetic energy: ``M(q) + diag(J)``, ``tau_i += J qdd_i``
(Featherstone 2008, §9.6). Pinocchio (``Model.armature``) and MuJoCo (joint
``armature``) model it so; the references here are built independently of redlink's own
model builders.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from redlink.config import load_scenario
from redlink.dynamics import Plant, make_dynamics
from redlink.mechanisms import SerialChain, make_mechanism
from redlink.runner import run, summary
from redlink.scenario import build_mechanism
from redlink.validation import ParameterError
from test_dynamics import close, pinocchio_reference, random_chain, random_state

BACKENDS = ("numpy", "compiled", "pinocchio")


def with_armature(chain: SerialChain, seed: int) -> SerialChain:
    """The chain with a different rotor inertia at every joint, from 0.1 to 3 times the
    smallest link inertia about its joint (so both terms matter)."""
    rng = np.random.default_rng(seed)
    scale = float((chain.inertias + chain.masses * chain.com ** 2).min())
    return chain.replace(armature=scale * rng.uniform(0.1, 3.0, chain.n))


@pytest.mark.parametrize("n", [2, 3, 10, 100])
@pytest.mark.parametrize("gravity,tip", [(0.0, 0.0), (9.81, 0.7)])
@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_matches_pinocchio_with_armature(backend, n, gravity, tip):
    chain = with_armature(random_chain(n, gravity, tip, seed=3), seed=n)
    model = make_dynamics(chain, backend)
    pm, pd = pinocchio_reference(chain)
    pm.armature = np.array(chain.armature)
    for seed in range(3):
        q, qd, tau, qdd = random_state(n, seed)
        M_ref = pin.crba(pm, pd, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        close(model.mass_matrix(q), M_ref)
        close(model.bias_forces(q, qd), pin.nonLinearEffects(pm, pd, q, qd))
        close(model.inverse_dynamics(q, qd, qdd), pin.rnea(pm, pd, q, qd, qdd))
        qdd_ours = model.forward_dynamics(q, qd, tau)
        close(qdd_ours, pin.aba(pm, pd, q, qd, tau))
        close(M_ref @ qdd_ours + pin.nonLinearEffects(pm, pd, q, qd), tau)      # backward error
        close(model.kinetic_energy(q, qd), pin.computeKineticEnergy(pm, pd, q, qd))    # rotors' 1/2 J qd² in both


def mujoco_chain(chain: SerialChain):
    """The chain in MuJoCo: hinge joints about z with their ``armature``, one inertial per
    link, the tip mass as a body, gravity along -y."""
    import mujoco          # a test dependency (pyproject's "test" extra): missing is a failure, not a skip
    num = lambda x: repr(float(x))  # noqa: E731
    xml = [f'<mujoco><option gravity="0 {num(-chain.gravity)} 0"/><worldbody>']
    for i in range(chain.n):
        pos = f"{num(chain.base[0])} {num(chain.base[1])} 0" if i == 0 else f"{num(chain.lengths[i - 1])} 0 0"
        izz = float(chain.inertias[i])
        xml.append(f'<body pos="{pos}"><joint type="hinge" axis="0 0 1" armature="{num(chain.armature[i])}"/>'
                   f'<inertial pos="{num(chain.com[i])} 0 0" mass="{num(chain.masses[i])}" '
                   f'diaginertia="{num(izz / 2)} {num(izz / 2)} {num(izz)}"/>')
    xml.append(f'<body pos="{num(chain.lengths[-1])} 0 0"><inertial pos="0 0 0" mass="{num(chain.tip_mass)}" '
               f'diaginertia="0 0 0"/></body>' if chain.tip_mass > 0 else "")
    xml.append("</body>" * chain.n + "</worldbody></mujoco>")
    return mujoco, mujoco.MjModel.from_xml_string("".join(xml))


@pytest.mark.parametrize("n", [3, 20])
def test_the_compiled_backend_matches_mujoco_with_armature(n):
    chain = with_armature(random_chain(n, 9.81, 0.7, seed=11), seed=2 * n)
    mujoco, m = mujoco_chain(chain)
    d = mujoco.MjData(m)
    model = make_dynamics(chain, "compiled")
    for seed in range(3):
        q, qd, tau, _ = random_state(n, 40 + seed)
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, qd, tau
        mujoco.mj_forward(m, d)
        M = np.zeros((n, n))
        mujoco.mj_fullM(m, d, M)
        close(model.mass_matrix(q), M, rel=1e-8)
        close(model.bias_forces(q, qd), d.qfrc_bias, rel=1e-8)
        close(model.forward_dynamics(q, qd, tau), d.qacc, rel=1e-8)


def test_armature_adds_exactly_to_the_diagonal_and_nothing_else():
    chain = random_chain(30, 9.81, 0.7, seed=5)
    heavy = with_armature(chain, seed=1)
    q, qd, tau, qdd = random_state(30, 8)
    for backend in ("numpy", "compiled"):
        bare, motors = make_dynamics(chain, backend), make_dynamics(heavy, backend)
        close(motors.mass_matrix(q), bare.mass_matrix(q) + np.diag(heavy.armature), rel=1e-13)
        close(motors.bias_forces(q, qd), bare.bias_forces(q, qd), rel=1e-13)
        close(motors.inverse_dynamics(q, qd, qdd), bare.inverse_dynamics(q, qd, qdd) + heavy.armature * qdd,
              rel=1e-13)
    # Zero armature is the chain without: the same numbers to the last bit.
    zero = chain.replace(armature=0.0)
    for backend in ("numpy", "compiled"):
        a, b = make_dynamics(chain, backend), make_dynamics(zero, backend)
        assert np.array_equal(a.forward_dynamics(q, qd, tau), b.forward_dynamics(q, qd, tau))
        assert np.array_equal(a.rk4_step(q, qd, tau, 1e-3)[1], b.rk4_step(q, qd, tau, 1e-3)[1])


def test_energy_with_armature_is_conserved_without_torque():
    """Zero torque, no gravity: the bodies' and the rotors' energy together stays (RK4 at
    0.1 ms over 0.5 s), and the rotors' share is not small."""
    bodies = random_chain(8, 0.0, 0.5, seed=9)
    chain = bodies.replace(armature=20.0 * with_armature(bodies, seed=4).armature)
    plant = Plant(chain, dt=1e-4, backend="compiled")
    q0, qd0, _, _ = random_state(8, 3)
    plant.reset(q0, qd0)
    model = make_dynamics(chain, "numpy")
    e0 = model.total_energy(q0, qd0)
    rotors = 0.5 * float(chain.armature @ qd0 ** 2)
    assert rotors > 0.1 * e0, (rotors, e0)
    for _ in range(5000):
        state = plant.step(np.zeros(8))
    assert abs(model.total_energy(state.q, state.qd) - e0) < 1e-7 * e0


def test_the_parameter_is_checked_and_broadcast():
    base = {"mechanism.preset": "uniform", "mechanism.n": 4}
    arm = build_mechanism(load_scenario("lecture_4r_B", dict(base, **{"mechanism.armature": [2e-6]})))
    assert arm.armature.tolist() == [2e-6] * 4
    arm = build_mechanism(load_scenario("lecture_4r_B", dict(base, **{"mechanism.armature": [1e-6, 0, 0, 3e-6]})))
    assert arm.armature.tolist() == [1e-6, 0.0, 0.0, 3e-6]
    assert build_mechanism(load_scenario("lecture_4r_B", base)).armature.tolist() == [0.0] * 4
    for value, allowed in (([1e-6, 2e-6], "4"), ([-1e-6], ">= 0"), ([math.nan], "numbers")):
        with pytest.raises(ParameterError) as err:
            build_mechanism(load_scenario("lecture_4r_B", dict(base, **{"mechanism.armature": value})))
        assert err.value.name.startswith("mechanism.armature") and allowed in str(err.value), str(err.value)
    with pytest.raises(ParameterError) as err:
        build_mechanism(load_scenario("lecture_4r_B", {"mechanism.preset": "five_bar", "mechanism.armature": [1e-6]}))
    assert err.value.name == "mechanism.armature" and "serial arms only" in str(err.value), str(err.value)
    assert make_mechanism("4R", armature=1e-5).describe()["armature"] == [1e-5] * 4


# ------------------------------------------- the long arm (issue 16, part 1)
def _uniform500(armature: list) -> dict:
    return load_scenario("lecture_4r_B", {
        "mechanism.preset": "uniform", "mechanism.n": 500, "mechanism.reach": 0.5, "mechanism.armature": armature,
        "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 1.0, "trajectory.hold": 0.0,
        "resolver.method": "gradient_projection", "resolver.objective": "manipulability", "resolver.gain": 5.0,
        "controller.omega_n": 30.0})


def test_the_500_link_arm_needs_its_rotors_on_b_over_1s():
    """Without rotor inertia the 1 g links' fastest modes pass what a 1 kHz loop can hold
    (ω·dt beyond π) and the run diverges within 0.3 s; with J = 1e-7 kg·m² per joint (a
    micro motor's 1e-9 kg·m² rotor behind a 10:1 gear) the same run finishes within 0.5 mm
    of the path (measured 0.28 mm)."""
    bare = run(_uniform500([]))
    assert not bare.ok and bare.steps * 1e-3 < 0.3, (bare.ok, bare.steps, bare.reason)
    motors = run(_uniform500([1e-7]))
    s = summary(motors)
    assert motors.ok and s["steps"] == 1000, motors.reason
    assert s["tracking_error_max_m"] < 5e-4, s
