"""``cp-control`` (lecture §4.4–4.5): 2R–5R on trajectories A–E by three resolvers, kinematic and
through the closed loop (the setpoint stream tracked by :func:`redlink.runner.closed_loop`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..loaders import RunData
from ..metrics import compute_metrics
from ._common import ARMS, CP_METHODS, ExperimentResult, HELD_STATUSES, TRAJECTORIES, _progress, _ros_vs_runner


def _cp_cfg(arm: str, traj: str, method: str, *, duration: float, tau_max: float, phi=(0.0, 0.0)) -> dict:
    from ...config import load_scenario
    over = {"mechanism.preset": arm, "trajectory.kind": "lecture", "trajectory.name": traj,
            "trajectory.duration": duration, "trajectory.hold": 0.0, "resolver.objective": "posture_manipulability",
            "scenario.name": f"cp_{arm}_{traj}_{method}"}
    if tau_max > 0:
        over["mechanism.tau_max"] = [float(tau_max)] * int(arm[0])
    if method == "optimum_global":
        over.update({"resolver.method": "optimum", "resolver.mode": "global"})
    elif method == "posture_linear":
        over.update({"resolver.method": "optimum", "resolver.mode": "continuation", "trajectory.posture": "linear",
                     "trajectory.phi_start": float(phi[0]), "trajectory.phi_end": float(phi[1])})
    elif method == "gradient_projection":
        over.update({"resolver.method": "gradient_projection", "resolver.gain": 20.0})
    else:
        raise ValueError(method)
    return load_scenario("lecture_4r_B", over)


def _endpoint_optimum_postures(arm: str, traj: str, duration: float) -> tuple[float, float]:
    """Posture of the global w_p optimum at the start and at the end of the path."""
    from ... import scenario as sc
    cfg = _cp_cfg(arm, traj, "optimum_global", duration=duration, tau_max=0.0)
    mech = sc.build_mechanism(cfg)
    res = sc.build_resolver(cfg, mech)
    tr = sc.build_trajectory(cfg)
    out = []
    for t in (0.0, tr.duration):
        res.reset()
        s = res.step(tr.sample(t), 1.0)
        out.append(float(mech.forward_kinematics(s.q)[2]))
    return out[0], out[0] + math.remainder(out[1] - out[0], 2 * math.pi)


def posture_profile(arm: str, traj: str, duration: float = 4.0, min_margin: float = 0.1,
                    step_deg: float = 5.0, probes: int = 101) -> tuple[float, float]:
    """(φ0, φ1) of the linear posture profile φ(σ) = φ0 + (φ1 − φ0)σ of variant (b).

    Wanted: start and end at the postures of the global w_p optimum (φ0*, φ1*), as long as
    the profile is feasible with room to spare. With the posture fixed, the joint before
    the last link (the wrist, w = x − L_last e(φ)) must lie in the annulus the other links
    reach, [r_min, r_max] about the base; its *margin* is min(d − r_min, r_max − d) /
    (r_max − r_min) with d = |w − base|. Among the profiles on a grid (``step_deg``; φ0
    within ±π of φ0*, φ1 within ±2π of φ1*: both turning directions) whose smallest margin
    along the path (``probes`` points) is at least ``min_margin``, the one nearest
    (φ0*, φ1*) (sum of absolute differences, then the smaller turn |φ1 − φ0|); when none
    is, the one with the largest smallest margin.
    """
    from ... import scenario as sc
    a, b = _endpoint_optimum_postures(arm, traj, duration)
    cfg = _cp_cfg(arm, traj, "posture_linear", duration=duration, tau_max=0.0, phi=(a, b))
    mech = sc.build_mechanism(cfg)
    if mech.n < 3:
        return a, b
    tr = sc.build_trajectory(cfg)
    L = np.asarray(mech.lengths, dtype=float)
    sub = L[:-1]
    r_max = float(sub.sum())
    r_min = float(max(abs(sub[0] - sub[1]), 0.0)) if sub.size == 2 else float(max(2 * sub.max() - sub.sum(), 0.0))
    sig = np.linspace(0.0, 1.0, probes)
    P = np.array([tr.path.evaluate(s)[0] for s in sig]) - np.asarray(mech.base, dtype=float)
    step = math.radians(step_deg)
    g0 = a + np.arange(-math.pi, math.pi + 1e-9, step)
    g1 = b + np.arange(-2 * math.pi, 2 * math.pi + 1e-9, step)
    F0, F1 = np.meshgrid(g0, g1, indexing="ij")                      # (A, B)
    phi = F0[..., None] + (F1 - F0)[..., None] * sig                 # (A, B, S)
    wx = P[:, 0] - L[-1] * np.cos(phi)
    wy = P[:, 1] - L[-1] * np.sin(phi)
    d = np.hypot(wx, wy)
    margin = np.minimum(d - r_min, r_max - d).min(axis=-1) / (r_max - r_min)
    ok = margin >= min_margin
    if ok.any():
        dist = np.abs(F0 - a) + np.abs(F1 - b) + 1e-3 * np.abs(F1 - F0)
        i, j = np.unravel_index(int(np.argmin(np.where(ok, dist, np.inf))), dist.shape)
    else:
        i, j = np.unravel_index(int(np.argmax(margin)), margin.shape)
    return float(F0[i, j]), float(F1[i, j])


def resolve_path(cfg: dict, samples: int) -> dict:
    """Resolve the CP path of ``cfg`` at ``samples`` evenly spaced points (kinematic).

    Point-wise methods (the optimum configuration) are solved at those points only. A
    differential method (gradient projection integrates q̇ over the step) is run at the
    control rate ``sim.dt`` and the stream is then taken at the sample points (every
    ``(duration/dt)/(samples-1)``-th step; the ratio must be an integer).
    """
    from ... import scenario as sc
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    res = sc.build_resolver(cfg, mech)
    q0, _ = sc.initial_state(cfg, mech, traj)
    res.reset(q0)
    T = traj.duration
    every = 1
    if cfg["resolver.method"] == "gradient_projection":
        ratio = T / cfg["sim.dt"] / (samples - 1)
        every = max(int(round(ratio)), 1)
        if abs(ratio - every) > 1e-6:
            raise ValueError(f"samples - 1 = {samples - 1} must divide duration/sim.dt = {T / cfg['sim.dt']:g}")
    fine = (samples - 1) * every + 1
    dt = T / (fine - 1)
    n = mech.n
    out = {k: np.full((samples, n), np.nan) for k in ("q", "qd", "qdd")}
    scal = {k: np.full(samples, np.nan) for k in ("w", "w_p", "tau", "objective_value", "condition_number",
                                                   "solve_time")}
    status = np.zeros(samples, dtype=int)
    iters = np.zeros(samples)
    t = np.arange(samples) * dt * every
    t[-1] = T
    x_des = np.zeros((samples, 2))
    failure = ""
    with np.errstate(all="ignore"):
        for kf in range(fine):
            tk = T if kf == fine - 1 else kf * dt
            target = traj.sample(tk, index=kf, final=kf == fine - 1)
            try:
                s = res.step(target, dt)
            except Exception as exc:   # e.g. a closed chain driven into its singularity
                failure = f"the resolver failed at t = {tk:.3f} s: {type(exc).__name__}: {exc}"
                status[kf // every:] = -1
                x_des[kf // every:] = target.x
                break
            if kf % every:
                continue
            k = kf // every
            out["q"][k], out["qd"][k], out["qdd"][k] = s.q, s.qd, s.qdd
            for key in scal:
                scal[key][k] = getattr(s, key)
            status[k], iters[k] = int(s.status), s.iterations
            x_des[k] = target.x
    return dict(t=t, mechanism=mech, trajectory=traj, status=status, iterations=iters, x_des=x_des, failure=failure,
                **out, **scal)


def track_setpoints(cfg: dict, t_s: np.ndarray, q_s: np.ndarray, hold: float = 0.5, dt: float | None = None):
    """Track the PCHIP interpolation of a setpoint stream with the scenario's controller
    and plant at the control rate (:func:`redlink.runner.closed_loop` with the stream as
    its :class:`~redlink.runner.JointSetpoints`); returns the response arrays."""
    from scipy.interpolate import PchipInterpolator

    from ... import scenario as sc
    from ...runner import JointSetpoints, closed_loop
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    dt = dt or cfg["sim.dt"]
    T = float(t_s[-1]) + hold
    steps = int(round(T / dt)) + 1
    t = np.arange(steps) * dt
    spline = PchipInterpolator(t_s, q_s, axis=0, extrapolate=False)
    d1, d2 = spline.derivative(1), spline.derivative(2)
    inside = t <= t_s[-1]
    q_des = np.where(inside[:, None], spline(np.minimum(t, t_s[-1])), q_s[-1])
    qd_des = np.where(inside[:, None], d1(np.minimum(t, t_s[-1])), 0.0)
    qdd_des = np.where(inside[:, None], d2(np.minimum(t, t_s[-1])), 0.0)
    qd_des[-1] = qdd_des[-1] = 0.0
    x_des = np.array([traj.sample(min(tk, traj.duration)).x for tk in t])
    stream = JointSetpoints(mech, q=q_des, qd=qd_des, qdd=qdd_des, x_des=x_des)
    r = closed_loop(mech, stream, sc.build_controller(cfg, mech), sc.build_plant(cfg, mech), steps, dt, q_s[0],
                    cfg=cfg)
    return dict(t=r.t, q=r.q, qd=r.qd, q_des=r.q_des, qd_des=r.qd_des, qdd_des=r.qdd_des, tau=r.tau,
                saturated=r.saturated, x=r.x, x_des=r.x_des, mechanism=mech, ok=r.ok)


def cp_control_case(arm: str, traj: str, method: str, *, samples: int = 161, duration: float = 4.0,
                    tau_max: float = 1.0, hold: float = 0.5, accel_bound: float = 100.0,
                    tolerance: float = 1e-3, phi=None, dynamic: bool = True) -> tuple[dict, RunData]:
    """One (arm, trajectory, method) of ``cp-control``: its row and its RunData."""
    if method == "posture_linear" and phi is None:
        phi = posture_profile(arm, traj, duration)
    cfg = _cp_cfg(arm, traj, method, duration=duration, tau_max=tau_max, phi=phi or (0.0, 0.0))
    kin = resolve_path(cfg, samples)
    data = RunData(source=f"runner:{cfg['scenario.name']}", kind="runner", name=cfg["scenario.name"],
                   n=kin["mechanism"].n, cfg=cfg, mechanism=kin["mechanism"])
    data.t_sp, data.q_sp, data.qd_sp = kin["t"], kin["q"], kin["qd"]
    data.t_res, data.w, data.w_p, data.tau_index = kin["t"], kin["w"], kin["w_p"], kin["tau"]
    data.objective_value, data.objective_name = kin["objective_value"], cfg["resolver.objective"]
    data.condition_number, data.solve_time = kin["condition_number"], kin["solve_time"]
    data.iterations, data.status = kin["iterations"], kin["status"]
    data.sim_mode = "runner"
    if dynamic:
        r = track_setpoints(cfg, kin["t"], kin["q"], hold=hold)
        data.t, data.q, data.qd = r["t"], r["q"], r["qd"]
        data.q_des, data.qd_des, data.qdd_des = r["q_des"], r["qd_des"], r["qdd_des"]
        data.tau, data.saturated = r["tau"], r["saturated"]
        data.t_x, data.x, data.x_des = r["t"], r["x"], r["x_des"]
        data.tau_max = np.asarray(r["mechanism"].tau_max)
        data.sim_status = "finished" if r["ok"] else "diverged"
    m = compute_metrics(data, tolerance=tolerance, accel_bound=accel_bound)
    v = m.values
    held = int(np.isin(kin["status"], HELD_STATUSES).sum())
    row = {"arm": arm, "trajectory": traj, "method": method,
           "w_p_min": v["w_p_min"], "w_p_mean": v["w_p_mean"], "w_p_max": v["w_p_max"],
           "discontinuities": v["velocity_discontinuity_count"],
           "max_jump_rad_s": v["velocity_discontinuity_max_jump_rad_s"],
           "time_ratio_on_path": v["time_ratio_on_path"],
           "positioning_error_max_m": v["tracking_error_max_m"],
           "error_after_jump_max_m": v["positioning_error_after_discontinuity_max_m"],
           "torque_peak_max_Nm": (float(np.max(v["torque_peak_Nm"])) if v["torque_peak_Nm"] is not None else None),
           "time_at_torque_limit_s": (float(np.max(v["time_at_torque_limit_s"]))
                                      if v["time_at_torque_limit_s"] is not None else None),
           "held_steps": held}
    if method == "posture_linear":
        row["phi_start_end_rad"] = [round(phi[0], 4), round(phi[1], 4)]
    return row, data


def cp_control(outdir: Path, *, arms=ARMS, trajectories=TRAJECTORIES, methods=CP_METHODS, samples: int = 161,
               duration: float = 4.0, tau_max: float = 1.0, progress: bool = True, ros_runner=None,
               ros_subset=(("4R", "B", "posture_linear"),), **_) -> ExperimentResult:
    from ..plots import pyplot, save, stick_figure_panel

    cases = [(a, tr, m) for a in arms for tr in trajectories for m in methods]
    table: dict[str, Any] = {}
    rows, datas = [], {}
    for arm, tr, meth in _progress(cases, total=len(cases), desc="cp-control", enabled=progress):
        row, data = cp_control_case(arm, tr, meth, samples=samples, duration=duration, tau_max=tau_max)
        rows.append(row)
        datas[(arm, tr, meth)] = data
        table.setdefault(arm, {}).setdefault(tr, {})[meth] = {k: v for k, v in row.items()
                                                              if k not in ("arm", "trajectory", "method")}
    columns = ["arm", "trajectory", "method", "w_p_min", "w_p_mean", "w_p_max", "discontinuities", "max_jump_rad_s",
               "time_ratio_on_path", "positioning_error_max_m", "error_after_jump_max_m", "torque_peak_max_Nm",
               "time_at_torque_limit_s", "held_steps"]
    # the lecture's "performance on response" per arm and method (mean over A–E)
    summary_rows = []
    for arm in arms:
        for meth in methods:
            rs = [r for r in rows if r["arm"] == arm and r["method"] == meth]
            if not rs:
                continue
            summary_rows.append({"arm": arm, "method": meth,
                                 "w_p_mean(A-E)": float(np.mean([r["w_p_mean"] or 0.0 for r in rs])),
                                 "discontinuities(A-E)": int(sum(r["discontinuities"] or 0 for r in rs)),
                                 "time_ratio_mean": float(np.mean([r["time_ratio_on_path"] for r in rs])),
                                 "positioning_error_max_m": float(max(r["positioning_error_max_m"] for r in rs))})
    table["summary"] = {f"{r['arm']}/{r['method']}": {k: v for k, v in r.items() if k not in ("arm", "method")}
                        for r in summary_rows}
    extra = {"performance on response: per arm and method over trajectories A-E":
             (["arm", "method", "w_p_mean(A-E)", "discontinuities(A-E)", "time_ratio_mean", "positioning_error_max_m"],
              summary_rows)}
    notes = [f"kinematic table at {samples} CP samples per path (Δt = {duration / (samples - 1) * 1e3:.1f} ms); "
             f"velocity discontinuity: a setpoint velocity jump > a_max·Δt with a_max = 100 rad/s²",
             f"response: PCHIP interpolation of the setpoints to 1 kHz, computed-torque control (ω_n = 30 rad/s), "
             f"torque limit {tau_max:g} N·m per joint, 0.5 s hold after the path; time ratio within 1 mm"]

    # figures: the lecture's 4R trajectory B result, original vs improved
    plt = pyplot()
    figures = []
    key_a, key_b = ("4R", "B", "optimum_global"), ("4R", "B", "posture_linear")
    if key_a in datas and key_b in datas:
        fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex="col")
        for col, key in enumerate((key_a, key_b)):
            d = datas[key]
            for i in range(d.n):
                axes[0, col].plot(d.t_sp, d.q_sp[:, i], ".-", ms=2, lw=1, label=f"θ{i}")
            axes[0, col].set_title(f"4R, B, {key[2]}: joint angles")
            axes[0, col].set_ylabel("rad")
            axes[0, col].legend(fontsize=7, ncol=4)
            err = np.hypot(*(d.x - d.x_des).T)
            axes[1, col].semilogy(d.t, np.maximum(err, 1e-9), lw=1)
            axes[1, col].axhline(1e-3, color="tab:red", ls="--", lw=0.8, label="1 mm")
            axes[1, col].set_ylabel("|x − x_des| (m)")
            axes[1, col].set_xlabel("t (s)")
            axes[1, col].legend(fontsize=7)
            for ax in axes[:, col]:
                ax.grid(True, alpha=0.3)
        figures.append(save(fig, outdir / "cp_4R_B_angles_error.png"))
        fig, axes = plt.subplots(1, 2, figsize=(9, 4.6))
        for ax, key in zip(axes, (key_a, key_b)):
            d = datas[key]
            idx = np.linspace(0, len(d.t_sp) - 1, 7).round().astype(int)
            stick_figure_panel(ax, d.mechanism, [d.q_sp[i] for i in idx], path_des=d.x_des, path_act=d.x,
                               labels=[f"t = {d.t_sp[i]:.2f} s" for i in idx], title=f"4R, B, {key[2]}")
        figures.append(save(fig, outdir / "cp_4R_B_configurations.png"))
    fig, axes = plt.subplots(1, len(methods), figsize=(4 * len(methods), 3.6), sharey=True)
    axes = np.atleast_1d(axes)
    show = "B" if "B" in trajectories else trajectories[0]
    for ax, meth in zip(axes, methods):
        for arm in arms:
            d = datas.get((arm, show, meth))
            if d is not None:
                ax.plot(d.t_res, d.w_p, lw=1.2, label=arm)
        ax.set_title(f"trajectory {show}, {meth}")
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("w_p (m²)")
    axes[0].legend(fontsize=7)
    figures.append(save(fig, outdir / f"cp_w_p_trajectory_{show}.png"))
    result = ExperimentResult("cp-control", table, columns, rows, figures, notes=notes, extra_tables=extra)
    if ros_runner is not None:
        _ros_vs_runner(result, outdir, ros_runner, [_full_cfg(a, t, m, duration, tau_max) for a, t, m in ros_subset],
                       progress)
    return result


def _full_cfg(arm, traj, method, duration, tau_max):
    """A 1 kHz scenario of one cp-control case (for the ROS-vs-runner comparison)."""
    phi = posture_profile(arm, traj, duration) if method == "posture_linear" else (0.0, 0.0)
    cfg = _cp_cfg(arm, traj, method, duration=duration, tau_max=tau_max, phi=phi)
    if method == "optimum_global":
        cfg["resolver.mode"] = "continuation"   # global mode at 1 kHz would take minutes
    cfg["trajectory.hold"] = 0.5
    return cfg


