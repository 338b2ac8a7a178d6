"""Figures of a run (matplotlib, Agg backend: no display needed).

:func:`run_figures` writes, for one :class:`~.loaders.RunData`:

``joint_angles.png``      q and q_des per joint
``joint_velocities.png``  q̇ and q̇_des per joint, the velocity discontinuities marked
``torques.png``           τ per joint (and the limits where finite)
``manipulability.png``    w, w_p (and τ, Φ where defined) along the run
``tracking_error.png``    |x − x_des| with the tolerance, and the joint errors
``stick_figures.png``     the arm at several instants along the path over the desired
                          and the actual end-effector path (the lecture's "dexterous
                          configuration" figures); needs the mechanism (scenario.yaml)

Figures are small (about 800×450 px) so a report or docs/figures stays light.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["pyplot", "run_figures", "compare_figures", "draw_arm", "stick_figure_panel", "save"]

FIGSIZE = (8.0, 4.5)
DPI = 100


def pyplot():
    """matplotlib.pyplot with the Agg backend."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    pyplot().close(fig)
    return path


def _joint_colors(n: int):
    plt = pyplot()
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def draw_arm(ax, mechanism, q, color="k", alpha=1.0, lw=2.0, label=None) -> bool:
    """Draw one configuration (links, joints, end effector); False if it cannot be drawn."""
    try:
        pts = np.asarray(mechanism.joint_positions(np.asarray(q, dtype=float)))
    except Exception:
        return False
    ax.plot(pts[:, 0], pts[:, 1], "-", color=color, alpha=alpha, lw=lw, label=label)
    ax.plot(pts[:-1, 0], pts[:-1, 1], "o", color=color, alpha=alpha, ms=3)
    ax.plot(pts[-1:, 0], pts[-1:, 1], "s", color=color, alpha=alpha, ms=4)
    return True


def stick_figure_panel(ax, mechanism, qs: Sequence[np.ndarray], path_des=None, path_act=None,
                       labels: Sequence[str] | None = None, title: str = "") -> None:
    """Several configurations of one arm in one axes, light to dark along the path."""
    plt = pyplot()
    cmap = plt.get_cmap("viridis")
    if path_des is not None and len(path_des):
        ax.plot(path_des[:, 0], path_des[:, 1], "--", color="0.5", lw=1, label="desired path")
    if path_act is not None and len(path_act):
        ax.plot(path_act[:, 0], path_act[:, 1], "-", color="tab:red", lw=0.8, alpha=0.7, label="actual path")
    m = max(len(qs) - 1, 1)
    for i, q in enumerate(qs):
        draw_arm(ax, mechanism, q, color=cmap(0.1 + 0.8 * i / m), alpha=0.9,
                 label=labels[i] if labels else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7, loc="best")


def _mark_discontinuities(ax, metrics):
    d = metrics.series.get("discontinuities") if metrics is not None else None
    if d is not None and d.count:
        for i, tj in enumerate(d.times):
            ax.axvline(tj, color="tab:red", lw=0.8, alpha=0.6, ls=":",
                       label="velocity discontinuity" if i == 0 else None)


def _label_time_axes(ax, metrics, ylabel: str, title: str, legend_columns: int) -> None:
    """The common finish of a per-joint plot over time: the velocity discontinuities the
    metrics found (when given), labels, grid and legend."""
    _mark_discontinuities(ax, metrics)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=legend_columns)


def run_figures(data, metrics=None, outdir: str | Path = ".", prefix: str = "", instants: int = 6) -> list[Path]:
    """Write the figures of one run to ``outdir``; returns the paths written.

    What cannot be drawn (no data, no mechanism) is left out; ``metrics.skipped`` (when
    given) gets a line saying so.
    """
    plt = pyplot()
    outdir = Path(outdir)
    written: list[Path] = []
    skipped = metrics.skipped if metrics is not None else []
    n = data.n
    colors = _joint_colors(max(n, 1))
    title = data.name or Path(data.source).name

    if data.has_control and data.q is not None:
        fig, ax = plt.subplots(figsize=FIGSIZE)
        for i in range(n):
            ax.plot(data.t, data.q[:, i], color=colors[i], lw=1.2, label=f"q{i}")
            if data.q_des is not None:
                ax.plot(data.t, data.q_des[:, i], "--", color=colors[i], lw=0.9, alpha=0.8)
        # The velocity discontinuities are marked on the velocity and torque figures.
        _label_time_axes(ax, None, "joint angle (rad)", f"{title}: joint angles (solid q, dashed q_des)", min(n, 5))
        written.append(save(fig, outdir / f"{prefix}joint_angles.png"))

        fig, ax = plt.subplots(figsize=FIGSIZE)
        for i in range(n):
            if data.qd is not None:
                ax.plot(data.t, data.qd[:, i], color=colors[i], lw=1.2, label=f"q̇{i}")
            if data.has_setpoints:
                ax.plot(data.t_sp, data.qd_sp[:, i], "--", color=colors[i], lw=0.9, alpha=0.8)
        _label_time_axes(ax, metrics, "joint velocity (rad/s)", f"{title}: joint velocities (solid q̇, dashed setpoint)",
                         min(n + 1, 6))
        written.append(save(fig, outdir / f"{prefix}joint_velocities.png"))
    else:
        skipped.append("figures joint_angles, joint_velocities: no joint state")

    if data.tau is not None and data.tau.size:
        fig, ax = plt.subplots(figsize=FIGSIZE)
        for i in range(n):
            ax.plot(data.t, data.tau[:, i], color=colors[i], lw=1.0, label=f"τ{i}")
            if data.tau_max is not None and i < len(data.tau_max) and np.isfinite(data.tau_max[i]):
                ax.axhline(data.tau_max[i], color=colors[i], ls=":", lw=0.8)
                ax.axhline(-data.tau_max[i], color=colors[i], ls=":", lw=0.8)
        _label_time_axes(ax, metrics, "torque (N·m)", f"{title}: joint torques", min(n + 1, 6))
        written.append(save(fig, outdir / f"{prefix}torques.png"))
    else:
        skipped.append("figure torques: no torque data")

    if data.has_resolver:
        fig, ax = plt.subplots(figsize=FIGSIZE)
        drawn = False
        for arr, label in ((data.w, "w"), (data.w_p, "w_p")):
            if arr is not None and np.isfinite(arr).any():
                ax.plot(data.t_res, arr, lw=1.2, label=label)
                drawn = True
        ax.set_xlabel("t (s)")
        ax.set_ylabel("manipulability (m²)")
        if (data.objective_value is not None and np.isfinite(data.objective_value).any()
                and data.objective_name not in ("manipulability", "posture_manipulability")):
            ax.plot(data.t_res, data.objective_value, ":", lw=1.2, label=f"Φ ({data.objective_name})")
        ax2 = None
        if data.tau_index is not None and np.isfinite(data.tau_index).any():
            ax2 = ax.twinx()
            ax2.plot(data.t_res, data.tau_index, "--", color="tab:green", lw=1.0, label="τ (transmission)")
            ax2.set_ylabel("τ")
            drawn = True
        _mark_discontinuities(ax, metrics)
        ax.set_title(f"{title}: dexterity along the run")
        ax.grid(True, alpha=0.3)
        h, lab = ax.get_legend_handles_labels()
        if ax2 is not None:
            h2, l2 = ax2.get_legend_handles_labels()
            h, lab = h + h2, lab + l2
        ax.legend(h, lab, fontsize=7)
        if drawn:
            written.append(save(fig, outdir / f"{prefix}manipulability.png"))
        else:
            plt.close(fig)
    else:
        skipped.append("figure manipulability: no resolver data")

    if data.has_cartesian or (data.q_des is not None and data.q is not None):
        fig, axes = plt.subplots(2, 1, figsize=(FIGSIZE[0], FIGSIZE[1] * 1.3), sharex=True)
        if data.has_cartesian:
            err = np.hypot(*(data.x - data.x_des).T)
            axes[0].semilogy(data.t_x, np.maximum(err, 1e-12), lw=1.0, color="tab:blue", label="|x − x_des|")
            if metrics is not None and metrics.values.get("time_ratio_tolerance_m"):
                axes[0].axhline(metrics.values["time_ratio_tolerance_m"], color="tab:red", ls="--", lw=0.8,
                                label="tolerance")
            _mark_discontinuities(axes[0], metrics)
            axes[0].legend(fontsize=7)
        axes[0].set_ylabel("Cartesian error (m)")
        axes[0].grid(True, alpha=0.3)
        axes[0].set_title(f"{title}: tracking error")
        if data.q_des is not None and data.q is not None:
            e = data.q_des - data.q
            for i in range(n):
                axes[1].plot(data.t, e[:, i], color=colors[i], lw=1.0, label=f"e{i}")
            axes[1].legend(fontsize=7, ncol=min(n, 5))
        axes[1].set_xlabel("t (s)")
        axes[1].set_ylabel("joint error q_des − q (rad)")
        axes[1].grid(True, alpha=0.3)
        written.append(save(fig, outdir / f"{prefix}tracking_error.png"))
    else:
        skipped.append("figure tracking_error: no tracking data")

    if data.mechanism is not None and data.has_control and data.q is not None:
        idx = np.unique(np.linspace(0, len(data.t) - 1, instants).round().astype(int))
        fig, ax = plt.subplots(figsize=(6.0, 6.0))
        stick_figure_panel(ax, data.mechanism, [data.q[i] for i in idx],
                           path_des=data.x_des if data.has_cartesian else None,
                           path_act=data.x if data.has_cartesian else None,
                           labels=[f"t = {data.t[i]:.2f} s" for i in idx],
                           title=f"{title}: configurations along the path")
        written.append(save(fig, outdir / f"{prefix}stick_figures.png"))
    else:
        skipped.append("figure stick_figures: the mechanism is unknown (no scenario.yaml beside the bag)"
                       if data.mechanism is None else "figure stick_figures: no joint state")
    return written


def compare_figures(datas, metrics_list, outdir: str | Path, labels: Sequence[str]) -> list[Path]:
    """Tracking error and w_p of several runs overlaid."""
    plt = pyplot()
    outdir = Path(outdir)
    written = []
    if any(d.has_cartesian for d in datas):
        fig, ax = plt.subplots(figsize=FIGSIZE)
        for d, lab in zip(datas, labels):
            if d.has_cartesian:
                err = np.hypot(*(d.x - d.x_des).T)
                ax.semilogy(d.t_x, np.maximum(err, 1e-12), lw=1.0, label=lab)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("|x − x_des| (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title("tracking error")
        written.append(save(fig, outdir / "compare_tracking_error.png"))
    if any(d.has_resolver for d in datas):
        fig, ax = plt.subplots(figsize=FIGSIZE)
        for d, lab in zip(datas, labels):
            if d.has_resolver:
                arr = d.w_p if d.w_p is not None and np.isfinite(d.w_p).any() else d.w
                ax.plot(d.t_res, arr, lw=1.0, label=lab)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("w_p (or w) (m²)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title("manipulability")
        written.append(save(fig, outdir / "compare_manipulability.png"))
    return written
