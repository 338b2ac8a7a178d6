"""Planar closed-loop mechanisms of two legs: four-bar, five-bar, redundant 6-DOF.

Lecture reference: ../shared/seeds/000, §5 "Optimum motion control of closed-loop
mechanisms based on dexterity" (loop-closure equations, the matrix ``U`` of the passive
joint errors, the transmission index τ, the objective Φ = τⁿ W, the redundant
closed-loop planar manipulator with 6 DOF) and Homework 4 (τ of the four-bar).

Model
-----
Two serial legs start at the base pivots ``base_a`` and ``base_b``. Leg a has
``k_a >= 0`` actuated links (``lengths_a``) followed by one passive distal link of
length ``la``; leg b likewise (``lengths_b``, ``lb``). The two distal tips are pinned
together at the end effector P::

    base_a -- actuated links of leg a --> A --(la, passive)--> P
    base_b -- actuated links of leg b --> B --(lb, passive)--> P

Conventions
-----------
* ``q`` (n,), n = k_a + k_b: leg a's *relative* actuated joint angles followed by leg
  b's (rad). Within a leg, as in :class:`~redlink.mechanisms.serial_chain.SerialChain`,
  the absolute link angles are ``phi = cumsum(q_leg)`` measured from the x axis, and
  ``A = base_a + sum_i L_i e(phi_i)`` with ``e(t) = (cos t, sin t)``. A leg with no
  actuated link has its end at its base (``B = base_b`` for the four-bar's rocker).
* Passive variables ``γ = (γ1, γ2)``: the *absolute* angles of the distal links la, lb.
* Loop closure (lecture §5 (1)): ``A + la e(γ1) = B + lb e(γ2) = P``.
* Assembly branch ``branch = +1``: P lies to the left of the directed line A→B
  (``(B - A) × (P - A) > 0``); ``-1``: to the right. With this convention
  ``det U = la lb sin(γ1 - γ2) = -branch |AB| h`` where h is the distance from P to
  the line AB, so ``det U`` keeps the sign ``-branch`` and only vanishes at a singular
  configuration (P on the line AB: the distal links aligned).
* Elbow signs ``elbows = (e_a, e_b)``: the branch of the closed-form 2R solution
  (:func:`~redlink.mechanisms.serial_chain.solve_2r`) used by the inverse kinematics of
  each leg; ``+1`` is the lecture's branch (the second link of the leg turned
  counter-clockwise relative to the first, elbow to the right of the line from the
  base to the target), ``-1`` the mirror. Ignored for a leg without actuated links.
* Redundant parameters (for ``ik_from_redundant``), leg a's then leg b's: for a leg of
  k >= 2 actuated links the absolute angles ``[phi_2, ..., phi_{k-1}, γ]`` of its links
  after the first two (the last one is the passive distal link), so its first two
  actuated joints are solved in closed form; a leg of k = 1 has none (a 2R chain from
  its base to P); a leg of k = 0 has none and constrains P to the circle (base, l).
  The count ``n_ik_params = sum(max(k - 1, 0))`` equals ``n_redundant = n - 2`` except
  for the four-bar (``n_redundant = -1``, ``n_ik_params = 0``).

Masses and inertias are given per link in the order ``[leg a actuated..., la,
leg b actuated..., lb]`` (n + 2 links); :mod:`redlink.dynamics` will use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..validation import ParameterError, finite_array, finite_float, positive_float
from .presets import MECHANISMS
from .serial_chain import IKResult, actuator_limits, redundant_wrist, solve_2r, unwrap_to, wrap_angle

TWO_PI = 2.0 * math.pi
LINK_DENSITY = 2.0  # kg/m: default mass per unit length (light aluminium links, as presets.py)
_CLOSE_TOL = 1e-12   # relative tolerance on |AB| at the closable limits
_ATTAIN_TOL = 1e-9   # max |det U| within this fraction of la*lb counts as attaining the bound
#: What τ = |det U| / max|det U| divides by (ClosedChain.tau_normalisation).
TAU_NORMALISATIONS = ("analytic", "reachable")


class ClosureError(ParameterError):
    """The legs cannot close at the given actuated coordinates ``q``.

    Raised by the methods that need an assembled configuration
    (``forward_kinematics``, ``jacobian``, ``U``, ``transmission_index``, ...).
    ``reason`` is the :attr:`ClosureResult.reason` with the numbers.
    """

    def __init__(self, q: Any, reason: str, expected: str = "a configuration whose legs close"):
        self.reason = reason
        super().__init__("q", q, f"{expected} ({reason})")


@dataclass(frozen=True)
class ClosureResult:
    """Outcome of :meth:`ClosedChain.assemble`.

    Attributes
    ----------
    ok : bool
        True when the loop closes.
    p : (2,) ndarray or None
        End-effector position P (m); None when ``ok`` is False (never NaN).
    gammas : (2,) ndarray or None
        Passive angles (γ1, γ2) (rad), absolute, in (-π, π]; None when ``ok`` is False.
    reason : str
        Empty when ok; otherwise why, in words and numbers.
    distance : float
        |AB| (m), the distance between the ends of the actuated parts of the legs.
    d_min, d_max : float
        Closable distances ``[|la - lb|, la + lb]`` (m).
    a_end, b_end : (2,) ndarray or None
        The points A and B (m).
    """

    ok: bool
    p: np.ndarray | None
    gammas: np.ndarray | None
    reason: str = ""
    distance: float = float("nan")
    d_min: float = float("nan")
    d_max: float = float("nan")
    a_end: np.ndarray | None = None
    b_end: np.ndarray | None = None


def _sign_pair(name: str, value: Any) -> tuple[int, int]:
    allowed = "a pair of branch signs (+1 or -1), one per leg (leg a, leg b)"
    try:
        vals = tuple(value)
    except TypeError:
        raise ParameterError(name, value, allowed) from None
    if len(vals) != 2 or any(isinstance(v, bool) or v not in (1, -1) for v in vals):
        raise ParameterError(name, value, allowed)
    return int(vals[0]), int(vals[1])


def _leg_ends_batch(base: np.ndarray, L: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Ends of the actuated part of one leg for many configurations: Q (m, k) -> (m, 2)."""
    if L.shape[0] == 0:
        return np.broadcast_to(base, (Q.shape[0], 2)).copy()
    phi = np.cumsum(Q, axis=1)
    return base + np.stack((np.cos(phi) @ L, np.sin(phi) @ L), axis=1)


@dataclass(frozen=True, eq=False)
class ClosedChain:
    """A planar closed-loop mechanism of two legs pinned together at the end effector.

    Parameters
    ----------
    lengths_a : (k_a,) lengths of leg a's actuated links (m), > 0; may be empty.
    la : length of leg a's passive distal link (m), > 0.
    lengths_b : (k_b,) lengths of leg b's actuated links (m), > 0; may be empty.
    lb : length of leg b's passive distal link (m), > 0.
    base_a, base_b : (2,) base pivots of the legs (m).
    branch : assembly branch, +1 (P left of the directed line A→B) or -1 (right).
    elbows : (e_a, e_b), branch signs (±1) of the closed-form 2R inverse kinematics of
        each leg (see the module docstring); chosen so that the solutions lie on
        ``branch``.
    masses : (n+2,) link masses (kg), order ``[leg a actuated, la, leg b actuated, lb]``.
        Default ``2 kg/m × length``.
    com : (n+2,) distance from each link's proximal joint to its centre of mass (m).
        Default half the length.
    inertias : (n+2,) inertia of each link about its centre of mass (kg·m²).
        Default ``m L² / 12`` (slender rod).
    q_min, q_max : (n,) actuated joint position limits (rad). Default ±π.
    qd_max : (n,) actuated joint speed limits (rad/s), > 0. Default inf.
    tau_max : (n,) actuated joint torque limits (N·m), > 0. Default inf.
    gravity : acceleration of gravity along -y (m/s²), >= 0.
    name : a label, used in logs and bags.
    tau_normalisation : the max|det U| that τ divides by (:meth:`transmission_index`):
        ``"analytic"`` (default, the lecture's) the bound ``la·lb``, so τ = |sin(γ1 − γ2)|
        for every mechanism; ``"reachable"`` :attr:`det_u_max`, the largest |det U| within
        the joint limits, so that τ reaches 1 somewhere even where the distal links can
        never be perpendicular (e.g. a four-bar whose transmission angle stays below 90°).

    Attributes set at construction
    ------------------------------
    det_u_bound : float
        The analytic bound ``la·lb`` of |det U| (m²).
    det_u_max : float
        ``max |det U|`` over the configurations within the joint limits (m²), found by
        sampling and bounded local optimisation (:meth:`_maximise_det_u`); equal to
        ``det_u_bound`` exactly when the bound is attained (within 1e-9 relative).
    det_u_argmax : (n,) a configuration attaining ``det_u_max``.

    Examples
    --------
    The five-bar's transmission index is |sin(γ1 − γ2)| (lecture §5 (6)):

    >>> m = ClosedChain([0.2], 0.25, [0.2], 0.25, (-0.1, 0.0), (0.1, 0.0))
    >>> c = m.assemble([2.0, 1.0])
    >>> bool(abs(m.transmission_index([2.0, 1.0]) - abs(math.sin(c.gammas[0] - c.gammas[1]))) < 1e-12)
    True
    """

    lengths_a: np.ndarray
    la: float
    lengths_b: np.ndarray
    lb: float
    base_a: np.ndarray
    base_b: np.ndarray
    branch: int = 1
    elbows: tuple = (1, 1)
    masses: np.ndarray | None = None
    com: np.ndarray | None = None
    inertias: np.ndarray | None = None
    q_min: np.ndarray | None = None
    q_max: np.ndarray | None = None
    qd_max: np.ndarray | None = None
    tau_max: np.ndarray | None = None
    gravity: float = 0.0
    name: str = "closed_chain"
    tau_normalisation: str = "analytic"
    det_u_bound: float = field(init=False, repr=False)
    det_u_max: float = field(init=False, repr=False)
    det_u_argmax: np.ndarray = field(init=False, repr=False)

    # ------------------------------------------------------------ construction
    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        La = finite_array("lengths_a", [] if self.lengths_a is None else self.lengths_a,
                          low=0.0, low_open=True, unit="m")
        Lb = finite_array("lengths_b", [] if self.lengths_b is None else self.lengths_b,
                          low=0.0, low_open=True, unit="m")
        put("lengths_a", La)
        put("lengths_b", Lb)
        put("la", positive_float("la", self.la, unit="m"))
        put("lb", positive_float("lb", self.lb, unit="m"))
        n = La.shape[0] + Lb.shape[0]
        if n < 1:
            raise ParameterError("lengths_a", La, "at least one actuated link in lengths_a or lengths_b "
                                 "(with none the mechanism is a rigid triangle)")
        put("base_a", finite_array("base_a", self.base_a, size=2, unit="m"))
        put("base_b", finite_array("base_b", self.base_b, size=2, unit="m"))
        if isinstance(self.branch, bool) or self.branch not in (1, -1):
            raise ParameterError("branch", self.branch, "+1 (P to the left of the directed line A→B) "
                                 "or -1 (to the right)")
        put("branch", int(self.branch))
        put("elbows", _sign_pair("elbows", self.elbows))

        links = np.concatenate((La, [self.la], Lb, [self.lb]))
        m = n + 2
        put("masses", LINK_DENSITY * links if self.masses is None else
            finite_array("masses", self.masses, size=m, low=0.0, unit="kg"))
        put("com", links / 2.0 if self.com is None else
            finite_array("com", self.com, size=m, low=0.0, unit="m"))
        put("inertias", self.masses * links ** 2 / 12.0 if self.inertias is None else
            finite_array("inertias", self.inertias, size=m, low=0.0, unit="kg·m²"))
        for key, value in actuator_limits(self.q_min, self.q_max, self.qd_max, self.tau_max, n).items():
            put(key, value)
        put("gravity", finite_float("gravity", self.gravity, low=0.0, unit="m/s²"))
        if not isinstance(self.name, str):
            raise ParameterError("name", self.name, "a string")
        if self.tau_normalisation not in TAU_NORMALISATIONS:
            raise ParameterError("tau_normalisation", self.tau_normalisation,
                                 "one of " + ", ".join(TAU_NORMALISATIONS) + " (the max|det U| that τ divides by: "
                                 "analytic la·lb, the lecture's, or reachable within the joint limits)")

        for arr in (La, Lb, self.masses, self.com, self.inertias, self.q_min, self.q_max,
                    self.qd_max, self.tau_max, self.base_a, self.base_b):
            arr.setflags(write=False)

        # plain-float copies for the fast pure-Python kinematics
        put("_base_a_t", tuple(self.base_a.tolist()))
        put("_base_b_t", tuple(self.base_b.tolist()))
        put("_la_t", tuple(La.tolist()))
        put("_lb_t", tuple(Lb.tolist()))
        put("det_u_bound", self.la * self.lb)
        det_max, q_star = self._maximise_det_u()
        q_star.setflags(write=False)
        put("det_u_max", det_max)
        put("det_u_argmax", q_star)
        put("_tau_normaliser", self.det_u_bound if self.tau_normalisation == "analytic" else det_max)

    def replace(self, **changes: Any) -> "ClosedChain":
        """A copy with some parameters changed (validated again)."""
        kwargs = {f.name: getattr(self, f.name) for f in fields(self) if f.init}
        kwargs.update(changes)
        return ClosedChain(**kwargs)

    # ------------------------------------------------------------------ sizes
    @property
    def k_a(self) -> int:
        """Number of actuated links of leg a."""
        return self.lengths_a.shape[0]

    @property
    def k_b(self) -> int:
        """Number of actuated links of leg b."""
        return self.lengths_b.shape[0]

    @property
    def n(self) -> int:
        """Number of actuated coordinates n = k_a + k_b (= the mechanism's DOF)."""
        return self.k_a + self.k_b

    @property
    def n_redundant(self) -> int:
        """Degree of redundancy for a 2-D position task, n - 2.

        2 → 0 for the five-bar, 6 → 4 for the redundant closed-loop manipulator. The
        four-bar has 1 DOF and **no** position task: P can only move along its coupler
        curve, so ``n_redundant = -1`` (one constraint short); a resolver must refuse a
        mechanism with ``n_redundant < 0`` for a position task. See :attr:`n_ik_params`
        for the number of parameters ``ik_from_redundant`` takes.
        """
        return self.n - 2

    @property
    def n_ik_params(self) -> int:
        """Number of redundant parameters of :meth:`ik_from_redundant`: sum(max(k - 1, 0))."""
        return max(self.k_a - 1, 0) + max(self.k_b - 1, 0)

    @property
    def link_lengths(self) -> np.ndarray:
        """All n + 2 link lengths (m) in the order [leg a actuated, la, leg b actuated, lb]."""
        return np.concatenate((self.lengths_a, [self.la], self.lengths_b, [self.lb]))

    # --------------------------------------------------------------- helpers
    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ParameterError("q", q, f"an array of {self.n} actuated joint angles (rad): "
                                 f"leg a's {self.k_a} then leg b's {self.k_b}")
        return q

    # The kinematics below run in plain Python floats: for legs of a few links this is
    # several times faster than numpy's per-call overhead (objectives call them per step).
    def _geom(self, q: np.ndarray):
        """Leg geometry at ``q``: per leg ``(x_end, y_end, phis, lcs, lss)`` with the
        absolute angles phi_i and the link vectors ``L_i cos phi_i``, ``L_i sin phi_i``."""
        ql = q.tolist()
        ka = self.k_a
        out = []
        for (bx, by), L, qs in ((self._base_a_t, self._la_t, ql[:ka]), (self._base_b_t, self._lb_t, ql[ka:])):
            x, y, phi = bx, by, 0.0
            phis, lcs, lss = [], [], []
            for Li, qi in zip(L, qs):
                phi += qi
                c, s = Li * math.cos(phi), Li * math.sin(phi)
                x += c
                y += s
                phis.append(phi)
                lcs.append(c)
                lss.append(s)
            out.append((x, y, phis, lcs, lss))
        return out

    def _ends(self, q: np.ndarray):
        """The ends A, B (2,) of the actuated parts of the legs (m)."""
        ga, gb = self._geom(q)
        return np.array(ga[:2]), np.array(gb[:2])

    def _pin(self, ax: float, ay: float, bx: float, by: float):
        """Intersection of the circles (A, la) and (B, lb) on the declared branch.

        Returns ``(reason, D, px, py, g1, g2)``; ``reason`` is "" when the loop closes.
        """
        la, lb = self.la, self.lb
        dx, dy = bx - ax, by - ay
        D = math.hypot(dx, dy)
        dmin, dmax = abs(la - lb), la + lb
        tol = _CLOSE_TOL * max(1.0, dmax)
        if not math.isfinite(D):
            return f"the ends A = ({ax}, {ay}), B = ({bx}, {by}) are not finite", D, 0.0, 0.0, 0.0, 0.0
        if D > dmax + tol:
            return (f"the legs cannot close: the distance |AB| = {D:.6g} m between the ends of the actuated "
                    f"parts exceeds la + lb = {dmax:.6g} m (closable distances [{dmin:.6g}, {dmax:.6g}] m)",
                    D, 0.0, 0.0, 0.0, 0.0)
        if D < dmin - tol:
            return (f"the legs cannot close: the distance |AB| = {D:.6g} m between the ends of the actuated "
                    f"parts is below |la - lb| = {dmin:.6g} m (closable distances [{dmin:.6g}, {dmax:.6g}] m)",
                    D, 0.0, 0.0, 0.0, 0.0)
        if D <= tol:
            return (f"the legs cannot close uniquely: A and B coincide (distance |AB| = {D:.3g} m) and "
                    f"la = lb = {la:.6g} m, so P may be anywhere on a circle", D, 0.0, 0.0, 0.0, 0.0)
        ux, uy = dx / D, dy / D
        a = (la * la - lb * lb + D * D) / (2.0 * D)
        h = math.sqrt(max(la * la - a * a, 0.0)) * self.branch
        px = ax + a * ux - h * uy
        py = ay + a * uy + h * ux
        return "", D, px, py, math.atan2(py - ay, px - ax), math.atan2(py - by, px - bx)

    def _close(self, A: np.ndarray, B: np.ndarray) -> ClosureResult:
        """:meth:`_pin` as a :class:`ClosureResult`."""
        reason, D, px, py, g1, g2 = self._pin(float(A[0]), float(A[1]), float(B[0]), float(B[1]))
        common = dict(distance=D, d_min=abs(self.la - self.lb), d_max=self.la + self.lb, a_end=A, b_end=B)
        if reason:
            return ClosureResult(False, None, None, reason, **common)
        return ClosureResult(True, np.array([px, py]), np.array([g1, g2]), "", **common)

    def _solved(self, q):
        """Checked q, leg geometry and (px, py, g1, g2); raises :class:`ClosureError`."""
        q = self._check_q(q)
        ga, gb = geom = self._geom(q)
        reason, _, px, py, g1, g2 = self._pin(ga[0], ga[1], gb[0], gb[1])
        if reason:
            raise ClosureError(q, reason)
        return q, geom, px, py, g1, g2

    def _assembled(self, q) -> ClosureResult:
        c = self.assemble(q)
        if not c.ok:
            raise ClosureError(np.asarray(q, dtype=float), c.reason)
        return c

    @staticmethod
    def _leg_jacobian_cols(lcs, lss):
        """Columns (2-tuples) of the Jacobian of a leg's end w.r.t. its relative angles:
        ``J[:, j] = R90 (end − p_j) = (−Σ_{i>=j} L_i sin phi_i, Σ_{i>=j} L_i cos phi_i)``."""
        cols = []
        sx = sy = 0.0
        for c, s in zip(reversed(lcs), reversed(lss)):
            sx += c
            sy += s
            cols.append((-sy, sx))
        cols.reverse()
        return cols

    # ------------------------------------------------------------ kinematics
    def assemble(self, q) -> ClosureResult:
        """Close the loop at the actuated coordinates ``q`` (lecture §5 (1)).

        .. math::
            A = b_a + \\sum_i L^a_i e(\\phi^a_i),\\quad B = b_b + \\sum_i L^b_i e(\\phi^b_i),\\\\
            P = A + \\alpha\\,\\hat u + \\sigma h\\,R_{90}\\hat u,\\quad
            \\hat u = \\frac{B - A}{D},\\ D = |AB|,\\
            \\alpha = \\frac{l_a^2 - l_b^2 + D^2}{2D},\\ h = \\sqrt{l_a^2 - \\alpha^2}

        with σ = ``branch``; γ1 = atan2(P − A), γ2 = atan2(P − B). The loop closes iff
        ``|la − lb| <= D <= la + lb``; otherwise ``ok`` is False and ``reason`` gives D and
        the interval (never NaN).

        Parameters
        ----------
        q : (n,) actuated joint angles (rad), leg a's then leg b's.

        Returns
        -------
        ClosureResult
        """
        q = self._check_q(q)
        if not np.all(np.isfinite(q)):
            return ClosureResult(False, None, None, f"joint angles q = {q.tolist()} are not finite",
                                 d_min=abs(self.la - self.lb), d_max=self.la + self.lb)
        A, B = self._ends(q)
        return self._close(A, B)

    def passive_angles(self, q) -> np.ndarray:
        """Passive angles γ = (γ1, γ2) (rad), shape (2,); raises :class:`ClosureError`."""
        _, _, _, _, g1, g2 = self._solved(q)
        return np.array([g1, g2])

    def forward_kinematics(self, q) -> np.ndarray:
        """End-effector position P = (x, y) (m), shape (2,).

        Raises :class:`ClosureError` (a :class:`~redlink.validation.ParameterError`) with
        the reason when the legs cannot close; call :meth:`assemble` to test first.
        """
        _, _, px, py, _, _ = self._solved(q)
        return np.array([px, py])

    def joint_positions(self, q) -> np.ndarray:
        """Points of both legs as one polyline, shape (n + 3, 2) (m), for drawing.

        Rows ``0 .. k_a``: leg a from ``base_a`` to A; row ``k_a + 1``: P; rows
        ``k_a + 2 .. n + 2``: leg b from B back to ``base_b``. For the four-bar:
        ``[base_a, crank tip A, P, base_b]`` (the ground link closes the drawing).
        Raises :class:`ClosureError` when the legs cannot close.
        """
        _, geom, px, py, _, _ = self._solved(q)
        pts = []
        for base, (_, _, _, lcs, lss) in zip((self.base_a, self.base_b), geom):
            leg = np.empty((len(lcs) + 1, 2))
            leg[0] = base
            leg[1:, 0] = base[0] + np.cumsum(lcs)
            leg[1:, 1] = base[1] + np.cumsum(lss)
            pts.append(leg)
        return np.vstack((pts[0], [[px, py]], pts[1][::-1]))

    def loop_residual(self, q, gammas) -> np.ndarray:
        """Loop-closure residual (2,) (m): ``A + la e(γ1) − (B + lb e(γ2))`` (lecture §5 (1))."""
        q = self._check_q(q)
        g1, g2 = np.asarray(gammas, dtype=float).reshape(2).tolist()
        A, B = self._geom(q)
        return np.array([A[0] + self.la * math.cos(g1) - B[0] - self.lb * math.cos(g2),
                         A[1] + self.la * math.sin(g1) - B[1] - self.lb * math.sin(g2)])

    def leg_elbows(self, q) -> tuple[int, int]:
        """Elbow sign of each leg's first two links at ``q`` (compare with ``elbows``).

        For a leg of k >= 1 actuated links: ``sign(wrap(phi_1 − phi_0))`` where phi_1 is
        the absolute angle of its second link (γ for k = 1); 0 for a leg without actuated
        links or a straight elbow. Raises :class:`ClosureError` when the legs cannot close.
        """
        _, geom, _, _, g1, g2 = self._solved(q)
        signs = []
        for (_, _, phis, _, _), g in zip(geom, (g1, g2)):
            if not phis:
                signs.append(0)
                continue
            second = phis[1] if len(phis) >= 2 else g
            signs.append(int(np.sign(wrap_angle(second - phis[0]))))
        return signs[0], signs[1]

    # ------------------------------------------------- transmission (lecture §5)
    @staticmethod
    def U_of(la: float, lb: float, gammas) -> np.ndarray:
        """``U(la, lb, γ1, γ2)`` (2, 2) (m) from the passive angles (see :meth:`U`)."""
        g1, g2 = gammas
        s1, c1, s2, c2 = math.sin(g1), math.cos(g1), math.sin(g2), math.cos(g2)
        return np.array([[-la * s1, lb * s2], [la * c1, -lb * c2]])

    def U(self, q, gammas=None) -> np.ndarray:
        """Matrix of the loop equations w.r.t. the passive variables, (2, 2) (m).

        Lecture §5 (5): ``U Δγ = v`` with

        .. math::
            U = \\frac{\\partial r}{\\partial \\gamma} =
            \\begin{bmatrix} -l_a \\sin\\gamma_1 & l_b \\sin\\gamma_2 \\\\
                             l_a \\cos\\gamma_1 & -l_b \\cos\\gamma_2 \\end{bmatrix}

        where r is :meth:`loop_residual`. ``gammas`` may be passed to skip assembling;
        otherwise they come from :meth:`assemble` (raises :class:`ClosureError`).
        """
        if gammas is None:
            gammas = self._solved(q)[4:]
        return self.U_of(self.la, self.lb, gammas)

    def det_U(self, q) -> float:
        """``det U = la lb sin(γ1 − γ2)`` (m²); its sign is ``-branch`` away from singularities."""
        g1, g2 = self._solved(q)[4:]
        return self.la * self.lb * math.sin(g1 - g2)

    @property
    def tau_normaliser(self) -> float:
        """The max|det U| (m²) that τ divides by: ``la·lb`` or :attr:`det_u_max`
        (:attr:`tau_normalisation`)."""
        return self._tau_normaliser

    def transmission_index(self, q) -> float:
        """Transmission index τ = |det U| / max|det U| ∈ [0, 1] (lecture §5 (6)).

        By default (``tau_normalisation = "analytic"``, the lecture's) the maximum is the
        analytic bound ``la·lb`` of |det U| = la lb |sin(γ1 − γ2)|, so

        .. math:: \\tau = |\\sin(\\gamma_1 - \\gamma_2)|

        as in the lecture's worked five-bar example. For the **four-bar** (leg a = crank +
        coupler, leg b = rocker), γ1 − γ2 is the angle between coupler and rocker at P,
        so τ = |sin μ| with μ the *transmission angle* (Homework 4), whether or not μ
        reaches 90° within the crank's range. With ``tau_normalisation = "reachable"`` the
        maximum is :attr:`det_u_max` over the configurations within the joint limits, and
        τ = |sin μ| / max|sin μ| (the two differ only where the distal links can never be
        perpendicular). τ = 0 at a singular configuration (distal links aligned). Raises
        :class:`ClosureError` when the legs cannot close.
        """
        g1, g2 = self._solved(q)[4:]
        return min(1.0, self.la * self.lb * abs(math.sin(g1 - g2)) / self._tau_normaliser)

    def _maximise_det_u(self) -> tuple[float, np.ndarray]:
        """max |det U| over the joint-limit box, numerically, and a maximiser.

        |det U| = la lb |sin μ| with cos μ = (la² + lb² − D²) / (2 la lb), D = |AB(q)|, so
        it grows as D² approaches D0² = la² + lb² (μ = 90°). The image of the (connected)
        box under D is an interval, so minimising ``((D² − D0²)/D0²)²`` (smooth, analytic
        gradient) by 4096 seeded random samples plus L-BFGS-B from the 6 best gives the
        maximum of |det U| within the limits. The result is compared with the analytic
        bound la·lb and snapped to it when within 1e-9 relative. Raises
        :class:`ParameterError` when no configuration within the limits closes, or when
        every one is singular.
        """
        n = self.n
        lo = np.array(self.q_min, dtype=float)
        hi = np.array(self.q_max, dtype=float)
        wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo > TWO_PI)
        # Angles are periodic: a window of one turn covers an unlimited joint.
        lo = np.where(wide, np.where(np.isfinite(lo), lo, np.where(np.isfinite(hi), hi - TWO_PI, -math.pi)), lo)
        hi = np.where(wide, lo + TWO_PI, hi)
        D0sq = self.la ** 2 + self.lb ** 2
        ka = self.k_a

        rng = np.random.default_rng(20230508)
        Q = lo + (hi - lo) * rng.random((4096, n))
        Q = np.vstack((Q, 0.5 * (lo + hi)))
        A = _leg_ends_batch(self.base_a, self.lengths_a, Q[:, :ka])
        B = _leg_ends_batch(self.base_b, self.lengths_b, Q[:, ka:])
        f = ((np.sum((A - B) ** 2, axis=1) - D0sq) / D0sq) ** 2

        def fun(q):
            ga, gb = self._geom(q)
            dx, dy = ga[0] - gb[0], ga[1] - gb[1]
            r = (dx * dx + dy * dy - D0sq) / D0sq
            # d(D²)/dq = ±2 (A − B)·J_leg
            g = [2.0 * (dx * jx + dy * jy) for jx, jy in self._leg_jacobian_cols(ga[3], ga[4])]
            g += [-2.0 * (dx * jx + dy * jy) for jx, jy in self._leg_jacobian_cols(gb[3], gb[4])]
            return r * r, 2.0 * r / D0sq * np.array(g)

        best_f, best_q = float(f.min()), Q[int(np.argmin(f))].copy()
        for i in np.argsort(f)[:6]:
            if best_f < 1e-28:
                break
            from scipy.optimize import minimize   # here: scipy.optimize costs a node 0.4 s at start-up
            res = minimize(fun, Q[i], jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                           options=dict(ftol=1e-30, gtol=1e-16, maxiter=200))
            if res.fun < best_f:
                best_f, best_q = float(res.fun), np.clip(res.x, lo, hi)

        A, B = self._ends(best_q)
        D = float(np.hypot(*(A - B)))
        c = (D0sq - D * D) / (2.0 * self.la * self.lb)
        if abs(c) > 1.0 + _CLOSE_TOL:
            raise ParameterError(
                "geometry", {"lengths_a": self.lengths_a, "la": self.la, "lengths_b": self.lengths_b,
                             "lb": self.lb, "base_a": self.base_a, "base_b": self.base_b},
                f"legs that close somewhere within the joint limits: the distance |AB| between the "
                f"ends of the actuated parts comes no nearer to the closable range "
                f"[{abs(self.la - self.lb):.6g}, {self.la + self.lb:.6g}] m than {D:.6g} m")
        sin_mu = math.sqrt(max(0.0, 1.0 - c * c))
        if sin_mu <= 1e-9:
            raise ParameterError(
                "geometry", {"la": self.la, "lb": self.lb},
                "a mechanism that is not singular everywhere: within the joint limits |AB| is "
                f"always {D:.6g} m, so the distal links are always aligned (det U = 0)")
        if sin_mu >= 1.0 - _ATTAIN_TOL:
            return self.det_u_bound, best_q
        return self.det_u_bound * sin_mu, best_q

    # -------------------------------------------------------------- Jacobians
    def passive_jacobian(self, q) -> np.ndarray:
        """dγ/dq (2, n) (rad/rad) by implicit differentiation of the loop closure.

        .. math:: U\\,\\dot\\gamma = -(J_A \\dot q_a - J_B \\dot q_b)
            \\;\\Rightarrow\\; G = -U^{-1} [J_A,\\ -J_B]

        with J_A, J_B the (serial-chain) Jacobians of the ends A, B w.r.t. each leg's
        actuated angles. Raises :class:`ClosureError` when the legs cannot close and at a
        singular configuration (det U = 0), where γ̇ is not determined.
        """
        return self._jacobians(q)[1]

    def jacobian(self, q) -> np.ndarray:
        """Actuated-to-output Jacobian J (2, n) (m/rad): ``ṗ = J q̇``.

        Implicit differentiation of ``A(q_a) + la e(γ1) = B(q_b) + lb e(γ2)``:

        .. math:: J = [J_A,\\ 0] + l_a\\, e^{\\perp}(\\gamma_1)\\, G_1,\\quad
            G = -U^{-1} [J_A,\\ -J_B],\\ e^{\\perp}(t) = (-\\sin t, \\cos t)

        (equivalently ``J = [e1ᵀ; e2ᵀ]⁻¹ [e1ᵀ J_A, e2ᵀ J_B]``). J diverges as det U → 0,
        the reason the lecture weights the manipulability W with τⁿ. Raises
        :class:`ClosureError` when the legs cannot close or det U = 0.
        """
        return self._jacobians(q)[0]

    def _jacobians(self, q):
        q, (ga, gb), _, _, g1, g2 = self._solved(q)
        s1, c1, s2, c2 = math.sin(g1), math.cos(g1), math.sin(g2), math.cos(g2)
        la, lb = self.la, self.lb
        det = la * lb * (s1 * c2 - c1 * s2)
        if det == 0.0:
            raise ClosureError(q, "singular configuration: det U = 0, the distal links are aligned",
                               "a non-singular configuration")
        # G = −U⁻¹ v with U⁻¹ = [[−lb c2, −lb s2], [−la c1, −la s1]] / det and v the column
        # of [J_A, −J_B]; then J = [J_A, 0] + la e⊥(γ1) G[0].
        jx, jy, g0, g1r = [], [], [], []
        for sign, cols in ((1.0, self._leg_jacobian_cols(ga[3], ga[4])),
                           (-1.0, self._leg_jacobian_cols(gb[3], gb[4]))):
            for vx, vy in cols:
                vx, vy = sign * vx, sign * vy
                G0 = lb * (c2 * vx + s2 * vy) / det
                g0.append(G0)
                g1r.append(la * (c1 * vx + s1 * vy) / det)
                ax, ay = (vx, vy) if sign > 0 else (0.0, 0.0)
                jx.append(ax - la * s1 * G0)
                jy.append(ay + la * c1 * G0)
        return np.array([jx, jy]), np.array([g0, g1r])

    # ------------------------------------------------------ inverse kinematics
    def redundant_parameters(self, q) -> np.ndarray:
        """Redundant parameters of a configuration, (n_ik_params,) (rad).

        Leg a's then leg b's; for a leg of k >= 2 actuated links ``[phi_2, ..., phi_{k-1},
        γ]`` (absolute angles; for 3 actuated links: the last actuated link and the
        passive distal link). The inverse of :meth:`ik_from_redundant` (warm starts).
        Raises :class:`ClosureError` when the legs cannot close.
        """
        _, geom, _, _, g1, g2 = self._solved(q)
        out = []
        for (_, _, phis, _, _), g in zip(geom, (g1, g2)):
            if len(phis) >= 2:
                out.extend(phis[2:])
                out.append(g)
        return np.array(out, dtype=float)

    def ik_from_redundant(self, x: float, y: float, params=(), elbow=None,
                          q_ref: np.ndarray | None = None, tol: float = 1e-9) -> IKResult:
        """Inverse kinematics from the redundant parameters (lecture §2, §5).

        Each leg with k >= 1 actuated links is a serial (k+1)-link chain from its base to
        P = (x, y): with its parameters ``[phi_2, ..., phi_{k-1}, γ]`` the point
        ``w = P − sum_{i>=2} l_i e(phi_i)`` is reached by its first two links in closed
        form (:func:`~redlink.mechanisms.serial_chain.solve_2r` with the leg's elbow
        sign); then ``q_i = phi_i − phi_{i−1}``. A leg without actuated links (the
        four-bar's rocker) requires ``| P − base | = l`` within ``tol`` (P on the coupler
        curve). Five-bar: ``params = []``; 6-DOF (3 + 1 per leg): ``params = [phi_2^a,
        γ1, phi_2^b, γ2]``.

        The solution is checked: it must lie on the declared assembly ``branch`` and
        :meth:`assemble` must give back P and γ; otherwise ``ok`` is False with the
        reason. Joint limits are not checked (see :meth:`within_limits`).

        Parameters
        ----------
        x, y : target (m).
        params : (n_ik_params,) redundant parameters (rad).
        elbow : None to use ``self.elbows``, or a pair (e_a, e_b) of ±1 overriding it.
        q_ref : (n,) with it each joint angle is shifted by 2πk to lie nearest it;
            otherwise joint angles are wrapped to [-π, π).
        tol : tolerance (m) of the rocker-circle test and of the reassembly check.

        Returns
        -------
        IKResult
            On a leg failure ``distance``, ``reach_min``, ``reach_max`` are that leg's
            (the wrist distance and its reachable annulus); otherwise |AB| and the
            closable interval [|la − lb|, la + lb].
        """
        params = np.asarray(params, dtype=float).reshape(-1)
        if params.shape[0] != self.n_ik_params:
            raise ParameterError("params", params, f"{self.n_ik_params} redundant parameters for "
                                 f"legs of {self.k_a} and {self.k_b} actuated links")
        elbows = self.elbows if elbow is None else _sign_pair("elbow", elbow)
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y) and np.all(np.isfinite(params))):
            return IKResult(False, None, f"target ({x}, {y}) or redundant parameters "
                                         f"{params.tolist()} are not finite")
        P = np.array([x, y])
        q = np.empty(self.n)
        gam = np.empty(2)
        legs = (("a", self.base_a, self.lengths_a, self.la, 0, 0),
                ("b", self.base_b, self.lengths_b, self.lb, self.k_a, max(self.k_a - 1, 0)))
        # a leg without actuated links first: its constraint is the more telling failure
        for i in sorted((0, 1), key=lambda j: legs[j][2].shape[0] != 0):
            nm, base, L, ld, off_q, off_p = legs[i]
            k = L.shape[0]
            rel = P - base
            if k == 0:
                d = math.hypot(*rel)
                if abs(d - ld) > tol:
                    return IKResult(False, None,
                                    f"leg {nm}: the target ({x:.6g}, {y:.6g}) is at distance {d:.6g} m from "
                                    f"base_{nm}, but leg {nm} has no actuated link and its passive link is "
                                    f"l{nm} = {ld:.6g} m long: the target is off the end effector's path "
                                    f"(the coupler curve)", d, ld, ld)
                gam[i] = math.atan2(rel[1], rel[0])
                continue
            chain = np.concatenate((L, [ld]))
            p_leg = params[off_p:off_p + k - 1]
            if k >= 2:
                rel = rel - np.array([chain[2:] @ np.cos(p_leg), chain[2:] @ np.sin(p_leg)])
            r = solve_2r(rel[0], rel[1], chain[0], chain[1], elbows[i])
            if not r.ok:
                return IKResult(False, None, f"leg {nm}: {r.reason}", r.distance, r.reach_min, r.reach_max)
            phi = np.concatenate(([r.q[0], r.q[0] + r.q[1]], p_leg))
            q[off_q] = phi[0]
            q[off_q + 1:off_q + k] = np.diff(phi[:k])
            gam[i] = phi[k]
        q = wrap_angle(q) if q_ref is None else unwrap_to(q, self._check_q(q_ref))

        A, B = self._ends(q)
        AB, AP = B - A, P - A
        D = float(np.hypot(*AB))
        dmin, dmax = abs(self.la - self.lb), self.la + self.lb
        side = (AB[0] * AP[1] - AB[1] * AP[0]) / max(D * self.la, 1e-300)  # sin of the angle BAP
        if side * self.branch < -1e-9:
            return IKResult(False, None,
                            f"the solution is on assembly branch {-self.branch:+d} (P to the "
                            f"{'right' if self.branch > 0 else 'left'} of A→B, sin∠BAP = {side:.3g}) but the "
                            f"mechanism is declared on branch {self.branch:+d} (elbows used: {elbows}); choose "
                            f"other elbows or redundant parameters", D, dmin, dmax)
        c = self._close(A, B)
        if not c.ok:
            return IKResult(False, None, f"the solution does not reassemble: {c.reason}", D, dmin, dmax)
        err = float(np.hypot(*(c.p - P)))
        gerr = float(np.max(np.abs(wrap_angle(c.gammas - gam))))
        if err > max(tol, 1e-8 * dmax) or gerr > 1e-6:
            return IKResult(False, None,
                            f"the solution does not reassemble to the target: |P − target| = {err:.3g} m, "
                            f"passive angle error {gerr:.3g} rad (near a singular configuration, "
                            f"det U = {self.la * self.lb * math.sin(c.gammas[0] - c.gammas[1]):.3g} m²)",
                            D, dmin, dmax)
        return IKResult(True, q, "", D, dmin, dmax)

    def ik_small(self, x: float, y: float, params, elbows=None):
        """Plain-float :meth:`ik_from_redundant` for the optimum resolver's search: ``(q
        list, 0.0)``, or ``(None, excess)`` where the full method's result is not ok, with
        ``excess`` the distance (m) by which that leg's wrist lies outside its 2R annulus (0
        for the other failures: wrong branch, no reassembly). The same formulas and checks
        as :meth:`ik_from_redundant` (tested against it) without its numpy calls and
        messages: ~10× faster, and the global search calls it thousands of times per point.
        Needs both legs with actuated links (the four-bar has no position task anyway).
        """
        ea, eb = self.elbows if elbows is None else elbows
        pi = math.pi
        plist = [float(v) for v in params]
        q = []
        gam = []
        off = 0
        for (bx, by), L, ld, e in ((self._base_a_t, self._la_t, self.la, ea), (self._base_b_t, self._lb_t, self.lb, eb)):
            k = len(L)
            p_leg = plist[off:off + k - 1]
            off += k - 1
            ok, t0, t1, excess = redundant_wrist(x - bx, y - by, list(L) + [ld], p_leg, e)
            if not ok:
                return None, excess
            phi = [t0, t0 + t1] + p_leg
            prev = 0.0
            for i in range(k):
                q.append((phi[i] - prev + pi) % TWO_PI - pi)
                prev = phi[i]
            gam.append(phi[k])
        # The reassembly check of ik_from_redundant: ends A, B from the wrapped q, branch, pin.
        ka = self.k_a
        ends = []
        for (bx, by), L, qs in ((self._base_a_t, self._la_t, q[:ka]), (self._base_b_t, self._lb_t, q[ka:])):
            ph = 0.0
            for li, qi in zip(L, qs):
                ph += qi
                bx += li * math.cos(ph)
                by += li * math.sin(ph)
            ends.append((bx, by))
        (ax, ay), (bx, by) = ends
        abx, aby, apx, apy = bx - ax, by - ay, x - ax, y - ay
        D = math.hypot(abx, aby)
        if (abx * apy - aby * apx) / max(D * self.la, 1e-300) * self.branch < -1e-9:
            return None, 0.0
        reason, _, px, py, g1, g2 = self._pin(ax, ay, bx, by)
        if reason:
            return None, 0.0
        tol = max(1e-9, 1e-8 * (self.la + self.lb))
        if math.hypot(px - x, py - y) > tol or max(abs((g1 - gam[0] + pi) % TWO_PI - pi),
                                                    abs((g2 - gam[1] + pi) % TWO_PI - pi)) > 1e-6:
            return None, 0.0
        return q, 0.0

    # ------------------------------------------------------------------ misc
    def within_limits(self, q) -> bool:
        """True when every actuated joint angle is within [q_min, q_max]."""
        q = self._check_q(q)
        return bool(np.all(q >= self.q_min) and np.all(q <= self.q_max))

    def describe(self) -> dict:
        """Plain-data description (for bags, logs and YAML)."""
        return {"name": self.name, "family": "closed_chain", "n": self.n, "n_redundant": self.n_redundant,
                "k_a": self.k_a, "k_b": self.k_b,
                "lengths_a": self.lengths_a.tolist(), "la": self.la,
                "lengths_b": self.lengths_b.tolist(), "lb": self.lb,
                "base_a": self.base_a.tolist(), "base_b": self.base_b.tolist(),
                "branch": self.branch, "elbows": list(self.elbows),
                "masses": self.masses.tolist(), "com": self.com.tolist(), "inertias": self.inertias.tolist(),
                "q_min": self.q_min.tolist(), "q_max": self.q_max.tolist(),
                "qd_max": self.qd_max.tolist(), "tau_max": self.tau_max.tolist(),
                "gravity": self.gravity, "det_u_max": self.det_u_max, "det_u_bound": self.det_u_bound,
                "tau_normalisation": self.tau_normalisation,
                "det_u_max_attains_bound": self.det_u_max == self.det_u_bound}


# ---------------------------------------------------------------------- presets
_FIELDS = {f.name for f in fields(ClosedChain) if f.init}


def _build(defaults: dict, overrides: dict) -> ClosedChain:
    unknown = sorted(set(overrides) - _FIELDS)
    if unknown:
        raise ParameterError(f"mechanism.{unknown[0]}", overrides[unknown[0]],
                             "a preset argument or one of " + ", ".join(sorted(_FIELDS)))
    params = dict(defaults)
    params.update({k: v for k, v in overrides.items() if v is not None})
    return ClosedChain(**params)


@MECHANISMS.register("four_bar")
def four_bar(ground: float = 0.3, crank: float = 0.1, coupler: float = 0.3, rocker: float = 0.25,
             **overrides) -> ClosedChain:
    """Four-bar linkage, 1 DOF (a Grashof crank-rocker by default: 0.1 + 0.3 <= 0.3 + 0.25).

    Leg a = crank (actuated, pivot ``base_a = (0, 0)``) + coupler (passive); leg b =
    rocker (passive) pivoting at ``base_b = (ground, 0)``; P is the coupler–rocker joint.
    τ = |sin μ| with μ the transmission angle (Homework 4). ``branch = +1``: P above the
    line from the crank tip to the rocker pivot. Other overrides: see :class:`ClosedChain`.
    """
    g = positive_float("mechanism.ground", ground, unit="m")
    return _build(dict(lengths_a=[positive_float("mechanism.crank", crank, unit="m")],
                       la=positive_float("mechanism.coupler", coupler, unit="m"),
                       lengths_b=[], lb=positive_float("mechanism.rocker", rocker, unit="m"),
                       base_a=[0.0, 0.0], base_b=[g, 0.0], branch=1, elbows=(1, 1), name="four_bar"),
                  overrides)


@MECHANISMS.register("five_bar")
def five_bar(crank: float = 0.2, distal: float = 0.25, half_span: float = 0.1, **overrides) -> ClosedChain:
    """Five-bar closed-loop mechanism with 2 DOF (lecture §5, "Closed-loop 2DOF mechanism").

    Cranks ``crank`` (actuated) pivoting at ``base_a = (-half_span, 0)`` and ``base_b =
    (+half_span, 0)``, distal links ``distal`` (passive); working region around y ≈ 0.3
    m. Elbows out: ``elbows = (-1, +1)`` (leg a's elbow to the left, leg b's to the
    right); ``branch = +1`` (P above A→B). τ = |sin(γ1 − γ2)|.
    """
    c = positive_float("mechanism.crank", crank, unit="m")
    d = positive_float("mechanism.distal", distal, unit="m")
    s = finite_float("mechanism.half_span", half_span, low=0.0, unit="m")
    return _build(dict(lengths_a=[c], la=d, lengths_b=[c], lb=d, base_a=[-s, 0.0], base_b=[s, 0.0],
                       branch=1, elbows=(-1, 1), name="five_bar"), overrides)


@MECHANISMS.register("closed_6dof")
def closed_6dof(lengths=(0.15, 0.1, 0.08), distal: float = 0.12, half_span: float = 0.1,
                **overrides) -> ClosedChain:
    """Redundant closed-loop planar manipulator with 6 DOF (lecture §5), redundancy 4.

    Each leg: three actuated links ``lengths`` then a passive distal link ``distal``;
    bases at ``(∓half_span, 0)``; elbows out ``(-1, +1)``, ``branch = +1``. Redundant
    parameters ``[phi_2^a, γ1, phi_2^b, γ2]``.
    """
    L = finite_array("mechanism.lengths", lengths, size=3, low=0.0, low_open=True, unit="m")
    d = positive_float("mechanism.distal", distal, unit="m")
    s = finite_float("mechanism.half_span", half_span, low=0.0, unit="m")
    return _build(dict(lengths_a=L, la=d, lengths_b=L.copy(), lb=d, base_a=[-s, 0.0], base_b=[s, 0.0],
                       branch=1, elbows=(-1, 1), name="closed_6dof"), overrides)


@MECHANISMS.register("closed_chain")
def closed_chain(**params) -> ClosedChain:
    """Any two-leg closed chain; see :class:`ClosedChain` for the parameters."""
    missing = [k for k in ("lengths_a", "la", "lengths_b", "lb", "base_a", "base_b") if params.get(k) is None]
    if missing:
        raise ParameterError(f"mechanism.{missing[0]}", None, "a value: the closed_chain preset needs "
                             "lengths_a, la, lengths_b, lb, base_a and base_b")
    return _build({}, params)
