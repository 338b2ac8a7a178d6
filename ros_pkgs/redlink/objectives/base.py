"""The objective interface and its registry."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..registry import Registry
from ..validation import ParameterError

OBJECTIVES: Registry = Registry("objective")


def finite_difference_gradient(func, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central-difference gradient of a scalar function of q: (f(q+h e_i) - f(q-h e_i)) / 2h."""
    q = np.asarray(q, dtype=float)
    g = np.empty_like(q)
    for i in range(q.shape[0]):
        qp = q.copy()
        qm = q.copy()
        qp[i] += step
        qm[i] -= step
        g[i] = (func(qp) - func(qm)) / (2.0 * step)
    return g


class Objective:
    """A scalar performance index Φ(q) of a mechanism's configuration, to be maximised.

    Subclasses implement :meth:`value`; :meth:`gradient` falls back to central finite
    differences unless a subclass provides an analytic form. ``mechanism`` is any object
    with ``jacobian(q)`` (2, n) and, where needed, ``jacobian_posture(q)`` (3, n) or
    ``transmission_index(q)``.
    """

    name = "objective"

    def value(self, mechanism, q: np.ndarray) -> float:
        raise NotImplementedError

    def gradient(self, mechanism, q: np.ndarray) -> np.ndarray:
        """∂Φ/∂q (n,); finite differences unless overridden."""
        return finite_difference_gradient(lambda x: self.value(mechanism, x), q)

    def supports(self, mechanism) -> bool:
        """Whether this objective is defined for ``mechanism``."""
        return True

    def describe(self) -> dict:
        return {"name": self.name}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.describe()})"


def make_objective(name: str, **params: Any) -> Objective:
    """Build a registered objective by name (see ``OBJECTIVES.names()``)."""
    return OBJECTIVES.create(name, **params)


def objective_from_config(config: str | Mapping[str, Any]) -> Objective:
    """Build an objective from a name or a mapping ``{"name": ..., <params>}``.

    A weighted sum is ``{"name": "weighted_sum", "terms": [{"name": ..., "weight": ...}, ...]}``.
    """
    if isinstance(config, str):
        return make_objective(config)
    if not isinstance(config, Mapping) or "name" not in config:
        raise ParameterError("objective", config, "a name or a mapping with a 'name' key")
    params = dict(config)
    name = params.pop("name")
    return make_objective(name, **params)
