"""Input checks that produce messages for a person.

Every check raises :class:`ParameterError`, whose message names the parameter, the
value it got and what is allowed, e.g.::

    lengths[1] = -0.5 is not allowed: expected a finite number > 0 (m)

The core never lets NaN or inf through a constructor; per-step conditions (an
unreachable target, a near-singular configuration) are reported by a status instead.
"""

from __future__ import annotations

import difflib

from typing import Any, Iterable

import numpy as np


class ParameterError(ValueError):
    """A parameter has a value outside what is allowed.

    Attributes
    ----------
    name : str
        Dotted parameter name, e.g. ``"mechanism.lengths"``.
    value : Any
        The offending value.
    allowed : str
        What would have been accepted.
    """

    def __init__(self, name: str, value: Any, allowed: str):
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{name} = {_short(value)} is not allowed: expected {allowed}")


class UnknownNameError(ParameterError, KeyError):
    """A registry lookup with a name that is not registered."""

    def __init__(self, name: str, value: Any, known: Iterable[str], alike: Iterable[str] | None = None):
        """``alike``: the names to suggest from, when not ``known`` itself (a misspelt
        section lists the sections, and suggests the nearest parameter of any)."""
        known = sorted(known)
        nearest = nearest_name(str(value), known if alike is None else alike)
        hint = f" (did you mean {nearest}?)" if nearest else ""
        super().__init__(name, value, "one of " + ", ".join(known) + hint)
        self.known = known

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return self.args[0]


def nearest_name(value: str, known: Iterable[str]) -> str | None:
    """The known name most like ``value``, or None when none is alike (difflib ratio 0.6).

    Dotted names compare by their last part first (a shared ``resolver.`` is no likeness),
    and among the names with the likest last part by the whole name: ``resolver.mod`` is
    ``resolver.mode``, not ``sim.mode``, and ``sim.duraton`` is ``sim.duration``, not
    ``trajectory.duration`` (several sections share ``mode``, ``duration``, ``blend_time``,
    ``damping`` and ``name``).
    """
    by_last: dict[str, list[str]] = {}
    for k in known:
        by_last.setdefault(k.rsplit(".", 1)[-1], []).append(k)
    best = difflib.get_close_matches(value.rsplit(".", 1)[-1], list(by_last), n=1, cutoff=0.6)
    if not best:
        return None
    return max(by_last[best[0]], key=lambda k: difflib.SequenceMatcher(None, value, k).ratio())


def _short(value: Any) -> str:
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, np.generic) for v in value):
        value = [v.item() for v in value]
    text = repr(value.tolist() if isinstance(value, (np.ndarray, np.generic)) else value)
    return text if len(text) <= 80 else text[:77] + "..."


def finite_float(name: str, value: Any, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False, unit: str = "") -> float:
    """Return ``value`` as a float, checking it is finite and within bounds."""
    allowed = _bounds_text(low, high, low_open, unit)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, allowed) from None
    if not np.isfinite(x):
        raise ParameterError(name, value, allowed)
    if low is not None and (x < low or (low_open and x == low)):
        raise ParameterError(name, value, allowed)
    if high is not None and x > high:
        raise ParameterError(name, value, allowed)
    return x


def positive_float(name: str, value: Any, unit: str = "") -> float:
    """A finite float strictly greater than zero."""
    return finite_float(name, value, low=0.0, low_open=True, unit=unit)


def finite_array(name: str, value: Any, *, size: int | None = None, low: float | None = None,
                 high: float | None = None, low_open: bool = False, unit: str = "",
                 allow_inf: bool = False, min_size: int | None = None) -> np.ndarray:
    """Return a 1-D float array, checking size, finiteness and element bounds.

    ``allow_inf`` admits ±inf (used for "no limit"); NaN is never admitted.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, _array_text(size, low, high, low_open, unit)) from None
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ParameterError(name, value, f"a 1-D array{_size_text(size)}")
    if size is not None and arr.shape[0] != size:
        raise ParameterError(name, value, f"an array of {size} values (got {arr.shape[0]})")
    if min_size is not None and arr.shape[0] < min_size:
        raise ParameterError(name, value, f"an array of at least {min_size} values (got {arr.shape[0]})")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if low is not None:
        bad |= (arr <= low) if low_open else (arr < low)
    if high is not None:
        bad |= arr > high
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ParameterError(f"{name}[{i}]", float(arr[i]),
                             _bounds_text(low, high, low_open, unit, allow_inf))
    return arr.copy()


def _bounds_text(low, high, low_open, unit, allow_inf=False) -> str:
    parts = ["a number" if allow_inf else "a finite number"]
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"<= {high:g}")
    text = " ".join(parts[:2]) + (f" and {parts[2]}" if len(parts) > 2 else "")
    return text + (f" ({unit})" if unit else "")


def _size_text(size):
    return f" of {size} values" if size is not None else ""


def _array_text(size, low, high, low_open, unit):
    return f"an array{_size_text(size)} of " + _bounds_text(low, high, low_open, unit)


def choice(name: str, value: Any, allowed: Iterable[str]) -> str:
    """Check that ``value`` is one of ``allowed`` (a closed list of names)."""
    allowed = list(allowed)
    if value not in allowed:
        raise UnknownNameError(name, value, allowed)
    return value
