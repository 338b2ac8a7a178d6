"""The simulated manipulator: true dynamics + a fixed-step integrator, no ROS, no clock.

:class:`Plant` owns the state ``(t, q, qd)`` and advances it by ``step(tau, dt)`` with
the commanded torque saturated at ``chain.tau_max`` and held constant over the step
(zero-order hold, split into ``substeps`` integrator steps). Viscous joint damping
``tau_joint = tau_applied - b * qd`` is optional (default 0).

Divergence never produces NaN: after each sub-step the state is checked (finite, and
``|qd_i| <= 100 * qd_max_i`` where qd_max is finite); on failure the plant keeps the
last good state, sets :attr:`Plant.diverged` with a reason in words and stops
advancing until :meth:`Plant.reset`.

Joint failures (a later extension) fit in :meth:`Plant._joint_torque` (a limp joint
gets zero torque) and in the integration of the state (a locked joint's ``qd``, ``qdd``
held at zero, i.e. the reduced chain), without changing the public API.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_array, finite_float, positive_float
from .integrators import INTEGRATORS
from .serial_dynamics import checked_vector, make_dynamics

__all__ = ["Plant", "PlantState", "DIVERGENCE_SPEED_FACTOR"]

#: A joint speed above this multiple of qd_max counts as numerical divergence.
DIVERGENCE_SPEED_FACTOR = 100.0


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
    chain : SerialChain
        The *true* arm (a controller may hold a different model).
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
        Dynamics backend (:func:`~redlink.dynamics.serial_dynamics.make_dynamics`);
        ``"auto"`` = closed form for n = 2, Pinocchio for n >= 3 when installed, else
        numpy. All give the same trajectory to rounding.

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
        # The backends' fused RK4 assumes a state-independent torque over the step.
        self._fused = integrator == "rk4" and not self._damped and hasattr(self.model, "_rk4")
        self._tau_max = chain.tau_max
        self._limited = bool(np.any(np.isfinite(chain.tau_max)))
        self._no_sat = _frozen(np.zeros(n, dtype=bool))
        self._qd_limit = DIVERGENCE_SPEED_FACTOR * chain.qd_max
        self._check_speed = bool(np.any(np.isfinite(self._qd_limit)))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, q0=None, qd0=None, t0: float = 0.0) -> PlantState:
        """Set the state (default zeros) and clear the divergence flag."""
        n = self.n
        q = np.zeros(n) if q0 is None else finite_array("q0", q0, size=n, unit="rad")
        qd = np.zeros(n) if qd0 is None else finite_array("qd0", qd0, size=n, unit="rad/s")
        t = finite_float("t0", t0, unit="s")
        zero = _frozen(np.zeros(n))
        self._diverged = False
        self._reason = ""
        self._state = PlantState(t, _frozen(q), _frozen(qd), zero, zero, self._no_sat, 0, False, "", self._accel)
        return self._state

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

    # ------------------------------------------------------------------- step
    def _joint_torque(self, tau_applied: np.ndarray, qd: np.ndarray) -> np.ndarray:
        # Torque at the joints: motor torque minus viscous damping (limp masks go here).
        return tau_applied - self.damping * qd if self._damped else tau_applied

    def _accel(self, q, qd, tau_applied):
        return self.model.forward_dynamics(q, qd, self._joint_torque(tau_applied, qd))

    def _check(self, q, qd, t) -> str:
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
                return q, qd, t, f"integration failed at t = {t:.6g} s: {exc}"
            t_new = t0 + (k + 1) * h
            reason = self._check(q_new, qd_new, t_new)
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
                                 self._reason, self._accel)
        return self._state
