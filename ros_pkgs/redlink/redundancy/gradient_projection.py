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
"""

from __future__ import annotations

import math

import numpy as np

from ..validation import finite_float
from .base import RESOLVERS, RedundancyResolver, ResolverStatus, pseudo_inverse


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

    def __init__(self, mechanism, objective, gain: float = 1.0, damping: float = 0.01,
                 singular_epsilon: float = 0.01, newton_iterations: int = 2, **kwargs):
        self.gain = finite_float("resolver.gain", gain, low=0.0)
        self.damping = finite_float("resolver.damping", damping, low=0.0, unit="m")
        self.singular_epsilon = finite_float("resolver.singular_epsilon", singular_epsilon, low=0.0, unit="m")
        self.newton_iterations = max(1, int(newton_iterations))
        super().__init__(mechanism, objective, **kwargs)

    def _task(self, q, target):
        mech = self.mechanism
        if self.uses_posture(target):
            J = mech.jacobian_posture(q)
            pose = mech.forward_kinematics(q)
            err = np.array([target.x[0] - pose[0], target.x[1] - pose[1],
                            math.remainder(target.phi - pose[2], 2 * math.pi)])
        else:
            J = mech.jacobian(q)
            pose = mech.forward_kinematics(q)
            err = target.x - pose[:2]
        return J, err

    def _inverse(self, J):
        G = J @ J.T
        if self.singular_epsilon > 0.0:
            lam_min = float(np.linalg.eigvalsh(G)[0]) if G.shape[0] > 2 else \
                0.5 * (G[0, 0] + G[1, 1] - math.hypot(G[0, 0] - G[1, 1], 2 * G[0, 1]))
            smin = math.sqrt(max(lam_min, 0.0))
            if smin < self.singular_epsilon:
                lam2 = (1.0 - (smin / self.singular_epsilon) ** 2) * self.damping ** 2
                return pseudo_inverse(J, math.sqrt(lam2)), True
        return pseudo_inverse(J), False

    def _rates_inverse(self, J):
        return self._inverse(J)[0]

    def _solve(self, target, dt):
        mech = self.mechanism
        if self.q is None:
            return None, None, 0, ResolverStatus.UNREACHABLE, (
                "gradient projection needs a start configuration: call reset(q0) "
                "(the runner and the node seed it with the optimum configuration at the path start)"), np.zeros(0)
        q = self.q.copy()
        # Pass 1: Newton correction of the pose error plus the self-motion k dt N ∇Φ, both
        # with J⁺ at the previous setpoint; later passes: Newton corrections only, which
        # remove the second-order drift the self-motion causes.
        J, err = self._task(q, target)
        Jp, damped = self._inverse(J)
        g = self.objective.gradient(mech, q) if self.gain > 0.0 else None
        step = Jp @ err
        if g is not None:
            step = step + (self.gain * dt) * (g - Jp @ (J @ g))
        q = q + step
        for _ in range(self.newton_iterations - 1):
            J, err = self._task(q, target)
            Jp, damped = self._inverse(J)
            q = q + Jp @ err
        J, err = self._task(q, target)
        Jp, damped = self._inverse(J)
        xd = np.append(target.xd, target.phid) if J.shape[0] == 3 else target.xd
        qd = Jp @ xd
        if g is not None:
            qd = qd + self.gain * (g - Jp @ (J @ g))
        status, text = (ResolverStatus.NEAR_SINGULAR, "damped least squares near a singularity") if damped \
            else (ResolverStatus.OK, "ok")
        if np.linalg.norm(err) > 1e-3 * max(getattr(mech, "reach", 1.0), 1e-9):
            return None, None, self.newton_iterations, ResolverStatus.UNREACHABLE, (
                f"pose error {np.linalg.norm(err):.3g} after the Newton steps: the target "
                f"({target.x[0]:.6g}, {target.x[1]:.6g}) m is out of reach here; keeping the last setpoint"), \
                self.redundant_parameters(self.q)
        params = self.redundant_parameters(q)
        return q, qd, self.newton_iterations, status, text, params

    def describe(self):
        return {**super().describe(), "gain": self.gain, "damping": self.damping,
                "singular_epsilon": self.singular_epsilon}
