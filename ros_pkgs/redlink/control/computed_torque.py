"""Computed-torque control (feedback linearisation) of a planar chain.

.. math::
    \\tau = \\hat M(q)\\,v + \\hat h(q, \\dot q),\\qquad
    v = \\ddot q_d + K_d(\\dot q_d - \\dot q) + K_p(q_d - q)

With an exact model and no saturation, the plant ``M qdd + h = tau`` gives ``qdd = v``,
so every joint error ``e = q_d - q`` obeys ``e'' + K_d e' + K_p e = 0``. The defaults
``K_p = omega_n^2``, ``K_d = 2 omega_n`` make it critically damped:
``e(t) = (e_0 + (e'_0 + omega_n e_0) t) exp(-omega_n t)``.

The controller holds its own model (``model_chain``), which may differ from the plant's
true chain, e.g. ``chain.replace(tip_mass=...)`` for an unknown payload; then the
error is driven by ``M_hat^{-1}`` times the model mismatch and stays bounded but
non-zero. ``tau`` is clipped at the model's ``tau_max`` and the clipped joints are
reported.

Where the model is evaluated: the middle of the hold. The simulator (like any digital
drive) holds ``tau`` for the whole period ``dt`` while q and q̇ move on, so the model
terms cancelled at the sampled state are stale by the end of the period. Evaluating the
model at the sampled state leaves, per period, an uncancelled velocity change
``dt²/2 · (∂q̈/∂q) q̇`` of the error, which the loop's damping ``kd dt`` must beat; for a
mode of ``∂q̈/∂q`` (held torque) with eigenvalue a > 0 (the light links of a long chain
buckling under the chain's acceleration) that needs ``a dt < 2 kd``
(:mod:`redlink.control.stability`, "What a held torque leaves uncancelled"). With a
hold given (``hold_time``, default ``dt``), the controller therefore evaluates ``M_hat`` and
``h_hat`` at the state its own error dynamics predict for the middle of the hold,

.. math::
    q_m = q + \\tfrac{dt}{2}\\dot q + \\tfrac{dt^2}{8} v,\\qquad
    \\dot q_m = \\dot q + \\tfrac{dt}{2} v,\\qquad
    \\tau = \\hat M(q_m)\\,v + \\hat h(q_m, \\dot q_m)

(the midpoint rule for the torque the plant needs on average over the period). That
removes the first-order term: the loop stays stable up to ``sqrt(a)·dt ≈ 2.4`` instead of
``sqrt(2 kd dt)`` (0.35 at the default ω_n = 30 rad/s, dt = 1 ms), at the same cost (one
inverse-dynamics call). ``hold_point="sample"`` keeps the textbook law at the sample.

Reference: S. M. Asif (../shared/seeds/001), "Computed torque control strategy";
Spong, Hutchinson, Vidyasagar, *Robot Modeling and Control*, 2nd ed., §9.3 (inverse
dynamics control).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics.backends import make_dynamics  # serial or closed chains
from ..dynamics.serial_dynamics import checked_vector
from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_array, positive_float
from ..trajectory.time_scaling import Quintic
from .stability import gain_problem

__all__ = ["ComputedTorqueController", "ControlOutput", "DEFAULT_OMEGA_N", "HOLD_POINTS"]

#: Natural frequency (rad/s) used when neither omega_n nor kp/kd is given.
DEFAULT_OMEGA_N = 10.0

#: Where the controller evaluates its model over a held period (module docstring).
HOLD_POINTS = ("midpoint", "sample")


@dataclass(frozen=True, eq=False)
class ControlOutput:
    """One control update (arrays of shape (n,)).

    Attributes
    ----------
    tau : torque to apply after saturation at ``tau_max`` (N·m).
    tau_unsaturated : ``M_hat v + h_hat`` before clipping (N·m).
    error : ``q_des - q`` (rad).
    error_rate : ``qd_des - qd`` (rad/s).
    saturated : bool mask of the clipped joints.
    v : commanded acceleration (rad/s²).
    """

    tau: np.ndarray
    tau_unsaturated: np.ndarray
    error: np.ndarray
    error_rate: np.ndarray
    saturated: np.ndarray
    v: np.ndarray

    @property
    def saturated_joints(self) -> list[int]:
        """Indices of the clipped joints."""
        return np.flatnonzero(self.saturated).tolist()


class ComputedTorqueController:
    """``tau = M_hat(q) v + h_hat(q, qd)`` with PD outer loop ``v`` (module docstring).

    Parameters
    ----------
    model_chain : SerialChain
        The controller's model of the arm (may differ from the plant's).
    omega_n : float or (n,), optional
        Natural frequency (rad/s) >= 0: ``kp = omega_n²``, ``kd = 2 omega_n``.
    kp : float or (n,), optional
        Position gains (1/s²) >= 0; override ``omega_n²``. Without ``omega_n`` and
        ``kd``: ``kd = 2 sqrt(kp)``.
    kd : float or (n,), optional
        Rate gains (1/s) >= 0; override ``2 omega_n``. Without ``omega_n`` and ``kp``:
        ``kp = (kd / 2)²``.
    backend : str
        Dynamics backend for ``M_hat``, ``h_hat`` (:func:`~redlink.dynamics.make_dynamics`).
    dt : float, optional
        Control period (s). Given, gains the sampled loop cannot keep stable at it with a
        gain margin of 2 are refused (:mod:`redlink.control.stability`), and it is the
        default ``hold_time``.
    hold_point : str
        Where the model is evaluated (module docstring): ``"midpoint"`` (default) the state
        predicted for ``t + hold_time/2``; ``"sample"`` the measured state (the
        continuous-time law, which is also what no ``hold_time`` and no ``dt`` give).
    hold_time : float, optional
        How long each torque is held (s), the simulator's period; default ``dt``. (The
        scenario passes ``sim.dt`` here and leaves the gain check to the config, so that
        studies may run a loop beyond the bound on purpose.)

    With no gains at all, ``omega_n = DEFAULT_OMEGA_N`` (10 rad/s). (The scenario
    config has ``controller.omega_n`` plus optional per-joint ``kp``/``kd`` overrides.)

    Examples
    --------
    >>> from redlink.mechanisms import make_mechanism
    >>> ctl = ComputedTorqueController(make_mechanism("two_link_report", mu=0.5), omega_n=4.0)
    >>> ctl.kp.tolist(), ctl.kd.tolist()
    ([16.0, 16.0], [8.0, 8.0])
    """

    def __init__(self, model_chain: SerialChain, omega_n=None, kp=None, kd=None, backend: str = "auto",
                 dt: float | None = None, hold_point: str = "midpoint", hold_time: float | None = None):
        if hold_point not in HOLD_POINTS:
            raise ParameterError("controller.hold_point", hold_point, f"one of {', '.join(HOLD_POINTS)}")
        if dt is not None:
            dt = positive_float("sim.dt", dt, unit="s")
        hold_time = dt if hold_time is None else positive_float("sim.dt", hold_time, unit="s")
        self.model = make_dynamics(model_chain, backend)
        self.chain = model_chain
        self.n = model_chain.n
        self._tau_max = model_chain.tau_max
        self.dt = dt
        self.hold_point = hold_point
        self.hold_time = hold_time
        # Half the hold over which the model is centred (s); 0 evaluates it at the sample.
        self._half_hold = 0.5 * hold_time if (hold_time is not None and hold_point == "midpoint") else 0.0
        self._blend = None   # a gain change in progress (set_gains with blend_steps)
        self.set_gains(omega_n=omega_n, kp=kp, kd=kd)

    # ----------------------------------------------------------------- gains
    def _gain(self, name: str, value, unit: str) -> np.ndarray:
        arr = np.full(self.n, value, dtype=object) if np.ndim(value) == 0 else value
        return finite_array(f"controller.{name}", arr, size=self.n, low=0.0, unit=unit)

    def set_gains(self, omega_n=None, kp=None, kd=None, blend_steps: int = 0) -> None:
        """Replace the gains (same rules as the constructor); takes effect at the next ``compute``.

        ``blend_steps`` > 0 moves from the current gains to the new ones over that many
        ``compute`` calls along a quintic smoothstep, so the torque changes continuously
        (a gain jump with a non-zero error is a torque jump); both ends passing the
        stability check, every gain on the way does too (the conditions are linear).
        On a bad value nothing changes and :class:`~redlink.validation.ParameterError`
        names the parameter.
        """
        if omega_n is None and kp is None and kd is None:
            omega_n = DEFAULT_OMEGA_N
        new_kp = None if kp is None else self._gain("kp", kp, "1/s²")
        new_kd = None if kd is None else self._gain("kd", kd, "1/s")
        if omega_n is not None:
            # kp, kd given explicitly override the values omega_n implies, joint by joint array.
            wn = self._gain("omega_n", omega_n, "rad/s")
            new_kp = wn * wn if new_kp is None else new_kp
            new_kd = 2.0 * wn if new_kd is None else new_kd
        elif new_kd is None:
            new_kd = 2.0 * np.sqrt(new_kp)       # critically damped for the given kp
        elif new_kp is None:
            new_kp = 0.25 * new_kd * new_kd      # critically damped for the given kd
        if self.dt is not None:
            problem = gain_problem(new_kp, new_kd, self.dt)
            if problem is not None:
                j, reason = problem
                name = "controller.kd" if reason.startswith("kd") else "controller.kp"
                value = (new_kd if reason.startswith("kd") else new_kp)[j]
                raise ParameterError(f"{name}[{j}]", float(value), reason)
        if blend_steps > 0 and hasattr(self, "_kp"):
            self._blend = [self._kp, self._kd, new_kp, new_kd, Quintic(float(blend_steps)), 0]
            return
        self._blend = None
        self._kp, self._kd = new_kp, new_kd

    def _advance_blend(self) -> None:
        kp0, kd0, kp1, kd1, scaling, i = self._blend
        i += 1
        if i >= scaling.duration:
            self._kp, self._kd, self._blend = kp1, kd1, None
            return
        self._blend[5] = i
        s = scaling(float(i))[0]
        self._kp = kp0 + s * (kp1 - kp0)
        self._kd = kd0 + s * (kd1 - kd0)

    @property
    def blending(self) -> bool:
        """True while a gain change is being blended in."""
        return self._blend is not None

    @property
    def kp(self) -> np.ndarray:
        """Position gains (1/s²), copy."""
        return self._kp.copy()

    @property
    def kd(self) -> np.ndarray:
        """Rate gains (1/s), copy."""
        return self._kd.copy()

    def reset(self) -> None:
        """The controller has no internal state; present for the common interface."""

    # --------------------------------------------------------------- control
    def compute(self, q, qd, q_des, qd_des=None, qdd_des=None) -> ControlOutput:
        """Torque for the measured ``(q, qd)`` and the demand ``(q_des, qd_des, qdd_des)``.

        Parameters
        ----------
        q, qd : (n,) measured joint angles (rad) and rates (rad/s).
        q_des, qd_des, qdd_des : (n,) demand (rad, rad/s, rad/s²); rates default to 0.
            Angles are compared as they are (no wrapping: joints may turn past ±π).

        Returns
        -------
        ControlOutput
        """
        n = self.n
        q = checked_vector("q", q, n, "rad")
        qd = checked_vector("qd", qd, n, "rad/s")
        q_des = checked_vector("q_des", q_des, n, "rad")
        qd_des = np.zeros(n) if qd_des is None else checked_vector("qd_des", qd_des, n, "rad/s")
        qdd_des = np.zeros(n) if qdd_des is None else checked_vector("qdd_des", qdd_des, n, "rad/s²")
        if self._blend is not None:
            self._advance_blend()
        e = q_des - q
        ed = qd_des - qd
        v = qdd_des + self._kd * ed + self._kp * e
        h = self._half_hold
        if h > 0.0:
            # The state the error dynamics q̈ = v predict for the middle of the hold.
            q_model = q + h * qd + (0.5 * h * h) * v
            qd_model = qd + h * v
        else:
            q_model, qd_model = q, qd
        # M_hat v + h_hat in one inverse-dynamics call (RNEA / O(n^2)), no M formed.
        tau_u = self.model.inverse_dynamics(q_model, qd_model, v)
        sat = np.abs(tau_u) > self._tau_max
        tau = np.clip(tau_u, -self._tau_max, self._tau_max) if sat.any() else tau_u.copy()
        return ControlOutput(tau, tau_u, e, ed, sat, v)
