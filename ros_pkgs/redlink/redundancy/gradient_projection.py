"""Gradient projection: q̇ = J⁺ẋ + k (I − J⁺J) ∇Φ (lecture §2 with a = k∇Φ).

The null-space vector ``a`` of the lecture's θ̇ = J⁺ṙ + (I − J⁺J)a is chosen as the
gradient of the objective, so self-motion climbs Φ while the end effector follows the
path (Liégeois 1977). Each step:

1. position: one or two Newton corrections ``q ← q + J⁺ (x_d − x(q))`` on the actual pose
   error (so the setpoint never drifts from the path), plus the self-motion
   ``k dt (I − J⁺J) ∇Φ``;
2. velocity ``q̇ = J⁺ ẋ_d + k (I − J⁺J) ∇Φ`` (``J q̇ = ẋ_d`` exactly away from singularities);
3. near a singularity (smallest singular value σ_min of J below ``singular_epsilon``) J⁺
   becomes the damped least-squares inverse ``Jᵀ (J Jᵀ + λ² I)⁻¹`` with
   ``λ² = (1 − (σ_min/ε)²) λ_max²`` (Nakamura & Hanafusa 1986), which bounds joint speeds;
4. joint-speed limits scale the whole q̇ (base class).

The null-space term is applied as ``g − J⁺(J g)``, never forming the n×n projector, so a
step is O(n) for a planar chain.

Failed joints (:meth:`~redlink.redundancy.base.RedundancyResolver.set_failed_joints`):
J is replaced by ``J W`` (failed columns zeroed) and ∇Φ by ``W ∇Φ`` in every pass, so the
task and the self-motion use the remaining joints only and the failed joints keep their
angles (:mod:`redlink.redundancy.failures`).

Fused step (planar :class:`~redlink.mechanisms.serial_chain.SerialChain`, every joint
healthy). The general step is some 80 numpy calls of about 1 µs each, whatever n. For a
serial chain everything a step needs at one configuration — J, the end effector, the
Gram matrix ``J Jᵀ``, ``u = J 1`` (posture row), ∇w, J̇q̇ — follows from the cosines and
sines of the cumulative angles, so :meth:`GradientProjectionResolver.step` evaluates each
configuration once and derives all of it from the same arrays: plain floats for
n <= :attr:`~GradientProjectionResolver.float_max_n`, above it one stacked reverse
cumulative sum ``B = [J reversed; 1ᵀ]`` and one ``B Bᵀ`` per configuration. The 2×2
solves are written out, the 3×3 posture ones through the Schur complement of the posture
row. The final configuration is kept and is the next step's pass 1. It is the same
algorithm as :meth:`~GradientProjectionResolver._solve` plus the base class (tested equal
to ~1e-12 along paths, with and without posture, damped or not); anything out of the
ordinary — failed joints, another mechanism, an invalid or unreachable target, an exactly
singular Gram matrix, a non-finite value, a subclass overriding a stage — runs the general
path instead, from the same unchanged state, so holds and their reports are the general
path's own.
"""

from __future__ import annotations

import math
import time
import itertools
from itertools import accumulate
from operator import mul

import numpy as np

from ..validation import finite_float
from ..mechanisms.serial_chain import SerialChain
from ..objectives.manipulability import (Manipulability, PostureManipulability, SerialGradientWork,
                                         serial_gradient_lists, serial_gradient_reversed)
from ..trajectory import CartesianSample
from .base import RESOLVERS, RedundancyResolver, ResolverStatus, ResolverStep, _solve_small

#: Objectives whose analytic gradient can reuse the Jacobian already computed.
_JACOBIAN_GRADIENTS = (Manipulability, PostureManipulability)

#: Methods the fused step stands in for; a subclass overriding one gets the general path.
_STAGES = ("_step", "_solve", "_task", "_apply_inverse", "_damping_squared", "_indices",
           "_task_consistent_rates", "_mask", "uses_posture", "redundant_parameters")

_NAN = float("nan")
_INF = float("inf")
_TWO_PI = 2.0 * math.pi


@RESOLVERS.register("gradient_projection")
class GradientProjectionResolver(RedundancyResolver):
    """See module docstring.

    Parameters
    ----------
    gain : k, the null-space gain (rad²/s per unit of Φ … effectively 1/s for Φ in m²).
    damping : λ_max, the largest damping factor (m).
    singular_epsilon : ε, σ_min below which damping starts (m).
    newton_iterations : position corrections per step (1 or 2 is plenty at 1 kHz).
    """

    method = "gradient_projection"
    native_failed_joints = True
    #: Use the fused step for serial chains (False: always the general path, e.g. to compare).
    fast_path = True
    #: Largest n for which the fused step works in plain floats (numpy arrays above).
    float_max_n = 12

    def __init__(self, mechanism, objective, gain: float = 1.0, damping: float = 0.01,
                 singular_epsilon: float = 0.01, newton_iterations: int = 2, **kwargs):
        self.gain = finite_float("resolver.gain", gain, low=0.0)
        self.damping = finite_float("resolver.damping", damping, low=0.0, unit="m")
        self.singular_epsilon = finite_float("resolver.singular_epsilon", singular_epsilon, low=0.0, unit="m")
        self.newton_iterations = max(1, int(newton_iterations))
        self._plan = None    # _Plan: the mechanism's constants for the fused step
        self._config = None  # (key of the setpoint q, its configuration): the next pass 1
        self._weights_of = None  # (FailedJoints, diag(W) list, healthy count) for the fused step
        super().__init__(mechanism, objective, **kwargs)

    def __getstate__(self):
        # The fused step's plan holds views into its work arrays, which a copy would
        # detach: copies and pickles start without it (it is only a cache).
        state = self.__dict__.copy()
        state["_plan"] = state["_config"] = None
        return state

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if any(name in cls.__dict__ for name in _STAGES):
            cls.fast_path = False

    def _task(self, q, target):
        """Task Jacobian and pose error at q: (J, err) with J (2, n) or (3, n) for a posture task."""
        mech = self.mechanism
        J = mech.jacobian(q)
        if isinstance(mech, SerialChain):
            # For a serial arm the end effector is read off the Jacobian's first column.
            x, y, phi = mech.base[0] + J[1, 0], mech.base[1] - J[0, 0], None
        else:
            x, y = mech.forward_kinematics(q)[:2]
        if self.uses_posture(target):
            phi = float(q.sum()) if isinstance(mech, SerialChain) else mech.forward_kinematics(q)[2]
            J = np.vstack((J, np.ones(q.shape[0])))
            err = np.array([target.x[0] - x, target.x[1] - y, math.remainder(target.phi - phi, 2 * math.pi)])
        else:
            err = np.array([target.x[0] - x, target.x[1] - y])
        return J, err

    def _damping_squared(self, G):
        if self.singular_epsilon <= 0.0:
            return 0.0
        if G.shape[0] == 2:
            lam_min = 0.5 * (G[0, 0] + G[1, 1] - math.hypot(G[0, 0] - G[1, 1], 2.0 * G[0, 1]))
        else:
            lam_min = float(np.linalg.eigvalsh(G)[0])
        smin = math.sqrt(max(lam_min, 0.0))
        if smin >= self.singular_epsilon:
            return 0.0
        return (1.0 - (smin / self.singular_epsilon) ** 2) * self.damping ** 2

    def _apply_inverse(self, J, G, v):
        """J⁺ v = Jᵀ (J Jᵀ + λ² I)⁻¹ v."""
        lam2 = self._damping_squared(G)
        if lam2:
            G = G + lam2 * np.eye(G.shape[0])
        return J.T @ _solve_small(G, v), bool(lam2)

    def _solve(self, target, dt):
        mech = self.mechanism
        if self.q is None:
            return None, None, 0, ResolverStatus.UNREACHABLE, (
                "gradient projection needs a start configuration: call reset(q0) "
                "(the runner and the node seed it with the optimum configuration at the path start)"), np.zeros(0)
        q = self.q
        # Pass 1: Newton correction of the pose error plus the self-motion k dt N ∇Φ, both
        # with J at the previous setpoint; later passes: Newton corrections only, which
        # remove the second-order drift the self-motion causes.
        J_full, err = self._task(q, target)
        J = self._mask(J_full)
        G = J @ J.T
        lam2 = self._damping_squared(G)
        damped = bool(lam2)
        if damped:
            G = G + lam2 * np.eye(G.shape[0])
        if self.gain > 0.0:
            obj = self.objective
            g = obj.gradient(mech, q, jacobian=J_full[:2]) if type(obj) in _JACOBIAN_GRADIENTS \
                else obj.gradient(mech, q)
            if self._failed is not None:
                g = g * self._failed.weights
            # One solve for both right-hand sides: the pose error and the gradient's task part.
            y = _solve_small(G, np.column_stack((err, J @ g)))
            step = J.T @ (y[:, 0] - (self.gain * dt) * y[:, 1]) + (self.gain * dt) * g
        else:
            g = None
            step = J.T @ _solve_small(G, err)
        q = q + step
        for _ in range(self.newton_iterations - 1):
            J, err = self._task(q, target)
            J = self._mask(J)
            correction, damped = self._apply_inverse(J, J @ J.T, err)
            q = q + correction
        reach = getattr(mech, "reach", 1.0)
        if float(np.sqrt(err @ err)) > 1e-3 * max(reach, 1e-9):
            return None, None, self.newton_iterations, ResolverStatus.UNREACHABLE, (
                f"pose error {float(np.sqrt(err @ err)):.3g} after the Newton steps: the target "
                f"({target.x[0]:.6g}, {target.x[1]:.6g}) m is out of reach here; keeping the last setpoint"), \
                self.redundant_parameters(self.q)
        status, text = (ResolverStatus.NEAR_SINGULAR, "damped least squares near a singularity") if damped \
            else (ResolverStatus.OK, "ok")
        # The base class turns the null-space intent k∇Φ into q̇ = J⁺ẋ + (I − J⁺J) k∇Φ at the final q.
        qd_null = self.gain * g if g is not None else np.zeros_like(q)
        return q, qd_null, self.newton_iterations, status, text, self.redundant_parameters(q)

    def describe(self):
        return {**super().describe(), "gain": self.gain, "damping": self.damping,
                "singular_epsilon": self.singular_epsilon}

    # ------------------------------------------------------------ fused step
    def step(self, target, dt):
        failed = self._failed
        if self.fast_path and self.q is not None and (failed is None or failed.healthy_count >= 3):
            plan = self._plan
            if plan is None or plan.mechanism is not self.mechanism:
                plan = self._plan = _Plan(self.mechanism)
            # Failed joints: the float path only (J W in floats, _masked_config); larger
            # arms and fewer than three healthy joints take the general path.
            if plan.ok and (failed is None or plan.n <= self.float_max_n):
                start = time.perf_counter()
                cached, self._config = self._config, None  # stored again only by a complete step
                try:
                    fused = self._fused_floats if plan.n <= self.float_max_n else self._fused_numpy
                    out = fused(target, dt, start, plan, cached)
                except (ArithmeticError, ValueError):
                    out = None  # the general path meets the same condition and reports it
                if out is not None:
                    return self._with_null_space_velocity(out, target)
        return self._with_null_space_velocity(super().step(target, dt), target)

    def _with_null_space_velocity(self, out, target):
        """``out`` with ‖(I − J⁺J) q̇‖ (rad/s) at its setpoint: the self-motion k·(I − J⁺J)∇Φ
        the step commands (= ‖(I − J⁺J) z‖, as N J⁺ = 0 and N² = N; after the speed scaling).

        N is a projector, so ‖N q̇‖² = q̇ᵀq̇ − (J q̇)ᵀ (J Jᵀ)⁻¹ (J q̇): one pass over the joints in
        floats (J of a serial chain from its lever arms; W J for failed joints)."""
        if not (self.gain > 0.0 and out.has_setpoint and not out.held):
            return out
        q, v = out.q.tolist(), out.qd.tolist()
        if self._failed is not None:
            wts = self._failed.weights.tolist()
            v_task = [x * w for x, w in zip(v, wts)]      # J W q̇ with the failed columns zeroed
        else:
            v_task = v
        mech = self.mechanism
        if isinstance(mech, SerialChain):
            # lever arms J = [−Σ_{k≥i} l_k sin φ_k ; Σ_{k≥i} l_k cos φ_k], φ_k = q_0 + … + q_k
            sx, cx, phi = [], [], 0.0
            for lk, qk in zip(mech.lengths.tolist(), q):
                phi += qk
                sx.append(lk * math.sin(phi))
                cx.append(lk * math.cos(phi))
            r0, r1, a, b = [0.0] * len(q), [0.0] * len(q), 0.0, 0.0
            for i in range(len(q) - 1, -1, -1):
                a += sx[i]
                b += cx[i]
                r0[i], r1[i] = -a, b
        else:
            r0, r1 = mech.jacobian(out.q).tolist()
        w = self._failed.weights.tolist() if self._failed is not None else [1.0] * len(q)
        g00 = g01 = g11 = u0 = u1 = nn = j0 = j1 = j2 = 0.0
        for x, y, wi, vi in zip(r0, r1, w, v_task):
            x, y = x * wi, y * wi
            g00 += x * x
            g01 += x * y
            g11 += y * y
            u0 += x * wi
            u1 += y * wi
            nn += wi * wi
            j0 += x * vi
            j1 += y * vi
            j2 += wi * vi
        if self.uses_posture(target):
            y = _solve_gram([[g00, g01, u0], [g01, g11, u1], [u0, u1, nn]], [j0, j1, j2])
            jy = None if y is None else j0 * y[0] + j1 * y[1] + j2 * y[2]
        else:
            y = _solve_gram([[g00, g01], [g01, g11]], [j0, j1])
            jy = None if y is None else j0 * y[0] + j1 * y[1]
        # J Jᵀ singular: J⁺J undefined at this setpoint
        out.null_space_velocity = _NAN if jy is None else math.sqrt(max(sum(x * x for x in v) - jy, 0.0))
        return out

    def _task_solve(self, posture, target, phi_n, e0, e1, g00, g01, g11, u0, u1, n, eps, damp):
        """(J Jᵀ + λ²I)⁻¹ applied to the pose error, from the Gram entries of either fused
        path: ``(S, λ², a0, a1, a2, |err|²)`` with S the factor to reuse, or None when singular."""
        if posture:
            e2 = math.remainder(target.phi - phi_n, _TWO_PI)
            lam2 = self._damping_squared_3(g00, g01, g11, u0, u1, n)
            S = _schur3(g00, g01, g11, u0, u1, n, lam2)
            if S is None:
                return None
            a0, a1, a2 = _solve3(S, e0, e1, e2)
            return S, lam2, a0, a1, a2, e0 * e0 + e1 * e1 + e2 * e2
        S = _inverse2_damped(g00, g01, g11, eps, damp)
        if S is None:
            return None
        lam2, i00, i01, i11 = S
        return S, lam2, i00 * e0 + i01 * e1, i01 * e0 + i11 * e1, 0.0, e0 * e0 + e1 * e1

    def _gram_factor(self, posture, g00, g01, g11, u0, u1, n, eps, damp):
        """The factor of the damped Gram matrix the fused steps solve with: :func:`_schur3`
        with the posture row, else :func:`_inverse2_damped`; None where singular."""
        if posture:
            return _schur3(g00, g01, g11, u0, u1, n, self._damping_squared_3(g00, g01, g11, u0, u1, n))
        return _inverse2_damped(g00, g01, g11, eps, damp)

    def _damping_squared_3(self, g00, g01, g11, u0, u1, n):
        """:meth:`_damping_squared` of the posture Gram matrix ``[[G, u], [uᵀ, n]]``."""
        eps = self.singular_epsilon
        if eps <= 0.0:
            return 0.0
        # λ_min > ε² exactly when the matrix minus ε² I is positive definite (Schur
        # complement of the posture row); only otherwise is the eigenvalue needed.
        e = eps * eps
        h = n - e
        if h > 0.0:
            s00 = g00 - e - u0 * u0 / h
            s01 = g01 - u0 * u1 / h
            s11 = g11 - e - u1 * u1 / h
            if s00 > 0.0 and s00 * s11 - s01 * s01 > 0.0:
                return 0.0
        return self._damping_squared(np.array([[g00, g01, u0], [g01, g11, u1], [u0, u1, float(n)]]))

    def _failed_weights(self):
        """(diag(W) as a list, the healthy count) of the current failures, kept until they change."""
        kept = self._weights_of
        if kept is None or kept[0] is not self._failed:
            kept = self._weights_of = (self._failed, self._failed.weights.tolist(), self._failed.healthy_count)
        return kept[1], kept[2]

    def _fused_target(self, target, dt):
        """The target as floats ``(x, y, ẋ, ẏ, ẍ, ÿ)``; None where the general path must decide."""
        if not (dt > 0.0 and math.isfinite(dt)):
            return None
        x, y = target.x.tolist()
        xd, yd = target.xd.tolist()
        xdd, ydd = target.xdd.tolist()
        if type(target) is CartesianSample:  # CartesianSample.is_finite: the same sum, in the same order
            if not math.isfinite((x + y) + (xd + yd) + (xdd + ydd) + target.phi + target.phid + target.phidd):
                return None
        elif not target.is_finite():
            return None
        return x, y, xd, yd, xdd, ydd

    def _fused_gradient(self, C):
        """∇Φ at the previous setpoint (a list, from its configuration C); None for k = 0."""
        if self.gain <= 0.0:
            return None
        kind = type(self.objective)
        if kind is Manipulability or kind is PostureManipulability:
            _, _, _, rx, ry, g00, g01, g11, u0, u1, _ = C
            return serial_gradient_lists(rx, ry, kind is PostureManipulability, (g11, g00, -g01, u1, -u0))
        return self.objective.gradient(self.mechanism, self.q).tolist()

    def _fused_report(self, target, start, q, qd, qdd, params, w, w_p, cond, damped, at_limit):
        """State update and the ResolverStep, as the base class makes them."""
        status, text = (ResolverStatus.NEAR_SINGULAR, "damped least squares near a singularity") if damped \
            else (ResolverStatus.OK, "ok")
        status, text = self._final_status(status, text, at_limit, cond)
        value = self._reported_value(q, w, w_p)
        obj = self.objective
        self.q, self.qd = q, qd
        self._last_index = target.index
        return ResolverStep(q=q, qd=qd, qdd=qdd, objective=obj.name, objective_value=value,
                            w=w, w_p=w_p, tau=_NAN, condition_number=cond, redundant_parameters=params,
                            iterations=self.newton_iterations, solve_time=time.perf_counter() - start,
                            status=status, status_text=text, index=target.index, t=target.t)

    # Both fused steps follow _solve and the base class line by line: pass 1 at the previous
    # setpoint (Newton correction + k dt N ∇Φ, one solve for both right-hand sides), the
    # further Newton passes, the reach test on the last pass's error, then at the final q the
    # indices and q̇ = q̇_null + Jᵀ G⁻¹ (ẋ − J q̇_null), q̈ = q̈_null + Jᵀ G⁻¹ (ẍ − J̇q̇ − J q̈_null)
    # with one (damped) G for both, the speed scaling, the limits and the status. J = [−r_y; r_x].
    #
    # Finite output, as base.step demands: the last configuration's G is finite (a NaN makes
    # its solve fail, an infinity makes α NaN), hence so are φ, q and J; q̈ is checked by its
    # sum and q̇ through q̈_null (floats) or J̇q̇ (numpy). An overflowing sum only sends the
    # step to the general path.

    def _fused_floats(self, target, dt, start, plan, cached):
        """The step in plain floats (small n); None where the general path must run."""
        tgt = self._fused_target(target, dt)
        if tgt is None:
            return None
        tx, ty, txd, tyd, txdd, tydd = tgt
        L, n = plan.lengths, plan.n
        posture = n >= 3 and bool(target.phi_specified)
        eps, damp, gain = self.singular_epsilon, self.damping, self.gain
        kdt = gain * dt
        q = self.q.tolist()
        C = cached[1] if cached is not None and cached[2] is plan and cached[0] == q else _config_floats(L, q)
        g = self._fused_gradient(C)
        # Failed joints (J W, as _mask): the gradient from the whole arm's J, then W ∇Φ; the
        # solves on the masked configuration with n the healthy count; the end effector
        # from the whole arm (r_x[0], r_y[0] before masking).
        wts, nt = None, n
        if self._failed is not None:
            wts, nt = self._failed_weights()
        if wts is not None and g is not None:
            g = [gi * wi for gi, wi in zip(g, wts)]
        for it in range(self.newton_iterations):
            if it:
                C = _config_floats(L, q)
            e0 = tx - (plan.bx + C[3][0])
            e1 = ty - (plan.by + C[4][0])
            phi_n, _, _, rx, ry, g00, g01, g11, u0, u1, _ = C if wts is None else _masked_config(C, wts)
            solved = self._task_solve(posture, target, phi_n, e0, e1, g00, g01, g11, u0, u1, nt, eps, damp)
            if solved is None:
                return None
            S, lam2, a0, a1, a2, err2 = solved
            if it == 0 and g is not None:
                r0 = -sum(map(mul, ry, g))
                r1 = sum(map(mul, rx, g))
                if posture:
                    z0, z1, z2 = _solve3(S, r0, r1, sum(g))
                    a0, a1, a2 = a0 - kdt * z0, a1 - kdt * z1, a2 - kdt * z2
                else:
                    _, i00, i01, i11 = S
                    a0 -= kdt * (i00 * r0 + i01 * r1)
                    a1 -= kdt * (i01 * r0 + i11 * r1)
                if wts is None:
                    q = [qi + ((a1 * x - a0 * y + a2) + kdt * gi) for qi, x, y, gi in zip(q, rx, ry, g)]
                else:   # the posture row of J W is W 1
                    q = [qi + ((a1 * x - a0 * y + a2 * wi) + kdt * gi) for qi, x, y, gi, wi in zip(q, rx, ry, g, wts)]
            elif wts is None:
                q = [qi + (a1 * x - a0 * y + a2) for qi, x, y in zip(q, rx, ry)]
            else:
                q = [qi + (a1 * x - a0 * y + a2 * wi) for qi, x, y, wi in zip(q, rx, ry, wts)]
            damped = bool(lam2)
        if not math.sqrt(err2) <= plan.tolerance:
            return None  # out of reach: the general path holds and says so
        C = _config_floats(L, q)
        M = C if wts is None else _masked_config(C, wts)
        _, _, _, _, _, g00, g01, g11, u0, u1, phis = M
        w, w_p, cond = _indices(g00, g01, g11, u0, u1, nt)
        S = self._gram_factor(posture, g00, g01, g11, u0, u1, nt, eps, damp)
        if S is None:
            return None
        rates = serial_rates(L, M, S, posture, None if g is None else [gain * gi for gi in g], self.qd.tolist(),
                             target, txd, tyd, txdd, tydd, dt, wts)
        if rates is None:
            return None
        qd, at_limit = serial_limits(plan, q, rates[0], self._speed_limited)
        qdd = rates[1]
        Q = np.array((q, qd, qdd, phis))  # one conversion; the step's arrays are its rows
        out = self._fused_report(target, start, Q[0], Q[1], Q[2], Q[3, 2:], w, w_p, cond, damped, at_limit)
        self._config = (q, C, plan)
        return out

    def _fused_numpy(self, target, dt, start, plan, cached):
        """The step on numpy arrays (larger n); None where the general path must run.

        The plan's work array B (5, n) holds, joints last to first, ``J`` (rows 0, 1),
        ``1ᵀ``, ``∇Φ`` (at the previous setpoint) and ``q̇_prev``: one ``B Bᵀ`` per
        configuration gives the Gram matrix, ``u = J 1``, ``J ∇Φ`` and ``J q̇_prev``, and
        ``c @ B[:, ::-1]`` any combination ``J_pᵀ α + c₃ ∇Φ + c₄ q̇_prev``, so

            q̇ = J_pᵀ α + k ∇Φ,    q̈ = (q̇ − q̇_prev)/dt + J_pᵀ α' = J_pᵀ (α/dt + α') + (k/dt) ∇Φ − q̇_prev/dt

        are one call each, with ``J_p q̈_null = (J_p J_pᵀ α + k J_p∇Φ − J_p q̇_prev)/dt`` in floats.
        """
        tgt = self._fused_target(target, dt)
        if tgt is None:
            return None
        tx, ty, txd, tyd, txdd, tydd = tgt
        n = plan.n
        posture = n >= 3 and bool(target.phi_specified)
        eps, damp, gain = self.singular_epsilon, self.damping, self.gain
        kdt = gain * dt
        q = self.q
        if cached is not None and cached[2] == plan.stamp and cached[0] == q.tobytes():
            C = cached[1]
        else:
            C = _config_numpy(plan, q)
        B, Bt, Bt4, vec, vec4 = plan.B, plan.Bt, plan.Bt4, plan.vec, plan.vec4
        with_g = self._fused_gradient_into(plan)
        B[4] = self.qd[::-1]
        for it in range(self.newton_iterations):
            if it:
                C = _config_numpy(plan, q)
            phi_n, g00, g01, g11, u0, u1, x, y, _, _, _, _, _, _ = C
            e0, e1 = tx - x, ty - y
            solved = self._task_solve(posture, target, phi_n, e0, e1, g00, g01, g11, u0, u1, n, eps, damp)
            if solved is None:
                return None
            S, lam2, a0, a1, a2, err2 = solved
            if it == 0 and with_g:
                r0, r1, r2 = (plan.B3 @ B[3]).tolist()  # (J ∇Φ, Σ∇Φ)
                if posture:
                    z0, z1, z2 = _solve3(S, r0, r1, r2)
                    a0, a1, a2 = a0 - kdt * z0, a1 - kdt * z1, a2 - kdt * z2
                else:
                    _, i00, i01, i11 = S
                    a0 -= kdt * (i00 * r0 + i01 * r1)
                    a1 -= kdt * (i01 * r0 + i11 * r1)
                vec4[:] = (a0, a1, a2, kdt)
            else:
                vec4[:] = (a0, a1, a2, 0.0)
            q = q + vec4 @ Bt4
            damped = bool(lam2)
        if not math.sqrt(err2) <= plan.tolerance:
            return None  # out of reach: the general path holds and says so
        C = _config_numpy(plan, q)
        _, g00, g01, g11, u0, u1, _, _, r0, r1, r2, p0, p1, p2 = C  # r = J_p ∇Φ, p = J_p q̇_prev
        phi = plan.phi
        w, w_p, cond = _indices(g00, g01, g11, u0, u1, n)
        S = self._gram_factor(posture, g00, g01, g11, u0, u1, n, eps, damp)
        if S is None:
            return None
        k = gain if with_g else 0.0
        kr0, kr1, kr2 = k * r0, k * r1, k * r2  # J_p q̇_null
        if posture:
            a0, a1, a2 = _solve3(S, txd - kr0, tyd - kr1, target.phid - kr2)
            # J_p q̇ = J_p J_pᵀ α + J_p q̇_null (undamped Gram matrix)
            v0 = g00 * a0 + g01 * a1 + u0 * a2 + kr0
            v1 = g01 * a0 + g11 * a1 + u1 * a2 + kr1
            v2 = u0 * a0 + u1 * a1 + n * a2 + kr2
        else:
            _, i00, i01, i11 = S
            e0, e1 = txd - kr0, tyd - kr1
            a0, a1, a2 = i00 * e0 + i01 * e1, i01 * e0 + i11 * e1, 0.0
            v0 = g00 * a0 + g01 * a1 + kr0
            v1 = g01 * a0 + g11 * a1 + kr1
            v2 = 0.0
        vec4[:] = (a0, a1, a2, k)
        qd = vec4 @ Bt4
        om = _accumulate(qd)
        om *= om
        sy, cx = (plan.E @ om).tolist()  # Σ ω² (−L sin φ), Σ ω² L cos φ:  J̇q̇ = (−cx, sy)
        # ẍ − J̇q̇ − J_p q̈_null, J_p q̈_null = (J_p q̇ − J_p q̇_prev)/dt
        e0 = txdd + cx - (v0 - p0) / dt
        e1 = tydd - sy - (v1 - p1) / dt
        if posture:
            b0, b1, b2 = _solve3(S, e0, e1, target.phidd - (v2 - p2) / dt)
        else:
            b0, b1, b2 = i00 * e0 + i01 * e1, i01 * e0 + i11 * e1, 0.0
        vec[:] = (a0 / dt + b0, a1 / dt + b1, a2 / dt + b2, k / dt, -1.0 / dt)
        qdd = vec @ Bt
        # Finite: sy, cx include every q̇_i (E has no zero column), q̈ is summed.
        if not math.isfinite(_sum(qdd) + sy + cx):
            return None
        ratio = 0.0
        if self._speed_limited:
            ratio = float(np.max(np.abs(qd) / plan.qd_max))
            if ratio > 1.0:
                qd = qd / ratio
        out = self._fused_report(target, start, q, qd, qdd, phi[2:], w, w_p, cond, damped,
                                 ratio > 1.0 or not plan.within_limits(q))
        self._config = (q.tobytes(), C, plan.stamp)
        return out

    def _fused_gradient_into(self, plan):
        """∇Φ at the previous setpoint into B[3] (last joint first); False for k = 0."""
        B = plan.B
        if self.gain <= 0.0:
            B[3] = 0.0
            return False
        kind = type(self.objective)
        if kind is Manipulability:
            serial_gradient_reversed(plan.B2, False, plan.B3row, plan.gradient_work[0])
        elif kind is PostureManipulability:
            serial_gradient_reversed(plan.B2, True, plan.B3row, plan.gradient_work[1])
        else:
            B[3] = self.objective.gradient(self.mechanism, self.q)[::-1]
        return True


_accumulate = np.add.accumulate  # np.cumsum without its dispatch overhead


_sum = np.add.reduce
_STAMPS = itertools.count(1)
_max = np.maximum.reduce
_min = np.minimum.reduce


class _Plan:
    """A serial chain's constants and work arrays for the fused step (``ok`` False: not a
    plain SerialChain)."""

    def __init__(self, mechanism):
        self.mechanism = mechanism
        self.ok = type(mechanism) is SerialChain
        if not self.ok:
            return
        m = mechanism
        n = self.n = m.n
        self.lengths = m.lengths.tolist()
        self.LL = np.stack((-m.lengths, m.lengths))  # (sin φ, cos φ) · LL = (−L sin φ, L cos φ)
        self.bx, self.by = m.base.tolist()
        self.tolerance = 1e-3 * max(m.reach, 1e-9)
        self.q_min, self.q_max = m.q_min.tolist(), m.q_max.tolist()
        self.qd_max, self.qd_max_list = m.qd_max, m.qd_max.tolist()
        lo, hi = min(self.q_min), max(self.q_max)
        self.uniform_limits = lo == max(self.q_min) and hi == min(self.q_max)  # the same for every joint
        self.lo, self.hi = lo, hi
        self.limit_sign, self.limits = np.array([[-1.0], [1.0]]), np.stack((-m.q_min, m.q_max))
        # Work arrays of _config_numpy: E = (−L sin φ, L cos φ) and B (see _fused_numpy).
        # One set is enough: a step reads a configuration only before computing
        # the next; ``stamp`` counts them so a kept configuration is known to be current.
        self.E = np.empty((2, n))
        self.E0, self.E1, self.Er = self.E[0], self.E[1], self.E[:, ::-1]
        self.B = np.zeros((5, n))
        self.B2, self.BT, self.B3row = self.B[:2], self.B.T, self.B[3]
        self.gradient_work = (SerialGradientWork(n, False), SerialGradientWork(n, True))
        self.last0, self.last1 = n - 1, 2 * n - 1  # flat indices of B[0, n-1], B[1, n-1]
        self.B[2] = 1.0
        self.B3 = self.B[:3]
        self.Bt = self.B[:, ::-1]
        self.phi = None
        self.Bt4 = self.Bt[:4]
        self.vec = np.empty(5)
        self.vec4 = self.vec[:4]
        self.stamp = 0
        self.lengths_array = m.lengths
        self.kernel = _config_kernel() if n > 12 else None  # n <= 12 takes the plain-float path

    def within_limits(self, q):
        """SerialChain.within_limits with one or two numpy calls."""
        if self.uniform_limits:
            if self.lo == -self.hi:
                return _max(abs(q)) <= self.hi
            return _min(q) >= self.lo and _max(q) <= self.hi
        return bool((self.limit_sign * q <= self.limits).all())  # (−q, q) <= (−q_min, q_max)


def serial_rates(L, C, S, posture, qd_null, qd_prev, target, txd, tyd, txdd, tydd, dt, weights=None):
    """The base class's task-consistent rates of a serial chain in plain floats:
    q̇ = q̇_null + J_pᵀ α with G α = ẋ − J_p q̇_null, then q̈ = q̈_null + J_pᵀ α' with
    G α' = ẍ − J̇q̇ − J_p q̈_null and q̈_null = (q̇ − q̇_prev)/dt (RedundancyResolver.
    _task_consistent_rates), one G for both.

    ``L`` the link lengths, ``C`` the configuration (:func:`_config_floats`), ``S`` the
    factor of the (damped) Gram matrix (:func:`_schur3` for a posture task, else
    :func:`_inverse2_damped`), ``qd_null`` a list or None (zero), ``qd_prev`` the previous
    q̇ (a list), the target's rates as floats (``target`` gives φ̇, φ̈). Returns the lists
    (q̇, q̈), or None where q̈ is not finite (the general path decides then).

    Failed joints: ``C`` masked (:func:`_masked_config`) and ``weights`` diag(W) as a list,
    so that the posture row is W 1 and q̈_null = W (q̇ − q̇_prev)/dt, as in the base class.
    ``None`` (every joint healthy) weighs each joint 1.0, which changes no bit of the result
    (x · 1.0 = x exactly): one loop serves both.
    """
    wts = [1.0] * len(L) if weights is None else weights
    _, cs, sn, rx, ry, _, _, _, _, _, _ = C
    if qd_null is not None:
        qd = qd_null
        e0 = txd + sum(map(mul, ry, qd))
        e1 = tyd - sum(map(mul, rx, qd))
        e2 = target.phid - sum(map(mul, wts, qd)) if posture else 0.0
    else:
        qd = [0.0] * len(rx)
        e0, e1, e2 = txd, tyd, target.phid
    if posture:
        a0, a1, a2 = _solve3(S, e0, e1, e2)
    else:
        _, i00, i01, i11 = S
        a0, a1, a2 = i00 * e0 + i01 * e1, i01 * e0 + i11 * e1, 0.0
    qd = [v + (a1 * x - a0 * y + a2 * wi) for v, x, y, wi in zip(qd, rx, ry, wts)]
    qdd = []
    jx = jy = om = r0 = r1 = r2 = 0.0
    for v, p, x, y, li, c, sv, wi in zip(qd, qd_prev, rx, ry, L, cs, sn, wts):
        dn = (v - p) / dt * wi
        qdd.append(dn)
        r0 += y * dn
        r1 += x * dn
        r2 += dn
        om += v
        w2 = om * om * li
        jx += w2 * c
        jy += w2 * sv
    e0 = txdd + jx + r0
    e1 = tydd + jy - r1
    if posture:
        a0, a1, a2 = _solve3(S, e0, e1, target.phidd - r2)
    else:
        a0, a1, a2 = i00 * e0 + i01 * e1, i01 * e0 + i11 * e1, 0.0
    qdd = [v + (a1 * x - a0 * y + a2 * wi) for v, x, y, wi in zip(qdd, rx, ry, wts)]
    if not math.isfinite(sum(qdd)):
        return None
    return qd, qdd


def _masked_config(C, wts):
    """:func:`_config_floats` of J W (the failed joints' columns zeroed): r_x, r_y, G and
    u = J W 1 masked; φ, its cosines and sines (J̇q̇, the end effector's angle) kept."""
    phi_n, cs, sn, rx, ry, _, _, _, _, _, phis = C
    rx = [x * w for x, w in zip(rx, wts)]
    ry = [y * w for y, w in zip(ry, wts)]
    sxx = sum(map(mul, rx, rx))
    syy = sum(map(mul, ry, ry))
    sxy = sum(map(mul, rx, ry))
    return phi_n, cs, sn, rx, ry, syy, -sxy, sxx, -sum(ry), sum(rx), phis


def serial_limits(plan, q, qd, speed_limited):
    """The base class's limits in plain floats: q̇ scaled as a whole to the joint-speed
    limits, and whether a joint is at a speed or position limit. Returns (q̇, at_limit)."""
    ratio = 0.0
    if speed_limited:
        ratio = max([abs(v) / m for v, m in zip(qd, plan.qd_max_list)])
        if ratio > 1.0:
            qd = [v / ratio for v in qd]
    at_limit = ratio > 1.0
    if not at_limit:
        for v, lo, hi in zip(q, plan.q_min, plan.q_max):
            if not (v >= lo and v <= hi):
                at_limit = True
                break
    return qd, at_limit


def _config_floats(L, q, cos=math.cos, sin=math.sin):
    """Everything the step needs at q, in floats: ``(φ_n, cos φ, sin φ, r_x, r_y, G00, G01,
    G11, u0, u1, φ)`` with J = [−r_y; r_x], G = J Jᵀ and u = J 1."""
    phis = list(accumulate(q))
    cs = list(map(cos, phis))
    sn = list(map(sin, phis))
    n = len(phis)
    rx = [0.0] * n
    ry = [0.0] * n
    ax = ay = sxx = syy = sxy = ux = uy = 0.0
    for j in range(n - 1, -1, -1):
        ax += L[j] * cs[j]
        ay += L[j] * sn[j]
        rx[j] = ax
        ry[j] = ay
        sxx += ax * ax
        syy += ay * ay
        sxy += ax * ay
        ux += ax
        uy += ay
    return phis[-1], cs, sn, rx, ry, syy, -sxy, sxx, -uy, ux, phis


def _config_kernel():
    """The compiled configuration pass, or None without numba (imported once)."""
    global _CONFIG_KERNEL
    if _CONFIG_KERNEL is False:
        try:
            from ._config_kernel import config_into
        except ImportError:
            config_into = None
        _CONFIG_KERNEL = config_into
    return _CONFIG_KERNEL


_CONFIG_KERNEL = False  # not imported yet


def _config_numpy(plan, q, sin=np.sin, cos=np.cos):
    """Everything the step needs at q (see :func:`_config_numpy_calls`): the compiled pass
    (``_config_kernel.config_into``, same sums, ~1.5 µs) when numba is there."""
    kernel = plan.kernel
    if kernel is not None:
        phi = plan.phi = np.empty(plan.n)  # a new array: the step reports φ[2:]
        C = kernel(q, plan.lengths_array, plan.bx, plan.by, plan.E, plan.B, phi)
        plan.stamp = next(_STAMPS)
        return C
    return _config_numpy_calls(plan, q, sin, cos)


def _config_numpy_calls(plan, q, sin=np.sin, cos=np.cos):
    """Everything the step needs at q into the plan's work arrays (φ, E, B[:2]); returns
    ``(φ_n, G00, G01, G11, u0, u1, x, y, r0, r1, r2, p0, p1, p2)`` with G = J Jᵀ, u = J 1,
    (x, y) the end effector, r = (J ∇Φ, Σ∇Φ) and p = (J q̇_prev, Σq̇_prev) from B[3] and B[4]."""
    E, B = plan.E, plan.B
    phi = plan.phi = _accumulate(q)  # a new array: the step reports φ[2:]
    sin(phi, out=plan.E0)
    cos(phi, out=plan.E1)
    E *= plan.LL
    _accumulate(plan.Er, axis=1, out=plan.B2)  # the sums of SerialChain.jacobian
    (g00, g01, u0, r0, p0), (_, g11, u1, r1, p1), (_, _, _, r2, p2), _, _ = (B @ plan.BT).tolist()
    plan.stamp = next(_STAMPS)
    # end effector: x = base_x + J[1, 0], y = base_y − J[0, 0]; φ_n
    return (phi.item(plan.last0), g00, g01, g11, u0, u1, plan.bx + B.item(plan.last1),
            plan.by - B.item(plan.last0), r0, r1, r2, p0, p1, p2)


def _indices(a, b, d, u0, u1, n, sqrt=math.sqrt):
    """w, w_p, cond(J) from G = [[a, b], [b, d]] and u = J 1 (RedundancyResolver._indices)."""
    det = a * d - b * b
    w = sqrt(det) if det > 0.0 else 0.0
    disc = (a - d) * (a - d) + 4.0 * b * b
    disc = sqrt(disc) if disc > 0.0 else 0.0
    lmax, lmin = 0.5 * (a + d + disc), 0.5 * (a + d - disc)
    cond = _INF if lmin <= 1e-300 * (lmax if lmax > 1.0 else 1.0) else sqrt(lmax / lmin)
    if n < 3:
        return w, 0.0, cond
    c = b - u0 * u1 / n
    det = n * ((a - u0 * u0 / n) * (d - u1 * u1 / n) - c * c)
    return w, sqrt(det) if det > 0.0 else 0.0, cond


def _inverse2_damped(a, b, d, eps, damping):
    """``(λ², i00, i01, i11)``: GradientProjectionResolver._damping_squared of G = [[a, b],
    [b, d]] and (G + λ² I)⁻¹ written out as in ``_solve_small``; None where that uses pinv."""
    lam2 = 0.0
    if eps > 0.0:
        lam_min = 0.5 * (a + d - math.hypot(a - d, 2.0 * b))
        smin = math.sqrt(lam_min) if lam_min > 0.0 else 0.0
        if smin < eps:
            lam2 = (1.0 - (smin / eps) ** 2) * damping ** 2
            a += lam2
            d += lam2
    det = a * d - b * b
    if abs(det) > 1e-24 * max(a * d, 1e-300):
        return lam2, d / det, -b / det, a / det
    return None


def _schur3(a, b, d, u0, u1, n, lam2):
    """Factor of ``[[G, u], [uᵀ, n]] + λ² I`` for :func:`_solve3`: the Schur complement of
    the posture row (pivot n + λ², the SPD elimination is stable), None where singular."""
    h = n + lam2
    s00 = a + lam2 - u0 * u0 / h
    s01 = b - u0 * u1 / h
    s11 = d + lam2 - u1 * u1 / h
    det = s00 * s11 - s01 * s01
    if not abs(det) > 1e-24 * max(s00 * s11, 1e-300):
        return None
    return h, s11 / det, -s01 / det, s00 / det, u0, u1


def _solve3(S, r0, r1, r2):
    """The 3×3 solve with the :func:`_schur3` factor."""
    h, i00, i01, i11, u0, u1 = S
    z = r2 / h
    t0 = r0 - u0 * z
    t1 = r1 - u1 * z
    y0 = i00 * t0 + i01 * t1
    y1 = i01 * t0 + i11 * t1
    return y0, y1, (r2 - u0 * y0 - u1 * y1) / h


def _solve_gram(G, b):
    """G⁻¹ b for a 2×2 or 3×3 symmetric G (lists), by Cramer's rule; None when singular."""
    if len(G) == 2:
        (a, c), (_, d) = G
        det = a * d - c * c
        if not abs(det) > 1e-24 * max(a * d, 1e-300):
            return None
        return [(d * b[0] - c * b[1]) / det, (a * b[1] - c * b[0]) / det]
    (a, d, e), (_, f, g), (_, _, h) = G                  # [[a d e] [d f g] [e g h]]
    c0, c1, c2 = f * h - g * g, e * g - d * h, d * g - e * f
    det = a * c0 + d * c1 + e * c2
    if not abs(det) > 1e-24 * max(abs(a * f * h), 1e-300):
        return None
    c3, c4, c5 = a * h - e * e, d * e - a * g, a * f - d * d
    return [(c0 * b[0] + c1 * b[1] + c2 * b[2]) / det, (c1 * b[0] + c3 * b[1] + c4 * b[2]) / det,
            (c2 * b[0] + c4 * b[1] + c5 * b[2]) / det]
