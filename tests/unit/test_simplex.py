"""redlink.redundancy._simplex is SciPy's Nelder–Mead on floats: the same point, cost,
iteration and evaluation counts bit for bit, and the optimum resolver gives the same
configurations with it as with SciPy's (in continuation and in the global search)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.redundancy import OptimumConfigurationResolver
from redlink.redundancy._simplex import nelder_mead


def rosenbrock(x):
    return sum(100.0 * (b - a * a) ** 2 + (1.0 - a) ** 2 for a, b in zip(x[:-1], x[1:])) + 0.1 * x[0] ** 2


def bumpy(x):
    return sum(math.sin(3.0 * v) + 0.1 * v * v for v in x)


def flat(x):           # ties everywhere: the sort must be SciPy's (stable)
    return float(round(sum(x), 1))


@pytest.mark.parametrize("func", [rosenbrock, bumpy, flat], ids=["rosenbrock", "bumpy", "flat"])
@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("limits", [(200, 800), (7, 28), (50, 9)], ids=["free", "maxiter", "maxfev"])
def test_equals_scipy_bit_for_bit(func, n, limits):
    rng = np.random.default_rng(n)
    maxiter, maxfev = limits
    for trial in range(5):
        x0 = rng.uniform(-2.0, 2.0, n)
        step = 10.0 ** rng.uniform(-4, 0)
        simplex = np.vstack([x0] + [x0 + step * e for e in np.eye(n)])
        ref = minimize(lambda x: func(x.tolist()), x0, method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": 1e-9, "fatol": 1e-14, "maxiter": maxiter,
                                "maxfev": maxfev})
        x, fun, nit, nfev = nelder_mead(func, simplex.tolist(), xatol=1e-9, fatol=1e-14, maxiter=maxiter,
                                        maxfev=maxfev)
        assert x == ref.x.tolist() and fun == ref.fun and nit == ref.nit and nfev == ref.nfev, (trial, x, ref)


@pytest.mark.parametrize("scenario, preset", [("lecture_4r_B", "4R"), ("lecture_4r_B_posture", "4R"),
                                              ("lecture_4r_B", "3R"), ("lecture_4r_B", "5R")])
def test_resolver_same_with_scipy_simplex(scenario, preset):
    # 5R: three free angles, and costs that tie at the end of some solves (step 156 here):
    # there the order is numpy's argsort, which is not stable.
    cfg = load_scenario(scenario, {"mechanism.preset": preset})
    mech, traj, obj = sc.build_mechanism(cfg), sc.build_trajectory(cfg), sc.build_objective(cfg)
    out = {}
    # SciPy's simplex, the float simplex (_simplex), and the compiled one (_simplex_kernel).
    for variant, float_simplex, compiled in (("scipy", False, False), ("floats", True, False),
                                            ("compiled", True, True)):
        # The global search at the path start, then 400 warm steps.
        seeker = OptimumConfigurationResolver(mech, obj, mode="global", elbow=cfg["resolver.elbow"],
                                              seed=cfg["resolver.seed"])
        seeker.float_simplex, seeker.compiled_simplex = float_simplex, compiled
        first = seeker.step(traj.sample(0.0), cfg["sim.dt"])
        resolver = sc.build_resolver(cfg, mech)
        resolver.float_simplex, resolver.compiled_simplex = float_simplex, compiled
        resolver.reset(first.q)
        steps = [resolver.step(traj.sample(k * cfg["sim.dt"]), cfg["sim.dt"]) for k in range(1, 401)]
        out[variant] = (first.q, np.array([s.q for s in steps]), [s.iterations for s in steps])
    for variant in ("floats", "compiled"):
        assert np.array_equal(out[variant][0], out["scipy"][0]), variant
        assert np.array_equal(out[variant][1], out["scipy"][1]), variant
        assert out[variant][2] == out["scipy"][2], variant


# ------------------------------------------------ the compiled simplex (_simplex_kernel)
kernel = pytest.importorskip("redlink.redundancy._simplex_kernel", reason="numba is not installed")


def test_compiled_cost_equals_its_python_source_bit_for_bit():
    """numba keeps the bits of optimum._small_serial_cost (the same libm calls, Python's %
    on floats), which without numba runs as it is."""
    from redlink.redundancy.optimum import _small_serial_cost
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
        want = _small_serial_cost(*args)
        got = kernel.small_serial_cost(*args)
        assert got == want, (trial, got, want)
        kinds.add("penalty" if want > 100.0 else "value")
    assert kinds == {"penalty", "value"}


def test_argsort_table_is_numpys_argsort_for_every_pattern_of_ties():
    import itertools
    table = kernel.argsort_table()
    for m in (2, 3, 4):
        for ranks in itertools.product(range(m), repeat=m):
            for scale, shift in ((1.0, 0.0), (-3e-9, -1.7), (250.0, 1e3)):
                f = np.array(ranks, dtype=float) * scale + shift
                assert table[m, kernel._tie_key(f), :m].tolist() == np.argsort(f).tolist(), (ranks, scale)


def test_compiled_simplex_equals_the_float_simplex_or_declines_at_maxfev():
    from redlink.mechanisms.serial_chain import wrap_angle
    from redlink.redundancy.optimum import _small_serial_cost
    L = np.array([0.25, 0.125, 0.0625, 0.0625])
    table = kernel.argsort_table()
    problem = (np.zeros(0), 0.2, 0.1, L, 1, False, L, L, False, np.zeros(0), 0.0)
    args = problem + (table,)
    declined = 0
    for maxfev in range(3, 40):
        x0 = np.array([0.3, -0.2])
        x, fun, nit, nfev, ok = kernel.nelder_mead_small(x0, 0.1, 1e-9, 1e-14, 4000, maxfev, *args)
        simplex = np.vstack([x0] + [x0 + 0.1 * e for e in np.eye(2)]).tolist()
        want = nelder_mead(lambda p: _small_serial_cost(np.array(p), *problem), simplex,
                           xatol=1e-9, fatol=1e-14, maxiter=4000, maxfev=maxfev)
        if ok:
            assert (x.tolist(), fun, nit, nfev) == (wrap_angle(np.array(want[0])).tolist(), *want[1:]), maxfev
        else:
            declined += 1
    assert 0 < declined < 37


def test_a_declining_kernel_leaves_the_resolver_to_the_float_simplex(monkeypatch):
    from redlink.redundancy import optimum
    from redlink.mechanisms import make_mechanism
    from redlink.objectives import make_objective
    from redlink.trajectory import CartesianSample
    target = CartesianSample(t=0.0, x=np.array([0.2, 0.1]), xd=np.zeros(2), xdd=np.zeros(2))
    out = {}
    for variant in ("floats", "declining"):
        if variant == "declining":
            monkeypatch.setattr(optimum, "_SIMPLEX_KERNEL", lambda *a: (a[0], 0.0, 0, 0, False))
        res = OptimumConfigurationResolver(make_mechanism("4R"), make_objective("manipulability"), mode="global")
        res.compiled_simplex = variant == "declining"
        out[variant] = res.step(target, 1e-3).q
    assert np.array_equal(out["declining"], out["floats"])


def test_without_numba_the_resolver_gives_the_same_configurations(monkeypatch):
    """The path without numba (the float simplex and the cost as plain Python) equals the
    compiled one, bit for bit, along the lecture's trajectory B (4R, both objectives)."""
    from redlink.redundancy import optimum
    for scenario in ("lecture_4r_B", "lecture_4r_B_posture"):
        cfg = load_scenario(scenario)
        mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
        q0 = sc.initial_state(cfg, mech, traj)[0]
        out = []
        for numba_there in (True, False):
            if not numba_there:
                monkeypatch.setattr(optimum, "_SIMPLEX_KERNEL", None)
                monkeypatch.setattr(optimum, "_COMPILED_COST", None)
            resolver = sc.build_resolver(cfg, mech)
            resolver.reset(q0)
            out.append(np.array([resolver.step(traj.sample(k * cfg["sim.dt"]), cfg["sim.dt"]).q
                                 for k in range(1, 101)]))
            monkeypatch.undo()
        assert np.array_equal(out[0], out[1]), scenario
