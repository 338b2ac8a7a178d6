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

The self-motion is a gradient step of length k·dt along the task manifold, so it has a
step-size limit like any gradient ascent: linearised, the setpoint map multiplies a
deviation along the manifold's most curved direction by ``1 − k·dt·μ``, with μ the largest
curvature of −Φ there (the Hessian of the Lagrangian Φ − λᵀ(x(q) − x_d) on the null
space); stable while **k·dt·μ < 2**. Measured (``bench/hyper_stability.py --resolver-gains``):
on a uniform 1000-link arm at the start of trajectory B, w = 13.6 and μ ≈ 700, so the map's
eigenvalue is −2.49 at k = 5 (the reference diverges in 15 periods), −1.09 at k = 3; at
k = 2.5 the largest |eigenvalue| is 1.000 (directions along which w is flat; the curved one
is at 1 − 2.5·10⁻³·700 ≈ −0.74): k < 2.9 at dt = 1 ms. At n = 500 the eigenvalues stay in
[0, 1] at k = 5. :func:`self_motion_multiplier` measures the map's dominant eigenvalue λ at a
configuration (power iteration, 2 steps per iteration: 34 ms at n = 1000), and
:func:`redlink.scenario.check_self_motion_gain` refuses a gain with λ < −1 at the start
configuration, and at a run-time change, naming the largest stable one, 2k / (1 − λ).

Failed joints (:meth:`~redlink.redundancy.base.RedundancyResolver.set_failed_joints`):
J is replaced by ``J W`` (failed columns zeroed) and ∇Φ by ``W ∇Φ`` in every pass, so the
task and the self-motion use the remaining joints only and the failed joints keep their
angles (:mod:`redlink.redundancy.failures`).

Serial chains (:class:`~redlink.mechanisms.serial_chain.SerialChain`, at least three
healthy joints): :meth:`GradientProjectionResolver.step` runs the same algorithm as
:meth:`~GradientProjectionResolver._solve` plus the base class in one compiled call
(:func:`redlink.redundancy.serial_kernels.gradient_projection_step`; tested equal to the
general path to ~1e-12 along paths, with and without posture, damped or not, with failed
joints). Anything out of the ordinary — another mechanism, an invalid or unreachable
target, an exactly singular Gram matrix, a non-finite value — runs the general path
instead, from the same unchanged state, so holds and their reports are the general path's own.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..validation import finite_float
from ..mechanisms.serial_chain import SerialChain
from ..objectives.manipulability import Manipulability, PostureManipulability
from . import serial_kernels as sk
from .base import RESOLVERS, RedundancyResolver, ResolverStatus, ResolverStep, solve_small

#: Objectives whose analytic gradient can reuse the Jacobian already computed.
_JACOBIAN_GRADIENTS = (Manipulability, PostureManipulability)

_NAN = float("nan")
#: The kernel's objective codes (∇Φ computed inside it), others give ∇Φ themselves.
_KINDS = {Manipulability: sk.MANIPULABILITY, PostureManipulability: sk.POSTURE_MANIPULABILITY}


def self_motion_multiplier(resolver, q, target, dt: float, iterations: int = 60, eps: float = 1e-7,
                           seed: int = 0) -> float:
    """The dominant eigenvalue λ of the setpoint map ``q ↦ step(target, dt).q`` at ``q``.

    Power iteration on central differences of one step from ``resolver.reset(q ± eps v)``
    (the resolver is a probe: its state is overwritten); λ is signed by the Rayleigh
    quotient. Along the task manifold λ = 1 − k·dt·μ for the most curved direction
    (module docstring): the self-motion is stable while λ > −1; directions where Φ is flat
    give λ ≈ 1. One eigenvalue that stands out (an unstable one below −1 against the flat
    directions' ≈ 1) is found to 1e-4 in 60 iterations; where they crowd below 1 the result
    is one of them, which is all a stability check needs. Deterministic (``seed``).

    A step the resolver refuses (it holds its setpoint: with a gain far too large the
    self-motion alone leaves the task faster than the Newton steps bring it back) would
    make the map look like the identity; it gives ``-inf`` instead, as a non-finite one does.
    """
    q = np.asarray(q, dtype=float)
    v = np.random.default_rng(seed).standard_normal(q.shape[0])
    v /= np.linalg.norm(v)
    lam = 0.0

    def step(x):
        """The setpoint from ``x``, or None where the resolver holds instead."""
        resolver.reset(x)
        out = resolver.step(target, dt)
        return None if out.held or not out.has_setpoint else out.q

    if step(q) is None:
        return -math.inf
    for _ in range(iterations):
        ahead, behind = step(q + eps * v), step(q - eps * v)
        if ahead is None or behind is None:
            return -math.inf
        w = (ahead - behind) / (2.0 * eps)
        size = float(np.linalg.norm(w))
        if size == 0.0:
            return 0.0
        if not math.isfinite(size):       # a map that blows up is no stable one
            return -math.inf
        lam = math.copysign(size, float(w @ v))
        v = w / size
    return lam


def damping_squared(G: np.ndarray, damping: float, singular_epsilon: float) -> float:
    """λ² of the damped least-squares inverse Jᵀ(J Jᵀ + λ² I)⁻¹ for the Gram matrix G = J Jᵀ:
    ``λ² = (1 − (σ_min/ε)²) · damping²`` when the smallest singular value σ_min = sqrt(λ_min(G))
    of J is below ε = ``singular_epsilon``, else 0 (Nakamura & Hanafusa 1986; ε <= 0: never)."""
    if singular_epsilon <= 0.0:
        return 0.0
    if G.shape[0] == 2:
        lam_min = 0.5 * (G[0, 0] + G[1, 1] - math.hypot(G[0, 0] - G[1, 1], 2.0 * G[0, 1]))
    else:
        lam_min = float(np.linalg.eigvalsh(G)[0])
    smin = math.sqrt(max(lam_min, 0.0))
    if smin >= singular_epsilon:
        return 0.0
    return (1.0 - (smin / singular_epsilon) ** 2) * damping ** 2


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
    limits_by_redundancy = True
    native_failed_joints = True
    #: Use the compiled step for serial chains (False: always the general path, to compare).
    fast_path = True
    #: The serial-chain step (tests run its interpreted twin, ``redlink.jit.python(kernel)``).
    kernel = staticmethod(sk.gradient_projection_step)

    def __init__(self, mechanism, objective, gain: float = 1.0, damping: float = 0.01,
                 singular_epsilon: float = 0.01, newton_iterations: int = 2, **kwargs):
        self.gain = finite_float("resolver.gain", gain, low=0.0)
        self.damping = finite_float("resolver.damping", damping, low=0.0, unit="m")
        self.singular_epsilon = finite_float("resolver.singular_epsilon", singular_epsilon, low=0.0, unit="m")
        self.newton_iterations = max(1, int(newton_iterations))
        self._plan = None    # serial_kernels.SerialPlan of the mechanism, for the compiled step
        super().__init__(mechanism, objective, **kwargs)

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
        return damping_squared(G, self.damping, self.singular_epsilon)

    def _apply_inverse(self, J, G, v):
        """J⁺ v = Jᵀ (J Jᵀ + λ² I)⁻¹ v."""
        lam2 = self._damping_squared(G)
        if lam2:
            G = G + lam2 * np.eye(G.shape[0])
        return J.T @ solve_small(G, v), bool(lam2)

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
            y = solve_small(G, np.column_stack((err, J @ g)))
            step = J.T @ (y[:, 0] - (self.gain * dt) * y[:, 1]) + (self.gain * dt) * g
        else:
            g = None
            step = J.T @ solve_small(G, err)
        q = q + step
        for _ in range(self.newton_iterations - 1):
            J, err = self._task(q, target)
            J = self._mask(J)
            correction, damped = self._apply_inverse(J, J @ J.T, err)
            q = q + correction
        if float(np.sqrt(err @ err)) > self._reach_tolerance():
            return self._unreachable(float(np.sqrt(err @ err)), target)
        # The base class turns the null-space intent k∇Φ into q̇ = J⁺ẋ + (I − J⁺J) k∇Φ at the final q.
        qd_null = self.gain * g if g is not None else np.zeros_like(q)
        return self._solved(q, qd_null, damped)

    def _reach_tolerance(self) -> float:
        """Pose error (m) left after the Newton steps above which the target is out of reach."""
        return 1e-3 * max(getattr(self.mechanism, "reach", 1.0), 1e-9)

    def _unreachable(self, error: float, target):
        """``_solve``'s answer for a target out of reach: keep the last setpoint."""
        return None, None, self.newton_iterations, ResolverStatus.UNREACHABLE, (
            f"pose error {error:.3g} after the Newton steps: the target ({target.x[0]:.6g}, "
            f"{target.x[1]:.6g}) m is out of reach here; keeping the last setpoint"), self.redundant_parameters(self.q)

    def _solved(self, q, qd_null, damped: bool):
        """``_solve``'s answer for a target met at ``q`` (damped: near a singularity)."""
        status, text = (ResolverStatus.NEAR_SINGULAR, "damped least squares near a singularity") if damped \
            else (ResolverStatus.OK, "ok")
        return q, qd_null, self.newton_iterations, status, text, self.redundant_parameters(q)

    def describe(self):
        return {**super().describe(), "gain": self.gain, "damping": self.damping,
                "singular_epsilon": self.singular_epsilon}

    # ------------------------------------------------------------ compiled step
    def step(self, target, dt):
        failed = self._failed
        if self.fast_path and self.q is not None and type(self.mechanism) is SerialChain \
                and (failed is None or failed.healthy_count >= 3):
            out = self._serial_step(target, dt)
            if out is not None:
                return self._with_null_space_velocity(out, target)
        return self._with_null_space_velocity(super().step(target, dt), target)

    def _with_null_space_velocity(self, out, target):
        """``out`` with ‖(I − J⁺J) q̇‖ (rad/s) at its setpoint: the self-motion the step
        commands (after the speed scaling). N = I − J⁺J is a projector, so
        ‖N q̇‖² = q̇ᵀq̇ − (J q̇)ᵀ (J Jᵀ)⁻¹ (J q̇), with J the task Jacobian (the posture row
        when the target has one) and the failed joints' columns zeroed (J W); NaN where
        J Jᵀ is singular (J⁺J is not defined there)."""
        if not (self.gain > 0.0 and out.has_setpoint and not out.held):
            return out
        J = self.mechanism.jacobian(out.q)
        if self.uses_posture(target):
            J = np.vstack((J, np.ones(J.shape[1])))
        if self._failed is not None:
            J = J * self._failed.weights
        v = out.qd
        Jv = J @ v
        try:
            projected = float(Jv @ np.linalg.solve(J @ J.T, Jv))
        except np.linalg.LinAlgError:
            out.null_space_velocity = _NAN
            return out
        out.null_space_velocity = math.sqrt(max(float(v @ v) - projected, 0.0))
        return out

    def _serial_step(self, target, dt):
        """:func:`serial_kernels.gradient_projection_step` and the report; None where the
        general path must run (it meets the same condition and reports it)."""
        start = time.perf_counter()
        if not (dt > 0.0 and math.isfinite(dt)) or not target.is_finite():
            return None
        plan = self._plan
        if plan is None or plan.mechanism is not self.mechanism:
            plan = self._plan = sk.SerialPlan(self.mechanism)
        n = plan.n
        failed = self._failed
        wts, nt = (plan.ones, n) if failed is None else (failed.weights, failed.healthy_count)
        posture = n >= 3 and bool(target.phi_specified)
        kind = _KINDS.get(type(self.objective), sk.GIVEN_GRADIENT)
        g = self.objective.gradient(self.mechanism, self.q) if kind == sk.GIVEN_GRADIENT and self.gain > 0.0 \
            else plan.ones
        tgt = np.array((*target.x.tolist(), *target.xd.tolist(), *target.xdd.tolist(),
                        target.phi, target.phid, target.phidd))
        out = np.empty((4, n))
        ok, damped, w, w_p, cond, at_limit = self.kernel(
            self.q, self.qd, plan.lengths, plan.bx, plan.by, wts, nt, tgt, posture, dt, self.gain,
            self.singular_epsilon, self.damping, self.newton_iterations, kind, g, plan.tolerance, plan.qd_max,
            self._speed_limited, plan.q_min, plan.q_max, out)
        if not ok:
            return None
        q, qd = out[0], out[1]
        status, text = (ResolverStatus.NEAR_SINGULAR, "damped least squares near a singularity") if damped \
            else (ResolverStatus.OK, "ok")
        status, text = self._final_status(status, text, at_limit, cond)
        value = self._reported_value(q, w, w_p)
        self.q, self.qd = q, qd
        self._last_index = target.index
        return ResolverStep(q=q, qd=qd, qdd=out[2], objective=self.objective.name, objective_value=value,
                            w=w, w_p=w_p, tau=_NAN, condition_number=cond, redundant_parameters=out[3, 2:],
                            iterations=self.newton_iterations, solve_time=time.perf_counter() - start,
                            status=status, status_text=text, index=target.index, t=target.t)
