"""Rigid-body dynamics of a planar serial chain (any n), in closed vectorised form.

Equations of motion (relative joint angles ``q``, Euler–Lagrange)::

    M(q) qdd + h(q, qd) = tau,        h = c(q, qd) + g(q)

derived here in *absolute* link angles ``phi = T q`` (``T`` lower-triangular ones,
``phi_k = q_0 + ... + q_k``; absolute rates ``w = T qd``), where the kinetic energy of
the planar chain has the simple form ``K = 1/2 w^T D(phi) w``:

* ``S_k = sum_{j>k} m_j + M_tip`` (the mass carried beyond joint k+1),
* ``a_k = m_k c_k + L_k S_k`` (first mass moment about joint k; it is the report's
  Gamma_11 = m1 L1cg + (m2 + M) L1, Gamma_21 = m2 L2cg + M L2),
* ``beta_kl = L_min(k,l) a_max(k,l)`` for k != l, ``beta_kk = m_k c_k^2 + L_k^2 S_k``,
* ``D_kl = beta_kl cos(phi_k - phi_l) + delta_kl I_k``  (kg m^2),
* ``C_k = sum_l beta_kl sin(phi_k - phi_l) w_l^2``      (velocity-product torque, N m),
* ``G_k = g a_k cos(phi_k)``                            (gravity along -y, N m),
* ``V = g (sum_k a_k sin(phi_k) + m_total y_base)``     (potential energy, J).

Lagrange in absolute angles gives ``D phidd + C + G = T^{-T} tau`` (the generalised force
on link k is ``tau_k - tau_{k+1}``: joint k drives link k, joint k+1 reacts on it).
Substituting ``phi = T q`` and premultiplying by ``T^T``::

    M = T^T D T,    h = T^T (C + G),    qdd = T^{-1} phidd = diff(phidd).

``T^T x`` is a reverse cumulative sum and ``T^{-1} x`` a first difference, so every
product is O(n^2) and only the forward solve (Cholesky of the SPD matrix ``D``) is
O(n^3). The chain's point tip mass enters only through ``S_k``.

References
----------
* M. W. Spong, S. Hutchinson, M. Vidyasagar, *Robot Modeling and Control*, 2nd ed.,
  Wiley 2020, §6 (Euler–Lagrange equations; the planar elbow manipulator).
* R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008 (ABA, RNEA, CRBA: the
  algorithms of the Pinocchio backend).
* S. M. Asif, "Simulation of a two link planar anthropomorphic manipulator"
  (../shared/seeds/001): the n = 2 case, see :mod:`redlink.dynamics.two_link`.

Backends
--------
``"numpy"`` (:class:`DynamicsModel`) is the reference. ``"compiled"``
(:class:`~redlink.dynamics.compiled.CompiledDynamics`) runs Featherstone's ABA, RNEA and
CRBA specialised to the planar chain in numba-compiled code, with the whole RK4 step in
one compiled call; it is the fastest for every n measured (2 … 100) and is imported
lazily (numba). ``"pinocchio"`` (:class:`PinocchioDynamics`) builds the same chain as a
Pinocchio model (revolute-Z joints, link inertias, the tip mass as a body on the last
joint) and calls its C++ ABA/RNEA/CRBA; it is imported lazily too, so the core works
without Pinocchio installed. ``"two_link"`` (:class:`~redlink.dynamics.two_link.TwoLinkDynamics`)
is the closed form for n = 2 in plain Python floats. :func:`.backends.make_dynamics` with
``backend="auto"`` picks ``compiled`` when numba imports, else (the previous default)
``two_link`` for n = 2, ``pinocchio`` when importable, ``numpy`` (see
docs/performance.md, "Dynamics step", and bench/bench_dynamics.py).
"""

from __future__ import annotations

import weakref

import numpy as np
from scipy.linalg import get_lapack_funcs

from ..mechanisms.serial_chain import SerialChain
from ..validation import ParameterError, finite_array
from .backends import DYNAMICS_BACKENDS, prefer
from .integrators import rk4_step

__all__ = [
    "DynamicsModel", "PinocchioDynamics", "pinocchio_available", "build_pinocchio_model", "checked_vector",
    "mass_matrix", "bias_forces", "coriolis_forces", "gravity_forces", "forward_dynamics",
    "inverse_dynamics", "kinetic_energy", "potential_energy", "total_energy",
]

_posv = get_lapack_funcs("posv", (np.zeros((2, 2)),))


def checked_vector(name: str, x, n: int, unit: str = "") -> np.ndarray:
    """``x`` as a finite float array of shape (n,), else :class:`ParameterError` naming ``name``.

    The common case (already a finite (n,) array) costs about a microsecond; the slow
    path only builds the message.
    """
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (n,) or not np.isfinite(a).all():
        a = finite_array(name, x, size=n, unit=unit)
        if a.shape != (n,):  # e.g. a scalar for n = 1 (never a chain) or a nested list
            raise ParameterError(name, x, f"an array of {n} values")
    return a


def _rcumsum(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Reverse cumulative sum ``y_k = sum_{j>=k} x_j`` (this is ``T^T x``)."""
    if axis == 0:
        return x[::-1].cumsum(axis=0)[::-1]
    return x[:, ::-1].cumsum(axis=1)[:, ::-1]


def _diff0(x: np.ndarray) -> np.ndarray:
    """First difference with ``y_0 = x_0`` (this is ``T^{-1} x``)."""
    y = x.copy()
    y[1:] -= x[:-1]
    return y


@DYNAMICS_BACKENDS.register("numpy")
class DynamicsModel:
    """Reference planar-chain dynamics in numpy, with the chain's constants precomputed.

    Parameters
    ----------
    chain : SerialChain
        The arm (lengths, masses, com, inertias about the COM, tip mass, gravity along
        -y). Every link must have ``I_k > 0`` or ``m_k c_k > 0``. Then zero kinetic energy
        forces, link by link from the base, every link rate to be zero, so ``M(q)`` is
        positive definite at every ``q``.

    Notes
    -----
    Per-step methods take ``q``, ``qd`` (rad, rad/s) of shape (n,) and only check the
    shape; the :class:`~redlink.dynamics.plant.Plant` and the controllers check values.
    The object is immutable after construction; the numpy backend keeps no scratch
    state, so it may be shared.

    Examples
    --------
    >>> from redlink.mechanisms import make_mechanism
    >>> model = DynamicsModel(make_mechanism("two_link_report", mu=0.5))
    >>> [round(float(x), 6) for x in model.mass_matrix([0.0, 0.0]).ravel()]
    [4.666667, 1.833333, 1.833333, 0.833333]
    """

    backend = "numpy"

    def __init__(self, chain: SerialChain):
        if not isinstance(chain, SerialChain):
            raise ParameterError("chain", type(chain).__name__, "a redlink SerialChain")
        self.chain = chain
        n = self.n = chain.n
        L, m, c, inertia = chain.lengths, chain.masses, chain.com, chain.inertias
        singular = np.flatnonzero((inertia <= 0.0) & (m * c <= 0.0))
        if singular.size:
            k = int(singular[0])
            raise ParameterError(f"chain.inertias[{k}]", float(inertia[k]),
                                 "a link with inertia > 0 or mass·com > 0 (kg·m², kg·m); "
                                 "otherwise the mass matrix is singular")
        # S_k: mass beyond link k (links k+1..n-1 and the tip mass).
        beyond = np.concatenate((np.cumsum(m[::-1])[::-1][1:], [0.0])) + chain.tip_mass
        a = m * c + L * beyond
        upper = np.triu(np.outer(L, a), 1)          # beta_kl = L_k a_l for k < l
        beta_off = upper + upper.T
        beta = beta_off.copy()
        beta[np.diag_indices(n)] = m * c * c + L * L * beyond
        self.mass_beyond = beyond
        self.first_moment = a
        self.beta = beta
        self.beta_off = beta_off  # zero diagonal: C_k has no self term (sin 0 = 0)
        self.link_inertia = inertia.copy()
        # Rotor inertia J (armature) in absolute rates: 1/2 qd^T J qd with qd = T^{-1} w gives
        # T^{-T} J T^{-1}, tridiagonal: J_k + J_{k+1} on the diagonal, -J_{k+1} beside it.
        J = chain.armature
        self.armature_absolute = None
        if J.any():
            beside = np.diag(J[1:], 1)
            self.armature_absolute = np.diag(J + np.append(J[1:], 0.0)) - beside - beside.T
            self.armature_absolute.setflags(write=False)
        self.gravity_coeff = chain.gravity * a
        self.total_mass = float(m.sum() + chain.tip_mass)
        self._v0 = chain.gravity * self.total_mass * float(chain.base[1])
        self._diag = np.diag_indices(n)
        for arr in (self.mass_beyond, self.first_moment, self.beta, self.beta_off,
                    self.link_inertia, self.gravity_coeff):
            arr.setflags(write=False)

    # ------------------------------------------------------------- helpers
    def _vec(self, name: str, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ParameterError(name, x, f"an array of {self.n} values (got shape {x.shape})")
        return x

    def __repr__(self) -> str:
        return f"{type(self).__name__}(chain={self.chain.name!r}, n={self.n})"

    def absolute_mass_matrix(self, q) -> np.ndarray:
        """``D(phi)`` (n, n) (kg·m²): kinetic energy ``1/2 w^T D w`` in absolute rates."""
        phi = self._vec("q", q).cumsum()
        return self._D(np.cos(phi), np.sin(phi))

    def _D(self, c: np.ndarray, s: np.ndarray) -> np.ndarray:
        # cos(phi_k - phi_l) = c_k c_l + s_k s_l, as two outer products.
        D = self.beta * (c[:, None] * c + s[:, None] * s)
        D[self._diag] += self.link_inertia
        if self.armature_absolute is not None:
            D += self.armature_absolute
        return D

    def _C(self, c: np.ndarray, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        # C_k = sum_l beta_kl (s_k c_l - c_k s_l) w_l^2: two mat-vecs, no n x n sine matrix.
        w2 = w * w
        return s * (self.beta_off @ (c * w2)) - c * (self.beta_off @ (s * w2))

    # ----------------------------------------------------------- quantities
    def mass_matrix(self, q) -> np.ndarray:
        """Joint-space mass matrix ``M(q) = T^T D(phi) T``, shape (n, n) (kg·m²), SPD."""
        phi = self._vec("q", q).cumsum()
        M = _rcumsum(_rcumsum(self._D(np.cos(phi), np.sin(phi)), 0), 1)
        return 0.5 * (M + M.T)  # the two sums run in different orders: make it exactly symmetric

    def coriolis_forces(self, q, qd) -> np.ndarray:
        """Centrifugal/Coriolis torques ``c(q, qd) = T^T C``, shape (n,) (N·m)."""
        phi = self._vec("q", q).cumsum()
        w = self._vec("qd", qd).cumsum()
        return _rcumsum(self._C(np.cos(phi), np.sin(phi), w))

    def gravity_forces(self, q) -> np.ndarray:
        """Gravity torques ``g(q) = T^T G``, ``G_k = g a_k cos phi_k``, shape (n,) (N·m)."""
        phi = self._vec("q", q).cumsum()
        return _rcumsum(self.gravity_coeff * np.cos(phi))

    def bias_forces(self, q, qd) -> np.ndarray:
        """``h(q, qd) = c(q, qd) + g(q)`` so that ``M qdd + h = tau``, shape (n,) (N·m)."""
        phi = self._vec("q", q).cumsum()
        w = self._vec("qd", qd).cumsum()
        c, s = np.cos(phi), np.sin(phi)
        return _rcumsum(self._C(c, s, w) + self.gravity_coeff * c)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """Joint accelerations ``qdd = M^{-1} (tau - h)``, shape (n,) (rad/s²).

        Solved in absolute coordinates, ``D phidd = T^{-T} tau - C - G``, by Cholesky
        (LAPACK ``posv``), then ``qdd = T^{-1} phidd``.
        """
        tau = self._vec("tau", tau)
        phi = self._vec("q", q).cumsum()
        w = self._vec("qd", qd).cumsum()
        c, s = np.cos(phi), np.sin(phi)
        rhs = tau - self.gravity_coeff * c - self._C(c, s, w)
        rhs[:-1] -= tau[1:]                    # T^{-T} tau: tau_k - tau_{k+1}
        _, phidd, info = _posv(self._D(c, s), rhs, lower=False, overwrite_a=True, overwrite_b=True)
        if info != 0:
            raise np.linalg.LinAlgError(
                f"mass matrix not positive definite at q = {np.asarray(q).tolist()} "
                f"(LAPACK posv info = {info}); is the state finite?")
        return _diff0(phidd)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """Joint torques ``tau = M qdd + h = T^T (D T qdd + C + G)``, shape (n,) (N·m)."""
        phi = self._vec("q", q).cumsum()
        w = self._vec("qd", qd).cumsum()
        phidd = self._vec("qdd", qdd).cumsum()
        c, s = np.cos(phi), np.sin(phi)
        return _rcumsum(self._D(c, s) @ phidd + self._C(c, s, w) + self.gravity_coeff * c)

    def kinetic_energy(self, q, qd) -> float:
        """``K = 1/2 qd^T M qd = 1/2 w^T D w`` (J)."""
        phi = self._vec("q", q).cumsum()
        w = self._vec("qd", qd).cumsum()
        return 0.5 * float(w @ self._D(np.cos(phi), np.sin(phi)) @ w)

    def potential_energy(self, q) -> float:
        """``V = g (sum_k a_k sin phi_k + m_total y_base)`` (J), zero at y = 0."""
        phi = self._vec("q", q).cumsum()
        return float(self.gravity_coeff @ np.sin(phi)) + self._v0

    def total_energy(self, q, qd) -> float:
        """``K + V`` (J)."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    def rk4_step(self, q, qd, tau, dt: float):
        """One classic RK4 step of ``(q, qd)`` over ``dt`` (s) with ``tau`` held constant.

        Same result as :func:`redlink.dynamics.integrators.rk4_step` with
        ``accel = lambda q, qd: forward_dynamics(q, qd, tau)``; backends override it with
        a fused version. Returns ``(q_new, qd_new)``.
        """
        q, qd, tau = self._vec("q", q), self._vec("qd", qd), self._vec("tau", tau)
        return rk4_step(lambda x, v: self.forward_dynamics(x, v, tau), q, qd, dt)


# ---------------------------------------------------------------- Pinocchio
def pinocchio_available() -> bool:
    """True when ``import pinocchio`` works (the ``pin`` package)."""
    try:
        _import_pinocchio()
    except ImportError:
        return False
    return True


prefer("pinocchio", 2, lambda n: pinocchio_available())   # without numba, for n >= 3


def _import_pinocchio():
    try:
        import pinocchio  # noqa: PLC0415  (lazy: the core must import without it)
    except ImportError as exc:
        raise ImportError(f"dynamics backend 'pinocchio' needs Pinocchio (pip install pin): {exc}") from exc
    return pinocchio


def build_pinocchio_model(chain: SerialChain):
    """The chain as a Pinocchio model: planar revolute-Z joints, gravity ``[0, -g, 0]``.

    Joint 0 sits at ``(x_base, y_base, 0)``; joint i+1 at ``(L_i, 0, 0)`` in the frame of
    joint i. Link i's inertia is ``Inertia(m_i, [c_i, 0, 0], diag(I_i/2, I_i/2, I_i))``
    (a planar lamina; only I_zz = I_i acts in planar motion). The tip mass is a point
    body at ``(L_{n-1}, 0, 0)`` on the last joint, and an operational frame ``"tip"``
    marks the end effector. The rotor inertias go to ``model.armature``.
    """
    pin = _import_pinocchio()
    model = pin.Model()
    model.name = chain.name
    parent = 0
    placement = pin.SE3(np.eye(3), np.array([chain.base[0], chain.base[1], 0.0]))
    jid = 0
    for i in range(chain.n):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i}")
        izz = float(chain.inertias[i])
        model.appendBodyToJoint(jid, pin.Inertia(float(chain.masses[i]), np.array([chain.com[i], 0.0, 0.0]),
                                                 np.diag([izz / 2, izz / 2, izz])), pin.SE3.Identity())
        placement = pin.SE3(np.eye(3), np.array([chain.lengths[i], 0.0, 0.0]))
        parent = jid
    if chain.tip_mass > 0.0:
        model.appendBodyToJoint(jid, pin.Inertia(chain.tip_mass, np.zeros(3), np.zeros((3, 3))), placement)
    model.addFrame(pin.Frame("tip", jid, placement, pin.FrameType.OP_FRAME))
    model.gravity = pin.Motion(np.array([0.0, -chain.gravity, 0.0]), np.zeros(3))
    model.armature = np.array(chain.armature, dtype=float)
    return model


@DYNAMICS_BACKENDS.register("pinocchio")
class PinocchioDynamics(DynamicsModel):
    """The same dynamics computed by Pinocchio (ABA, RNEA, CRBA), built from the chain.

    Holds a Pinocchio ``Model`` (fixed) and its ``Data`` (scratch), so one instance must
    not be used from two threads at once. ``rk4_step`` is fused: the four ABA calls write
    into one (6, n) buffer ``[q, qd, a1, a2, a3, a4]`` and every RK4 stage input is one
    small matrix product (:meth:`_make_rk4`), which keeps the Python overhead per step at
    about 4 µs on top of the four ABA calls.

    Raises
    ------
    ImportError
        When Pinocchio is not installed (``pip install pin``).
    """

    backend = "pinocchio"

    def __init__(self, chain: SerialChain):
        super().__init__(chain)
        pin = _import_pinocchio()
        self._pin = pin
        self.pin_model = build_pinocchio_model(chain)
        self.pin_data = self.pin_model.createData()
        self._world = pin.Convention.WORLD  # measured slightly faster than LOCAL for ABA
        self._rk_dt = None
        self._rk_fn = None

    def mass_matrix(self, q) -> np.ndarray:
        M = self._pin.crba(self.pin_model, self.pin_data, self._vec("q", q))
        return np.triu(M) + np.triu(M, 1).T  # CRBA fills the upper triangle only

    def bias_forces(self, q, qd) -> np.ndarray:
        return self._pin.nonLinearEffects(self.pin_model, self.pin_data, self._vec("q", q), self._vec("qd", qd))

    def gravity_forces(self, q) -> np.ndarray:
        return self._pin.computeGeneralizedGravity(self.pin_model, self.pin_data, self._vec("q", q))

    def coriolis_forces(self, q, qd) -> np.ndarray:
        return self.bias_forces(q, qd) - self.gravity_forces(q)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        return self._pin.aba(self.pin_model, self.pin_data, self._vec("q", q), self._vec("qd", qd),
                             self._vec("tau", tau), self._world)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        return self._pin.rnea(self.pin_model, self.pin_data, self._vec("q", q), self._vec("qd", qd),
                              self._vec("qdd", qdd))

    def kinetic_energy(self, q, qd) -> float:
        return float(self._pin.computeKineticEnergy(self.pin_model, self.pin_data, self._vec("q", q),
                                                    self._vec("qd", qd)))

    def potential_energy(self, q) -> float:
        return float(self._pin.computePotentialEnergy(self.pin_model, self.pin_data, self._vec("q", q)))

    def _make_rk4(self, dt: float):
        """A fused RK4 step for a fixed ``dt``, everything bound as closure locals.

        RK4 stage inputs are rows of ``C @ Z`` with ``Z = [q; qd; a1; a2; a3; a4]`` (6, n)
        (see :func:`redlink.dynamics.integrators.rk4_step`)::

            q2 = q + h/2 qd,           qd2 = qd + h/2 a1
            q3 = q + h/2 qd + h²/4 a1, qd3 = qd + h/2 a2
            q4 = q + h qd + h²/2 a2,   qd4 = qd + h a3
            q+ = q + h qd + h²/6 (a1 + a2 + a3),  qd+ = qd + h/6 (a1 + 2 a2 + 2 a3 + a4)
        """
        h, hh = dt, 0.5 * dt
        c2 = np.array([[1, hh, 0, 0, 0, 0], [0, 1, hh, 0, 0, 0]], dtype=float)
        c3 = np.array([[1, hh, hh * hh, 0, 0, 0], [0, 1, 0, hh, 0, 0]], dtype=float)
        c4 = np.array([[1, h, 0, h * hh, 0, 0], [0, 1, 0, 0, h, 0]], dtype=float)
        cf = np.array([[1, h, h * h / 6, h * h / 6, h * h / 6, 0], [0, 1, h / 6, h / 3, h / 3, h / 6]], dtype=float)
        Z = np.zeros((6, self.n))
        Y = np.zeros((2, self.n))
        yq, yv = Y[0], Y[1]
        aba, model, data, conv, dot = self._pin.aba, self.pin_model, self.pin_data, self._world, np.dot

        def step(q, qd, tau):
            Z[0] = q
            Z[1] = qd
            Z[2] = aba(model, data, q, qd, tau, conv)
            dot(c2, Z, out=Y)
            Z[3] = aba(model, data, yq, yv, tau, conv)
            dot(c3, Z, out=Y)
            Z[4] = aba(model, data, yq, yv, tau, conv)
            dot(c4, Z, out=Y)
            Z[5] = aba(model, data, yq, yv, tau, conv)
            out = dot(cf, Z)
            return out[0], out[1]

        return step

    def rk4_step(self, q, qd, tau, dt: float):
        return self._rk4(self._vec("q", q), self._vec("qd", qd), self._vec("tau", tau), float(dt))

    def _rk4(self, q, qd, tau, dt):
        """Fused RK4 on trusted (n,) float arrays; returns fresh ``(q_new, qd_new)``."""
        if dt != self._rk_dt:
            self._rk_fn = self._make_rk4(dt)
            self._rk_dt = dt
        return self._rk_fn(q, qd, tau)


# ------------------------------------------------ module-level functions
_REFERENCE: "weakref.WeakKeyDictionary[SerialChain, DynamicsModel]" = weakref.WeakKeyDictionary()


def _reference(chain: SerialChain) -> DynamicsModel:
    if not isinstance(chain, SerialChain):
        raise ParameterError("chain", type(chain).__name__, "a redlink SerialChain")
    model = _REFERENCE.get(chain)
    if model is None:
        model = _REFERENCE[chain] = DynamicsModel(chain)
    return model


def mass_matrix(chain: SerialChain, q) -> np.ndarray:
    """``M(q)`` (n, n) (kg·m²) of ``chain`` (numpy reference; see :class:`DynamicsModel`)."""
    return _reference(chain).mass_matrix(q)


def bias_forces(chain: SerialChain, q, qd) -> np.ndarray:
    """``h(q, qd)`` (n,) (N·m): Coriolis/centrifugal plus gravity, ``M qdd + h = tau``."""
    return _reference(chain).bias_forces(q, qd)


def coriolis_forces(chain: SerialChain, q, qd) -> np.ndarray:
    """Coriolis/centrifugal part of ``h`` (n,) (N·m)."""
    return _reference(chain).coriolis_forces(q, qd)


def gravity_forces(chain: SerialChain, q) -> np.ndarray:
    """Gravity part of ``h`` (n,) (N·m), gravity ``chain.gravity`` along -y."""
    return _reference(chain).gravity_forces(q)


def forward_dynamics(chain: SerialChain, q, qd, tau) -> np.ndarray:
    """``qdd = M^{-1} (tau - h)`` (n,) (rad/s²)."""
    return _reference(chain).forward_dynamics(q, qd, tau)


def inverse_dynamics(chain: SerialChain, q, qd, qdd) -> np.ndarray:
    """``tau = M qdd + h`` (n,) (N·m)."""
    return _reference(chain).inverse_dynamics(q, qd, qdd)


def kinetic_energy(chain: SerialChain, q, qd) -> float:
    """``1/2 qd^T M(q) qd`` (J)."""
    return _reference(chain).kinetic_energy(q, qd)


def potential_energy(chain: SerialChain, q) -> float:
    """Gravitational potential energy (J), zero at y = 0."""
    return _reference(chain).potential_energy(q)


def total_energy(chain: SerialChain, q, qd) -> float:
    """Kinetic plus potential energy (J)."""
    return _reference(chain).total_energy(q, qd)
