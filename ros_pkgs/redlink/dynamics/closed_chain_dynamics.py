"""Dynamics of a two-leg closed chain in its actuated coordinates (lecture §5 mechanisms).

The mechanism (:class:`~redlink.mechanisms.closed_chain.ClosedChain`: four-bar, five-bar,
6-DOF closed chain) is cut open at the end-effector pin P into an *open tree* of two
planar serial legs, each from its own base:

* leg a: the k_a actuated links then the passive distal link ``la``,
* leg b: the k_b actuated links then the passive distal link ``lb``.

Coordinates
-----------
The full set of joint coordinates is, leg by leg, in the order of the chain's per-link
data (``[leg a actuated, la, leg b actuated, lb]``)::

    θ = (q_a, ρ_a, q_b, ρ_b)        (n + 2,)

with ``q = (q_a, q_b)`` the actuated *relative* angles (the chain's ``q``) and ``ρ`` the
passive joints as *relative* angles of each leg's serial chain. The chain's passive
variables γ are *absolute* (link angles from the x axis), so

    ρ_a = γ1 − Σ q_a,      ρ_b = γ2 − Σ q_b

(for a leg without actuated links, the four-bar's rocker, ρ = γ).

Loop closure and the velocity map
---------------------------------
The loop equations (lecture §5 (1)) are ``r(θ) = tip_a(θ_a) − tip_b(θ_b) = 0`` with
``tip`` the end of each leg; their Jacobian is ``A = ∂r/∂θ = [J_a, −J_b]`` (2, n + 2)
with J_a, J_b the legs' tip Jacobians w.r.t. their relative angles. Split into the
actuated and passive columns, ``A = [A_q, A_ρ]``; the passive block is the lecture's
matrix ``A_ρ = [l_a e⊥(γ1), −l_b e⊥(γ2)] = U`` (``det U = l_a l_b sin(γ1 − γ2)``). Away
from a singular configuration (det U ≠ 0)

    A θ̇ = 0      ⇒   ρ̇ = R q̇,   R = −U⁻¹ A_q,        θ̇ = S q̇,   S = [I; R] (rows per leg)
    A θ̈ + Ȧθ̇ = 0 ⇒   θ̈ = S q̈ + Ṡq̇,  Ṡq̇ = [0; −U⁻¹ Ȧθ̇]

where ``Ȧθ̇ = a_a − a_b`` is the difference of the legs' tip *drift* accelerations (tip
acceleration at zero joint accelerations), in closed form for a planar chain:
``a = −Σ_i L_i ω_i² e(φ_i)`` with φ, ω the absolute link angles and rates.

Reduced dynamics
----------------
With the open tree's dynamics ``M_tree(θ) θ̈ + h_tree(θ, θ̇) = τ_tree`` (block diagonal,
one block per leg, from :func:`~redlink.dynamics.backends.make_dynamics` on each
leg as a :class:`~redlink.mechanisms.serial_chain.SerialChain`; the rocker, a leg of a
single link, in closed form) and the actuator torques acting on the actuated
coordinates only (``τ_tree = [τ_a, 0, τ_b, 0] + Aᵀλ``, the loop force λ doing no work
along S: ``A S = 0``), the principle of virtual work (Kane; projection by Sᵀ) gives

    M(q) q̈ + h(q, q̇) = τ,
    M = Sᵀ M_tree S,     h = Sᵀ (M_tree Ṡq̇ + h_tree) = Sᵀ ID_tree(θ, θ̇, Ṡq̇)

(ID_tree the legs' inverse dynamics). M is symmetric positive definite wherever the
loop closes non-singularly (S has full column rank). The state *is* the actuated
coordinates, so the loop closure holds exactly at every step: the passive angles are
recomputed by :meth:`ClosedChain.assemble` from q, never integrated.

Kinetic and potential energy are the legs' sums at (θ, θ̇ = S q̇); gravity acts along
−y when the chain has ``gravity > 0``.

References
----------
* T. R. Kane, D. A. Levinson, *Dynamics: Theory and Applications*, 1985 (partial
  velocities; the projection ``Sᵀ``).
* R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008, §8 (closed loops:
  ``θ̇ = G ẏ``, ``Gᵀ H G ÿ = Gᵀ(τ − C − H ġ ẏ)``).
* Lecture (../shared/seeds/000) §5: loop equations, U, transmission index.
"""

from __future__ import annotations

import math

import numpy as np

from ..mechanisms.closed_chain import ClosedChain, ClosureError
from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_float
from .integrators import rk4_step
from .backends import MECHANISM_DYNAMICS, make_dynamics as _make_serial_dynamics

__all__ = ["ClosedChainDynamics", "DEFAULT_SINGULAR_TAU"]

#: Transmission index below which :meth:`ClosedChainDynamics.state_problem` reports the
#: configuration as singular (the plant stops there instead of integrating through it).
#: Near a singularity the actuated-coordinate dynamics are stiff (M grows like 1/τ²): for
#: the 6-DOF chain coasting into one at dt = 1 ms, RK4's relative energy error was 3e-7 at
#: τ = 0.1, 1e-4 at τ = 0.03 and 1e-2 at τ = 0.01, after which the integration fails.
DEFAULT_SINGULAR_TAU = 1e-2


class _Rocker:
    """Dynamics of a one-link leg pivoting at its base (the four-bar's rocker).

    ``M = I + m c²``, ``h = g m c cos θ`` (gravity along −y), ``K = ½ M θ̇²``,
    ``V = g m (y_base + c sin θ)``.
    """

    backend = "closed_form"

    def __init__(self, mass: float, com: float, inertia: float, gravity: float, base_y: float):
        if inertia <= 0.0 and mass * com <= 0.0:
            raise ParameterError("chain.inertias", inertia, "a rocker with inertia > 0 or mass·com > 0 "
                                 "(kg·m², kg·m); otherwise the mass matrix is singular")
        self.m_rot = inertia + mass * com * com
        self.g_coeff = gravity * mass * com
        self.v0 = gravity * mass * base_y

    def mass_matrix(self, q):
        return np.array([[self.m_rot]])

    def bias_forces(self, q, qd):
        return np.array([self.g_coeff * math.cos(q[0])])

    def inverse_dynamics(self, q, qd, qdd):
        return np.array([self.m_rot * qdd[0] + self.g_coeff * math.cos(q[0])])

    def kinetic_energy(self, q, qd):
        return 0.5 * self.m_rot * float(qd[0]) ** 2

    def potential_energy(self, q):
        return self.g_coeff * math.sin(q[0]) + self.v0


class ClosedChainDynamics:
    """Equations of motion of a :class:`ClosedChain` in its actuated coordinates q.

    ``M(q) q̈ + h(q, q̇) = τ`` with ``M = Sᵀ M_tree S``, ``h = Sᵀ(M_tree Ṡq̇ + h_tree)``
    (module docstring). Same per-step interface as
    :class:`~redlink.dynamics.serial_dynamics.DynamicsModel` (``mass_matrix``,
    ``bias_forces``, ``gravity_forces``, ``coriolis_forces``, ``forward_dynamics``,
    ``inverse_dynamics``, ``kinetic_energy``, ``potential_energy``, ``total_energy``,
    ``rk4_step``), so :class:`~redlink.dynamics.plant.Plant` and a computed-torque
    controller use it unchanged.

    Parameters
    ----------
    chain : ClosedChain
        Link masses, centres of mass and inertias per link in the order ``[leg a
        actuated, la, leg b actuated, lb]``; gravity along −y.
    backend : str
        Backend of each leg's open-chain dynamics (``"auto"``, ``"numpy"``,
        ``"pinocchio"``, ``"two_link"``; :func:`~redlink.dynamics.make_dynamics`). A leg
        of one link (the four-bar's rocker) is always the closed form.
    singular_tau : float
        Transmission index τ in [0, 1) below which :meth:`state_problem` reports a
        (near-)singular configuration; the plant then stops with that reason.

    Raises
    ------
    ClosureError (a ParameterError)
        From any per-step method when the legs cannot close at q or det U = 0: the
        dynamics are not defined there.

    Examples
    --------
    >>> from redlink.mechanisms import make_mechanism
    >>> model = ClosedChainDynamics(make_mechanism("five_bar"))
    >>> M = model.mass_matrix([2.0, 1.0])
    >>> M.shape, bool(np.allclose(M, M.T)), bool(np.all(np.linalg.eigvalsh(M) > 0))
    ((2, 2), True, True)
    """

    backend = "closed_chain"

    def __init__(self, chain: ClosedChain, backend: str = "auto", singular_tau: float = DEFAULT_SINGULAR_TAU):
        if not isinstance(chain, ClosedChain):
            raise ParameterError("chain", type(chain).__name__, "a redlink ClosedChain")
        self.chain = chain
        self.n = chain.n
        self.k_a, self.k_b = chain.k_a, chain.k_b
        self.singular_tau = finite_float("singular_tau", singular_tau, low=0.0, high=1.0)
        ka, kb = chain.k_a, chain.k_b
        self.legs = []
        # (start, stop) of each leg's links in the per-link arrays / in θ
        self._spans = ((0, ka + 1), (ka + 1, ka + kb + 2))
        for name, base, L, ld, (i0, i1) in (("a", chain.base_a, chain.lengths_a, chain.la, self._spans[0]),
                                             ("b", chain.base_b, chain.lengths_b, chain.lb, self._spans[1])):
            lengths = np.concatenate((L, [ld]))
            m, c, inertia = chain.masses[i0:i1], chain.com[i0:i1], chain.inertias[i0:i1]
            if lengths.shape[0] == 1:
                model = _Rocker(float(m[0]), float(c[0]), float(inertia[0]), chain.gravity, float(base[1]))
            else:
                leg = SerialChain(lengths=lengths, masses=m, com=c, inertias=inertia, base=base,
                                  gravity=chain.gravity, name=f"{chain.name}.leg_{name}")
                try:
                    model = _make_serial_dynamics(leg, backend)
                except ParameterError as err:
                    if err.name.startswith("chain."):
                        off = i0 + int(err.name.rsplit("[", 1)[1].rstrip("]")) if "[" in err.name else i0
                        raise ParameterError(f"chain.inertias[{off}]", err.value, err.allowed) from None
                    raise
            self.legs.append((model, np.asarray(lengths, dtype=float), np.asarray(base, dtype=float)))
        self.leg_backends = tuple(getattr(m, "backend", "?") for m, _, _ in self.legs)
        self._lengths = tuple(L.tolist() for _, L, _ in self.legs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(chain={self.chain.name!r}, n={self.n}, legs={self.leg_backends})"

    # ------------------------------------------------------------ kinematics
    def _vec(self, name: str, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ParameterError(name, x, f"an array of {self.n} values (got shape {x.shape}): leg a's "
                                 f"{self.k_a} then leg b's {self.k_b} actuated joints")
        return x

    def full_coordinates(self, q) -> np.ndarray:
        """θ = (q_a, ρ_a, q_b, ρ_b) (n + 2,) (rad): the open tree's relative joint angles.

        ``ρ_a = γ1 − Σ q_a``, ``ρ_b = γ2 − Σ q_b`` with γ from :meth:`ClosedChain.assemble`.
        Raises :class:`ClosureError` when the legs cannot close.
        """
        q = self._vec("q", q)
        c = self.chain.assemble(q)
        if not c.ok:
            raise ClosureError(q, c.reason)
        ka = self.k_a
        qa, qb = q[:ka], q[ka:]
        return np.concatenate((qa, [c.gammas[0] - qa.sum()], qb, [c.gammas[1] - qb.sum()]))

    @staticmethod
    def _leg_kinematics(L, theta):
        """Tip Jacobian columns of a planar leg, in plain floats (legs have a few links).

        ``J[:, j] = Σ_{i>=j} L_i e⊥(φ_i)`` with ``φ = cumsum θ`` (e⊥(t) = (−sin t, cos t)).
        Returns ``(jx, jy, lc, ls)``: the Jacobian's rows and ``L_i cos φ_i``, ``L_i sin φ_i``.
        """
        phi = 0.0
        lc, ls = [], []
        for Li, th in zip(L, theta):
            phi += th
            lc.append(Li * math.cos(phi))
            ls.append(Li * math.sin(phi))
        k = len(lc)
        jx, jy = [0.0] * k, [0.0] * k
        sx = sy = 0.0
        for i in range(k - 1, -1, -1):
            sx -= ls[i]
            sy += lc[i]
            jx[i], jy[i] = sx, sy
        return jx, jy, lc, ls

    @staticmethod
    def _leg_drift(lc, ls, omega):
        """Tip drift acceleration ``−Σ_i L_i ω_i² e(φ_i)`` (ω = cumsum θ̇) as (ax, ay)."""
        w = ax = ay = 0.0
        for c, s, om in zip(lc, ls, omega):
            w += om
            w2 = w * w
            ax -= c * w2
            ay -= s * w2
        return ax, ay

    def _reduce(self, q, qd=None):
        """θ, S (n+2, n), and (when qd is given) θ̇ = S q̇ and Ṡq̇ (n+2,)."""
        theta = self.full_coordinates(q)
        n, ka = self.n, self.k_a
        (a0, a1), (b0, b1) = self._spans
        th = theta.tolist()
        jxa, jya, lca, lsa = self._leg_kinematics(self._lengths[0], th[a0:a1])
        jxb, jyb, lcb, lsb = self._leg_kinematics(self._lengths[1], th[b0:b1])
        # A = [J_a, −J_b]: actuated columns A_q (2, n); passive block U = [J_a[:, -1], −J_b[:, -1]]
        u00, u10, u01, u11 = jxa[-1], jya[-1], -jxb[-1], -jyb[-1]
        det = u00 * u11 - u01 * u10
        chain = self.chain
        if det == 0.0 or abs(det) <= 1e-14 * chain.la * chain.lb:
            raise ClosureError(q, f"singular configuration: det U = {det:.3g} m², the distal links are "
                               "aligned and the passive rates are not determined",
                               "a non-singular configuration")
        i00, i01, i10, i11 = u11 / det, -u01 / det, -u10 / det, u00 / det      # U⁻¹
        ax = jxa[:-1] + [-v for v in jxb[:-1]]
        ay = jya[:-1] + [-v for v in jyb[:-1]]
        S = np.zeros((n + 2, n))
        S[a0:a1 - 1, :ka] = np.eye(ka)
        S[b0:b1 - 1, ka:] = np.eye(n - ka)
        S[a1 - 1] = [-(i00 * x + i01 * y) for x, y in zip(ax, ay)]          # R = −U⁻¹ A_q = dρ/dq
        S[b1 - 1] = [-(i10 * x + i11 * y) for x, y in zip(ax, ay)]
        if qd is None:
            return theta, S, None, None
        qd = self._vec("qd", qd)
        thd = S @ qd
        w = thd.tolist()
        dax, day = self._leg_drift(lca, lsa, w[a0:a1])
        dbx, dby = self._leg_drift(lcb, lsb, w[b0:b1])
        cx, cy = dax - dbx, day - dby                                         # Ȧθ̇
        sdqd = np.zeros(n + 2)
        sdqd[a1 - 1] = -(i00 * cx + i01 * cy)                                 # −U⁻¹ Ȧθ̇
        sdqd[b1 - 1] = -(i10 * cx + i11 * cy)
        return theta, S, thd, sdqd

    def velocity_map(self, q) -> np.ndarray:
        """S(q) (n + 2, n): ``θ̇ = S q̇`` (rows in the order of θ; module docstring)."""
        return self._reduce(q)[1]

    def full_state(self, q, qd):
        """``(θ, θ̇, Ṡq̇)`` of the open tree at the actuated state (rad, rad/s, rad/s²)."""
        theta, _, thd, sdqd = self._reduce(q, qd)
        return theta, thd, sdqd

    def loop_residual(self, q) -> np.ndarray:
        """Loop-closure residual (2,) (m) at the assembled configuration (zero to rounding)."""
        q = self._vec("q", q)
        return self.chain.loop_residual(q, self.chain.passive_angles(q))

    def state_problem(self, q, qd=None) -> str:
        """Empty when the loop closes at q with transmission index >= ``singular_tau``,
        else the reason in words (the plant stops with it)."""
        c = self.chain.assemble(np.asarray(q, dtype=float))
        if not c.ok:
            return f"the mechanism left the assemblable region: {c.reason}"
        tau = self.chain.la * self.chain.lb * abs(math.sin(c.gammas[0] - c.gammas[1])) / self.chain.tau_normaliser
        if tau < self.singular_tau:
            return (f"the mechanism reached a singular configuration: transmission index τ = {tau:.3g} "
                    f"< {self.singular_tau:g} (distal links aligned, det U → 0)")
        return ""

    # ------------------------------------------------------------ dynamics
    def _tree(self, theta, thd, thdd):
        """ID_tree(θ, θ̇, θ̈) (n + 2,) (N·m), leg by leg."""
        out = np.empty(self.n + 2)
        for (model, _, _), (i0, i1) in zip(self.legs, self._spans):
            out[i0:i1] = model.inverse_dynamics(theta[i0:i1], thd[i0:i1], thdd[i0:i1])
        return out

    def tree_mass_matrix(self, theta) -> np.ndarray:
        """M_tree(θ) (n + 2, n + 2) (kg·m²), block diagonal (one block per leg)."""
        theta = np.asarray(theta, dtype=float)
        M = np.zeros((self.n + 2, self.n + 2))
        for (model, _, _), (i0, i1) in zip(self.legs, self._spans):
            M[i0:i1, i0:i1] = model.mass_matrix(theta[i0:i1])
        return M

    def tree_bias_forces(self, theta, thd) -> np.ndarray:
        """h_tree(θ, θ̇) (n + 2,) (N·m) of the open tree."""
        theta, thd = np.asarray(theta, dtype=float), np.asarray(thd, dtype=float)
        out = np.empty(self.n + 2)
        for (model, _, _), (i0, i1) in zip(self.legs, self._spans):
            out[i0:i1] = model.bias_forces(theta[i0:i1], thd[i0:i1])
        return out

    def _mass(self, theta, S):
        M = np.zeros((self.n, self.n))
        for (model, _, _), (i0, i1) in zip(self.legs, self._spans):
            Si = S[i0:i1]
            M += Si.T @ model.mass_matrix(theta[i0:i1]) @ Si
        return 0.5 * (M + M.T)

    def mass_matrix(self, q) -> np.ndarray:
        """``M(q) = Sᵀ M_tree S`` (n, n) (kg·m²), symmetric positive definite."""
        theta, S, _, _ = self._reduce(q)
        return self._mass(theta, S)

    def bias_forces(self, q, qd) -> np.ndarray:
        """``h(q, q̇) = Sᵀ (M_tree Ṡq̇ + h_tree)`` (n,) (N·m): ``M q̈ + h = τ``."""
        theta, S, thd, sdqd = self._reduce(q, qd)
        return S.T @ self._tree(theta, thd, sdqd)

    def gravity_forces(self, q) -> np.ndarray:
        """Gravity part of h (n,) (N·m): ``Sᵀ g_tree(θ)``."""
        theta, S, _, _ = self._reduce(q)
        z = np.zeros(self.n + 2)
        return S.T @ self._tree(theta, z, z)

    def coriolis_forces(self, q, qd) -> np.ndarray:
        """Velocity-product part of h (n,) (N·m)."""
        return self.bias_forces(q, qd) - self.gravity_forces(q)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """``q̈ = M⁻¹ (τ − h)`` (n,) (rad/s²); raises :class:`ClosureError` where undefined."""
        tau = self._vec("tau", tau)
        theta, S, thd, sdqd = self._reduce(q, qd)
        h = S.T @ self._tree(theta, thd, sdqd)
        M = self._mass(theta, S)
        return np.linalg.solve(M, tau - h)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """``τ = M q̈ + h = Sᵀ ID_tree(θ, θ̇, S q̈ + Ṡq̇)`` (n,) (N·m), one tree RNEA."""
        qdd = self._vec("qdd", qdd)
        theta, S, thd, sdqd = self._reduce(q, qd)
        return S.T @ self._tree(theta, thd, S @ qdd + sdqd)

    def constraint_force(self, q, qd, tau) -> np.ndarray:
        """Force λ (2,) (N) that the pin at P exerts on leg a's tip (−λ on leg b's).

        The open tree's equations ``M_tree θ̈ + h_tree = E τ + Aᵀ λ`` (E puts τ on the
        actuated rows, Aᵀλ is the loop force as generalised forces) at the accelerations of
        :meth:`forward_dynamics`; the passive joints carry no torque, so their rows give
        ``Uᵀ λ = ID_tree(θ, θ̇, θ̈)_ρ``.
        """
        qdd = self.forward_dynamics(q, qd, tau)
        theta, S, thd, sdqd = self._reduce(q, qd)
        f = self._tree(theta, thd, S @ qdd + sdqd)
        (a0, a1), (b0, b1) = self._spans
        jxa, jya, _, _ = self._leg_kinematics(self._lengths[0], theta[a0:a1].tolist())
        jxb, jyb, _, _ = self._leg_kinematics(self._lengths[1], theta[b0:b1].tolist())
        U = np.array([[jxa[-1], -jxb[-1]], [jya[-1], -jyb[-1]]])
        return np.linalg.solve(U.T, f[[a1 - 1, b1 - 1]])

    def kinetic_energy(self, q, qd) -> float:
        """``K = ½ θ̇ᵀ M_tree θ̇`` with ``θ̇ = S q̇`` (J); equals ``½ q̇ᵀ M q̇``."""
        theta, S, _, _ = self._reduce(q)
        thd = S @ self._vec("qd", qd)
        return float(sum(model.kinetic_energy(theta[i0:i1], thd[i0:i1])
                         for (model, _, _), (i0, i1) in zip(self.legs, self._spans)))

    def potential_energy(self, q) -> float:
        """Gravitational potential energy of both legs (J), zero at y = 0."""
        theta = self.full_coordinates(q)
        return float(sum(model.potential_energy(theta[i0:i1])
                         for (model, _, _), (i0, i1) in zip(self.legs, self._spans)))

    def total_energy(self, q, qd) -> float:
        """``K + V`` (J)."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    def rk4_step(self, q, qd, tau, dt: float):
        """One RK4 step of the actuated state with ``tau`` held; returns ``(q_new, qd_new)``."""
        q, qd, tau = self._vec("q", q), self._vec("qd", qd), self._vec("tau", tau)
        return rk4_step(lambda x, v: self.forward_dynamics(x, v, tau), q, qd, dt)


MECHANISM_DYNAMICS[ClosedChain] = ClosedChainDynamics
