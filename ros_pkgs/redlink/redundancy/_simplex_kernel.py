"""The optimum resolver's small-chain solve compiled (numba): the fused cost and the float
Nelder–Mead of :mod:`._simplex` in one call.

A warm 4R solve takes ~17 iterations and ~30 cost evaluations. On Python floats
(:func:`._simplex.nelder_mead` calling :func:`.optimum._small_serial_cost`) that is
0.2–0.3 ms, nearly all of it interpreter overhead; compiled it is a few microseconds plus
one call. The cost is :func:`.optimum._small_serial_cost` itself, compiled; the simplex
is :func:`._simplex.nelder_mead` written again on arrays with the same operations in the
same order (IEEE arithmetic and the same libm calls give the same bits; the tests compare
the results bit for bit over whole trajectories). What the compiled loop does not
reproduce it hands back: where it would reach ``maxfev`` (the float simplex stops in the
middle of an iteration) it declines, returning ``ok = False``, and the caller runs the
float simplex instead. Where costs tie when the simplex is sorted, SciPy's order is
numpy's argsort, which is not stable (:func:`._simplex._sorted`); the kernel sorts with a
table of numpy's own permutations (:func:`argsort_table`).

Imported lazily by :mod:`.optimum`, which runs the float simplex without numba. Compiled
eagerly for one signature with ``cache=True`` (``scripts/setup.sh`` warms the cache).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit, objmode, types

from .optimum import FLOAT_SIMPLEX_MAX, _small_serial_cost

if FLOAT_SIMPLEX_MAX > 3:
    # argsort_table (and its base-3 keys) cover simplices of up to four vertices; without
    # this module the optimum resolver runs the float simplex (an ImportError says so).
    raise ImportError(f"optimum.FLOAT_SIMPLEX_MAX = {FLOAT_SIMPLEX_MAX}: the compiled simplex covers up to 3 "
                      "free parameters")

_V = types.Array(types.float64, 1, "C")
_M = types.Array(types.float64, 2, "C")
_TABLE = types.Array(types.int64, 3, "C")
_COST_ARGS = (_V, _V, types.float64, types.float64, _V, types.int64, types.boolean, _V, _V, types.boolean, _V,
              types.float64)


@njit(cache=True, nogil=True)
def _pymax(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a`` (so a NaN first argument stays)."""
    return b if b > a else a


#: The optimum resolver's fused cost, compiled from its source unchanged.
small_serial_cost = njit(types.float64(*_COST_ARGS), cache=True, nogil=True)(_small_serial_cost)


def _tie_key(fsim) -> int:
    """The pattern of ``fsim`` (its pairwise comparisons, base 3: 0 less, 1 equal, 2 greater)."""
    key = 0
    m = len(fsim)
    for i in range(m):
        for j in range(i + 1, m):
            a, b = fsim[i], fsim[j]
            key = 3 * key + (0 if a < b else (1 if a == b else 2))
    return key


_tie_key_compiled = njit(cache=True, nogil=True)(_tie_key)


def argsort_table() -> np.ndarray:
    """``np.argsort``'s permutation of every pattern of N+1 <= 4 costs, ties included:
    ``table[m, _tie_key(f)]`` is ``np.argsort(f)`` for m = len(f).

    numpy's argsort is a comparison sort, so its permutation depends only on how the costs
    compare (checked by the tests over scaled copies), but not stable for four values on a
    CPU where it uses a SIMD sorting network: hence a table of this numpy on this CPU,
    built from 2² + 3³ + 4⁴ small sorts (~0.5 ms) when the kernel is first imported.
    """
    table = np.full((5, 3 ** 6, 4), -1, dtype=np.int64)
    for m in range(1, 5):
        for ranks in itertools.product(range(m), repeat=m):
            f = np.array(ranks, dtype=float)
            table[m, _tie_key(f), :m] = np.argsort(f)
    return table


@njit(cache=True)   # not nogil: the object-mode block takes the GIL
def _sort(sim, fsim, table):
    """Sort the rows of ``sim`` by ``fsim`` in place, in SciPy's order ``np.argsort(fsim)``:
    the permutation from :func:`argsort_table` (numpy's own, ties included; ties are common
    in the last iterations, where the simplex is below Φ's rounding noise). With a NaN cost
    numpy's argsort itself is called, back in the interpreter."""
    m = fsim.shape[0]
    nan = False
    for i in range(m):
        if fsim[i] != fsim[i]:
            nan = True
    if nan:
        with objmode(order="intp[:]"):
            order = np.argsort(fsim)
    else:
        order = table[m, _tie_key_compiled(fsim), :m]
    f = fsim.copy()
    s = sim.copy()
    for i in range(m):
        fsim[i] = f[order[i]]
        sim[i, :] = s[order[i], :]


@njit(cache=True, nogil=True)
def _along(out, xbar, worst, a, b):
    """out = a x̄ − b x_w, element by element: SciPy's reflection (2, 1), expansion (3, 2)
    and contractions (1.5, 0.5) and (0.5, −0.5), the last being its 0.5 x̄ + 0.5 x_w
    exactly (x − (−b)w = x + bw in floating point)."""
    for j in range(out.shape[0]):
        out[j] = a * xbar[j] - b * worst[j]


@njit(cache=True, nogil=True)
def _declined(sim, calls):
    """What nelder_mead_small returns where it declines (ok False)."""
    return sim[0].copy(), 0.0, 0, calls, False


@njit(types.Tuple((_V, types.float64, types.int64, types.int64, types.boolean))(
    _V, types.float64, types.float64, types.float64, types.int64, types.int64, *_COST_ARGS[1:], _TABLE), cache=True)
def nelder_mead_small(x0, step, xatol, fatol, maxiter, maxfev, tail, dx, dy, L, elbow, limits, qmin, qmax, posture,
                      prox, lam, table):
    """:func:`._simplex.nelder_mead` of :func:`small_serial_cost` from the simplex
    ``x0, x0 + step e_1, …, x0 + step e_N`` (the optimum resolver's, built with the same
    operations): ``(x wrapped to [−π, π), cost(x), iterations, evaluations, ok)``; ``ok``
    False where it declines (``maxfev`` reached), and then the rest means nothing.
    ``table`` is :func:`argsort_table`'s."""
    n = x0.shape[0]
    sim = np.empty((n + 1, n))
    sim[0, :] = x0
    for i in range(n):
        for j in range(n):
            sim[1 + i, j] = x0[j] + step * (1.0 if i == j else 0.0)   # numpy's x0 + step * e_i
    fsim = np.empty(n + 1)
    calls = 0
    for k in range(n + 1):
        if calls >= maxfev:
            return _declined(sim, calls)
        calls += 1
        fsim[k] = small_serial_cost(sim[k], tail, dx, dy, L, elbow, limits, qmin, qmax, posture, prox, lam)
    _sort(sim, fsim, table)
    iterations = 1
    xbar = np.empty(n)
    xr = np.empty(n)
    trial = np.empty(n)
    while calls < maxfev and iterations < maxiter:
        # Python's max over (row 1, column 0), (row 1, column 1), ...: the first largest.
        spread = abs(sim[1, 0] - sim[0, 0])
        for r in range(1, n + 1):
            for j in range(n):
                spread = _pymax(spread, abs(sim[r, j] - sim[0, j]))
        fspread = abs(fsim[0] - fsim[1])
        for r in range(2, n + 1):
            fspread = _pymax(fspread, abs(fsim[0] - fsim[r]))
        if spread <= xatol and fspread <= fatol:
            break
        for j in range(n):
            total = sim[0, j]
            for r in range(1, n):
                total = total + sim[r, j]
            xbar[j] = total / n
        _along(xr, xbar, sim[n], 2.0, 1.0)                            # (1 + ρ) x̄ − ρ x_w
        if calls >= maxfev:
            return _declined(sim, calls)
        calls += 1
        fxr = small_serial_cost(xr, tail, dx, dy, L, elbow, limits, qmin, qmax, posture, prox, lam)
        # SciPy's branches, in its order; a trial point needs one more evaluation.
        shrink = False
        if fxr < fsim[0]:
            _along(trial, xbar, sim[n], 3.0, 2.0)                       # expand: (1 + ρχ) x̄ − ρχ x_w
        elif fxr < fsim[n - 1]:
            sim[n, :] = xr                                              # reflect
            fsim[n] = fxr
        elif fxr < fsim[n]:
            _along(trial, xbar, sim[n], 1.5, 0.5)                       # outside: (1 + ψρ) x̄ − ψρ x_w
        else:
            _along(trial, xbar, sim[n], 0.5, -0.5)                      # inside: (1 − ψ) x̄ + ψ x_w
        if fxr < fsim[0] or not fxr < fsim[n - 1]:
            if calls >= maxfev:
                return _declined(sim, calls)
            calls += 1
            ft = small_serial_cost(trial, tail, dx, dy, L, elbow, limits, qmin, qmax, posture, prox, lam)
            if fxr < fsim[0]:
                accept = ft < fxr
                if not accept:                                          # the reflection after all
                    sim[n, :] = xr
                    fsim[n] = fxr
            else:
                accept = ft <= fxr if fxr < fsim[n] else ft < fsim[n]
                shrink = not accept
            if accept:
                sim[n, :] = trial
                fsim[n] = ft
        if shrink:
            for r in range(1, n + 1):
                for j in range(n):
                    sim[r, j] = sim[0, j] + 0.5 * (sim[r, j] - sim[0, j])   # x_0 + σ (x_j − x_0)
                if calls >= maxfev:
                    return _declined(sim, calls)
                calls += 1
                fsim[r] = small_serial_cost(sim[r], tail, dx, dy, L, elbow, limits, qmin, qmax, posture, prox, lam)
        iterations += 1
        _sort(sim, fsim, table)
    best = np.empty(n)
    for j in range(n):      # serial_chain.wrap_angle: (x + π) mod 2π − π, Python's (and numpy's) mod
        best[j] = (sim[0, j] + math.pi) % (2.0 * math.pi) - math.pi
    return best, fsim[0], iterations, calls, True
