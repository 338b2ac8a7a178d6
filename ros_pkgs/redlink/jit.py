"""``jit``: compile a function with numba where numba is installed, else leave it as it is.

The hot kernels (the resolvers' serial-chain step, the analytic manipulability gradient)
are written once, in the subset of Python numba compiles (floats, ints, 1-D and 2-D
float arrays, loops), so one source runs compiled with numba and as plain Python without
it. ``python(f)`` is the uncompiled function (numba keeps it as ``py_func``): tests run
both. Compiled lazily on the first call, cached on disk (``scripts/setup.sh`` warms it).
"""

from __future__ import annotations

try:
    from numba import njit as _njit
except ImportError:  # pragma: no cover - numba is a dependency; without it the source runs
    _njit = None


def jit(f):
    """``numba.njit(cache=True, nogil=True)(f)``, or ``f`` itself without numba."""
    return f if _njit is None else _njit(cache=True, nogil=True)(f)


def python(f):
    """The plain-Python function behind a :func:`jit` function."""
    return getattr(f, "py_func", f)
