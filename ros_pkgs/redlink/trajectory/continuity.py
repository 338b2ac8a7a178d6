"""Is a CP target a plausible continuation of the last accepted one? (issue 12)

A resolver in continuation mode warm-starts every solve from the configuration of the
previous target, so one target far from its neighbours (a stray message, a forged one)
moves its state to another branch of solutions, and every setpoint after it jumps. The
:class:`TargetGate` refuses such a target *before* the resolver sees it: a target must
come in sequence (index after the last accepted one, at most ``max_gap`` ahead; stamp =
index·dt) and stay within what the configured path itself does between two samples:

    |x_k − x_j|   ≤ S (v_max g dt + a_max (g dt)² / 2) + ε
    |ẋ_k − ẋ_j|   ≤ S a_max g dt + ε,    |ẋ_k| ≤ S v_max + ε,    |ẍ_k| ≤ S a_max + ε

with g = k − j steps since the last accepted finite target j, v_max and a_max the largest
speed and acceleration of the path (sampled at every step, or every ``stride`` steps for
very long runs), S = :data:`SAFETY` and ε = :data:`EPSILON`; the same for φ when the
posture is specified. The bounds follow from the mean-value theorem (every path here has
a continuous velocity), so the path's own targets always pass; the factor S covers the
sampling of the maxima. The first target is compared with the path's start.

A target whose numbers are not finite is passed on when it is in sequence (the resolver
reports it as invalid and holds its setpoint), but it never becomes the reference of the
next check.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from .cp import CartesianSample

SAFETY = 2.0          # factor on the path's own speed and acceleration
EPSILON = 1e-9        # m, m/s, m/s², rad, ...: rounding
MAX_SAMPLES = 200_000  # samples read to find the maxima (a stride beyond)


@dataclass(frozen=True)
class PathLimits:
    """Largest speed (m/s) and acceleration (m/s²) of the path, and of its posture
    (rad/s, rad/s²)."""

    v: float
    a: float
    phid: float
    phidd: float


def path_limits(trajectory, dt: float, steps: int) -> PathLimits:
    """The maxima of |ẋ|, |ẍ|, |φ̇|, |φ̈| over the ``steps`` samples of ``trajectory`` at ``dt``."""
    stride = max(1, steps // MAX_SAMPLES)
    v = a = pd = pdd = 0.0
    for k in range(0, steps, stride):
        s = trajectory.sample(k * dt, index=k)
        v = max(v, float(np.hypot(*s.xd)))
        a = max(a, float(np.hypot(*s.xdd)))
        pd, pdd = max(pd, abs(s.phid)), max(pdd, abs(s.phidd))
    return PathLimits(v, a, pd, pdd)


class TargetGate:
    """Accepts a target only when it continues the last accepted one (module docstring).

    ``start``: the path's first sample (the reference of target 0); ``total``: the number
    of targets of the run (indices 0 … total − 1); ``max_gap``: how many indices a target
    may skip (targets lost on the way).
    """

    def __init__(self, limits: PathLimits, dt: float, total: int, start: CartesianSample, max_gap: int):
        self.limits = limits
        self.dt = dt
        self.total = total
        self.max_gap = max(1, int(max_gap))
        self.last_index = -1             # last accepted index (finite or not)
        self.ref = start                 # last accepted finite target
        self.ref_index = 0

    def refuse(self, index: int, stamp_ns: int, step_ns: int, sample: CartesianSample | None) -> str | None:
        """None to accept target ``index`` (``sample`` None: its numbers are not finite);
        otherwise why it is refused. Accepting moves the gate on; refusing changes nothing."""
        if index <= self.last_index:
            return f"index {index} does not follow the last accepted {self.last_index}"
        if index - self.last_index > self.max_gap:
            return f"index {index} is {index - self.last_index} ahead of the last accepted {self.last_index} " \
                   f"(at most {self.max_gap})"
        if index >= self.total:
            return f"index {index} is beyond the run's last target {self.total - 1}"
        if stamp_ns != index * step_ns:
            return f"stamp {stamp_ns} ns is not index × dt = {index * step_ns} ns"
        if sample is not None:
            why = self._jump(index, sample)
            if why:
                return why
            self.ref, self.ref_index = sample, index
        self.last_index = index
        return None

    def _jump(self, index: int, s: CartesianSample) -> str | None:
        # math.hypot on the components, not numpy on the 2-vectors: this runs once a period
        # in the resolver (about 3 µs instead of 17 µs a target).
        lim, r = self.limits, self.ref
        span = max(1, index - self.ref_index) * self.dt
        (x, y), (vx, vy), (ax, ay) = s.x.tolist(), s.xd.tolist(), s.xdd.tolist()
        (rx, ry), (rvx, rvy) = r.x.tolist(), r.xd.tolist()
        checks = (
            ("position", math.hypot(x - rx, y - ry), lim.v * span + 0.5 * lim.a * span * span, "m"),
            ("velocity change", math.hypot(vx - rvx, vy - rvy), lim.a * span, "m/s"),
            ("speed", math.hypot(vx, vy), lim.v, "m/s"),
            ("acceleration", math.hypot(ax, ay), lim.a, "m/s^2"),
        )
        if s.phi_specified and r.phi_specified:
            # (A standing stack's first target with a specified posture after free ones has no
            # posture to continue: only its own rate and acceleration are checked.)
            checks += (
                ("posture", abs(s.phi - r.phi), lim.phid * span + 0.5 * lim.phidd * span * span, "rad"),
                ("posture rate change", abs(s.phid - r.phid), lim.phidd * span, "rad/s"),
            )
        if s.phi_specified:
            checks += (
                ("posture rate", abs(s.phid), lim.phid, "rad/s"),
                ("posture acceleration", abs(s.phidd), lim.phidd, "rad/s^2"),
            )
        for what, value, bound, unit in checks:
            allowed = SAFETY * bound + EPSILON
            if not value <= allowed:       # also refuses NaN
                return f"{what} {value:.6g} {unit} is beyond what the path allows here ({allowed:.3g} {unit})"
        return None
