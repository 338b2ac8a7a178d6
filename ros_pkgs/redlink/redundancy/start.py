"""A start configuration for arms beyond the optimum resolver's global search.

The runner and the nodes start a run at the optimum configuration at the path start,
found by :class:`~redlink.redundancy.optimum.OptimumConfigurationResolver` in its global
mode: a grid or Sobol starts over the n − 2 (n − 3 with the posture) free angles, each
closed by the analytic 2R (3R) inverse kinematics of the last links, refined until
independent starts agree (its report, :class:`~redlink.redundancy.optimum.GlobalSearch`,
is in the status text). With many short links (a uniform 100-link arm) almost no choice
of the free angles leaves the wrist within reach of the last two links, and the search
finds no feasible start.

:func:`constrained_optimum` then gives a local optimum instead:

1. damped least squares from a gently curled arm pointing at the target,
   q ← q + Jᵀ (J Jᵀ + λ² I)⁻¹ e, until the pose error e is below 1e-12 of the reach;
2. SciPy's SLSQP on  maximise Φ(q)  subject to  x(q) = x_target (and φ(q) = φ_target
   with the posture), within the joint limits, with the analytic gradient of Φ and the
   task Jacobian for the constraints.

It is a local optimum near the first configuration that reaches the target, not the
global one the lecture's downhill simplex looks for (Yoshikawa 1985 for w; the lecture's
§3 for the optimum configuration).

Long arms (more than :data:`LONG_ARM_FREE` free angles, e.g. 200-1000 equal links): the
global search is skipped (it found no feasible start at any such size, 1.7 s at n = 200
and 15 s at 1000 spent for nothing) and step 2 is :func:`manifold_optimum` instead of
SLSQP, whose dense quadratic subproblem costs O(n³) per iteration (25 s for 323
iterations at n = 1000): SciPy's L-BFGS-B on ``z ↦ −Φ(P(z))``, where P brings z back onto
the pose manifold by minimum-norm Newton steps ``q ← q + J⁺ e``, with the gradient
``−N ∇Φ`` (``N = I − J⁺J``, the derivative of P on the manifold). O(n) per iteration;
at n = 200 and 1000 it reaches SLSQP's w to 6 digits, in 0.1 and 0.7 s.
"""

from __future__ import annotations

import math

import numpy as np

from ..mechanisms import SerialChain
from .optimum import GRID_MAX_FREE, OptimumConfigurationResolver

#: Pose error (relative to the reach) below which the pose counts as reached.
POSE_TOLERANCE = 1e-9
#: Free angles (n − 2, or n − 3 with the posture) beyond which a serial arm's start skips
#: the global search and is found by :func:`manifold_optimum` (module docstring).
LONG_ARM_FREE = 100
#: Minimum-norm Newton steps of the projection onto the pose manifold per evaluation.
PROJECTION_STEPS = 4


def _task(mechanism, q, posture: bool):
    """(pose, Jacobian): (x, y[, φ]) and its (2|3, n) Jacobian."""
    pose = mechanism.forward_kinematics(q)
    J = mechanism.jacobian(q)
    if posture:
        return pose[:3], np.vstack((J, np.ones(q.shape[0])))
    return pose[:2], J


def _error(target, pose):
    e = np.asarray(target, dtype=float) - pose
    if len(e) == 3:
        e[2] = math.remainder(e[2], 2.0 * math.pi)
    return e


def reach_pose(mechanism, target, q_guess=None, *, iterations: int = 500, damping: float = 1e-3) -> np.ndarray:
    """Joint angles (rad) that put the end effector at ``target`` = (x, y) or (x, y, φ) by
    damped least squares; raises ValueError when the pose is not reached."""
    n = mechanism.n
    posture = len(target) == 3
    if q_guess is None:
        # A gentle curl towards the target: away from the straight-arm singularity.
        bend = 1.0 / n
        q = np.full(n, bend)
        q[0] = math.atan2(target[1] - mechanism.base[1], target[0] - mechanism.base[0]) - 0.5 * bend * (n - 1)
    else:
        q = np.array(q_guess, dtype=float)
    tol = POSE_TOLERANCE * 1e-3 * mechanism.reach
    for _ in range(iterations):
        pose, J = _task(mechanism, q, posture)
        e = _error(target, pose)
        if float(np.linalg.norm(e)) < tol:
            return q
        G = J @ J.T + damping ** 2 * np.eye(J.shape[0])
        q = q + J.T @ np.linalg.solve(G, e)
    raise ValueError(f"pose {tuple(float(v) for v in target)} not reached by damped least squares "
                     f"(error {float(np.linalg.norm(e)):.3g} after {iterations} iterations)")


def optimum_start(mechanism, objective, sample, dt: float, *, elbow: int = 1, seed: int = 0):
    """The start configuration at the CP sample ``sample`` (rad), or None when no
    configuration reaches it: the optimum resolver's global search, refined by
    :func:`constrained_optimum` when that search uses Sobol starts (more than
    ``GRID_MAX_FREE`` free angles), or :func:`constrained_optimum` alone when the search
    finds no feasible start (serial arms only). Second value: the search's status text
    (with its :class:`~redlink.redundancy.optimum.GlobalSearch` report beyond
    ``GRID_MAX_FREE`` free angles)."""
    seeker = OptimumConfigurationResolver(mechanism, objective, mode="global", elbow=elbow, seed=seed)
    serial = isinstance(mechanism, SerialChain)
    pose = (sample.x[0], sample.x[1]) + ((sample.phi,) if seeker.uses_posture(sample) else ())
    if serial and mechanism.n - len(pose) > LONG_ARM_FREE:
        text = (f"{mechanism.n - len(pose)} free angles: global search skipped (above {LONG_ARM_FREE} it finds no "
                f"feasible start); local optimum by L-BFGS-B on the pose manifold")
        try:
            return manifold_optimum(mechanism, objective, pose), text
        except ValueError as err:
            return None, f"{text}; {err}"
    first = seeker.step(sample, dt)
    if first.has_setpoint:
        if serial and mechanism.n - len(pose) > GRID_MAX_FREE:
            # Nelder–Mead over many free angles stops short of the optimum (uniform 20-link
            # arm: w = 0.210 against 0.291 with the former 20 random starts); SLSQP finishes.
            return constrained_optimum(mechanism, objective, pose, q_guess=first.q), first.status_text
        return first.q, first.status_text
    if serial:
        # Many short links: the random free angles almost never leave the wrist within
        # reach of the last links.
        try:
            return constrained_optimum(mechanism, objective, pose), first.status_text
        except ValueError as err:
            return None, f"{first.status_text}; {err}"
    return None, first.status_text


def constrained_optimum(mechanism, objective, target, q_guess=None, *, maxiter: int = 300) -> np.ndarray:
    """Joint angles (rad) that maximise ``objective`` with the end effector at ``target``
    = (x, y) or (x, y, φ) (m, m, rad): :func:`reach_pose`, then SLSQP from there (module
    docstring). Returns the better of the two that keeps the pose within
    :data:`POSE_TOLERANCE` of the reach; raises ValueError when the pose is not reached."""
    posture = len(target) == 3
    q_reach = reach_pose(mechanism, target, q_guess)
    tol = POSE_TOLERANCE * mechanism.reach

    def constraint(q):
        return _error(target, _task(mechanism, q, posture)[0])

    def constraint_jacobian(q):
        return -_task(mechanism, q, posture)[1]

    from scipy.optimize import minimize   # here: only a start search needs it (0.4 s to import)
    res = minimize(lambda q: -objective.value(mechanism, q), q_reach,
                   jac=lambda q: -np.asarray(objective.gradient(mechanism, q), dtype=float),
                   method="SLSQP", bounds=list(zip(mechanism.q_min, mechanism.q_max)),
                   constraints=[{"type": "eq", "fun": constraint, "jac": constraint_jacobian}],
                   options={"maxiter": maxiter, "ftol": 1e-12})
    q = np.asarray(res.x, dtype=float)
    if (np.all(np.isfinite(q)) and float(np.linalg.norm(constraint(q))) < tol
            and objective.value(mechanism, q) > objective.value(mechanism, q_reach)):
        return q
    return q_reach


def _project(mechanism, target, z, posture: bool, steps: int = PROJECTION_STEPS,
             tolerance: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """P(z): ``z`` moved onto the pose manifold x(q) = target by up to ``steps``
    minimum-norm Newton steps q ← q + Jᵀ(J Jᵀ)⁻¹ e (fewer once |e| < ``tolerance``);
    returns (q, J at q)."""
    q = np.array(z, dtype=float)
    for _ in range(steps):
        pose, J = _task(mechanism, q, posture)
        e = _error(target, pose)
        if float(np.linalg.norm(e)) < tolerance:
            return q, J
        q = q + J.T @ np.linalg.solve(J @ J.T, e)
    return q, _task(mechanism, q, posture)[1]


def manifold_optimum(mechanism, objective, target, q_guess=None, *, maxiter: int = 5000) -> np.ndarray:
    """Joint angles (rad) that maximise ``objective`` with the end effector at ``target``
    (as :func:`constrained_optimum`), for long arms: :func:`reach_pose`, then SciPy's
    L-BFGS-B on ``−Φ(P(z))`` with the gradient ``−N∇Φ(P(z))`` (module docstring). Returns
    the better of the two that keeps the pose within :data:`POSE_TOLERANCE` of the reach and
    the joint limits; raises ValueError when the pose is not reached."""
    posture = len(target) == 3
    q_reach = reach_pose(mechanism, target, q_guess)
    tol = POSE_TOLERANCE * mechanism.reach

    def cost(z):
        q, J = _project(mechanism, target, z, posture)
        g = np.asarray(objective.gradient(mechanism, q), dtype=float)
        g_null = g - J.T @ np.linalg.solve(J @ J.T, J @ g)     # N ∇Φ, N = I − J⁺J
        return -objective.value(mechanism, q), -g_null

    from scipy.optimize import minimize   # here: only a start search needs it (0.4 s to import)
    res = minimize(cost, q_reach, jac=True, method="L-BFGS-B", bounds=list(zip(mechanism.q_min, mechanism.q_max)),
                   options={"maxiter": maxiter, "ftol": 1e-15, "gtol": 1e-10})
    q, _ = _project(mechanism, target, res.x, posture, steps=50, tolerance=1e-3 * tol)   # the pose to rounding
    inside = np.all(q >= mechanism.q_min) and np.all(q <= mechanism.q_max)
    if (inside and np.all(np.isfinite(q)) and float(np.linalg.norm(_error(target, _task(mechanism, q, posture)[0]))) < tol
            and objective.value(mechanism, q) > objective.value(mechanism, q_reach)):
        return q
    return q_reach
