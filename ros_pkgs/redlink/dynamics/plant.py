"""The simulated manipulator: true dynamics + a fixed-step integrator, no ROS, no clock.

:class:`Plant` owns the state ``(t, q, qd)`` and advances it by ``step(tau, dt)`` with
the commanded torque saturated at ``chain.tau_max`` and held constant over the step
(zero-order hold, split into ``substeps`` integrator steps). Viscous joint damping
``tau_joint = tau_applied - b * qd`` is optional (default 0).

Divergence never produces NaN: after each sub-step the state is checked (finite, and
``|qd_i| <= 100 * qd_max_i`` where qd_max is finite); on failure the plant keeps the
last good state, sets :attr:`Plant.diverged` with a reason in words and stops
advancing until :meth:`Plant.reset`.

Joint failures (:mod:`redlink.dynamics.failures`): :meth:`Plant.set_joint_mode` puts a
joint in "healthy", "locked" or "limp" at any time (before :meth:`Plant.reset` or during a
run; modes persist across ``reset``). A failed joint's actuator applies no torque
(``tau_applied = 0``); a limp joint moves freely, a locked one is held (its ``qd``,
``qdd`` zero, the others integrate the reduced chain ``M_rr q̈_r = τ_r − h_r``); locking a
moving joint keeps the free joints' momenta (an impact).

Closed chains (:class:`~redlink.mechanisms.closed_chain.ClosedChain`) are simulated in
their actuated coordinates by
:class:`~redlink.dynamics.closed_chain_dynamics.ClosedChainDynamics`: the state is q, so
the loop closes exactly at every step; the plant also stops (``diverged``) with the reason
when the mechanism leaves the assemblable region or reaches a singular configuration
(transmission index below the model's ``singular_tau``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from dataclasses import replace as dataclass_replace
from functools import cached_property
from typing import Callable

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_array, finite_float, positive_float
from .backends import make_dynamics
from .failures import JointModes, lock_impact, locked_forward_dynamics
from .integrators import INTEGRATORS
from .serial_dynamics import checked_vector

__all__ = ["Plant", "PlantState", "DIVERGENCE_SPEED_FACTOR", "CLOSED_CHAIN_STEP_ANGLE"]

#: A joint speed above this multiple of qd_max counts as numerical divergence.
DIVERGENCE_SPEED_FACTOR = 100.0

#: For a closed chain, a joint speed that would move a joint by more than this angle (rad)
#: in one integration step counts as divergence: near a singular configuration the
#: actuated-coordinate dynamics are stiff and a blown-up step can land on an assemblable q.
CLOSED_CHAIN_STEP_ANGLE = 0.5


@dataclass(frozen=True, eq=False)
class PlantState:
    """A snapshot of the plant. Arrays have shape (n,) and are read-only.

    Attributes
    ----------
    t : time (s).
    q, qd : joint angles (rad) and rates (rad/s).
    tau_applied : torque after saturation, held over the last step (N·m).
    tau_commanded : torque asked for in the last step (N·m).
    saturated : bool mask, joints whose command exceeded ``tau_max``.
    steps : number of completed ``step`` calls since reset.
    diverged : True once the integration failed; the state is the last good one.
    reason : why it diverged (empty otherwise).
    qdd : joint accelerations (rad/s²) at ``(q, qd)`` under ``tau_applied`` (and the
        damping); evaluated on first access (one forward-dynamics call), so a step that
        nobody asks ``qdd`` of does not pay for it.
    joint_modes : mode of each joint ("healthy", "locked", "limp") over the last step.
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    tau_applied: np.ndarray
    tau_commanded: np.ndarray
    saturated: np.ndarray
    steps: int = 0
    diverged: bool = False
    reason: str = ""
    accel: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = field(default=None, repr=False)
    joint_modes: tuple = ()

    @cached_property
    def qdd(self) -> np.ndarray:
        if self.accel is None:
            out = np.zeros(self.q.shape)
        else:
            with np.errstate(all="ignore"):
                out = np.array(self.accel(self.q, self.qd, self.tau_applied), dtype=float)
        out.setflags(write=False)
        return out


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class Plant:
    """Simulated planar manipulator.

    Parameters
    ----------
    chain : SerialChain or ClosedChain
        The *true* arm (a controller may hold a different model); a closed chain is
        simulated in its actuated coordinates.
    integrator : str
        A name in :data:`~redlink.dynamics.integrators.INTEGRATORS` ("rk4",
        "semi_implicit_euler").
    dt : float
        Default step (s), > 0.
    substeps : int
        Integrator steps per ``step`` call (>= 1); each is ``dt / substeps``.
    damping : float or (n,)
        Viscous joint damping b >= 0 (N·m·s/rad).
    backend : str
        Dynamics backend (:func:`~redlink.dynamics.backends.make_dynamics`);
        ``"auto"`` = ``"compiled"`` (numba ABA, the whole RK4 step in one compiled call)
        when numba imports, else closed form for n = 2, Pinocchio for n >= 3 when
        installed, else numpy. All give the same trajectory to rounding. The fused RK4
        of a backend is used only for the healthy, undamped case with ``integrator="rk4"``
        (limp joints included: their torque is zero); locked joints or damping take the
        generic integrator around ``forward_dynamics`` of the same backend.

    Examples
    --------
    >>> from redlink.mechanisms import make_mechanism
    >>> plant = Plant(make_mechanism("two_link_report", mu=0.5), dt=1e-3)
    >>> s = plant.reset([0.1, 0.2])
    >>> s = plant.step([1.0, 0.0])
    >>> round(s.t, 6), bool(s.diverged)
    (0.001, False)
    """

    def __init__(self, chain: SerialChain, integrator: str = "rk4", dt: float = 1e-3, substeps: int = 1,
                 damping=0.0, backend: str = "auto"):
        self.model = make_dynamics(chain, backend)
        self.chain = chain
        self.n = n = chain.n
        self.integrator = integrator
        self._step_fn = INTEGRATORS.get(integrator)
        self.dt = positive_float("plant.dt", dt, unit="s")
        if not isinstance(substeps, (int, np.integer)) or isinstance(substeps, bool) or substeps < 1:
            raise ParameterError("plant.substeps", substeps, "an integer >= 1")
        self.substeps = int(substeps)
        self.damping = damping = finite_array("plant.damping", np.full(n, damping) if np.ndim(damping) == 0
                                              else damping, size=n, low=0.0, unit="N·m·s/rad")
        damping.setflags(write=False)
        self._damped = bool(np.any(damping > 0.0))
        # The backends' fused RK4 assumes a state-independent torque over the step and the
        # full (not reduced) chain: it is not used while a joint is locked.
        self._fusable = integrator == "rk4" and not self._damped and hasattr(self.model, "_rk4")
        self._fused = self._fusable
        self._modes = JointModes(n)
        self._state_problem = getattr(self.model, "state_problem", None)  # closed chains
        self._tau_max = chain.tau_max
        self._limited = bool(np.any(np.isfinite(chain.tau_max)))
        self._no_sat = _frozen(np.zeros(n, dtype=bool))
        self._qd_limit = DIVERGENCE_SPEED_FACTOR * chain.qd_max
        self._check_speed = bool(np.any(np.isfinite(self._qd_limit)))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, q0=None, qd0=None, t0: float = 0.0) -> PlantState:
        """Set the state (default zeros) and clear the divergence flag.

        For a closed chain the default ``q0`` is its best-transmission configuration
        (``chain.det_u_argmax``) and a ``q0`` where the loop does not close (or is
        singular) raises :class:`~redlink.validation.ParameterError`. Joint modes are kept;
        a locked joint's ``qd0`` is set to zero.
        """
        n = self.n
        if q0 is None and self._state_problem is not None:
            q0 = self._default_closed_q0()
        q = np.zeros(n) if q0 is None else finite_array("q0", q0, size=n, unit="rad")
        qd = np.zeros(n) if qd0 is None else finite_array("qd0", qd0, size=n, unit="rad/s")
        t = finite_float("t0", t0, unit="s")
        if self._state_problem is not None:
            problem = self._state_problem(q)
            if problem:
                raise ParameterError("q0", q, f"a configuration where the loop closes, away from "
                                     f"singularities ({problem})")
        if self._modes.any_locked:
            qd = qd.copy()
            qd[self._modes.locked] = 0.0  # a locked joint cannot move
        zero = _frozen(np.zeros(n))
        self._diverged = False
        self._reason = ""
        self._state = PlantState(t, _frozen(q), _frozen(qd), zero, zero, self._no_sat, 0, False, "", self._accel,
                                 self._modes.modes)
        return self._state

    def _default_closed_q0(self):
        # q = 0 rarely closes a loop: start a closed chain at its best-transmission configuration.
        return np.array(self.chain.det_u_argmax, dtype=float)

    # --------------------------------------------------------------- failures
    def set_joint_mode(self, joint, mode: str) -> PlantState:
        """Put ``joint`` (0 … n−1) in ``mode``: "healthy", "locked" or "limp", from now on.

        Locking a moving joint stops it with an impact that keeps the other joints'
        generalised momenta (:func:`~redlink.dynamics.failures.lock_impact`); the state's
        ``qd`` changes accordingly. Raises :class:`~redlink.validation.ParameterError`
        naming the joint and what is allowed when the index is out of range, the mode is
        unknown or the joint is already in that mode. Returns the (updated) state.
        """
        old = self._modes.set(joint, mode)
        j = int(joint)
        s = self._state
        qd = s.qd
        if mode == "locked" and s.qd[j] != 0.0:
            lock = np.zeros(self.n, dtype=bool)
            lock[j] = True
            lock |= self._modes.locked
            try:
                qd = lock_impact(self.model, s.q, s.qd, lock)
            except Exception:
                self._modes.set(joint, old)
                raise
        self._fused = self._fusable and not self._modes.any_locked
        applied = s.tau_applied
        if self._modes.any_failed and np.any(applied[self._modes.failed]):
            applied = applied.copy()
            applied[self._modes.failed] = 0.0
        self._state = dataclass_replace(s, qd=_frozen(np.array(qd)), tau_applied=_frozen(np.array(applied)),
                                        joint_modes=self._modes.modes)
        return self._state

    def set_failed_joints(self, locked=None, limp=None) -> PlantState:
        """Set every joint's mode at once (masks or index lists; the others healthy)."""
        new = JointModes(self.n)
        new.set_masks(locked, limp)
        for j, (cur, want) in enumerate(zip(self._modes.modes, new.modes)):
            if cur != want:
                self.set_joint_mode(j, want)
        return self._state

    @property
    def joint_modes(self) -> tuple:
        """Mode of each joint: "healthy", "locked" or "limp"."""
        return self._modes.modes

    @property
    def locked_mask(self) -> np.ndarray:
        return self._modes.locked

    @property
    def limp_mask(self) -> np.ndarray:
        return self._modes.limp

    @property
    def failed_mask(self) -> np.ndarray:
        return self._modes.failed

    def loop_residual(self) -> np.ndarray:
        """For a closed chain, the loop-closure residual (2,) (m) at the current state
        (zero to rounding: the state is the actuated coordinates)."""
        if self._state_problem is None:
            raise ParameterError("chain", type(self.chain).__name__, "a closed chain (a serial arm has no loop)")
        return self.model.loop_residual(self._state.q)

    @property
    def state(self) -> PlantState:
        """The current :class:`PlantState`."""
        return self._state

    @property
    def t(self) -> float:
        return self._state.t

    @property
    def diverged(self) -> bool:
        return self._diverged

    @property
    def reason(self) -> str:
        return self._reason

    def brake_torque(self, time_constant: float) -> np.ndarray:
        """The motor torque (n,) (N·m) of a controlled stop from the current state: the
        plant's own inverse dynamics for ``q̈ = −q̇ / T``, so that every joint's speed decays
        as ``exp(−t/T)`` with gravity and the velocity terms held; :meth:`step` clips it
        to ``±tau_max`` and gives failed joints none, as any command. The plant's viscous
        damping is left to act on top (it only takes energy out too; making up for it at
        the period's start speed, against a speed falling through the period, made light
        links ring).

        What a drive does when its commands stop coming (IEC 60204-1, stop category 1,
        here without the final torque-off, so the arm then holds its pose): a torque held
        from a stale command keeps feeding energy into the arm, this one only takes it out.
        """
        T = positive_float("brake_time", time_constant, unit="s")
        s = self._state
        return self.model.inverse_dynamics(s.q, s.qd, -s.qd / T)

    # ------------------------------------------------------------------- step
    def _joint_torque(self, tau_applied: np.ndarray, qd: np.ndarray) -> np.ndarray:
        # Torque at the joints: motor torque (zero for failed joints, see step) minus damping.
        return tau_applied - self.damping * qd if self._damped else tau_applied

    def _accel(self, q, qd, tau_applied):
        if self._modes.any_locked:
            return locked_forward_dynamics(self.model, q, qd, self._joint_torque(tau_applied, qd),
                                           self._modes.locked)
        return self.model.forward_dynamics(q, qd, self._joint_torque(tau_applied, qd))

    def _check(self, q, qd, t, h=None) -> str:
        """Empty if the state is good, else the reason in words."""
        # One dot product catches NaN, inf and overflow in any element.
        if not math.isfinite(q @ q + qd @ qd):
            bad = "NaN" if np.isnan(q).any() or np.isnan(qd).any() else "infinite or overflowing"
            return f"state became {bad} at t = {t:.6g} s"
        if self._check_speed:
            over = np.flatnonzero(np.abs(qd) > self._qd_limit)
            if over.size:
                i = int(over[0])
                return (f"joint {i} speed |qd| = {abs(qd[i]):.6g} rad/s exceeds "
                        f"{DIVERGENCE_SPEED_FACTOR:g} × qd_max = {self._qd_limit[i]:.6g} rad/s at t = {t:.6g} s")
        if self._state_problem is not None:
            problem = self._state_problem(q)
            if problem:
                return f"{problem} at t = {t:.6g} s"
            if h is not None:
                fast = float(np.max(np.abs(qd))) * h
                if fast > CLOSED_CHAIN_STEP_ANGLE:
                    i = int(np.argmax(np.abs(qd)))
                    return (f"joint {i} speed |qd| = {abs(qd[i]):.6g} rad/s would move it by {fast:.3g} rad in one "
                            f"integration step of {h:.3g} s (more than {CLOSED_CHAIN_STEP_ANGLE:g} rad): the "
                            f"integration lost accuracy near a singular configuration at t = {t:.6g} s")
        return ""

    def _integrate(self, q, qd, applied, t0, dt):
        """Sub-steps of one ``step``; returns the last good ``(q, qd, t)`` and a failure reason."""
        h = dt / self.substeps
        t = t0
        for k in range(self.substeps):
            try:
                if self._fused:
                    q_new, qd_new = self.model._rk4(q, qd, applied, h)
                else:
                    q_new, qd_new = self._step_fn(lambda x, v: self._accel(x, v, applied), q, qd, h)
            except (np.linalg.LinAlgError, FloatingPointError, ValueError, ZeroDivisionError,
                    OverflowError) as exc:
                if self._state_problem is not None and hasattr(exc, "reason"):
                    # a closed chain: an integrator stage left the region where the loop closes
                    return q, qd, t, (f"integration failed at t = {t:.6g} s: an integrator stage from q = "
                                      f"{np.round(q, 6).tolist()} left the region where the loop closes "
                                      f"regularly ({exc.reason}); the mechanism is at or near a singular "
                                      f"configuration")
                return q, qd, t, f"integration failed at t = {t:.6g} s: {exc}"
            t_new = t0 + (k + 1) * h
            reason = self._check(q_new, qd_new, t_new, h)
            if reason:
                return q, qd, t, reason
            q, qd, t = q_new, qd_new, t_new
        return q, qd, t0 + dt, ""

    def step(self, tau, dt: float | None = None) -> PlantState:
        """Advance by ``dt`` (s, default ``self.dt``) with ``tau`` (n,) (N·m) held.

        The command is clipped to ``±chain.tau_max``. Non-finite ``tau`` raises
        :class:`~redlink.validation.ParameterError`. After divergence the state is
        frozen and returned with ``diverged=True`` (until :meth:`reset`).
        """
        tau = checked_vector("tau", tau, self.n, "N·m")
        dt = self.dt if dt is None else positive_float("dt", dt, unit="s")
        if self._diverged:
            return self._state
        s = self._state
        tau_cmd = _frozen(tau.copy())
        sat = self._no_sat
        applied = tau_cmd
        if self._limited:
            over = np.abs(tau) > self._tau_max
            if over.any():
                sat = _frozen(over)
                applied = _frozen(np.clip(tau, -self._tau_max, self._tau_max))
        if self._modes.any_failed:
            failed = self._modes.failed
            applied = applied.copy()
            applied[failed] = 0.0          # a failed actuator delivers no torque
            applied = _frozen(applied)
            if sat is not self._no_sat and sat[failed].any():
                sat = sat.copy()
                sat[failed] = False
                sat = _frozen(sat)
        if self._fused:  # backends with a fused RK4 raise no numpy floating-point warnings
            q, qd, t, reason = self._integrate(s.q, s.qd, applied, s.t, dt)
        else:
            with np.errstate(all="ignore"):  # a blow-up is reported by _check, not by warnings
                q, qd, t, reason = self._integrate(s.q, s.qd, applied, s.t, dt)
        steps = s.steps
        if reason:
            self._diverged = True
            self._reason = reason
        else:
            steps += 1
        self._state = PlantState(t, _frozen(q), _frozen(qd), applied, tau_cmd, sat, steps, self._diverged,
                                 self._reason, self._accel, self._modes.modes)
        return self._state
