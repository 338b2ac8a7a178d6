"""Time integrators for a mechanical system ``q' = qd, qd' = accel(q, qd)``.

Fixed-step methods take ``accel(q, qd) -> qdd`` (shape (n,) each; rad, rad/s, rad/s²),
the state and ``dt`` (s), and return the new ``(q, qd)``; the torque is held constant
over the step by the caller (zero-order hold, as a digital controller does). They are
registered by name in :data:`INTEGRATORS` (``"rk4"``, ``"semi_implicit_euler"``), and
each has an ``order`` attribute (global error O(dt^order)).

:func:`integrate_reference` is the adaptive reference (``scipy.integrate.solve_ivp``,
DOP853 by default) used to measure the error of the fixed-step methods.

References
----------
* E. Hairer, S. P. Nørsett, G. Wanner, *Solving Ordinary Differential Equations I*,
  2nd ed., Springer 1993, §II.1 (classic RK4), §II.5 (DOP853).
* E. Hairer, C. Lubich, G. Wanner, *Geometric Numerical Integration*, 2nd ed.,
  Springer 2006, §I.1.2 (symplectic / semi-implicit Euler).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..registry import Registry
from ..validation import ParameterError, positive_float

__all__ = ["INTEGRATORS", "rk4_step", "semi_implicit_euler_step", "integrate_fixed",
           "mechanical_ode", "integrate_reference"]

Accel = Callable[[np.ndarray, np.ndarray], np.ndarray]

INTEGRATORS: Registry = Registry("integrator")


@INTEGRATORS.register("rk4")
def rk4_step(accel: Accel, q: np.ndarray, qd: np.ndarray, dt: float):
    """Classic fourth-order Runge–Kutta step for ``x = (q, qd)``, ``x' = (qd, accel)``.

    .. math::
        k_1 = f(x),\\; k_2 = f(x + \\tfrac{h}{2} k_1),\\; k_3 = f(x + \\tfrac{h}{2} k_2),\\;
        k_4 = f(x + h k_3),\\quad x_{+} = x + \\tfrac{h}{6}(k_1 + 2 k_2 + 2 k_3 + k_4)

    Parameters
    ----------
    accel : callable ``(q, qd) -> qdd``
    q, qd : (n,) position (rad) and velocity (rad/s).
    dt : step h (s).

    Returns
    -------
    (q_new, qd_new) : (n,), (n,)
    """
    hh = 0.5 * dt
    a1 = accel(q, qd)
    v2 = qd + hh * a1
    a2 = accel(q + hh * qd, v2)
    v3 = qd + hh * a2
    a3 = accel(q + hh * v2, v3)
    v4 = qd + dt * a3
    a4 = accel(q + dt * v3, v4)
    h6 = dt / 6.0
    return q + h6 * (qd + 2.0 * (v2 + v3) + v4), qd + h6 * (a1 + 2.0 * (a2 + a3) + a4)


rk4_step.order = 4


@INTEGRATORS.register("semi_implicit_euler")
def semi_implicit_euler_step(accel: Accel, q: np.ndarray, qd: np.ndarray, dt: float):
    """Semi-implicit (symplectic) Euler: velocity first, then position with the new velocity.

    .. math:: \\dot q_{+} = \\dot q + h\\,a(q, \\dot q), \\quad q_{+} = q + h\\,\\dot q_{+}

    First order; for a conservative system its energy error stays bounded instead of
    drifting (it is symplectic when ``accel`` does not depend on ``qd``).
    """
    qd_new = qd + dt * accel(q, qd)
    return q + dt * qd_new, qd_new


semi_implicit_euler_step.order = 1


def integrate_fixed(method, accel: Accel, q0, qd0, dt: float, n_steps: int):
    """Apply a fixed-step method ``n_steps`` times from ``(q0, qd0)``.

    ``method`` is a registered name or a step function. Returns ``(q, qd)`` trajectories
    of shape (n_steps + 1, n), the first row being the initial state.
    """
    step = INTEGRATORS.get(method) if isinstance(method, str) else method
    dt = positive_float("dt", dt, unit="s")
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
        raise ParameterError("n_steps", n_steps, "an integer >= 0")
    q = np.array(q0, dtype=float)
    qd = np.array(qd0, dtype=float)
    qs = np.empty((n_steps + 1, q.size))
    qds = np.empty_like(qs)
    qs[0], qds[0] = q, qd
    for k in range(n_steps):
        q, qd = step(accel, q, qd, dt)
        qs[k + 1], qds[k + 1] = q, qd
    return qs, qds


def mechanical_ode(accel: Accel) -> Callable[[float, np.ndarray], np.ndarray]:
    """First-order form ``f(t, x) = [qd, accel(q, qd)]`` of ``x = [q; qd]`` (2n,)."""
    def f(t: float, x: np.ndarray) -> np.ndarray:
        n = x.shape[0] // 2
        return np.concatenate((x[n:], accel(x[:n], x[n:])))
    return f


def integrate_reference(f: Callable[[float, np.ndarray], np.ndarray], t_span, x0, rtol: float = 1e-10,
                        atol: float = 1e-12, t_eval=None, method: str = "DOP853"):
    """Adaptive high-accuracy reference solution of ``x' = f(t, x)`` (scipy ``solve_ivp``).

    Parameters
    ----------
    f : callable ``(t, x) -> x'`` (e.g. :func:`mechanical_ode`).
    t_span : (t0, t1) (s).
    x0 : (m,) initial state.
    rtol, atol : tolerances (> 0) of the error estimate; DOP853 at rtol = 1e-10 gives a
        reference about 1e-10 accurate for smooth arm dynamics over a few seconds.
    t_eval : times to store (s); default the solver's own steps.
    method : a ``solve_ivp`` method name.

    Returns
    -------
    scipy.integrate OdeResult with ``t`` (k,) and ``y`` (m, k).

    Raises
    ------
    RuntimeError when the solver fails (the message is the solver's).
    """
    rtol = positive_float("rtol", rtol)
    atol = positive_float("atol", atol)
    t_span = tuple(float(t) for t in t_span)
    if len(t_span) != 2 or not all(np.isfinite(t_span)):
        raise ParameterError("t_span", t_span, "two finite times (t0, t1) (s)")
    from scipy.integrate import solve_ivp   # here: only the reference needs it (0.4 s to import)
    sol = solve_ivp(f, t_span, np.asarray(x0, dtype=float), method=method, rtol=rtol, atol=atol,
                    t_eval=t_eval)
    if not sol.success:
        raise RuntimeError(f"reference integration failed: {sol.message}")
    return sol
