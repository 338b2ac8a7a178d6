"""``closed-loop-dexterity`` (lecture §5): the 6-DOF closed chain maximising w against τ²w."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._common import ExperimentResult, HELD_STATUSES, _progress
from .cp_control import resolve_path


def closed_loop_dexterity(outdir: Path, *, samples: int = 41, progress: bool = True, ros_runner=None,
                          start=(-0.05, 0.22), end=(0.08, 0.32), **_) -> ExperimentResult:
    """closed_6dof along a line: maximize w versus Φ = τ² w (kinematic, continuation)."""
    from ...config import load_scenario
    from ..plots import pyplot, save, stick_figure_panel

    variants = {"closed_6dof/w": ("closed_6dof", "manipulability"),
                "closed_6dof/tau2w": ("closed_6dof", "transmission_manipulability"),
                "five_bar/w": ("five_bar", "manipulability"),
                "five_bar/tau2w": ("five_bar", "transmission_manipulability")}
    table, rows, runs, notes_extra = {}, [], {}, []
    for key in _progress(list(variants), desc="closed-loop-dexterity", enabled=progress):
        preset, objective = variants[key]
        cfg = load_scenario("lecture_4r_B", {
            "mechanism.preset": preset, "trajectory.kind": "line", "trajectory.start": list(start),
            "trajectory.end": list(end), "trajectory.duration": 4.0, "trajectory.hold": 0.0,
            "resolver.method": "optimum", "resolver.mode": "continuation", "resolver.objective": objective,
            "resolver.objective_exponent": 2.0, "scenario.name": key})
        try:
            kin = resolve_path(cfg, samples)
        except Exception as exc:   # e.g. the path start unreachable for that mechanism
            table[key] = {"error": str(exc)}
            rows.append({"variant": key, "objective": objective, "error": str(exc)})
            continue
        w, tau = kin["w"], kin["tau"]
        phi = tau ** 2 * w
        runs[key] = kin
        good = kin["status"] >= 0
        cn = kin["condition_number"][good]
        entry = {"w_min": np.nanmin(w), "w_max": np.nanmax(w), "tau_min": np.nanmin(tau), "tau_mean": np.nanmean(tau),
                 "phi_min": np.nanmin(phi), "phi_mean": np.nanmean(phi),
                 "condition_number_max": float(np.max(cn)) if cn.size else None,
                 "near_singular_steps": int((kin["status"] == 2).sum()),
                 "held_steps": int(np.isin(kin["status"], HELD_STATUSES).sum()),
                 "resolved_fraction": float(np.mean(good)), "failure": kin["failure"],
                 "t_s": kin["t"], "w": w, "tau": tau, "phi": phi}
        table[key] = entry
        rows.append({"variant": key, "objective": objective, **{k: entry[k] for k in (
            "w_min", "w_max", "tau_min", "tau_mean", "phi_min", "phi_mean", "condition_number_max",
            "near_singular_steps", "held_steps", "resolved_fraction")}})
        if kin["failure"]:
            notes_extra.append(f"{key}: {kin['failure']}")
    columns = ["variant", "objective", "w_min", "w_max", "tau_min", "tau_mean", "phi_min", "phi_mean",
               "condition_number_max", "near_singular_steps", "held_steps", "resolved_fraction"]
    plt = pyplot()
    figures = []
    if runs:
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for key, kin in runs.items():
            ls = "-" if key.endswith("/w") else "--"
            axes[0].semilogy(kin["t"], kin["w"], ls, lw=1.2, label=key)
            axes[1].plot(kin["t"], kin["tau"], ls, lw=1.2, label=key)
            axes[2].plot(kin["t"], kin["tau"] ** 2 * kin["w"], ls, lw=1.2, label=key)
        axes[1].set_yscale("symlog", linthresh=1e-3)
        for ax, lab in zip(axes, ("w (m², log)", "τ (symlog)", "Φ = τ² w (m²)")):
            ax.set_ylabel(lab)
            ax.grid(True, alpha=0.3)
        axes[0].legend(fontsize=7)
        axes[0].set_title("Closed-loop mechanisms: maximizing w versus Φ = τ² w (lecture §5)")
        axes[2].set_xlabel("t (s)")
        figures.append(save(fig, outdir / "closed_loop_dexterity.png"))
        six = [k for k in ("closed_6dof/w", "closed_6dof/tau2w") if k in runs]
        if six:
            fig, axes = plt.subplots(1, len(six), figsize=(4.6 * len(six), 4.4))
            axes = np.atleast_1d(axes)
            for ax, key in zip(axes, six):
                kin = runs[key]
                idx = np.linspace(0, len(kin["t"]) - 1, 5).round().astype(int)
                stick_figure_panel(ax, kin["mechanism"], [kin["q"][i] for i in idx], path_des=kin["x_des"],
                                   labels=[f"t = {kin['t'][i]:.1f} s" for i in idx], title=key)
            figures.append(save(fig, outdir / "closed_loop_configurations.png"))
    notes = [f"path {start} → {end} m, {samples} samples, optimum resolver in continuation mode",
             "five_bar has no redundancy: both objectives give the same configurations (reference)"] + notes_extra
    return ExperimentResult("closed-loop-dexterity", table, columns, rows, figures, notes=notes)


