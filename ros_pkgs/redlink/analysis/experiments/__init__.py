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

One file per study (``max_manipulability``, ``cp_control``, ``tip_mass``,
``closed_loop_dexterity``, ``actuator_failure``), what they share in ``_common``, the
tables of docs/experiments.md in ``doc_tables``; every name stays importable from here.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from ._common import (ARMS, CP_METHODS, HELD_STATUSES, ROS_COMPARE, TRAJECTORIES, ExperimentResult,
                      ros_vs_runner_rows)
from .actuator_failure import FAILURE_STACK_CASE, actuator_failure, failure_scenario
from .closed_loop_dexterity import closed_loop_dexterity
from .cp_control import cp_control, cp_control_case, posture_profile, resolve_path, track_setpoints
from .doc_tables import (DOC_TABLE_MARKER, DOC_TABLES, DocTable, compare_doc_table, doc_table_in,
                         doc_table_markdown, doc_table_rows, replace_doc_table, result_from_files)
from .max_manipulability import max_manipulability, max_wp_along_line, w_p_3r_closed_form
from .tip_mass import step_size_study, tip_mass, tip_mass_sweep

__all__ = ["EXPERIMENTS", "ExperimentResult", "run_experiment", "max_wp_along_line", "w_p_3r_closed_form",
           "cp_control_case", "tip_mass_sweep", "step_size_study", "ARMS", "TRAJECTORIES", "CP_METHODS",
           "DOC_TABLES", "DocTable", "compare_doc_table", "doc_table_in", "doc_table_markdown", "replace_doc_table",
           "result_from_files", "ros_vs_runner_rows", "resolve_path", "track_setpoints"]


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
    from ...validation import UnknownNameError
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


