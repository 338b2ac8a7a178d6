"""The dynamics backends: one registry, one :func:`make_dynamics`.

A backend is a class taking ``chain=`` (a :class:`~redlink.mechanisms.SerialChain`) that
registers itself here with ``@DYNAMICS_BACKENDS.register(name)`` beside its own code:
``numpy`` (the reference) and ``pinocchio`` in :mod:`.serial_dynamics`, ``compiled`` in
:mod:`.compiled`, ``two_link`` in :mod:`.two_link`. ``backend="auto"`` takes the first
entry of :data:`AUTO_ORDER` that applies (the backends add themselves with
:func:`prefer`); ``numpy`` when none does. Other mechanism kinds register the model that
carries them in :data:`MECHANISM_DYNAMICS` (a closed chain: :class:`.ClosedChainDynamics`,
whose legs come from this same factory). Measurements behind the order: docs/performance.md,
"Dynamics step".
"""

from __future__ import annotations

from typing import Callable

from ..mechanisms.serial_chain import SerialChain
from ..registry import Registry
from ..validation import ParameterError, UnknownNameError

__all__ = ["DYNAMICS_BACKENDS", "MECHANISM_DYNAMICS", "AUTO_ORDER", "prefer", "resolve_backend", "make_dynamics"]

DYNAMICS_BACKENDS: Registry = Registry("dynamics.backend")

#: (rank, name, applies(n) -> bool): ``backend="auto"``, lowest rank first.
AUTO_ORDER: list[tuple[int, str, Callable[[int], bool]]] = []

#: mechanism class -> factory(chain, backend) for mechanisms other than a serial chain.
MECHANISM_DYNAMICS: dict[type, Callable] = {}


def prefer(name: str, rank: int, applies: Callable[[int], bool]) -> None:
    """Let ``backend="auto"`` choose ``name`` at ``n`` joints where ``applies(n)``, before
    every backend of a higher ``rank``."""
    AUTO_ORDER.append((rank, name, applies))
    AUTO_ORDER.sort(key=lambda e: e[0])


def resolve_backend(backend: str, n: int) -> str:
    """The backend name ``backend="auto"`` stands for at ``n`` joints (other names unchanged):
    ``compiled`` when numba imports; else ``two_link`` for n = 2, ``pinocchio`` when it is
    installed, ``numpy``."""
    if backend != "auto":
        return backend
    for _, name, applies in AUTO_ORDER:
        if applies(n):
            return name
    return "numpy"


def make_dynamics(chain, backend: str = "auto"):
    """The dynamics of ``chain`` with a registered backend.

    Parameters
    ----------
    chain : SerialChain, or a mechanism registered in :data:`MECHANISM_DYNAMICS` (ClosedChain).
    backend : {"auto", "compiled", "numpy", "pinocchio", "two_link"}
        ``"auto"``: see :func:`resolve_backend`. An unknown name raises
        :class:`~redlink.validation.UnknownNameError` listing the known ones.

    >>> from redlink.mechanisms import make_mechanism
    >>> make_dynamics(make_mechanism("closed_6dof")).n
    6
    """
    if not isinstance(backend, str):
        raise ParameterError("dynamics.backend", backend, "a backend name (str)")
    factory = MECHANISM_DYNAMICS.get(type(chain))
    if factory is not None:
        return factory(chain, backend)
    if not isinstance(chain, SerialChain):
        raise ParameterError("chain", type(chain).__name__, "a redlink SerialChain or ClosedChain")
    name = resolve_backend(backend, chain.n)
    if name not in DYNAMICS_BACKENDS:
        raise UnknownNameError("dynamics.backend", backend, list(DYNAMICS_BACKENDS.names()) + ["auto"])
    return DYNAMICS_BACKENDS.create(name, chain=chain)
