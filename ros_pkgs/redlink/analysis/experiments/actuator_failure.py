"""``actuator-failure`` (lecture §1.1 (3)): :mod:`redlink.analysis.failure_experiment` as an
experiment, and one scheduled failure through the stack."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..loaders import load_bag
from ._common import ExperimentResult, _progress, ros_vs_runner_rows


#: The case run through the live stack by ``actuator-failure`` (without ``--no-ros``).
FAILURE_STACK_CASE = ("4R", 2, "locked")


def failure_scenario(arm: str, joint: int, mode: str, *, duration: float = 4.0, gain: float = 5.0,
                     omega_n: float = 30.0, objective: str = "manipulability", damping: float = 0.0) -> dict:
    """The scenario of one actuator-failure case (joint failing at duration / 2), for the
    runner and the stack: the loop of :func:`~redlink.analysis.failure_experiment.simulate_with_failures`."""
    from ...config import load_scenario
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
    from ..failure_experiment import FailureEvent, actuator_failure_experiment, simulate_with_failures
    from ...mechanisms import make_mechanism
    from ...trajectory import trajectory_from_config
    from ..plots import pyplot, save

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
    from ...runner import run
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


