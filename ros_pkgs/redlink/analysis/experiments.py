"""The seed documents' studies as reproducible experiments (``redlink experiment NAME``).

Each experiment returns an :class:`ExperimentResult` (a JSON table keyed by arm or
variant, flat rows for CSV and printing, figures) and writes everything into one folder
(default ``experiments/<name>/``): ``table.json``, ``table.csv``, ``*.png`` and, for runs
through the ROS stack, the bags under ``bags/``.

``max-manipulability`` (lecture §4.3)
    The largest posture-aware manipulability w_p reachable at each point of the line
    y = 0, x ∈ [0, reach], for the lecture's 2R–5R arms (first link 0.25 m, reach 0.5 m):
    the global optimum over the redundant parameters (the optimum-configuration
    resolver in ``global`` mode: a grid over up to three parameters, the best starts
    refined by Nelder–Mead). Closed forms: w_p = 0 for the 2R arm; for the 3R arm
    w_p = L0 L1 |sin θ1|, maximal (L0 L1) where θ1 = ±π/2 is reachable.
``cp-control`` (lecture §4.4–4.5)
    2R–5R on trajectories A–E (4 s, quintic time scaling), resolved by (a) the optimum
    configuration per point (global mode: the lecture's original method), (b) the
    posture specified continuously (linear from the optimum posture at the start of the
    path to the one at its end, the remaining redundancy by the optimum resolver in
    continuation mode), (c) gradient projection q̇ = J⁺ẋ + k(I − J⁺J)∇w_p (k = 20).
    Kinematic part: the path is resolved at ``samples`` CP points (default 161, Δt =
    4 s / 160 = 25 ms; gradient projection, a differential method, runs at 1 kHz and is
    taken at the same points); the maximum manipulability and the velocity discontinuities come
    from that setpoint stream. Dynamic part (the response): the setpoint stream is
    interpolated (PCHIP: C¹, no overshoot, a jump stays inside its sample interval) to
    the 1 kHz control rate and tracked by the computed-torque controller (ω_n = 30 rad/s)
    on the plant, with a small servo's torque limit (``tau_max``, default 1 N·m per
    joint; the continuous variants need well under that; even without a limit a jump
    costs accuracy, because the interpolated switch between two configurations on the
    path passes through configurations off it). From the response: the time ratio
    keeping the path within 1 mm, the positioning (tracking) error, the error after each
    discontinuity.
``tip-mass`` (the report, ../shared/seeds/001)
    The two-link arm (scenario ``report_two_link``: computed torque, ω_n = 10 rad/s,
    first-order demand filter) for μ = 0, 0.25, 0.5, 1, 2: peak and RMS T1, T2 and the
    torque curves. Step-size study: the continuous closed loop (controller inside the
    ODE, as in the report's Simulink model) integrated with fixed-step RK4 and
    semi-implicit Euler for steps h, against a reference (DOP853, rtol 1e-12); and the
    sampled-data loop of the runner (controller at the step, torque held) at sim.dt = h.
``closed-loop-dexterity`` (lecture §5)
    The redundant closed-loop 6-DOF mechanism along a path, maximizing w alone versus
    Φ = τ² w (kinematic): w, τ, Φ along the path and the lowest τ each reaches; the
    five-bar (no redundancy) for reference.
``actuator-failure`` (lecture §1.1 (3), "no problem if a few actuators will be broken down")
    :func:`~redlink.analysis.failure_experiment.actuator_failure_experiment`: the 4R and
    5R arms on trajectory B (4 s) with one joint failing half way, each joint in turn,
    locked and limp (limp with and without a little joint friction), and a 10-link arm
    losing three joints one after another; the tracking error before and after the
    failure, and a figure of the error against time for a few cases.

Without ``--no-ros``, ``cp-control`` and ``tip-mass`` also run a small subset through the
real stack (a ``ros_runner`` callable given by the CLI: cfg → bag) and put the numbers of
both paths side by side (``ros_vs_runner`` in the table); ``actuator-failure`` runs one
scheduled failure (4R, joint 2 locked at t = 2 s, ``sim.failures``) through the stack and
compares it with the runner and with the core experiment's row.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .loaders import RunData, from_run_result, load_bag
from .metrics import compute_metrics
from .report import format_rows, format_value, rows_to_csv

__all__ = ["EXPERIMENTS", "ExperimentResult", "run_experiment", "max_wp_along_line", "w_p_3r_closed_form",
           "cp_control_case", "tip_mass_sweep", "step_size_study", "ARMS", "TRAJECTORIES", "CP_METHODS"]

ARMS = ("2R", "3R", "4R", "5R")
TRAJECTORIES = ("A", "B", "C", "D", "E")
CP_METHODS = ("optimum_global", "posture_linear", "gradient_projection")
#: Resolver statuses where the target was not met and the last setpoint was held.
HELD_STATUSES = (1, 4, 5, 6)


@dataclass
class ExperimentResult:
    """What an experiment produced. ``table`` is the JSON table (keys named after the
    arm or variant), ``rows``/``columns`` the flat table for CSV and printing."""

    name: str
    table: dict
    columns: list
    rows: list
    figures: list = field(default_factory=list)
    bags: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    outdir: Path | None = None
    elapsed_s: float = 0.0
    extra_tables: dict = field(default_factory=dict)   # name -> (columns, rows)

    def text(self) -> str:
        parts = [f"experiment {self.name}"]
        parts.append(format_rows(self.columns, [[_cell(r.get(c)) for c in self.columns] for r in self.rows]))
        for title, (cols, rows) in self.extra_tables.items():
            parts.append(f"\n{title}")
            parts.append(format_rows(cols, [[_cell(r.get(c)) for c in cols] for r in rows]))
        parts += [f"note: {n}" for n in self.notes]
        if self.outdir is not None:
            parts.append(f"written to {self.outdir} ({len(self.figures)} figure(s), {self.elapsed_s:.1f} s)")
        return "\n".join(parts)

    def json_text(self) -> str:
        return json.dumps(_plain(self.table), indent=2)

    def csv_text(self) -> str:
        return rows_to_csv(self.columns, [[_plain(r.get(c)) for c in self.columns] for r in self.rows])

    def write(self, outdir: Path) -> None:
        outdir.mkdir(parents=True, exist_ok=True)
        (outdir / "table.json").write_text(self.json_text() + "\n")
        (outdir / "table.csv").write_text(self.csv_text())
        for title, (cols, rows) in self.extra_tables.items():
            slug = title.split(":")[0].strip().replace(" ", "_")
            (outdir / f"{slug}.csv").write_text(rows_to_csv(cols, [[_plain(r.get(c)) for c in cols] for r in rows]))
        self.outdir = outdir


def _cell(v):
    return v if isinstance(v, str) else format_value(_plain(v))


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _progress(iterable, total=None, desc="", enabled=True):
    if not enabled:
        return iterable
    from tqdm import tqdm
    return tqdm(iterable, total=total, desc=desc, leave=False, dynamic_ncols=True)


def _zero_sample(x, y, t=0.0, index=0):
    from ..trajectory import CartesianSample
    z = np.zeros(2)
    return CartesianSample(t=t, x=np.array([x, y], dtype=float), xd=z, xdd=z, index=index)


# ============================================================ max-manipulability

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
    from ..mechanisms import make_mechanism
    from ..objectives import make_objective
    from ..redundancy import OptimumConfigurationResolver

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
    from ..mechanisms import make_mechanism
    from .plots import pyplot, save, stick_figure_panel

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


# ==================================================================== cp-control

def _cp_cfg(arm: str, traj: str, method: str, *, duration: float, tau_max: float, phi=(0.0, 0.0)) -> dict:
    from ..config import load_scenario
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
    from .. import scenario as sc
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
    from .. import scenario as sc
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
    from .. import scenario as sc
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
    and plant at the control rate; returns the response arrays."""
    from scipy.interpolate import PchipInterpolator

    from .. import scenario as sc
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    ctl = sc.build_controller(cfg, mech)
    plant = sc.build_plant(cfg, mech)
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
    n = mech.n
    plant.reset(q_s[0], np.zeros(n))
    q = np.zeros((steps, n))
    qd = np.zeros((steps, n))
    tau = np.zeros((steps, n))
    sat = np.zeros((steps, n), dtype=bool)
    x = np.zeros((steps, 2))
    x_des = np.zeros((steps, 2))
    ok = True
    for k in range(steps):
        st = plant.state
        out = ctl.compute(st.q, st.qd, q_des[k], qd_des[k], qdd_des[k])
        q[k], qd[k] = st.q, st.qd
        x[k] = mech.forward_kinematics(st.q)[:2]
        x_des[k] = traj.sample(min(t[k], traj.duration)).x
        new = plant.step(out.tau)
        tau[k], sat[k] = new.tau_applied, out.saturated | new.saturated
        if new.diverged:
            ok = False
            keep = k + 1
            t, q, qd, tau, sat, x, x_des = (a[:keep] for a in (t, q, qd, tau, sat, x, x_des))
            q_des, qd_des, qdd_des = q_des[:keep], qd_des[:keep], qdd_des[:keep]
            break
    return dict(t=t, q=q, qd=qd, q_des=q_des, qd_des=qd_des, qdd_des=qdd_des, tau=tau, saturated=sat, x=x,
                x_des=x_des, mechanism=mech, ok=ok)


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
    from .plots import pyplot, save, stick_figure_panel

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


# ======================================================================= tip-mass

def tip_mass_sweep(mus=(0.0, 0.25, 0.5, 1.0, 2.0), overrides: dict | None = None):
    """The report's two-link arm for each μ through the runner: (rows, RunData per μ)."""
    from ..config import load_scenario
    from ..runner import run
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
    coordinate (q_aug = [q, t], qd_aug = [q̇, 1]) so the core's fixed-step integrators apply."""
    from .. import scenario as sc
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
    from ..config import load_scenario
    from ..dynamics.integrators import integrate_fixed, integrate_reference, mechanical_ode
    from ..runner import run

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
    from .plots import pyplot, save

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
        from ..config import load_scenario
        cfgs = [load_scenario("report_two_link", {"mechanism.mu": float(mu), "scenario.name": f"report_two_link_mu{mu:g}"})
                for mu in ros_mus]
        _ros_vs_runner(result, outdir, ros_runner, cfgs, progress)
    return result


# ============================================================ ROS vs runner

#: Metrics compared between the ROS stack and the runner, with the tolerance each must meet.
ROS_COMPARE = (("tracking_error_rms_m", 1e-6, 1e-3), ("tracking_error_max_m", 1e-6, 1e-3),
               ("joint_error_max_rad", 1e-6, 1e-3), ("torque_peak_Nm", 1e-6, 1e-3),
               ("torque_rms_Nm", 1e-6, 1e-3), ("w_p_min", 1e-9, 1e-3), ("velocity_discontinuity_count", 0, 0))


def ros_vs_runner_rows(cfg: dict, bag: Path) -> list[dict]:
    """The same scenario through the ROS stack (its bag) and the runner, metric by metric:
    absolute and relative difference and whether it is within tolerance
    (|a − b| <= atol + rtol·|b|, see :data:`ROS_COMPARE`)."""
    from ..runner import run
    mr = compute_metrics(from_run_result(run(cfg))).values
    mb = compute_metrics(load_bag(bag)).values
    rows = []
    for key, atol, rtol in ROS_COMPARE:
        a, b = mb.get(key), mr.get(key)
        if a is None or b is None:
            continue
        a_arr, b_arr = np.atleast_1d(np.asarray(a, dtype=float)), np.atleast_1d(np.asarray(b, dtype=float))
        diff = float(np.max(np.abs(a_arr - b_arr)))
        ok = bool(np.all(np.abs(a_arr - b_arr) <= atol + rtol * np.abs(b_arr)))
        rows.append({"scenario": cfg["scenario.name"], "metric": key, "ros": a, "runner": b,
                     "abs_diff": diff, "within_tolerance": ok, "tolerance": f"{atol:g} + {rtol:g}·|runner|"})
    return rows


def _ros_vs_runner(result: ExperimentResult, outdir: Path, ros_runner, cfgs, progress) -> None:
    rows = []
    for cfg in _progress(cfgs, total=len(cfgs), desc="ROS runs", enabled=progress):
        bag = ros_runner(cfg, outdir / "bags")
        result.bags.append(bag)
        rows += ros_vs_runner_rows(cfg, bag)
    result.table["ros_vs_runner"] = rows
    result.extra_tables["ROS stack vs runner: the same scenario both ways"] = (
        ["scenario", "metric", "ros", "runner", "abs_diff", "within_tolerance"], rows)
    result.notes.append("ROS subset: " + ", ".join(c["scenario.name"] for c in cfgs) + f"; every compared metric within "
                        f"tolerance: {all(r['within_tolerance'] for r in rows)}")


# ============================================================ closed-loop dexterity

def closed_loop_dexterity(outdir: Path, *, samples: int = 41, progress: bool = True, ros_runner=None,
                          start=(-0.05, 0.22), end=(0.08, 0.32), **_) -> ExperimentResult:
    """closed_6dof along a line: maximize w versus Φ = τ² w (kinematic, continuation)."""
    from ..config import load_scenario
    from .plots import pyplot, save, stick_figure_panel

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


# ============================================================ actuator failure

#: The case run through the live stack by ``actuator-failure`` (without ``--no-ros``).
FAILURE_STACK_CASE = ("4R", 2, "locked")


def failure_scenario(arm: str, joint: int, mode: str, *, duration: float = 4.0, gain: float = 5.0,
                     omega_n: float = 30.0, objective: str = "manipulability", damping: float = 0.0) -> dict:
    """The scenario of one actuator-failure case (joint failing at duration / 2), for the
    runner and the stack: the loop of :func:`~redlink.analysis.failure_experiment.simulate_with_failures`."""
    from ..config import load_scenario
    return load_scenario("lecture_4r_B", {
        "mechanism.preset": arm, "trajectory.duration": duration, "trajectory.hold": 0.0,
        "resolver.method": "gradient_projection", "resolver.objective": objective, "resolver.gain": gain,
        "controller.omega_n": omega_n, "sim.damping": damping,
        "sim.failures": [f"{joint}:{mode}@{0.5 * duration:g}"],
        "scenario.name": f"failure_{arm}_j{joint}_{mode}"})


def _windows(t, err, t_fail, settle):
    def win(t0, t1=math.inf):
        sel = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
        e = err[sel]
        return {"max_m": float(e.max()) if e.size else None,
                "rms_m": float(np.sqrt(np.mean(e ** 2))) if e.size else None}
    return {"before": win(0.0, t_fail), "after": win(t_fail), "after_settled": win(t_fail + settle)}


def actuator_failure(outdir: Path, *, arms=("4R", "5R"), duration: float = 4.0, many_links: int = 10,
                     progress: bool = True, ros_runner=None, **_) -> ExperimentResult:
    from .failure_experiment import FailureEvent, actuator_failure_experiment, simulate_with_failures
    from ..mechanisms import make_mechanism
    from ..trajectory import trajectory_from_config
    from .plots import pyplot, save

    bar = _progress(range(2), total=2, desc="actuator-failure", enabled=progress)
    it = iter(bar)
    table = actuator_failure_experiment(arms=arms, duration=duration, many_links=many_links)
    next(it, None)
    par = table["parameters"]
    t_fail, settle = par["failure_time_s"], par["settle_s"]
    rows = []

    def row(arm, case, mode, damping, r):
        return {"arm": arm, "case": case, "mode": mode, "damping": damping, "ok": r["ok"],
                "before_max_m": r["before"]["max_m"], "after_max_m": r["after"]["max_m"],
                "after_rms_m": r["after"]["rms_m"], "settled_max_m": r["after_settled"]["max_m"],
                "held_steps_after": r["after"]["held_steps"]}

    for arm, entry in table.items():
        if arm == "parameters":
            continue
        rows.append(row(arm, "healthy", "", 0.0, entry["healthy"]))
        for c in entry["cases"]:
            case = f"joint {c['joint']}" if "joint" in c else "joints " + ",".join(map(str, c["joints"]))
            rows.append(row(arm, case, c["mode"], c["damping"], c))
    columns = ["arm", "case", "mode", "damping", "ok", "before_max_m", "after_max_m", "after_rms_m", "settled_max_m",
               "held_steps_after"]
    # Figure: the error against time for a few cases of the first arm
    arm = arms[0]
    mech = make_mechanism(arm)
    traj = trajectory_from_config({"kind": "lecture", "name": par["trajectory"], "duration": duration})
    common = dict(dt=par["dt_s"], omega_n=par["omega_n"], gain=par["gain"], objective=par["objective"])
    shown = [("healthy", (), 0.0), (f"joint {mech.n - 2} locked", [FailureEvent(t_fail, mech.n - 2, "locked")], 0.0),
             ("joint 1 locked", [FailureEvent(t_fail, 1, "locked")], 0.0),
             (f"joint {mech.n - 1} limp, b = 0.005", [FailureEvent(t_fail, mech.n - 1, "limp")], 0.005)]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for label, events, b in shown:
        r = simulate_with_failures(mech, traj, events, damping=b, **common)
        ax.semilogy(r.t, np.maximum(r.error, 1e-9), lw=1.1, label=label)
    next(it, None)
    ax.axvline(t_fail, color="k", ls="--", lw=0.8, label=f"failure, t = {t_fail:g} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|x − x_des| (m)")
    ax.set_title(f"{arm} on trajectory {par['trajectory']}: tracking error before and after one joint fails")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    figures = [save(fig, outdir / "actuator_failure_error.png")]
    notes = [f"gradient projection (k = {par['gain']:g}, objective {par['objective']}), computed torque "
             f"ω_n = {par['omega_n']:g} rad/s, trajectory {par['trajectory']} in {duration:g} s; one joint fails at "
             f"t = {t_fail:g} s; 'settled' = from {settle:g} s after the failure",
             "a locked proximal joint can shrink the workspace so that the rest of the path leaves it: those "
             "targets are held (held_steps_after)",
             "limp cases: damping b (N·m·s/rad) is joint friction the controller does not know; without it a limp "
             "link of a horizontal arm spins up under the reaction of the others"]
    result = ExperimentResult("actuator-failure", table, columns, rows, figures, notes=notes)
    if ros_runner is not None:
        _failure_through_stack(result, outdir, ros_runner, duration, settle, progress)
    return result


def _failure_through_stack(result, outdir, ros_runner, duration, settle, progress) -> None:
    """One scheduled failure through the live stack: its bag against the runner (metric by
    metric) and against the core experiment's row (error windows)."""
    from ..runner import run
    arm, joint, mode = FAILURE_STACK_CASE
    cfg = failure_scenario(arm, joint, mode, duration=duration)
    t_fail = 0.5 * duration
    bag = ros_runner(cfg, outdir / "bags")
    result.bags.append(bag)
    rows = ros_vs_runner_rows(cfg, bag)
    data = load_bag(bag)
    ref = run(cfg)
    stack_err = np.hypot(*(data.x - data.x_des).T)
    windows = {"stack": _windows(data.t_x, stack_err, t_fail, settle),
               "runner": _windows(ref.t, ref.tracking_error(), t_fail, settle)}
    core = next((c for c in result.table.get(arm, {}).get("cases", []) if c.get("joint") == joint
                 and c["mode"] == mode), None)
    if core is not None:
        windows["core_experiment"] = {k: {"max_m": core[k]["max_m"], "rms_m": core[k]["rms_m"]}
                                      for k in ("before", "after", "after_settled")}
    for window in ("before", "after", "after_settled"):
        a, b = windows["stack"][window]["max_m"], windows["runner"][window]["max_m"]
        rows.append({"scenario": cfg["scenario.name"], "metric": f"tracking_error_{window}_failure_max_m",
                     "ros": a, "runner": b, "abs_diff": abs(a - b), "within_tolerance": abs(a - b) <= 1e-9,
                     "tolerance": "1e-09", "core_experiment": windows.get("core_experiment", {}).get(window, {})
                     .get("max_m")})
    same = (np.array_equal(stack_err, ref.tracking_error()) if stack_err.shape == ref.tracking_error().shape
            else False)
    result.table["ros_vs_runner"] = rows
    result.table["stack_case"] = {"arm": arm, "joint": joint, "mode": mode, "failure_time_s": t_fail,
                                  "sim.failures": cfg["sim.failures"], "bag": str(bag), "windows": windows,
                                  "tracking_error_identical_to_runner": bool(same)}
    result.extra_tables["ROS stack vs runner: the same scheduled failure both ways"] = (
        ["scenario", "metric", "ros", "runner", "abs_diff", "within_tolerance", "core_experiment"], rows)
    result.notes.append(f"ROS run: {arm}, joint {joint} {mode} at t = {t_fail:g} s (sim.failures "
                        f"{cfg['sim.failures']}); tracking error identical to the runner's: {same}; every compared "
                        f"metric within tolerance: {all(r['within_tolerance'] for r in rows)}; core_experiment: the "
                        f"same case in actuator_failure_experiment (simulate_with_failures)")


# ============================================================ registry and entry point

EXPERIMENTS: dict[str, Callable[..., ExperimentResult]] = {
    "max-manipulability": max_manipulability,
    "cp-control": cp_control,
    "tip-mass": tip_mass,
    "closed-loop-dexterity": closed_loop_dexterity,
    "actuator-failure": actuator_failure,
}


def run_experiment(name: str, outdir: str | Path | None = None, *, ros_runner=None, progress: bool = True,
                   **options) -> ExperimentResult:
    """Run one experiment and write its table (JSON + CSV) and figures into ``outdir``
    (default ``experiments/<name>``). ``ros_runner(cfg, bags_dir) -> bag`` runs a scenario
    through the ROS stack (None: everything through the core, ``--no-ros``)."""
    from ..validation import UnknownNameError
    if name not in EXPERIMENTS:
        raise UnknownNameError("experiment", name, sorted(EXPERIMENTS))
    outdir = Path(outdir) if outdir is not None else Path("experiments") / name
    outdir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = EXPERIMENTS[name](outdir, ros_runner=ros_runner, progress=progress, **options)
    result.elapsed_s = time.perf_counter() - start
    result.table.setdefault("_meta", {})
    result.table["_meta"] = {"experiment": name, "elapsed_s": result.elapsed_s, "ros": ros_runner is not None,
                             "notes": result.notes, "figures": [Path(f).name for f in result.figures]}
    result.write(outdir)
    return result


# ============================================================ the tables of docs/experiments.md

@dataclass(frozen=True)
class DocTable:
    """A table of docs/experiments.md and where it comes from: experiment ``experiment``
    (``redlink experiment NAME --no-ros``), its main table (``source`` None) or the extra
    table titled ``source``, the ``columns`` shown (None: all), cells to ``digits``
    significant digits. ``volatile`` columns are wall-clock times: written, never compared.
    ``quick``: cheap enough for the test suite (tests/analysis/test_docs_tables.py); the
    others are compared by ``scripts/doc_tables.py --check`` (its docstring says so)."""

    experiment: str
    source: str | None = None
    columns: tuple | None = None
    digits: int = 4
    volatile: tuple = ()
    quick: bool = False


#: Every table of docs/experiments.md, by the id of its ``<!-- doc-table: ID -->`` marker.
DOC_TABLES: dict[str, DocTable] = {
    "max-manipulability": DocTable("max-manipulability", quick=True),
    "cp-control/summary": DocTable("cp-control", "performance on response: per arm and method over trajectories A-E"),
    "cp-control/all": DocTable("cp-control"),
    "tip-mass": DocTable("tip-mass", quick=True),
    "tip-mass/step-size": DocTable("tip-mass", "step-size study", quick=True,
                                   volatile=("rk4_time_s", "euler_time_s", "runner_time_s")),
    "closed-loop-dexterity": DocTable("closed-loop-dexterity"),
    "actuator-failure": DocTable("actuator-failure", columns=(
        "arm", "case", "mode", "damping", "before_max_m", "after_max_m", "after_rms_m", "settled_max_m",
        "held_steps_after"), digits=3),
}

DOC_TABLE_MARKER = "<!-- doc-table: {} -->"
_ROW_KEYS = ("arm", "trajectory", "method", "case", "mode", "damping", "variant", "mu", "h_s")   # name a row


def doc_table_rows(result: ExperimentResult, spec: DocTable) -> tuple[list, list]:
    """(columns, rows of cell strings) of the docs table ``spec`` from an experiment's result."""
    if spec.source is None:
        cols, rows = result.columns, result.rows
    else:
        cols, rows = result.extra_tables[spec.source]
    cols = list(spec.columns or cols)

    def cell(v):
        if isinstance(v, str):
            return v
        s = format_value(_plain(v), spec.digits)
        return "–" if s == "-" else s   # the docs' dash for "none"

    return cols, [[cell(r.get(c)) for c in cols] for r in rows]


def doc_table_markdown(result: ExperimentResult, spec: DocTable) -> str:
    """The markdown of a docs table (header, rule, rows), as docs/experiments.md has it."""
    cols, rows = doc_table_rows(result, spec)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def doc_table_in(doc: str, table_id: str) -> str:
    """The markdown table that follows the marker of ``table_id`` in ``doc`` (raises
    KeyError without the marker)."""
    marker = DOC_TABLE_MARKER.format(table_id)
    if marker not in doc:
        raise KeyError(f"docs/experiments.md has no {marker}")
    after = doc.split(marker, 1)[1].lstrip("\n").split("\n")
    lines = []
    for line in after:
        if not line.startswith("|"):
            break
        lines.append(line)
    return "\n".join(lines)


def compare_doc_table(doc_table: str, result: ExperimentResult, spec: DocTable) -> list[str]:
    """Differences (one line each) between a committed docs table and what the experiment
    prints, at display precision; empty when equal. ``volatile`` columns are skipped."""
    fresh = doc_table_markdown(result, spec).split("\n")
    old = doc_table.split("\n")
    cols = [c.strip() for c in fresh[0].strip("|").split("|")]
    problems = []
    if old[:1] != fresh[:1]:
        return [f"columns differ: docs {old[:1]} vs now {fresh[:1]}"]
    if len(old) != len(fresh):
        problems.append(f"{len(old) - 2} rows in the docs, {len(fresh) - 2} now")
    skip = {cols.index(c) for c in spec.volatile if c in cols}
    for k, (a, b) in enumerate(zip(old[2:], fresh[2:])):
        ca = [c.strip() for c in a.strip("|").split("|")]
        cb = [c.strip() for c in b.strip("|").split("|")]
        for j, (x, y) in enumerate(zip(ca, cb)):
            if j not in skip and x != y:
                label = " ".join(cb[i] for i, c in enumerate(cols) if c in _ROW_KEYS) or cb[0]
                problems.append(f"row {k + 1} ({label}), {cols[j]}: docs {x}, now {y}")
    return problems


def replace_doc_table(doc: str, table_id: str, markdown: str, keep: Sequence[str] = ()) -> str:
    """``doc`` with the table after ``table_id``'s marker replaced by ``markdown``; the
    cells of the columns ``keep`` (wall-clock times) stay as committed where the rows match."""
    old = doc_table_in(doc, table_id)
    new_lines, old_lines = markdown.split("\n"), old.split("\n")
    cols = [c.strip() for c in new_lines[0].strip("|").split("|")]
    kept = [cols.index(c) for c in keep if c in cols]
    if kept and len(new_lines) == len(old_lines) and new_lines[0] == old_lines[0]:
        for k in range(2, len(new_lines)):
            a = [c.strip() for c in old_lines[k].strip("|").split("|")]
            b = [c.strip() for c in new_lines[k].strip("|").split("|")]
            for j in kept:
                b[j] = a[j]
            new_lines[k] = "| " + " | ".join(b) + " |"
        markdown = "\n".join(new_lines)
    marker = DOC_TABLE_MARKER.format(table_id)
    head, tail = doc.split(marker, 1)
    return head + marker + tail.replace(old, markdown, 1)


def _csv_value(text: str):
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def result_from_files(name: str, outdir: str | Path) -> ExperimentResult:
    """The tables of a finished ``redlink experiment NAME --out DIR`` read back from its CSV
    files (full precision, as :meth:`ExperimentResult.write` wrote them), with the figures
    found there: what the docs tables need without running the experiment again."""
    import csv
    outdir = Path(outdir)

    def read(path):
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
        cols = rows[0]
        return cols, [{c: _csv_value(v) for c, v in zip(cols, r)} for r in rows[1:]]

    cols, rows = read(outdir / "table.csv")
    extra = {}
    for spec in DOC_TABLES.values():
        if spec.experiment == name and spec.source is not None:
            slug = spec.source.split(":")[0].strip().replace(" ", "_")
            extra[spec.source] = read(outdir / f"{slug}.csv")
    return ExperimentResult(name, {}, cols, rows, figures=sorted(str(p) for p in outdir.glob("*.png")),
                            outdir=outdir, extra_tables=extra)
