"""The resolvers' step for a planar serial chain, written once and compiled (numba).

Everything a step needs at one configuration of a serial chain — J, the end effector, the
Gram matrix ``G = J Jᵀ``, ``u = J 1`` (the posture row), ∇w, J̇q̇ — follows from the
cosines and sines of the cumulative angles φ = cumsum q, with the lever arms
``r_j = p_n − p_j`` and ``J = [−r_y; r_x]``. The functions here work on those floats and
1-D arrays only, in the subset numba compiles (:func:`redlink.jit.jit`): compiled, a
whole gradient-projection step is one call whatever n; without numba the same source runs
as Python. Both resolvers import them by these names:

* :func:`gradient_projection_step` — :meth:`GradientProjectionResolver._solve` plus the
  base class's rates and limits (the same algorithm; the tests compare them to 1e-12);
* :func:`finish` — the base class's task-consistent rates, limits and indices
  (:meth:`RedundancyResolver._finish`), which the optimum resolver's step ends with.

Failed joints enter as weights ``W = diag(w)`` (0 failed, 1 healthy): J becomes ``J W`` and
∇Φ becomes ``W ∇Φ``; a weight of 1.0 changes no bit, so one loop serves both.

The 2×2 solves are written out, the 3×3 posture ones through the Schur complement of the
posture row (pivot n + λ², stable for the SPD matrix). Damped least squares near a
singularity: ``λ² = (1 − (σ_min/ε)²) λ_max²`` (Nakamura & Hanafusa 1986).
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import jit
from ..objectives.manipulability import serial_gradient_arms

TWO_PI = 2.0 * math.pi

#: Objective codes of :func:`gradient_projection_step`: ∇Φ given by the caller, ∇w, ∇w_p.
GIVEN_GRADIENT, MANIPULABILITY, POSTURE_MANIPULABILITY = 0, 1, 2


class SerialPlan:
    """A serial chain's constants as the kernels take them (float arrays, floats)."""

    def __init__(self, mechanism):
        m = self.mechanism = mechanism
        self.n = m.n
        self.lengths = np.ascontiguousarray(m.lengths, dtype=float)
        self.bx, self.by = (float(v) for v in m.base)
        self.tolerance = 1e-3 * max(float(m.reach), 1e-9)   # the reach test of GradientProjectionResolver
        self.q_min = np.ascontiguousarray(m.q_min, dtype=float)
        self.q_max = np.ascontiguousarray(m.q_max, dtype=float)
        self.qd_max = np.ascontiguousarray(m.qd_max, dtype=float)
        self.ones = np.ones(m.n)


@jit
def configuration(q, L, rx, ry, cs, sn, phi):
    """φ = cumsum q, its cosines and sines, and the lever arms r into the arrays given;
    returns ``(φ_n, x, y)`` relative to the base (x = r_x[0], y = r_y[0])."""
    n = q.shape[0]
    acc = 0.0
    for i in range(n):
        acc += q[i]
        phi[i] = acc
        cs[i] = math.cos(acc)
        sn[i] = math.sin(acc)
    ax = ay = 0.0
    for j in range(n - 1, -1, -1):
        ax += L[j] * cs[j]
        ay += L[j] * sn[j]
        rx[j] = ax
        ry[j] = ay
    return phi[n - 1], rx[0], ry[0]


@jit
def masked_gram(rx, ry, wts, rxm, rym):
    """``J W`` into (rxm, rym) and its Gram entries ``(G00, G01, G11, u0, u1)``, G = J W Wᵀ Jᵀ,
    u = J W 1."""
    sxx = syy = sxy = vx = vy = 0.0
    for j in range(rx.shape[0]):
        x = rx[j] * wts[j]
        y = ry[j] * wts[j]
        rxm[j] = x
        rym[j] = y
        sxx += x * x
        syy += y * y
        sxy += x * y
        vx += x
        vy += y
    return syy, -sxy, sxx, -vy, vx


@jit
def indices(a, b, d, u0, u1, n):
    """``(w, w_p, cond J)`` from G = [[a, b], [b, d]] and u = J 1 (RedundancyResolver._indices)."""
    det = a * d - b * b
    w = math.sqrt(det) if det > 0.0 else 0.0
    disc = (a - d) * (a - d) + 4.0 * b * b
    disc = math.sqrt(disc) if disc > 0.0 else 0.0
    lmax, lmin = 0.5 * (a + d + disc), 0.5 * (a + d - disc)
    cond = math.inf if lmin <= 1e-300 * (lmax if lmax > 1.0 else 1.0) else math.sqrt(lmax / lmin)
    if n < 3:
        return w, 0.0, cond
    c = b - u0 * u1 / n
    det = n * ((a - u0 * u0 / n) * (d - u1 * u1 / n) - c * c)
    return w, math.sqrt(det) if det > 0.0 else 0.0, cond


@jit
def damping_squared(lam_min, eps, damping):
    """λ² of damped least squares from the smallest eigenvalue of G (0 away from singularities)."""
    if eps <= 0.0:
        return 0.0
    smin = math.sqrt(lam_min) if lam_min > 0.0 else 0.0
    if smin >= eps:
        return 0.0
    return (1.0 - (smin / eps) ** 2) * damping ** 2


@jit
def damping_squared_3(a, b, d, u0, u1, n, eps, damping):
    """:func:`damping_squared` of the posture Gram matrix ``[[G, u], [uᵀ, n]]``."""
    if eps <= 0.0:
        return 0.0
    # λ_min > ε² exactly when the matrix minus ε² I is positive definite (Schur complement
    # of the posture row); only otherwise is the eigenvalue needed.
    e = eps * eps
    h = n - e
    if h > 0.0:
        s00 = a - e - u0 * u0 / h
        s01 = b - u0 * u1 / h
        s11 = d - e - u1 * u1 / h
        if s00 > 0.0 and s00 * s11 - s01 * s01 > 0.0:
            return 0.0
    G = np.empty((3, 3))
    G[0, 0], G[0, 1], G[0, 2] = a, b, u0
    G[1, 0], G[1, 1], G[1, 2] = b, d, u1
    G[2, 0], G[2, 1], G[2, 2] = u0, u1, float(n)
    return damping_squared(np.linalg.eigvalsh(G)[0], eps, damping)


@jit
def gram_factor(posture, a, b, d, u0, u1, n, eps, damping, S):
    """The factor of the damped Gram matrix into ``S`` (6,) for :func:`solve`; returns
    ``(ok, λ²)``, ok False where it is singular.

    Position task: ``S = (i00, i01, i11)`` = (G + λ² I)⁻¹. Posture task: the Schur complement
    of the posture row of ``[[G, u], [uᵀ, n]] + λ² I``: ``S = (i00, i01, i11, h, u0, u1)``."""
    if posture:
        lam2 = damping_squared_3(a, b, d, u0, u1, n, eps, damping)
        h = n + lam2
        s00 = a + lam2 - u0 * u0 / h
        s01 = b - u0 * u1 / h
        s11 = d + lam2 - u1 * u1 / h
        det = s00 * s11 - s01 * s01
        if not abs(det) > 1e-24 * max(s00 * s11, 1e-300):
            return False, lam2
        S[0], S[1], S[2], S[3], S[4], S[5] = s11 / det, -s01 / det, s00 / det, h, u0, u1
        return True, lam2
    lam2 = damping_squared(0.5 * (a + d - math.hypot(a - d, 2.0 * b)), eps, damping)
    a += lam2
    d += lam2
    det = a * d - b * b
    if not abs(det) > 1e-24 * max(a * d, 1e-300):
        return False, lam2
    S[0], S[1], S[2] = d / det, -b / det, a / det
    return True, lam2


@jit
def solve(posture, S, r0, r1, r2):
    """The solve with a :func:`gram_factor`: ``(y0, y1, y2)`` (y2 = 0 for a position task)."""
    i00, i01, i11 = S[0], S[1], S[2]
    if not posture:
        return i00 * r0 + i01 * r1, i01 * r0 + i11 * r1, 0.0
    h, u0, u1 = S[3], S[4], S[5]
    z = r2 / h
    t0 = r0 - u0 * z
    t1 = r1 - u1 * z
    y0 = i00 * t0 + i01 * t1
    y1 = i01 * t0 + i11 * t1
    return y0, y1, (r2 - u0 * y0 - u1 * y1) / h


@jit
def finish(q, qd_null, qd_prev, L, wts, nt, posture, eps, damping, tgt, dt, qd_max, speed_limited,
           q_min, q_max, qd, qdd, phi):
    """The base class's finish at the configuration q (RedundancyResolver._finish).

    Rates consistent with the task, one (damped) G for both: q̇ = q̇_null + J_pᵀ α with
    G α = ẋ − J_p q̇_null, then q̈ = q̈_null + J_pᵀ α' with G α' = ẍ − J̇q̇ − J_p q̈_null and
    q̈_null = W (q̇ − q̇_prev)/dt; then q̇ scaled as a whole to the joint-speed limits.
    ``tgt`` = (x, y, ẋ, ẏ, ẍ, ÿ, φ, φ̇, φ̈) of the target, ``nt`` the healthy count.
    Writes q̇, q̈, φ; returns ``(ok, w, w_p, cond, at_limit)``, ok False where G is singular
    or q̈ not finite (the general path decides then).
    """
    n = q.shape[0]
    rx, ry, rxm, rym = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    cs, sn, S = np.empty(n), np.empty(n), np.empty(6)
    configuration(q, L, rx, ry, cs, sn, phi)
    g00, g01, g11, u0, u1 = masked_gram(rx, ry, wts, rxm, rym)
    w, w_p, cond = indices(g00, g01, g11, u0, u1, nt)
    ok, _ = gram_factor(posture, g00, g01, g11, u0, u1, nt, eps, damping, S)
    if not ok:
        return False, w, w_p, cond, False
    e0, e1, e2 = tgt[2], tgt[3], tgt[7]
    for i in range(n):
        v = qd_null[i]
        e0 += rym[i] * v
        e1 -= rxm[i] * v
        if posture:
            e2 -= wts[i] * v
    a0, a1, a2 = solve(posture, S, e0, e1, e2)
    jx = jy = om = r0 = r1 = r2 = 0.0
    for i in range(n):
        wi = wts[i]
        v = qd_null[i] + (a1 * rxm[i] - a0 * rym[i] + a2 * wi)
        qd[i] = v
        dn = (v - qd_prev[i]) / dt * wi
        qdd[i] = dn
        r0 += rym[i] * dn
        r1 += rxm[i] * dn
        r2 += dn
        om += v
        w2 = om * om * L[i]
        jx += w2 * cs[i]
        jy += w2 * sn[i]
    b0, b1, b2 = solve(posture, S, tgt[4] + jx + r0, tgt[5] + jy - r1, tgt[8] - r2)
    total = 0.0
    for i in range(n):
        v = qdd[i] + (b1 * rxm[i] - b0 * rym[i] + b2 * wts[i])
        qdd[i] = v
        total += v
    if not math.isfinite(total):
        return False, w, w_p, cond, False
    ratio = 0.0
    if speed_limited:
        for i in range(n):
            r = abs(qd[i]) / qd_max[i]
            if r > ratio:
                ratio = r
        if ratio > 1.0:
            for i in range(n):
                qd[i] = qd[i] / ratio
    at_limit = ratio > 1.0
    for i in range(n):
        if not (q[i] >= q_min[i] and q[i] <= q_max[i]):
            at_limit = True
    return True, w, w_p, cond, at_limit


@jit
def gradient_projection_step(q0, qd_prev, L, bx, by, wts, nt, tgt, posture, dt, gain, eps, damping,
                             iterations, kind, g_given, tolerance, qd_max, speed_limited, q_min, q_max, out):
    """One gradient-projection step of a serial chain (GradientProjectionResolver, module
    docstring): pass 1 at the previous setpoint q0 (the Newton correction of the pose error
    plus the self-motion k dt (I − J⁺J) ∇Φ, one solve for both right-hand sides), the
    further Newton passes, the reach test on the last pass's error, then :func:`finish` at
    the final q with q̇_null = k ∇Φ.

    ``kind``: :data:`MANIPULABILITY` / :data:`POSTURE_MANIPULABILITY` (∇Φ from the lever
    arms at q0), else ∇Φ is ``g_given``. ``out`` (4, n) receives q, q̇, q̈, φ. Returns
    ``(ok, damped, w, w_p, cond, at_limit)``; ok False: singular, out of reach or not
    finite — the general path runs from the same state and reports it.
    """
    n = q0.shape[0]
    rx, ry, rxm, rym = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    cs, sn, g, S = np.empty(n), np.empty(n), np.zeros(n), np.empty(6)
    q, phi = out[0], out[3]
    q[:] = q0
    phi_n, x, y = configuration(q, L, rx, ry, cs, sn, phi)
    with_g = gain > 0.0
    if with_g:
        if kind == MANIPULABILITY or kind == POSTURE_MANIPULABILITY:
            serial_gradient_arms(rx, ry, kind == POSTURE_MANIPULABILITY, g)  # the whole arm's J
        else:
            g[:] = g_given
        for i in range(n):
            g[i] *= wts[i]
    kdt = gain * dt
    err2 = 0.0
    damped = False
    for it in range(iterations):
        if it > 0:
            phi_n, x, y = configuration(q, L, rx, ry, cs, sn, phi)
        e0 = tgt[0] - (bx + x)
        e1 = tgt[1] - (by + y)
        e2 = 0.0
        if posture:
            e2 = tgt[6] - phi_n
            e2 -= TWO_PI * round(e2 / TWO_PI)
        g00, g01, g11, u0, u1 = masked_gram(rx, ry, wts, rxm, rym)
        ok, lam2 = gram_factor(posture, g00, g01, g11, u0, u1, nt, eps, damping, S)
        if not ok:
            return False, False, 0.0, 0.0, 0.0, False
        a0, a1, a2 = solve(posture, S, e0, e1, e2)
        err2 = e0 * e0 + e1 * e1 + e2 * e2
        c = 0.0
        if it == 0 and with_g:
            r0 = r1 = r2 = 0.0
            for i in range(n):
                r0 -= rym[i] * g[i]
                r1 += rxm[i] * g[i]
                r2 += g[i]
            z0, z1, z2 = solve(posture, S, r0, r1, r2)
            a0, a1, a2 = a0 - kdt * z0, a1 - kdt * z1, a2 - kdt * z2
            c = kdt
        for i in range(n):
            q[i] += (a1 * rxm[i] - a0 * rym[i] + a2 * wts[i]) + c * g[i]
        damped = lam2 != 0.0
    if not math.sqrt(err2) <= tolerance:
        return False, damped, 0.0, 0.0, 0.0, False
    for i in range(n):
        g[i] *= gain     # q̇_null = k ∇Φ (zero without a gain)
    ok, w, w_p, cond, at_limit = finish(q, g, qd_prev, L, wts, nt, posture, eps, damping, tgt, dt, qd_max,
                                        speed_limited, q_min, q_max, out[1], out[2], phi)
    return ok, damped, w, w_p, cond, at_limit

