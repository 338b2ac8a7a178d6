"""Segmented, decentralised gradient projection: K segments of a planar serial chain,
each owning a contiguous block of joints, resolve the CP task together by messages to
their two neighbours only (issue 16, part 2). No segment forms the chain's Jacobian.

The decomposition (exact, no approximation at ``segment_delay`` 0)
-------------------------------------------------------------------
Segment k owns joints J_k. For a planar serial chain the column of joint j is
``E r_j`` with ``r_j = p_e − p_j`` (the lever arm from joint j to the end effector, m)
and E the rotation by +90°; the posture row is 1. The minimum-norm (pseudo-inverse)
solution splits by blocks (Whitney 1969; the lecture's θ̇ = J⁺ṙ + (I − J⁺J)a):

    q̇_k = J_kᵀ λ,      λ = G⁻¹ ẋ,      G = J Jᵀ = Σ_k J_k J_kᵀ              (m×m, m = 2 or 3)

and for a planar chain G needs only the lever moments of every joint:

    G = E S Eᵀ,  S = Σ_j r_j r_jᵀ (m²);   with the posture  G_p = [[E S Eᵀ, E v], [(E v)ᵀ, n]],  v = Σ_j r_j (m)

so three (posture: six) numbers per segment are what the whole chain must add up. The
gradient of the manipulability w = sqrt(det S) (m²) with respect to joint k is also a
function of sums along the chain: turning joint k moves every r_j by ``E r_max(j,k)``, so

    ∂w/∂q_k   = w [ tr(S⁻¹ E T_k) + a_kᵀ S⁻¹ E r_k ]
    ∂w_p/∂q_k = w_p [ tr(C⁻¹ E T_k) + a_kᵀ C⁻¹ E r_k − vᵀ C⁻¹ E b_k / n ],     C = S − v vᵀ/n,  w_p = sqrt(n det C)

with the prefix sum ``a_k = Σ_{j≤k} r_j``, the suffix moment ``T_k = S − Σ_{j≤k} r_j r_jᵀ``
and ``b_k = (k+1) r_k + v − a_k`` (k counted from 0 at the base). A segment gets the parts
of these sums that belong to other segments from its neighbours' messages:

* forward (segment k → k+1), :class:`BaseMessage`: the receiver's base pose (x, y, angle)
  in the world frame and the moments (Σ1, Σp, Σp pᵀ) of the upstream joints' positions
  p_j (world). The receiver turns them into lever moments once it knows p_e:
  ``Σ r = c p_e − Σ p``, ``Σ r rᵀ = c p_e p_eᵀ − p_e Σpᵀ − Σp p_eᵀ + Σ p pᵀ``;
* backward (segment k+1 → k), :class:`TipMessage`: the end effector's pose relative to
  the receiver's tip, in the receiver's tip frame, and the lever moments (Σ1, Σr, Σr rᵀ)
  of the downstream joints in that frame (rotated, not translated: r is a difference).

Each moment comes twice: over every joint (for ∇Φ, as gradient projection computes it from
the full J) and weighted by health (0 for a failed joint: the masked G of ``J W``).
Everything else a step needs is a sum of per-segment m-vectors (``J_k g_k``, ``J_k q̇_k``,
J̇q̇'s terms ``−Σ L_i φ̇_i² (cos φ_i, sin φ_i)``) or a maximum (joint-speed ratio), which
a reduction round accumulates along the chain both ways (:class:`PartialSum`: forward the
sum over the upstream segments, backward over the downstream ones; a segment's total is
forward + own + backward).

One period (:class:`SegmentedResolver`) is gradient projection's own algorithm
(:mod:`redlink.redundancy.gradient_projection`), round by round:

1. kinematics at q_prev; reduction of ``J_k g_k`` (g = W∇Φ); each segment then takes
   ``Δq_k = J_kᵀ (y₀ − k dt y₁) + k dt g_k`` with ``[y₀ y₁] = G⁻¹ [e, J g]`` (e the pose
   error; G damped near a singularity, Nakamura & Hanafusa 1986);
2. ``newton_iterations − 1`` Newton corrections, each a kinematics round and
   ``Δq_k = J_kᵀ G⁻¹ e``;
3. kinematics at the new q; reduction of ``J_k q̇_null,k`` → ``q̇_k = q̇_null,k + J_kᵀ G⁻¹ (ẋ − J q̇_null)``
   (q̇_null = k W∇Φ);
4. reduction of ``J_k q̈_null,k``, J̇q̇ (the forward message carries the base rate
   Σ_{upstream} q̇), ``J_k q̇_k``, ``Σ q̇_k²`` and max |q̇|/q̇_max →
   ``q̈_k = q̈_null,k + J_kᵀ G⁻¹ (ẍ − J̇q̇ − J q̈_null)``, the speed scaling, ‖N q̇‖.

With ideal exchange the result equals the central gradient projection to rounding
(tests/unit/test_segmented.py: 1e-10).

Latency model (``segment_delay`` d, periods)
--------------------------------------------
Every message is delivered d periods after it was sent, per hop and per round: in
period t a segment reads the message its neighbour sent in the same round of period
t − d (the first d periods read period 0's). News from a segment h hops away is therefore
h·d periods old. d = 0 is the ideal exchange (every round's sweep completes within the
period). A message describes one period: a segment composes the message it passes on
with its own joints as they were in the period the received message describes (it
remembers its last d·(K−1) + 2 states), so its view is a consistent picture of the whole
chain at one period τ_k <= t, and it corrects (``SegmentedResolver._segments_solve``)

    e_k = (x_d(t) − x_d(t−1)) + (x_d(τ_k − 1) − x(q(τ_k))) / (1 + t − τ_k)

(feedforward of the target's motion plus the error it sees, with a gain that keeps the
delayed integrator stable), and its null-space step k·dt becomes k·dt/(1 + 2(t − τ_k)).
Ascent on a gradient L periods old is a delayed integrator with gain a = k·dt·μ (μ the
curvature of −Φ along the self-motion), stable for a < 2 sin(π/(2(2L+1))); the central
step needs a < 2, and 2/(1 + 2L) <= 2 sin(π/(2(2L+1))) (sin x >= 2x/π), so the scaled
step is stable wherever the central one is (linearised). That holds only if the view, ∇Φ
and the projection's sum J g are all of one period: :meth:`SegmentedResolver._late_gradient_round`
tags the sum with its period and each segment adds its term of that period, so the lag
of a segment is d·(K − 1) + d·max(k, K − 1 − k). (With sums that mixed periods a uniform
1000-link arm at k = 2.5, K = 2, d = 1 diverged even with the step divided by 5; without
the division it diverges in 18 periods, as the model says: a ≈ 1.75 at the path start.)
Its rates are its own joints' motion (``_finish``).
Combining late neighbours' poses with the own current joints instead, every segment
corrects errors the others have already corrected: K = 5, d = 1 lost the path on a
uniform 20-link arm.

Failed joints: a locked (or limp) joint has health weight 0 in its segment (its column
of J W is zero, its rates are zero), exactly as :mod:`redlink.redundancy.failures`.

Reference: D. E. Whitney, "Resolved motion rate control of manipulators and human
prostheses", IEEE Trans. Man-Machine Systems 10 (1969) (the pseudo-inverse rate
solution); A. Liégeois, "Automatic supervisory control of the configuration and behavior
of multibody mechanisms", IEEE Trans. SMC 7 (1977) (gradient projection); the lecture's
§2 (θ̇ = J⁺ṙ + (I − J⁺J)a) and §4.2 (w_p). The distributed sums are the standard
two-sweep (up and down the chain) reduction of a tree, as in the recursive (O(n))
kinematics of serial chains; the derivation of ∂w/∂q_k above is ours (checked against
:func:`redlink.objectives.manipulability.serial_gradient` in the tests).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from ..objectives.manipulability import Manipulability, PostureManipulability
from ..validation import ParameterError
from .base import RESOLVERS, ResolverStep, solve_small
from .gradient_projection import GradientProjectionResolver

__all__ = ["BaseMessage", "TipMessage", "PartialSum", "PointMoments", "LeverMoments", "Segment",
           "SegmentView", "SegmentedResolver", "segment_blocks"]

_NAN = float("nan")
#: With late messages the null-space step k·dt of a segment whose view is L periods old is
#: divided by 1 + LATE_NULL_SPACE_DIVISOR·L (module docstring, "Latency model": 2 keeps
#: the delayed ascent stable wherever the central step is).
LATE_NULL_SPACE_DIVISOR = 2.0


# ------------------------------------------------------------------ moments
@dataclass(frozen=True)
class _Moments:
    """Weighted moments of a set of 2-D vectors u_j: Σw (joints), Σw u (m), Σw u uᵀ (m², the
    entries xx, xy, yy)."""

    count: float = 0.0
    x: float = 0.0
    y: float = 0.0
    xx: float = 0.0
    xy: float = 0.0
    yy: float = 0.0

    @classmethod
    def of(cls, ux: np.ndarray, uy: np.ndarray, weights: np.ndarray):
        return cls(float(weights.sum()), float(weights @ ux), float(weights @ uy), float(weights @ (ux * ux)),
                   float(weights @ (ux * uy)), float(weights @ (uy * uy)))

    def plus(self, other):
        return type(self)(self.count + other.count, self.x + other.x, self.y + other.y, self.xx + other.xx,
                          self.xy + other.xy, self.yy + other.yy)


class PointMoments(_Moments):
    """The moments of joint positions p_j (world frame)."""

    def lever_moments(self, ex: float, ey: float) -> "LeverMoments":
        """The moments of the lever arms r_j = p_e − p_j to the end effector (ex, ey) (m)."""
        c = self.count
        return LeverMoments(c, c * ex - self.x, c * ey - self.y,
                            c * ex * ex - 2.0 * ex * self.x + self.xx,
                            c * ex * ey - ex * self.y - ey * self.x + self.xy,
                            c * ey * ey - 2.0 * ey * self.y + self.yy)


class LeverMoments(_Moments):
    """The moments of lever arms r_j = p_e − p_j (differences: a frame turns them, no shift)."""

    def rotated(self, angle: float) -> "LeverMoments":
        """The same moments in a frame turned by ``angle`` (rad): R v and R M Rᵀ."""
        c, s = math.cos(angle), math.sin(angle)
        xx = c * c * self.xx - 2.0 * c * s * self.xy + s * s * self.yy
        yy = s * s * self.xx + 2.0 * c * s * self.xy + c * c * self.yy
        xy = c * s * (self.xx - self.yy) + (c * c - s * s) * self.xy
        return LeverMoments(self.count, c * self.x - s * self.y, s * self.x + c * self.y, xx, xy, yy)


# ----------------------------------------------------------------- messages
@dataclass(frozen=True)
class BaseMessage:
    """Forward (segment k → k+1), each kinematics round: the receiver's base pose in the
    world frame (m, m, rad) and the moments of the positions of every joint before it."""

    x: float
    y: float
    angle: float
    joints: PointMoments           # every upstream joint (weight 1)
    healthy_joints: PointMoments   # weighted by health (0 for a failed joint)
    period: int = 0                # the period whose joint states it describes (latency model)


@dataclass(frozen=True)
class TipMessage:
    """Backward (segment k+1 → k), each kinematics round: the end effector's pose relative
    to the receiver's tip, in the receiver's tip frame (m, m, rad), and the lever moments
    of every joint after the receiver, in the same frame."""

    dx: float
    dy: float
    dangle: float
    levers: LeverMoments
    healthy_levers: LeverMoments
    period: int = 0                # the period whose joint states it describes (latency model)


@dataclass(frozen=True)
class PartialSum:
    """Both ways, each reduction round: the sum of the segments' task-space vectors
    (world frame) over the segments the message has passed, the largest of their scalars,
    and the sum of their joint rates (rad/s: forward, the receiver's base rate φ̇)."""

    values: np.ndarray
    maximum: float = 0.0
    joint_rate: float = 0.0
    period: int = 0                # latency model: the period whose joint states the sum is of

    def plus(self, other: "PartialSum | None") -> "PartialSum":
        if other is None:
            return self
        return PartialSum(self.values + other.values, max(self.maximum, other.maximum),
                          self.joint_rate + other.joint_rate, self.period)


# --------------------------------------------------------------------- view
@dataclass(frozen=True)
class SegmentView:
    """What a segment knows after a kinematics round, all in the world frame.

    jacobian : (2, n_k) its own block J_k (m/rad), columns E r_j;
    rx, ry : its own lever arms r_j = p_e − p_j (m);
    angles : its own absolute link angles φ_i (rad);
    end_effector : (x, y, φ) of p_e (m, m, rad);
    upstream : lever moments of every joint before it; levers, healthy : of the whole chain;
    """

    jacobian: np.ndarray
    rx: np.ndarray
    ry: np.ndarray
    angles: np.ndarray
    end_effector: tuple
    upstream: LeverMoments
    levers: LeverMoments
    healthy: LeverMoments

    def gram(self, posture: bool) -> np.ndarray:
        """G = Σ_k J_k W J_kᵀ (m², 2×2), with the posture row G_p (3×3): from the healthy moments."""
        h = self.healthy
        G = np.array([[h.yy, -h.xy], [-h.xy, h.xx]])      # E S Eᵀ
        if not posture:
            return G
        ux, uy = -h.y, h.x                                   # u = E v = J W 1
        return np.array([[G[0, 0], G[0, 1], ux], [G[1, 0], G[1, 1], uy], [ux, uy, h.count]])

    def pose_error(self, pose, posture: bool) -> np.ndarray:
        """x_d − x (m) and, with the posture, φ_d − φ wrapped to (−π, π] (rad), for the
        target pose ``(x_d, y_d, φ_d)``."""
        ex, ey, phi = self.end_effector
        return _pose_difference(pose, (ex, ey, phi), posture)

    def task_block(self, posture: bool, weights: np.ndarray) -> np.ndarray:
        """The segment's block of J W (with the posture row of ones when specified)."""
        J = self.jacobian * weights
        return np.vstack((J, weights)) if posture else J


def _pose(target) -> tuple[float, float, float]:
    """(x, y, φ) of a CP target (m, m, rad)."""
    return float(target.x[0]), float(target.x[1]), float(target.phi)


def _pose_difference(a, b, posture: bool) -> np.ndarray:
    """a − b for poses (x, y, φ): the position (m) and, with the posture, the angle wrapped
    to (−π, π] (rad)."""
    if posture:
        return np.array([a[0] - b[0], a[1] - b[1], math.remainder(a[2] - b[2], 2.0 * math.pi)])
    return np.array([a[0] - b[0], a[1] - b[1]])


def _indices(view: SegmentView) -> tuple[float, float, float]:
    """(w, w_p, cond) of the masked task Jacobian J W from the healthy moments: as
    :meth:`RedundancyResolver._indices` computes them from J (Schur complement for w_p)."""
    h = view.healthy
    a, b, d = h.yy, -h.xy, h.xx
    w = math.sqrt(max(a * d - b * b, 0.0))
    disc = math.sqrt(max((a - d) ** 2 + 4.0 * b * b, 0.0))
    lmax, lmin = 0.5 * (a + d + disc), 0.5 * (a + d - disc)
    cond = math.inf if lmin <= 1e-300 * max(lmax, 1.0) else math.sqrt(lmax / lmin)
    n = h.count
    if n < 3:
        return w, 0.0, cond
    ux, uy = -h.y, h.x
    det = n * ((a - ux * ux / n) * (d - uy * uy / n) - (b - ux * uy / n) ** 2)
    return w, math.sqrt(max(det, 0.0)), cond


# ------------------------------------------------------------------ segment
class Segment:
    """One segment: its own links, its own joints' state and health, nothing else.

    Parameters
    ----------
    lengths : (n_k,) its links' lengths (m).
    qd_max : (n_k,) its joints' speed limits (rad/s; inf: none).
    q_min, q_max : (n_k,) its joints' position limits (rad).
    base : (x, y) of the arm's base (m), for the first segment only (None for the others:
        their base pose comes from the upstream neighbour).
    is_last : True for the segment that carries the end effector.

    State (set by whoever runs the segment each period, :meth:`start_period`): ``q``, ``qd``
    (n_k,) (rad, rad/s), the setpoint of its own joints, ``weights`` (n_k,), 1 healthy,
    0 failed; and for the latency model its own past states (:meth:`state_at`) and the
    messages it received, by the period they describe (:meth:`keep`, :meth:`kept`).
    The kinematics methods are pure functions of an own state (q, weights) and the
    messages passed in.
    """

    def __init__(self, lengths, qd_max, q_min, q_max, base=None, is_last=False):
        self.lengths = np.array(lengths, dtype=float)
        self.qd_max = np.array(qd_max, dtype=float)
        self.q_min = np.array(q_min, dtype=float)
        self.q_max = np.array(q_max, dtype=float)
        self.base = None if base is None else (float(base[0]), float(base[1]))
        self.is_last = bool(is_last)
        n = self.lengths.shape[0]
        self.q = np.zeros(n)
        self.qd = np.zeros(n)
        self.weights = np.ones(n)
        self.history_length = 2
        self._states = {}      # period -> (q, weights, the target pose q was resolved for)
        self._received = {}    # (round, direction) -> {period: message}

    def forget(self) -> None:
        """Drop the remembered states and messages (a new path)."""
        self._states, self._received = {}, {}

    def start_period(self, period: int, q, qd, weights, resolved_for) -> None:
        """Its own joints' setpoint (q, q̇), health, and the target pose (x, y, φ) that q was
        resolved for, at the start of ``period``; remembered for the latency model."""
        self.q, self.qd, self.weights = np.array(q), np.array(qd), np.array(weights)
        self._states[period] = (self.q, self.weights, resolved_for)
        for old in [p for p in self._states if p <= period - self.history_length]:
            del self._states[old]

    def state_at(self, period: int):
        """(q, weights, resolved-for pose) at the start of ``period`` (the oldest kept if older)."""
        if period in self._states:
            return self._states[period]
        return self._states[min(self._states)]

    def keep(self, round_name: str, direction: str, message) -> None:
        """Remember a received message by the period it describes."""
        box = self._received.setdefault((round_name, direction), {})
        box[message.period] = message
        newest = max(box)
        for old in [p for p in box if p <= newest - self.history_length]:
            del box[old]

    def kept(self, round_name: str, direction: str, period: int):
        """The received message describing ``period`` (the nearest newer one, else the newest)."""
        box = self._received.get((round_name, direction))
        if not box:
            return None
        if period in box:
            return box[period]
        newer = [p for p in box if p >= period]
        return box[min(newer)] if newer else box[max(box)]

    def newest_period(self, round_name: str, direction: str, default: int) -> int:
        box = self._received.get((round_name, direction))
        return max(box) if box else default

    @property
    def n(self) -> int:
        return int(self.lengths.shape[0])

    # ------------------------------------------------------ own kinematics
    def _local_chain(self, q):
        """Own joints relative to the own base frame: link angles ψ_i (rad), joint
        positions (n_k,), tip position (m)."""
        psi = np.cumsum(q)
        lx, ly = self.lengths * np.cos(psi), self.lengths * np.sin(psi)
        jx = np.concatenate(([0.0], np.cumsum(lx)))
        jy = np.concatenate(([0.0], np.cumsum(ly)))
        return psi, jx[:-1], jy[:-1], jx[-1], jy[-1]

    def _base_pose(self, received: BaseMessage | None):
        if received is None:
            if self.base is None:
                raise ValueError("a segment after the first needs its upstream neighbour's BaseMessage")
            return self.base[0], self.base[1], 0.0, PointMoments(), PointMoments()
        return received.x, received.y, received.angle, received.joints, received.healthy_joints

    def forward_kinematics(self, received: BaseMessage | None, q, weights, period: int) -> BaseMessage:
        """The message to the downstream neighbour: its base pose (our tip) and the moments
        of every joint position up to and including ours, with our joints at ``q``."""
        bx, by, ba, joints, healthy = self._base_pose(received)
        psi, jx, jy, tx, ty = self._local_chain(q)
        c, s = math.cos(ba), math.sin(ba)
        px, py = bx + c * jx - s * jy, by + s * jx + c * jy
        ones = np.ones(self.n)
        return BaseMessage(bx + c * tx - s * ty, by + s * tx + c * ty, ba + float(psi[-1]),
                           joints.plus(PointMoments.of(px, py, ones)),
                           healthy.plus(PointMoments.of(px, py, weights)), period)

    def _end_effector_local(self, received: TipMessage | None, psi, tx, ty):
        """The end effector relative to the own base, in the own base frame (m, m, rad)."""
        if received is None:
            if not self.is_last:
                raise ValueError("a segment before the last needs its downstream neighbour's TipMessage")
            return tx, ty, float(psi[-1])
        c, s = math.cos(psi[-1]), math.sin(psi[-1])
        return tx + c * received.dx - s * received.dy, ty + s * received.dx + c * received.dy, \
            float(psi[-1]) + received.dangle

    def backward_kinematics(self, received: TipMessage | None, q, weights, period: int) -> TipMessage:
        """The message to the upstream neighbour: the end effector relative to our base
        (its tip) and the lever moments of our joints and every one after, in that frame."""
        psi, jx, jy, tx, ty = self._local_chain(q)
        ex, ey, ephi = self._end_effector_local(received, psi, tx, ty)
        rx, ry = ex - jx, ey - jy
        levers = LeverMoments.of(rx, ry, np.ones(self.n))
        healthy = LeverMoments.of(rx, ry, weights)
        if received is not None:
            levers = levers.plus(received.levers.rotated(psi[-1]))
            healthy = healthy.plus(received.healthy_levers.rotated(psi[-1]))
        return TipMessage(ex, ey, ephi, levers, healthy, period)

    def view(self, base: BaseMessage | None, tip: TipMessage | None, q, weights) -> SegmentView:
        """Its Jacobian block and the chain's sums from the two messages received (world
        frame), with its joints at ``q``."""
        bx, by, ba, joints, healthy_joints = self._base_pose(base)
        psi, jx, jy, tx, ty = self._local_chain(q)
        ex, ey, ephi = self._end_effector_local(tip, psi, tx, ty)
        c, s = math.cos(ba), math.sin(ba)
        # Lever arms are differences: rotate them into the world frame.
        lrx, lry = ex - jx, ey - jy
        rx, ry = c * lrx - s * lry, s * lrx + c * lry
        pex, pey = bx + c * ex - s * ey, by + s * ex + c * ey
        own = LeverMoments.of(rx, ry, np.ones(self.n))
        own_healthy = LeverMoments.of(rx, ry, weights)
        upstream = joints.lever_moments(pex, pey)
        levers = upstream.plus(own)
        healthy = healthy_joints.lever_moments(pex, pey).plus(own_healthy)
        if tip is not None:
            turn = ba + float(psi[-1])
            levers = levers.plus(tip.levers.rotated(turn))
            healthy = healthy.plus(tip.healthy_levers.rotated(turn))
        return SegmentView(np.vstack((-ry, rx)), rx, ry, ba + psi, (pex, pey, ba + ephi), upstream, levers, healthy)

    # ------------------------------------------------------------ objective
    def objective_gradient(self, view: SegmentView, posture: bool) -> np.ndarray:
        """∂w/∂q_j (posture: ∂w_p/∂q_j) for its own joints (m²/rad), from the chain's lever
        moments (module docstring); zero where the determinant vanishes."""
        rx, ry, up, tot = view.rx, view.ry, view.upstream, view.levers
        # Prefix sums over j ≤ k (global k): the upstream joints' and our own up to k.
        ax = up.x + np.cumsum(rx)
        ay = up.y + np.cumsum(ry)
        txx = tot.xx - (up.xx + np.cumsum(rx * rx))
        txy = tot.xy - (up.xy + np.cumsum(rx * ry))
        tyy = tot.yy - (up.yy + np.cumsum(ry * ry))
        if posture:
            n = tot.count
            if n < 3:
                return np.zeros(self.n)
            sxx, sxy, syy = tot.xx - tot.x * tot.x / n, tot.xy - tot.x * tot.y / n, tot.yy - tot.y * tot.y / n
        else:
            sxx, sxy, syy = tot.xx, tot.xy, tot.yy
        det = sxx * syy - sxy * sxy
        if det <= 1e-300:
            return np.zeros(self.n)
        # M = C⁻¹ (or S⁻¹)
        m00, m01, m11 = syy / det, -sxy / det, sxx / det
        # tr(M E T) = M01 (Txx − Tyy) + Txy (M11 − M00);  E r = (−r_y, r_x)
        trace = m01 * (txx - tyy) + txy * (m11 - m00)
        mer_x = -m00 * ry + m01 * rx          # (M E r)_x
        mer_y = -m01 * ry + m11 * rx          # (M E r)_y
        grad = trace + ax * mer_x + ay * mer_y
        if posture:
            k_plus_1 = up.count + np.arange(1, self.n + 1)
            bx = k_plus_1 * rx + tot.x - ax
            by = k_plus_1 * ry + tot.y - ay
            # vᵀ M E b / n
            mv_x, mv_y = m00 * tot.x + m01 * tot.y, m01 * tot.x + m11 * tot.y
            grad = grad - (mv_x * (-by) + mv_y * bx) / n
            return math.sqrt(n * det) * grad
        return math.sqrt(det) * grad

    # ------------------------------------------------------------ reductions
    def task_vector(self, view: SegmentView, joint_vector: np.ndarray, posture: bool) -> np.ndarray:
        """J_k W v_k (with the posture row: Σ W v_k) for a vector v_k on its own joints."""
        return view.task_block(posture, self.weights) @ joint_vector

    def velocity_product(self, view: SegmentView, base_rate: float, qd: np.ndarray) -> np.ndarray:
        """Its share of J̇q̇ (m/s²): −Σ_i L_i φ̇_i² (cos φ_i, sin φ_i), φ̇_i = base rate + Σ_{own ≤ i} q̇."""
        rates = base_rate + np.cumsum(qd)
        w2 = self.lengths * rates * rates
        return -np.array([w2 @ np.cos(view.angles), w2 @ np.sin(view.angles)])

    def limit_counts(self, qd: np.ndarray) -> tuple[float, int]:
        """(max |q̇|/q̇_max over its joints, how many of its joints are beyond their position limits)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = float(np.max(np.abs(qd) / self.qd_max)) if self.n else 0.0
        beyond = int(np.count_nonzero((self.q < self.q_min) | (self.q > self.q_max)))
        return ratio, beyond


def segment_blocks(n: int, segments: int) -> list[range]:
    """The joints of each of ``segments`` contiguous blocks of an n-joint chain, sizes
    differing by at most one (the first ones larger)."""
    size, extra = divmod(n, segments)
    out, start = [], 0
    for k in range(segments):
        stop = start + size + (1 if k < extra else 0)
        out.append(range(start, stop))
        start = stop
    return out


class _Channel:
    """One direction of one link between neighbours in one round: what is received is
    what was sent ``delay`` periods before (the oldest sent while fewer have been)."""

    def __init__(self, delay: int):
        self._sent = deque(maxlen=delay + 1)

    def send(self, message) -> None:
        self._sent.append(message)

    def receive(self):
        return self._sent[0] if self._sent else None


# ----------------------------------------------------------------- resolver
@RESOLVERS.register("segmented")
class SegmentedResolver(GradientProjectionResolver):
    """Gradient projection computed by K segments that exchange messages with their
    neighbours only (module docstring). Runs the K segments in this process, passing only
    their messages; a segment is handed its own joints' setpoint and health each period
    and nothing else.

    Parameters
    ----------
    segments : K, 1 <= K <= n (``resolver.segments``).
    segment_delay : d >= 0, periods each message takes per hop (``resolver.segment_delay``).
    gain, damping, singular_epsilon, newton_iterations : as gradient projection.
    """

    method = "segmented"
    native_failed_joints = True
    fast_path = False

    def __init__(self, mechanism, objective, segments: int = 2, segment_delay: int = 0, **kwargs):
        if not isinstance(mechanism, SerialChain):
            raise ParameterError("resolver.method", "segmented",
                                 f"a serial chain for the segmented method ({getattr(mechanism, 'name', '?')!r} "
                                 "is not one): gradient_projection or optimum")
        n = mechanism.n
        if isinstance(segments, bool) or int(segments) != segments or not 1 <= int(segments) <= n:
            raise ParameterError("resolver.segments", segments,
                                 f"an integer in [1, {n}]: at least one of the arm's {n} joints per segment")
        if isinstance(segment_delay, bool) or int(segment_delay) != segment_delay or segment_delay < 0:
            raise ParameterError("resolver.segment_delay", segment_delay, "an integer >= 0 (periods)")
        self.segment_count = int(segments)
        self.segment_delay = int(segment_delay)
        self.blocks = segment_blocks(n, self.segment_count)
        self.segments = [Segment(mechanism.lengths[b.start:b.stop], mechanism.qd_max[b.start:b.stop],
                                 mechanism.q_min[b.start:b.stop], mechanism.q_max[b.start:b.stop],
                                 base=mechanism.base if k == 0 else None, is_last=(k == self.segment_count - 1))
                         for k, b in enumerate(self.blocks)]
        self._channels = {}
        self._views = None
        super().__init__(mechanism, objective, **kwargs)

    def set_objective(self, objective) -> None:
        self._check_objective(objective)
        super().set_objective(objective)

    def _check_objective(self, objective) -> None:
        if type(objective) not in (Manipulability, PostureManipulability):
            raise ParameterError("resolver.objective", objective.name,
                                 "manipulability or posture_manipulability for the segmented method (the "
                                 "objectives whose gradient a segment computes from its neighbours' messages)")

    def reset(self, q0=None) -> None:
        self._check_objective(self.objective)
        super().reset(q0)
        self._channels = {}
        self._period = 0            # periods solved since the reset (the messages' clock)
        self._resolved_for = None   # the target pose the current setpoint was resolved for
        for seg in self.segments:
            seg.forget()

    def describe(self):
        return {**super().describe(), "segments": self.segment_count, "segment_delay": self.segment_delay}

    # ----------------------------------------------------- the message passing
    def _channel(self, round_name: str, direction: str, sender: int) -> _Channel:
        key = (round_name, direction, sender)
        ch = self._channels.get(key)
        if ch is None:
            ch = self._channels[key] = _Channel(self.segment_delay)
        return ch

    def _start_period(self, target) -> None:
        """Give each segment its own joints' setpoint, health and the target pose its
        setpoint was resolved for (nothing else) at the start of this period."""
        weights = self._failed.weights if self._failed is not None else None
        resolved_for = self._resolved_for if self._resolved_for is not None else _pose(target)
        lag = self.segment_delay * (self.segment_count - 1)
        for seg, b in zip(self.segments, self.blocks):
            seg.history_length = 2 * lag + 3    # a consistent gradient sum is up to 2·lag old
            seg.start_period(self._period, self.q[b.start:b.stop], self.qd[b.start:b.stop],
                             np.ones(seg.n) if weights is None else weights[b.start:b.stop], resolved_for)

    def _kinematics_round(self, round_name: str, snapshot: bool = False):
        """Forward sweep of BaseMessages, backward sweep of TipMessages; each segment's view
        and the period it describes.

        ``snapshot`` (the latency model): a segment describes its own joints as they were
        in the period of the message it passes on (its own remembered state), so every
        message describes the whole upstream (downstream) chain at one period; its view is
        of the older of its two sides' periods, with the other side's message of that
        period. Otherwise every segment uses its current joints (ideal exchange only).
        """
        segs, last, now = self.segments, len(self.segments) - 1, self._period

        def own_state(seg, period):
            return seg.state_at(period)[:2] if snapshot else (seg.q, seg.weights)

        bases = [None] * len(segs)
        for k, seg in enumerate(segs):
            if k > 0:
                bases[k] = self._channel(round_name, "forward", k - 1).receive()
                seg.keep(round_name, "forward", bases[k])
            period = now if bases[k] is None else bases[k].period
            if k < last:
                self._channel(round_name, "forward", k).send(
                    seg.forward_kinematics(bases[k], *own_state(seg, period), period))
        tips = [None] * len(segs)
        for k in range(last, -1, -1):
            seg = segs[k]
            if k < last:
                tips[k] = self._channel(round_name, "backward", k + 1).receive()
                seg.keep(round_name, "backward", tips[k])
            period = now if tips[k] is None else tips[k].period
            if k > 0:
                self._channel(round_name, "backward", k).send(
                    seg.backward_kinematics(tips[k], *own_state(seg, period), period))
        views, periods = [], []
        for k, seg in enumerate(segs):
            period = min(now if k == 0 else seg.newest_period(round_name, "forward", now),
                         now if k == last else seg.newest_period(round_name, "backward", now))
            base = None if k == 0 else seg.kept(round_name, "forward", period)
            tip = None if k == last else seg.kept(round_name, "backward", period)
            views.append(seg.view(base, tip, *own_state(seg, period)))
            periods.append(period)
        return views, periods

    def _late_gradient_round(self, views, periods, posture):
        """Latency model: the sum J g = Σ_j J_j W g_j with every term of one period, and each
        segment's view, gradient and that sum all of that period.

        The sum travels as a :class:`PartialSum` tagged with its period: a segment adds its
        own term of the period the received sum is of (its view then, from the kinematics
        messages it kept and its own remembered state), so no sum mixes periods; its total
        is forward + own + backward of the older of its two sides' periods. (Sums of terms
        of different periods broke the projection: a 1000-link arm at k = 2.5, K = 2,
        d = 1 diverged with them however small the null-space step.) The lag this costs is
        d·(K − 1) + d·max(k, K − 1 − k) periods instead of d·max(k, K − 1 − k).
        Returns (views, periods, gradients, totals).
        """
        segs, last, now = self.segments, len(self.segments) - 1, self._period
        of_posture = type(self.objective) is PostureManipulability
        cache = [{} for _ in segs]

        def at(k, period):
            """Segment k's (view, W∇Φ, its term of J g) at ``period``."""
            hit = cache[k].get(period)
            if hit is None:
                seg = segs[k]
                base = None if k == 0 else seg.kept("position", "forward", period)
                tip = None if k == last else seg.kept("position", "backward", period)
                q, weights, _ = seg.state_at(period)
                view = seg.view(base, tip, q, weights)
                grad = seg.objective_gradient(view, of_posture) * weights
                term = PartialSum(view.task_block(posture, weights) @ grad, period=period)
                hit = cache[k][period] = (view, grad, term)
            return hit

        for k in range(len(segs)):
            received = None
            if k > 0:
                received = self._channel("task_gradient", "forward", k - 1).receive()
                segs[k].keep("task_gradient", "forward", received)
            period = periods[0] if received is None else received.period
            if k < last:
                self._channel("task_gradient", "forward", k).send(at(k, period)[2].plus(received))
        for k in range(last, -1, -1):
            received = None
            if k < last:
                received = self._channel("task_gradient", "backward", k + 1).receive()
                segs[k].keep("task_gradient", "backward", received)
            period = periods[last] if received is None else received.period
            if k > 0:
                self._channel("task_gradient", "backward", k).send(at(k, period)[2].plus(received))
        out_views, out_periods, grads, totals = [], [], [], []
        for k, seg in enumerate(segs):
            sides = [seg.newest_period("task_gradient", d, now) for d, has in
                     (("forward", k > 0), ("backward", k < last)) if has]
            period = min(sides) if sides else periods[k]
            view, grad, term = at(k, period)
            total = term
            if k > 0:
                total = total.plus(seg.kept("task_gradient", "forward", period))
            if k < last:
                total = total.plus(seg.kept("task_gradient", "backward", period))
            out_views.append(view)
            out_periods.append(period)
            grads.append(grad)
            totals.append(total)
        return out_views, out_periods, grads, totals

    def _reduction_round(self, round_name: str, contribution) -> list[PartialSum]:
        """Each segment's total of ``contribution(k, forward_received) -> PartialSum`` over
        the chain: forward received + own + backward received."""
        segs, last = self.segments, len(self.segments) - 1
        ahead, own = [None] * len(segs), [None] * len(segs)
        for k in range(len(segs)):
            ahead[k] = self._channel(round_name, "forward", k - 1).receive() if k > 0 else None
            own[k] = contribution(k, ahead[k])
            if k < last:
                self._channel(round_name, "forward", k).send(own[k].plus(ahead[k]))
        totals = [None] * len(segs)
        for k in range(last, -1, -1):
            behind = self._channel(round_name, "backward", k + 1).receive() if k < last else None
            if k > 0:
                self._channel(round_name, "backward", k).send(own[k].plus(behind))
            totals[k] = own[k].plus(ahead[k]).plus(behind)
        return totals

    def _gather(self, parts) -> np.ndarray:
        return np.concatenate(parts)

    # ------------------------------------------------------------------ step
    def step(self, target, dt):
        """The base class's step (checks, holds, NaN guard) around the segments' solve."""
        return super(GradientProjectionResolver, self).step(target, dt)

    def _damped_gram(self, view: SegmentView, posture: bool):
        G = view.gram(posture)
        lam2 = self._damping_squared(G)
        return (G + lam2 * np.eye(G.shape[0]) if lam2 else G), bool(lam2)

    def _solve(self, target, dt):
        if self.q is None:
            return super()._solve(target, dt)      # its message: needs a start configuration
        self._start_period(target)
        try:
            return self._segments_solve(target, dt)
        finally:
            self._period += 1

    def _segments_solve(self, target, dt):
        """Steps 1 and 2 of the module docstring; the segments' new joint angles.

        Segment k's pose correction is ``e_k = (x_d − x_d,prev) + β_k (x_prev(τ_k) − x(q(τ_k)))``:
        the target's own motion since the last period (feedforward, known to every segment)
        plus the error its view shows, at the period τ_k that view describes, against the
        target the chain was then resolved for; ``β_k = 1/(1 + t − τ_k)``. With ideal
        exchange τ_k = t, β_k = 1 and e_k = x_d − x(q): gradient projection's own step.
        With a lag L = t − τ_k the feedback is a delayed integrator, e ← e − β e(−L),
        stable for β < 2 sin(π/(2(2L + 1))) (≈ π/(2L + 1)); β = 1/(1 + L) is below that.
        The null-space step k·dt is divided by 1 + 2L (module docstring).
        Extra Newton corrections need a fresh view of the corrected chain, which a late
        exchange cannot give: with ``segment_delay`` > 0 there is one pass per period.
        """
        posture = self.uses_posture(target)
        segs = self.segments
        views, periods = self._kinematics_round("position", snapshot=True)
        k_dt = self.gain * dt
        if self.gain > 0.0 and self.segment_delay > 0:
            views, periods, grads, totals = self._late_gradient_round(views, periods, posture)
        elif self.gain > 0.0:
            of_posture = type(self.objective) is PostureManipulability
            grads = [seg.objective_gradient(v, of_posture) * seg.weights for seg, v in zip(segs, views)]
            totals = self._reduction_round("task_gradient", lambda k, _: PartialSum(
                segs[k].task_vector(views[k], grads[k], posture)))
        else:
            grads = [np.zeros(seg.n) for seg in segs]
        self._views = views
        errors, damped = [], False
        now = self._period
        for k, (seg, v) in enumerate(zip(segs, views)):
            G, d = self._damped_gram(v, posture)
            damped |= d
            resolved_now = seg.state_at(now)[2]
            if periods[k] == now:
                err = v.pose_error(_pose(target), posture)
                errors.append(err)
            else:
                # The reach test takes the error the view shows (how far the chain was from
                # its target then), not the target's own motion since, which is fed forward.
                seen = v.pose_error(seg.state_at(periods[k])[2], posture)
                errors.append(seen)
                err = _pose_difference(_pose(target), resolved_now, posture) + seen / (1.0 + now - periods[k])
            J = v.task_block(posture, seg.weights)
            if self.gain > 0.0:
                y = solve_small(G, np.column_stack((err, totals[k].values)))
                # The gradient is of the view's period: ascent on it is a delayed integrator too.
                k_dt_k = k_dt / (1.0 + LATE_NULL_SPACE_DIVISOR * (now - periods[k]))
                seg.q = seg.q + J.T @ (y[:, 0] - k_dt_k * y[:, 1]) + k_dt_k * grads[k]
            else:
                seg.q = seg.q + J.T @ solve_small(G, err)
        for i in range(self.newton_iterations - 1 if self.segment_delay == 0 else 0):
            views = self._views = self._kinematics_round(f"newton{i}")[0]
            errors, damped = [], False
            for seg, v in zip(segs, views):
                G, d = self._damped_gram(v, posture)
                damped |= d
                err = v.pose_error(_pose(target), posture)
                errors.append(err)
                seg.q = seg.q + v.task_block(posture, seg.weights).T @ solve_small(G, err)
        q = self._gather([seg.q for seg in segs])
        error = max(float(np.sqrt(e @ e)) for e in errors)
        # A view L periods old may show up to L periods of the chain's own lag uncorrected.
        lag = now - min(periods)
        if error > self._reach_tolerance() * (1 + lag):
            for seg in segs:       # the setpoint is kept: so are the segments' joints
                seg.q = seg.state_at(now)[0]
            return self._unreachable(error, target)
        self._null_rates = [self.gain * g for g in grads]      # q̇_null,k = k W∇Φ (at q_prev)
        return self._solved(q, None, damped)

    def _finish(self, target, dt, start, q, qd_native, iterations, status, text, params):
        """The rates, the speed scaling and the indices, by the segments (module docstring,
        steps 3 and 4); the segments hold ``q`` already.

        Ideal exchange: gradient projection's task-consistent rates. With late messages a
        view describes the chain some periods ago, and rates projected with it disagree
        with the setpoint's own motion (on uniform n = 20, K = 5, d = 1 the arm's tracking
        error was 8x larger with them): each segment then gives its joints' own motion,
        q̇_k = (q_k − q_k,prev)/dt and q̈_k = (q̇_k − q̇_k,prev)/dt, consistent with its q by
        construction, and the chain's task consistency comes from the position correction.
        """
        posture = self.uses_posture(target)
        segs = self.segments
        ideal = self.segment_delay == 0
        views = self._kinematics_round("rates")[0] if ideal else self._views
        grams = [self._damped_gram(v, posture)[0] for v in views]
        xd = np.append(target.xd, target.phid) if posture else target.xd
        xdd = np.append(target.xdd, target.phidd) if posture else target.xdd
        qd_prev = [seg.qd for seg in segs]
        if ideal:
            qd_null = self._null_rates
            totals = self._reduction_round("null_rates", lambda k, _: PartialSum(
                segs[k].task_vector(views[k], qd_null[k], posture)))
            qd = [qd_null[k] + views[k].task_block(posture, seg.weights).T @ solve_small(grams[k], xd - totals[k].values)
                  for k, seg in enumerate(segs)]
        else:
            qd = [(seg.q - seg.state_at(self._period - 1)[0]) / dt * seg.weights for seg in segs]
        qdd_null = [(qd_k - qd_prev_k) / dt * seg.weights for qd_k, qd_prev_k, seg in zip(qd, qd_prev, segs)]
        m = xd.shape[0]

        def accelerations(k, ahead):
            seg, v = segs[k], views[k]
            base_rate = 0.0 if ahead is None else ahead.joint_rate
            ratio, beyond = seg.limit_counts(qd[k])
            values = np.concatenate((seg.task_vector(v, qdd_null[k], posture),
                                     seg.velocity_product(v, base_rate, qd[k]),
                                     seg.task_vector(v, qd[k], posture), [float(qd[k] @ qd[k]), beyond]))
            return PartialSum(values, ratio, float(qd[k].sum()))

        totals = self._reduction_round("accelerations", accelerations)
        qdd = []
        for k, seg in enumerate(segs):
            if not ideal:
                qdd.append(qdd_null[k])
                continue
            tot = totals[k].values
            jdot = tot[m:m + 2] if not posture else np.append(tot[m:m + 2], 0.0)
            J = views[k].task_block(posture, seg.weights)
            qdd.append(qdd_null[k] + J.T @ solve_small(grams[k], xdd - jdot - tot[:m]))
        # Every segment has the same totals at delay 0; the report reads the last one's.
        tot = totals[-1]
        speed_ratio = tot.maximum if self._speed_limited else 0.0
        qd_all, qdd_all = self._gather(qd), self._gather(qdd)
        if speed_ratio > 1.0:
            qd_all = qd_all / speed_ratio
        at_limit = speed_ratio > 1.0 or tot.values[-1] > 0
        w, w_p, cond = _indices(views[-1])
        status, text = self._final_status(status, text, at_limit, cond)
        # ‖N q̇‖² = q̇ᵀq̇ − (J q̇)ᵀ G⁻¹ (J q̇), before the speed scaling, which scales it alike.
        jqd = tot.values[m + 2:2 * m + 2]
        null_squared = tot.values[2 * m + 2] - float(jqd @ solve_small(views[-1].gram(posture), jqd))
        null_speed = math.sqrt(max(null_squared, 0.0)) / max(speed_ratio, 1.0) if self.gain > 0.0 else 0.0
        self.q, self.qd = q, qd_all
        self._last_index = target.index
        self._resolved_for = _pose(target)
        value = self._reported_value(q, w, w_p)
        return ResolverStep(q=q, qd=qd_all, qdd=qdd_all, objective=self.objective.name, objective_value=value,
                            w=w, w_p=w_p, tau=_NAN, condition_number=cond, redundant_parameters=params,
                            iterations=int(iterations), solve_time=time.perf_counter() - start, status=status,
                            status_text=text, index=target.index, t=target.t, null_space_velocity=null_speed)
