"""Kinematic indices reported at every resolver step: w, w_p, τ, condition number."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NAN = float("nan")


def manipulability_from_jacobian(J: np.ndarray) -> float:
    """Yoshikawa's manipulability ``w = sqrt(det(J J^T))`` (|det J| when J is square).

    For the 2×n and 3×n Jacobians of planar arms the Gram determinant is written out, which
    is several times faster than ``numpy.linalg.det`` for small matrices.
    """
    rows = J.shape[0]
    if rows > J.shape[1]:
        return 0.0  # fewer joints than task coordinates: J Jᵀ is singular (the 2R arm's w_p)
    if rows == 2:
        G = J @ J.T
        return math.sqrt(max(G[0, 0] * G[1, 1] - G[0, 1] * G[0, 1], 0.0))
    if rows == 3:
        G = J @ J.T
        det = (G[0, 0] * (G[1, 1] * G[2, 2] - G[1, 2] * G[2, 1])
               - G[0, 1] * (G[1, 0] * G[2, 2] - G[1, 2] * G[2, 0])
               + G[0, 2] * (G[1, 0] * G[2, 1] - G[1, 1] * G[2, 0]))
        return math.sqrt(max(det, 0.0))
    return math.sqrt(max(np.linalg.det(J @ J.T), 0.0))


def condition_number(J: np.ndarray) -> float:
    """2-norm condition number σ_max/σ_min of J (inf at a singularity)."""
    if J.shape[0] == 2:
        a = J[0] @ J[0]
        b = J[0] @ J[1]
        d = J[1] @ J[1]
        tr = a + d
        disc = math.sqrt(max((a - d) ** 2 + 4.0 * b * b, 0.0))
        lmax = 0.5 * (tr + disc)
        lmin = 0.5 * (tr - disc)
        if lmin <= 1e-300 * max(lmax, 1.0):
            return math.inf
        return math.sqrt(lmax / lmin)
    s = np.linalg.svd(J, compute_uv=False)
    return math.inf if s[-1] <= 0 else float(s[0] / s[-1])


@dataclass(frozen=True)
class KinematicIndices:
    """Dexterity indices of one configuration. NaN where not defined for the mechanism."""

    w: float
    w_p: float
    tau: float
    condition_number: float


def kinematic_indices(mechanism, q: np.ndarray) -> KinematicIndices:
    """w (position Jacobian), w_p (posture Jacobian, serial arms), τ (closed chains), cond(J)."""
    J = mechanism.jacobian(q)
    w = manipulability_from_jacobian(J)
    w_p = manipulability_from_jacobian(mechanism.jacobian_posture(q)) if hasattr(mechanism, "jacobian_posture") else NAN
    tau = float(mechanism.transmission_index(q)) if hasattr(mechanism, "transmission_index") else NAN
    return KinematicIndices(w, w_p, tau, condition_number(J))
