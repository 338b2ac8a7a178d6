"""The seed documents' experiments against closed forms and the properties they must show
(small subsets, so the whole file stays fast; the full runs are in docs/experiments.md)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from redlink.analysis import experiments as ex


# ------------------------------------------------------------ max-manipulability

def test_2r_has_zero_posture_manipulability_everywhere():
    xs = np.linspace(0.0, 0.5, 11)
    wp, _ = ex.max_wp_along_line("2R", xs)
    assert np.all(wp[np.isfinite(wp)] == 0.0) and np.isfinite(wp).sum() >= 10


def test_3r_maximum_is_l0_l1_and_matches_the_closed_form():
    xs = np.linspace(0.02, 0.48, 24)
    wp, qs = ex.max_wp_along_line("3R", xs)
    L0, L1, L2 = 0.25, 0.125, 0.125
    closed = np.array([ex.w_p_3r_closed_form(x, 0.0, (L0, L1, L2)) for x in xs])
    assert np.allclose(wp, closed, atol=1e-9)
    assert np.nanmax(wp) == pytest.approx(L0 * L1, rel=1e-9)
    # where θ1 = ±π/2 is reachable the maximum is exactly L0 L1 (lecture §4.2), and θ1 = ±π/2 there
    inside = (xs > math.hypot(L0, L1) - L2 + 1e-3) & (xs < math.hypot(L0, L1) + L2 - 1e-3)
    assert inside.sum() >= 5
    assert np.allclose(wp[inside], L0 * L1, rtol=1e-9)
    assert all(abs(abs(qs[i][1]) - math.pi / 2) < 1e-4 for i in np.flatnonzero(inside))


def test_global_optimum_beats_random_configurations():
    """4R: the global search is at least as good as 3000 random redundant parameters."""
    from redlink.mechanisms import make_mechanism
    from redlink.objectives import make_objective

    mech = make_mechanism("4R")
    obj = make_objective("posture_manipulability")
    rng = np.random.default_rng(1)
    xs = [0.1, 0.3, 0.45]
    wp, _ = ex.max_wp_along_line("4R", xs)
    for x, best in zip(xs, wp):
        vals = []
        for p in rng.uniform(-math.pi, math.pi, size=(3000, 2)):
            for elbow in (1, -1):
                r = mech.ik_from_redundant(x, 0.0, p, elbow=elbow)
                if r.ok:
                    vals.append(obj.value(mech, r.q))
        assert best >= max(vals) - 1e-9


def test_more_joints_more_dexterity():
    xs = [0.15, 0.25, 0.35]
    curves = [ex.max_wp_along_line(a, xs)[0] for a in ("3R", "4R", "5R")]
    assert np.all(curves[0] < curves[1]) and np.all(curves[1] < curves[2])


# ------------------------------------------------------------ cp-control

@pytest.mark.parametrize("arm,traj", [("3R", "A"), ("4R", "B"), ("5R", "D")])
def test_continuous_variants_have_no_velocity_discontinuity(arm, traj):
    for method in ("posture_linear", "gradient_projection"):
        row, data = ex.cp_control_case(arm, traj, method, samples=81)
        assert row["discontinuities"] == 0, (arm, traj, method, row)
        assert row["held_steps"] == 0
        assert row["time_ratio_on_path"] > 0.99
        assert row["positioning_error_max_m"] < 1e-3


def test_per_point_optimum_jumps_and_loses_the_path():
    row, data = ex.cp_control_case("4R", "B", "optimum_global", samples=81)
    assert row["discontinuities"] >= 1 and row["max_jump_rad_s"] > 10.0
    assert row["time_ratio_on_path"] < 0.95
    assert row["error_after_jump_max_m"] is not None and row["error_after_jump_max_m"] > 1e-3
    # ... but it is the most dexterous along the path (its w_p is the pointwise maximum)
    other, _ = ex.cp_control_case("4R", "B", "posture_linear", samples=81, dynamic=False)
    assert row["w_p_mean"] >= other["w_p_mean"] - 1e-9


def test_cp_control_experiment_writes_its_table(tmp_path):
    res = ex.run_experiment("cp-control", tmp_path / "cp", progress=False, arms=("2R", "3R"), trajectories=("E",),
                            samples=41)
    table = json.loads((tmp_path / "cp" / "table.json").read_text())
    assert {"2R", "3R", "summary", "_meta"} <= set(table)
    assert set(table["3R"]["E"]) == set(ex.CP_METHODS)
    csv_text = (tmp_path / "cp" / "table.csv").read_text()
    assert csv_text.splitlines()[0].startswith("arm,trajectory,method,w_p_min")
    assert len(csv_text.splitlines()) == 1 + 2 * 3
    assert all(f.exists() and f.stat().st_size > 5000 for f in res.figures)
    assert table["2R"]["E"]["optimum_global"]["w_p_max"] == 0.0


# ------------------------------------------------------------ tip-mass

def test_torques_grow_with_tip_mass():
    rows, _ = ex.tip_mass_sweep((0.0, 0.5, 1.0, 2.0), overrides={"trajectory.duration": 0.5, "trajectory.hold": 0.0})
    for key in ("T1_peak_Nm", "T2_peak_Nm", "T1_rms_Nm", "T2_rms_Nm"):
        vals = [r[key] for r in rows]
        assert all(b > a for a, b in zip(vals, vals[1:])), (key, vals)


def test_larger_step_is_less_accurate_not_more():
    rows, info = ex.step_size_study(steps=(0.05, 0.01, 0.002), duration=1.0)
    err = [r["rk4_max_error_rad"] for r in rows]
    assert err[0] > err[1] > err[2]
    # RK4 is fourth order: a 5x smaller step gives ~5^4 = 625x less error
    assert 100 < err[1] / err[2] < 5000
    assert rows[0]["euler_max_error_rad"] > rows[2]["euler_max_error_rad"]
    assert rows[0]["runner_max_error_rad"] > rows[2]["runner_max_error_rad"]


def test_experiment_cli_json_on_stdout(tmp_path):
    out = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "experiment", "tip-mass", "--no-ros", "--json",
                          "--quiet", "--out", str(tmp_path / "tm")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    table = json.loads(out.stdout)
    assert set(table["mu_sweep"]) == {"mu=0", "mu=0.25", "mu=0.5", "mu=1", "mu=2"}
    assert table["torques_grow_with_mu"] is True and table["error_grows_with_step"] is True
    assert (tmp_path / "tm" / "table.csv").exists() and (tmp_path / "tm" / "tip_mass_torques.png").exists()


# ------------------------------------------------------------ closed-loop dexterity

def test_maximizing_w_heads_for_the_singularity_tau2w_keeps_away(tmp_path):
    res = ex.closed_loop_dexterity(tmp_path, samples=9, progress=False)
    w_only, tau2w = res.table["closed_6dof/w"], res.table["closed_6dof/tau2w"]
    assert w_only["tau_min"] < 1e-3          # at the singular configuration (w diverges)
    assert tau2w["tau_min"] > 0.5
    assert tau2w["w_max"] < w_only["w_max"]


# ------------------------------------------------------------ actuator failure

def test_actuator_failure_experiment_writes_its_table(tmp_path):
    """A small version (3R, 0.5 s): keys named after the arm, one row per case, the CSV and
    the error figure; with the distal joint locked the remaining two joints keep the path
    within 1 cm (measured 5.6 mm on this path, 8 times as fast as the lecture's), never held."""
    res = ex.run_experiment("actuator-failure", tmp_path / "af", progress=False, arms=("3R",), duration=0.5,
                            many_links=0)
    assert set(res.table) == {"parameters", "3R", "_meta"}
    assert len(res.table["3R"]["cases"]) == 3 * 3       # 3 joints x (locked, limp b = 0, limp b = 0.005)
    rows = [r for r in res.rows if r["arm"] == "3R"]
    assert rows[0]["case"] == "healthy" and len(rows) == 10
    locked2 = next(r for r in rows if r["case"] == "joint 2" and r["mode"] == "locked")
    assert locked2["after_max_m"] < 1e-2 and locked2["held_steps_after"] == 0
    assert (tmp_path / "af" / "table.csv").exists() and (tmp_path / "af" / "actuator_failure_error.png").exists()
    assert json.loads((tmp_path / "af" / "table.json").read_text())["3R"]["healthy"]["ok"] is True
