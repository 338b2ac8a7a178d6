"""Compiled (numba) planar-chain dynamics: O(n) ABA and a fused RK4 step in one call.

:class:`CompiledDynamics` (backend ``"compiled"``) computes the same dynamics as the numpy
reference :class:`~redlink.dynamics.serial_dynamics.DynamicsModel` with Featherstone's
recursive algorithms specialised to a planar chain of revolute joints (3-vector spatial
quantities, scalar joint inertias; the equations are in :mod:`redlink.dynamics._planar_aba`):

* ``forward_dynamics``: the articulated-body algorithm (ABA), O(n);
* ``inverse_dynamics``, ``bias_forces``, ``gravity_forces``, ``coriolis_forces``: the
  recursive Newton–Euler algorithm (RNEA), O(n);
* ``mass_matrix``: the composite-rigid-body algorithm (CRBA), O(n²);
* ``rk4_step`` / ``_rk4``: a whole classic RK4 step (four ABA calls and the stage
  updates) inside one compiled function, so a simulation step is one Python → machine
  code call (about a microsecond of call overhead).

Energies use the numpy reference (not per-step quantities). Link ``i``'s inertia about
its joint is ``J_i = I_i + m_i c_i²``, first moment ``m_i c_i``; the tip point mass ``M``
at ``(L_{n-1}, 0)`` of the last link adds ``M L_{n-1}²``, ``M L_{n-1}`` and ``M``, exactly
the chain the reference and the Pinocchio backend describe (lengths m, masses kg,
inertias kg·m², gravity m/s² along -y; angles rad, torques N·m).

numba is imported lazily, on the first compiled model (or :func:`compiled_available`), so
``import redlink`` stays cheap and works without numba; then ``backend="auto"`` falls
back to the previous choice (see :func:`redlink.dynamics.backends.resolve_backend`).
The kernels are compiled with ``cache=True``: the first import on a machine compiles them
(seconds), later ones load machine code from ``__pycache__``.

References
----------
* R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008 (ABA §7.3 / Table 7.1,
  RNEA §5.3, CRBA §6.2, planar vectors §2.16).
"""

from __future__ import annotations

import numpy as np

from ..mechanisms.serial_chain import SerialChain
from .backends import DYNAMICS_BACKENDS, prefer
from .serial_dynamics import DynamicsModel

__all__ = ["CompiledDynamics", "compiled_available", "chain_parameters"]

_KERNELS = None
_IMPORT_ERROR: ImportError | None = None


def _import_kernels():
    from . import _planar_aba  # noqa: PLC0415  (lazy: numba import + cached machine code)
    return _planar_aba


def _kernels():
    """The compiled kernel module, imported once; ImportError (with the reason) without numba."""
    global _KERNELS, _IMPORT_ERROR
    if _KERNELS is None:
        if _IMPORT_ERROR is not None:
            raise _IMPORT_ERROR
        try:
            _KERNELS = _import_kernels()
        except ImportError as exc:
            _IMPORT_ERROR = ImportError(f"dynamics backend 'compiled' needs numba (pip install numba): {exc}")
            raise _IMPORT_ERROR from exc
    return _KERNELS


def compiled_available() -> bool:
    """True when the numba kernels import (numba installed and working)."""
    try:
        _kernels()
    except ImportError:
        return False
    return True


def chain_parameters(chain: SerialChain) -> np.ndarray:
    """Per-link constants ``P[i] = (L_i, m_i, h_i, J_i, J_a,i)`` (m, kg, kg·m, kg·m², kg·m²),
    read only.

    ``h_i = m_i c_i`` and ``J_i = I_i + m_i c_i²`` (first and second moments about joint
    i); the last link carries the tip mass ``M``: ``m += M``, ``h += M L``, ``J += M L²``;
    ``J_a,i`` is joint i's rotor inertia (``chain.armature``).
    """
    L, m, c, inertia = chain.lengths, chain.masses, chain.com, chain.inertias
    P = np.empty((chain.n, 5))
    P[:, 4] = chain.armature
    P[:, 0] = L
    P[:, 1] = m
    P[:, 2] = m * c
    P[:, 3] = inertia + m * c * c
    M, Ln = float(chain.tip_mass), float(L[-1])
    P[-1, 1] += M
    P[-1, 2] += M * Ln
    P[-1, 3] += M * Ln * Ln
    P.setflags(write=False)
    return P


prefer("compiled", 0, lambda n: compiled_available())   # the default wherever numba imports


@DYNAMICS_BACKENDS.register("compiled")
class CompiledDynamics(DynamicsModel):
    """The planar-chain dynamics by compiled recursive algorithms (numba; module docstring).

    Gives the numpy reference's numbers to rounding (tests: 1e-9 relative against the
    reference and against Pinocchio for n up to 100). Keeps no scratch state between
    calls, so one instance may be shared, like the numpy backend.

    Raises
    ------
    ImportError
        When numba is not installed or does not import.
    """

    backend = "compiled"

    def __init__(self, chain: SerialChain):
        super().__init__(chain)
        k = _kernels()
        self._params = chain_parameters(chain)
        self._g = float(chain.gravity)
        self._k_aba, self._k_rk4, self._k_rnea, self._k_crba = k.aba, k.rk4, k.rnea, k.crba
        self._zeros = np.zeros(self.n)
        self._zeros.setflags(write=False)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """``qdd`` (n,) (rad/s²) by the ABA. Non-finite input gives non-finite output (no
        LinAlgError as in the reference: the recursion has no factorisation to fail)."""
        return self._k_aba(self._vec("q", q), self._vec("qd", qd), self._vec("tau", tau), self._params, self._g)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        return self._k_rnea(self._vec("q", q), self._vec("qd", qd), self._vec("qdd", qdd), self._params, self._g)

    def bias_forces(self, q, qd) -> np.ndarray:
        return self._k_rnea(self._vec("q", q), self._vec("qd", qd), self._zeros, self._params, self._g)

    def gravity_forces(self, q) -> np.ndarray:
        return self._k_rnea(self._vec("q", q), self._zeros, self._zeros, self._params, self._g)

    def coriolis_forces(self, q, qd) -> np.ndarray:
        return self._k_rnea(self._vec("q", q), self._vec("qd", qd), self._zeros, self._params, 0.0)

    def mass_matrix(self, q) -> np.ndarray:
        return self._k_crba(self._vec("q", q), self._params)

    def rk4_step(self, q, qd, tau, dt: float):
        """One RK4 step, all in compiled code; equal to
        :func:`redlink.dynamics.integrators.rk4_step` around :meth:`forward_dynamics`."""
        return self._k_rk4(self._vec("q", q), self._vec("qd", qd), self._vec("tau", tau), float(dt),
                           self._params, self._g)

    def _rk4(self, q, qd, tau, dt):
        """Fused RK4 on trusted (n,) float arrays (the Plant's path); fresh ``(q_new, qd_new)``."""
        return self._k_rk4(q, qd, tau, dt, self._params, self._g)
