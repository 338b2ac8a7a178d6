"""Actuator-failure experiment (lecture §1.1 (3), reliability: "no problem if a few
actuators will be broken down").

A redundant arm follows a CP path through the whole loop of the runner
(:func:`redlink.runner.closed_loop`) — resolver
(gradient projection on the remaining joints) → computed-torque controller (zero torque
to the failed joints, :class:`~redlink.dynamics.failures.FaultTolerantController`) →
plant (locked joint: reduced chain; limp joint: zero torque) — while joints fail during
the run. The tracking error of the end effector before and after the failure measures how
well the remaining joints take over the task.

:func:`simulate_with_failures` runs one case; :func:`actuator_failure_experiment` the
study: the lecture's 4R and 5R arms on trajectory B with one joint failing half way (each
joint in turn, locked and limp), and a 10-link arm losing one, two, then three joints.
No ROS, no clock, no files: it returns a table (plain data, JSON-ready).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from ..control import ComputedTorqueController
from ..dynamics import FaultTolerantController, Plant
from ..mechanisms import make_mechanism
from ..objectives import make_objective
from ..redundancy import ResolverStatus, make_resolver
from ..redundancy.start import optimum_start
from ..runner import PathSetpoints, closed_loop
from ..scenario import ScheduledFailure
from ..trajectory import trajectory_from_config
from ..validation import ParameterError, choice, positive_float

__all__ = ["FailureEvent", "FailureRun", "simulate_with_failures", "actuator_failure_experiment"]


@dataclass(frozen=True)
class FailureEvent:
    """Joint ``joint`` goes into ``mode`` ("locked", "limp" or back to "healthy") at time ``t`` (s)."""

    t: float
    joint: int
    mode: str


@dataclass
class FailureRun:
    """Time series of one run (one row per control step) and its headline numbers.

    Attributes: t (s); q, q_des (rad); tau (N·m, applied); x, x_des (m); status (resolver);
    events; error (m) = |x − x_des|; ``ok`` False when the plant diverged (``reason``).
    """

    t: np.ndarray
    q: np.ndarray
    q_des: np.ndarray
    tau: np.ndarray
    x: np.ndarray
    x_des: np.ndarray
    status: np.ndarray
    events: tuple
    ok: bool = True
    reason: str = ""
    extras: dict = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        return np.hypot(*(self.x - self.x_des).T)

    def window(self, t0: float, t1: float = math.inf) -> dict:
        """Max and RMS tracking error (m) and held steps over ``t0 <= t < t1`` (s)."""
        sel = (self.t >= t0 - 1e-12) & (self.t < t1 - 1e-12)
        e = self.error[sel]
        if e.size == 0:
            return {"max_m": math.nan, "rms_m": math.nan, "held_steps": 0, "steps": 0}
        held = np.isin(self.status[sel], [int(s) for s in (ResolverStatus.UNREACHABLE,
                                                            ResolverStatus.TOO_FEW_JOINTS,
                                                            ResolverStatus.INVALID_TARGET)])
        return {"max_m": float(e.max()), "rms_m": float(np.sqrt(np.mean(e ** 2))),
                "held_steps": int(held.sum()), "steps": int(e.size)}


def _start_configuration(mech, objective, traj, dt):
    """The start every run of the stack would take (redlink.scenario.initial_state)."""
    q0, text = optimum_start(mech, objective, traj.sample(0.0), dt)
    if q0 is None:
        raise ParameterError("trajectory", traj.describe(), f"a path whose start is reachable: {text}")
    return q0


def simulate_with_failures(mechanism, trajectory, events: Iterable[FailureEvent] = (), *, dt: float = 1e-3,
                           omega_n: float = 30.0, objective: str = "manipulability", gain: float = 5.0,
                           q0=None, follow_limp: bool = True, damping=0.0) -> FailureRun:
    """Run the loop resolver → controller → plant with joint failures at given times.

    Parameters
    ----------
    mechanism : SerialChain (or ClosedChain) — the true arm; the controller's model is exact.
    trajectory : CPTrajectory, run from t = 0 to its duration at period ``dt`` (s).
    events : :class:`FailureEvent` s, applied at the first step with ``t_k >= event.t``
        to the plant, the controller and the resolver (with the measured q).
    omega_n : computed-torque natural frequency (rad/s).
    objective, gain : the gradient-projection objective and null-space gain.
    q0 : start configuration (rad); default the global optimum at the path start.
    follow_limp : feed the measured angles of limp joints to the resolver every step
        (:meth:`~redlink.redundancy.base.RedundancyResolver.update_failed_positions`).
    damping : the plant's viscous joint damping (N·m·s/rad), e.g. the friction a limp
        joint keeps; the controller's model does not know it.
    """
    dt = positive_float("dt", dt, unit="s")
    obj = make_objective(objective)
    resolver = make_resolver("gradient_projection", mechanism, obj, gain=gain)
    controller = FaultTolerantController(ComputedTorqueController(mechanism, omega_n=omega_n))
    plant = Plant(mechanism, dt=dt, damping=damping)
    q0 = _start_configuration(mechanism, obj, trajectory, dt) if q0 is None else np.asarray(q0, dtype=float)
    events = tuple(events)
    for e in events:
        choice("mode", e.mode, ("healthy", "locked", "limp"))
    steps = int(round(trajectory.duration / dt))
    # By time → by step: the first step with t_k >= t (the runner's schedule is in steps).
    schedule = [ScheduledFailure(max(0, math.ceil((e.t - 1e-12) / dt)), e.t, e.joint, e.mode,
                                 f"{e.t} {e.joint} {e.mode}", i) for i, e in enumerate(sorted(events, key=lambda e: e.t))]
    # The method's own step (guarded=False), as this study always ran: a limp joint may wind
    # past ±π, where the runner's joint-limit guarantee would clamp its setpoint.
    setpoints = PathSetpoints(resolver, trajectory, steps, dt, follow_limp, guarded=False)
    r = closed_loop(mechanism, setpoints, controller, plant, steps, dt, q0,
                    failures=[f for f in schedule if f.step < steps])
    return FailureRun(t=r.t, q=r.q, q_des=r.q_des, tau=r.tau, x=r.x, x_des=r.x_des, status=r.status,
                      events=events, ok=r.ok, reason=r.reason)


def _case_row(run: FailureRun, t_fail: float, settle: float) -> dict:
    before = run.window(0.0, t_fail)
    after = run.window(t_fail)
    settled = run.window(t_fail + settle)
    return {"ok": run.ok, "reason": run.reason, "before": before, "after": after, "after_settled": settled}


def actuator_failure_experiment(arms: Sequence[str] = ("4R", "5R"), modes: Sequence[str] = ("locked", "limp"),
                                trajectory: str = "B", duration: float = 4.0, dt: float = 1e-3,
                                omega_n: float = 30.0, gain: float = 5.0, objective: str = "manipulability",
                                many_links: int = 10, many_failures: Sequence[int] = (2, 5, 8),
                                settle: float = 0.2, limp_damping: Sequence[float] = (0.0, 0.005)) -> dict:
    """The failure study: a table keyed by arm.

    For each arm in ``arms`` (lecture presets) on lecture trajectory ``trajectory``
    (``duration`` s, quintic scaling), one joint fails half way (t = duration / 2), each
    joint in turn and in each mode of ``modes``; plus a healthy reference run. For the
    ``many_links``-link uniform arm (reach 0.5 m; key ``f"uniform{many_links}"``) the
    joints ``many_failures`` lock one after another at 30 %, 50 % and 70 % of the run
    (1, 2, then 3 joints lost), plus a run where they go limp instead.

    Limp cases run once per value of ``limp_damping`` (viscous friction b of every joint
    in the plant, N·m·s/rad, unknown to the controller): without any friction a limp link
    of a horizontal arm spins up under the reaction of the others and the end effector
    loses the path; a little friction (b = 0.005 on the 4R arm) keeps it within a few mm.

    Each row has the tracking error (max, RMS, m) and the resolver's held steps before
    the failure, after it, and after it once ``settle`` s have passed. A locked joint
    near the base can shrink the workspace so that the rest of the path leaves it: those
    steps are held (UNREACHABLE) and count in ``held_steps``.

    Returns
    -------
    dict
        ``{arm: {"healthy": row, "cases": [{"joint": j, "mode": m, "damping": b, **row}, ...]}}``
        and for the many-link arm ``{"healthy": row, "cases": [{"joints": [...], "mode": m,
        "damping": b, "stages": [{"t": t, "lost": k, **window}, ...], **row}]}``; plus
        ``"parameters"``.
    """
    traj = trajectory_from_config({"kind": "lecture", "name": trajectory, "duration": duration})
    t_half = 0.5 * duration
    common = dict(dt=dt, omega_n=omega_n, gain=gain, objective=objective)
    table: dict = {"parameters": {"trajectory": trajectory, "duration_s": duration, "dt_s": dt,
                                  "omega_n": omega_n, "gain": gain, "objective": objective,
                                  "failure_time_s": t_half, "settle_s": settle,
                                  "limp_damping": list(limp_damping)}}
    for arm in arms:
        mech = make_mechanism(arm)
        q0 = _start_configuration(mech, make_objective(objective), traj, dt)
        healthy = simulate_with_failures(mech, traj, (), q0=q0, **common)
        cases = []
        for mode in modes:
            for b in (limp_damping if mode == "limp" else (0.0,)):
                for j in range(mech.n):
                    run = simulate_with_failures(mech, traj, [FailureEvent(t_half, j, mode)], q0=q0, damping=b,
                                                 **common)
                    cases.append({"joint": j, "mode": mode, "damping": b, **_case_row(run, t_half, settle)})
        table[arm] = {"healthy": _case_row(healthy, t_half, settle), "cases": cases}
    if many_links:
        mech = make_mechanism("uniform", n=int(many_links), reach=0.5)
        q0 = _start_configuration(mech, make_objective(objective), traj, dt)
        healthy = simulate_with_failures(mech, traj, (), q0=q0, **common)
        times = [f * duration for f in (0.3, 0.5, 0.7)][:len(many_failures)]
        cases = []
        for mode in modes:
            for b in (limp_damping if mode == "limp" else (0.0,)):
                events = [FailureEvent(tf, j, mode) for tf, j in zip(times, many_failures)]
                run = simulate_with_failures(mech, traj, events, q0=q0, damping=b, **common)
                bounds = list(times) + [math.inf]
                stages = [{"t": float(bounds[i]), "lost": i + 1, **run.window(bounds[i], bounds[i + 1])}
                          for i in range(len(times))]
                cases.append({"joints": list(many_failures), "mode": mode, "damping": b, "stages": stages,
                              **_case_row(run, times[0], settle)})
        table[f"uniform{many_links}"] = {"healthy": _case_row(healthy, times[0], settle), "cases": cases}
    return table
