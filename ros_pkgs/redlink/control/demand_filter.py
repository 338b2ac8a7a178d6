"""The report's first-order demand filter (../shared/seeds/001, "Demand sub-system").

.. math::
    \\tau\\,\\dot\\theta_d + \\theta_d = \\theta_{d0},\\qquad
    \\theta_d(t) = \\theta_s + (\\theta_{d0} - \\theta_s)\\,(1 - e^{-s/\\tau}),\\quad s = t - t_0

with exact derivatives (the report has theta_s = 0, t_0 = 0)

.. math::
    \\dot\\theta_d = \\frac{\\theta_{d0} - \\theta_s}{\\tau} e^{-s/\\tau},\\qquad
    \\ddot\\theta_d = -\\frac{\\theta_{d0} - \\theta_s}{\\tau^2} e^{-s/\\tau}

A step demand smoothed this way starts with a finite rate jump ``(theta_d0 - theta_s)/tau``
instead of an infinite one, which keeps computed-torque commands bounded.
"""

from __future__ import annotations

import math

import numpy as np

from ..validation import ParameterError, finite_array, finite_float, positive_float

__all__ = ["FirstOrderDemandFilter"]


class FirstOrderDemandFilter:
    """Smoothed step demand from ``theta_start`` to ``theta_d0`` with time constant ``tau``.

    Parameters
    ----------
    theta_d0 : float or (n,)
        Final demand (rad).
    tau : float
        Time constant (s), > 0.
    theta_start : float or (n,)
        Demand at ``t <= t0`` (rad); default 0 (the report's form).
    t0 : float
        Time the step is applied (s). Before it the demand rests at ``theta_start``
        with zero rate and acceleration; at ``t0`` itself the rates are the right-hand
        limits ``(theta_d0 - theta_start)/tau`` (what a controller sampling at ``t0``
        and holding its output over the next step should see).

    Examples
    --------
    >>> f = FirstOrderDemandFilter([1.0, -0.5], tau=0.2)
    >>> q, qd, qdd = f.sample(0.2)
    >>> [round(float(x), 6) for x in q]
    [0.632121, -0.31606]
    """

    def __init__(self, theta_d0, tau: float, theta_start=0.0, t0: float = 0.0):
        target = finite_array("theta_d0", theta_d0, unit="rad")
        start = finite_array("theta_start", theta_start, unit="rad")
        if start.size not in (1, target.size) and target.size != 1:
            raise ParameterError("theta_start", theta_start, f"a scalar or {target.size} values")
        self.theta_d0, self.theta_start = np.broadcast_arrays(target, start)
        self.theta_d0 = self.theta_d0.copy()
        self.theta_start = self.theta_start.copy()
        self.tau = positive_float("tau", tau, unit="s")
        self.t0 = finite_float("t0", t0, unit="s")
        self._step = self.theta_d0 - self.theta_start

    @property
    def n(self) -> int:
        return self.theta_d0.size

    def sample(self, t: float):
        """Demand at time ``t`` (s): ``(q_d, qd_d, qdd_d)`` (rad, rad/s, rad/s²), each (n,)."""
        s = finite_float("t", t, unit="s") - self.t0
        if s < 0.0:
            z = np.zeros(self.n)
            return self.theta_start.copy(), z, z.copy()
        decay = math.exp(-s / self.tau)
        rate = self._step * (decay / self.tau)
        return self.theta_d0 - self._step * decay, rate, rate * (-1.0 / self.tau)

    __call__ = sample
