"""The report's two-link arm in closed form (../shared/seeds/001, S. M. Asif).

Derivation (Lagrangian, relative angles ``theta = (q_0, q_1)``, absolute link rates
``omega_1 = th1d``, ``omega_2 = th1d + th2d``). With link masses m1, m2, lengths L1, L2,
joint-to-COM distances c1, c2 (the report's L_icg), inertias about the COM
``I_i = m_i k_i^2`` and the tip point mass M::

    K = 1/2 d11 omega_1^2 + 1/2 d22 omega_2^2 + b cos(th2) omega_1 omega_2
    V = g Gamma_1 sin(th1) + g Gamma_2 sin(th1 + th2)
    d11 = m1 (c1^2 + k1^2) + (m2 + M) L1^2,   d22 = m2 (c2^2 + k2^2) + M L2^2,
    b = L1 (m2 c2 + M L2),   Gamma_1 = m1 c1 + (m2 + M) L1,   Gamma_2 = m2 c2 + M L2.

Euler–Lagrange in relative angles, ``M(theta) thdd + h = tau``::

    M11 = d11 + d22 + 2 b cos th2,   M12 = M21 = d22 + b cos th2,   M22 = d22
    h1 = -b sin th2 (2 th1d th2d + th2d^2) + g (Gamma_1 cos th1 + Gamma_2 cos(th1 + th2))
    h2 =  b sin th2 th1d^2                 + g Gamma_2 cos(th1 + th2)
    det M = d11 d22 - b^2 cos^2 th2

With the report's values (m1 = m2 = 1, L = 1, Lcg = 1/2, k^2 = 1/12, M = mu; all in units
of m and L, torques in m L^2 s^-2): d11 = 4/3 + mu, d22 = 1/3 + mu, b = 1/2 + mu, so
``M11 = 5/3 + 2 mu + (1 + 2 mu) cos th2``, ``M12 = 1/3 + mu + (1/2 + mu) cos th2``,
``M22 = 1/3 + mu``, ``h1 = -(1/2 + mu) sin th2 (2 th1d th2d + th2d^2)``,
``h2 = (1/2 + mu) sin th2 th1d^2`` and ``det = 7/36 + 2 mu/3 + (mu + 1/2)^2 sin^2 th2``.

In absolute rates the report writes ``A omega_dot + b sin th2 [omega_1^2 - omega_2^2,
omega_1^2] + g Gamma = tau`` with ``A = T^T D`` (the report's I11 = d11 + b cos th2,
I12 = d22 + b cos th2, I21 = b cos th2, I22 = d22, not symmetric; ``T`` lower-triangular
ones, ``D`` the absolute mass matrix). That reading is right: it is ``T^T`` times
``D omega_dot + C + G = T^{-T} tau``; ``det A = det D = det M``; and
``M = A T = [[I11 + I12, I12], [I21 + I22, I22]]``, the report's computed-torque matrix.

Slips in the report (checked against the derivation above and by the tests)
--------------------------------------------------------------------------
1. First block: ``th2d = omega_1 - omega_2``; the second block and the definitions of
   the velocities have ``th2d = omega_2 - omega_1``, which is right.
2. First block: Coriolis factor ``(m2 L2cg + M L2) L2 sin th2``; it is ``... L1 sin th2``
   (the same when L1 = L2 = 1; written with L1 later in the report).
3. "Delta-inverse" form: ``Delta omega_dot = adj(A) tau - (mu + 1/2) sin th2 [...]``; the
   Coriolis vector must be inside, ``Delta omega_dot = adj(A) (tau - (mu + 1/2) sin th2
   [omega_1^2 - omega_2^2, omega_1^2])``. Delta and adj(A) themselves are right.
4. "mu = m/M" in the definition after Delta contradicts assumption 6; mu = M/m (tip
   mass over link mass) is what every formula uses.
5. Numeric I22: ``(1/4 + 1/2) + mu = 1/3 + mu``; it is ``1/4 + 1/12`` (c^2 + k^2).
6. Torque T1: Coriolis term ``(1/2 + mu) sin th2 (-th2d + 2 th1d)``; the report's own
   identity ``omega_1^2 - omega_2^2 = -th2d (th2d + 2 th1d)`` gives
   ``-(1/2 + mu) sin th2 th2d (th2d + 2 th1d)`` (= h1 above).
7. Computed torque: the second row of ``D_hat`` is written ``I12 + I22`` in the Delta T
   lines; it is ``I21 + I22`` (M is symmetric: ``I21 + I22 = I12``).
8. Computed torque, Delta T lines: ``M (thdd - v)`` is expanded with the feedback terms'
   signs flipped and then written ``+M (e_dd + 2 wn e_d + wn^2 e)``; it is
   ``M (thdd - v) = -M (e_dd + 2 wn e_d + wn^2 e)`` with ``e = q_des - q``. The final
   error equation is printed ``e_dd = 2 wn e_d + wn^2 e = 0``; it is
   ``e_dd + 2 wn e_d + wn^2 e = 0`` (exact model, Delta T = 0).
9. Energy section: ``Y1_dot = -L1cg th1d cos th1`` (and the first terms of Y2_dot,
   YT_dot) have the wrong sign: ``d/dt sin = +cos``.
10. Potential energy: ``g (m2 L2 + M L2) sin(th1 + th2)``; it is ``m2 L2cg + M L2``
    (Gamma_21, as defined right below it).
11. Rotational energy ``1/2 m2 k2^2 (th1d + th2d)``: the rate is squared.
12. ``T = 1/2 I11 th1d^2 + ...`` with ``I11 = m1 (L1cg^2 + k1^2) + m2 L1^2 +
    m2 L2cg L1 cos th2``: the cos term does not belong in d11 and the tip mass is missing
    from I11, I21, I22 (d11, b cos th2, d22 above).
13. Lagrangian: ``... + g Gamma_22 sin(th1 + th2)``; the sign is minus (L = K - V).
14. ``dL/dq2 = -g Gamma_2 + b sin th2 th1d (th1d + th2d)``: the sign of the second
    term is minus; the equation of motion after it has the right sign again.
15. Abstract / discussion: accuracy improves as the step size is *decreased*.

The functions ``report_*`` are the report's formulas (as corrected); :class:`TwoLinkDynamics`
is the same closed form for any parameters, in plain Python floats (the fastest backend
for n = 2, registered as ``"two_link"``).
"""

from __future__ import annotations

import math

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_float
from .backends import DYNAMICS_BACKENDS, prefer
from .serial_dynamics import DynamicsModel

__all__ = ["TwoLinkDynamics", "report_chain", "report_mass_matrix", "report_bias_forces",
           "report_determinant", "report_absolute_matrix", "report_adjugate",
           "report_delta_inverse"]


def report_chain(mu: float = 0.5, gravity: float = 0.0) -> SerialChain:
    """The report's arm: m1 = m2 = 1 kg, L = 1 m, Lcg = 1/2 m, k² = 1/12 m², M = mu kg."""
    from ..mechanisms.presets import make_mechanism
    return make_mechanism("two_link_report", mu=mu, gravity=gravity)


def _mu(mu) -> float:
    return finite_float("mu", mu, low=0.0)


def report_mass_matrix(mu: float, theta2: float) -> np.ndarray:
    """Report arm ``M(theta)`` (2, 2) in units of m L²; depends on theta2 only.

    ``M11 = 5/3 + 2mu + (1 + 2mu) cos th2``, ``M12 = 1/3 + mu + (1/2 + mu) cos th2``,
    ``M22 = 1/3 + mu``.
    """
    mu = _mu(mu)
    c = math.cos(theta2)
    m12 = 1.0 / 3.0 + mu + (0.5 + mu) * c
    return np.array([[5.0 / 3.0 + 2.0 * mu + (1.0 + 2.0 * mu) * c, m12], [m12, 1.0 / 3.0 + mu]])


def report_bias_forces(mu: float, q, qd) -> np.ndarray:
    """Report arm Coriolis/centrifugal torques (g = 0, as in the report), units m L² s⁻².

    ``h1 = -(1/2 + mu) sin th2 (2 th1d th2d + th2d²)``, ``h2 = (1/2 + mu) sin th2 th1d²``.
    """
    mu = _mu(mu)
    s = (0.5 + mu) * math.sin(q[1])
    return np.array([-s * (2.0 * qd[0] * qd[1] + qd[1] ** 2), s * qd[0] ** 2])


def report_determinant(mu: float, theta2: float) -> float:
    """``Delta(mu) = det M = det A = 7/36 + 2 mu/3 + (mu + 1/2)² sin² th2`` (m² L⁴)."""
    mu = _mu(mu)
    return 7.0 / 36.0 + 2.0 * mu / 3.0 + (mu + 0.5) ** 2 * math.sin(theta2) ** 2


def report_absolute_matrix(mu: float, theta2: float) -> np.ndarray:
    """The report's ``A = [[I11, I12], [I21, I22]] = T^T D`` acting on (omega_1_dot, omega_2_dot)."""
    mu = _mu(mu)
    bc = (mu + 0.5) * math.cos(theta2)
    return np.array([[mu + 4.0 / 3.0 + bc, mu + 1.0 / 3.0 + bc], [bc, mu + 1.0 / 3.0]])


def report_adjugate(mu: float, theta2: float) -> np.ndarray:
    """``adj(A)`` as printed in the report: ``A^{-1} = adj(A) / Delta``."""
    mu = _mu(mu)
    bc = (mu + 0.5) * math.cos(theta2)
    return np.array([[mu + 1.0 / 3.0, -(mu + 1.0 / 3.0) - bc], [-bc, mu + 4.0 / 3.0 + bc]])


def report_delta_inverse(mu: float, q, qd, tau) -> np.ndarray:
    """The report's "delta-inverse" subsystem (g = 0), corrected (slip 3 of the module doc).

    .. math::
        \\Delta(\\mu)\\,\\dot\\omega = \\operatorname{adj}(A)\\left(\\frac{T}{m L^2}
        - (\\mu + \\tfrac12)\\sin\\theta_2 \\begin{bmatrix}\\omega_1^2 - \\omega_2^2\\\\
        \\omega_1^2\\end{bmatrix}\\right)

    Returns the absolute link accelerations ``(omega_1_dot, omega_2_dot)`` (rad/s²);
    the joint accelerations are ``(omega_1_dot, omega_2_dot - omega_1_dot)``.
    """
    mu = _mu(mu)
    w1, w2 = qd[0], qd[0] + qd[1]
    s = (mu + 0.5) * math.sin(q[1])
    rhs = np.asarray(tau, dtype=float) - s * np.array([w1 * w1 - w2 * w2, w1 * w1])
    return report_adjugate(mu, q[1]) @ rhs / report_determinant(mu, q[1])


prefer("two_link", 1, lambda n: n == 2)   # without numba: the closed form for n = 2


@DYNAMICS_BACKENDS.register("two_link")
class TwoLinkDynamics(DynamicsModel):
    """Closed-form dynamics of any two-link chain (formulas in the module docstring).

    Works on plain Python floats (no array temporaries), so one RK4 step costs a few
    microseconds; gives the same numbers as :class:`DynamicsModel` to rounding.

    Parameters
    ----------
    chain : SerialChain with n = 2.
    """

    backend = "two_link"

    def __init__(self, chain: SerialChain):
        if isinstance(chain, SerialChain) and chain.n != 2:
            raise ParameterError("chain.n", chain.n, "2 joints for the two-link closed form")
        super().__init__(chain)
        (m1, m2), (L1, L2) = chain.masses.tolist(), chain.lengths.tolist()
        (c1, c2), (I1, I2) = chain.com.tolist(), chain.inertias.tolist()
        M, g = chain.tip_mass, chain.gravity
        self.d11 = m1 * c1 * c1 + I1 + (m2 + M) * L1 * L1
        self.d22 = m2 * c2 * c2 + I2 + M * L2 * L2
        self.b = L1 * (m2 * c2 + M * L2)
        self.gamma1 = m1 * c1 + (m2 + M) * L1
        self.gamma2 = m2 * c2 + M * L2
        self.g = g

    def _f2(self, name, x):
        x = self._vec(name, x).tolist()  # Python floats: far cheaper than numpy scalars
        return x[0], x[1]

    def mass_matrix(self, q) -> np.ndarray:
        _, th2 = self._f2("q", q)
        bc = self.b * math.cos(th2)
        m12 = self.d22 + bc
        return np.array([[self.d11 + self.d22 + 2.0 * bc, m12], [m12, self.d22]])

    def determinant(self, q) -> float:
        """``det M = d11 d22 - b² cos² th2`` (kg² m⁴)."""
        _, th2 = self._f2("q", q)
        return self.d11 * self.d22 - (self.b * math.cos(th2)) ** 2

    def coriolis_forces(self, q, qd) -> np.ndarray:
        _, th2 = self._f2("q", q)
        v1, v2 = self._f2("qd", qd)
        s = self.b * math.sin(th2)
        return np.array([-s * (2.0 * v1 * v2 + v2 * v2), s * v1 * v1])

    def gravity_forces(self, q) -> np.ndarray:
        th1, th2 = self._f2("q", q)
        g2 = self.g * self.gamma2 * math.cos(th1 + th2)
        return np.array([self.g * self.gamma1 * math.cos(th1) + g2, g2])

    def bias_forces(self, q, qd) -> np.ndarray:
        return self.coriolis_forces(q, qd) + self.gravity_forces(q)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        a1, a2 = self._f2("qdd", qdd)
        M = self.mass_matrix(q)
        return M @ np.array([a1, a2]) + self.bias_forces(q, qd)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        th1, th2 = self._f2("q", q)
        v1, v2 = self._f2("qd", qd)
        t1, t2 = self._f2("tau", tau)
        w1 = v1
        p1, p2 = th1, th1 + th2
        a1, a2 = self._acc_abs(p1, p2, w1, w1 + v2, t1 - t2, t2)
        return np.array([a1, a2 - a1])

    def _acc_abs(self, p1, p2, w1, w2, Q1, Q2):
        """Absolute accelerations from ``D omega_dot = Q - C - G`` (Cramer's rule)."""
        d = p1 - p2
        bc = self.b * math.cos(d)
        bs = self.b * math.sin(d)
        r1 = Q1 - bs * w2 * w2 - self.g * self.gamma1 * math.cos(p1)
        r2 = Q2 + bs * w1 * w1 - self.g * self.gamma2 * math.cos(p2)
        det = self.d11 * self.d22 - bc * bc
        return (self.d22 * r1 - bc * r2) / det, (self.d11 * r2 - bc * r1) / det

    def kinetic_energy(self, q, qd) -> float:
        _, th2 = self._f2("q", q)
        v1, v2 = self._f2("qd", qd)
        w2 = v1 + v2
        return 0.5 * self.d11 * v1 * v1 + 0.5 * self.d22 * w2 * w2 + self.b * math.cos(th2) * v1 * w2

    def potential_energy(self, q) -> float:
        th1, th2 = self._f2("q", q)
        return self.g * (self.gamma1 * math.sin(th1) + self.gamma2 * math.sin(th1 + th2)) + self._v0

    def rk4_step(self, q, qd, tau, dt: float):
        q1, q2 = self._f2("q", q)
        v1, v2 = self._f2("qd", qd)
        t1, t2 = self._f2("tau", tau)
        return self._rk4_floats(q1, q2, v1, v2, t1, t2, float(dt))

    def _rk4(self, q, qd, tau, dt):
        """Fused RK4 on trusted arrays (used by the Plant)."""
        (q1, q2), (v1, v2), (t1, t2) = q.tolist(), qd.tolist(), tau.tolist()
        return self._rk4_floats(q1, q2, v1, v2, t1, t2, dt)

    def _rk4_floats(self, q1, q2, v1, v2, t1, t2, h):
        # RK4 in absolute coordinates (phi, omega): RK4 commutes with the linear map
        # phi = T q, so this is the same step as in joint coordinates, with no T^{-T}
        # per stage. Everything inline on floats: a call and a tuple per stage is all.
        d11, d22, b = self.d11, self.d22, self.b
        g1, g2 = self.g * self.gamma1, self.g * self.gamma2
        cos, sin = math.cos, math.sin
        Q1, Q2 = t1 - t2, t2
        p1, p2, w1, w2 = q1, q1 + q2, v1, v1 + v2
        hh = 0.5 * h

        def acc(p1, p2, w1, w2):
            d = p1 - p2
            bc = b * cos(d)
            bs = b * sin(d)
            r1 = Q1 - bs * w2 * w2 - g1 * cos(p1)
            r2 = Q2 + bs * w1 * w1 - g2 * cos(p2)
            det = d11 * d22 - bc * bc
            return (d22 * r1 - bc * r2) / det, (d11 * r2 - bc * r1) / det

        a11, a12 = acc(p1, p2, w1, w2)
        w21, w22 = w1 + hh * a11, w2 + hh * a12
        a21, a22 = acc(p1 + hh * w1, p2 + hh * w2, w21, w22)
        w31, w32 = w1 + hh * a21, w2 + hh * a22
        a31, a32 = acc(p1 + hh * w21, p2 + hh * w22, w31, w32)
        w41, w42 = w1 + h * a31, w2 + h * a32
        a41, a42 = acc(p1 + h * w31, p2 + h * w32, w41, w42)
        h6 = h / 6.0
        P1 = p1 + h6 * (w1 + 2.0 * (w21 + w31) + w41)
        P2 = p2 + h6 * (w2 + 2.0 * (w22 + w32) + w42)
        W1 = w1 + h6 * (a11 + 2.0 * (a21 + a31) + a41)
        W2 = w2 + h6 * (a12 + 2.0 * (a22 + a32) + a42)
        return np.array((P1, P2 - P1)), np.array((W1, W2 - W1))
