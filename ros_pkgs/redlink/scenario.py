"""Build the core objects of a scenario from its validated parameters.

The ROS nodes and :mod:`redlink.runner` call these same functions, so the stack and the
one-process runner are built from identical objects (and give identical numbers).

Closed chains (``five_bar``, ``closed_6dof``, ``four_bar``) are simulated and controlled in
their actuated coordinates (:mod:`redlink.dynamics.closed_chain_dynamics`); their forward
kinematics has no posture, so :func:`end_effector_pose` gives φ = NaN for them.
Actuator failures scheduled by ``sim.failures`` are parsed once here
(:func:`build_failure_schedule`) into control steps, so every node applies a failure at
the same step k and lockstep runs stay deterministic.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .control import ComputedTorqueController, FirstOrderDemandFilter
from .dynamics import JOINT_MODES, FaultTolerantController, JointModes, Plant
from .mechanisms import ClosedChain, make_mechanism
from .mechanisms.presets import LECTURE_RATIOS
from .objectives import Objective, make_objective
from .redundancy import FaultTolerantResolver, RedundancyResolver, make_resolver
from .redundancy.start import optimum_start
from .trajectory import trajectory_from_config
from .validation import ParameterError

NS_PER_S = 1_000_000_000


def _nonempty(cfg, key):
    v = cfg.get(key)
    return None if v is None or (isinstance(v, list) and len(v) == 0) else v


def build_mechanism(cfg: Mapping[str, Any]):
    """The true mechanism of the scenario (``mechanism.*``)."""
    preset = cfg["mechanism.preset"]
    overrides: dict[str, Any] = {}
    for key in ("lengths", "masses", "com", "gyration", "q_min", "q_max", "qd_max", "tau_max"):
        v = _nonempty(cfg, f"mechanism.{key}")
        if v is not None:
            overrides[key] = v
    is_serial_preset = preset in LECTURE_RATIOS or preset in ("two_link_report", "uniform", "serial")
    armature = _nonempty(cfg, "mechanism.armature")
    if armature is not None:
        if not is_serial_preset:
            raise ParameterError("mechanism.armature", armature, f"serial arms only (the {preset} closed chain "
                                 f"has no rotor-inertia model): leave it empty")
        overrides["armature"] = armature
    if is_serial_preset:
        if cfg["mechanism.tip_mass"] >= 0.0:
            overrides["tip_mass"] = cfg["mechanism.tip_mass"]
        overrides["base"] = cfg["mechanism.base"]
        overrides["gravity"] = cfg["mechanism.gravity"]
    if preset in LECTURE_RATIOS:
        overrides["first_length"] = cfg["mechanism.first_length"]
    elif preset == "two_link_report":
        overrides["mu"] = cfg["mechanism.mu"]
    elif preset == "uniform":
        overrides["n"] = int(cfg["mechanism.n"])
        overrides["reach"] = cfg["mechanism.reach"]
    elif cfg["mechanism.gravity"] > 0.0:
        overrides["gravity"] = cfg["mechanism.gravity"]  # closed chains: no base or tip mass, but gravity
    if not is_serial_preset:
        overrides["tau_normalisation"] = cfg.get("mechanism.tau_normalisation", "analytic")
    try:
        return make_mechanism(preset, **overrides)
    except ParameterError as err:
        if not err.name.startswith(("mechanism.", "mechanism")):
            raise ParameterError("mechanism." + err.name, err.value, err.allowed) from None
        raise


def build_objective(cfg: Mapping[str, Any]) -> Objective:
    name = cfg["resolver.objective"]
    if name == "transmission_manipulability":
        return make_objective(name, exponent=cfg["resolver.objective_exponent"])
    if name == "weighted_sum":
        names, weights = cfg["resolver.objective_terms"], cfg["resolver.objective_weights"]
        if not names or len(names) != len(weights):
            raise ParameterError("resolver.objective_weights", weights,
                                 f"one weight per term of resolver.objective_terms ({len(names)} terms, at least one)")
        terms = [{"name": n, "weight": w} for n, w in zip(names, weights)]
        for t in terms:
            if t["name"] == "transmission_manipulability":
                t["exponent"] = cfg["resolver.objective_exponent"]
        return make_objective(name, terms=terms)
    try:
        return make_objective(name)
    except ParameterError as err:
        raise ParameterError("resolver.objective", err.value, err.allowed) from None


def build_resolver(cfg: Mapping[str, Any], mechanism) -> RedundancyResolver:
    method = cfg["resolver.method"]
    common = dict(condition_limit=cfg["resolver.condition_limit"], tau_threshold=cfg["resolver.tau_threshold"])
    if method == "optimum":
        params = dict(mode=cfg["resolver.mode"], elbow=cfg["resolver.elbow"], xatol=cfg["resolver.xatol"],
                      seed=cfg["resolver.seed"], **common)
    else:
        params = dict(gain=cfg["resolver.gain"], damping=cfg["resolver.damping"],
                      singular_epsilon=cfg["resolver.singular_epsilon"], **common)
        if method == "segmented":
            params.update(segments=cfg["resolver.segments"], segment_delay=cfg["resolver.segment_delay"])
    resolver = make_resolver(method, mechanism, build_objective(cfg), **params)
    # Failed joints: the optimum method falls back to gradient projection (by composition).
    resolver = resolver if resolver.native_failed_joints else FaultTolerantResolver(resolver)
    # A change of the task between targets (posture held, then free) blends as a run-time change.
    resolver.task_blend_time = cfg["resolver.blend_time"]
    return resolver


#: λ below −1 − this is refused (:func:`check_self_motion_gain`): the power iteration's
#: estimate of a flat direction at −1 is not an instability.
SELF_MOTION_MARGIN = 1e-3


def check_self_motion_gain(cfg: Mapping[str, Any], mechanism, q, target) -> float | None:
    """Refuse a gradient-projection ``resolver.gain`` whose self-motion step is unstable at
    ``q`` for ``target`` (k·dt·μ >= 2: the setpoint map's dominant eigenvalue λ below −1,
    :func:`redlink.redundancy.gradient_projection.self_motion_multiplier` on a resolver
    built from ``cfg``); returns λ, or None where there is nothing to check (another
    method, gain 0, a closed chain). The largest stable gain there is 2k / (1 − λ).
    Raises :class:`ParameterError` naming ``resolver.gain``."""
    from .redundancy.gradient_projection import self_motion_multiplier
    gain = cfg.get("resolver.gain", 0.0)
    if cfg.get("resolver.method") != "gradient_projection" or not gain > 0.0 or isinstance(mechanism, ClosedChain):
        return None
    dt = cfg["sim.dt"]
    lam = self_motion_multiplier(build_resolver(cfg, mechanism), q, target, dt)
    if lam == -math.inf:
        raise ParameterError("resolver.gain", gain, (
            f"a smaller gain for this arm and objective at sim.dt = {dt:g} s: the self-motion step k·dt·μ must stay "
            f"below 2, and here one step of it alone leaves the task (the resolver holds its setpoint)"))
    if lam < -1.0 - SELF_MOTION_MARGIN:
        raise ParameterError("resolver.gain", gain, (
            f"below {2.0 * gain / (1.0 - lam):.3g} for this arm and objective at sim.dt = {dt:g} s: the self-motion "
            f"step k·dt·μ must stay below 2, and here the setpoint map multiplies a deviation along the task "
            f"manifold by {lam:.3g} per period (stable above -1), so the reference itself would diverge"))
    return lam


def is_joint_space(cfg: Mapping[str, Any]) -> bool:
    """True for the report's joint-space demand (no CP path, no resolver)."""
    return cfg["trajectory.kind"] == "demand_filter"


def build_trajectory(cfg: Mapping[str, Any]):
    """A :class:`CPTrajectory`, or a :class:`JointDemand` for ``trajectory.kind: demand_filter``."""
    if is_joint_space(cfg):
        return JointDemand.from_config(cfg)
    t = {k.split(".", 1)[1]: v for k, v in cfg.items() if k.startswith("trajectory.")}
    return trajectory_from_config(t)


@dataclass(frozen=True)
class JointSample:
    """A joint-space setpoint sample (rad, rad/s, rad/s²)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    index: int = 0
    final: bool = False


class JointDemand:
    """The report's demand: every joint follows θd(t) = θs + (θd0 − θs)(1 − e^(−t/τ))."""

    def __init__(self, demand: FirstOrderDemandFilter, duration: float):
        self.demand = demand
        self.duration = duration

    @classmethod
    def from_config(cls, cfg):
        final = cfg["trajectory.theta_final"]
        start = _nonempty(cfg, "trajectory.theta_start")
        demand = FirstOrderDemandFilter(final, cfg["trajectory.time_constant"],
                                        theta_start=0.0 if start is None else start)
        return cls(demand, cfg["trajectory.duration"] + cfg["trajectory.hold"])

    def sample(self, t: float, index: int = 0, final: bool = False) -> JointSample:
        q, qd, qdd = self.demand.sample(t)
        return JointSample(t, np.asarray(q, dtype=float), np.asarray(qd, dtype=float),
                           np.asarray(qdd, dtype=float), index, final)


def is_closed_chain(mechanism) -> bool:
    """True for a closed-loop mechanism (five-bar, 6-DOF closed chain, four-bar)."""
    return isinstance(mechanism, ClosedChain)


def build_controller(cfg: Mapping[str, Any], mechanism) -> FaultTolerantController:
    """Computed-torque controller with the scenario's gains; its model may differ (tip mass).

    It is wrapped in a :class:`~redlink.dynamics.FaultTolerantController`, which is the
    plain controller (bit for bit) while every joint is healthy and sends zero torque to
    failed joints once told of them. A closed chain is controlled in its actuated
    coordinates (its model is the closed-chain dynamics); it has no tip mass to change.
    """
    model = mechanism
    if cfg["controller.model_tip_mass"] >= 0.0:
        if is_closed_chain(mechanism):
            raise ParameterError("controller.model_tip_mass", cfg["controller.model_tip_mass"],
                                 f"a negative value for the closed chain {mechanism.name!r} (it has no tip mass)")
        model = mechanism.replace(tip_mass=cfg["controller.model_tip_mass"])
    kp = _nonempty(cfg, "controller.kp")
    kd = _nonempty(cfg, "controller.kd")
    for key, v in (("controller.kp", kp), ("controller.kd", kd)):
        if v is not None and len(v) != mechanism.n:
            raise ParameterError(key, v, f"{mechanism.n} gains, one per joint (or empty)")
    return FaultTolerantController(ComputedTorqueController(model, omega_n=cfg["controller.omega_n"], kp=kp,
                                                            kd=kd, backend=_backend(cfg), hold_time=cfg["sim.dt"],
                                                            hold_point=cfg["controller.hold_point"]))


def _backend(cfg):
    return cfg["sim.backend"]


def build_plant(cfg: Mapping[str, Any], mechanism) -> Plant:
    """The simulated arm: a serial chain, or a closed chain in its actuated coordinates
    (the loop closes exactly at every step: the passive angles follow from q)."""
    return Plant(mechanism, integrator=cfg["sim.integrator"], dt=cfg["sim.dt"], substeps=cfg["sim.substeps"],
                 damping=cfg["sim.damping"], backend=_backend(cfg))


#: Control periods of a standing stack (``sim.standing``): without end in practice (31 years at 1 kHz).
STANDING_STEPS = 10 ** 12


def step_count(cfg: Mapping[str, Any], trajectory) -> int:
    """Number of control periods of the run: duration / dt, rounded to the nearest step;
    :data:`STANDING_STEPS` for a standing stack (read only where the node declares
    ``sim.standing``: a node config without it is a node of a run with an end)."""
    if "sim.standing" in cfg and cfg["sim.standing"]:
        return STANDING_STEPS
    duration = cfg["sim.duration"] or trajectory.duration
    return int(round(duration / cfg["sim.dt"]))


def stamp_ns(k: int, dt: float) -> int:
    """Time of step k in integer nanoseconds: every node computes the same stamp."""
    return k * int(round(dt * NS_PER_S))


def initial_state(cfg: Mapping[str, Any], mechanism, trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Start configuration and velocity: ``sim.q0`` / ``sim.qd0`` or, by default, the
    optimum configuration (global search, same objective) at the start of the path, at rest;
    for a serial arm whose start the global search cannot reach (many short links), a local
    optimum (:func:`redlink.redundancy.start.constrained_optimum`). For the joint-space
    demand the default is the demand's start."""
    n = mechanism.n
    q0 = _nonempty(cfg, "sim.q0")
    qd0 = _nonempty(cfg, "sim.qd0")
    if q0 is not None and len(q0) != n:
        raise ParameterError("sim.q0", q0, f"{n} joint angles (or empty)")
    if qd0 is not None and len(qd0) != n:
        raise ParameterError("sim.qd0", qd0, f"{n} joint velocities (or empty)")
    qd0 = np.zeros(n) if qd0 is None else np.asarray(qd0, dtype=float)
    if q0 is not None:
        q0 = np.asarray(q0, dtype=float)
        if is_closed_chain(mechanism):
            closure = mechanism.assemble(q0)
            if not closure.ok:
                raise ParameterError("sim.q0", q0.tolist(), f"actuated joint angles at which the legs of "
                                     f"{mechanism.name} close ({closure.reason})")
        return q0, qd0
    if isinstance(trajectory, JointDemand):
        start = np.asarray(trajectory.sample(0.0).q, dtype=float)
        if start.size != n:
            raise ParameterError("trajectory.theta_final", cfg["trajectory.theta_final"],
                                 f"{n} joint angles, one per joint of {mechanism.name}")
        return start, qd0
    q0, text = optimum_start(mechanism, build_objective(cfg), trajectory.sample(0.0), cfg["sim.dt"],
                             elbow=cfg["resolver.elbow"], seed=cfg["resolver.seed"])
    if q0 is None:
        raise ParameterError("trajectory", trajectory.describe(), f"a path whose start is reachable: {text}")
    return q0, qd0


# ---------------------------------------------------------------- end effector
def end_effector_pose(mechanism, q) -> tuple[float, float, float]:
    """(x, y, φ) of the end effector (m, m, rad); φ is NaN for a closed chain (no posture:
    its forward kinematics gives the pin P only)."""
    pose = mechanism.forward_kinematics(q)
    return float(pose[0]), float(pose[1]), (float(pose[2]) if len(pose) > 2 else math.nan)


def loop_closure_error(plant: Plant) -> float:
    """Largest component of the loop-closure residual (m) at the plant's state; NaN for a
    serial arm. Zero to rounding: the state is the actuated coordinates, the passive angles
    are solved from them at every step, never integrated."""
    if not is_closed_chain(plant.chain):
        return math.nan
    return float(np.max(np.abs(plant.loop_residual())))


# ------------------------------------------------------------ failure schedule
@dataclass(frozen=True)
class ScheduledFailure:
    """Joint ``joint`` goes into ``mode`` at control step ``step`` (the first with
    ``step·dt >= t``); ``entry`` is the ``sim.failures`` text and ``index`` its position."""

    step: int
    t: float
    joint: int
    mode: str
    entry: str
    index: int

    def describe(self) -> str:
        return f"joint {self.joint} {self.mode} by sim.failures[{self.index}] = {self.entry!r}"


_FAILURE_ENTRY = re.compile(r"^\s*([+-]?\d+)\s*:\s*([A-Za-z_]+)\s*@\s*(\S+)\s*$")


def build_failure_schedule(cfg: Mapping[str, Any], mechanism, steps: int | None) -> tuple[ScheduledFailure, ...]:
    """``sim.failures`` as control steps, sorted by step (entries of one step in their order).

    An entry is ``"JOINT:MODE@TIME"``: joint index 0 … n−1, mode ``locked``, ``limp`` or
    ``healthy`` (restore), time (s) within the run, ``[0, steps·dt)``. It applies at the
    first step k with ``k·dt >= TIME`` (computed in integer nanoseconds, so every node
    gets the same k). The sequence must be consistent: a joint cannot fail in the mode it
    is already in, nor be restored when healthy. Raises :class:`ParameterError` naming the
    entry (``sim.failures[i]``), its value and what is allowed.
    """
    entries = list(cfg.get("sim.failures") or [])
    n = mechanism.n
    dt_ns = stamp_ns(1, cfg["sim.dt"])
    end = math.inf if steps is None else steps * cfg["sim.dt"]
    form = f"'JOINT:MODE@TIME', e.g. '2:locked@2.0' (joint 0 … {n - 1}, MODE locked, limp or healthy, TIME in s)"
    parsed = []
    for i, entry in enumerate(entries):
        name = f"sim.failures[{i}]"
        m = _FAILURE_ENTRY.match(str(entry))
        if m is None:
            raise ParameterError(name, entry, form)
        joint, mode, t_text = int(m.group(1)), m.group(2), m.group(3)
        if not 0 <= joint < n:
            raise ParameterError(name, entry, f"a joint index in 0 … {n - 1} (the {mechanism.name} has {n} "
                                 f"actuated joints; got {joint})")
        if mode not in JOINT_MODES:
            raise ParameterError(name, entry, f"a mode locked, limp or healthy (got {mode!r})")
        try:
            t = float(t_text)
        except ValueError:
            t = math.nan
        if not (math.isfinite(t) and 0.0 <= t < end):
            raise ParameterError(name, entry, f"a time in [0, {end:g}) s, within the run (got {t_text!r})")
        step = -(-int(round(t * NS_PER_S)) // dt_ns)  # ceil in integer ns: the first k with k·dt >= t
        parsed.append(ScheduledFailure(step, t, joint, mode, str(entry), i))
    parsed.sort(key=lambda f: (f.step, f.index))
    modes = JointModes(n)
    for f in parsed:
        try:
            modes.set(f.joint, f.mode)
        except ParameterError as err:
            raise ParameterError(f"sim.failures[{f.index}]", f.entry, err.allowed) from None
    return tuple(parsed)
