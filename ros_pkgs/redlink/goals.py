"""Goals for a standing stack: a request (plain data) → a checked motion plan (issue 14).

A standing stack (``redlink up``) holds the arm until a goal asks it to follow a path. This
module is the pure part of that (no ROS): it turns a :class:`GoalRequest` (the fields of
``redlink_msgs/action/FollowCartesianPath``'s goal, as plain data) into a :class:`MotionPlan`
made of the trajectory module's own pieces (:mod:`redlink.trajectory`: paths, time scalings,
posture profiles; nothing here is a second path library), or refuses it with a
:class:`~redlink.validation.ParameterError` that names the field, the value and what is
allowed:

* the numbers: finite, a known kind, scaling and posture, a path with at least two
  distinct points;
* the duration (given, or from ``peak_speed``): within ``goals.duration_min`` …
  ``goals.duration_max``, and fast enough for nothing: the path's own peak speed,
  acceleration and posture rates (sampled) within the ``goals.*_max`` caps, which are
  also the limits of the resolver's target gate in a standing stack;
* the start: a path that does not start at the current target gets a straight approach
  in task space first (a line with the quintic scaling, rest to rest, at
  ``goals.approach_speed`` at most), or is refused (``goals.start_policy: reject``) beyond
  ``goals.start_tolerance``;
* the workspace: :func:`first_unreachable` samples the whole plan through a copy of the
  resolver (the same method, objective and limits as the stack's), in continuation from
  the current configuration, and names the first point it cannot reach.

A plan is followed from its time 0 (the sample after the current target) to its end,
then its last sample is held. :meth:`MotionPlan.stop` is the cancel profile: from the
state at time t, along the same path, a :class:`~redlink.trajectory.StopScaling` quintic
in σ to rest over the scaling's own ramp time (position, velocity and acceleration stay
continuous: no setpoint step). A goal that preempts a running one starts after that stop,
from where it comes to rest (:meth:`MotionPlan.then`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from .trajectory import (CartesianSample, CPTrajectory, CirclePath, LinePath, PolylinePath, PostureProfile,
                         StopScaling, lecture_path, make_time_scaling, stop_time)
from .trajectory.cp import POSTURE_MODES
from .trajectory.continuity import PathLimits, path_limits
from .trajectory.paths import LECTURE_TRAJECTORIES
from .trajectory.time_scaling import TIME_SCALINGS
from .validation import ParameterError, UnknownNameError

GOAL_KINDS = ("line", "arc", "polyline", "lecture")
START_POLICIES = ("approach", "reject")
#: Samples read to find a path's peak speed and acceleration (its limits for the caps).
LIMIT_SAMPLES = 500
#: m, rad: a path starting this close to the current target needs no approach.
SAME_POINT = 1e-9
#: s: the shortest approach segment (a quintic over less would need a large acceleration).
APPROACH_MIN_TIME = 0.2


@dataclass(frozen=True)
class GoalLimits:
    """What a goal may ask for (the ``goals.*`` parameters)."""

    start_policy: str = "approach"
    start_tolerance: float = 0.001      # m (rad for the posture)
    approach_speed: float = 0.2         # m/s
    duration_min: float = 0.05          # s
    duration_max: float = 600.0         # s
    speed_max: float = 2.0              # m/s
    acceleration_max: float = 20.0      # m/s²
    posture_rate_max: float = 6.0       # rad/s
    posture_acceleration_max: float = 60.0  # rad/s²
    check_samples: int = 100

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "GoalLimits":
        """From the ``goals.*`` parameters ``cfg`` has (the resolver declares only the caps)."""
        return cls(**{f: cfg[f"goals.{f}"] for f in cls.__dataclass_fields__ if f"goals.{f}" in cfg})

    def gate_limits(self) -> PathLimits:
        """The resolver's target-gate limits in a standing stack: the caps."""
        return PathLimits(self.speed_max, self.acceleration_max, self.posture_rate_max,
                          self.posture_acceleration_max)


@dataclass
class GoalRequest:
    """A goal as plain data: the fields of FollowCartesianPath's goal (units there)."""

    kind: str = "line"
    points: Sequence[float] = ()
    center: Sequence[float] = ()
    radius: float = 0.0
    start_angle: float = 0.0
    end_angle: float = 0.0
    lecture: str = ""
    duration: float = 0.0
    peak_speed: float = 0.0
    scaling: str = ""
    blend: float = 0.0
    posture: str = ""
    phi_start: float = 0.0
    phi_end: float = 0.0
    objective: str = ""

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> "GoalRequest":
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise UnknownNameError("goal field", unknown[0], cls.__dataclass_fields__)
        return cls(**dict(data))

    def describe(self) -> dict:
        """The fields that matter for this kind (for logs and /path_events)."""
        out = {"kind": self.kind}
        if self.kind in ("line", "polyline"):
            out["points"] = [float(v) for v in self.points]
        elif self.kind == "arc":
            out.update(center=[float(v) for v in self.center], radius=self.radius, start_angle=self.start_angle,
                       end_angle=self.end_angle)
        elif self.kind == "lecture":
            out["lecture"] = self.lecture
        out.update(duration=self.duration, peak_speed=self.peak_speed, scaling=self.scaling or "quintic",
                   posture=self.posture or "free", phi_start=self.phi_start, phi_end=self.phi_end)
        if self.objective:
            out["objective"] = self.objective
        return out


def _finite(name: str, value, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, f"a finite number ({unit})") from None
    if not math.isfinite(v):
        raise ParameterError(name, value, f"a finite number ({unit})")
    return v


def _finite_list(name: str, values, unit: str) -> list[float]:
    out = []
    for i, v in enumerate(values):
        try:
            f = float(v)
        except (TypeError, ValueError):
            f = math.nan
        if not math.isfinite(f):
            raise ParameterError(f"{name}[{i}]", v, f"a finite number ({unit})")
        out.append(f)
    return out


def _choice(name: str, value: str, allowed: Sequence[str], empty: str | None = None) -> str:
    if value == "" and empty is not None:
        return empty
    if value not in allowed:
        raise UnknownNameError(name, value, allowed)
    return value


def build_path(req: GoalRequest, current_xy: np.ndarray):
    """The goal's geometric path (a :mod:`redlink.trajectory.paths` path); a two-value line
    starts at ``current_xy`` (m)."""
    kind = _choice("kind", req.kind, GOAL_KINDS)
    if kind == "lecture":
        letter = _choice("lecture", req.lecture, tuple(LECTURE_TRAJECTORIES))
        return lecture_path(letter)
    if kind == "arc":
        center = _finite_list("center", req.center, "m")
        if len(center) != 2:
            raise ParameterError("center", list(req.center), "2 numbers: the arc's centre x, y (m)")
        radius = _finite("radius", req.radius, "m")
        if radius <= 0:
            raise ParameterError("radius", req.radius, "a radius > 0 (m)")
        a0, a1 = _finite("start_angle", req.start_angle, "rad"), _finite("end_angle", req.end_angle, "rad")
        if a0 == a1:
            raise ParameterError("end_angle", a1, "an angle different from start_angle (rad)")
        return CirclePath(center, radius, a0, a1)
    points = _finite_list("points", req.points, "m")
    if kind == "line":
        if len(points) == 2:
            points = [float(current_xy[0]), float(current_xy[1])] + points
        if len(points) != 4:
            raise ParameterError("points", list(req.points), "2 numbers (the end; the line starts at the current "
                                 "end effector) or 4 (start x, y, end x, y) (m)")
        if points[:2] == points[2:]:
            raise ParameterError("points", list(req.points), "an end different from the line's start "
                                 f"({points[0]:.6g}, {points[1]:.6g}) m")
        return LinePath(points[:2], points[2:])
    if len(points) < 4 or len(points) % 2:
        raise ParameterError("points", list(req.points), "waypoints x0, y0, x1, y1, ...: at least two points (m)")
    try:
        return PolylinePath(points)
    except ParameterError as err:   # a repeated waypoint: name the goal's field
        raise ParameterError(err.name.replace("trajectory.waypoints", "points"), err.value, err.allowed) from None


def _limits(traj: CPTrajectory) -> PathLimits:
    dt = traj.scaling.duration / (LIMIT_SAMPLES - 1)
    return path_limits(traj, dt, LIMIT_SAMPLES)


def build_trajectory(req: GoalRequest, current_xy: np.ndarray, limits: GoalLimits) -> CPTrajectory:
    """The goal's path with its time scaling and posture profile, checked against ``limits``."""
    path = build_path(req, current_xy)
    scaling = _choice("scaling", req.scaling, tuple(TIME_SCALINGS), empty="quintic")
    extra = {}
    if scaling == "trapezoidal":
        blend = _finite("blend", req.blend, "dimensionless")
        extra["blend"] = blend if blend != 0.0 else 0.25
        if not 0.0 < extra["blend"] <= 0.5:
            raise ParameterError("blend", req.blend, "a ramp fraction in (0, 0.5], or 0 for 0.25")
    mode = _choice("posture", req.posture, POSTURE_MODES, empty="free")
    phi0, phi1 = _finite("phi_start", req.phi_start, "rad"), _finite("phi_end", req.phi_end, "rad")
    posture = PostureProfile(mode, phi0, phi1 if mode == "linear" else phi0)
    duration = _finite("duration", req.duration, "s")
    speed = _finite("peak_speed", req.peak_speed, "m/s")
    lo, hi = limits.duration_min, limits.duration_max
    if duration == 0.0:
        if speed <= 0.0:
            raise ParameterError("duration", req.duration, f"a duration in [{lo:g}, {hi:g}] s, or 0 with a "
                                 f"peak_speed > 0 (m/s)")
        unit = CPTrajectory(path, make_time_scaling(scaling, 1.0, **extra), posture)
        duration = _limits(unit).v / speed      # the peak speed scales as 1/T
        if not lo <= duration <= hi:
            raise ParameterError("peak_speed", req.peak_speed, f"a speed giving a duration in [{lo:g}, {hi:g}] s "
                                 f"(this path at {speed:g} m/s takes {duration:.6g} s)")
    elif not lo <= duration <= hi:
        raise ParameterError("duration", req.duration, f"a duration in [{lo:g}, {hi:g}] s (goals.duration_min, "
                             f"goals.duration_max)")
    traj = CPTrajectory(path, make_time_scaling(scaling, duration, **extra), posture)
    lim = _limits(traj)
    # Caps: v ~ 1/T, a ~ 1/T²: say the shortest duration that would pass.
    for what, value, cap, unit, power in (("peak speed", lim.v, limits.speed_max, "m/s", 1),
                                          ("peak acceleration", lim.a, limits.acceleration_max, "m/s^2", 2),
                                          ("posture rate", lim.phid, limits.posture_rate_max, "rad/s", 1),
                                          ("posture acceleration", lim.phidd, limits.posture_acceleration_max,
                                           "rad/s^2", 2)):
        if value > cap:
            shortest = duration * (value / cap) ** (1.0 / power)
            raise ParameterError("duration", round(duration, 9), f"a duration of at least {shortest:.4g} s: at "
                                 f"{duration:.4g} s the path's {what} is {value:.4g} {unit}, above the stack's "
                                 f"cap {cap:g} {unit} (goals.{_cap_name(what)})")
    return traj


def _cap_name(what: str) -> str:
    return {"peak speed": "speed_max", "peak acceleration": "acceleration_max", "posture rate": "posture_rate_max",
            "posture acceleration": "posture_acceleration_max"}[what]


def approach(start: CartesianSample, goal: CPTrajectory, limits: GoalLimits) -> CPTrajectory | None:
    """A straight approach from the rest point ``start`` to ``goal``'s first sample, rest to
    rest (quintic), or None when it starts there already. Its duration keeps the peak speed
    at ``goals.approach_speed`` and every cap (speed, acceleration, posture) respected."""
    first = goal.sample(0.0)
    d = float(np.hypot(*(first.x - start.x)))
    specified = first.phi_specified
    dphi = abs(first.phi - start.phi) if specified else 0.0
    if d <= SAME_POINT and dphi <= SAME_POINT:
        return None
    # Quintic: peak speed 15/8·L/T, peak acceleration 10/√3·L/T².
    T = max(APPROACH_MIN_TIME, 15.0 * d / (8.0 * min(limits.approach_speed, limits.speed_max)),
            math.sqrt(10.0 / math.sqrt(3.0) * d / limits.acceleration_max),
            15.0 * dphi / (8.0 * limits.posture_rate_max),
            math.sqrt(10.0 / math.sqrt(3.0) * dphi / limits.posture_acceleration_max))
    posture = PostureProfile("linear", start.phi, first.phi) if specified else PostureProfile("free", start.phi)
    if d > SAME_POINT:
        path = LinePath(start.x, first.x)
    else:   # a posture change on the spot: a zero-length line is not a path, so a point path
        path = _PointPath(start.x)
    return CPTrajectory(path, make_time_scaling("quintic", T), posture)


class _PointPath:
    """A path that stays at one point (an approach that only turns the posture)."""

    name = "point"

    def __init__(self, x):
        self.x = np.array(x, dtype=float)
        self._zero = np.zeros(2)

    def evaluate(self, sigma):
        return self.x, self._zero, self._zero

    @property
    def length(self):
        return 0.0

    def describe(self):
        return {"kind": "point", "at": self.x.tolist()}


@dataclass
class Segment:
    """One piece of a plan: a CP trajectory from plan time ``t0`` (s), and its role:
    ``stop`` (a cancel profile), ``approach`` or ``path``. ``counts``: its σ is the goal's
    progress (the path, and a cancel's stop along the path)."""

    trajectory: CPTrajectory
    t0: float
    role: str
    counts: bool = False

    def __post_init__(self):
        if self.role == "path":
            self.counts = True

    @property
    def t1(self) -> float:
        return self.t0 + self.trajectory.scaling.duration


@dataclass
class MotionPlan:
    """What the path server follows for one goal: segments back to back in plan time (s)."""

    segments: list[Segment] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.segments[-1].t1 if self.segments else 0.0

    def _segment(self, t: float) -> Segment:
        for seg in self.segments:
            if t < seg.t1:
                return seg
        return self.segments[-1]

    def sample(self, t: float, index: int = 0) -> CartesianSample:
        """The target at plan time ``t`` (s); after the end, the last one at rest."""
        seg = self._segment(t)
        s = seg.trajectory.sample(min(t, seg.t1) - seg.t0, index=index)
        return CartesianSample(t=t, x=s.x, xd=s.xd, xdd=s.xdd, phi=s.phi, phid=s.phid, phidd=s.phidd,
                               phi_specified=s.phi_specified, index=index, final=t >= self.duration)

    def progress(self, t: float) -> float:
        """σ of the goal's path at plan time ``t``: of the newest segment that counts and has
        begun (0 before the path, e.g. during an approach)."""
        out = 0.0
        for seg in self.segments:
            if seg.t0 > t:
                break
            if seg.counts:
                out = float(seg.trajectory.scaling(min(t, seg.t1) - seg.t0)[0])
        return out

    def end(self) -> CartesianSample:
        return self.sample(self.duration)

    def stop(self, t: float, acceleration_max: float = math.inf) -> "MotionPlan":
        """The cancel profile from plan time ``t``: along the current segment to rest with
        its scaling's own deceleration (:class:`StopScaling` over the scaling's ramp time),
        as a plan starting at 0 (= t). Where that would pass the segment's end, the stop is
        shortened to come to rest half way between here and the end, as long as its peak
        acceleration (about 2.9·|ẋ|/T for the quintic) stays within ``acceleration_max``
        (m/s²); otherwise the segment just finishes (it is near its end, slowing down)."""
        seg = self._segment(t)
        if t >= self.duration:
            last = self.segments[-1]
            rest = CPTrajectory(last.trajectory.path, _Shifted(last.trajectory.scaling, last.trajectory.scaling.duration),
                                last.trajectory.posture)
            return MotionPlan([Segment(rest, 0.0, "stop", counts=last.counts)])
        traj = seg.trajectory
        s, sd, sdd = traj.scaling(t - seg.t0)
        stop = StopScaling(s, sd, sdd, max(stop_time(traj.scaling), 1e-3))
        if stop.end >= 1.0 and sd > 0.0:
            # σ̈0 T²/12 + σ̇0 T/2 = (1 − σ0)/2: rest half way to the end.
            a, b, c = sdd / 12.0, sd / 2.0, -(1.0 - s) / 2.0
            T = -c / b if abs(a) < 1e-12 else (-b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a)
            speed = sd * max(traj.path.length, 1e-12)
            if T > 0 and 2.9 * speed / T <= acceleration_max:
                stop = StopScaling(s, sd, sdd, max(T, 1e-3))
        if stop.end >= 1.0 or sd <= 0.0 and sdd <= 0.0:
            # Would pass the end (or is at rest already): the rest of this segment is the stop.
            rest = CPTrajectory(traj.path, _Shifted(traj.scaling, t - seg.t0), traj.posture)
        else:
            rest = CPTrajectory(traj.path, stop, traj.posture)
        return MotionPlan([Segment(rest, 0.0, "stop", counts=seg.counts)])

    def then(self, other: "MotionPlan") -> "MotionPlan":
        """This plan followed by ``other`` (a preempting goal after the old goal's stop)."""
        shift = self.duration
        ours = [Segment(s.trajectory, s.t0, s.role, counts=False) for s in self.segments]   # another goal's
        return MotionPlan(ours + [Segment(s.trajectory, s.t0 + shift, s.role, s.counts) for s in other.segments])


class _Shifted:
    """A time scaling seen from ``offset`` s on (the rest of a segment after a cancel)."""

    def __init__(self, scaling, offset: float):
        self.scaling = scaling
        self.offset = offset
        self.name = scaling.name
        self.duration = max(scaling.duration - offset, 1e-3)

    def __call__(self, t):
        return self.scaling(t + self.offset)


def hold_sample(x, phi: float, phi_specified: bool, index: int = 0, t: float = 0.0) -> CartesianSample:
    """A target at rest at ``x`` (m), posture ``phi`` (rad; part of the task when specified)."""
    return CartesianSample(t=t, x=np.array(x, dtype=float), xd=np.zeros(2), xdd=np.zeros(2), phi=float(phi),
                           phi_specified=phi_specified, index=index)


def plan_goal(req: GoalRequest, start: CartesianSample, limits: GoalLimits,
              before: MotionPlan | None = None) -> MotionPlan:
    """The plan of goal ``req`` from the rest point ``start`` (the current target, or where a
    preempted goal's stop ``before`` comes to rest); raises :class:`ParameterError`."""
    if isinstance(req.phi_start, float) and math.isnan(req.phi_start):   # NaN: from the current posture
        req = dataclasses.replace(req, phi_start=float(start.phi))
    traj = build_trajectory(req, start.x, limits)
    first = traj.sample(0.0)
    d = float(np.hypot(*(first.x - start.x)))
    dphi = abs(first.phi - start.phi) if first.phi_specified else 0.0
    if limits.start_policy == "reject" and max(d, dphi) > limits.start_tolerance:
        raise ParameterError("start", [round(float(v), 6) for v in first.x], f"a path starting within "
                             f"goals.start_tolerance = {limits.start_tolerance:g} m of the current target "
                             f"({start.x[0]:.6g}, {start.x[1]:.6g}) m (it is {d:.4g} m away; "
                             f"goals.start_policy: approach prepends an approach)")
    segments = []
    lead = approach(start, traj, limits)
    if lead is not None:
        segments.append(Segment(lead, 0.0, "approach"))
    t0 = segments[-1].t1 if segments else 0.0
    segments.append(Segment(traj, t0, "path"))
    plan = MotionPlan(segments)
    return before.then(plan) if before is not None else plan


def goal_objective(name: str, cfg: Mapping[str, Any], mechanism):
    """The objective a goal names for its time (``objective``), built as the stack's own is
    (:func:`redlink.scenario.build_objective`, with the stack's ``resolver.objective_*``
    settings), or a :class:`ParameterError` naming the field: an unknown name, or one not
    defined for this mechanism."""
    from .objectives import OBJECTIVES
    from .scenario import build_objective
    try:
        objective = build_objective({**cfg, "resolver.objective": name})
    except (UnknownNameError, ParameterError, KeyError, TypeError, ValueError) as err:
        raise ParameterError("objective", name, f"empty (the resolver's own) or a registered objective: "
                             f"{', '.join(sorted(OBJECTIVES))} ({' '.join(str(err).split())[:160]})") from None
    if not objective.supports(mechanism):
        raise ParameterError("objective", name, f"an objective defined for mechanism "
                             f"{getattr(mechanism, 'name', '?')!r}")
    return objective


def beyond_reach(mechanism, x) -> str | None:
    """Why point ``x`` (m) is out of a serial arm's reach (farther from the base than the
    sum of its links), or None (within it, or a mechanism without a reach, e.g. a closed
    chain: the resolver's own check then decides)."""
    reach = getattr(mechanism, "reach", None)
    if isinstance(reach, (int, float)) and hasattr(mechanism, "base"):
        r = float(np.hypot(*(np.asarray(x, dtype=float) - np.asarray(mechanism.base, dtype=float)[:2])))
        if r > reach * (1 + 1e-9):
            return f"{r:.4g} m from the base, beyond the arm's reach {reach:.4g} m"
    return None


def first_unreachable(plan: MotionPlan, resolver, q: np.ndarray, samples: int,
                      objective=None) -> tuple[int, CartesianSample, str] | None:
    """Follow ``plan`` through a copy of ``resolver`` in continuation from ``q`` (rad) at
    ``samples`` evenly spaced points; the first it cannot meet (unreachable, invalid, too
    few joints, low transmission) as (sample number, the target, the resolver's reason), or
    None when every one is met. The copy leaves the stack's resolver untouched; with
    ``objective`` (a goal's override) the copy optimises that one, as the stack will."""
    from .redundancy import ResolverStatus
    probe = copy.deepcopy(resolver)
    if objective is not None:
        probe.set_objective(objective)
    probe.reset(np.asarray(q, dtype=float))
    samples = max(2, int(samples))
    dt = plan.duration / (samples - 1) if plan.duration > 0 else 1e-3
    bad = (ResolverStatus.UNREACHABLE, ResolverStatus.INVALID_TARGET, ResolverStatus.TOO_FEW_JOINTS,
           ResolverStatus.LOW_TRANSMISSION)
    for i in range(samples):
        target = plan.sample(i * dt, index=i)
        far = beyond_reach(resolver.mechanism, target.x)
        if far is not None:
            return i, target, far
        step = probe.step(target, dt)
        if step.status in bad:
            return i, target, step.status_text or step.status.name.lower()
    return None


def check_reachable(plan: MotionPlan, resolver, q: np.ndarray, samples: int, objective=None) -> None:
    """:func:`first_unreachable` as a :class:`ParameterError` naming the point."""
    found = first_unreachable(plan, resolver, q, samples, objective)
    if found is None:
        return
    i, target, why = found
    where = [round(float(v), 6) for v in target.x]
    raise ParameterError("path", where,
                         f"a path inside the workspace: the point ({where[0]:g}, {where[1]:g}) m at "
                         f"t = {target.t:.4g} s (sample {i} of {samples}, progress "
                         f"{plan.progress(target.t):.3f}) cannot be reached: {why}")


# ------------------------------------------------------------------ streaming
def _saturate(v: np.ndarray, cap: float) -> np.ndarray:
    """``v`` scaled down to norm ``cap`` when longer (direction kept)."""
    n = float(np.linalg.norm(v))
    return v * (cap / n) if n > cap else v


class StreamFollower:
    """Streamed Cartesian commands (a teleoperation, a planner: any rate, any steps) turned
    into one target a control period, continuous in position and velocity, within caps,
    with a watchdog (issue 14, "Streaming").

    The reference r (end-effector position, m; and the posture φ, rad, while the commands
    specify it) follows the newest command c as a critically damped second-order system
    of bandwidth ω whose acceleration and speed are capped (semi-implicit Euler, step dt):

        a = sat_amax( ω² (c − r) − 2 ω ṙ ),   ṙ ← sat_vmax(ṙ + a dt),   r ← r + ṙ dt

    (sat_c(v): v scaled to norm c when longer; position and posture each with their own
    caps). With no saturation the step response has no overshoot (both poles at −ω).

    Watchdog: a command older than ``timeout`` (target time minus the time it arrived)
    is no longer followed: the reference decelerates to rest at most at ``a_max``
    (a = sat_amax(−ṙ/dt)) and holds there; that is one *stale* event. The follower is
    ``active`` from the first command until it is at rest after the watchdog fired.
    """

    #: m/s, rad/s: slower than this after the watchdog fired is at rest.
    REST = 1e-9

    def __init__(self, dt: float, timeout: float, bandwidth: float, speed_max: float, acceleration_max: float,
                 posture_rate_max: float, posture_acceleration_max: float):
        self.dt, self.timeout, self.omega = float(dt), float(timeout), float(bandwidth)
        self.v_max, self.a_max = float(speed_max), float(acceleration_max)
        self.w_max, self.alpha_max = float(posture_rate_max), float(posture_acceleration_max)
        self.active = False
        self.command_x = self.command_phi = None
        self.received_at = -math.inf     # s, the stack's time the newest command arrived
        self.r = np.zeros(2)
        self.v = np.zeros(2)
        self.phi = 0.0
        self.w = 0.0
        self.phi_specified = False

    def command(self, x, phi: float, phi_specified: bool, received_at: float, hold: CartesianSample,
                phi_now: float) -> bool:
        """A new command (already checked finite and reachable), arrived at ``received_at``
        (s). The first one after rest starts from ``hold`` (the target the stack holds);
        a posture specified after a free one starts from ``phi_now`` (the arm's measured φ).
        True when it started the stream."""
        started = not self.active
        if started:
            self.active = True
            self.r, self.v = np.array(hold.x, dtype=float), np.zeros(2)
            self.phi, self.w, self.phi_specified = float(hold.phi), 0.0, bool(hold.phi_specified)
        if phi_specified and not self.phi_specified:
            self.phi, self.w = float(phi_now), 0.0
        self.phi_specified = bool(phi_specified)
        self.command_x = np.array(x, dtype=float)
        self.command_phi = float(phi)
        self.received_at = float(received_at)
        return started

    def stale(self, t: float) -> bool:
        """Is the newest command older than the timeout at target time ``t`` (s)?"""
        return self.command_x is not None and t - self.received_at > self.timeout

    def sample(self, t: float, index: int) -> tuple[CartesianSample, bool]:
        """The next period's target (at time ``t``, s) and whether the watchdog fired now."""
        fired = self.stale(t)
        if fired:
            self.command_x = self.command_phi = None
        dt, w = self.dt, self.omega
        if self.command_x is not None:
            a = _saturate(w * w * (self.command_x - self.r) - 2.0 * w * self.v, self.a_max)
            alpha = float(np.clip(w * w * (self.command_phi - self.phi) - 2.0 * w * self.w,
                                  -self.alpha_max, self.alpha_max)) if self.phi_specified else 0.0
        else:   # the watchdog: to rest within the caps
            a = _saturate(-self.v / dt, self.a_max)
            alpha = float(np.clip(-self.w / dt, -self.alpha_max, self.alpha_max))
        v_old, w_old = self.v, self.w
        self.v = _saturate(self.v + a * dt, self.v_max)
        self.w = float(np.clip(self.w + alpha * dt, -self.w_max, self.w_max))
        self.r = self.r + self.v * dt
        self.phi += self.w * dt
        if self.command_x is None and np.linalg.norm(self.v) < self.REST and abs(self.w) < self.REST:
            self.v, self.w, self.active = np.zeros(2), 0.0, False
        sample = CartesianSample(t=t, x=self.r.copy(), xd=self.v.copy(), xdd=(self.v - v_old) / dt, phi=self.phi,
                                 phid=self.w, phidd=(self.w - w_old) / dt, phi_specified=self.phi_specified,
                                 index=index)
        return sample, fired
