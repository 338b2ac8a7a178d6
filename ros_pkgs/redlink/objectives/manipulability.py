"""Dexterity objectives of the lecture (§4.2, §5) and companions.

All are maximised. For the planar serial chain the manipulability gradients are
analytic and O(n); every other case falls back to central finite differences
(``Objective.gradient``). Both are tested against each other.

Derivation of the analytic gradients (planar serial chain). Let ``r_j = p_n - p_j`` be
the vector from joint j to the end effector; then ``J[:, j] = R r_j`` with R the +90°
rotation, and rotating joint k moves every point beyond it: ``∂r_j/∂q_k = R r_max(j,k)``.
With ``S = Σ_j r_j r_jᵀ`` (2×2), ``det(J Jᵀ) = det S`` and

    ∂S/∂q_k = R r_k P_kᵀ + P_k (R r_k)ᵀ + R Q_k + Q_k Rᵀ,
    P_k = Σ_{j<=k} r_j,   Q_k = Σ_{j>k} r_j r_jᵀ,

all prefix sums, hence O(n). For the posture Jacobian ``J_p = [J; 1ᵀ]`` the Schur
complement gives ``det(J_p J_pᵀ) = n det(S - v vᵀ / n)`` with ``v = Σ_j r_j`` and
``∂v/∂q_k = R((k+1) r_k + Σ_{j>k} r_j)``.

Expanded, ``∂Φ/∂q_k`` is one fixed linear combination — coefficients from the totals S and
v only — of ``r_k ⊗ p_k`` (``p_k = Σ_{j<=k} r_j``), the prefix sums of ``r rᵀ``, and for
w_p also ``p_k``, ``(k+1) r_k`` and 1: one loop (:func:`serial_gradient_arms`, compiled).

References: T. Yoshikawa, "Manipulability of robotic mechanisms", IJRR 4(2), 1985;
the lecture (../shared/seeds/000), §4.2 and §5.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np

from ..jit import jit
from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_float
from .base import OBJECTIVES, Objective, make_objective
from .indices import condition_number, manipulability_from_jacobian


@jit
def serial_gradient_arms(rx, ry, posture, out):
    """∂w/∂q (``posture``: ∂w_p/∂q) into ``out`` (n,) from the lever arms ``r_j = p_n − p_j``
    (``rx``, ``ry`` (n,) in m; ``J = [−r_y; r_x]``), O(n), compiled with numba
    (:func:`redlink.jit.jit`).

    With the totals ``S = Σ r rᵀ`` and ``v = Σ r`` (module docstring), for every joint k

        ∂Φ/∂q_k = s · [ r_xk (B p_yk − C p_xk) + r_yk (C p_yk − A p_xk)
                        + (A − B) P_xy,k + C (P_xx,k − P_yy,k)
                        + c_x (p_xk − (k+1) r_xk) + c_y (p_yk − (k+1) r_yk) + c₀ ]

    ``p`` the prefix sums of ``r``, ``P_ab`` those of ``r_a r_b``; (A, B, C) = (S_yy, S_xx,
    S_xy) and s = 1/w for w; for w_p the same of ``S − v vᵀ/n`` with the posture terms
    (c_x, c_y, c₀) and s = n/w_p. Zero where the determinant vanishes (and for w_p of a 2R arm).
    """
    n = rx.shape[0]
    sxx = syy = sxy = vx = vy = 0.0
    for j in range(n):
        x = rx[j]
        y = ry[j]
        sxx += x * x
        syy += y * y
        sxy += x * y
        vx += x
        vy += y
    cu_x = cu_y = const = 0.0
    if posture:
        if n < 3:
            out[:] = 0.0
            return
        cxx = sxx - vx * vx / n
        cyy = syy - vy * vy / n
        cxy = sxy - vx * vy / n
        det = n * (cxx * cyy - cxy * cxy)
        if det <= 1e-300:
            out[:] = 0.0
            return
        cu_x = (cxx * vy - cxy * vx) / n
        cu_y = (cxy * vy - cyy * vx) / n
        const = (cxx - cyy) * sxy - cxy * (sxx - syy) - (cu_x * vx + cu_y * vy)
        a, b, c, s = cyy, cxx, cxy, n / math.sqrt(det)
    else:
        det = sxx * syy - sxy * sxy
        if det <= 1e-300:
            out[:] = 0.0
            return
        a, b, c, s = syy, sxx, sxy, 1.0 / math.sqrt(det)
    a, b, c = a * s, b * s, c * s
    ab = a - b
    cu_x, cu_y, const = cu_x * s, cu_y * s, const * s
    px = py = pxx = pyy = pxy = 0.0
    for k in range(n):
        x = rx[k]
        y = ry[k]
        px += x
        py += y
        pxx += x * x
        pyy += y * y
        pxy += x * y
        out[k] = (x * (b * py - c * px) + y * (c * py - a * px) + ab * pxy + c * (pxx - pyy)
                  + cu_x * (px - (k + 1.0) * x) + cu_y * (py - (k + 1.0) * y) + const)


def serial_gradient(J: np.ndarray, posture: bool = False) -> np.ndarray:
    """∂w/∂q (``posture``: ∂w_p/∂q) of a planar serial chain from its Jacobian J (2, n):
    :func:`serial_gradient_arms` with ``r_x = J[1]``, ``r_y = −J[0]``."""
    g = np.empty(J.shape[1])
    serial_gradient_arms(np.ascontiguousarray(J[1], dtype=float), np.ascontiguousarray(-J[0], dtype=float),
                         bool(posture), g)
    return g


@OBJECTIVES.register("manipulability")
class Manipulability(Objective):
    """Yoshikawa's manipulability of the position Jacobian, ``w = sqrt(det(J Jᵀ))``.

    Units m^2 for a planar position task. For a closed chain J is its
    actuated-to-output Jacobian; it diverges at the chain's singular configurations,
    which is why the lecture weights it with the transmission index (§5).
    """

    name = "manipulability"

    def value(self, mechanism, q):
        if isinstance(mechanism, SerialChain) and mechanism.n <= 8:
            rx, ry = mechanism.lever_arms_small(q)
            sxx = sum(a * a for a in rx)
            syy = sum(b * b for b in ry)
            sxy = sum(a * b for a, b in zip(rx, ry))
            return math.sqrt(max(sxx * syy - sxy * sxy, 0.0))
        return manipulability_from_jacobian(mechanism.jacobian(q))

    def gradient(self, mechanism, q, jacobian=None):
        if not isinstance(mechanism, SerialChain):
            return super().gradient(mechanism, q)
        return serial_gradient(mechanism.jacobian(q) if jacobian is None else jacobian)


@OBJECTIVES.register("posture_manipulability")
class PostureManipulability(Objective):
    """The lecture's posture-aware manipulability ``w_p`` from ``J_p`` (3×n), §4.2.

    ``w_p = |det J_p|`` for a 3R arm and ``sqrt(det(J_p J_pᵀ))`` for n > 3; a 2R arm
    cannot set its posture independently and has ``w_p = 0`` (the lecture's "zero
    dexterity"). Units m^2. Defined for mechanisms with ``jacobian_posture``.
    """

    name = "posture_manipulability"

    def supports(self, mechanism):
        return hasattr(mechanism, "jacobian_posture")

    def value(self, mechanism, q):
        if isinstance(mechanism, SerialChain) and mechanism.n <= 8:
            n = mechanism.n
            if n < 3:
                return 0.0  # J_p is 3×2: the 2R arm cannot set its posture (w_p = 0)
            rx, ry = mechanism.lever_arms_small(q)
            vx, vy = sum(rx), sum(ry)
            cxx = sum(a * a for a in rx) - vx * vx / n
            cyy = sum(b * b for b in ry) - vy * vy / n
            cxy = sum(a * b for a, b in zip(rx, ry)) - vx * vy / n
            return math.sqrt(max(n * (cxx * cyy - cxy * cxy), 0.0))
        return manipulability_from_jacobian(mechanism.jacobian_posture(q))

    def gradient(self, mechanism, q, jacobian=None):
        if not isinstance(mechanism, SerialChain):
            return super().gradient(mechanism, q)
        return serial_gradient(mechanism.jacobian(q) if jacobian is None else jacobian, posture=True)


@OBJECTIVES.register("inverse_condition")
class InverseCondition(Objective):
    """Inverse condition number ``σ_min/σ_max`` of J, in [0, 1]: 1 is isotropic, 0 singular."""

    name = "inverse_condition"

    def value(self, mechanism, q):
        c = condition_number(mechanism.jacobian(q))
        return 0.0 if not math.isfinite(c) else 1.0 / c


@OBJECTIVES.register("joint_limit_margin")
class JointLimitMargin(Objective):
    """Smooth distance from the joint limits, 1 at mid-range:

    .. math:: \\Phi = 1 - \\frac{1}{n}\\sum_i \\left(\\frac{q_i - \\bar q_i}{\\Delta_i}\\right)^2,
        \\quad \\bar q_i = \\tfrac12(q_{max,i} + q_{min,i}),\\ \\Delta_i = \\tfrac12(q_{max,i} - q_{min,i})

    Φ = 0 when every joint sits on a limit on average. Joints without finite limits
    contribute nothing. Dimensionless.
    """

    name = "joint_limit_margin"

    @staticmethod
    def _mid_half(mechanism):
        lo, hi = np.asarray(mechanism.q_min), np.asarray(mechanism.q_max)
        finite = np.isfinite(lo) & np.isfinite(hi)
        mid = np.where(finite, 0.5 * (lo + hi), 0.0)
        half = np.where(finite, 0.5 * (hi - lo), np.inf)
        return mid, half

    def value(self, mechanism, q):
        mid, half = self._mid_half(mechanism)
        z = (np.asarray(q) - mid) / half
        return float(1.0 - (z @ z) / len(z))

    def gradient(self, mechanism, q):
        mid, half = self._mid_half(mechanism)
        return -2.0 * (np.asarray(q) - mid) / (half * half) / len(mid)


@OBJECTIVES.register("transmission_index")
class TransmissionIndex(Objective):
    """The closed chain's transmission index τ = |det U| / max|det U| (lecture §5)."""

    name = "transmission_index"

    def supports(self, mechanism):
        return hasattr(mechanism, "transmission_index")

    def value(self, mechanism, q):
        return float(mechanism.transmission_index(q))


@OBJECTIVES.register("transmission_manipulability")
class TransmissionManipulability(Objective):
    """The lecture's Φ = τⁿ · w for closed-loop mechanisms (§5; n = 2 is its τ²W).

    Manipulability alone diverges as a closed chain nears a singular configuration;
    the factor τⁿ goes to zero there, so maximising Φ keeps the mechanism away from it.

    Parameters
    ----------
    exponent : the power n of τ, >= 0 (default 2).
    """

    name = "transmission_manipulability"

    def __init__(self, exponent: float = 2.0):
        self.exponent = finite_float("objective.exponent", exponent, low=0.0)

    def supports(self, mechanism):
        return hasattr(mechanism, "transmission_index")

    def value(self, mechanism, q):
        if not hasattr(mechanism, "transmission_index"):
            raise ParameterError("objective", self.name,
                                 f"an objective defined for {getattr(mechanism, 'name', mechanism)!s}: "
                                 "transmission_manipulability needs a closed chain")
        tau = float(mechanism.transmission_index(q))
        return tau ** self.exponent * manipulability_from_jacobian(mechanism.jacobian(q))

    def describe(self):
        return {"name": self.name, "exponent": self.exponent}


@OBJECTIVES.register("weighted_sum")
class WeightedSum(Objective):
    """Σ_k weight_k · Φ_k(q) over other registered objectives.

    ``terms`` is a list of mappings ``{"name": ..., "weight": ..., <params>}`` or
    ``(weight, objective)`` pairs. Gradients are the weighted sums of the terms'.
    """

    name = "weighted_sum"

    def __init__(self, terms: Iterable[Any]):
        self.terms: list[tuple[float, Objective]] = []
        for i, term in enumerate(terms):
            if isinstance(term, Mapping):
                params = dict(term)
                weight = finite_float(f"objective.terms[{i}].weight", params.pop("weight", 1.0))
                if "name" not in params:
                    raise ParameterError(f"objective.terms[{i}]", term, "a mapping with a 'name' key")
                self.terms.append((weight, make_objective(params.pop("name"), **params)))
            else:
                weight, obj = term
                if not isinstance(obj, Objective):
                    raise ParameterError(f"objective.terms[{i}]", term, "(weight, Objective) pairs")
                self.terms.append((finite_float(f"objective.terms[{i}].weight", weight), obj))
        if not self.terms:
            raise ParameterError("objective.terms", [], "at least one term")

    def supports(self, mechanism):
        return all(obj.supports(mechanism) for _, obj in self.terms)

    def value(self, mechanism, q):
        return float(sum(w * obj.value(mechanism, q) for w, obj in self.terms))

    def gradient(self, mechanism, q):
        return sum(w * obj.gradient(mechanism, q) for w, obj in self.terms)

    def describe(self):
        return {"name": self.name, "terms": [dict(obj.describe(), weight=w) for w, obj in self.terms]}
