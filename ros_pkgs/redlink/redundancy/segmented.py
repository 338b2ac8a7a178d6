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

One period of one segment (:func:`segment_period`, run for the K of them by
:class:`LocalExchange` or by a segment node each) is gradient projection's own algorithm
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
chain at one period τ_k <= t, and it corrects (:func:`segment_period`)

    e_k = (x_d(t) − x_d(t−1)) + (x_d(τ_k − 1) − x(q(τ_k))) / (1 + t − τ_k)

(feedforward of the target's motion plus the error it sees, with a gain that keeps the
delayed integrator stable), and its null-space step k·dt becomes k·dt/(1 + 2(t − τ_k)).
Ascent on a gradient L periods old is a delayed integrator with gain a = k·dt·μ (μ the
curvature of −Φ along the self-motion), stable for a < 2 sin(π/(2(2L+1))); the central
step needs a < 2, and 2/(1 + 2L) <= 2 sin(π/(2(2L+1))) (sin x >= 2x/π), so the scaled
step is stable wherever the central one is (linearised). That holds only if the view, ∇Φ
and the projection's sum J g are all of one period: :func:`gradient_round`
tags the sum with its period and each segment adds its term of that period, so the lag
of a segment is d·(K − 1) + d·max(k, K − 1 − k). (With sums that mixed periods a uniform
1000-link arm at k = 2.5, K = 2, d = 1 diverged even with the step divided by 5; without
the division it diverges in 18 periods, as the model says: a ≈ 1.75 at the path start.)
Its rates are its own joints' motion (:func:`segment_period`).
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
from dataclasses import dataclass, replace

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from ..objectives.manipulability import Manipulability, PostureManipulability
from ..validation import ParameterError
from .base import RESOLVERS, ResolverStatus, ResolverStep, solve_small
from .gradient_projection import GradientProjectionResolver, damping_squared

__all__ = ["BaseMessage", "TipMessage", "PartialSum", "PointMoments", "LeverMoments", "Segment",
           "SegmentView", "SegmentRequest", "SegmentReply", "LocalExchange", "SegmentedResolver", "segment_blocks",
           "segment_period", "make_segment", "message_values", "message_from_values"]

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


def _moment_values(m: _Moments) -> tuple:
    return (m.count, m.x, m.y, m.xx, m.xy, m.yy)


def message_values(message) -> tuple[int, int, list[float]]:
    """(kind, period, values) of a message between segments, flattened for a wire
    (redlink_msgs/SegmentMessage: kind 0 BaseMessage, 1 TipMessage, 2 PartialSum)."""
    if isinstance(message, PartialSum):
        return 2, message.period, [message.maximum, message.joint_rate, *message.values.tolist()]
    if isinstance(message, BaseMessage):
        return 0, message.period, [message.x, message.y, message.angle, *_moment_values(message.joints),
                                   *_moment_values(message.healthy_joints)]
    return 1, message.period, [message.dx, message.dy, message.dangle, *_moment_values(message.levers),
                               *_moment_values(message.healthy_levers)]


def message_from_values(kind: int, period: int, values) -> "BaseMessage | TipMessage | PartialSum":
    """The inverse of :func:`message_values`; ValueError for a kind or a length that does
    not fit (a message from something else than a segment)."""
    values = [float(v) for v in values]
    if kind == 2:
        if len(values) < 3:
            raise ValueError(f"a PartialSum needs at least 3 values, got {len(values)}")
        return PartialSum(np.array(values[2:]), values[0], values[1], int(period))
    if kind not in (0, 1) or len(values) != 15:
        raise ValueError(f"kind {kind} with {len(values)} values: BaseMessage (0) and TipMessage (1) have 15")
    head, first, second = values[:3], values[3:9], values[9:]
    if kind == 0:
        return BaseMessage(*head, PointMoments(*first), PointMoments(*second), int(period))
    return TipMessage(*head, LeverMoments(*first), LeverMoments(*second), int(period))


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


# ------------------------------------------------------- one segment's period
@dataclass(frozen=True)
class SegmentRequest:
    """What segment k is handed at the start of a period, besides its neighbours' messages:
    its own joints' setpoint and health, the target, and the method's settings.

    period : the period being solved; q, qd, weights : (n_k,) its joints' setpoint (rad, rad/s) and health (1 healthy, 0 failed);
    resolved_for : the target pose (x, y, φ) that q was resolved for; target : this period's
    pose; task_rate, task_acceleration : ẋ_d, ẍ_d (m = 2, or 3 with the posture rate);
    posture : the posture is part of the task; posture_objective : Φ = w_p (else w);
    dt (s), gain (k of k∇Φ), damping, singular_epsilon, newton_iterations : gradient
    projection's settings.
    """

    period: int
    q: np.ndarray
    qd: np.ndarray
    weights: np.ndarray
    resolved_for: tuple
    target: tuple
    task_rate: np.ndarray
    task_acceleration: np.ndarray
    posture: bool
    posture_objective: bool
    dt: float
    gain: float
    damping: float
    singular_epsilon: float
    newton_iterations: int


@dataclass(frozen=True)
class SegmentReply:
    """What segment k gives back for a period: its joints' new setpoint and what the chain's
    decisions need (the reach test, the speed scaling, the report).

    q, qd, qdd : (n_k,) its joints' setpoint (qd before the chain's speed scaling);
    error : the pose error its view showed (m); view_period : the period that view describes;
    damped : its Gram matrix was damped; totals : the chain's sums as it knows them (last
    reduction round: J q̈_null, J̇q̇, J q̇, Σq̇², joints beyond limits; the largest speed ratio);
    task_gradient : the sum J W ∇Φ it projected (None with gain 0); end_effector : p_e of
    its view; w, w_p, condition_number : of J W from its view; null_squared : ‖N q̇‖²;
    free_step : (n_k,) the step each of its joints would have taken this period with its
    weight 1 (rad; the resolver releases a joint it holds at a limit when this points back
    inside).
    """

    period: int
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    error: float
    view_period: int
    damped: bool
    totals: PartialSum
    task_gradient: np.ndarray | None
    end_effector: tuple
    w: float
    w_p: float
    condition_number: float
    null_squared: float
    free_step: np.ndarray


def _damped_gram(view: SegmentView, request: SegmentRequest):
    """The segment's G (damped least squares near a singularity) and whether it was damped."""
    G = view.gram(request.posture)
    lam2 = damping_squared(G, request.damping, request.singular_epsilon)
    return (G + lam2 * np.eye(G.shape[0]) if lam2 else G), bool(lam2)


def kinematics_round(seg: Segment, k: int, last: int, name: str, now: int, snapshot: bool, send):
    """Generator, one segment's kinematics round: forward the BaseMessage, backward the
    TipMessage; returns (its view, the period the view describes).

    ``yield (name, direction)`` asks for the neighbour's message of that round (upstream for
    "forward", downstream for "backward"); ``send(name, direction, message)`` passes one on.
    ``snapshot`` (the latency model): the segment describes its own joints as they were in
    the period of the message it passes on, so a message describes the whole upstream
    (downstream) chain at one period; its view is of the older of its two sides' periods.
    Otherwise it uses its current joints (rounds within one period at ideal exchange).
    """
    def own(period):
        return seg.state_at(period)[:2] if snapshot else (seg.q, seg.weights)

    base = tip = None
    if k > 0:
        base = yield (name, "forward")
        seg.keep(name, "forward", base)
    if k < last:
        period = now if base is None else base.period
        send(name, "forward", seg.forward_kinematics(base, *own(period), period))
        tip = yield (name, "backward")
        seg.keep(name, "backward", tip)
    if k > 0:
        period = now if tip is None else tip.period
        send(name, "backward", seg.backward_kinematics(tip, *own(period), period))
    period = min(now if k == 0 else seg.newest_period(name, "forward", now),
                 now if k == last else seg.newest_period(name, "backward", now))
    base = None if k == 0 else seg.kept(name, "forward", period)
    tip = None if k == last else seg.kept(name, "backward", period)
    return seg.view(base, tip, *own(period)), period


def reduction_round(seg: Segment, k: int, last: int, name: str, contribution, send):
    """Generator, one segment's reduction round: its total of ``contribution(forward
    received) -> PartialSum`` over the chain (forward received + own + backward received)."""
    ahead = behind = None
    if k > 0:
        ahead = yield (name, "forward")
    own = contribution(ahead)
    if k < last:
        send(name, "forward", own.plus(ahead))
        behind = yield (name, "backward")
    if k > 0:
        send(name, "backward", own.plus(behind))
    return own.plus(ahead).plus(behind)


def gradient_round(seg: Segment, k: int, last: int, view_period: int, request: SegmentRequest, send):
    """Generator, one segment's share of the sum J g = Σ_j J_j W g_j (g = ∇Φ) with every term
    of one period, and its view, W∇Φ and that sum all of that period; returns
    (view, period, W∇Φ of its joints, the sum as a PartialSum).

    The sum travels tagged with its period: a segment adds its own term of the period the
    received sum is of (its view then, from the kinematics messages it kept and its own
    remembered state), so no sum mixes periods; its total is forward + own + backward of
    the older of its two sides' periods. (Sums of terms of different periods broke the
    projection: a 1000-link arm at k = 2.5, K = 2, d = 1 diverged with them however small
    the null-space step.) The lag this costs is d·(K − 1) + d·max(k, K − 1 − k) periods
    instead of d·max(k, K − 1 − k). At ideal exchange every period is ``now``.
    """
    cache = {}
    now, posture = request.period, request.posture

    def at(period):
        hit = cache.get(period)
        if hit is None:
            base = None if k == 0 else seg.kept("position", "forward", period)
            tip = None if k == last else seg.kept("position", "backward", period)
            q, weights, _ = seg.state_at(period)
            view = seg.view(base, tip, q, weights)
            grad = seg.objective_gradient(view, request.posture_objective) * weights
            hit = cache[period] = (view, grad, PartialSum(view.task_block(posture, weights) @ grad, period=period))
        return hit

    ahead = behind = None
    if k > 0:
        ahead = yield ("task_gradient", "forward")
        seg.keep("task_gradient", "forward", ahead)
    if k < last:
        send("task_gradient", "forward", at(view_period if ahead is None else ahead.period)[2].plus(ahead))
        behind = yield ("task_gradient", "backward")
        seg.keep("task_gradient", "backward", behind)
    if k > 0:
        send("task_gradient", "backward", at(view_period if behind is None else behind.period)[2].plus(behind))
    sides = [seg.newest_period("task_gradient", d, now) for d, has in
             (("forward", k > 0), ("backward", k < last)) if has]
    period = min(sides) if sides else view_period
    view, grad, total = at(period)
    if k > 0:
        total = total.plus(seg.kept("task_gradient", "forward", period))
    if k < last:
        total = total.plus(seg.kept("task_gradient", "backward", period))
    return view, period, grad, total


def segment_period(seg: Segment, k: int, last: int, delay: int, request: SegmentRequest, send):
    """Generator: one period of segment k of K = last + 1 (module docstring, steps 1–4),
    from its request and its neighbours' messages only; returns its :class:`SegmentReply`.

    What it asks for (``yield (round, direction)``) and passes on (``send``) is all the
    chain ever exchanges; whoever runs it (:class:`LocalExchange` in one process, a
    segment node over DDS) delivers the neighbour's message of that round sent in period
    max(t − d, epoch start): d periods late, and within the period in the first period
    after the exchange (re)started.

    The pose correction is ``e_k = (x_d − x_d,prev) + β_k (x_prev(τ_k) − x(q(τ_k)))``: the
    target's own motion since the last period (feedforward, known to every segment) plus
    the error its view shows, at the period τ_k that view describes, against the target
    the chain was then resolved for; ``β_k = 1/(1 + t − τ_k)``. With ideal exchange τ_k = t,
    β_k = 1 and e_k = x_d − x(q): gradient projection's own step. With a lag L = t − τ_k
    the feedback is a delayed integrator, e ← e − β e(−L), stable for
    β < 2 sin(π/(2(2L + 1))) (≈ π/(2L + 1)); β = 1/(1 + L) is below that. The null-space
    step k·dt is divided by 1 + 2L. Extra Newton corrections need a fresh view of the
    corrected chain, which a late exchange cannot give: with d > 0 there is one pass per
    period, and the rates are the segment's own motion, q̇_k = Δq_k/dt, q̈_k = Δq̇_k/dt
    (rates projected with a late view disagree with the setpoint's own motion: on uniform
    n = 20, K = 5, d = 1 the arm's tracking error was 8x larger with them).

    An epoch's first period (every message within the period, so τ_k = t for every
    segment alike) is the ideal exchange's period whatever d: the Newton corrections,
    the reach test on the error left after them against this period's target, and the
    projected rates. The resolver restarts the exchange after a held period
    (:meth:`SegmentedResolver._segments_solve`), so a hold is followed by this true
    reach test: with late views alone, a held setpoint keeps the view, its target and so
    the error seen unchanged, and the chain held for good (a segment node killed at
    period 616 of trajectory B: 1,384 periods held at "pose error 0.0033").
    """
    now, posture, dt = request.period, request.posture, request.dt
    seg.history_length = 2 * delay * last + 3       # a consistent gradient sum is up to 2·d·(K−1) old
    seg.start_period(now, request.q, request.qd, request.weights, request.resolved_for)
    view, period = yield from kinematics_round(seg, k, last, "position", now, True, send)
    grad_view, grad_period, grad, total = yield from gradient_round(seg, k, last, period, request, send)
    if request.gain > 0.0:
        view, period = grad_view, grad_period
        # W∇Φ is of the view's period; a joint failed since is held from now on (with the
        # health of then, a segment's locked joints moved 0.2 mrad in the L periods after).
        grad = grad * seg.weights
    else:
        grad = np.zeros(seg.n)
    G, damped = _damped_gram(view, request)
    synchronous = period == now          # d = 0, or an epoch's first period (docstring)
    if synchronous:
        # Gradient projection's own step; its reach test takes the error left after the
        # Newton corrections below (with one pass, this one, as the central step does).
        err = seen = view.pose_error(request.target, posture)
    else:
        # The reach test takes the error the view shows (how far the chain was from its
        # target then), not the target's own motion since, which is fed forward.
        seen = view.pose_error(seg.state_at(period)[2], posture)
        err = _pose_difference(request.target, seg.state_at(now)[2], posture) + seen / (1.0 + now - period)
    J = view.task_block(posture, seg.weights)
    k_dt = 0.0
    if request.gain > 0.0:
        y = solve_small(G, np.column_stack((err, total.values)))
        # The gradient is of the view's period: ascent on it is a delayed integrator too.
        k_dt = request.gain * dt / (1.0 + LATE_NULL_SPACE_DIVISOR * (now - period))
        lam = y[:, 0] - k_dt * y[:, 1]
        seg.q = seg.q + J.T @ lam + k_dt * grad
    else:
        lam = solve_small(G, err)
        seg.q = seg.q + J.T @ lam
    # The step each joint would take with weight 1 (a held or failed one too): the resolver
    # releases a joint it holds at a limit when this points back inside.
    J_free = J if seg.weights.all() else view.task_block(posture, np.ones(seg.n))
    free_step = J_free.T @ lam
    if k_dt:
        free_step = free_step + k_dt * (grad if seg.weights.all() else
                                        seg.objective_gradient(view, request.posture_objective))
    for i in range(request.newton_iterations - 1 if synchronous else 0):
        view = (yield from kinematics_round(seg, k, last, f"newton{i}", now, False, send))[0]
        G, damped = _damped_gram(view, request)
        seen = view.pose_error(request.target, posture)
        seg.q = seg.q + view.task_block(posture, seg.weights).T @ solve_small(G, seen)
    # Steps 3 and 4: the rates, the speed scaling and the indices.
    qd_prev = seg.qd
    if synchronous:
        view = (yield from kinematics_round(seg, k, last, "rates", now, False, send))[0]
        G = _damped_gram(view, request)[0]
        qd_null = request.gain * grad                 # q̇_null,k = k W∇Φ (at q_prev)
        null_total = yield from reduction_round(seg, k, last, "null_rates", lambda _: PartialSum(
            seg.task_vector(view, qd_null, posture)), send)
        qd = qd_null + view.task_block(posture, seg.weights).T @ solve_small(G, request.task_rate - null_total.values)
    else:
        G = _damped_gram(view, request)[0]
        qd = (seg.q - seg.state_at(now)[0]) / dt * seg.weights
    qdd_null = (qd - qd_prev) / dt * seg.weights
    m = request.task_rate.shape[0]

    def accelerations(ahead):
        base_rate = 0.0 if ahead is None else ahead.joint_rate
        ratio, beyond = seg.limit_counts(qd)
        values = np.concatenate((seg.task_vector(view, qdd_null, posture), seg.velocity_product(view, base_rate, qd),
                                 seg.task_vector(view, qd, posture), [float(qd @ qd), beyond]))
        return PartialSum(values, ratio, float(qd.sum()))

    tot = yield from reduction_round(seg, k, last, "accelerations", accelerations, send)
    if synchronous:
        values = tot.values
        jdot = values[m:m + 2] if not posture else np.append(values[m:m + 2], 0.0)
        J = view.task_block(posture, seg.weights)
        qdd = qdd_null + J.T @ solve_small(G, request.task_acceleration - jdot - values[:m])
    else:
        qdd = qdd_null
    w, w_p, cond = _indices(view)
    # ‖N q̇‖² = q̇ᵀq̇ − (J q̇)ᵀ G⁻¹ (J q̇), before the speed scaling, which scales it alike.
    jqd = tot.values[m + 2:2 * m + 2]
    null_squared = float(tot.values[2 * m + 2] - jqd @ solve_small(view.gram(posture), jqd))
    return SegmentReply(now, seg.q, qd, qdd, float(np.sqrt(seen @ seen)), period, damped, tot,
                        total.values if request.gain > 0.0 else None, view.end_effector, w, w_p, cond, null_squared,
                        free_step)


# ------------------------------------------------------------- the exchange
class SegmentDeadlock(RuntimeError):
    """Every unfinished segment waits for a message no segment will send (a bug)."""


class LocalExchange:
    """The K segments in this process: runs each one's :func:`segment_period` and delivers
    their messages to each other (nothing else passes between them).

    A message of round r sent in period s by segment k is what its neighbour reads in
    period t when s = max(t − d, t₀): d periods late per hop, and within the period in the
    epoch's first period t₀ (the first period after :meth:`reset`).
    """

    def __init__(self, segments: list[Segment], delay: int):
        self.segments = segments
        self.delay = delay
        self._sent = {}                # (round, direction, sender, sent period) -> message
        self.epoch_start = None        # t₀: the first period since the reset

    def reset(self) -> None:
        """Forget every message and every segment's memory (a new path)."""
        self._sent = {}
        self.epoch_start = None
        for seg in self.segments:
            seg.forget()

    def messages(self) -> list:
        """The messages held for delivery (the ones sent in the last d + 1 periods)."""
        return list(self._sent.values())

    def period(self, requests: list[SegmentRequest]) -> list[SegmentReply]:
        """Every segment's :func:`segment_period` for ``requests`` (one per segment)."""
        last = len(requests) - 1
        return self.run(requests[0].period, lambda k, seg, send: segment_period(
            seg, k, last, self.delay, requests[k], send))

    def run(self, now: int, program) -> list:
        """Run ``program(k, segment, send)`` (a generator as :func:`segment_period`) on every
        segment in period ``now`` until all have returned; their return values."""
        if self.epoch_start is None:
            self.epoch_start = now
        for key in [key for key in self._sent if key[3] < now - self.delay]:
            del self._sent[key]
        due = max(now - self.delay, self.epoch_start)

        def sender(k):
            def send(name, direction, message):
                self._sent[(name, direction, k, now)] = message
            return send

        running = {k: program(k, seg, sender(k)) for k, seg in enumerate(self.segments)}
        wants = {k: None for k in running}
        results = [None] * len(running)
        while running:
            progressed = False
            for k in list(running):
                key = wants[k]
                if key is not None and key not in self._sent:
                    continue
                message = None if key is None else self._sent[key]
                try:
                    name, direction = running[k].send(message)
                except StopIteration as done:
                    results[k] = done.value
                    del running[k]
                else:
                    wants[k] = (name, direction, k - 1 if direction == "forward" else k + 1, due)
                progressed = True
            if not progressed:
                raise SegmentDeadlock(f"segments {sorted(running)} wait for {[wants[k] for k in sorted(running)]}")
        return results


# ----------------------------------------------------------------- resolver
@RESOLVERS.register("segmented")
class SegmentedResolver(GradientProjectionResolver):
    """Gradient projection computed by K segments that exchange messages with their
    neighbours only (module docstring). The resolver hands each segment its own joints'
    setpoint and health each period (:class:`SegmentRequest`) and takes back its new
    setpoint (:class:`SegmentReply`); it forms no Jacobian. What decides for the whole
    chain is what a setpoint needs decided once: the reach test (the largest error a
    segment saw), the speed scaling and the report (the last segment's sums). The
    segments run in this process (:class:`LocalExchange`) or, in the ROS stack, one node
    each (``resolver.segment_nodes``: :meth:`use_exchange` with the node's exchange).

    Parameters
    ----------
    segments : K, 1 <= K <= n (``resolver.segments``).
    segment_delay : d >= 0, periods each message takes per hop (``resolver.segment_delay``).
    gain, damping, singular_epsilon, newton_iterations : as gradient projection.
    """

    method = "segmented"
    native_failed_joints = True
    #: Joint limits kept by the redundancy one period late (:meth:`_step_within_limits`).
    limits_by_redundancy = True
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
        self.exchange = LocalExchange(self.make_segments(mechanism, self.blocks), self.segment_delay)
        self._replies = None
        super().__init__(mechanism, objective, **kwargs)

    @staticmethod
    def make_segments(mechanism, blocks) -> list[Segment]:
        """One :class:`Segment` per block, each from its own links and limits only."""
        return [make_segment(mechanism, blocks, k) for k in range(len(blocks))]

    def use_exchange(self, exchange) -> None:
        """Run the segments elsewhere: ``exchange.period(requests) -> replies`` and
        ``exchange.reset()`` as :class:`LocalExchange` has them."""
        self.exchange = exchange

    def set_objective(self, objective) -> None:
        self._check_objective(objective)
        super().set_objective(objective)

    def _step_within_limits(self, target, dt):
        """:meth:`step`, keeping the joint limits by the redundancy one period late (a period
        is one exchange among the segments, over DDS in the stack, and cannot be solved
        twice as the central resolver's is): a joint the step carried past a limit is
        clamped there, the setpoint the next period starts from is the clamped one, and the
        joint is held (weight 0 in its segment's request, as a locked joint) so the others
        carry the task; it is released once the step it would take if it were free (each
        segment's :attr:`SegmentReply.free_step`) points back inside."""
        out = self.step(target, dt)
        if not self.limits_by_redundancy or not out.has_setpoint or out.held or self._replies is None:
            return out
        mech = self.mechanism
        held = self._held
        if held is not None:
            free = np.concatenate([r.free_step for r in self._replies])
            held = held & ~(((self.q >= mech.q_max) & (free < 0.0)) | ((self.q <= mech.q_min) & (free > 0.0)))
        over = self._beyond_limits(out.q)
        if over is not None:
            q = np.clip(out.q, mech.q_min, mech.q_max)
            qd, qdd = out.qd.copy(), out.qdd.copy()
            qd[over] = 0.0
            qdd[over] = 0.0
            self.q, self.qd = q, qd
            held = over if held is None else held | over
            out = replace(out, q=q, qd=qd, qdd=qdd)
        self._held = held if held is not None and held.any() else None
        if self._held is None:
            return out
        text = (f"joint(s) {', '.join(map(str, np.flatnonzero(self._held).tolist()))} held at the joint limits "
                "until the step takes them back inside; the other joints carry the task")
        if out.status in (ResolverStatus.OK, ResolverStatus.AT_LIMIT):
            return replace(out, status=ResolverStatus.AT_LIMIT, status_text=text)
        return replace(out, status_text=f"{out.status_text}; {text}")

    def _check_objective(self, objective) -> None:
        if type(objective) not in (Manipulability, PostureManipulability):
            raise ParameterError("resolver.objective", objective.name,
                                 "manipulability or posture_manipulability for the segmented method (the "
                                 "objectives whose gradient a segment computes from its neighbours' messages)")

    def reset(self, q0=None) -> None:
        self._check_objective(self.objective)
        super().reset(q0)
        self.exchange.reset()
        self._period = 0            # periods solved since the reset (the messages' clock)
        self._resolved_for = None   # the target pose the current setpoint was resolved for
        self._held = None           # joints held at a limit (weight 0) until their free step turns inward

    def describe(self):
        return {**super().describe(), "segments": self.segment_count, "segment_delay": self.segment_delay}

    # ------------------------------------------------------------------ step
    def step(self, target, dt):
        """The base class's step (checks, holds, NaN guard) around the segments' solve."""
        return super(GradientProjectionResolver, self).step(target, dt)

    def _requests(self, target, dt) -> list[SegmentRequest]:
        posture = self.uses_posture(target)
        weights = self._failed.weights if self._failed is not None else np.ones(self.mechanism.n)
        if self._held is not None:
            weights = weights * ~self._held
        rate = np.append(target.xd, target.phid) if posture else np.asarray(target.xd, dtype=float)
        acceleration = np.append(target.xdd, target.phidd) if posture else np.asarray(target.xdd, dtype=float)
        common = dict(period=self._period,
                      resolved_for=self._resolved_for if self._resolved_for is not None else _pose(target),
                      target=_pose(target), task_rate=rate, task_acceleration=acceleration, posture=posture,
                      posture_objective=type(self.objective) is PostureManipulability, dt=float(dt),
                      gain=float(self.gain), damping=float(self.damping),
                      singular_epsilon=float(self.singular_epsilon), newton_iterations=int(self.newton_iterations))
        return [SegmentRequest(q=self.q[b.start:b.stop].copy(), qd=self.qd[b.start:b.stop].copy(),
                               weights=weights[b.start:b.stop].copy(), **common) for b in self.blocks]

    def _solve(self, target, dt):
        if self.q is None:
            return super()._solve(target, dt)      # its message: needs a start configuration
        try:
            return self._segments_solve(target, dt)
        finally:
            self._period += 1

    def _segments_solve(self, target, dt):
        """The segments' period; the chain's reach test on the largest error one saw (a view
        L periods old may show up to L periods of the chain's own lag uncorrected)."""
        replies = self._replies = self.exchange.period(self._requests(target, dt))
        error = max(r.error for r in replies)
        lag = self._period - min(r.view_period for r in replies)
        if error > self._reach_tolerance() * (1 + lag):
            if lag > 0:
                # The next period starts an epoch: Newton from the held setpoint towards
                # its target, and the reach test on what is left (segment_period).
                self.exchange.reset()
            return self._unreachable(error, target)
        return self._solved(np.concatenate([r.q for r in replies]), None, any(r.damped for r in replies))

    def _finish(self, target, dt, start, q, qd_native, iterations, status, text, params):
        """The segments' rates, scaled as one (the joint-speed limit keeps the direction),
        and the report from the last segment's sums (every segment has the same at d = 0)."""
        replies = self._replies
        last = replies[-1]
        tot = last.totals
        speed_ratio = tot.maximum if self._speed_limited else 0.0
        qd_all = np.concatenate([r.qd for r in replies])
        qdd_all = np.concatenate([r.qdd for r in replies])
        if speed_ratio > 1.0:
            qd_all = qd_all / speed_ratio
        at_limit = speed_ratio > 1.0 or tot.values[-1] > 0
        status, text = self._final_status(status, text, at_limit, last.condition_number)
        null_speed = math.sqrt(max(last.null_squared, 0.0)) / max(speed_ratio, 1.0) if self.gain > 0.0 else 0.0
        self.q, self.qd = q, qd_all
        self._last_index = target.index
        self._resolved_for = _pose(target)
        value = self._reported_value(q, last.w, last.w_p)
        return ResolverStep(q=q, qd=qd_all, qdd=qdd_all, objective=self.objective.name, objective_value=value,
                            w=last.w, w_p=last.w_p, tau=_NAN, condition_number=last.condition_number,
                            redundant_parameters=params, iterations=int(iterations),
                            solve_time=time.perf_counter() - start, status=status, status_text=text,
                            index=target.index, t=target.t, null_space_velocity=null_speed)


def make_segment(mechanism, blocks, k: int) -> Segment:
    """Segment k of ``blocks`` (:func:`segment_blocks`) of a serial chain: its own links,
    speed and position limits, the arm's base if it is the first, the end effector if last."""
    b = blocks[k]
    return Segment(mechanism.lengths[b.start:b.stop], mechanism.qd_max[b.start:b.stop],
                   mechanism.q_min[b.start:b.stop], mechanism.q_max[b.start:b.stop],
                   base=mechanism.base if k == 0 else None, is_last=(k == len(blocks) - 1))
