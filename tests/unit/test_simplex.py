"""The optimum resolver's own Nelder–Mead (redlink.redundancy.small_chain, compiled) against
SciPy's ``minimize(method="Nelder-Mead")``: the same configurations along paths (in
continuation and in the global search) to 1e-12, the same iteration counts, and SciPy
itself where the kernel declines."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.jit import python
from redlink.mechanisms.serial_chain import wrap_angle
from redlink.redundancy import OptimumConfigurationResolver, small_chain

CONFIGURATION_ATOL = 1e-12   # rad


@pytest.mark.parametrize("scenario, preset", [("lecture_4r_B", "4R"), ("lecture_4r_B_posture", "4R"),
                                              ("lecture_4r_B", "3R"), ("lecture_4r_B", "5R")])
def test_resolver_same_as_with_scipys_simplex(scenario, preset):
    # 5R: three free angles, and costs that tie at the end of some solves (step 156 here):
    # there the order is numpy's argsort, which is not stable.
    cfg = load_scenario(scenario, {"mechanism.preset": preset})
    mech, traj, obj = sc.build_mechanism(cfg), sc.build_trajectory(cfg), sc.build_objective(cfg)
    out = {}
    for variant in ("scipy", "own"):
        # The global search at the path start, then 400 warm steps.
        seeker = OptimumConfigurationResolver(mech, obj, mode="global", elbow=cfg["resolver.elbow"],
                                              seed=cfg["resolver.seed"])
        seeker.own_simplex = variant == "own"
        first = seeker.step(traj.sample(0.0), cfg["sim.dt"])
        resolver = sc.build_resolver(cfg, mech)
        resolver.own_simplex = variant == "own"
        resolver.reset(first.q)
        steps = [resolver.step(traj.sample(k * cfg["sim.dt"]), cfg["sim.dt"]) for k in range(1, 401)]
        out[variant] = (first.q, np.array([s.q for s in steps]), [s.iterations for s in steps])
    np.testing.assert_allclose(out["own"][0], out["scipy"][0], rtol=0, atol=CONFIGURATION_ATOL)
    np.testing.assert_allclose(out["own"][1], out["scipy"][1], rtol=0, atol=CONFIGURATION_ATOL)
    assert out["own"][2] == out["scipy"][2]


def test_compiled_cost_equals_its_python_source_bit_for_bit():
    """numba keeps the bits of small_serial_cost (the same libm calls, Python's % on
    floats), which without numba runs as it is."""
    rng = np.random.default_rng(5)
    L = np.array([0.25, 0.125, 0.0625, 0.0625, 0.05])
    qmin, qmax = np.array([-2.0, -2.5, -1.0, -3.0, -1.5]), np.array([2.0, 2.5, 1.0, 3.0, 1.5])
    kinds = set()
    for trial in range(4000):
        n = int(rng.integers(3, 6))
        k = int(rng.integers(1, n - 1)) if n > 3 else 1
        free = rng.uniform(-7.0, 7.0, k)
        tail = np.full(n - 2 - k, rng.uniform(-4.0, 4.0))
        dx, dy = rng.uniform(-0.5, 0.5, 2).tolist()      # some out of reach: the penalty
        limits, posture, elbow = trial % 2 == 0, trial % 3 == 0, 1 if trial % 5 else -1
        prox = rng.uniform(-4.0, 4.0, k) if trial % 4 else np.zeros(0)
        args = (free, tail, dx, dy, L[:n].copy(), elbow, limits, qmin[:n].copy(), qmax[:n].copy(), posture, prox,
                1e-4 if prox.size else 0.0)
        want = python(small_chain.small_serial_cost)(*args)
        got = small_chain.small_serial_cost(*args)
        assert got == want, (trial, got, want)
        kinds.add("penalty" if want > 100.0 else "value")
    assert kinds == {"penalty", "value"}


def test_argsort_table_is_numpys_argsort_for_every_pattern_of_ties():
    import itertools
    table = small_chain.argsort_table()
    for m in (2, 3, 4):
        for ranks in itertools.product(range(m), repeat=m):
            for scale, shift in ((1.0, 0.0), (-3e-9, -1.7), (250.0, 1e3)):
                f = np.array(ranks, dtype=float) * scale + shift
                assert table[m, small_chain.tie_key(f), :m].tolist() == np.argsort(f).tolist(), (ranks, scale)


def test_simplex_equals_scipy_or_declines_at_maxfev():
    L = np.array([0.25, 0.125, 0.0625, 0.0625])
    table = small_chain.argsort_table()
    problem = (np.zeros(0), 0.2, 0.1, L, 1, False, L, L, False, np.zeros(0), 0.0)
    declined = 0
    for maxfev in range(3, 40):
        x0 = np.array([0.3, -0.2])
        x, fun, nit, nfev, ok = small_chain.nelder_mead_small(x0, 0.1, 1e-9, 1e-14, 4000, maxfev, *problem, table)
        simplex = np.vstack([x0] + [x0 + 0.1 * e for e in np.eye(2)])
        ref = minimize(lambda p: small_chain.small_serial_cost(p, *problem), x0, method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": 1e-9, "fatol": 1e-14, "maxiter": 4000,
                                "maxfev": maxfev})
        if ok:
            np.testing.assert_allclose(x, wrap_angle(ref.x), rtol=0, atol=CONFIGURATION_ATOL)
            assert (nit, nfev) == (ref.nit, ref.nfev) and fun == pytest.approx(ref.fun, rel=1e-12, abs=1e-15)
        else:
            declined += 1
    assert 0 < declined < 37
    # A NaN cost (here from the proximity term): numpy's order is not the table's, it declines.
    nan_problem = problem[:-2] + (np.array([np.nan, 0.0]), 1e-4)
    assert not small_chain.nelder_mead_small(np.array([0.3, -0.2]), 0.1, 1e-9, 1e-14, 4000, 100, *nan_problem,
                                             table)[-1]


def test_a_declining_kernel_leaves_the_resolver_to_scipy(monkeypatch):
    from redlink.mechanisms import make_mechanism
    from redlink.objectives import make_objective
    from redlink.redundancy import optimum
    from redlink.trajectory import CartesianSample
    target = CartesianSample(t=0.0, x=np.array([0.2, 0.1]), xd=np.zeros(2), xdd=np.zeros(2))
    out = {}
    for variant in ("scipy", "declining"):
        if variant == "declining":
            monkeypatch.setattr(optimum, "nelder_mead_small", lambda *a: (a[0], 0.0, 0, 0, False))
        res = OptimumConfigurationResolver(make_mechanism("4R"), make_objective("manipulability"), mode="global")
        res.own_simplex = variant == "declining"
        out[variant] = res.step(target, 1e-3).q
    assert np.array_equal(out["declining"], out["scipy"])


def test_interpreted_simplex_gives_the_compiled_configurations(monkeypatch):
    """The same source without numba (interpreted) gives the compiled configurations along
    the lecture's trajectory B (4R, both objectives)."""
    from redlink.redundancy import optimum
    for scenario in ("lecture_4r_B", "lecture_4r_B_posture"):
        cfg = load_scenario(scenario)
        mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
        q0 = sc.initial_state(cfg, mech, traj)[0]
        out = []
        for compiled in (True, False):
            if not compiled:
                monkeypatch.setattr(optimum, "nelder_mead_small", python(small_chain.nelder_mead_small))
                monkeypatch.setattr(optimum, "small_serial_cost", python(small_chain.small_serial_cost))
            resolver = sc.build_resolver(cfg, mech)
            resolver.reset(q0)
            out.append(np.array([resolver.step(traj.sample(k * cfg["sim.dt"]), cfg["sim.dt"]).q
                                 for k in range(1, 31)]))
            monkeypatch.undo()
        np.testing.assert_allclose(out[1], out[0], rtol=0, atol=CONFIGURATION_ATOL)
