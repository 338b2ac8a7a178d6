"""Named mechanisms with the seed documents' values.

* ``2R`` ... ``5R``: the lecture's arms "with quite same workspace" (§4.3), link ratios
  1:1, 1:0.5:0.5, 1:0.5:0.25:0.25, 1:0.5:0.25:0.125:0.125, scaled so the first link is
  ``first_length`` (default 0.25 m, so every arm reaches 0.5 m and trajectories A–E lie
  inside the workspace).
* ``two_link_report``: the report's arm (../shared/seeds/001): m1 = m2 = 1 kg,
  L1 = L2 = 1 m, Lcg = 1/2 m, k² = 1/12 m², tip mass M = μ·m.
* ``uniform``: n equal links of total length ``reach`` (hyper-redundant arms).
* ``serial``: any chain, every parameter given.
"""

from __future__ import annotations

import math

import numpy as np

from ..registry import Registry
from ..validation import finite_float, ParameterError
from .serial_chain import SerialChain

MECHANISMS: Registry = Registry("mechanism.preset")

LECTURE_RATIOS = {
    "2R": (1.0, 1.0),
    "3R": (1.0, 0.5, 0.5),
    "4R": (1.0, 0.5, 0.25, 0.25),
    "5R": (1.0, 0.5, 0.25, 0.125, 0.125),
}


def _lecture_arm(label: str):
    ratios = np.array(LECTURE_RATIOS[label])

    def build(first_length: float = 0.25, **overrides) -> SerialChain:
        scale = finite_float("mechanism.first_length", first_length, low=0.0, low_open=True, unit="m")
        lengths = ratios * scale
        given = overrides.get("lengths")
        if given is not None:
            if np.size(given) != ratios.size:
                raise ParameterError("mechanism.lengths", [float(v) for v in np.ravel(given)],
                                     f"{ratios.size} link lengths for the {label} preset (or use preset 'serial')")
            lengths = given
        # Light aluminium links by default: mass proportional to length (2 kg/m).
        params = dict(lengths=lengths, name=label)
        if np.all(np.asarray(lengths, dtype=float) > 0):
            params["masses"] = 2.0 * np.asarray(lengths, dtype=float)
        params.update({k: v for k, v in overrides.items() if v is not None})
        return SerialChain(**params)

    build.__doc__ = f"The lecture's {label} arm, link ratios {':'.join(f'{r:g}' for r in ratios)}."
    return build


for _label in LECTURE_RATIOS:
    MECHANISMS.register(_label)(_lecture_arm(_label))


@MECHANISMS.register("two_link_report")
def two_link_report(mu: float = 0.5, **overrides) -> SerialChain:
    """The report's two-link arm; ``mu`` = M/m is the tip-mass ratio (m = 1 kg)."""
    mu = finite_float("mechanism.mu", mu, low=0.0)
    params = dict(lengths=[1.0, 1.0], masses=[1.0, 1.0], com=[0.5, 0.5],
                  gyration=[math.sqrt(1.0 / 12.0)] * 2, tip_mass=mu, name="two_link_report")
    params.update({k: v for k, v in overrides.items() if v is not None})
    if "inertias" in params and "gyration" in overrides:
        raise ParameterError("mechanism.inertias", params["inertias"], "either gyration or inertias")
    if "inertias" in params:
        params.pop("gyration")
    return SerialChain(**params)


@MECHANISMS.register("uniform")
def uniform(n: int = 10, reach: float = 0.5, **overrides) -> SerialChain:
    """n equal links of total length ``reach`` (m), 2 kg/m, e.g. a 100-link snake arm."""
    if not isinstance(n, (int, np.integer)) or n < 2:
        raise ParameterError("mechanism.n", n, "an integer >= 2")
    reach = finite_float("mechanism.reach", reach, low=0.0, low_open=True, unit="m")
    lengths = np.full(int(n), reach / n)
    params = dict(lengths=lengths, masses=2.0 * lengths, name=f"uniform{n}")
    params.update({k: v for k, v in overrides.items() if v is not None})
    return SerialChain(**params)


@MECHANISMS.register("serial")
def serial(**params) -> SerialChain:
    """Any serial chain; see :class:`SerialChain` for the parameters."""
    return SerialChain(**params)


def make_mechanism(preset: str, **params):
    """Build a registered mechanism by name; unknown names list the known ones."""
    return MECHANISMS.create(preset, **params)
