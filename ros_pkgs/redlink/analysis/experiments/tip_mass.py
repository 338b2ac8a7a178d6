"""``tip-mass`` (the report, ../shared/seeds/001): the two-link arm's torques against the tip mass
and the step-size study."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..loaders import from_run_result
from ..metrics import compute_metrics
from ._common import ExperimentResult, _progress, _ros_vs_runner


def tip_mass_sweep(mus=(0.0, 0.25, 0.5, 1.0, 2.0), overrides: dict | None = None):
    """The report's two-link arm for each μ through the runner: (rows, RunData per μ)."""
    from ...config import load_scenario
    from ...runner import run
    rows, datas = [], {}
    for mu in mus:
        cfg = load_scenario("report_two_link", {"mechanism.mu": float(mu), "scenario.name": f"report_two_link_mu{mu:g}",
                                                **(overrides or {})})
        r = run(cfg)
        d = from_run_result(r)
        m = compute_metrics(d).values
        rows.append({"mu": float(mu), "T1_peak_Nm": m["torque_peak_Nm"][0], "T2_peak_Nm": m["torque_peak_Nm"][1],
                     "T1_rms_Nm": m["torque_rms_Nm"][0], "T2_rms_Nm": m["torque_rms_Nm"][1],
                     "joint_error_max_rad": m["joint_error_max_rad"], "ok": bool(r.ok)})
        datas[mu] = d
    return rows, datas


def _closed_loop_accel(cfg):
    """accel(q_aug, qd_aug) of the continuous closed loop, the time carried as the last
    coordinate (q_aug = [q, t], qd_aug = [q̇, 1]) so the core's fixed-step integrators apply.
    The torque is re-evaluated at every stage of the integrator, never held, so the
    controller's model is evaluated at the state itself (``controller.hold_point: sample``:
    the continuous-time law; the midpoint of a hold would be a prediction of a hold that
    does not happen)."""
    from ... import scenario as sc
    cfg = dict(cfg, **{"controller.hold_point": "sample"})
    mech = sc.build_mechanism(cfg)
    ctl = sc.build_controller(cfg, mech)
    plant = sc.build_plant(cfg, mech)
    demand = sc.build_trajectory(cfg)
    model = plant.model
    n = mech.n

    def accel(qa, qda):
        q, qd, t = qa[:n], qda[:n], qa[n]
        s = demand.sample(float(t))
        tau = ctl.compute(q, qd, s.q, s.qd, s.qdd).tau
        return np.append(model.forward_dynamics(q, qd, tau), 0.0)

    return accel, n


def step_size_study(steps=(0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001, 0.0005), mu: float = 0.5,
                    duration: float = 2.0, compare_every: float = 0.1):
    """Error against a reference and run time for fixed integration steps h (see module doc)."""
    from ...config import load_scenario
    from ...dynamics.integrators import integrate_fixed, integrate_reference, mechanical_ode
    from ...runner import run

    cfg = load_scenario("report_two_link", {"mechanism.mu": mu, "trajectory.duration": duration - 0.5,
                                            "trajectory.hold": 0.5})
    accel, n = _closed_loop_accel(cfg)
    x0 = np.zeros(2 * (n + 1))
    x0[2 * n + 1] = 1.0   # dt/dt = 1
    grid = np.round(np.arange(0.0, duration + 1e-9, compare_every), 12)
    t0 = time.perf_counter()
    ref = integrate_reference(mechanical_ode(accel), (0.0, duration), x0, rtol=1e-12, atol=1e-13, t_eval=grid)
    ref_time = time.perf_counter() - t0
    q_ref = ref.y[:n].T
    rows = []
    for h in steps:
        m = int(round(duration / h))
        every = int(round(compare_every / h))
        row = {"h_s": h, "steps": m}
        for method, key in (("rk4", "rk4"), ("semi_implicit_euler", "euler")):
            t0 = time.perf_counter()
            with np.errstate(all="ignore"):
                qs, _ = integrate_fixed(method, accel, np.zeros(n + 1), np.append(np.zeros(n), 1.0), h, m)
            row[f"{key}_time_s"] = time.perf_counter() - t0
            err = np.abs(qs[::every, :n] - q_ref)
            row[f"{key}_max_error_rad"] = float(np.max(err)) if np.all(np.isfinite(err)) else math.inf
        c = dict(cfg)
        c["sim.dt"] = h
        t0 = time.perf_counter()
        r = run(c)
        row["runner_time_s"] = time.perf_counter() - t0
        qs = r.q[::every][: len(grid)]
        if r.ok and len(qs) == len(grid):
            row["runner_max_error_rad"] = float(np.max(np.abs(qs - q_ref)))
        else:
            # the last state (t = duration) is not stored by the runner: compare up to the last grid point it has
            k = min(len(qs), len(grid))
            row["runner_max_error_rad"] = float(np.max(np.abs(qs[:k] - q_ref[:k]))) if r.ok else math.inf
        row["runner_T1_peak_Nm"] = float(np.max(np.abs(r.tau[:, 0])))
        rows.append(row)
    return rows, {"reference": "DOP853, rtol 1e-12, atol 1e-13", "reference_time_s": ref_time, "mu": mu,
                  "compared_every_s": compare_every, "duration_s": duration}


def tip_mass(outdir: Path, *, mus=(0.0, 0.25, 0.5, 1.0, 2.0), progress: bool = True, ros_runner=None,
             ros_mus=(0.5,), **_) -> ExperimentResult:
    from ..plots import pyplot, save

    bar = _progress(range(2), total=2, desc="tip-mass", enabled=progress)
    it = iter(bar)
    rows, datas = tip_mass_sweep(mus)
    next(it, None)
    srows, sinfo = step_size_study()
    next(it, None)
    table: dict[str, Any] = {"mu_sweep": {f"mu={r['mu']:g}": {k: v for k, v in r.items() if k != "mu"} for r in rows},
                             "step_size": {f"h={r['h_s']:g}": {k: v for k, v in r.items() if k != "h_s"}
                                           for r in srows},
                             "step_size_setup": sinfo}
    peaks1 = [r["T1_peak_Nm"] for r in rows]
    peaks2 = [r["T2_peak_Nm"] for r in rows]
    table["torques_grow_with_mu"] = bool(np.all(np.diff(peaks1) > 0) and np.all(np.diff(peaks2) > 0))
    e = [r["rk4_max_error_rad"] for r in srows]
    table["error_grows_with_step"] = bool(np.all(np.diff(e[::-1]) >= 0))
    columns = ["mu", "T1_peak_Nm", "T2_peak_Nm", "T1_rms_Nm", "T2_rms_Nm", "joint_error_max_rad"]
    scols = ["h_s", "steps", "rk4_max_error_rad", "rk4_time_s", "euler_max_error_rad", "euler_time_s",
             "runner_max_error_rad", "runner_time_s", "runner_T1_peak_Nm"]
    plt = pyplot()
    figures = []
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for mu, d in datas.items():
        axes[0].plot(d.t, d.tau[:, 0], lw=1.1, label=f"μ = {mu:g}")
        axes[1].plot(d.t, d.tau[:, 1], lw=1.1, label=f"μ = {mu:g}")
    axes[0].set_ylabel("T1 (N·m)")
    axes[1].set_ylabel("T2 (N·m)")
    axes[1].set_xlabel("t (s)")
    axes[0].set_title("Two-link arm under computed torque: joint torques for tip-mass ratios μ (report figs 9, 12)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_xlim(0, 0.6)
    figures.append(save(fig, outdir / "tip_mass_torques.png"))
    fig, ax = plt.subplots(figsize=(7, 4.2))
    hs = [r["h_s"] for r in srows]
    ax.loglog(hs, [r["rk4_max_error_rad"] for r in srows], "o-", label="RK4 (continuous loop)")
    ax.loglog(hs, [r["euler_max_error_rad"] for r in srows], "s-", label="semi-implicit Euler")
    ax.loglog(hs, [r["runner_max_error_rad"] for r in srows], "^-", label="runner: sampled control, ZOH")
    ax.set_xlabel("integration step h (s)")
    ax.set_ylabel("max |q_h − q_ref| (rad)")
    ax.set_title("Step-size study: the error grows with the step")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    figures.append(save(fig, outdir / "tip_mass_step_size.png"))
    notes = [f"torques grow with μ: {table['torques_grow_with_mu']}",
             f"RK4 error grows with the step h: {table['error_grows_with_step']} — the report's claim that a larger "
             f"step 'increased accuracy' is backwards (and a larger step takes less time, not more)",
             f"reference: {sinfo['reference']} ({sinfo['reference_time_s']:.2f} s), μ = {sinfo['mu']:g}, "
             f"errors compared every {sinfo['compared_every_s']:g} s over {sinfo['duration_s']:g} s"]
    result = ExperimentResult("tip-mass", table, columns, rows, figures, notes=notes,
                              extra_tables={"step-size study": (scols, srows)})
    if ros_runner is not None:
        from ...config import load_scenario
        cfgs = [load_scenario("report_two_link", {"mechanism.mu": float(mu), "scenario.name": f"report_two_link_mu{mu:g}"})
                for mu in ros_mus]
        _ros_vs_runner(result, outdir, ros_runner, cfgs, progress)
    return result


