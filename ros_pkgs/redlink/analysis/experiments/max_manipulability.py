"""``max-manipulability`` (lecture §4.3): the largest w_p along y = 0 for the 2R–5R arms."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ._common import ARMS, ExperimentResult, _progress, _zero_sample


def w_p_3r_closed_form(x: float, y: float, lengths) -> float:
    """The largest w_p = L0 L1 |sin θ1| of a 3R arm whose end effector is at (x, y).

    The wrist (joint 2) lies on the circle of radius L2 about (x, y), at a distance d from
    the base in [|r − L2|, r + L2] (r = |(x, y)|) and within the 2R annulus
    [|L0 − L1|, L0 + L1]; |sin θ1| is largest for d closest to sqrt(L0² + L1²) (θ1 = π/2):
    cos θ1 = (d² − L0² − L1²) / (2 L0 L1). NaN when the point is unreachable.
    """
    L0, L1, L2 = (float(v) for v in lengths)
    r = math.hypot(x, y)
    lo, hi = max(abs(r - L2), abs(L0 - L1)), min(r + L2, L0 + L1)
    if lo > hi + 1e-12:
        return math.nan
    d = min(max(math.hypot(L0, L1), lo), hi)
    c = (d * d - L0 * L0 - L1 * L1) / (2 * L0 * L1)
    return L0 * L1 * math.sqrt(max(1.0 - min(c * c, 1.0), 0.0))


def max_wp_along_line(arm: str, xs: Sequence[float], y: float = 0.0, first_length: float = 0.25,
                      seed: int = 0) -> tuple[np.ndarray, list]:
    """Global maximum of w_p at each (x, y) for one arm: (w_p (len(xs),), configurations)."""
    from ...mechanisms import make_mechanism
    from ...objectives import make_objective
    from ...redundancy import OptimumConfigurationResolver

    mech = make_mechanism(arm, first_length=first_length)
    res = OptimumConfigurationResolver(mech, make_objective("posture_manipulability"), mode="global", seed=seed)
    out, qs = np.full(len(xs), np.nan), []
    for i, x in enumerate(xs):
        res.reset()
        with np.errstate(all="ignore"):   # rates at a singular point (x = 0 for 2R) are not used
            step = res.step(_zero_sample(x, y, index=i), 1.0)
        if step.has_setpoint and not step.held:
            out[i] = step.w_p
            qs.append(step.q)
        else:
            qs.append(None)
    return out, qs


def max_manipulability(outdir: Path, *, points: int = 41, arms=ARMS, first_length: float = 0.25,
                       progress: bool = True, ros_runner=None, **_) -> ExperimentResult:
    from ...mechanisms import make_mechanism
    from ..plots import pyplot, save, stick_figure_panel

    reach = 2.0 * first_length           # every lecture arm reaches 2 L0
    xs = np.linspace(0.0, reach, points)
    table: dict[str, Any] = {}
    rows = []
    configs = {}
    picks = {"X_a": 0.2 * reach, "X_b": 0.5 * reach, "X_c": 0.8 * reach}
    for arm in _progress(arms, desc="max-manipulability", enabled=progress):
        wp, qs = max_wp_along_line(arm, xs, first_length=first_length)
        mech = make_mechanism(arm, first_length=first_length)
        L = mech.lengths
        entry: dict[str, Any] = {"lengths_m": L, "x_m": xs, "w_p_max": wp}
        i = int(np.nanargmax(wp)) if np.isfinite(wp).any() and np.nanmax(wp) > 0 else 0
        entry["overall_max"] = float(np.nanmax(wp)) if np.isfinite(wp).any() else None
        entry["x_at_overall_max_m"] = float(xs[i])
        if arm == "2R":
            entry["closed_form"] = "w_p = 0 (the 2R arm cannot control its posture)"
            entry["closed_form_w_p"] = np.zeros_like(xs)
        elif arm == "3R":
            entry["closed_form"] = "w_p = L0 L1 |sin(theta1)|, max L0 L1"
            entry["closed_form_w_p"] = np.array([w_p_3r_closed_form(x, 0.0, L) for x in xs])
            entry["closed_form_max"] = float(L[0] * L[1])
        if entry.get("closed_form_w_p") is not None:
            entry["max_abs_error_vs_closed_form"] = float(np.nanmax(np.abs(wp - entry["closed_form_w_p"])))
        table[arm] = entry
        configs[arm] = (mech, xs, qs)
        row = {"arm": arm, "links_m": ":".join(f"{v:g}" for v in L), "max_w_p_m2": entry["overall_max"],
               "x_at_max_m": entry["x_at_overall_max_m"]}
        for label, xp in picks.items():
            j = int(np.argmin(np.abs(xs - xp)))
            row[f"w_p(x={xs[j]:.2f})"] = wp[j]
        row["closed_form_max_m2"] = entry.get("closed_form_max", 0.0 if arm == "2R" else None)
        row["max_err_vs_closed_form"] = entry.get("max_abs_error_vs_closed_form")
        rows.append(row)
    columns = list(rows[0].keys()) if rows else []

    plt = pyplot()
    figures = []
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for arm in arms:
        ax.plot(xs, table[arm]["w_p_max"], "o-", ms=3, lw=1.2, label=arm)
        if arm == "3R":
            ax.plot(xs, table[arm]["closed_form_w_p"], "k--", lw=0.8, label="3R closed form")
    ax.set_xlabel("x (m), y = 0")
    ax.set_ylabel("max w_p (m²)")
    ax.set_title("Maximum posture-aware manipulability along y = 0 (lecture §4.3)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    figures.append(save(fig, outdir / "max_manipulability.png"))
    dex = [a for a in arms if a != "2R"]
    if dex:
        fig, axes = plt.subplots(1, len(dex), figsize=(3.2 * len(dex), 3.4))
        axes = np.atleast_1d(axes)
        for ax, arm in zip(axes, dex):
            mech, xs_, qs = configs[arm]
            sel, labels = [], []
            for label, xp in picks.items():
                j = int(np.argmin(np.abs(xs_ - xp)))
                if qs[j] is not None:
                    sel.append(qs[j])
                    labels.append(f"{label} = {xs_[j]:.2f} m")
            stick_figure_panel(ax, mech, sel, labels=labels, title=f"dexterous configurations {arm}")
        figures.append(save(fig, outdir / "dexterous_configurations.png"))
    notes = [f"{points} points x ∈ [0, {reach:g}] m on y = 0; global optimum per point (grid + Nelder–Mead)",
             "kinematic: the same with or without --no-ros (no ROS run needed)"]
    return ExperimentResult("max-manipulability", table, columns, rows, figures, notes=notes)


