"""Headline numbers of a recorded run, read back from its bag (no ROS needed)."""

from __future__ import annotations

import math
import pathlib

import numpy as np

from .bag import read_bag


def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def bag_run_summary(path: str | pathlib.Path) -> dict:
    """Counts per topic, Cartesian tracking error (``/ee_pose`` against ``/cp_target`` at
    equal stamps), joint tracking error and peak torques (``/controller_state``), the
    simulator's final status (``/diagnostics``)."""
    data = read_bag(path, recover=True)
    out: dict = {"bag": str(path), "counts": {t: len(v) for t, v in data.items()}}
    targets = {_stamp(m): (m.x, m.y) for _, m in data.get("/cp_target", [])}
    poses = {_stamp(m): (m.pose.position.x, m.pose.position.y) for _, m in data.get("/ee_pose", [])}
    common = sorted(set(targets) & set(poses))
    if common:
        err = np.array([math.hypot(poses[s][0] - targets[s][0], poses[s][1] - targets[s][1]) for s in common])
        out["tracking_error_rms_m"] = float(np.sqrt(np.mean(err ** 2)))
        out["tracking_error_max_m"] = float(err.max())
    ctl = [m for _, m in data.get("/controller_state", [])]
    if ctl:
        err = np.array([np.asarray(m.error, dtype=float) for m in ctl])
        tau = np.array([np.asarray(m.output, dtype=float) for m in ctl])
        out["joint_error_max_rad"] = float(np.abs(err).max())
        out["torque_peak_Nm"] = [float(v) for v in np.abs(tau).max(axis=0)]
        out["non_finite_values"] = int((~np.isfinite(err)).sum() + (~np.isfinite(tau)).sum())
    final = None
    for _, m in data.get("/diagnostics", []):
        for st in m.status:
            if st.name == "redlink/manipulator_sim":
                final = st
    if final is not None:
        out["sim_status"] = final.message
        out["sim_values"] = {kv.key: kv.value for kv in final.values}
    return out
