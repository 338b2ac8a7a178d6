"""Time scalings s(t) from 0 to 1 with continuous velocity and acceleration.

Each returns the path parameter ``sigma`` in [0, 1] and its first two time
derivatives; a path maps ``sigma`` to a point. Before 0 and after the duration the
scaling holds its end value with zero velocity and acceleration.
"""

from __future__ import annotations

import math

from ..registry import Registry
from ..validation import finite_float

TIME_SCALINGS: Registry = Registry("trajectory.scaling")


class TimeScaling:
    """σ(t) on [0, T] with σ(0) = 0, σ(T) = 1, rest to rest."""

    name = "scaling"

    def __init__(self, duration: float):
        self.duration = finite_float("trajectory.duration", duration, low=0.0, low_open=True, unit="s")

    def __call__(self, t: float) -> tuple[float, float, float]:
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= self.duration:
            return 1.0, 0.0, 0.0
        return self._inside(t)

    def _inside(self, t: float) -> tuple[float, float, float]:
        raise NotImplementedError


@TIME_SCALINGS.register("quintic")
class Quintic(TimeScaling):
    """Quintic polynomial ``σ = 10τ³ − 15τ⁴ + 6τ⁵``, τ = t/T: zero velocity and
    acceleration at both ends; peak speed 15/(8T)."""

    name = "quintic"

    def _inside(self, t):
        T = self.duration
        u = t / T
        u2 = u * u
        s = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
        sd = 30.0 * u2 * (1.0 - u) ** 2 / T
        sdd = 60.0 * u * (1.0 - 3.0 * u + 2.0 * u2) / (T * T)
        return s, sd, sdd


@TIME_SCALINGS.register("trapezoidal")
class Trapezoidal(TimeScaling):
    """Trapezoidal velocity profile whose ramps have sine-squared acceleration, so that
    acceleration is continuous too (a plain trapezoid has acceleration steps).

    With ramp time ``Ta = blend · T`` and cruise speed ``v = 1 / (T − Ta)``:

    .. math::
        \\ddot\\sigma = \\frac{2v}{T_a}\\sin^2\\frac{\\pi t}{T_a},\\quad
        \\dot\\sigma = v\\Big(\\frac{t}{T_a} - \\frac{\\sin(2\\pi t/T_a)}{2\\pi}\\Big),\\quad
        \\sigma = v\\Big(\\frac{t^2}{2T_a} + T_a\\frac{\\cos(2\\pi t/T_a) - 1}{4\\pi^2}\\Big)

    on [0, Ta], cruise at v, and the mirror image on [T − Ta, T].

    Parameters
    ----------
    duration : T (s).
    blend : ramp fraction Ta/T in (0, 0.5] (default 0.25).
    """

    name = "trapezoidal"

    def __init__(self, duration: float, blend: float = 0.25):
        super().__init__(duration)
        self.blend = finite_float("trajectory.blend", blend, low=0.0, high=0.5, low_open=True)
        self.ramp = self.blend * self.duration
        self.speed = 1.0 / (self.duration - self.ramp)

    def _ramp(self, t):
        Ta, v = self.ramp, self.speed
        w = 2.0 * math.pi / Ta
        s = v * (t * t / (2.0 * Ta) + Ta * (math.cos(w * t) - 1.0) / (4.0 * math.pi ** 2))
        sd = v * (t / Ta - math.sin(w * t) / (2.0 * math.pi))
        sdd = 2.0 * v / Ta * math.sin(math.pi * t / Ta) ** 2
        return s, sd, sdd

    def _inside(self, t):
        T, Ta, v = self.duration, self.ramp, self.speed
        if t < Ta:
            return self._ramp(t)
        if t <= T - Ta:
            return v * (t - Ta / 2.0), v, 0.0
        s, sd, sdd = self._ramp(T - t)
        return 1.0 - s, sd, -sdd


def make_time_scaling(name: str, duration: float, **params) -> TimeScaling:
    return TIME_SCALINGS.create(name, duration=duration, **params)


class StopScaling(TimeScaling):
    """Come to rest from a moving state: the quintic in σ from (σ0, σ̇0, σ̈0) at t = 0 to
    (σ1, 0, 0) at t = T, so that position, velocity and acceleration along the path stay
    continuous where a motion is cancelled (a goal's cancel profile, :mod:`redlink.goals`).

    ``σ1 = σ0 + σ̇0 T/2 + σ̈0 T²/12``: the rest point of the symmetric deceleration of the
    scaling's own ramps (for σ̈0 = 0 the speed falls as the quintic's rises: a mirror of
    :class:`Quintic`'s first half). Not registered: it is built from a state, not a name.

    Parameters
    ----------
    sigma, sigma_d, sigma_dd : σ0, σ̇0 (1/s), σ̈0 (1/s²) at the moment of the cancel.
    duration : T (s), the time to rest (the scaling's ramp: :func:`stop_time`).
    """

    name = "stop"

    def __init__(self, sigma: float, sigma_d: float, sigma_dd: float, duration: float):
        super().__init__(duration)
        T = self.duration
        self.start = (float(sigma), float(sigma_d), float(sigma_dd))
        self.end = float(sigma) + float(sigma_d) * T / 2.0 + float(sigma_dd) * T * T / 12.0
        h, v0, a0 = self.end - sigma, float(sigma_d), float(sigma_dd)
        # The quintic with these end conditions (v1 = a1 = 0).
        self._c = (float(sigma), v0, a0 / 2.0,
                   (20.0 * h - 12.0 * v0 * T - 3.0 * a0 * T * T) / (2.0 * T ** 3),
                   (-30.0 * h + 16.0 * v0 * T + 3.0 * a0 * T * T) / (2.0 * T ** 4),
                   (12.0 * h - 6.0 * v0 * T - a0 * T * T) / (2.0 * T ** 5))

    def __call__(self, t: float) -> tuple[float, float, float]:
        if t <= 0.0:
            return self.start
        if t >= self.duration:
            return self.end, 0.0, 0.0
        return self._inside(t)

    def _inside(self, t):
        c0, c1, c2, c3, c4, c5 = self._c
        s = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
        sd = c1 + t * (2 * c2 + t * (3 * c3 + t * (4 * c4 + t * 5 * c5)))
        sdd = 2 * c2 + t * (6 * c3 + t * (12 * c4 + t * 20 * c5))
        return s, sd, sdd


def stop_time(scaling: TimeScaling) -> float:
    """How long a cancel takes to come to rest with ``scaling``'s own profile (s): the
    quintic's half (its time from rest to peak speed), a trapezoid's ramp; a stop's own
    remaining time for a stop."""
    if isinstance(scaling, Trapezoidal):
        return scaling.ramp
    if isinstance(scaling, StopScaling):
        return scaling.duration
    return scaling.duration / 2.0
