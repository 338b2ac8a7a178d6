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

What a held torque leaves uncancelled (issue 16). The double integrator above assumes the
model terms the controller cancels stay what they were at the sample. They do not: over
the period q and q̇ move, and with the torque held the plant's acceleration changes as
``∂q̈/∂q`` (the velocity part ``∂q̈/∂q̇`` is negligible here: dt·|eig| <= 0.009 on the
200-link arm up to its divergence). Linearised about the path, one modal coordinate y of
the joint error (the gains are the same on every joint, so the modes of
``A = ∂q̈/∂q|_τ`` decouple) obeys, inside a period,

.. math::
    \\ddot y = a\\,(y - y_e) + u_k,\\qquad u_k = -k_p y_k - k_d \\dot y_k

where a is an eigenvalue of A (1/s²) and y_e the state at which the controller evaluated
its model: ``y_e = y_k`` at the sample, ``y_e = y_k + dt/2·ẏ_k + dt²/8·u_k`` at the
middle of the hold (``controller.hold_point``). With s = √a and z = s·dt the period map is
exact (:func:`held_torque_mode_map`):

.. math::
    y_{k+1} = y_k\\cosh z + \\dot y_k \\frac{\\sinh z}{s} + (u_k - a y_e)\\frac{\\cosh z - 1}{a},\\qquad
    \\dot y_{k+1} = y_k\\,s\\sinh z + \\dot y_k\\cosh z + (u_k - a y_e)\\frac{\\sinh z}{s}

and the loop is stable when its spectral radius is below 1 for every mode. Two kinds of
mode matter on a long chain of light links (measured: ``bench/hyper_stability.py``):

* **a > 0, buckling**: while the chain accelerates, the links behind are pushed and the
  light ones buckle (growth rate √a up to 1100 1/s on the 200-link arm of 2.5 mm, 5 g links,
  trajectory B over 1 s). Evaluated at the sample, the velocity factor is
  ``cosh z - kd·dt·sinh(z)/z ≈ 1 + z²/2 - kd·dt``: stable only while
  **a·dt < 2·kd** (z < √(2 kd dt), 0.35 at ω_n = 30 rad/s, dt = 1 ms). Evaluated at the
  middle of the hold the z² term cancels (``cosh z - (z/2) sinh z = 1 - z⁴/24 ...``):
  stable while **√a·dt < 2.4** (2.39 at ω_n·dt = 0.03, 2.13 at 0.5).
* **a < 0, tension waves** (ω = √-a; the chain under centrifugal tension; ω·dt up to 1.9 on
  the 200-link arm, 3.0 on the 500-link arm): at the middle of the hold stable while
  **ω·dt < π**, the Nyquist limit of a sampled loop (at the sample 3.10 at ω_n·dt = 0.03,
  2.33 at 0.5); beyond it no choice of evaluation point helps, only a shorter period. The
  loop barely damps these modes (radius 0.9994–0.9997 on the 500-link arm at dt = 0.5 ms),
  so there what the mode map neglects decides: ``∂q̈/∂q̇`` (dt·|eig| ≈ 0.005) and the
  coupling of the modes give a measured radius of 1.002–1.005, and that run diverges.
  The simulator's RK4 has its own limit on these modes, ω·dt/substeps < 2√2.

Measured on the uniform 200-link arm (trajectory B over 1 s, ω_n = 30 rad/s, dt = 1 ms;
``bench/hyper_stability.py``): the largest buckling mode √a = 574, 884, 1090 1/s at
t = 0.30, 0.35, 0.38 s; the mode map predicts a period radius of 1.096, 1.346, 1.578 at the
sample and the whole linearised loop (controller + plant, by finite differences) has
1.099, 1.346, 1.576; at the middle of the hold the prediction is 0.996–0.998.

:func:`held_torque_modes` computes the eigenvalues of A at a state by central differences
of the forward dynamics, :func:`held_torque_radius` the largest spectral radius over them.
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


HOLD_POINT_OFFSETS = {"sample": (0.0, 0.0), "midpoint": (0.5, 0.125)}
"""Where the controller evaluates its model, as ``y_e = y + c1·dt·ẏ + c2·dt²·u``."""


def held_torque_mode_map(a, kp: float, kd: float, dt: float, hold_point: str = "midpoint") -> np.ndarray:
    """The exact 2×2 period map ``[y, ẏ]_{k+1} = P [y, ẏ]_k`` of one mode of the error
    (module docstring, "What a held torque leaves uncancelled").

    ``a`` (1/s², real or complex) an eigenvalue of ``∂q̈/∂q`` at the held torque; ``kp``
    (1/s²), ``kd`` (1/s) the gains; ``dt`` (s) the period; ``hold_point`` "midpoint" or
    "sample". ``a = 0`` gives :func:`closed_loop_matrix`.
    """
    c1, c2 = HOLD_POINT_OFFSETS[hold_point]
    a = complex(a)
    u = np.array([-kp, -kd], dtype=complex)                      # u_k = u · [y, ẏ]
    y_e = np.array([1.0, c1 * dt], dtype=complex) + c2 * dt * dt * u
    forcing = u - a * y_e                                          # constant over the period
    if abs(a) * dt * dt < 1e-8:                                   # series: no cancellation error
        z2 = a * dt * dt
        ch, sh_s, cm = 1.0 + z2 / 2, dt * (1.0 + z2 / 6), dt * dt * (0.5 + z2 / 24)
        s_sh = a * dt * (1.0 + z2 / 6)
    else:
        s = np.sqrt(a)
        z = s * dt
        ch, sh_s, cm, s_sh = np.cosh(z), np.sinh(z) / s, (np.cosh(z) - 1.0) / a, s * np.sinh(z)
    P = np.array([[ch, sh_s], [s_sh, ch]], dtype=complex) + np.outer([cm, sh_s], forcing)
    return P.real if abs(a.imag) == 0.0 else P


def held_torque_radius(modes, kp: float, kd: float, dt: float, hold_point: str = "midpoint") -> tuple[float, complex]:
    """``(largest spectral radius, its mode a)`` of :func:`held_torque_mode_map` over
    ``modes`` (eigenvalues of ``∂q̈/∂q``, 1/s²): the loop is stable below 1; a mode so fast
    that its map overflows (√a·dt beyond ~700) counts as an infinite radius."""
    worst, worst_a = 0.0, 0j
    for a in np.atleast_1d(modes):
        with np.errstate(over="ignore", invalid="ignore"):
            P = held_torque_mode_map(a, kp, kd, dt, hold_point)
        r = float(np.abs(np.linalg.eigvals(P)).max()) if np.all(np.isfinite(P)) else np.inf
        if r > worst:
            worst, worst_a = r, complex(a)
    return worst, worst_a


def central_jacobian(f, x, eps: float) -> np.ndarray:
    """∂f/∂x at ``x`` by central differences: column i is (f(x + eps·e_i) − f(x − eps·e_i)) / (2 eps)."""
    x = np.asarray(x, dtype=float)
    columns = []
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[i] += eps
        xm[i] -= eps
        columns.append((np.asarray(f(xp)) - np.asarray(f(xm))) / (2.0 * eps))
    return np.column_stack(columns)


def spectral_radius(f, x, eps: float) -> float:
    """Largest |eigenvalue| of :func:`central_jacobian` of ``f`` at ``x`` (a map's local radius)."""
    return float(np.abs(np.linalg.eigvals(central_jacobian(f, x, eps))).max())


def held_torque_modes(model, q, qd, tau, eps: float = 1e-7) -> np.ndarray:
    """Eigenvalues (1/s², complex (n,)) of ``A = ∂q̈/∂q`` at ``(q, qd)`` (rad, rad/s) under
    the held torque ``tau`` (N·m), by central differences of ``model.forward_dynamics``
    (2n calls, step ``eps`` rad)."""
    return np.linalg.eigvals(central_jacobian(lambda p: model.forward_dynamics(p, qd, tau), q, eps))
