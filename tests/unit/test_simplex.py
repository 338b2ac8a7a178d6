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
    for float_simplex in (True, False):
        # The global search at the path start, then 400 warm steps.
        seeker = OptimumConfigurationResolver(mech, obj, mode="global", elbow=cfg["resolver.elbow"],
                                              seed=cfg["resolver.seed"])
        seeker.float_simplex = float_simplex
        first = seeker.step(traj.sample(0.0), cfg["sim.dt"])
        resolver = sc.build_resolver(cfg, mech)
        resolver.float_simplex = float_simplex
        resolver.reset(first.q)
        steps = [resolver.step(traj.sample(k * cfg["sim.dt"]), cfg["sim.dt"]) for k in range(1, 401)]
        out[float_simplex] = (first.q, np.array([s.q for s in steps]), [s.iterations for s in steps])
    assert np.array_equal(out[True][0], out[False][0])
    assert np.array_equal(out[True][1], out[False][1])
    assert out[True][2] == out[False][2]
