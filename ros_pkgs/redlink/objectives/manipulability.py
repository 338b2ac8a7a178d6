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
v only (:func:`_gradient_coefficients`) — of ``r_k ⊗ p_k`` (``p_k = Σ_{j<=k} r_j``), the
prefix sums of ``r rᵀ``, and for w_p also ``p_k``, ``(k+1) r_k`` and 1: so the numpy form
(:func:`serial_gradient`) is one stacked cumulative sum, one outer product and one
vector-matrix product whatever n, and the plain-float form (:func:`serial_gradient_lists`,
small n) one loop.

References: T. Yoshikawa, "Manipulability of robotic mechanisms", IJRR 4(2), 1985;
the lecture (../shared/seeds/000), §4.2 and §5.
"""

from __future__ import annotations

import math
from operator import mul
from typing import Any, Iterable, Mapping

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_float
from .base import OBJECTIVES, Objective, make_objective
from .indices import condition_number, manipulability_from_jacobian


def _gradient_coefficients(sxx, syy, sxy, vx, vy, n, posture):
    """Coefficients of the closed-form gradient (see the module docstring), or None where
    the determinant vanishes (the gradient is then zero).

    Returns ``(A, B, C, cu_x, cu_y, const, scale)`` with, for every joint k,

        ∂Φ/∂q_k = scale · [ r_xk (B p_yk − C p_xk) + r_yk (C p_yk − A p_xk)
                            + (A − B) P_xy,k + C (P_xx,k − P_yy,k)
                            + cu_x (p_xk − (k+1) r_xk) + cu_y (p_yk − (k+1) r_yk) + const ]

    ``p`` the prefix sums of ``r``, ``P_ab`` those of ``r_a r_b``.
    """
    if not posture:
        det = sxx * syy - sxy * sxy
        if det <= 1e-300:
            return None
        return syy, sxx, sxy, 0.0, 0.0, 0.0, 1.0 / math.sqrt(det)
    cxx = sxx - vx * vx / n
    cyy = syy - vy * vy / n
    cxy = sxy - vx * vy / n
    det = n * (cxx * cyy - cxy * cxy)
    if det <= 1e-300:
        return None
    cu_x = (cxx * vy - cxy * vx) / n
    cu_y = (cxy * vy - cyy * vx) / n
    const = (cxx - cyy) * sxy - cxy * (sxx - syy) - (cu_x * vx + cu_y * vy)
    return cyy, cxx, cxy, cu_x, cu_y, const, n / math.sqrt(det)


def serial_gradient(J: np.ndarray, posture: bool = False) -> np.ndarray:
    """∂w/∂q (``posture``: ∂w_p/∂q) of a planar serial chain from its Jacobian J (2, n).

    O(n) in a fixed number of numpy calls, whatever n: one cumulative sum over the stacked
    (5, n) array of ``r`` and the products ``r rᵀ``, one product ``r_k ⊗ p_k`` and one
    vector-matrix product for the combination. Zero where the determinant vanishes (and
    for w_p of a 2R arm).
    """
    n = J.shape[1]
    g = np.empty(n)
    serial_gradient_reversed(J[:, ::-1], posture, g[::-1])
    return g


class SerialGradientWork:
    """Work arrays (and their views) of :func:`serial_gradient_reversed` for one n, to
    reuse from call to call (one caller at a time)."""

    def __init__(self, n: int, posture: bool):
        self.n, self.posture = n, posture
        # W: a, b, aa, bb, ab (a = J[0], b = J[1], joints last to first).
        W = self.W = np.empty((5, n))
        self.W2, self.W23, self.W0, self.W1, self.W4 = W[:2], W[2:4], W[0], W[1], W[4]
        self.Wr = W[:, ::-1]
        self.W2b = W[:2, None, :]
        # M: a P_a, a P_b, b P_a, b P_b, P_a, P_b, P_aa, P_bb, P_ab [, (k+1) a, (k+1) b, 1].
        M = self.M = np.empty((12 if posture else 9, n))
        self.MPr = M[4:9, ::-1]
        self.Mtot = M[4:9, 0]
        self.MPb = M[None, 4:6, :]
        self.M4 = M[:4].reshape(2, 2, n)
        if posture:
            self.Mk = M[9:11]
            self.k1 = np.arange(float(n), 0.0, -1.0)  # k + 1, last joint first
            M[11] = 1.0


def serial_gradient_reversed(Z: np.ndarray, posture: bool, out: np.ndarray,
                             work: SerialGradientWork | None = None) -> None:
    """:func:`serial_gradient` with the joints last to first: ``Z = J[:, ::-1]``, and the
    gradient (last joint first) written into ``out`` (n,); ``work`` from
    :class:`SerialGradientWork` saves the allocations.

    (:meth:`SerialChain.jacobian` is itself a reversed cumulative sum, so ``Z`` is usually
    the contiguous array behind J.)
    """
    n = Z.shape[1]
    if posture and n < 3:
        out[:] = 0.0
        return
    w = SerialGradientWork(n, posture) if work is None else work
    w.W2[:] = Z
    np.multiply(w.W2, w.W2, out=w.W23)
    np.multiply(w.W0, w.W1, out=w.W4)
    # Prefix sums over k (= suffix sums over m = n-1-k): P_a, P_b, P_aa, P_bb, P_ab.
    _accumulate(w.Wr, axis=1, out=w.MPr)
    va, vx, syy, sxx, sab = w.Mtot.tolist()
    coef = _gradient_coefficients(sxx, syy, -sab, vx, -va, n, posture)
    if coef is None:
        out[:] = 0.0
        return
    A, B, C, cu_x, cu_y, const, s = coef
    C, A, B = C * s, A * s, B * s
    np.multiply(w.W2b, w.MPb, out=w.M4)  # a P_a, a P_b, b P_a, b P_b
    # a (C P_a + A P_b) + b (−B P_a − C P_b) − C P_aa + C P_bb + (B − A) P_ab [+ posture terms]
    if posture:
        np.multiply(w.W2, w.k1, out=w.Mk)
        cu_x, cu_y = cu_x * s, cu_y * s
        c = (C, A, -B, -C, -cu_y, cu_x, -C, C, B - A, cu_y, -cu_x, const * s)
    else:
        c = (C, A, -B, -C, 0.0, 0.0, -C, C, B - A)
    np.matmul(np.array(c), w.M, out=out)


def serial_gradient_lists(rx: list, ry: list, posture: bool = False, sums=None) -> list:
    """:func:`serial_gradient` in plain floats from the lever arms ``r_j = p_n - p_j``
    (lists, e.g. :meth:`SerialChain.lever_arms_small`), for small n where numpy's call
    overhead dominates. ``sums`` = (Σ r_x², Σ r_y², Σ r_x r_y, Σ r_x, Σ r_y) if known."""
    n = len(rx)
    if posture and n < 3:
        return [0.0] * n
    if sums is None:
        sums = (sum(map(mul, rx, rx)), sum(map(mul, ry, ry)), sum(map(mul, rx, ry)), sum(rx), sum(ry))
    coef = _gradient_coefficients(*sums, n, posture)
    if coef is None:
        return [0.0] * n
    A, B, C, cu_x, cu_y, const, s = coef
    A, B, C = A * s, B * s, C * s
    AB = A - B
    out = []
    px = py = pxx = pyy = pxy = 0.0
    if not posture:
        for x, y in zip(rx, ry):
            px += x
            py += y
            pxx += x * x
            pyy += y * y
            pxy += x * y
            out.append(x * (B * py - C * px) + y * (C * py - A * px) + AB * pxy + C * (pxx - pyy))
        return out
    cu_x, cu_y, const = cu_x * s, cu_y * s, const * s
    k = 0.0
    for x, y in zip(rx, ry):
        k += 1.0
        px += x
        py += y
        pxx += x * x
        pyy += y * y
        pxy += x * y
        out.append(x * (B * py - C * px) + y * (C * py - A * px) + AB * pxy + C * (pxx - pyy)
                   + cu_x * (px - k * x) + cu_y * (py - k * y) + const)
    return out


_accumulate = np.add.accumulate  # np.cumsum without its dispatch overhead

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
