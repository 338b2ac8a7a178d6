"""Planar serial nR chain: kinematics, Jacobians and inverse kinematics.

Conventions (the lecture's, ../shared/seeds/000: "Forward/inverse kinematics
analysis of redundant link mechanisms"):

* ``q`` (n,) are *relative* joint angles (rad); joint 0 turns link 0 about the base.
* The absolute angle of link i is ``phi_i = q_0 + ... + q_i``; the end effector's
  posture is ``phi = phi_{n-1} = sum(q)``.
* Joint i sits at ``p_i``; ``p_0 = base`` and ``p_{i+1} = p_i + L_i (cos phi_i, sin phi_i)``;
  the end effector is ``p_n``.
* Jacobian column j is the vector from joint j to the end effector turned by +90°:
  ``J[:, j] = R90 (p_n - p_j)``, so ``J[0, j] = -sum_{i>=j} L_i sin phi_i`` and
  ``J[1, j] = sum_{i>=j} L_i cos phi_i``. The posture Jacobian ``J_p`` (3, n) appends a
  row of ones (``d phi / d q_j = 1``).

Redundant parameters (lecture §2 and §4.3): for an nR arm the absolute angles of the
distal links 2..n-1, ``[phi_2, ..., phi_{n-1}]``; the last of them is the posture
``phi``. Given them, the wrist ``p_2 = x - sum_{i>=2} L_i e(phi_i)`` is reached by the
closed-form 2R solution for joints 0 and 1.

Dynamic parameters (masses, centre-of-mass offsets, radii of gyration, tip mass) live
here too so one object describes one arm; :mod:`redlink.dynamics` uses them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..jit import jit
from ..validation import ParameterError, finite_array, finite_float

TWO_PI = 2.0 * math.pi
_SMALL_N = 8  # below this, plain-float code beats numpy


def joint_limits(q_min, q_max, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Validated joint-angle limits (rad) of n joints: ±π where not given, ±inf allowed,
    and every q_max[i] > q_min[i]; a ParameterError names the first bad entry."""
    q_min = np.full(n, -math.pi) if q_min is None else finite_array("q_min", q_min, size=n, unit="rad",
                                                                     allow_inf=True)
    q_max = np.full(n, math.pi) if q_max is None else finite_array("q_max", q_max, size=n, unit="rad",
                                                                    allow_inf=True)
    bad = np.flatnonzero(q_max <= q_min)
    if bad.size:
        i = int(bad[0])
        raise ParameterError(f"q_max[{i}]", float(q_max[i]), f"a value > q_min[{i}] = {q_min[i]:g} (rad)")
    return q_min, q_max


def actuator_limits(q_min, q_max, qd_max, tau_max, n: int) -> dict:
    """The validated limits of n actuated joints: ``q_min``, ``q_max`` (:func:`joint_limits`),
    ``qd_max`` (rad/s) and ``tau_max`` (N·m), > 0, inf (the default) for none."""
    q_min, q_max = joint_limits(q_min, q_max, n)
    return {"q_min": q_min, "q_max": q_max,
            "qd_max": np.full(n, np.inf) if qd_max is None else
            finite_array("qd_max", qd_max, size=n, low=0.0, low_open=True, unit="rad/s", allow_inf=True),
            "tau_max": np.full(n, np.inf) if tau_max is None else
            finite_array("tau_max", tau_max, size=n, low=0.0, low_open=True, unit="N·m", allow_inf=True)}


@dataclass(frozen=True)
class IKResult:
    """Outcome of an inverse-kinematics query.

    ``q`` is None when ``ok`` is False; ``reason`` then says why in words, with the
    numbers (distance from the base, the reachable annulus).
    """

    ok: bool
    q: np.ndarray | None
    reason: str = ""
    distance: float = float("nan")
    reach_min: float = float("nan")
    reach_max: float = float("nan")


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % TWO_PI - math.pi


def unwrap_to(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Shift each angle of ``q`` by a multiple of 2π to lie nearest ``q_ref``."""
    return q_ref + wrap_angle(q - q_ref)


@jit
def wrist_angles_2r(dx, dy, l0, l1, elbow):
    """Closed-form inverse kinematics of a planar 2R arm (lecture §2, "Ex. Planar 2R"):
    ``(ok, θ0, θ1, excess)``.

    .. math::
        \\theta_0 = \\operatorname{atan2}(dy, dx) - e\\,\\beta,\\quad
        \\theta_1 = e\\,(\\pi - \\gamma),\\\\
        \\beta = \\cos^{-1}\\frac{L^2 + L_0^2 - L_1^2}{2 L L_0},\\quad
        \\gamma = \\cos^{-1}\\frac{L_0^2 + L_1^2 - L^2}{2 L_0 L_1},\\quad
        L = \\sqrt{dx^2 + dy^2}

    with ``e = +1`` the lecture's branch (elbow turned counter-clockwise, θ1 ≥ 0) and
    ``e = -1`` the mirror branch; ``(dx, dy)`` the target relative to joint 0 (m). ok False
    where the point lies outside the annulus ``|l0 − l1| <= L <= l0 + l1`` (1e-12 relative
    tolerance) or on the base; ``excess`` (m) is then how far outside (a NaN target gives
    1e6). Written in the subset numba compiles: the hot loops call it compiled.
    """
    d2 = dx * dx + dy * dy
    dist = math.sqrt(d2)
    rmax, rmin = l0 + l1, abs(l0 - l1)
    tol = 1e-12 * (rmax if rmax > 1.0 else 1.0)
    if not (rmin - tol <= dist <= rmax + tol) or dist < 1e-15:  # also catches NaN
        excess = dist - rmax
        excess = rmin - dist if rmin - dist > excess else excess
        excess = 1e-15 if 1e-15 > excess else excess
        return False, 0.0, 0.0, excess if math.isfinite(excess) else 1e6
    cb = (d2 + l0 * l0 - l1 * l1) / (2.0 * dist * l0)
    cg = (l0 * l0 + l1 * l1 - d2) / (2.0 * l0 * l1)
    beta = math.acos(1.0 if cb > 1.0 else (-1.0 if cb < -1.0 else cb))
    gamma = math.acos(1.0 if cg > 1.0 else (-1.0 if cg < -1.0 else cg))
    e = 1 if elbow >= 0 else -1
    return True, math.atan2(dy, dx) - e * beta, e * (math.pi - gamma), 0.0


def solve_2r(dx: float, dy: float, l0: float, l1: float, elbow: int = 1) -> IKResult:
    """:func:`wrist_angles_2r` with its report (:class:`IKResult`, a reason when unreachable).

    >>> r = solve_2r(1.0, 1.0, 1.0, 1.0)
    >>> [round(float(v), 6) for v in r.q]
    [0.0, 1.570796]
    """
    dist = math.hypot(dx, dy)
    rmin, rmax = abs(l0 - l1), l0 + l1
    if not (math.isfinite(dx) and math.isfinite(dy)):
        return IKResult(False, None, f"target ({dx}, {dy}) is not finite", dist, rmin, rmax)
    ok, theta0, theta1, _ = wrist_angles_2r(float(dx), float(dy), float(l0), float(l1), 1 if elbow >= 0 else -1)
    if ok:
        return IKResult(True, np.array([theta0, theta1]), "", dist, rmin, rmax)
    if dist < 1e-15 and rmin <= 1e-12 * max(1.0, rmax):  # l0 == l1 and target on the base: any θ0 works
        return IKResult(True, np.array([0.0, elbow * math.pi]), "", dist, rmin, rmax)
    side = "beyond the reach" if dist > rmax else "inside the inner reach"
    return IKResult(False, None,
                    f"wrist target at distance {dist:.6g} m from joint 0 is {side}: "
                    f"reachable distances are [{rmin:.6g}, {rmax:.6g}] m", dist, rmin, rmax)


def redundant_wrist(x: float, y: float, lengths, params, elbow: int):
    """The first two links' angles once the distal links (absolute angles ``params``, the
    lecture's redundant parameters) are taken off the target: ``(ok, θ0, θ1, excess)`` of
    :func:`wrist_angles_2r` at the wrist ``(x, y) − Σ_{i>=2} L_i (cos p_i, sin p_i)``,
    with (x, y) relative to joint 0. Plain floats: the IK of the hot loops
    (:meth:`SerialChain.ik_small`, each leg of :meth:`ClosedChain.ik_small`)."""
    for li, p in zip(lengths[2:], params):
        x -= li * math.cos(p)
        y -= li * math.sin(p)
    return wrist_angles_2r(x, y, lengths[0], lengths[1], elbow)


@dataclass(frozen=True, eq=False)
class SerialChain:
    """A planar serial chain of n revolute joints (n >= 2).

    Parameters
    ----------
    lengths : (n,) link lengths L_i (m), > 0.
    masses : (n,) link masses m_i (kg), >= 0. Default 1 kg each.
    com : (n,) distance from joint i to the centre of mass of link i along the link (m).
        Default L_i / 2.
    gyration : (n,) radius of gyration k_i of link i about its centre of mass (m), so
        the link's inertia about its centre of mass is ``m_i k_i**2``. Default L_i/√12
        (a slender rod). Give ``inertias`` instead to set ``I_i`` (kg·m²) directly.
    tip_mass : point mass M at the end effector (kg), >= 0 (the report's payload).
    armature : (n,) rotor inertia reflected to joint i (kg·m²), >= 0: a motor's rotor
        inertia times its gear ratio squared, ``J_r N²``. It adds ``1/2 J_i qd_i²`` to the
        kinetic energy, so ``M(q) + diag(J)`` is the mass matrix (Featherstone 2008, §9.6;
        Pinocchio's ``Model.armature``, MuJoCo's joint ``armature``). One value sets every
        joint; default 0 (no motor modelled).
    q_min, q_max : (n,) joint position limits (rad). Default ±π.
    qd_max : (n,) joint speed limits (rad/s), > 0. Default inf.
    tau_max : (n,) joint torque limits (N·m), > 0. Default inf.
    base : (2,) base position (m).
    gravity : acceleration of gravity along -y (m/s²); 0 for a horizontal arm.
    name : a label, used in logs and bags.
    """

    lengths: np.ndarray
    masses: np.ndarray | None = None
    com: np.ndarray | None = None
    gyration: np.ndarray | None = None
    inertias: np.ndarray | None = None
    tip_mass: float = 0.0
    armature: np.ndarray | float | None = None
    q_min: np.ndarray | None = None
    q_max: np.ndarray | None = None
    qd_max: np.ndarray | None = None
    tau_max: np.ndarray | None = None
    base: np.ndarray = field(default_factory=lambda: np.zeros(2))
    gravity: float = 0.0
    name: str = "serial"

    def __post_init__(self):
        L = finite_array("lengths", self.lengths, low=0.0, low_open=True, unit="m", min_size=2)
        n = L.shape[0]
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        put("lengths", L)
        put("masses", np.ones(n) if self.masses is None else
            finite_array("masses", self.masses, size=n, low=0.0, unit="kg"))
        put("com", L / 2.0 if self.com is None else
            finite_array("com", self.com, size=n, low=0.0, unit="m"))
        if self.inertias is not None and self.gyration is not None:
            raise ParameterError("inertias", self.inertias, "either gyration or inertias, not both")
        if self.inertias is not None:
            inertias = finite_array("inertias", self.inertias, size=n, low=0.0, unit="kg·m²")
        else:
            k = L / math.sqrt(12.0) if self.gyration is None else \
                finite_array("gyration", self.gyration, size=n, low=0.0, unit="m")
            inertias = self.masses * k * k
        put("inertias", inertias)
        with np.errstate(divide="ignore", invalid="ignore"):
            put("gyration", np.where(self.masses > 0, np.sqrt(inertias / np.where(self.masses > 0, self.masses, 1.0)), 0.0))
        put("tip_mass", finite_float("tip_mass", self.tip_mass, low=0.0, unit="kg"))
        armature = np.zeros(n) if self.armature is None else self.armature
        if np.size(armature) == 1:
            armature = np.full(n, np.ravel(np.asarray(armature, dtype=float))[0])
        put("armature", finite_array("armature", armature, size=n, low=0.0, unit="kg·m²"))
        for key, value in actuator_limits(self.q_min, self.q_max, self.qd_max, self.tau_max, n).items():
            put(key, value)
        put("base", finite_array("base", self.base, size=2, unit="m"))
        put("gravity", finite_float("gravity", self.gravity, low=0.0, unit="m/s²"))
        put("_lengths_list", [float(v) for v in self.lengths])
        put("_base_x", float(self.base[0]))
        put("_base_y", float(self.base[1]))
        for arr in (self.lengths, self.masses, self.com, self.inertias, self.gyration, self.armature,
                    self.q_min, self.q_max, self.qd_max, self.tau_max, self.base):
            arr.setflags(write=False)

    # ------------------------------------------------------------------ sizes
    @property
    def n(self) -> int:
        """Number of joints (= actuated coordinates)."""
        return self.lengths.shape[0]

    @property
    def n_redundant(self) -> int:
        """Redundant parameters for a position-only task (n - 2)."""
        return self.n - 2

    @property
    def reach(self) -> float:
        """Outer reach sum(L) (m)."""
        return float(self.lengths.sum())

    def replace(self, **changes: Any) -> "SerialChain":
        """A copy with some parameters changed (e.g. a controller model with a wrong tip mass)."""
        kwargs = {k: getattr(self, k) for k in ("lengths", "masses", "com", "tip_mass", "armature", "q_min", "q_max",
                                                 "qd_max", "tau_max", "base", "gravity", "name")}
        kwargs["inertias"] = self.inertias
        if "gyration" in changes:
            kwargs.pop("inertias")
        kwargs.update(changes)
        return SerialChain(**kwargs)

    # ------------------------------------------------------------- kinematics
    def link_angles(self, q: np.ndarray) -> np.ndarray:
        """Absolute link angles phi_i = q_0 + ... + q_i (rad), shape (n,)."""
        return np.cumsum(q)

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Positions of joints 0..n-1 and the end effector, shape (n+1, 2) (m)."""
        phi = np.cumsum(q)
        pts = np.empty((self.n + 1, 2))
        pts[0] = self.base
        pts[1:, 0] = self.base[0] + np.cumsum(self.lengths * np.cos(phi))
        pts[1:, 1] = self.base[1] + np.cumsum(self.lengths * np.sin(phi))
        return pts

    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose ``(x, y, phi)`` (m, m, rad) with phi = sum(q)."""
        phi = np.cumsum(q)
        return np.array([self.base[0] + self.lengths @ np.cos(phi),
                         self.base[1] + self.lengths @ np.sin(phi), phi[-1]])

    def _lever_arms(self, q: np.ndarray):
        """Components of ``r_j = p_n - p_j`` for every joint j: reverse cumulative sums of
        ``L_i cos phi_i`` and ``L_i sin phi_i`` (each (n,))."""
        J = self._rotated_lever_arms(q)
        return J[1], -J[0]

    def _rotated_lever_arms(self, q: np.ndarray) -> np.ndarray:
        # One (2, n) reverse cumulative sum is cheaper than two 1-D ones.
        phi = q.cumsum()
        E = np.empty((2, phi.shape[0]))
        np.multiply(self.lengths, np.sin(phi), out=E[0])
        np.negative(E[0], out=E[0])
        np.multiply(self.lengths, np.cos(phi), out=E[1])
        return E[:, ::-1].cumsum(axis=1)[:, ::-1]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Position Jacobian J (2, n): ``xd = J qd`` (m/rad)."""
        return self._rotated_lever_arms(q)

    def jacobian_posture(self, q: np.ndarray) -> np.ndarray:
        """Position-and-posture Jacobian J_p (3, n), the lecture's ``r_p = J_p θ̇``."""
        Jp = np.empty((3, self.n))
        Jp[:2] = self._rotated_lever_arms(q)
        Jp[2] = 1.0
        return Jp

    def jdot_qd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The velocity-product term J̇ q̇ (2,) (m/s²): ``xdd = J qdd + J̇ q̇``.

        .. math:: \\dot J \\dot q = -\\sum_i L_i \\dot\\phi_i^2 (\\cos\\phi_i, \\sin\\phi_i)
        """
        phi = q.cumsum()
        w2 = qd.cumsum() ** 2 * self.lengths
        return -np.array([w2 @ np.cos(phi), w2 @ np.sin(phi)])

    # ------------------------------------------------------ inverse kinematics
    def redundant_parameters(self, q: np.ndarray) -> np.ndarray:
        """The lecture's redundant parameters of a configuration: [phi_2, ..., phi_{n-1}] (rad)."""
        return np.cumsum(q)[2:]

    def ik_2r(self, x: float, y: float, elbow: int = 1) -> IKResult:
        """Closed-form IK of the first two links to the point (x, y) (see :func:`solve_2r`)."""
        return solve_2r(x - self.base[0], y - self.base[1], self.lengths[0], self.lengths[1], elbow)

    def ik_from_redundant(self, x: float, y: float, params, elbow: int = 1,
                          q_ref: np.ndarray | None = None) -> IKResult:
        """IK of an nR chain from its n-2 redundant parameters (lecture §2, §4.3).

        ``params = [phi_2, ..., phi_{n-1}]`` are the absolute angles of the distal links;
        the wrist ``p_2 = (x, y) - sum_{i>=2} L_i e(phi_i)`` is solved in closed form for
        joints 0 and 1; then ``q_i = phi_i - phi_{i-1}``. For a 2R chain ``params`` is empty.
        For 3R, ``params = [phi]`` is the closed-form solution with the posture given.

        With ``q_ref`` each joint angle is shifted by 2πk to lie nearest it (continuity
        along a path); otherwise joint angles are wrapped to [-π, π).
        """
        if self.n <= _SMALL_N and q_ref is None:
            params = params.tolist() if isinstance(params, np.ndarray) and params.ndim == 1 else list(params)
            if len(params) == self.n - 2:
                return self._ik_from_redundant_small(float(x), float(y), params, elbow)
        params = np.asarray(params, dtype=float).reshape(-1)
        if params.shape[0] != self.n - 2:
            raise ParameterError("params", params, f"{self.n - 2} redundant parameters for a {self.n}R chain")
        if not np.all(np.isfinite(params)):
            return IKResult(False, None, f"redundant parameters {params.tolist()} are not finite")
        if params.size:
            Ld = self.lengths[2:]
            wx = x - Ld @ np.cos(params)
            wy = y - Ld @ np.sin(params)
        else:
            wx, wy = x, y
        r = solve_2r(wx - self.base[0], wy - self.base[1], self.lengths[0], self.lengths[1], elbow)
        if not r.ok:
            return r
        phi = np.empty(self.n)
        phi[0] = r.q[0]
        phi[1] = r.q[0] + r.q[1]
        phi[2:] = params
        q = np.empty(self.n)
        q[0] = phi[0]
        q[1:] = np.diff(phi)
        q = wrap_angle(q) if q_ref is None else unwrap_to(q, q_ref)
        return IKResult(True, q, "", r.distance, r.reach_min, r.reach_max)

    def _ik_from_redundant_small(self, x, y, params, elbow):
        for p in params:
            if not math.isfinite(p):
                return IKResult(False, None, f"redundant parameters {list(params)} are not finite")
        q, excess = self.ik_small(x, y, params, elbow)
        if q is None:
            return self.ik_from_redundant(x, y, np.asarray(params, dtype=float), elbow, q_ref=np.zeros(self.n))
        return IKResult(True, np.array(q), "", math.nan, abs(self._lengths_list[0] - self._lengths_list[1]),
                        self._lengths_list[0] + self._lengths_list[1])

    def ik_small(self, x: float, y: float, params: list, elbow: int = 1):
        """Plain-float :meth:`ik_from_redundant` for n <= 8: returns ``(q list, 0.0)`` or,
        when the wrist is out of the 2R annulus, ``(None, distance outside it in m)``.

        For small n the numpy call overhead dominates and the optimum-configuration
        resolver calls this about a hundred times per CP point.
        """
        ok, t0, t1, excess = redundant_wrist(x - self._base_x, y - self._base_y, self._lengths_list, params, elbow)
        if not ok:
            return None, excess
        q = [t0, t1]
        prev = t0 + t1
        for p in params:
            q.append(p - prev)
            prev = p
        pi = math.pi
        return [(a + pi) % TWO_PI - pi for a in q], 0.0

    def lever_arms_small(self, q) -> tuple[list, list]:
        """``r_j = p_n - p_j`` as plain float lists (fast path for n <= 8)."""
        L = self._lengths_list
        phi = 0.0
        cx, cy = [], []
        for li, qi in zip(L, q):
            phi += qi
            cx.append(li * math.cos(phi))
            cy.append(li * math.sin(phi))
        rx, ry = [0.0] * len(L), [0.0] * len(L)
        ax = ay = 0.0
        for j in range(len(L) - 1, -1, -1):
            ax += cx[j]
            ay += cy[j]
            rx[j] = ax
            ry[j] = ay
        return rx, ry

    def ik_3r_posture(self, x: float, y: float, phi: float, elbow: int = 1) -> IKResult:
        """Closed-form IK of a 3R arm with the end-effector posture φ given (lecture §2)."""
        if self.n != 3:
            raise ParameterError("n", self.n, "a 3R chain for ik_3r_posture")
        return self.ik_from_redundant(x, y, [phi], elbow)

    def within_limits(self, q: np.ndarray) -> bool:
        return bool((q >= self.q_min).all() and (q <= self.q_max).all())

    def describe(self) -> dict:
        """Plain-data description (for bags, logs and YAML)."""
        return {"name": self.name, "n": self.n, "lengths": self.lengths.tolist(),
                "masses": self.masses.tolist(), "com": self.com.tolist(),
                "inertias": self.inertias.tolist(), "tip_mass": self.tip_mass,
                "armature": self.armature.tolist(),
                "q_min": self.q_min.tolist(), "q_max": self.q_max.tolist(),
                "qd_max": self.qd_max.tolist(), "tau_max": self.tau_max.tolist(),
                "base": self.base.tolist(), "gravity": self.gravity}
