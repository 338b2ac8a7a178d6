"""Geometric paths p(σ), σ ∈ [0, 1], with first and second derivatives.

A continuous-path (CP) target is a path composed with a time scaling
(:mod:`redlink.trajectory.time_scaling`): ``x = p(σ(t))``, ``ẋ = p'σ̇``,
``ẍ = p''σ̇² + p'σ̈``.
"""

from __future__ import annotations

import math

import numpy as np

from ..validation import ParameterError, finite_array, finite_float, positive_float

#: The lecture's tested trajectories A–E (§4.4), straight lines in metres.
LECTURE_TRAJECTORIES = {
    "A": ((0.072, -0.425), (0.072, 0.425)),
    "B": ((0.144, -0.407), (0.144, 0.407)),
    "C": ((0.216, -0.374), (0.216, 0.374)),
    "D": ((0.288, -0.321), (0.288, 0.321)),
    "E": ((0.360, -0.238), (0.360, 0.238)),
}


class Path:
    """Base class: ``evaluate(sigma) -> (p, dp/dσ, d²p/dσ²)``, each (2,) in m."""

    name = "path"

    def evaluate(self, sigma: float):
        raise NotImplementedError

    @property
    def length(self) -> float:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"kind": self.name}


class LinePath(Path):
    """Straight line from ``start`` to ``end`` (m): ``p = a + σ (b − a)``."""

    name = "line"

    def __init__(self, start, end):
        self.start = finite_array("trajectory.start", start, size=2, unit="m")
        self.end = finite_array("trajectory.end", end, size=2, unit="m")
        self._d = self.end - self.start
        if not np.any(self._d):
            raise ParameterError("trajectory.end", self.end.tolist(), "a point different from trajectory.start")
        self._zero = np.zeros(2)

    def evaluate(self, sigma):
        return self.start + sigma * self._d, self._d, self._zero

    @property
    def length(self):
        return float(np.hypot(*self._d))

    def describe(self):
        return {"kind": "line", "start": self.start.tolist(), "end": self.end.tolist()}


class CirclePath(Path):
    """Circular arc about ``center`` of ``radius`` from ``start_angle`` to ``end_angle`` (rad).

    ``p = c + r (cos θ, sin θ)``, ``θ = θ0 + σ (θ1 − θ0)``; a full circle is θ1 = θ0 + 2π.
    """

    name = "circle"

    def __init__(self, center, radius, start_angle=0.0, end_angle=2 * math.pi):
        self.center = finite_array("trajectory.center", center, size=2, unit="m")
        self.radius = positive_float("trajectory.radius", radius, unit="m")
        self.a0 = finite_float("trajectory.start_angle", start_angle, unit="rad")
        self.a1 = finite_float("trajectory.end_angle", end_angle, unit="rad")
        if self.a1 == self.a0:
            raise ParameterError("trajectory.end_angle", self.a1, "an angle different from trajectory.start_angle")

    def evaluate(self, sigma):
        da = self.a1 - self.a0
        a = self.a0 + sigma * da
        c, s = math.cos(a), math.sin(a)
        r = self.radius
        return (self.center + r * np.array([c, s]), r * da * np.array([-s, c]),
                -r * da * da * np.array([c, s]))

    @property
    def length(self):
        return abs(self.a1 - self.a0) * self.radius

    def describe(self):
        return {"kind": "circle", "center": self.center.tolist(), "radius": self.radius,
                "start_angle": self.a0, "end_angle": self.a1}


class PolylinePath(Path):
    """Straight segments through waypoints, stopping at each one.

    σ is split among segments in proportion to their lengths; within a segment the local
    parameter goes through the quintic ``h(u) = 10u³ − 15u⁴ + 6u⁵`` so that velocity and
    acceleration are zero at every waypoint and continuous everywhere (a corner taken at
    speed would be a velocity discontinuity).
    """

    name = "polyline"

    def __init__(self, waypoints):
        pts = np.asarray(waypoints, dtype=float)
        if pts.ndim == 1:
            if pts.size % 2:
                raise ParameterError("trajectory.waypoints", pts.tolist(), "x, y pairs (an even count)")
            pts = pts.reshape(-1, 2)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ParameterError("trajectory.waypoints", pts.tolist(), "at least two (x, y) points")
        pts = finite_array("trajectory.waypoints", pts.reshape(-1), unit="m").reshape(-1, 2)
        seg = np.diff(pts, axis=0)
        lens = np.hypot(seg[:, 0], seg[:, 1])
        if np.any(lens == 0):
            i = int(np.flatnonzero(lens == 0)[0])
            raise ParameterError(f"trajectory.waypoints[{i + 1}]", pts[i + 1].tolist(), "a point different from the previous one")
        self.points = pts
        self._seg = seg
        self._lens = lens
        self._bounds = np.concatenate(([0.0], np.cumsum(lens) / lens.sum()))

    def evaluate(self, sigma):
        i = int(np.searchsorted(self._bounds, sigma, side="right") - 1)
        i = min(max(i, 0), len(self._lens) - 1)
        width = self._bounds[i + 1] - self._bounds[i]
        u = min(max((sigma - self._bounds[i]) / width, 0.0), 1.0)
        h = u ** 3 * (10 - 15 * u + 6 * u * u)
        dh = 30 * u * u * (1 - u) ** 2
        ddh = 60 * u * (1 - 3 * u + 2 * u * u)
        d = self._seg[i]
        return self.points[i] + h * d, d * dh / width, d * ddh / width ** 2

    @property
    def length(self):
        return float(self._lens.sum())

    def describe(self):
        return {"kind": "polyline", "waypoints": self.points.reshape(-1).tolist()}


def lecture_path(name: str) -> LinePath:
    """One of the lecture's straight trajectories "A" … "E"."""
    if name not in LECTURE_TRAJECTORIES:
        raise ParameterError("trajectory.name", name, "one of " + ", ".join(LECTURE_TRAJECTORIES))
    start, end = LECTURE_TRAJECTORIES[name]
    return LinePath(start, end)
