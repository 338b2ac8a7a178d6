"""Which PD gains keep the sampled computed-torque loop stable at a period dt.

Why a bound exists. Computed torque (with the model exact) turns every joint into a
double integrator ``e'' = -u`` for the error ``e = q_d - q``, where ``u = kp e + kd e'``
is computed from the state sampled at ``t_k`` and held over the period (the simulator
applies a torque for the whole period: zero-order hold). Over one period the held
acceleration gives, exactly,

.. math::
    e_{k+1} = e_k + dt\\,\\dot e_k - \\tfrac{dt^2}{2} u_k,\\qquad
    \\dot e_{k+1} = \\dot e_k - dt\\,u_k

so with ``a = kp dt²`` and ``b = kd dt`` the closed loop has the characteristic polynomial

.. math::
    z^2 + (a/2 + b - 2)\\,z + (1 + a/2 - b)

and the Jury conditions (both roots inside the unit circle) are

    a > 0,    b < 2,    a < 2 b,    b - a/2 < 2.

For the critically damped gains ``kp = wn², kd = 2 wn`` (x = wn dt: a = x², b = 2x) the
binding one is ``b < 2``: **wn·dt < 1**; at wn·dt = 1 one root sits on z = -1 (the error
flips sign every period) and beyond it grows. The continuous-time design (any wn is
stable) knows nothing of this; ``controller.omega_n = 1e6`` at dt = 1 ms is wn·dt = 1000.

The margin. redlink accepts gains for which the loop would still be stable with kp, kd
or both doubled (a gain margin of 2 in each, which also covers a controller model that
over- or underestimates the inertia by up to a factor 2). Doubling a and/or b in the
conditions above leaves

    kd·dt <= 1    and    kp·dt <= kd          (critically damped: wn·dt <= 0.5)

which are linear in (kp, kd): a blend between two accepted gain sets is accepted too.
``kp = kd = 0`` (no feedback) passes; ``kp > 0`` with ``kd = 0`` does not (P control of
a sampled double integrator is unstable at every dt). tests/unit/test_parameter_safety.py
runs the sampled loop and the real plant just inside (stable) and beyond (diverges) the
bound.
"""

from __future__ import annotations

import numpy as np

#: The exact stability bound of the critically damped sampled loop: wn·dt < 1.
OMEGA_DT_LIMIT = 1.0
#: Gain margin redlink keeps below the exact bound (module docstring).
GAIN_MARGIN = 2.0
#: Largest accepted wn·dt for critically damped gains.
OMEGA_DT_MAX = OMEGA_DT_LIMIT / GAIN_MARGIN


def omega_n_max(dt: float) -> float:
    """Largest accepted ``controller.omega_n`` (rad/s) at the period ``dt`` (s)."""
    return OMEGA_DT_MAX / dt


def gain_problem(kp, kd, dt: float) -> tuple[int, str] | None:
    """None when the per-joint gains ``kp`` (1/s²), ``kd`` (1/s) pass at ``dt`` (s), else
    ``(joint, reason)`` for the first joint that does not (reason: what is allowed)."""
    kp = np.atleast_1d(np.asarray(kp, dtype=float))
    kd = np.atleast_1d(np.asarray(kd, dtype=float))
    kp, kd = np.broadcast_arrays(kp, kd)
    # A relative tolerance: gains computed from omega_n at exactly the bound must pass.
    tol = 1e-12
    for j in range(kp.shape[0]):
        b = kd[j] * dt
        if b > 1.0 + tol:
            return j, (f"kd*dt <= 1, i.e. kd <= {1.0 / dt:g} 1/s at sim.dt = {dt:g} s (the sampled loop is "
                       f"unstable beyond kd*dt = 2; redlink keeps a gain margin of {GAIN_MARGIN:g})")
        if kp[j] * dt > kd[j] * (1.0 + tol):
            return j, (f"kp*dt <= kd, i.e. kp <= {kd[j] / dt:g} 1/s^2 with kd = {kd[j]:g} 1/s at sim.dt = {dt:g} s "
                       f"(the sampled loop is unstable beyond kp*dt = 2 kd; redlink keeps a gain margin of "
                       f"{GAIN_MARGIN:g}; kd = 0 with kp > 0 is never stable)")
    return None


def closed_loop_matrix(kp: float, kd: float, dt: float) -> np.ndarray:
    """The 2×2 matrix of the sampled error loop ``[e, e']_{k+1} = A [e, e']_k`` (module
    docstring): its spectral radius below 1 is the exact stability condition."""
    return np.array([[1.0 - 0.5 * kp * dt * dt, dt - 0.5 * kd * dt * dt],
                     [-kp * dt, 1.0 - kd * dt]])
