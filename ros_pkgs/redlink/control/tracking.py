"""When a torque limit makes the path impossible to follow: "tracking impossible".

Computed torque asks for whatever torque the error dynamics need; with ``tau_max`` below
what the path (or gravity alone) needs, the torque sits at its limit and the arm falls
away from the path. Such a run is not "finished": :class:`TrackingMonitor` watches the
plant (the simulator owns the true state and knows the path) and reports tracking
impossible once **some joint torque was saturated in every period for
``saturation_time`` s in a row while the end-effector error from the path stayed above
``error_max``** (``sim.saturation_time``, ``sim.tracking_error_max``). A saturation that
ends, or a large error with torque to spare (a transient the loop is correcting), does
not count. The simulator then stops with an error status and exit code 6.

The error is only computed in saturated periods (one forward kinematics and one path
sample), so an unsaturated period costs one comparison per joint (about 1 µs; none at all
without a finite ``tau_max``: the simulator and the runner then build no monitor).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["TrackingMonitor"]


class TrackingMonitor:
    """Counts consecutive saturated periods with a tracking error above ``error_max`` (m).

    Parameters
    ----------
    pose : callable q -> (x, y, ...) of the end effector (m).
    path : callable t -> the CP sample (``.x``) at time t (s).
    error_max : float, m; 0 disables the monitor.
    saturation_time : float, s.
    dt : float, the control period (s).
    tau_max : (n,) the plant's torque limits (N·m; inf: none).
    """

    def __init__(self, pose, path, error_max: float, saturation_time: float, dt: float, tau_max):
        # At the limit, not beyond it: the controller clips at its model's tau_max itself,
        # so the plant receives exactly tau_max (a relative 1e-9 below it counts).
        self.tau_limit = np.asarray(tau_max, dtype=float) * (1.0 - 1e-9)
        self._limits = self.tau_limit.tolist()
        self.pose = pose
        self.path = path
        self.error_max = float(error_max)
        self.periods = max(1, int(math.ceil(saturation_time / dt - 1e-9)))
        self.run = 0          # consecutive saturated periods with the error above the bound
        self.error = 0.0      # the last error computed (m)

    @property
    def enabled(self) -> bool:
        """False without a bound or without any finite torque limit (nothing can saturate)."""
        return self.error_max > 0.0 and bool(np.isfinite(self.tau_limit).any())

    def update(self, t: float, q, tau_applied) -> str | None:
        """After the period that ended at ``t`` (s) with state ``q`` and the torque
        ``tau_applied`` (N·m) held over it. Returns the one-line reason once tracking is
        impossible, else None."""
        # Plain floats first: this runs every period, and numpy's calls cost more than the loop.
        for tau, limit in zip(tau_applied.tolist(), self._limits):
            if abs(tau) >= limit:
                break
        else:
            self.run = 0
            return None
        saturated = np.abs(tau_applied) >= self.tau_limit
        x, y = self.pose(q)[:2]
        target = self.path(t).x
        self.error = math.hypot(x - target[0], y - target[1])
        if self.error <= self.error_max:
            self.run = 0
            return None
        self.run += 1
        if self.run < self.periods:
            return None
        joints = ", ".join(str(j) for j in saturated.nonzero()[0].tolist())
        return (f"tracking impossible at t = {t:.6g} s: joint torque(s) {joints} at mechanism.tau_max for "
                f"{self.run} periods in a row with the end-effector {self.error:.3g} m from the path "
                f"(> sim.tracking_error_max = {self.error_max:g} m); raise mechanism.tau_max or slow the path")
