"""The whole loop in one process, without ROS: trajectory → resolver → controller → plant.

It is built from the same objects as the nodes (:mod:`redlink.scenario`) and follows the
same lockstep order, so it is both the fast path for sweeps and the oracle the ROS stack
is checked against. :func:`closed_loop` is the loop, written once: :func:`run` (a
scenario), the failure study (:func:`redlink.analysis.failure_experiment.simulate_with_failures`)
and the experiments' tracking of a recorded setpoint stream all call it. At step k (t_k = k·dt):

1. the setpoint source gives the joint setpoint (q_d, q̇_d, q̈_d) at t_k: a resolver
   over the CP path (:class:`PathSetpoints`), or a joint demand or a recorded stream
   (:class:`JointSetpoints`);
2. the controller computes τ_k from the plant state (q_k, q̇_k) and the setpoint;
3. the plant integrates τ_k (held over the step) to (q_{k+1}, q̇_{k+1}).

Before 1., the failures ``sim.failures`` schedules for step k are applied to the plant
(a lock is an impact: q̇ changes), the controller (zero torque to failed joints) and the
resolver (``set_failed_joints`` with the measured q_k: the task is redistributed over the
remaining joints); while a joint is limp the resolver gets the measured angles every step
(``update_failed_positions``). The stack does the same at the same steps (the simulator
publishes ``/joint_modes``; the resolver and the controller wait for it at a scheduled
step, and for ``/joint_states`` k while a joint is limp).

Closed chains have no posture: ``phi`` is NaN for them, and ``extras["loop_residual_max_m"]``
is the largest loop-closure residual over the run.

>>> from redlink.config import load_scenario
>>> result = run(load_scenario("lecture_4r_B", {"trajectory.duration": 0.2, "trajectory.hold": 0.0}))
>>> result.steps, bool(result.ok)
(200, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from . import scenario as sc
from .control.tracking import TrackingMonitor
from .redundancy import ResolverStatus


@dataclass
class RunResult:
    """Time series of one run; arrays have one row per control step (k = 0 … steps−1).

    Attributes (units SI): t (s); q, qd (rad, rad/s) the plant state at t_k; q_des, qd_des,
    qdd_des the setpoint; tau (N·m) the applied torque; x_des, x (m) the target and actual
    end-effector positions; phi (rad) the actual posture; w, w_p, tau_index,
    objective_value, condition_number, solve_time (s), iterations, status per resolver step.
    ``extras``: ``failures`` (the applied schedule: step, t, joint, mode), ``joint_modes``
    (the modes at the end), ``loop_residual_max_m`` (closed chains, else NaN).
    """

    cfg: dict
    mechanism: Any
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_des: np.ndarray
    qd_des: np.ndarray
    qdd_des: np.ndarray
    tau: np.ndarray
    x_des: np.ndarray
    x: np.ndarray
    phi: np.ndarray
    w: np.ndarray
    w_p: np.ndarray
    tau_index: np.ndarray
    objective_value: np.ndarray
    condition_number: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    ok: bool = True
    reason: str = ""
    extras: dict = field(default_factory=dict)
    saturated: np.ndarray | None = None   # (steps, n) joints clipped by the controller or the plant

    @property
    def steps(self) -> int:
        return int(self.t.shape[0])

    def tracking_error(self) -> np.ndarray:
        """Cartesian distance between target and actual end effector (m) per step."""
        return np.hypot(*(self.x - self.x_des).T)

    def joint_error(self) -> np.ndarray:
        return self.q_des - self.q


class PathSetpoints:
    """Setpoints from a resolver over a CP path: step k resolves the target at t_k
    (``resolver.resolve``: its blend and joint-limit guarantee, as the resolver node;
    ``guarded`` False: the method's own ``step``, as the failure study runs it, where a
    limp joint may wind past its limits). Failed joints reach the resolver:
    ``set_failed_joints`` with the measured q when the modes change,
    ``update_failed_positions`` every step while a joint is limp (unless ``follow_limp``
    is False)."""

    def __init__(self, resolver, trajectory, steps: int, dt: float, follow_limp: bool = True, guarded: bool = True):
        self.resolver, self.trajectory, self.steps, self.dt = resolver, trajectory, steps, dt
        self.follow_limp = follow_limp
        self._solve = resolver.resolve if guarded else resolver.step

    def start(self, q0):
        self.resolver.reset(q0)

    def joints_failed(self, locked, limp, q):
        self.resolver.set_failed_joints(locked, limp, q=q)

    def limp_moved(self, q):
        if self.follow_limp:
            self.resolver.update_failed_positions(q)

    def __call__(self, k: int, tk: float):
        """``(x_des, setpoint or None to keep the last, the resolver's report)``."""
        target = self.trajectory.sample(tk, index=k, final=(k == self.steps - 1))
        rs = self._solve(target, self.dt)
        return target.x, ((rs.q, rs.qd, rs.qdd) if rs.has_setpoint else None), rs


class JointSetpoints:
    """Setpoints given in joint space: a demand with ``sample(t, index) -> (q, qd, qdd)``
    (the report's demand filter), or recorded arrays (``q``, ``qd``, ``qdd`` (steps, n),
    ``x_des`` (steps, 2)). ``x_des`` defaults to the forward kinematics of the setpoint."""

    def __init__(self, mechanism, demand=None, *, q=None, qd=None, qdd=None, x_des=None):
        self.mechanism, self.demand = mechanism, demand
        self.q, self.qd, self.qdd, self.x_des = q, qd, qdd, x_des

    def start(self, q0):
        pass

    def joints_failed(self, locked, limp, q):
        pass

    def limp_moved(self, q):
        pass

    def __call__(self, k: int, tk: float):
        if self.demand is not None:
            js = self.demand.sample(tk, index=k)
            sp = (js.q, js.qd, js.qdd)
        else:
            sp = (self.q[k], self.qd[k], self.qdd[k])
        x_des = self.mechanism.forward_kinematics(sp[0])[:2] if self.x_des is None else self.x_des[k]
        return x_des, sp, None


def closed_loop(mechanism, setpoints, controller, plant, steps: int, dt: float, q0, qd0=None, *,
                failures=(), tracking=None, cfg=None, progress: Callable[[int, int], None] | None = None) -> RunResult:
    """The loop of the module docstring: ``steps`` periods of ``dt`` (s) from (q0, qd0).

    ``setpoints``: :class:`PathSetpoints` (a resolver over a CP path) or
    :class:`JointSetpoints` (a joint demand or a recorded stream). ``failures``: objects
    with ``step``, ``joint``, ``mode`` (:func:`redlink.scenario.build_failure_schedule`),
    applied before step ``step``. ``tracking``: a
    :class:`~redlink.control.tracking.TrackingMonitor` that can stop the run (tracking
    impossible), or None. The run also stops where the plant diverges; arrays then end
    with the last step.
    """
    n = mechanism.n
    schedule = sorted(failures, key=lambda f: f.step)
    applied = []
    qd0 = np.zeros(n) if qd0 is None else qd0
    plant.reset(q0, qd0)
    loop_residual = sc.loop_closure_error(plant)
    setpoints.start(q0)
    out = {k: np.full((steps, n), np.nan) for k in ("q", "qd", "q_des", "qd_des", "qdd_des", "tau")}
    x_des = np.full((steps, 2), np.nan)
    x = np.full((steps, 2), np.nan)
    scal = {k: np.full(steps, np.nan) for k in ("phi", "w", "w_p", "tau_index", "objective_value",
                                                 "condition_number", "solve_time")}
    iterations = np.zeros(steps, dtype=int)
    status = np.zeros(steps, dtype=int)
    saturated = np.zeros((steps, n), dtype=bool)
    t = np.arange(steps) * dt
    ok, reason = True, ""
    setpoint = (q0, np.zeros(n), np.zeros(n))
    for k in range(steps):
        tk = sc.stamp_ns(k, dt) / sc.NS_PER_S
        changed = False
        while schedule and schedule[0].step == k:
            f = schedule.pop(0)
            plant.set_joint_mode(f.joint, f.mode)
            controller.set_joint_mode(f.joint, f.mode)
            applied.append({"step": k, "t": tk, "joint": f.joint, "mode": f.mode})
            changed = True
        state = plant.state
        if changed:
            setpoints.joints_failed(plant.locked_mask, plant.limp_mask, state.q)
        elif plant.limp_mask.any():
            setpoints.limp_moved(state.q)
        x_des[k], sp, rs = setpoints(k, tk)
        if sp is not None:
            setpoint = sp
        if rs is not None:
            scal["w"][k], scal["w_p"][k], scal["tau_index"][k] = rs.w, rs.w_p, rs.tau
            scal["objective_value"][k], scal["condition_number"][k] = rs.objective_value, rs.condition_number
            scal["solve_time"][k], iterations[k], status[k] = rs.solve_time, rs.iterations, int(rs.status)
        ctl = controller.compute(state.q, state.qd, *setpoint)
        out["q"][k], out["qd"][k] = state.q, state.qd
        out["q_des"][k], out["qd_des"][k], out["qdd_des"][k] = setpoint
        px, py, scal["phi"][k] = sc.end_effector_pose(mechanism, state.q)
        x[k] = px, py
        new = plant.step(ctl.tau)
        out["tau"][k] = new.tau_applied
        saturated[k] = ctl.saturated | new.saturated
        stop = new.reason if new.diverged else (
            tracking.update(new.t, new.q, new.tau_applied) if tracking is not None else None)
        if stop is not None:    # diverged, or tracking impossible (as the simulator node stops)
            ok, reason = False, stop
            keep = k + 1
            t = t[:keep]
            out = {kk: v[:keep] for kk, v in out.items()}
            x_des, x, saturated = x_des[:keep], x[:keep], saturated[:keep]
            scal = {kk: v[:keep] for kk, v in scal.items()}
            iterations, status = iterations[:keep], status[:keep]
            break
        loop_residual = max(loop_residual, sc.loop_closure_error(plant))
        if progress is not None:
            progress(k + 1, steps)
    extras = {"failures": applied, "joint_modes": list(plant.joint_modes), "loop_residual_max_m": loop_residual}
    return RunResult(cfg=dict(cfg or {}), mechanism=mechanism, t=t, x_des=x_des, x=x, iterations=iterations,
                     status=status, ok=ok, reason=reason, extras=extras, saturated=saturated, **out, **scal)


def run(cfg: Mapping[str, Any], progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Run a validated scenario (see :func:`redlink.config.load_scenario`) to the end."""
    cfg = dict(cfg)
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    dt = cfg["sim.dt"]
    steps = sc.step_count(cfg, traj)
    if sc.is_joint_space(cfg):
        setpoints, tracking = JointSetpoints(mech, traj), None
    else:
        setpoints = PathSetpoints(sc.build_resolver(cfg, mech), traj, steps, dt)
        tracking = TrackingMonitor(lambda q: sc.end_effector_pose(mech, q), traj.sample, cfg["sim.tracking_error_max"],
                                   cfg["sim.saturation_time"], dt, mech.tau_max)
        tracking = tracking if tracking.enabled else None
    q0, qd0 = sc.initial_state(cfg, mech, traj)
    if not sc.is_joint_space(cfg):
        sc.check_self_motion_gain(cfg, mech, q0, traj.sample(0.0, index=0))
    return closed_loop(mech, setpoints, sc.build_controller(cfg, mech), sc.build_plant(cfg, mech), steps, dt, q0, qd0,
                       failures=sc.build_failure_schedule(cfg, mech, steps), tracking=tracking, cfg=cfg,
                       progress=progress)


def summary(result: RunResult) -> dict:
    """Headline numbers of a run (also printed by ``redlink run``)."""
    err = result.tracking_error()
    st = result.status
    out = {
        "scenario": result.cfg.get("scenario.name", ""),
        "steps": result.steps,
        "simulated_time_s": float(result.steps * result.cfg["sim.dt"]),
        "ok": bool(result.ok),
        "reason": result.reason,
        "tracking_error_rms_m": float(np.sqrt(np.mean(err ** 2))) if err.size else math.nan,
        "tracking_error_max_m": float(err.max()) if err.size else math.nan,
        "joint_error_max_rad": float(np.abs(result.joint_error()).max()) if err.size else math.nan,
        "torque_peak_Nm": np.abs(result.tau).max(axis=0).tolist() if err.size else [],
        "w_p_min": float(np.nanmin(result.w_p)) if np.isfinite(result.w_p).any() else math.nan,
        "status_counts": {ResolverStatus(s).name: int((st == s).sum()) for s in np.unique(st)},
    }
    if math.isfinite(result.extras.get("loop_residual_max_m", math.nan)):
        out["loop_residual_max_m"] = result.extras["loop_residual_max_m"]
    if result.extras.get("failures"):
        out["failures"] = [f"step {f['step']}: joint {f['joint']} {f['mode']}" for f in result.extras["failures"]]
    return out
