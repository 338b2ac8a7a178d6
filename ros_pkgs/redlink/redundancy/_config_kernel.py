"""Compiled configuration pass of the gradient-projection fast path (numba).

The same quantities as ``gradient_projection._config_numpy`` in one call: about a dozen
numpy calls of ~0.7 µs each become one of ~1.5 µs, and the step calls it twice (the
second Newton pass and the final configuration). Imported lazily; the resolver falls
back to the numpy pass without numba. Compiled eagerly for one signature with
``cache=True`` (``scripts/setup.sh`` warms the cache).
"""

from __future__ import annotations

import math

from numba import njit, types

_IN = types.Array(types.float64, 1, "A", readonly=True)     # q, lengths (any layout, read only)
_ROW = types.Array(types.float64, 1, "C")                    # φ out
_MAT = types.Array(types.float64, 2, "C")                    # E (2, n), B (5, n)


@njit(types.UniTuple(types.float64, 14)(_IN, _IN, types.float64, types.float64, _MAT, _MAT, _ROW),
      cache=True, nogil=True)
def config_into(q, lengths, bx, by, E, B, phi):
    """φ = cumsum q; E = (−L sin φ, L cos φ); B[0:2] the reversed cumulative sums of E
    (joints last to first: the rows of J); returns ``(φ_n, G00, G01, G11, u0, u1, x, y,
    r0, r1, r2, p0, p1, p2)`` with G = J Jᵀ, u = J 1, (x, y) the end effector, r = (J ∇Φ,
    Σ∇Φ) from B[3] and p = (J q̇_prev, Σq̇_prev) from B[4] (both joints last to first)."""
    n = q.shape[0]
    acc = 0.0
    for i in range(n):
        acc += q[i]
        phi[i] = acc
        E[0, i] = -lengths[i] * math.sin(acc)
        E[1, i] = lengths[i] * math.cos(acc)
    s0 = s1 = 0.0
    g00 = g01 = g11 = u0 = u1 = r0 = r1 = r2 = p0 = p1 = p2 = 0.0
    for k in range(n):
        j = n - 1 - k
        s0 += E[0, j]
        s1 += E[1, j]
        B[0, k] = s0
        B[1, k] = s1
        g3 = B[3, k]
        g4 = B[4, k]
        g00 += s0 * s0
        g01 += s0 * s1
        g11 += s1 * s1
        u0 += s0
        u1 += s1
        r0 += s0 * g3
        r1 += s1 * g3
        r2 += g3
        p0 += s0 * g4
        p1 += s1 * g4
        p2 += g4
    return (phi[n - 1], g00, g01, g11, u0, u1, bx + s1, by - s0, r0, r1, r2, p0, p1, p2)
