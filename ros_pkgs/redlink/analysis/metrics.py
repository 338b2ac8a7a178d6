"""Metrics of one run (a bag or a runner result, through :class:`~.loaders.RunData`).

Every metric has a fixed key, unit and definition (:data:`METRICS`); the JSON and CSV
outputs of ``redlink analyze`` carry exactly these keys, in this order, whatever the
input (a value that cannot be computed is ``null`` and the reason is listed in
``skipped``). Definitions (lecture = ../shared/seeds/000, §4.4–4.5):

Cartesian tracking error
    e_k = |x_k − x_des,k| (m) at the matched samples (``/ee_pose`` against
    ``/cp_target`` at equal stamps); RMS = sqrt(mean e_k²), max = max e_k.
Time ratio keeping the desired trajectory (the lecture's "time ratio to keep desired
trajectory")
    the fraction of the matched samples with e_k <= tolerance (default 1 mm). The
    samples are one per control period, so this is the fraction of the run's time.
Joint tracking error
    q_des − q of the control-step series (rad): RMS and max |·| per joint and over all.
Dexterity
    w = sqrt(det J Jᵀ), w_p (posture-aware, the lecture's §4.2), τ (transmission index,
    closed chains), Φ (the resolver's objective value): min, mean, max over the resolver
    steps, NaN values (undefined) ignored. The lowest distance to a singularity is
    reported as min w and as max cond(J) (and its inverse, the smallest σ_min/σ_max).
Velocity discontinuity (the lecture's "discontinuity of velocities")
    between consecutive setpoints k and k+1 (the ``/joint_setpoint`` stream) the jump of
    joint i's velocity setpoint is |q̇_d,i(k+1) − q̇_d,i(k)|. An acceleration bound a_max
    (default 100 rad/s², ``accel_bound``) allows at most a_max·Δt_k. A *discontinuity*
    is a maximal run of consecutive sample pairs where some joint's jump exceeds
    a_max·Δt_k: a velocity step counts once, and so does a one-sample spike (up and
    straight back down). Reported: the count, the largest jump (rad/s) and its joint,
    the times (s, the first sample after each jump).
Positioning error due to a discontinuity
    for each discontinuity at t_j, the largest Cartesian error e_k for t_j <= t_k <
    min(t_j + window, next discontinuity) (window default 0.5 s); the max over them.
Torque
    per joint: peak max|τ_i|, RMS sqrt(mean τ_i²) (N·m), and the time at the torque limit:
    the control periods whose torque was clipped (``saturated`` in
    ``/controller_state``; for the runner |τ_i| >= tau_max_i) times the period (s), and
    as a fraction of the run.
Resolver solve time
    median, 99th percentile, max of the measured wall-clock solve time per step (s).
Real-time runs
    ``commands_in_time`` and ``missed_periods`` from the simulator's final
    ``/diagnostics`` status; missed_period_ratio = missed / (missed + in time). Not
    applicable to lockstep runs or to the runner (null).
Recorder losses
    messages the recorder counted as lost (metadata.yaml, see
    :data:`~.loaders.RECORDER_LOSSES_KEY`), per topic with a loss; ``{}`` when none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .loaders import RunData

__all__ = ["METRICS", "METRIC_KEYS", "SCHEMA_VERSION", "Metrics", "compute_metrics",
           "velocity_discontinuities", "time_ratio_on_path", "DEFAULT_TOLERANCE",
           "DEFAULT_ACCEL_BOUND", "DEFAULT_JUMP_WINDOW"]

SCHEMA_VERSION = "redlink.analysis.metrics/1"
DEFAULT_TOLERANCE = 1e-3      # m
DEFAULT_ACCEL_BOUND = 100.0   # rad/s²
DEFAULT_JUMP_WINDOW = 0.5     # s

#: (key, unit, meaning). Keys ending in ``_per_joint`` or listed as lists hold one value
#: per joint; ``resolver_status_counts`` is a mapping status name -> count.
METRICS: tuple[tuple[str, str, str], ...] = (
    ("duration_s", "s", "time span of the control-step series"),
    ("control_steps", "", "number of control steps analysed"),
    ("control_period_s", "s", "median spacing of the control steps"),
    ("n_joints", "", "number of joints"),
    ("tracking_samples", "", "samples where target and actual end effector are both known"),
    ("tracking_error_rms_m", "m", "RMS of |x - x_des|"),
    ("tracking_error_max_m", "m", "max of |x - x_des|"),
    ("time_ratio_on_path", "", "fraction of samples with |x - x_des| <= tolerance"),
    ("time_ratio_tolerance_m", "m", "tolerance of time_ratio_on_path"),
    ("joint_error_rms_rad", "rad", "RMS of q_des - q over every joint and sample"),
    ("joint_error_max_rad", "rad", "max |q_des - q| over every joint and sample"),
    ("joint_error_rms_per_joint_rad", "rad", "RMS of q_des - q per joint (list)"),
    ("joint_error_max_per_joint_rad", "rad", "max |q_des - q| per joint (list)"),
    ("w_min", "m^2", "min of the manipulability w"),
    ("w_mean", "m^2", "mean of w"),
    ("w_max", "m^2", "max of w"),
    ("w_p_min", "m^2", "min of the posture-aware manipulability w_p"),
    ("w_p_mean", "m^2", "mean of w_p"),
    ("w_p_max", "m^2", "max of w_p"),
    ("transmission_index_min", "", "min of the transmission index tau (closed chains)"),
    ("transmission_index_mean", "", "mean of tau"),
    ("transmission_index_max", "", "max of tau"),
    ("objective", "", "name of the objective the resolver maximised"),
    ("objective_min", "", "min of the objective value Phi"),
    ("objective_mean", "", "mean of Phi"),
    ("objective_max", "", "max of Phi"),
    ("condition_number_max", "", "max cond(J): the closest approach to a singularity"),
    ("inverse_condition_min", "", "min 1/cond(J) = sigma_min/sigma_max (0 at a singularity)"),
    ("velocity_discontinuity_count", "", "number of setpoint velocity discontinuities"),
    ("velocity_discontinuity_max_jump_rad_s", "rad/s", "largest jump of a joint's setpoint velocity "
     "between consecutive setpoints"),
    ("velocity_discontinuity_joint", "", "joint of the largest jump"),
    ("velocity_discontinuity_times_s", "s", "times of the discontinuities (list)"),
    ("velocity_discontinuity_accel_bound_rad_s2", "rad/s^2", "acceleration bound a_max of the definition"),
    ("positioning_error_after_discontinuity_max_m", "m", "largest Cartesian error within the window "
     "after a discontinuity"),
    ("positioning_error_window_s", "s", "that window"),
    ("torque_peak_Nm", "N*m", "max |tau_i| per joint (list)"),
    ("torque_rms_Nm", "N*m", "RMS of tau_i per joint (list)"),
    ("time_at_torque_limit_s", "s", "time with the torque clipped at its limit, per joint (list)"),
    ("time_at_torque_limit_ratio", "", "that time as a fraction of the run, per joint (list)"),
    ("solve_time_median_s", "s", "median resolver solve time"),
    ("solve_time_p99_s", "s", "99th percentile of the resolver solve time"),
    ("solve_time_max_s", "s", "max resolver solve time"),
    ("resolver_iterations_mean", "", "mean solver iterations per step"),
    ("resolver_status_counts", "", "resolver steps per status (mapping)"),
    ("sim_mode", "", "lockstep, realtime or runner"),
    ("sim_status", "", "the simulator's final message"),
    ("commands_in_time", "", "real-time runs: control periods with a fresh command"),
    ("missed_periods", "", "real-time runs: control periods without a fresh command"),
    ("missed_period_ratio", "", "missed / (missed + in time)"),
    ("recorder_lost_messages", "", "messages the recorder lost, per topic with a loss (mapping; "
     "null when the bag does not say)"),
)
METRIC_KEYS = tuple(k for k, _, _ in METRICS)
UNITS = {k: u for k, u, _ in METRICS}


@dataclass
class Metrics:
    """The metrics of one run: ``values`` (every key of :data:`METRIC_KEYS`), what was
    skipped and why, and a description of the source."""

    source: str
    kind: str
    name: str
    values: dict
    skipped: list = field(default_factory=list)
    problems: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    complete: bool = True
    # time series reused by the plots (not serialised)
    series: dict = field(default_factory=dict, repr=False)

    def to_json(self) -> dict:
        """Plain data with NaN/inf turned into null (valid JSON)."""
        return {"schema": SCHEMA_VERSION, "source": self.source, "kind": self.kind, "name": self.name,
                "complete": self.complete, "metrics": {k: _plain(self.values.get(k)) for k in METRIC_KEYS},
                "units": {k: UNITS[k] for k in METRIC_KEYS}, "skipped": list(self.skipped),
                "problems": list(self.problems), "notes": list(self.notes)}

    def flat(self) -> list[tuple[str, str, Any]]:
        """(key, unit, value) rows with lists as ``key[i]`` and mappings as ``key.name``."""
        rows = []
        for k in METRIC_KEYS:
            v = _plain(self.values.get(k))
            if isinstance(v, list):
                if not v:
                    rows.append((k, UNITS[k], None))
                for i, x in enumerate(v):
                    rows.append((f"{k}[{i}]", UNITS[k], x))
            elif isinstance(v, dict):
                if not v:
                    rows.append((k, UNITS[k], None))
                for name, x in v.items():
                    rows.append((f"{k}.{name}", UNITS[k], x))
            else:
                rows.append((k, UNITS[k], v))
        return rows


def _plain(v):
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return v


def _stats(a: np.ndarray | None):
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return None
    return float(a.min()), float(a.mean()), float(a.max())


# ----------------------------------------------------------------- building blocks

@dataclass
class Discontinuities:
    count: int
    times: np.ndarray          # s, the first sample after each jump
    jumps: np.ndarray          # rad/s, largest jump in each event
    joints: np.ndarray         # joint of that largest jump
    max_jump: float            # rad/s, largest jump over the whole stream (also below threshold)
    max_joint: int
    jump_series: np.ndarray    # (K-1,) largest jump between each pair of consecutive samples
    threshold_series: np.ndarray  # (K-1,) a_max Δt_k


def velocity_discontinuities(t: np.ndarray, qd: np.ndarray, accel_bound=DEFAULT_ACCEL_BOUND) -> Discontinuities:
    """Velocity discontinuities of a setpoint stream (see the module docstring).

    Parameters
    ----------
    t : (K,) sample times (s), increasing.
    qd : (K, n) setpoint velocities (rad/s).
    accel_bound : a_max (rad/s²), scalar or (n,).

    >>> t = np.arange(6) * 0.01
    >>> qd = np.array([[0.0], [0.0], [1.0], [1.0], [0.0], [0.0]])
    >>> velocity_discontinuities(t, qd, 10.0).count
    2
    """
    t = np.asarray(t, dtype=float)
    qd = np.asarray(qd, dtype=float)
    if qd.ndim == 1:
        qd = qd[:, None]
    if t.size < 2:
        return Discontinuities(0, np.zeros(0), np.zeros(0), np.zeros(0, int), 0.0, -1,
                               np.zeros(0), np.zeros(0))
    dt = np.diff(t)
    jump = np.abs(np.diff(qd, axis=0))               # (K-1, n)
    jump = np.where(np.isfinite(jump), jump, 0.0)
    bound = np.broadcast_to(np.asarray(accel_bound, dtype=float), (qd.shape[1],))
    allowed = dt[:, None] * bound[None, :] * (1.0 + 1e-9)
    exceed = (jump > allowed).any(axis=1)
    per_pair = jump.max(axis=1)
    events_t, events_j, events_i = [], [], []
    k = 0
    m = exceed.size
    while k < m:
        if exceed[k]:
            start = k
            while k + 1 < m and exceed[k + 1]:
                k += 1
            block = jump[start:k + 1]
            r, c = np.unravel_index(int(np.argmax(block)), block.shape)
            events_t.append(t[start + 1])
            events_j.append(float(block[r, c]))
            events_i.append(int(c))
        k += 1
    r, c = np.unravel_index(int(np.argmax(jump)), jump.shape)
    return Discontinuities(len(events_t), np.array(events_t), np.array(events_j), np.array(events_i, dtype=int),
                           float(jump[r, c]), int(c), per_pair, allowed.min(axis=1))


def time_ratio_on_path(err: np.ndarray, tolerance: float = DEFAULT_TOLERANCE) -> float:
    """Fraction of the samples with error <= tolerance (NaN samples count as off the path)."""
    err = np.asarray(err, dtype=float)
    if not err.size:
        return math.nan
    return float(np.mean(np.where(np.isfinite(err), err <= tolerance, False)))


# ----------------------------------------------------------------- the metrics

def compute_metrics(data: RunData, *, tolerance: float = DEFAULT_TOLERANCE,
                    accel_bound: float = DEFAULT_ACCEL_BOUND, jump_window: float = DEFAULT_JUMP_WINDOW) -> Metrics:
    """Every metric of :data:`METRICS` for one run; what cannot be computed is None and
    listed in ``skipped`` with the reason."""
    from ..redundancy import ResolverStatus

    v: dict[str, Any] = {k: None for k in METRIC_KEYS}
    skipped: list[str] = []
    series: dict[str, Any] = {}
    n = data.n
    v["n_joints"] = n or None
    v["time_ratio_tolerance_m"] = tolerance
    v["velocity_discontinuity_accel_bound_rad_s2"] = accel_bound
    v["positioning_error_window_s"] = jump_window

    # --- time base
    dt = None
    if data.has_control:
        t = data.t
        v["control_steps"] = int(t.size)
        v["duration_s"] = float(t[-1] - t[0]) if t.size > 1 else 0.0
        if t.size > 1:
            dt = float(np.median(np.diff(t)))
            v["control_period_s"] = dt
    else:
        skipped.append("control-step series (joint error, torques): no /controller_state or /joint_states")

    # --- Cartesian tracking
    err = None
    if data.has_cartesian:
        err = np.hypot(*(data.x - data.x_des).T)
        fin = err[np.isfinite(err)]
        v["tracking_samples"] = int(err.size)
        if fin.size:
            v["tracking_error_rms_m"] = float(np.sqrt(np.mean(fin ** 2)))
            v["tracking_error_max_m"] = float(fin.max())
        v["time_ratio_on_path"] = time_ratio_on_path(err, tolerance)
        series["tracking_error"] = (data.t_x, err)
        if not data.has_control:
            v["duration_s"] = float(data.t_x[-1] - data.t_x[0])
    else:
        skipped.append("Cartesian tracking error, time ratio on the path: no matched /ee_pose and /cp_target")

    # --- joint tracking
    if data.q_des is not None and data.q is not None:
        e = data.q_des - data.q
        fin = np.where(np.isfinite(e), e, np.nan)
        v["joint_error_rms_per_joint_rad"] = np.sqrt(np.nanmean(fin ** 2, axis=0))
        v["joint_error_max_per_joint_rad"] = np.nanmax(np.abs(fin), axis=0)
        v["joint_error_rms_rad"] = float(np.sqrt(np.nanmean(fin ** 2)))
        v["joint_error_max_rad"] = float(np.nanmax(np.abs(fin)))
        series["joint_error"] = (data.t, e)
    else:
        skipped.append("joint tracking error: no joint reference (/controller_state)")

    # --- dexterity
    if data.has_resolver:
        for key, arr in (("w", data.w), ("w_p", data.w_p), ("transmission_index", data.tau_index),
                         ("objective", data.objective_value)):
            s = _stats(arr)
            if s is None:
                skipped.append(f"{key}: not defined for this mechanism/objective (NaN throughout)")
                continue
            v[f"{key}_min"], v[f"{key}_mean"], v[f"{key}_max"] = s
        v["objective"] = data.objective_name or None
        cn = data.condition_number
        if cn is not None and cn.size:
            cn = np.asarray(cn, dtype=float)
            c = cn[~np.isnan(cn)]
            if c.size:
                v["condition_number_max"] = float(c.max())
                with np.errstate(divide="ignore"):
                    v["inverse_condition_min"] = float(np.min(np.where(np.isinf(c), 0.0, 1.0 / c)))
        st = data.solve_time
        if st is not None:
            st = st[np.isfinite(st)]
            if st.size:
                v["solve_time_median_s"] = float(np.median(st))
                v["solve_time_p99_s"] = float(np.percentile(st, 99))
                v["solve_time_max_s"] = float(st.max())
        if data.iterations is not None and data.iterations.size:
            v["resolver_iterations_mean"] = float(np.mean(data.iterations))
        if data.status is not None:
            counts = {}
            for code in np.unique(data.status):
                try:
                    name = ResolverStatus(int(code)).name
                except ValueError:
                    name = str(int(code))
                counts[name] = int((data.status == code).sum())
            v["resolver_status_counts"] = counts
    else:
        skipped.append("w, w_p, tau, Phi, condition number, solve time: no resolver data "
                       "(/resolver_state; none in joint-space runs)")

    # --- velocity discontinuities and the error after them
    if data.has_setpoints:
        d = velocity_discontinuities(data.t_sp, data.qd_sp, accel_bound)
        v["velocity_discontinuity_count"] = d.count
        v["velocity_discontinuity_max_jump_rad_s"] = d.max_jump
        v["velocity_discontinuity_joint"] = d.max_joint
        v["velocity_discontinuity_times_s"] = d.times
        series["discontinuities"] = d
        if d.count == 0:
            skipped.append("positioning error after a discontinuity: no discontinuity")
        elif err is not None:
            worst = []
            ends = list(d.times[1:]) + [math.inf]
            for tj, tn in zip(d.times, ends):
                sel = (data.t_x >= tj - 1e-12) & (data.t_x < min(tj + jump_window, tn) - 1e-12)
                e = err[sel]
                e = e[np.isfinite(e)]
                if e.size:
                    worst.append(float(e.max()))
            if worst:
                v["positioning_error_after_discontinuity_max_m"] = max(worst)
        else:
            skipped.append("positioning error after a discontinuity: no Cartesian tracking error")
    else:
        skipped.append("velocity discontinuities: no joint setpoint stream (/joint_setpoint)")

    # --- torques
    if data.tau is not None and data.tau.size:
        tau = np.where(np.isfinite(data.tau), data.tau, np.nan)
        v["torque_peak_Nm"] = np.nanmax(np.abs(tau), axis=0)
        v["torque_rms_Nm"] = np.sqrt(np.nanmean(tau ** 2, axis=0))
        sat = data.saturated
        if sat is None and data.tau_max is not None and np.isfinite(data.tau_max).any():
            sat = np.abs(tau) >= data.tau_max * (1.0 - 1e-12)
        if sat is not None:
            count = sat.sum(axis=0)
            period = dt if dt is not None else 0.0
            v["time_at_torque_limit_s"] = count * period
            v["time_at_torque_limit_ratio"] = count / max(sat.shape[0], 1)
        else:
            skipped.append("time at the torque limit: neither saturation flags nor torque limits known")
    else:
        skipped.append("torques: no torque data")

    # --- simulator
    v["sim_mode"] = data.sim_mode or None
    v["sim_status"] = data.sim_status or None
    sv = data.sim_values
    if "commands_in_time" in sv or "missed_periods" in sv:
        cit = _int(sv.get("commands_in_time", 0))
        mp = _int(sv.get("missed_periods", 0))
        v["commands_in_time"], v["missed_periods"] = cit, mp
        v["missed_period_ratio"] = mp / (cit + mp) if (cit + mp) else None
    elif data.sim_mode == "realtime":
        skipped.append("missed control periods: real-time run without commands_in_time/missed_periods "
                       "in the simulator's final /diagnostics")

    # --- recorder
    losses = data.recorder_losses
    if losses is None:
        v["recorder_lost_messages"] = None
        if data.kind == "bag":
            skipped.append("recorder losses: the bag's metadata.yaml does not say (recorded before they were counted)")
    else:
        v["recorder_lost_messages"] = {t: int(e["lost"]) for t, e in sorted(losses.items()) if e.get("lost")}

    problems = list(data.problems)
    return Metrics(source=data.source, kind=data.kind, name=data.name, values=v, skipped=skipped,
                   problems=problems, notes=list(data.notes), complete=not problems, series=series)


def _int(s) -> int | None:
    try:
        return int(float(s))
    except (TypeError, ValueError):
        return None
