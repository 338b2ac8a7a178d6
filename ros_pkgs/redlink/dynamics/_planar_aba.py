"""numba kernels of :mod:`redlink.dynamics.compiled`: planar ABA, RNEA, CRBA and a fused RK4.

Imported lazily (only when a ``"compiled"`` model is built), because importing numba and
loading the cached machine code costs a few tenths of a second. Every kernel is compiled
eagerly for one signature with ``cache=True``: the first import on a machine compiles
(and writes ``__pycache__/_planar_aba.*.nbi|nbc``), later imports load the cache.

Planar spatial algebra (Featherstone 2008, §2.16)
-------------------------------------------------
A planar motion vector is ``m = (w, vx, vy)`` (rad/s, m/s: angular rate and the velocity
of the point at the frame origin, in frame coordinates); a force vector is
``f = (nz, fx, fy)`` (N·m about the origin, N). Frame ``i`` sits at joint ``i`` with x
along link ``i``; it is frame ``i-1`` translated by ``(L_{i-1}, 0)`` (``L_{-1} = 0``: the
base) and turned by ``q_i``. With ``c, s = cos q_i, sin q_i`` and ``E = [[c, s], [-s, c]]``
the transform parent → child and its force dual are::

    X_i m = (w, E (vx, vy + L w)),        X_i^T f = (nz + L g_y, g_x, g_y),  g = E^T (fx, fy)

The joint axis is ``S = (1, 0, 0)``; the spatial inertia of link ``i`` about its joint, with
the chain's tip mass ``M`` lumped into the last link at ``(L_{n-1}, 0)``, is::

    I_i = [[J, 0, h], [0, m, 0], [h, 0, m]],   m = m_i (+ M),  h = m_i c_i (+ M L),
    J = I_i,com + m_i c_i^2 (+ M L^2)                               (kg, kg·m, kg·m²)

and the cross products are ``crm(v) = [[0, 0, 0], [vy, 0, -w], [-vx, w, 0]]``,
``crf(v) = -crm(v)^T``. Gravity ``g`` along -y enters as the base acceleration
``a_base = (0, 0, g)`` (the usual fictitious upward acceleration). Parameters come packed
as ``P[i] = (L_i, m, h, J, J_a)`` (:func:`redlink.dynamics.compiled.chain_parameters`),
``J_a`` the rotor inertia reflected to joint ``i`` (armature, kg·m²): it adds ``J_a qdd_i``
to ``tau_i`` and ``J_a`` to ``M_ii`` (Featherstone 2008, §9.6), so in the ABA
``D_i = U_i[0] + J_a``.

Articulated-body algorithm (Featherstone 2008, Table 7.1), specialised to this chain:

1. base → tip: ``v_i = X_i v_{i-1} + S qd_i``, ``c_i = crm(v_i) S qd_i = qd_i (0, v_iy, -v_ix)``,
   ``IA_i = I_i``, ``pA_i = crf(v_i) I_i v_i``;
2. tip → base: ``U_i = IA_i S`` (first column), ``D_i = U_i[0] + J_a``, ``u_i = tau_i - pA_i[0]``;
   ``Ia = IA_i - U_i U_i^T / D_i``, ``pa = pA_i + Ia c_i + U_i u_i / D_i``;
   ``IA_{i-1} += X_i^T Ia X_i``, ``pA_{i-1} += X_i^T pa``. Without armature the first row
   and column of ``Ia`` vanish, so it is a 2 x 2 block ``B`` and, with ``b = E^T B E``,
   ``X^T Ia X = [[L² b_yy, L b_xy, L b_yy], [., b_xx, b_xy], [., ., b_yy]]``; with it the
   first row ``(a00, a01, a02) = J_a / D_i (U_0, U_1, U_2)`` adds, with
   ``alpha = E^T (a01, a02)``, ``(a00 + 2 L alpha_y, alpha_x, alpha_y)`` to the first row
   (as in the CRBA below);
3. base → tip: ``a'_i = X_i a_{i-1} + c_i``, ``qdd_i = (u_i - U_i^T a'_i) / D_i``,
   ``a_i = a'_i + S qdd_i``.

O(n) operations and n sines and cosines per call; no matrix is formed or factorised.

References
----------
* R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008: §2.16 (planar
  vectors), §5.3 (RNEA), §6.2 (CRBA), §7.3 and Table 7.1 (ABA).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

_VEC = types.Array(types.float64, 1, "A", readonly=True)   # q, qd, tau: any layout, read only
_PAR = types.Array(types.float64, 2, "C", readonly=True)   # P (n, 5)
_OUT = types.Array(types.float64, 1, "C")
_W = types.Array(types.float64, 2, "C")

# Scratch columns of W (n, 14) in aba_into.
_C, _S, _C1, _C2, _U = 0, 1, 2, 3, 4          # cos q, sin q, c_i (y, z parts), u_i
_I00, _I01, _I02, _I11, _I12, _I22 = 5, 6, 7, 8, 9, 10   # IA_i (symmetric 3 x 3)
_P0, _P1, _P2 = 11, 12, 13                    # pA_i
_NW = 14


@njit(types.void(_VEC, _VEC, _VEC, _PAR, types.float64, _OUT, _W), cache=True, nogil=True)
def aba_into(q, qd, tau, P, g, out, W):  # pragma: no cover  (compiled; tested through the wrappers)
    """ABA: ``out = qdd = M(q)^{-1} (tau - h(q, qd))`` (rad/s²); ``W`` is (n, 14) scratch."""
    n = q.shape[0]
    # 1. velocities, velocity-product accelerations, rigid-body inertias and bias forces.
    w = 0.0
    vx = 0.0
    vy = 0.0
    for i in range(n):
        c = math.cos(q[i])
        s = math.sin(q[i])
        lp = P[i - 1, 0] if i > 0 else 0.0
        ty = vy + w * lp
        nvx = c * vx + s * ty
        vy = -s * vx + c * ty
        vx = nvx
        w += qd[i]
        m = P[i, 1]
        h = P[i, 2]
        J = P[i, 3]
        W[i, _C] = c
        W[i, _S] = s
        W[i, _C1] = qd[i] * vy
        W[i, _C2] = -qd[i] * vx
        W[i, _I00] = J
        W[i, _I01] = 0.0
        W[i, _I02] = h
        W[i, _I11] = m
        W[i, _I12] = 0.0
        W[i, _I22] = m
        # pA = crf(v) (I v), with I v = (J w + h vy, m vx, m vy + h w).
        hx = m * vx
        hy = m * vy + h * w
        W[i, _P0] = -vy * hx + vx * hy
        W[i, _P1] = -w * hy
        W[i, _P2] = w * hx
    # 2. articulated inertias and bias forces, tip to base.
    for i in range(n - 1, -1, -1):
        ja = P[i, 4]
        u0 = W[i, _I00]
        d = u0 + ja
        u = tau[i] - W[i, _P0]
        W[i, _U] = u
        if i == 0:
            break
        i01 = W[i, _I01]
        i02 = W[i, _I02]
        a11 = W[i, _I11] - i01 * i01 / d
        a12 = W[i, _I12] - i01 * i02 / d
        a22 = W[i, _I22] - i02 * i02 / d
        ud = u / d
        c1 = W[i, _C1]
        c2 = W[i, _C2]
        f0 = W[i, _P0] + u0 * ud
        fx = W[i, _P1] + a11 * c1 + a12 * c2 + i01 * ud
        fy = W[i, _P2] + a12 * c1 + a22 * c2 + i02 * ud
        c = W[i, _C]
        s = W[i, _S]
        cc = c * c
        ss = s * s
        cs = c * s
        b11 = cc * a11 - 2.0 * cs * a12 + ss * a22
        b22 = ss * a11 + 2.0 * cs * a12 + cc * a22
        b12 = cs * (a11 - a22) + (cc - ss) * a12
        gx = c * fx - s * fy
        gy = s * fx + c * fy
        L = P[i - 1, 0]
        k = i - 1
        if ja != 0.0:
            # The first row of Ia, ja/d (u0, i01, i02), no longer vanishes.
            r = ja / d
            a01 = r * i01
            a02 = r * i02
            f0 += a01 * c1 + a02 * c2
            al_x = c * a01 - s * a02
            al_y = s * a01 + c * a02
            W[k, _I00] += r * u0 + 2.0 * L * al_y
            W[k, _I01] += al_x
            W[k, _I02] += al_y
        W[k, _I00] += L * L * b22
        W[k, _I01] += L * b12
        W[k, _I02] += L * b22
        W[k, _I11] += b11
        W[k, _I12] += b12
        W[k, _I22] += b22
        W[k, _P0] += f0 + L * gy
        W[k, _P1] += gx
        W[k, _P2] += gy
    # 3. accelerations, base to tip; the base accelerates at (0, 0, g) (gravity along -y).
    aw = 0.0
    ax = 0.0
    ay = g
    for i in range(n):
        c = W[i, _C]
        s = W[i, _S]
        lp = P[i - 1, 0] if i > 0 else 0.0
        ty = ay + aw * lp
        nax = c * ax + s * ty + W[i, _C1]
        ay = -s * ax + c * ty + W[i, _C2]
        ax = nax
        qdd = (W[i, _U] - (W[i, _I00] * aw + W[i, _I01] * ax + W[i, _I02] * ay)) / (W[i, _I00] + P[i, 4])
        aw += qdd
        out[i] = qdd


@njit(_OUT(_VEC, _VEC, _VEC, _PAR, types.float64), cache=True, nogil=True)
def aba(q, qd, tau, P, g):  # pragma: no cover
    """Joint accelerations (n,) (rad/s²) by :func:`aba_into`."""
    n = q.shape[0]
    out = np.empty(n)
    aba_into(q, qd, tau, P, g, out, np.empty((n, _NW)))
    return out


@njit(types.UniTuple(_OUT, 2)(_VEC, _VEC, _VEC, types.float64, _PAR, types.float64), cache=True, nogil=True)
def rk4(q, qd, tau, dt, P, g):  # pragma: no cover
    """One classic RK4 step of ``(q, qd)`` over ``dt`` (s), ``tau`` (N·m) held; ABA per stage.

    The same arithmetic, operation for operation, as
    :func:`redlink.dynamics.integrators.rk4_step` (no fastmath, so no reassociation or
    fused multiply-add): with the same accelerations the result is the same to the last bit.
    """
    n = q.shape[0]
    W = np.empty((n, _NW))
    a1 = np.empty(n)
    a2 = np.empty(n)
    a3 = np.empty(n)
    a4 = np.empty(n)
    v2 = np.empty(n)
    v3 = np.empty(n)
    v4 = np.empty(n)
    x = np.empty(n)
    hh = 0.5 * dt
    aba_into(q, qd, tau, P, g, a1, W)
    for i in range(n):
        v2[i] = qd[i] + hh * a1[i]
        x[i] = q[i] + hh * qd[i]
    aba_into(x, v2, tau, P, g, a2, W)
    for i in range(n):
        v3[i] = qd[i] + hh * a2[i]
        x[i] = q[i] + hh * v2[i]
    aba_into(x, v3, tau, P, g, a3, W)
    for i in range(n):
        v4[i] = qd[i] + dt * a3[i]
        x[i] = q[i] + dt * v3[i]
    aba_into(x, v4, tau, P, g, a4, W)
    h6 = dt / 6.0
    q_new = np.empty(n)
    qd_new = np.empty(n)
    for i in range(n):
        q_new[i] = q[i] + h6 * (qd[i] + 2.0 * (v2[i] + v3[i]) + v4[i])
        qd_new[i] = qd[i] + h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i])
    return q_new, qd_new


@njit(_OUT(_VEC, _VEC, _VEC, _PAR, types.float64), cache=True, nogil=True)
def rnea(q, qd, qdd, P, g):  # pragma: no cover
    """RNEA: ``tau = M(q) qdd + h(q, qd)`` (N·m), gravity ``g`` (m/s²) along -y.

    Base → tip ``v_i = X_i v_{i-1} + S qd_i``, ``a_i = X_i a_{i-1} + S qdd_i + crm(v_i) S qd_i``
    (``a_base = (0, 0, g)``), ``f_i = I_i a_i + crf(v_i) I_i v_i``; tip → base
    ``tau_i = f_i[0] + J_a qdd_i``, ``f_{i-1} += X_i^T f_i``.
    """
    n = q.shape[0]
    F = np.empty((n, 3))
    cs = np.empty((n, 2))
    w = 0.0
    vx = 0.0
    vy = 0.0
    aw = 0.0
    ax = 0.0
    ay = g
    for i in range(n):
        c = math.cos(q[i])
        s = math.sin(q[i])
        cs[i, 0] = c
        cs[i, 1] = s
        lp = P[i - 1, 0] if i > 0 else 0.0
        ty = vy + w * lp
        nvx = c * vx + s * ty
        vy = -s * vx + c * ty
        vx = nvx
        w += qd[i]
        ty = ay + aw * lp
        nax = c * ax + s * ty + qd[i] * vy
        ay = -s * ax + c * ty - qd[i] * vx
        ax = nax
        aw += qdd[i]
        m = P[i, 1]
        h = P[i, 2]
        J = P[i, 3]
        hx = m * vx
        hy = m * vy + h * w
        F[i, 0] = J * aw + h * ay - vy * hx + vx * hy
        F[i, 1] = m * ax - w * hy
        F[i, 2] = m * ay + h * aw + w * hx
    out = np.empty(n)
    for i in range(n - 1, -1, -1):
        out[i] = F[i, 0] + P[i, 4] * qdd[i] if P[i, 4] != 0.0 else F[i, 0]
        if i > 0:
            c = cs[i, 0]
            s = cs[i, 1]
            gx = c * F[i, 1] - s * F[i, 2]
            gy = s * F[i, 1] + c * F[i, 2]
            F[i - 1, 0] += F[i, 0] + P[i - 1, 0] * gy
            F[i - 1, 1] += gx
            F[i - 1, 2] += gy
    return out


@njit(_W(_VEC, _PAR), cache=True, nogil=True)
def crba(q, P):  # pragma: no cover
    """CRBA: the joint-space mass matrix ``M(q)`` (n, n) (kg·m²), exactly symmetric.

    Composite inertias tip → base, ``Ic_{i-1} += X_i^T Ic_i X_i`` (a general symmetric
    3 x 3: with ``alpha = E^T (Ic_01, Ic_02)`` and ``b = E^T B E`` for the lower 2 x 2 block
    ``B``, the new first row is ``(Ic_00 + 2 L alpha_y + L² b_yy, alpha_x + L b_xy,
    alpha_y + L b_yy)``); then ``M_ii = Ic_i[0, 0]`` and ``M_ij = (X_{j+1}^T ... X_i^T Ic_i S)[0]``
    for ``j < i``; the armature adds ``J_a`` to ``M_ii``.
    """
    n = q.shape[0]
    Ic = np.empty((n, 6))
    cs = np.empty((n, 2))
    for i in range(n):
        cs[i, 0] = math.cos(q[i])
        cs[i, 1] = math.sin(q[i])
        Ic[i, 0] = P[i, 3]
        Ic[i, 1] = 0.0
        Ic[i, 2] = P[i, 2]
        Ic[i, 3] = P[i, 1]
        Ic[i, 4] = 0.0
        Ic[i, 5] = P[i, 1]
    M = np.empty((n, n))
    for i in range(n - 1, -1, -1):
        # column i: F = Ic_i S carried down to the base
        f0 = Ic[i, 0]
        fx = Ic[i, 1]
        fy = Ic[i, 2]
        M[i, i] = f0 + P[i, 4]
        for j in range(i, 0, -1):
            c = cs[j, 0]
            s = cs[j, 1]
            gx = c * fx - s * fy
            gy = s * fx + c * fy
            f0 = f0 + P[j - 1, 0] * gy
            fx = gx
            fy = gy
            M[i, j - 1] = f0
            M[j - 1, i] = f0
        if i > 0:
            c = cs[i, 0]
            s = cs[i, 1]
            L = P[i - 1, 0]
            a00 = Ic[i, 0]
            ax_ = c * Ic[i, 1] - s * Ic[i, 2]
            ay_ = s * Ic[i, 1] + c * Ic[i, 2]
            a11 = Ic[i, 3]
            a12 = Ic[i, 4]
            a22 = Ic[i, 5]
            cc = c * c
            ss = s * s
            cs_ = c * s
            b11 = cc * a11 - 2.0 * cs_ * a12 + ss * a22
            b22 = ss * a11 + 2.0 * cs_ * a12 + cc * a22
            b12 = cs_ * (a11 - a22) + (cc - ss) * a12
            k = i - 1
            Ic[k, 0] += a00 + 2.0 * L * ay_ + L * L * b22
            Ic[k, 1] += ax_ + L * b12
            Ic[k, 2] += ay_ + L * b22
            Ic[k, 3] += b11
            Ic[k, 4] += b12
            Ic[k, 5] += b22
    return M
