"""The compiled (numba) backend: ABA / RNEA / CRBA against the numpy reference and an
independent Pinocchio model, its fused RK4 against the Python RK4, the Plant paths that use
it (and those that fall back), and the default-backend choice with and without numba.

numba is a core dependency (pyproject.toml), so these tests require it; the fallback when
it is missing is exercised in a subprocess in which ``import numba`` fails."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pinocchio as pin
import pytest

from redlink.dynamics import (CompiledDynamics, DynamicsModel, Plant, compiled_available, make_dynamics,
                              resolve_backend, rk4_step)
from redlink.dynamics.compiled import chain_parameters
from redlink.mechanisms import SerialChain, make_mechanism
from test_dynamics import close, pinocchio_reference, random_state
from test_dynamics import random_chain as _random_chain  # pytest puts tests/unit on sys.path (no __init__.py)

NS = [2, 3, 5, 10, 20, 50, 100]
CONFIGS = [(0.0, 0.0), (9.81, 0.0), (0.0, 0.7), (9.81, 0.7)]  # (gravity m/s², tip mass per unit link mass)


def random_chain(n: int, gravity: float, tip: float, seed: int = 0) -> SerialChain:
    """test_dynamics' random chain with other seeds (every parameter different)."""
    return _random_chain(n, gravity, tip, seed + 17)


# ------------------------------------------------------ vs reference and Pinocchio
@pytest.mark.parametrize("n", NS)
@pytest.mark.parametrize("gravity,tip", CONFIGS)
def test_forward_dynamics_matches_reference_and_pinocchio(n, gravity, tip):
    chain = random_chain(n, gravity, tip)
    model, ref = CompiledDynamics(chain), DynamicsModel(chain)
    pm, pd = pinocchio_reference(chain)
    for seed in range(4):
        q, qd, tau, _ = random_state(n, seed)
        qdd = model.forward_dynamics(q, qd, tau)
        close(qdd, pin.aba(pm, pd, q, qd, tau))
        close(qdd, ref.forward_dynamics(q, qd, tau))
        # Backward error too (independent of the conditioning of M).
        M_ref = pin.crba(pm, pd, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        close(M_ref @ qdd + pin.nonLinearEffects(pm, pd, q, qd), tau)


@pytest.mark.parametrize("n", NS)
@pytest.mark.parametrize("gravity,tip", [(0.0, 0.0), (9.81, 0.7)])
def test_rnea_and_crba_match_pinocchio(n, gravity, tip):
    chain = random_chain(n, gravity, tip, seed=3)
    model, ref = CompiledDynamics(chain), DynamicsModel(chain)
    pm, pd = pinocchio_reference(chain)
    for seed in range(3):
        q, qd, _, qdd = random_state(n, 10 + seed)
        M_ref = pin.crba(pm, pd, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        M = model.mass_matrix(q)
        close(M, M_ref)
        np.testing.assert_array_equal(M, M.T)
        close(model.inverse_dynamics(q, qd, qdd), pin.rnea(pm, pd, q, qd, qdd))
        close(model.bias_forces(q, qd), pin.nonLinearEffects(pm, pd, q, qd))
        close(model.gravity_forces(q), pin.computeGeneralizedGravity(pm, pd, q))
        close(model.coriolis_forces(q, qd), ref.coriolis_forces(q, qd))
        close(model.total_energy(q, qd), pin.computeKineticEnergy(pm, pd, q, qd)
              + pin.computePotentialEnergy(pm, pd, q))


def test_parameters_lump_the_tip_mass_into_the_last_link():
    chain = random_chain(3, 9.81, 0.7)
    P = chain_parameters(chain)
    L, m, c, inertia, M = chain.lengths, chain.masses, chain.com, chain.inertias, chain.tip_mass
    np.testing.assert_array_equal(P[:, 0], L)
    np.testing.assert_allclose(P[:2, 1:4], np.column_stack((m, m * c, inertia + m * c * c))[:2], rtol=1e-15)
    np.testing.assert_array_equal(P[:, 4], chain.armature)
    np.testing.assert_allclose(P[2, 1:4], [m[2] + M, m[2] * c[2] + M * L[2], inertia[2] + m[2] * c[2] ** 2
                                          + M * L[2] ** 2], rtol=1e-15)
    assert not P.flags.writeable


# ------------------------------------------------------------------- RK4
@pytest.mark.parametrize("n", NS)
@pytest.mark.parametrize("gravity,tip", [(0.0, 0.0), (9.81, 0.7)])
def test_fused_rk4_equals_the_python_rk4(n, gravity, tip):
    chain = random_chain(n, gravity, tip, seed=5)
    model, ref = CompiledDynamics(chain), DynamicsModel(chain)
    q, qd, _, qdd = random_state(n, 21)
    qd = 0.1 * qd
    tau = ref.inverse_dynamics(q, qd, 0.1 * qdd)  # moderate accelerations
    for dt in (1e-3, 1e-2):
        qa, va = model.rk4_step(q, qd, tau, dt)
        qb, vb = rk4_step(lambda x, v: model.forward_dynamics(x, v, tau), q, qd, dt)
        close(qa, qb, 1e-12)
        close(va, vb, 1e-12)
        # and the same step as the reference dynamics, to rounding
        qc, vc = rk4_step(lambda x, v: ref.forward_dynamics(x, v, tau), q, qd, dt)
        close(qa, qc, 1e-11)
        close(va, vc, 1e-11)
        qe, ve = model._rk4(q, qd, tau, dt)
        np.testing.assert_array_equal(qe, qa)
        np.testing.assert_array_equal(ve, va)


def test_inputs_of_any_layout_and_read_only_arrays():
    chain = random_chain(6, 9.81, 0.7)
    model = CompiledDynamics(chain)
    q, qd, tau, _ = random_state(6, 1)
    expect = model.forward_dynamics(q, qd, tau)
    step = model.rk4_step(q, qd, tau, 1e-3)
    wide = np.zeros((3, 12))
    wide[0, ::2], wide[1, ::2], wide[2, ::2] = q, qd, tau     # strided views
    frozen = [x.copy() for x in (q, qd, tau)]
    for x in frozen:
        x.setflags(write=False)
    for args in ((wide[0, ::2], wide[1, ::2], wide[2, ::2]), frozen, (q.tolist(), qd.tolist(), tau.tolist())):
        np.testing.assert_array_equal(model.forward_dynamics(*args), expect)
        for a, b in zip(model.rk4_step(*args, 1e-3), step):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(Exception, match="q"):
        model.forward_dynamics(q[:5], qd, tau)
    bad = q.copy()
    bad[2] = np.nan
    assert np.isnan(model.forward_dynamics(bad, qd, tau)).any()  # NaN in, NaN out (no crash)


# ------------------------------------------------------------------ plant
def _plants(chain, **kw):
    fast = Plant(chain, dt=1e-3, **kw)
    ref = Plant(chain, dt=1e-3, backend="numpy", **kw)
    return fast, ref


def _run_both(fast, ref, q0, qd0, taus):
    fast.reset(q0, qd0)
    ref.reset(q0, qd0)
    for tau in taus:
        a, b = fast.step(tau), ref.step(tau)
        close(a.q, b.q, 1e-11)
        close(a.qd, b.qd, 1e-11)
        np.testing.assert_array_equal(a.tau_applied, b.tau_applied)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        assert a.diverged == b.diverged
    close(a.qdd, b.qdd, 1e-9)


def test_plant_default_is_compiled_and_matches_the_reference_plant():
    chain = random_chain(5, 9.81, 0.7, seed=9).replace(tau_max=np.full(5, 0.05))
    fast, ref = _plants(chain)
    assert fast.model.backend == "compiled" and fast._fused
    rng = np.random.default_rng(3)
    q0, qd0 = rng.uniform(-1, 1, 5), rng.uniform(-0.5, 0.5, 5)
    taus = rng.uniform(-0.1, 0.1, (30, 5))   # some saturate at 0.05 N·m
    _run_both(fast, ref, q0, qd0, taus)
    assert fast.state.saturated.any()


def test_plant_failed_joints_and_damping_match_the_reference_plant():
    chain = random_chain(5, 9.81, 0.7, seed=4)
    rng = np.random.default_rng(8)
    q0, qd0 = rng.uniform(-1, 1, 5), rng.uniform(-0.5, 0.5, 5)
    taus = rng.uniform(-0.05, 0.05, (20, 5))
    # limp joint: the fused step still applies (zero torque there)
    fast, ref = _plants(chain)
    for p in (fast, ref):
        p.set_joint_mode(1, "limp")
    assert fast._fused
    _run_both(fast, ref, q0, qd0, taus)
    # locked joint: the generic RK4 on the reduced chain (compiled M and h)
    fast, ref = _plants(chain)
    for p in (fast, ref):
        p.reset(q0, qd0)
        p.set_joint_mode(2, "locked")
    assert not fast._fused
    q1, qd1 = fast.state.q, fast.state.qd
    close(qd1, ref.state.qd, 1e-12)               # the same locking impact
    _run_both(fast, ref, q1, qd1, taus)
    assert np.all(fast.state.qd[2] == 0.0)
    # damping: the generic RK4 around the compiled ABA
    fast, ref = _plants(chain, damping=0.05)
    assert fast.model.backend == "compiled" and not fast._fused
    _run_both(fast, ref, q0, qd0, taus)


# ------------------------------------------------------ selection / fallback
def test_auto_is_compiled_and_the_others_stay_selectable():
    assert compiled_available()
    for n in (2, 3, 10, 100):
        assert resolve_backend("auto", n) == "compiled"
    chain = make_mechanism("4R")
    for name in ("compiled", "numpy", "pinocchio"):
        assert make_dynamics(chain, name).backend == name
    assert make_dynamics(make_mechanism("two_link_report", mu=0.5), "two_link").backend == "two_link"


def test_without_numba_auto_falls_back_to_the_previous_default():
    code = textwrap.dedent("""
        import sys
        sys.modules["numba"] = None          # makes `import numba` raise ImportError
        import numpy as np
        from redlink.dynamics import Plant, compiled_available, make_dynamics, resolve_backend
        from redlink.mechanisms import make_mechanism
        assert not compiled_available()
        assert resolve_backend("auto", 2) == "two_link", resolve_backend("auto", 2)
        assert resolve_backend("auto", 10) == "pinocchio", resolve_backend("auto", 10)
        try:
            make_dynamics(make_mechanism("4R"), "compiled")
        except ImportError as exc:
            assert "numba" in str(exc), exc
        else:
            raise AssertionError("no ImportError")
        p = Plant(make_mechanism("4R"))
        assert p.model.backend == "pinocchio"
        s = p.step(np.zeros(4))
        assert s.t > 0 and not s.diverged
        print("fallback ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "fallback ok" in out.stdout
