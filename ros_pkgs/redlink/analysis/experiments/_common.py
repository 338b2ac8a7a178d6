"""What every study shares: the result type, the arms and trajectories, the comparison of
a run through the ROS stack with the runner."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..loaders import from_run_result, load_bag
from ..metrics import compute_metrics
from ..report import format_rows, format_value, rows_to_csv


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
    from ...trajectory import CartesianSample
    z = np.zeros(2)
    return CartesianSample(t=t, x=np.array([x, y], dtype=float), xd=z, xdd=z, index=index)


#: Metrics compared between the ROS stack and the runner, with the tolerance each must meet.
ROS_COMPARE = (("tracking_error_rms_m", 1e-6, 1e-3), ("tracking_error_max_m", 1e-6, 1e-3),
               ("joint_error_max_rad", 1e-6, 1e-3), ("torque_peak_Nm", 1e-6, 1e-3),
               ("torque_rms_Nm", 1e-6, 1e-3), ("w_p_min", 1e-9, 1e-3), ("velocity_discontinuity_count", 0, 0))


def ros_vs_runner_rows(cfg: dict, bag: Path) -> list[dict]:
    """The same scenario through the ROS stack (its bag) and the runner, metric by metric:
    absolute and relative difference and whether it is within tolerance
    (|a − b| <= atol + rtol·|b|, see :data:`ROS_COMPARE`)."""
    from ...runner import run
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


