"""The redundancy-resolver interface: CP target in, joint setpoint and a report out.

A resolver holds the last setpoint as its state (``reset`` / ``step``). Every step
reports the objective, the dexterity indices, the redundant parameters, iterations,
solve time and a status; when a target cannot be met (unreachable, non-finite, too low a
transmission index) the resolver keeps the last feasible setpoint with zero velocity and
says why, so no NaN ever leaves it.

Task-consistent derivatives. Whatever produced ``q``, the velocity and acceleration
setpoints are made consistent with the task (lecture §2: θ̇ = J⁺ṙ + (I − J⁺J)a):

    q̇ = J⁺ ẋ + N (q − q_prev)/dt,        N = I − J⁺J
    q̈ = J⁺ (ẍ − J̇ q̇) + N (q̇ − q̇_prev)/dt

so ``J q̇ = ẋ`` and ``J q̈ + J̇ q̇ = ẍ`` hold exactly away from singularities; only the
null-space (self-motion) part comes from differences.

What leaves the resolver: :meth:`RedundancyResolver.resolve` (the node and the runner call
it; ``step`` is the method's own solve). It adds two guarantees to ``step``:

* run-time changes blend (:meth:`~RedundancyResolver.change`, e.g. a new objective from
  a ROS parameter): a copy of the resolver keeps following the old solution while the
  resolver follows the new one, and the setpoint moves from the old to the new along the
  quintic s(t) over ``blend_time``: ``q = q_a + s (q_b − q_a)`` with its exact first and
  second time derivatives, projected back onto the task by two Newton corrections and the
  task-consistent rates; so position, velocity and acceleration stay continuous (s, ṡ, s̈
  vanish at both ends: at s = 1 the output is the new solution itself). A new objective
  whose optimum lies 0.9 rad away otherwise jumps the setpoint by 0.9 rad in one period.
* joint limits: no setpoint beyond ``[q_min, q_max]`` is published. Where the method
  continues from its own setpoint (``limits_by_redundancy``: gradient projection), a step
  that would carry joints past a limit is solved again from the same start with those
  joints held where they were (their columns out of J, as a locked joint's), so the other
  joints carry the task; each period starts with every healthy joint free again, so a
  held joint moves as soon as the step takes it back inside (the clamping loop of
  Baerlocher & Boulic, "An inverse kinematics architecture enforcing an arbitrary number
  of strict priority levels", The Visual Computer 20 (2004)); the segmented method does
  it one period late (:meth:`SegmentedResolver._step_within_limits`). Otherwise, and for
  a joint already beyond, it is clamped to its limit with zero rate and acceleration.
  Either way the status (AT_LIMIT) says which joint.

Failed joints (:mod:`redlink.redundancy.failures`): after ``set_failed_joints(locked,
limp)`` the failed joints' columns are removed from J (``J W``, W = diag(healthy)), so
their rates are zero and the task is carried by the others; with fewer healthy joints than
task coordinates the step holds with status TOO_FEW_JOINTS.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from ..objectives import KinematicIndices, Objective, kinematic_indices, manipulability_from_jacobian
from ..objectives.manipulability import Manipulability as _Manipulability
from ..objectives.manipulability import PostureManipulability as _PostureManipulability
from ..registry import Registry
from ..trajectory import CartesianSample
from ..validation import ParameterError, finite_array, finite_float
from .failures import FailedJoints

RESOLVERS: Registry = Registry("resolver.method")


class ResolverStatus(IntEnum):
    """Per-step outcome; the values are those of ``redlink_msgs/ResolverState``."""

    OK = 0
    UNREACHABLE = 1
    NEAR_SINGULAR = 2
    AT_LIMIT = 3
    INVALID_TARGET = 4
    TOO_FEW_JOINTS = 5
    LOW_TRANSMISSION = 6


#: rad/s: a setpoint this slow on every joint is at rest for ``hold_at_rest``.
REST_RATE = 1e-4
#: Joints up to which the limit check loops over plain floats (0.7 µs at n = 4, 3.2 µs with
#: numpy); numpy above (69 µs against 4.7 µs at n = 1000).
LIMITS_LOOP_MAX = 64
#: Solves of one step at most in the clamping loop (``limits_by_redundancy``): each pass
#: holds the joints the last one carried past a limit.
LIMIT_PASSES = 4


def _rest_key(target: CartesianSample):
    """What identifies a target at rest (position, and the posture when specified), or
    None when it moves (any velocity or acceleration not exactly zero)."""
    if (target.xd.any() or target.xdd.any() or target.phid != 0.0 or target.phidd != 0.0
            or not target.is_finite()):
        return None
    return (float(target.x[0]), float(target.x[1]), bool(target.phi_specified),
            float(target.phi) if target.phi_specified else 0.0)


@dataclass
class ResolverStep:
    """One resolver output: the joint setpoint (rad, rad/s, rad/s²) and its report."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    objective: str
    objective_value: float
    w: float
    w_p: float
    tau: float
    condition_number: float
    redundant_parameters: np.ndarray
    iterations: int
    solve_time: float
    status: ResolverStatus
    status_text: str
    index: int = 0
    t: float = 0.0
    #: ‖(I − J⁺J) q̇‖ (rad/s): the speed of the self-motion in the setpoint, the null-space
    #: term (I − J⁺J)·z of gradient projection; 0 for methods without a null-space term.
    null_space_velocity: float = 0.0
    #: False only when no feasible setpoint exists yet (the first targets were all
    #: unreachable); ``q`` is then zeros and must not be sent to a controller.
    has_setpoint: bool = True

    @property
    def held(self) -> bool:
        """True when the target was not met and the last feasible setpoint was kept."""
        return self.status in (ResolverStatus.UNREACHABLE, ResolverStatus.INVALID_TARGET,
                               ResolverStatus.LOW_TRANSMISSION, ResolverStatus.TOO_FEW_JOINTS)


@dataclass
class _Blend:
    """A run-time change in progress: the resolver before it, the quintic, the time so far (s)."""

    old: "RedundancyResolver"
    scaling: object
    elapsed: float = 0.0
    #: A change of the task itself (the posture becoming part of it, or ceasing to be): the
    #: old solution keeps the task it had, ``(phi_specified, phi)`` of the last target before.
    old_task: tuple | None = None


def pseudo_inverse(J: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹ (m⁻¹ for a position task); λ = 0 is the Moore–Penrose inverse
    of a full-row-rank J, λ > 0 the damped least-squares inverse."""
    G = J @ J.T
    if damping:
        G = G + (damping * damping) * np.eye(G.shape[0])
    return np.linalg.solve(G, J).T


def solve_small(G: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """G⁻¹ rhs for the 2×2 (or 3×3) Gram matrix of a planar task, written out for 2×2."""
    if G.shape[0] == 2:
        a, b, c, d = G[0, 0], G[0, 1], G[1, 0], G[1, 1]
        det = a * d - b * c
        if abs(det) > 1e-24 * max(a * d, 1e-300):
            return (np.array([[d, -b], [-c, a]]) / det) @ rhs
    try:
        if G.shape[0] != 2:
            return np.linalg.solve(G, rhs)
    except np.linalg.LinAlgError:
        pass
    # Exactly singular (a stretched arm): the minimum-norm least-squares answer, never NaN.
    return np.linalg.pinv(G) @ rhs


def jdot_qd(mechanism, q: np.ndarray, qd: np.ndarray, posture: bool = False) -> np.ndarray:
    """J̇q̇ of the task Jacobian; analytic where the mechanism has it, else a central difference of J along q̇."""
    if hasattr(mechanism, "jdot_qd"):
        v = mechanism.jdot_qd(q, qd)
        return np.append(v, 0.0) if posture else v
    jac = mechanism.jacobian_posture if posture else mechanism.jacobian
    eps = 1e-7
    return (jac(q + eps * qd) - jac(q - eps * qd)) @ qd / (2.0 * eps)


class RedundancyResolver:
    """Base class. Subclasses implement :meth:`_solve`.

    Parameters
    ----------
    mechanism : a serial or closed chain (``jacobian``, ``forward_kinematics``, limits).
    objective : the objective Φ(q) to maximise.
    condition_limit : condition number of J above which a step is reported near-singular.
    tau_threshold : for closed chains, the lowest transmission index the resolver accepts;
        a setpoint with τ below it is refused (status LOW_TRANSMISSION) and the last one kept.
    """

    method = "resolver"
    #: A step that would carry joints past a limit is solved again with them held (module
    #: docstring, "joint limits"): for methods whose next step starts from their setpoint.
    limits_by_redundancy = False
    #: True when ``_solve`` itself works on the healthy columns (``_mask``); otherwise the
    #: resolver holds while a joint is failed, and :class:`~redlink.redundancy.fault_tolerant.
    #: FaultTolerantResolver` (what scenario.build_resolver builds) steps gradient projection.
    native_failed_joints = False

    def __init__(self, mechanism, objective: Objective, condition_limit: float = 1e3,
                 tau_threshold: float = 0.0):
        self._failed = None      # FailedJoints or None (redundancy/failures.py)
        self.mechanism = mechanism
        self.objective = objective
        if not objective.supports(mechanism):
            raise ParameterError("resolver.objective", objective.name,
                                 f"an objective defined for mechanism {getattr(mechanism, 'name', '?')!r}")
        self.condition_limit = finite_float("resolver.condition_limit", condition_limit, low=1.0)
        self.tau_threshold = finite_float("resolver.tau_threshold", tau_threshold, low=0.0, high=1.0)
        self.has_posture = hasattr(mechanism, "jacobian_posture")
        self._speed_limited = bool(np.isfinite(mechanism.qd_max).any())
        self._blend = None       # a run-time change being blended in (change / resolve)
        #: Blend time (s) of a change of the task between two targets (``phi_specified``
        #: toggling: a standing stack's hold and a goal in another posture mode); 0: at once.
        self.task_blend_time = 0.0
        self._last_task = None   # (phi_specified, phi) of the last target resolved
        self._limits = None      # (mechanism, q_min, q_max as floats) for _within_limits
        #: A standing stack's hold (set by its resolver node): a target at rest equal to
        #: the previous one, answered by a setpoint at rest, is answered again with that
        #: setpoint without solving (:meth:`resolve`).
        self.hold_at_rest = False
        self._rest = None        # (target key, step, objective, failed joints, q) of that setpoint
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, q0: np.ndarray | None = None) -> None:
        """Forget the path; ``q0`` (n,) seeds the first step (rad)."""
        n = self.mechanism.n
        self.q = None if q0 is None else finite_array("q0", q0, size=n, unit="rad")
        self.qd = np.zeros(n)
        self._last_index = -1
        self._last_task = None
        self._rest = None

    def set_objective(self, objective: Objective) -> None:
        """Change the objective at run time (e.g. from a ROS parameter)."""
        if not objective.supports(self.mechanism):
            raise ParameterError("resolver.objective", objective.name,
                                 f"an objective defined for mechanism {getattr(self.mechanism, 'name', '?')!r}")
        self.objective = objective
        self._objective_changed()

    def _objective_changed(self) -> None:
        """Hook for resolvers that specialise on the objective."""

    # -------------------------------------------------------- failed joints
    def set_failed_joints(self, locked=None, limp=None, q=None) -> None:
        """Declare failed joints (masks of n booleans or lists of indices; None: none).

        From the next step their Jacobian columns are removed and their setpoint rates are
        zero (a limp joint is planned as locked at its current angle); see
        :mod:`redlink.redundancy.failures`. ``q`` (n,) (rad), e.g. the measured state,
        sets the failed joints' angles in the setpoint (where the plant locked them).
        Calling it with no failed joint clears the failures; a resolver without native
        support then resumes its own method from the current setpoint. Raises
        :class:`ParameterError` for bad masks.
        """
        if self._blend is not None:   # the old solution being blended out fails alike
            self._blend.old.set_failed_joints(locked, limp, q=q)
        new = FailedJoints.from_masks(self.mechanism.n, locked, limp)
        was = self._failed
        self._failed = new
        if new is not None and q is not None:
            self.update_failed_positions(q)
        if new is None and was is not None and not self.native_failed_joints and self.q is not None:
            qd = self.qd
            self.reset(self.q)  # restart the native method (warm starts) from the current setpoint
            self.qd = qd

    @property
    def failed_joints(self):
        """The :class:`~redlink.redundancy.failures.FailedJoints`, or None when all are healthy."""
        return self._failed

    def update_failed_positions(self, q) -> None:
        """Copy the failed joints' angles from ``q`` (n,) (rad, e.g. measured) into the setpoint.

        A limp joint drifts: calling this every step lets the healthy joints absorb it.
        No-op without failed joints or before the first setpoint.
        """
        if self._failed is None or self.q is None:
            return
        if self._blend is not None:
            self._blend.old.update_failed_positions(q)
        q = finite_array("q", q, size=self.mechanism.n, unit="rad")
        failed = self._failed.failed
        new = self.q.copy()
        new[failed] = q[failed]
        self.q = new

    def _mask(self, J: np.ndarray) -> np.ndarray:
        """``J W``: the failed joints' columns zeroed (J itself when every joint is healthy)."""
        return J if self._failed is None else J * self._failed.weights

    def uses_posture(self, target: CartesianSample) -> bool:
        """Whether the posture φ is part of this step's task (needs n >= 3 and a serial arm)."""
        return bool(target.phi_specified and self.has_posture and self.mechanism.n >= 3)

    # ------------------------------------------------------- run-time changes
    def change(self, mutate, blend_time: float) -> None:
        """Apply a run-time change ``mutate(self)`` (a new objective, gain, ...) and blend the
        setpoint from the old solution to the new one over ``blend_time`` s (module
        docstring; 0 or no setpoint yet: at once). ``mutate`` raising leaves the resolver
        as it was. A change during a blend blends from the blend in progress.
        """
        blend_time = finite_float("resolver.blend_time", blend_time, low=0.0, unit="s")
        old = copy.deepcopy(self) if blend_time > 0.0 and self.q is not None else None
        mutate(self)
        if old is not None:
            from ..trajectory.time_scaling import Quintic  # noqa: PLC0415  (trajectory imports no resolver)
            self._blend = _Blend(old, Quintic(blend_time))

    @property
    def blending(self) -> bool:
        """True while a run-time change is being blended in."""
        return self._blend is not None

    def resolve(self, target: CartesianSample, dt: float) -> ResolverStep:
        """:meth:`step` plus the blend of a run-time change and the joint-limit guarantee
        (module docstring): what a node publishes and the runner applies.

        With ``hold_at_rest`` (a standing stack's hold: the same target at rest period after
        period, for minutes), a target at rest equal to the previous one, whose answer was
        a setpoint at rest to :data:`REST_RATE` (status OK) on the same objective, failed
        joints and configuration, gets that setpoint again, with q̇ = q̈ = 0, without a
        solve: the arm holds its configuration with a zero velocity setpoint, and the idle
        resolver does not solve 1000 times a second. (Solving on, the optimum resolver's
        simplex keeps jittering along the self-motion at ~1e-5 rad/s after a goal, never
        exactly at rest; a gradient projection still moving along its self-motion faster
        than REST_RATE keeps solving until it slows.)"""
        key = _rest_key(target) if self.hold_at_rest else None
        rest = self._rest
        if (key is not None and rest is not None and rest[0] == key and self._blend is None
                and rest[2] is self.objective and rest[3] is getattr(self, "failed_joints", None)
                and self.q is not None and np.array_equal(self.q, rest[4])):
            return replace(rest[1], index=target.index, t=target.t, solve_time=0.0, iterations=0)
        out = self._resolve(target, dt)
        self._rest = None
        if (key is not None and self._blend is None and out.status == ResolverStatus.OK and out.has_setpoint
                and self.q is not None and float(np.max(np.abs(out.qd), initial=0.0)) <= REST_RATE):
            at_rest = replace(out, qd=np.zeros_like(out.qd), qdd=np.zeros_like(out.qdd), null_space_velocity=0.0)
            self._rest = (key, at_rest, self.objective, getattr(self, "failed_joints", None), np.array(self.q))
        return out

    def _resolve(self, target: CartesianSample, dt: float) -> ResolverStep:
        task = (bool(target.phi_specified), float(target.phi))
        if (self._last_task is not None and task[0] != self._last_task[0] and self.task_blend_time > 0.0
                and self.q is not None):
            # The task changes: the optimum of the new one may be far along the self-motion
            # (posture held, then free: the lecture's 4R arm's last joint jumped 0.28 rad in
            # one period, 277 rad/s). Blend as a run-time change, the old side keeping its task.
            self.change(lambda resolver: None, self.task_blend_time)
            self._blend.old_task = self._last_task
        self._last_task = task
        b = self._blend
        out = self._step_within_limits(target, dt)
        if b is not None:
            old_target = target if b.old_task is None else replace(
                target, phi_specified=b.old_task[0], phi=b.old_task[1], phid=0.0, phidd=0.0)
            old = b.old.resolve(old_target, dt)
            b.elapsed += dt
            if b.elapsed >= b.scaling.duration or not (out.has_setpoint and old.has_setpoint) \
                    or out.held or old.held:
                # Done, or one side has no solution: the resolver's own from here on.
                self._blend = None
            else:
                out = self._blended(target, dt, old, out, *b.scaling(b.elapsed))
        return self._within_limits(out)

    def _blended(self, target, dt, a: ResolverStep, b: ResolverStep, s: float, sd: float, sdd: float):
        """The setpoint ``a + s (b − a)`` with its exact derivatives, back on the task."""
        dq = np.remainder(b.q - a.q + math.pi, 2.0 * math.pi) - math.pi   # the short way round
        dqd = b.qd - a.qd
        q = a.q + s * dq
        qd = a.qd + s * dqd + sd * dq
        qdd = a.qdd + s * (b.qdd - a.qdd) + 2.0 * sd * dqd + sdd * dq
        mech = self.mechanism
        posture = self.uses_posture(target)
        jac = mech.jacobian_posture if posture else mech.jacobian
        for _ in range(2):       # Newton: a convex combination of two solutions is near the task
            pose = mech.forward_kinematics(q)
            err = target.x - pose[:2]
            if posture:
                err = np.append(err, math.remainder(target.phi - pose[2], 2.0 * math.pi))
            J = self._mask(jac(q))
            q = q + J.T @ solve_small(J @ J.T, err)
        J = self._mask(jac(q))
        G = J @ J.T
        xd = np.append(target.xd, target.phid) if posture else target.xd
        xdd = np.append(target.xdd, target.phidd) if posture else target.xdd
        qd = qd + J.T @ solve_small(G, xd - J @ qd)
        qdd = qdd + J.T @ solve_small(G, xdd - jdot_qd(mech, q, qd, posture) - J @ qdd)
        if not (np.isfinite(q).all() and np.isfinite(qd).all() and np.isfinite(qdd).all()):
            self._blend = None   # cannot happen away from singularities; never send NaN
            return b
        text = f"blending a run-time change in ({100.0 * s:.0f} %)"
        return replace(b, q=q, qd=qd, qdd=qdd,
                       status_text=text if b.status == ResolverStatus.OK else f"{b.status_text}; {text}")

    def _beyond_limits(self, q: np.ndarray) -> np.ndarray | None:
        """The mask of joints of ``q`` outside ``[q_min, q_max]``, or None if there is none."""
        mech = self.mechanism
        if q.shape[0] > LIMITS_LOOP_MAX:
            over = (q < mech.q_min) | (q > mech.q_max)
            return over if over.any() else None
        lim = self._limits
        if lim is None or lim[0] is not mech:
            # Plain floats: for a few joints, four numpy calls cost more than the loop.
            lim = self._limits = (mech, mech.q_min.tolist(), mech.q_max.tolist())
        for x, a, b in zip(q.tolist(), lim[1], lim[2]):
            if x < a or x > b:
                return (q < mech.q_min) | (q > mech.q_max)
        return None

    def _step_within_limits(self, target: CartesianSample, dt: float) -> ResolverStep:
        """:meth:`step`, and with ``limits_by_redundancy`` the clamping loop (module docstring):
        the joints a step would carry past a limit are held where they were and the step is
        solved again from the same start, up to :data:`LIMIT_PASSES` times, while enough
        healthy joints remain for the task. A target out of reach with them held is held
        (status and reason of that step, "with joint(s) … held inside the joint limits"),
        as the optimum method holds a target it cannot reach within the limits; a joint
        that started beyond its limit is not held but clamped (:meth:`_within_limits`), and
        so is every joint when the method cannot plan without them (TOO_FEW_JOINTS).
        (Clamped only, the other joints kept a solution for a configuration that was not
        published: a 20-link arm with 7 joints locked left the path by 0.11 m,
        bench/segment_lock_study.py.)"""
        start = (self.q, self.qd, self._last_index)
        out = self.step(target, dt)
        if not self.limits_by_redundancy or start[0] is None:
            return out
        if not out.has_setpoint or out.held or self._beyond_limits(out.q) is None:
            return out
        # Holding a joint that started beyond its limit would keep it there: the clamp
        # takes it back (_within_limits).
        inside = self._beyond_limits(start[0])
        inside = np.ones(self.mechanism.n, dtype=bool) if inside is None else ~inside
        failed = self._failed
        first = (out, self.q, self.qd, self._last_index)
        held = np.zeros(self.mechanism.n, dtype=bool)
        for _ in range(LIMIT_PASSES):
            over = self._beyond_limits(out.q)
            new = None if over is None else over & inside & ~held
            if new is None or not new.any():
                break
            held |= new
            trial = FailedJoints.from_masks(self.mechanism.n, held if failed is None else failed.locked | held,
                                            None if failed is None else failed.limp)
            if trial.healthy_count < (3 if self.uses_posture(target) else 2):
                break
            self.q, self.qd, self._last_index = start
            self._failed = trial
            try:
                out = self.step(target, dt)
            finally:
                self._failed = failed
            if out.status == ResolverStatus.TOO_FEW_JOINTS:
                # The method cannot plan without them: the first step, clamped by _within_limits.
                out, self.q, self.qd, self._last_index = first
                return out
        if not held.any():
            return out
        if not out.has_setpoint or out.held:
            # Out of reach within the limits: held, as the optimum method holds such a target.
            return replace(out, status_text=f"{out.status_text} (with joint(s) "
                           f"{', '.join(map(str, np.flatnonzero(held).tolist()))} held inside the joint limits)")
        joints = np.flatnonzero(held).tolist()
        text = (f"joint(s) {', '.join(map(str, joints))} held inside the joint limits (the step would have "
                f"carried them past); the other joints carry the task")
        if out.status in (ResolverStatus.OK, ResolverStatus.AT_LIMIT):
            return replace(out, status=ResolverStatus.AT_LIMIT, status_text=text)
        return replace(out, status_text=f"{out.status_text}; {text}")

    def _within_limits(self, out: ResolverStep) -> ResolverStep:
        """``out`` with every joint inside ``[q_min, q_max]``: a joint beyond is clamped to its
        limit with zero rate and acceleration, and the status says so."""
        if not out.has_setpoint:
            return out
        over = self._beyond_limits(out.q)
        if over is None:
            return out
        lo, hi = self.mechanism.q_min, self.mechanism.q_max
        q = out.q
        joints = np.flatnonzero(over)
        j = int(joints[0])
        text = (f"setpoint of joint(s) {', '.join(map(str, joints.tolist()))} beyond the joint limits (joint {j}: "
                f"{q[j]:.4g} rad, allowed [{lo[j]:.4g}, {hi[j]:.4g}]): clamped to the limit")
        qd, qdd = out.qd.copy(), out.qdd.copy()
        qd[over] = 0.0
        qdd[over] = 0.0
        status = ResolverStatus.AT_LIMIT if out.status in (ResolverStatus.OK, ResolverStatus.AT_LIMIT) else out.status
        return replace(out, q=np.clip(q, lo, hi), qd=qd, qdd=qdd, status=status,
                       status_text=text if status == ResolverStatus.AT_LIMIT else f"{out.status_text}; {text}")

    # ------------------------------------------------------------------- step
    def step(self, target: CartesianSample, dt: float) -> ResolverStep:
        """Resolve one CP target; ``dt`` (s) is the time since the previous target.

        Never raises for a per-step condition and never returns NaN: a configuration the
        mechanism cannot assemble or a numerical failure at a singularity keeps the last
        feasible setpoint with a status saying why.
        """
        start = time.perf_counter()  # solve time is a measurement only; the core keeps no clock
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ParameterError("dt", dt, "a finite time step > 0 (s)")
        previous = (self.q, self.qd)
        try:
            out = self._step(target, dt, start)
        except (ParameterError, FloatingPointError, ZeroDivisionError, np.linalg.LinAlgError) as err:
            self.q, self.qd = previous
            return self._hold(target, ResolverStatus.NEAR_SINGULAR,
                              f"no setpoint at this target ({type(err).__name__}: {err}); keeping the last one",
                              0, start)
        if out.has_setpoint and not (np.isfinite(out.q).all() and np.isfinite(out.qd).all()
                                     and np.isfinite(out.qdd).all()):
            self.q, self.qd = previous  # the step stored its result: undo it before holding
            return self._hold(target, ResolverStatus.NEAR_SINGULAR,
                              "non-finite rates near a singular configuration; keeping the last setpoint", 0, start)
        return out

    def _step(self, target: CartesianSample, dt: float, start: float) -> ResolverStep:
        if not target.is_finite():
            return self._hold(target, ResolverStatus.INVALID_TARGET,
                              "target has non-finite values; keeping the last setpoint", 0, start)
        if self._failed is not None:
            posture = self.uses_posture(target)
            if self._failed.healthy_count < (3 if posture else 2):
                return self._hold(target, ResolverStatus.TOO_FEW_JOINTS, self._failed.too_few_text(posture),
                                  0, start)
            if not self.native_failed_joints:
                return self._hold(target, ResolverStatus.TOO_FEW_JOINTS,
                                  f"the {self.method} method cannot plan on a subset of joints ({self._failed.text()}): "
                                  "wrap the resolver in FaultTolerantResolver (scenario.build_resolver does); "
                                  "holding the last setpoint", 0, start)
        q, qd, iterations, status, text, params = self._solve(target, dt)
        if q is None:
            return self._hold(target, status, text, iterations, start)
        return self._finish(target, dt, start, q, qd, iterations, status, text, params)

    def _finish(self, target, dt, start, q, qd, iterations, status, text, params) -> ResolverStep:
        """From the configuration ``q`` that :meth:`_solve` found (with its native q̇ or
        None) to the step: the indices, the task-consistent rates, the limits, the status."""
        J = self._mask(self.mechanism.jacobian(q))
        idx = self._indices(q, J)
        if self.tau_threshold > 0.0 and math.isfinite(idx.tau) and idx.tau < self.tau_threshold:
            return self._hold(target, ResolverStatus.LOW_TRANSMISSION,
                              f"transmission index {idx.tau:.4g} would fall below resolver.tau_threshold = "
                              f"{self.tau_threshold:g}; keeping the last setpoint", iterations, start)
        qd, qdd = self._task_consistent_rates(q, J, qd, target, dt)
        # Joint-speed limits: scale the whole velocity so its direction (the task) is kept.
        speed_ratio = float(np.max(np.abs(qd) / self.mechanism.qd_max)) if self._speed_limited else 0.0
        if speed_ratio > 1.0:
            qd = qd / speed_ratio
        at_limit = speed_ratio > 1.0 or not self.mechanism.within_limits(q)
        status, text = self._final_status(status, text, at_limit, idx.condition_number)
        self.q, self.qd = q, qd
        self._last_index = target.index
        value = self._reported_value(q, idx.w, idx.w_p)
        return ResolverStep(q=q, qd=qd, qdd=qdd, objective=self.objective.name, objective_value=value,
                            w=idx.w, w_p=idx.w_p, tau=idx.tau, condition_number=idx.condition_number,
                            redundant_parameters=params, iterations=int(iterations),
                            solve_time=time.perf_counter() - start, status=status, status_text=text,
                            index=target.index, t=target.t)

    def _final_status(self, status, text, at_limit: bool, condition_number: float):
        """(status, text) of a step that met its target: ``status`` from the solve, unless
        it is OK and a joint is at a limit or J is ill-conditioned beyond condition_limit."""
        if status == ResolverStatus.OK:
            if at_limit:
                return ResolverStatus.AT_LIMIT, "a joint is at its position or speed limit"
            if condition_number > self.condition_limit:
                return ResolverStatus.NEAR_SINGULAR, (
                    f"condition number {condition_number:.3g} above resolver.condition_limit = {self.condition_limit:g}")
        return status, text

    def _reported_value(self, q, w: float, w_p: float) -> float:
        """Φ(q) for the report: w or w_p as already computed where Φ is one of them."""
        kind = type(self.objective)
        if kind is _Manipulability:
            return w
        if kind is _PostureManipulability and math.isfinite(w_p):
            return w_p
        return float(self.objective.value(self.mechanism, q))

    def _indices(self, q, J) -> KinematicIndices:
        """w, w_p, τ and cond(J) from the position Jacobian already at hand.

        For a serial arm J_p = [J; 1ᵀ], so det(J_p J_pᵀ) = n det(G − u uᵀ/n) with
        G = J Jᵀ and u = J 1 (Schur complement): no second Jacobian is needed.
        """
        mech = self.mechanism
        G = J @ J.T
        a, b, d = G[0, 0], G[0, 1], G[1, 1]
        w = math.sqrt(max(a * d - b * b, 0.0))
        disc = math.sqrt(max((a - d) ** 2 + 4.0 * b * b, 0.0))
        lmax, lmin = 0.5 * (a + d + disc), 0.5 * (a + d - disc)
        cond = math.inf if lmin <= 1e-300 * max(lmax, 1.0) else math.sqrt(lmax / lmin)
        if isinstance(mech, SerialChain):
            n = mech.n if self._failed is None else self._failed.healthy_count  # J has W applied
            if n < 3:
                w_p = 0.0
            else:
                ux, uy = J.sum(axis=1)
                det = n * ((a - ux * ux / n) * (d - uy * uy / n) - (b - ux * uy / n) ** 2)
                w_p = math.sqrt(max(det, 0.0))
        elif hasattr(mech, "jacobian_posture"):
            w_p = manipulability_from_jacobian(mech.jacobian_posture(q))
        else:
            w_p = float("nan")
        tau = float(mech.transmission_index(q)) if hasattr(mech, "transmission_index") else float("nan")
        return KinematicIndices(w, w_p, tau, cond)

    def _task_consistent_rates(self, q, J, qd_native, target, dt):
        posture = self.uses_posture(target)
        if posture:
            J = self._mask(np.vstack((J, np.ones(q.shape[0]))))
            xd = np.append(target.xd, target.phid)
            xdd = np.append(target.xdd, target.phidd)
        else:
            xd, xdd = target.xd, target.xdd
        G = J @ J.T
        lam2 = self._damping_squared(G)
        if lam2:
            G = G + lam2 * np.eye(G.shape[0])
        if self.q is None:
            qd_null = np.zeros_like(q)
        elif qd_native is not None:
            qd_null = qd_native
        else:
            qd_null = (q - self.q) / dt
        if self._failed is not None:  # failed joints: no self-motion either (W q̇_null)
            qd_null = qd_null * self._failed.weights
        # q̇ = J⁺ẋ + (I − J⁺J) q̇_null = q̇_null + Jᵀ G⁻¹ (ẋ − J q̇_null), never forming J⁺.
        qd = qd_null + J.T @ solve_small(G, xd - J @ qd_null)
        qdd_null = np.zeros_like(q) if self.q is None else (qd - self.qd) / dt
        if self._failed is not None:
            qdd_null = qdd_null * self._failed.weights
        rhs = xdd - jdot_qd(self.mechanism, q, qd, posture) - J @ qdd_null
        qdd = qdd_null + J.T @ solve_small(G, rhs)
        return qd, qdd

    def _damping_squared(self, G: np.ndarray) -> float:
        """λ² of the damped least-squares inverse used for the rates (0: exact pseudo-inverse)."""
        return 0.0

    def _hold(self, target, status, text, iterations, start) -> ResolverStep:
        n = self.mechanism.n
        if self.q is None:
            q = np.zeros(n)
            status = status if status != ResolverStatus.OK else ResolverStatus.UNREACHABLE
            text = text + " (no feasible setpoint yet: nothing to send; check the start of the path)"
        else:
            q = self.q.copy()
        self.qd = np.zeros(n)
        if self.q is None:
            idx_w = idx_wp = idx_tau = cond = float("nan")
            value = float("nan")
        else:
            try:
                idx = kinematic_indices(self.mechanism, q)
                idx_w, idx_wp, idx_tau, cond = idx.w, idx.w_p, idx.tau, idx.condition_number
                value = float(self.objective.value(self.mechanism, q))
            except Exception:  # a configuration the mechanism cannot assemble
                idx_w = idx_wp = idx_tau = cond = value = float("nan")
        params = self.redundant_parameters(q) if self.q is not None else np.zeros(0)
        return ResolverStep(q=q, qd=np.zeros(n), qdd=np.zeros(n), objective=self.objective.name,
                            objective_value=value, w=idx_w, w_p=idx_wp, tau=idx_tau, condition_number=cond,
                            redundant_parameters=params, iterations=int(iterations),
                            solve_time=time.perf_counter() - start, status=status, status_text=text,
                            index=target.index, t=target.t, has_setpoint=self.q is not None)

    def redundant_parameters(self, q: np.ndarray) -> np.ndarray:
        if hasattr(self.mechanism, "redundant_parameters"):
            return np.asarray(self.mechanism.redundant_parameters(q), dtype=float)
        return np.zeros(0)

    def _solve(self, target: CartesianSample, dt: float):
        """Return (q or None, native q̇ or None, iterations, status, status text, redundant params)."""
        raise NotImplementedError

    def describe(self) -> dict:
        out = {"method": self.method, "objective": self.objective.describe(),
               "condition_limit": self.condition_limit, "tau_threshold": self.tau_threshold}
        if self._failed is not None:
            out["failed_joints"] = self._failed.describe()
        return out
