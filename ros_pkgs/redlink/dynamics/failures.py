"""Joint (actuator) failures: locked and limp joints in the plant and in the controller.

Lecture §1.1 (3), reliability of hyper-redundant robots: "no problem if a few actuators
will be broken down". A joint is in one of three modes:

``"healthy"``
    its actuator applies the commanded torque.
``"locked"``
    seized (brake engaged, gearbox jammed): the joint angle is held where it was, its
    velocity and acceleration are zero whatever the torque. The chain is the *reduced*
    chain of the other joints: with ``r`` the free joints and ``l`` the locked ones,

    .. math:: \\ddot q_l = 0,\\qquad M_{rr}\\,\\ddot q_r = \\tau_r - h_r(q, \\dot q)

    (h at the actual state, whose ``q̇_l = 0``); the locked rows' torques are carried by
    the lock. Locking a *moving* joint is an impact: the lock's impulse acts on the
    locked coordinates only, so the free joints' generalised momenta ``(M q̇)_r`` are
    conserved, ``q̇_r⁺ = q̇_r⁻ + M_rr⁻¹ M_rl q̇_l⁻`` and ``q̇_l⁺ = 0`` (kinetic energy can
    only decrease).
``"limp"``
    the actuator delivers no torque (power lost, broken transmission with a free
    joint): ``τ_l = 0``; the joint moves freely under the dynamics (joint viscous damping
    of the plant, if any, still acts: it is the joint's friction, not the motor's).

Either failed mode applies zero motor torque (``tau_applied = 0`` in the plant's state;
for a locked joint the lock carries the load).

Controller side, :class:`FaultTolerantController` wraps a computed-torque controller so
that it sends zero torque to failed joints and, for the healthy ones, the torque that is
exact for the failed arm:

* locked joints: the outer-loop acceleration of a locked joint is set to ``v_l = 0``, so
  ``τ_r = M_rr v_r + h_r`` — the reduced chain's computed torque;
* limp joints (collocated partial feedback linearisation, Spong 1994): the limp
  joints' row ``M_ll v_l + M_lo v_o + h_l = 0`` (no torque there) gives the acceleration
  they will have, ``v_l = −M_ll⁻¹ (M_lo v_o + h_l)``, and ``τ = M v + h`` with this ``v``
  has ``τ_l = 0`` and makes the actuated joints follow ``q̈_o = v_o`` exactly (with an
  exact model, no saturation).

References
----------
* M. W. Spong, "Partial feedback linearization of underactuated mechanical systems",
  IROS 1994 (collocated linearisation).
* R. M. Brach, *Mechanical Impact Dynamics*, Wiley 1991 (impulsive constraints).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..validation import ParameterError, finite_array

__all__ = ["JOINT_MODES", "JointModes", "FaultTolerantController", "locked_forward_dynamics",
           "lock_impact", "failure_masks"]

#: The modes a joint can be in.
JOINT_MODES = ("healthy", "locked", "limp")


def _joint_index(joint, n: int) -> int:
    if isinstance(joint, (bool, np.bool_)) or not isinstance(joint, (int, np.integer)) or not 0 <= joint < n:
        raise ParameterError("joint", joint, f"a joint index, an integer in 0 … {n - 1} "
                             f"(the chain has {n} actuated joints)")
    return int(joint)


def failure_masks(n: int, locked=None, limp=None) -> tuple[np.ndarray, np.ndarray]:
    """Validated boolean masks ``(locked, limp)`` of shape (n,).

    Each of ``locked``, ``limp`` may be None (no joint), a boolean mask of n entries or a
    list of joint indices. A joint may not be both locked and limp.
    """
    out = []
    for name, value in (("locked", locked), ("limp", limp)):
        mask = np.zeros(n, dtype=bool)
        if value is None:
            out.append(mask)
            continue
        arr = np.asarray(value)
        if arr.dtype == bool:
            if arr.shape != (n,):
                raise ParameterError(f"{name}_joints", value, f"a boolean mask of {n} entries (one per "
                                     f"actuated joint) or a list of joint indices 0 … {n - 1}")
            mask[:] = arr
        else:
            try:
                idx = [int(i) for i in np.atleast_1d(arr) if int(i) == i]
            except (TypeError, ValueError):
                idx = None
            if idx is None or len(idx) != arr.size or arr.ndim > 1:
                raise ParameterError(f"{name}_joints", value, f"a list of joint indices 0 … {n - 1} "
                                     f"or a boolean mask of {n} entries")
            for i in idx:
                if not 0 <= i < n:
                    raise ParameterError(f"{name}_joints", value, f"joint indices in 0 … {n - 1} (the chain "
                                         f"has {n} actuated joints; got joint {i})")
                mask[i] = True
        out.append(mask)
    both = np.flatnonzero(out[0] & out[1])
    if both.size:
        raise ParameterError("limp_joints", limp, f"joints that are not also locked (joint {int(both[0])} "
                             "is in both lists; a joint is either locked or limp)")
    return out[0], out[1]


class JointModes:
    """The mode of each of n joints ("healthy", "locked", "limp"), with checked changes.

    ``any_locked`` and ``any_failed`` are plain bools kept up to date by the setters.

    >>> m = JointModes(4)
    >>> m.set(2, "locked")
    'healthy'
    >>> m.modes, m.failed.tolist()
    (('healthy', 'healthy', 'locked', 'healthy'), [False, False, True, False])
    >>> try:
    ...     m.set(2, "locked")
    ... except ParameterError as err:
    ...     print(err.name, "|", err.allowed)
    joint_mode[2] | a change: joint 2 is already locked (allowed now: 'healthy', 'limp')
    """

    def __init__(self, n: int):
        self.n = int(n)
        self._modes = ["healthy"] * self.n
        self._locked = np.zeros(self.n, dtype=bool)
        self._limp = np.zeros(self.n, dtype=bool)
        self._flags()

    def _flags(self):
        # plain bools: the plant asks every step, and np.any costs microseconds
        self.any_locked = bool(self._locked.any())
        self.any_failed = self.any_locked or bool(self._limp.any())

    def set(self, joint, mode: str) -> str:
        """Put ``joint`` in ``mode``; returns its previous mode.

        Raises :class:`ParameterError` naming the joint and what is allowed when the index
        is out of range, the mode unknown, or the joint already in that mode.
        """
        j = _joint_index(joint, self.n)
        if not isinstance(mode, str) or mode not in JOINT_MODES:
            raise ParameterError(f"joint_mode[{j}]", mode, "one of " + ", ".join(repr(m) for m in JOINT_MODES)
                                 + f" for joint {j}")
        old = self._modes[j]
        if mode == old:
            others = ", ".join(repr(m) for m in JOINT_MODES if m != old)
            raise ParameterError(f"joint_mode[{j}]", mode, f"a change: joint {j} is already {old} "
                                 f"(allowed now: {others})")
        self._modes[j] = mode
        self._locked[j] = mode == "locked"
        self._limp[j] = mode == "limp"
        self._flags()
        return old

    def set_masks(self, locked=None, limp=None) -> None:
        """Set every joint at once from masks or index lists (others healthy); no same-mode check."""
        lk, lp = failure_masks(self.n, locked, limp)
        self._locked, self._limp = lk, lp
        self._modes = ["locked" if a else "limp" if b else "healthy" for a, b in zip(lk, lp)]
        self._flags()

    @property
    def modes(self) -> tuple:
        return tuple(self._modes)

    @property
    def locked(self) -> np.ndarray:
        """Boolean mask (n,) of the locked joints (copy)."""
        return self._locked.copy()

    @property
    def limp(self) -> np.ndarray:
        """Boolean mask (n,) of the limp joints (copy)."""
        return self._limp.copy()

    @property
    def failed(self) -> np.ndarray:
        """Boolean mask (n,) of the locked or limp joints."""
        return self._locked | self._limp

    def describe(self) -> dict:
        return {"locked": np.flatnonzero(self._locked).tolist(), "limp": np.flatnonzero(self._limp).tolist()}


def locked_forward_dynamics(model, q, qd, tau, locked: np.ndarray) -> np.ndarray:
    """Accelerations (n,) (rad/s²) of the chain with the ``locked`` joints held.

    ``q̈_l = 0`` and ``M_rr q̈_r = τ_r − h_r(q, q̇)`` over the free joints r (module
    docstring); ``model`` provides ``mass_matrix`` and ``bias_forces``.
    """
    free = np.flatnonzero(~locked)
    qdd = np.zeros(q.shape[0])
    if free.size == 0:
        return qdd
    M = model.mass_matrix(q)
    h = model.bias_forces(q, qd)
    Mrr = M[np.ix_(free, free)]
    qdd[free] = np.linalg.solve(Mrr, tau[free] - h[free])
    return qdd


def lock_impact(model, q, qd, locked: np.ndarray) -> np.ndarray:
    """Velocities (n,) just after the ``locked`` joints seize (momentum of the free joints kept).

    ``q̇_l⁺ = 0``, ``q̇_r⁺ = q̇_r⁻ + M_rr⁻¹ M_rl q̇_l⁻`` (the lock's impulse acts on the
    locked coordinates only, so ``(M q̇)_r`` is unchanged).
    """
    qd = np.array(qd, dtype=float)
    if not np.any(qd[locked]):
        return qd
    free = np.flatnonzero(~locked)
    out = np.zeros_like(qd)
    if free.size:
        M = model.mass_matrix(q)
        lk = np.flatnonzero(locked)
        out[free] = qd[free] + np.linalg.solve(M[np.ix_(free, free)], M[np.ix_(free, lk)] @ qd[lk])
    return out


class FaultTolerantController:
    """A computed-torque controller that knows which joints failed (module docstring).

    Parameters
    ----------
    controller : an object with ``compute(q, qd, q_des, qd_des, qdd_des) -> ControlOutput``,
        ``kp``, ``kd`` (per joint) and ``model`` with ``mass_matrix`` / ``bias_forces`` (a
        :class:`~redlink.control.ComputedTorqueController`).

    With every joint healthy, :meth:`compute` is exactly ``controller.compute``. Otherwise
    failed joints get zero torque (``tau``, ``tau_unsaturated`` = 0, ``saturated`` False),
    locked joints are linearised as held (``v_l = 0``) and limp ones collocated-
    linearised; the reported ``error`` / ``error_rate`` are the plain demand errors and
    ``v`` the accelerations the controller assumed (for a limp joint, the one it predicts).
    """

    def __init__(self, controller):
        for attr in ("compute", "model"):
            if not hasattr(controller, attr):
                raise ParameterError("controller", type(controller).__name__,
                                     f"a computed-torque controller (with {attr!r})")
        self.controller = controller
        self.model = controller.model
        self.n = int(controller.n)
        self._modes = JointModes(self.n)

    # -------------------------------------------------------------- failures
    def set_joint_mode(self, joint, mode: str) -> str:
        """Put ``joint`` in "healthy", "locked" or "limp"; returns the previous mode."""
        return self._modes.set(joint, mode)

    def set_failed_joints(self, locked=None, limp=None) -> None:
        """Set all failures at once (masks or index lists; the others become healthy)."""
        self._modes.set_masks(locked, limp)

    @property
    def joint_modes(self) -> tuple:
        return self._modes.modes

    @property
    def failed_mask(self) -> np.ndarray:
        return self._modes.failed

    def reset(self) -> None:
        self.controller.reset()

    def __getattr__(self, name):  # kp, kd, set_gains, chain, ... of the wrapped controller
        if name in ("controller", "_modes"):
            raise AttributeError(name)
        return getattr(self.controller, name)

    # --------------------------------------------------------------- control
    def compute(self, q, qd, q_des, qd_des=None, qdd_des=None):
        """Torque for the measured state and the demand (see :meth:`ComputedTorqueController.compute`)."""
        modes = self._modes
        if not modes.any_failed:
            return self.controller.compute(q, qd, q_des, qd_des, qdd_des)
        n = self.n
        q = finite_array("q", q, size=n, unit="rad")
        qd = finite_array("qd", qd, size=n, unit="rad/s")
        q_des = finite_array("q_des", q_des, size=n, unit="rad")
        qd_des = np.zeros(n) if qd_des is None else finite_array("qd_des", qd_des, size=n, unit="rad/s")
        qdd_des = np.zeros(n) if qdd_des is None else finite_array("qdd_des", qdd_des, size=n, unit="rad/s²")
        locked, limp = modes.locked, modes.limp
        failed = locked | limp
        e, ed = q_des - q, qd_des - qd
        v = qdd_des + self.controller.kd * ed + self.controller.kp * e
        v[locked] = 0.0
        if limp.any():
            lp, other = np.flatnonzero(limp), np.flatnonzero(~limp)
            M = self.model.mass_matrix(q)
            h = self.model.bias_forces(q, qd)
            v[lp] = -np.linalg.solve(M[np.ix_(lp, lp)], M[np.ix_(lp, other)] @ v[other] + h[lp])
        # Demand whose outer-loop acceleration is exactly v on the failed joints.
        q_d, qd_d, qdd_d = q_des.copy(), qd_des.copy(), qdd_des.copy()
        q_d[failed], qd_d[failed], qdd_d[failed] = q[failed], qd[failed], v[failed]
        out = self.controller.compute(q, qd, q_d, qd_d, qdd_d)
        tau, tau_u, sat = out.tau.copy(), out.tau_unsaturated.copy(), out.saturated.copy()
        tau[failed] = 0.0
        tau_u[failed] = 0.0
        sat[failed] = False
        return dataclasses.replace(out, tau=tau, tau_unsaturated=tau_u, saturated=sat, error=e, error_rate=ed,
                                   v=v)
