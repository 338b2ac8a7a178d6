"""Continuous-path (CP) targets: a path, a time scaling and an optional posture profile."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..validation import choice, finite_float
from .paths import CirclePath, LinePath, Path, PolylinePath, lecture_path
from .time_scaling import TIME_SCALINGS, TimeScaling, make_time_scaling

POSTURE_MODES = ("free", "constant", "linear")


@dataclass(frozen=True)
class CartesianSample:
    """One CP target: position (m), velocity (m/s), acceleration (m/s²) of the end
    effector, and its posture φ (rad) with derivatives when ``phi_specified``.

    ``index`` numbers samples along the trajectory; ``final`` marks the last one.
    """

    t: float
    x: np.ndarray
    xd: np.ndarray
    xdd: np.ndarray
    phi: float = 0.0
    phid: float = 0.0
    phidd: float = 0.0
    phi_specified: bool = False
    index: int = 0
    final: bool = False

    def is_finite(self) -> bool:
        # A single sum is non-finite as soon as any term is NaN or ±inf (inf − inf is NaN).
        total = (float(self.x.sum()) + float(self.xd.sum()) + float(self.xdd.sum())
                 + self.phi + self.phid + self.phidd)
        return math.isfinite(total)


@dataclass(frozen=True)
class PostureProfile:
    """φ(t) = φ0 + (φ1 − φ0) σ(t), the lecture's posture "continuously specified" (§4.5).

    ``mode`` "free" leaves the posture to the resolver, "constant" holds φ0, "linear"
    goes from φ0 to φ1 with the path's own time scaling.
    """

    mode: str = "free"
    phi_start: float = 0.0
    phi_end: float = 0.0

    def __post_init__(self):
        choice("trajectory.posture", self.mode, POSTURE_MODES)
        finite_float("trajectory.phi_start", self.phi_start, unit="rad")
        finite_float("trajectory.phi_end", self.phi_end, unit="rad")

    @property
    def specified(self) -> bool:
        return self.mode != "free"

    def evaluate(self, s, sd, sdd):
        if self.mode == "linear":
            d = self.phi_end - self.phi_start
            return self.phi_start + d * s, d * sd, d * sdd
        return self.phi_start, 0.0, 0.0


class CPTrajectory:
    """``x(t) = p(σ(t))`` with σ a rest-to-rest time scaling, then ``hold`` seconds at the end.

    >>> from redlink.trajectory import lecture_path, make_time_scaling
    >>> traj = CPTrajectory(lecture_path("B"), make_time_scaling("quintic", 2.0))
    >>> traj.sample(1.0).x.round(3).tolist()
    [0.144, 0.0]
    """

    def __init__(self, path: Path, scaling: TimeScaling, posture: PostureProfile | None = None,
                 hold: float = 0.0, start_time: float = 0.0):
        self.path = path
        self.scaling = scaling
        self.posture = posture or PostureProfile()
        self.hold = finite_float("trajectory.hold", hold, low=0.0, unit="s")
        self.start_time = finite_float("trajectory.start_time", start_time, low=0.0, unit="s")

    @property
    def duration(self) -> float:
        """Time from t = 0 to the end of the hold (s)."""
        return self.start_time + self.scaling.duration + self.hold

    def sample(self, t: float, index: int = 0, final: bool = False) -> CartesianSample:
        s, sd, sdd = self.scaling(t - self.start_time)
        p, dp, ddp = self.path.evaluate(s)
        phi, phid, phidd = self.posture.evaluate(s, sd, sdd)
        return CartesianSample(t=float(t), x=p, xd=dp * sd, xdd=ddp * sd * sd + dp * sdd,
                               phi=phi, phid=phid, phidd=phidd, phi_specified=self.posture.specified,
                               index=index, final=final)

    def samples(self, dt: float):
        """Every sample from t = 0 to :attr:`duration` at period ``dt`` (s)."""
        dt = finite_float("dt", dt, low=0.0, low_open=True, unit="s")
        count = int(math.floor(self.duration / dt + 1e-9)) + 1
        for k in range(count):
            yield self.sample(k * dt, index=k, final=(k == count - 1))

    def sample_count(self, dt: float) -> int:
        return int(math.floor(self.duration / dt + 1e-9)) + 1

    def describe(self) -> dict:
        return {**self.path.describe(), "scaling": self.scaling.name, "duration": self.scaling.duration,
                "posture": self.posture.mode, "phi_start": self.posture.phi_start,
                "phi_end": self.posture.phi_end, "hold": self.hold, "start_time": self.start_time}


TRAJECTORY_KINDS = ("lecture", "line", "circle", "polyline")


def trajectory_from_config(cfg: Mapping[str, Any]) -> CPTrajectory:
    """Build a CP trajectory from plain data (the ``trajectory`` section of a scenario).

    Keys: ``kind`` (lecture | line | circle | polyline), ``name`` (A–E for lecture),
    ``start``/``end`` (line), ``center``/``radius``/``start_angle``/``end_angle`` (circle),
    ``waypoints`` (flat x, y list), ``duration`` (s), ``scaling`` (quintic | trapezoidal),
    ``blend``, ``posture`` (free | constant | linear), ``phi_start``, ``phi_end`` (rad),
    ``hold`` (s), ``start_time`` (s).
    """
    kind = choice("trajectory.kind", cfg.get("kind", "lecture"), TRAJECTORY_KINDS)
    if kind == "lecture":
        path: Path = lecture_path(cfg.get("name", "B"))
    elif kind == "line":
        path = LinePath(cfg.get("start"), cfg.get("end"))
    elif kind == "circle":
        path = CirclePath(cfg.get("center"), cfg.get("radius"), cfg.get("start_angle", 0.0),
                          cfg.get("end_angle", 2 * math.pi))
    else:
        path = PolylinePath(cfg.get("waypoints"))
    scaling_name = cfg.get("scaling", "quintic")
    extra = {"blend": cfg["blend"]} if scaling_name == "trapezoidal" and "blend" in cfg else {}
    if scaling_name not in TIME_SCALINGS:
        TIME_SCALINGS.get(scaling_name)  # raises with the known names
    scaling = make_time_scaling(scaling_name, cfg.get("duration", 4.0), **extra)
    posture = PostureProfile(cfg.get("posture", "free"), cfg.get("phi_start", 0.0), cfg.get("phi_end", 0.0))
    return CPTrajectory(path, scaling, posture, hold=cfg.get("hold", 0.0), start_time=cfg.get("start_time", 0.0))
