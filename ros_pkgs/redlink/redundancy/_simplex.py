"""SciPy's Nelder–Mead, step for step, on lists of floats (for one to three parameters).

The optimum resolver minimises over one or two free angles at every CP point (4R arm:
two, one with the posture specified). There SciPy's ``minimize(method="Nelder-Mead")``
spends about half of a warm solve on its own bookkeeping (option checks, numpy arrays
of two elements, argsort and take at every iteration), not in the cost function. This is
the same algorithm on plain floats: ``scipy.optimize._optimize._minimize_neldermead``
with ``adaptive=False``, no bounds and an initial simplex, with its coefficients
(reflection ρ = 1, expansion χ = 2, contraction ψ = 1/2, shrink σ = 1/2), its update
formulas written with the same operations in the same order, its sort by cost (numpy's
own where costs tie) and its stopping rules (``xatol`` on the simplex, ``fatol`` on the costs, ``maxiter``,
``maxfev``). The tests check that it returns SciPy's point, cost and iteration count bit
for bit. Written by hand because SciPy has no low-overhead entry point for it.

Reference: Nelder, J. A. and Mead, R. (1965), A simplex method for function minimization,
The Computer Journal 7(4), 308–313; Gao, F. and Han, L. (2012) for SciPy's variant.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np


class _MaxFev(Exception):
    pass


def nelder_mead(cost: Callable[[list], float], simplex: Sequence[Sequence[float]], *, xatol: float,
                fatol: float, maxiter: int, maxfev: int) -> tuple[list, float, int, int]:
    """Minimise ``cost`` (a function of a list of N floats) from the (N+1) × N ``simplex``;
    returns (x, cost(x), iterations, evaluations) as SciPy's ``res.x, res.fun, res.nit,
    res.nfev`` would."""
    sim = [[float(v) for v in row] for row in simplex]
    n = len(sim[0])
    calls = [0]

    def f(x):
        if calls[0] >= maxfev:
            raise _MaxFev
        calls[0] += 1
        return cost(list(x))

    fsim = [math.inf] * (n + 1)
    try:
        for k in range(n + 1):
            fsim[k] = f(sim[k])
    except _MaxFev:
        pass
    sim, fsim = _sorted(sim, fsim)
    iterations = 1
    while calls[0] < maxfev and iterations < maxiter:
        try:
            best = sim[0]
            if (max(abs(v - b) for row in sim[1:] for v, b in zip(row, best)) <= xatol
                    and max(abs(fsim[0] - c) for c in fsim[1:]) <= fatol):
                break
            xbar = [_sum_rows(sim, j) / n for j in range(n)]
            worst = sim[-1]
            xr = [2 * a - w for a, w in zip(xbar, worst)]                 # (1 + ρ) x̄ − ρ x_w
            fxr = f(xr)
            shrink = False
            if fxr < fsim[0]:
                xe = [3 * a - 2 * w for a, w in zip(xbar, worst)]         # (1 + ρχ) x̄ − ρχ x_w
                fxe = f(xe)
                if fxe < fxr:
                    sim[-1], fsim[-1] = xe, fxe
                else:
                    sim[-1], fsim[-1] = xr, fxr
            elif fxr < fsim[-2]:
                sim[-1], fsim[-1] = xr, fxr
            elif fxr < fsim[-1]:
                xc = [1.5 * a - 0.5 * w for a, w in zip(xbar, worst)]     # (1 + ψρ) x̄ − ψρ x_w
                fxc = f(xc)
                if fxc <= fxr:
                    sim[-1], fsim[-1] = xc, fxc
                else:
                    shrink = True
            else:
                xcc = [0.5 * a + 0.5 * w for a, w in zip(xbar, worst)]    # (1 − ψ) x̄ + ψ x_w
                fxcc = f(xcc)
                if fxcc < fsim[-1]:
                    sim[-1], fsim[-1] = xcc, fxcc
                else:
                    shrink = True
            if shrink:
                b = sim[0]
                for j in range(1, n + 1):
                    sim[j] = [bi + 0.5 * (v - bi) for bi, v in zip(b, sim[j])]   # x_0 + σ (x_j − x_0)
                    fsim[j] = f(sim[j])
            iterations += 1
        except _MaxFev:
            pass
        sim, fsim = _sorted(sim, fsim)
    return sim[0], min(fsim), iterations, calls[0]


def _sum_rows(sim, j):
    """Σ over the first N rows of column j, in row order (numpy's add.reduce over axis 0)."""
    total = sim[0][j]
    for row in sim[1:-1]:
        total = total + row[j]
    return total


def _sorted(sim, fsim):
    """Sim and costs in SciPy's order: ``np.argsort(fsim)``. Without ties or NaN every sort
    gives that order; with them numpy's own (not stable: it may use a SIMD sort) decides."""
    if len(set(fsim)) == len(fsim) and not any(v != v for v in fsim):
        order = sorted(range(len(fsim)), key=fsim.__getitem__)
    else:
        order = np.argsort(np.asarray(fsim, dtype=float)).tolist()
    return [sim[i] for i in order], [fsim[i] for i in order]
