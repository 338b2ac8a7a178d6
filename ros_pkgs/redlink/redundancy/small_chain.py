"""The optimum resolver's solve for small serial chains: its fused cost and Nelder–Mead,
written once in the subset numba compiles (:func:`redlink.jit.jit`).

A warm 4R solve takes ~17 iterations and ~30 cost evaluations; through SciPy's
``minimize`` that is 0.2–0.3 ms, nearly all of it bookkeeping, compiled here a few
microseconds. :func:`nelder_mead_small` is SciPy's ``_minimize_neldermead`` (``adaptive=False``,
an initial simplex, no bounds) with its coefficients (reflection ρ = 1, expansion χ = 2,
contraction ψ = 1/2, shrink σ = 1/2), its updates written with the same operations in the
same order, its stopping rules (``xatol``, ``fatol``, ``maxiter``) and its sort by cost:
numpy's argsort, which is not stable, reproduced by a table of numpy's own permutations
(:func:`argsort_table`). The tests compare its configurations with SciPy's (1e-12).
Where it would reach ``maxfev`` or meets a NaN cost it declines and the caller runs SciPy.

Reference: Nelder, J. A. and Mead, R. (1965), A simplex method for function minimization,
The Computer Journal 7(4), 308–313; Gao, F. and Han, L. (2012) for SciPy's variant.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ..jit import jit
from ..mechanisms.serial_chain import wrist_angles_2r

#: The cost of an infeasible point (unreachable wrist, a joint limit): PENALTY (1 + excess).
PENALTY = 1.0e3
#: Free parameters up to which :func:`argsort_table` (and so the compiled simplex) reaches.
MAX_FREE = 3


@jit
def _pymax(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a`` (so a NaN first argument stays)."""
    return b if b > a else a


@jit
def small_serial_cost(free, tail, dx, dy, L, elbow, limits, qmin, qmax, posture, prox, lam):
    """−w (or −w_p) of the configuration IK(x, p) of a small serial chain, or a penalty.

    ``p`` is ``free`` (the simplex's parameters) followed by ``tail`` (the posture φ when it
    is fixed, else empty); ``(dx, dy)`` the target relative to the base, ``L`` the link
    lengths. The same computation as SerialChain.ik_small (serial_chain.wrist_angles_2r)
    and the objective's value, fused into one function of floats and 1-D float arrays.
    ``limits`` False skips the joint-limit test (limits of ±π cannot be violated by
    wrapped angles). A non-empty ``prox`` (the previous optimum's free parameters) adds
    continuation's proximity term lam·Σ wrap(p_i − prox_i)². Tested against the general
    path (the objective on SerialChain.ik_from_redundant).
    """
    two_pi = 2.0 * math.pi
    k = free.shape[0]
    m = k + tail.shape[0]
    params = np.empty(m)
    for i in range(k):
        params[i] = free[i]
    for i in range(k, m):
        params[i] = tail[i - k]
    extra = 0.0
    if prox.shape[0] > 0:
        for i in range(min(m, prox.shape[0])):
            d = (params[i] - prox[i] + math.pi) % two_pi - math.pi
            extra += d * d
        extra *= lam
    wx, wy = dx, dy
    n = L.shape[0]
    for i in range(min(n - 2, m)):
        wx -= L[i + 2] * math.cos(params[i])
        wy -= L[i + 2] * math.sin(params[i])
    ok, t0, t1, excess = wrist_angles_2r(wx, wy, L[0], L[1], elbow)
    if not ok:
        return PENALTY * (1.0 + excess) + extra
    phis = np.empty(2 + m)
    phis[0] = t0
    phis[1] = t0 + t1
    for i in range(m):
        phis[2 + i] = params[i]
    if limits:
        # Joint limits on the wrapped relative angles.
        over = 0.0
        prev = 0.0
        for i in range(min(phis.shape[0], qmin.shape[0])):
            qi = (phis[i] - prev + math.pi) % two_pi - math.pi
            prev = phis[i]
            if qi > qmax[i]:
                over += qi - qmax[i]
            elif qi < qmin[i]:
                over += qmin[i] - qi
        if over > 0.0:
            return PENALTY * (1.0 + over) + extra
    # r_j = p_n − p_j by reverse accumulation, then the Gram determinants.
    rx = ry = 0.0
    sxx = syy = sxy = vx = vy = 0.0
    for j in range(n - 1, -1, -1):
        rx += L[j] * math.cos(phis[j])
        ry += L[j] * math.sin(phis[j])
        sxx += rx * rx
        syy += ry * ry
        sxy += rx * ry
        vx += rx
        vy += ry
    if posture:
        if n < 3:
            return extra
        cxx = sxx - vx * vx / n
        cyy = syy - vy * vy / n
        cxy = sxy - vx * vy / n
        det = n * (cxx * cyy - cxy * cxy)
        return extra - math.sqrt(0.0 if 0.0 > det else det)
    det = sxx * syy - sxy * sxy
    return extra - math.sqrt(0.0 if 0.0 > det else det)


@jit
def tie_key(fsim):
    """The pattern of ``fsim`` (its pairwise comparisons, base 3: 0 less, 1 equal, 2 greater)."""
    key = 0
    m = len(fsim)
    for i in range(m):
        for j in range(i + 1, m):
            a, b = fsim[i], fsim[j]
            key = 3 * key + (0 if a < b else (1 if a == b else 2))
    return key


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
            table[m, tie_key(f), :m] = np.argsort(f)
    return table


@jit
def _sort(sim, fsim, table):
    """Sort the rows of ``sim`` by ``fsim`` in place, in SciPy's order ``np.argsort(fsim)``:
    the permutation from :func:`argsort_table` (numpy's own, ties included; ties are common
    in the last iterations, where the simplex is below Φ's rounding noise). False, and
    nothing sorted, with a NaN cost (numpy's order then is not the table's): the caller
    declines."""
    m = fsim.shape[0]
    for i in range(m):
        if fsim[i] != fsim[i]:
            return False
    order = table[m, tie_key(fsim), :m]
    f = fsim.copy()
    s = sim.copy()
    for i in range(m):
        fsim[i] = f[order[i]]
        sim[i, :] = s[order[i], :]
    return True


@jit
def _along(out, xbar, worst, a, b):
    """out = a x̄ − b x_w, element by element: SciPy's reflection (2, 1), expansion (3, 2)
    and contractions (1.5, 0.5) and (0.5, −0.5), the last being its 0.5 x̄ + 0.5 x_w
    exactly (x − (−b)w = x + bw in floating point)."""
    for j in range(out.shape[0]):
        out[j] = a * xbar[j] - b * worst[j]


@jit
def _declined(sim, calls):
    """What nelder_mead_small returns where it declines (ok False)."""
    return sim[0].copy(), 0.0, 0, calls, False


@jit
def nelder_mead_small(x0, step, xatol, fatol, maxiter, maxfev, tail, dx, dy, L, elbow, limits, qmin, qmax, posture,
                      prox, lam, table):
    """SciPy's Nelder–Mead (module docstring) of :func:`small_serial_cost` from the simplex
    ``x0, x0 + step e_1, …, x0 + step e_N``: ``(x wrapped to [−π, π), cost(x), iterations,
    evaluations, ok)``; ``ok`` False where it declines (``maxfev`` reached: SciPy stops in
    the middle of an iteration; a NaN cost), and then the rest means nothing. ``table`` is
    :func:`argsort_table`'s."""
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
    if not _sort(sim, fsim, table):
        return _declined(sim, calls)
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
        if not _sort(sim, fsim, table):
            return _declined(sim, calls)
    best = np.empty(n)
    for j in range(n):      # serial_chain.wrap_angle: (x + π) mod 2π − π, Python's (and numpy's) mod
        best[j] = (sim[0, j] + math.pi) % (2.0 * math.pi) - math.pi
    return best, fsim[0], iterations, calls, True
