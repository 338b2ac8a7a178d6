"""Metrics with known answers, on bags written by rosbags (its own serializer, no rclpy)
and on the same data given directly: both must give the same numbers.

Synthetic runs: a 2R arm (the lecture's, L = 0.25 m) at 1 kHz whose joint setpoints,
measured state, end-effector positions and torques are chosen so that every metric has
a closed-form value.
"""

from __future__ import annotations

import json
import math
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from redlink.analysis.loaders import LoadError, RunData, from_run_result, load_bag, write_run_bag
from redlink.analysis.metrics import (METRIC_KEYS, SCHEMA_VERSION, compute_metrics, time_ratio_on_path,
                                      velocity_discontinuities)

DT = 0.001
N = 1000

#: The documented schema (docs/experiments.md). Changing a key is a breaking change:
#: update the docs and SCHEMA_VERSION together with this list.
FROZEN_KEYS = [
    "duration_s", "control_steps", "control_period_s", "n_joints", "tracking_samples",
    "tracking_error_rms_m", "tracking_error_max_m", "time_ratio_on_path", "time_ratio_tolerance_m",
    "joint_error_rms_rad", "joint_error_max_rad", "joint_error_rms_per_joint_rad",
    "joint_error_max_per_joint_rad", "w_min", "w_mean", "w_max", "w_p_min", "w_p_mean", "w_p_max",
    "transmission_index_min", "transmission_index_mean", "transmission_index_max", "objective",
    "objective_min", "objective_mean", "objective_max", "condition_number_max", "inverse_condition_min",
    "velocity_discontinuity_count", "velocity_discontinuity_max_jump_rad_s", "velocity_discontinuity_joint",
    "velocity_discontinuity_times_s", "velocity_discontinuity_accel_bound_rad_s2",
    "positioning_error_after_discontinuity_max_m", "positioning_error_window_s", "torque_peak_Nm",
    "torque_rms_Nm", "time_at_torque_limit_s", "time_at_torque_limit_ratio", "solve_time_median_s",
    "solve_time_p99_s", "solve_time_max_s", "resolver_iterations_mean", "resolver_status_counts",
    "sim_mode", "sim_status", "commands_in_time", "missed_periods", "missed_period_ratio",
    "recorder_lost_messages",
]


def synthetic_run(*, offset=0.002, off_fraction=0.25, jumps=(0.3, 0.6), jump=1.0, amp=(2.0, 1.0),
                  saturated_steps=(50, 0), sim_values=None, cfg=True) -> RunData:
    """A 2R run with known answers.

    * joint 0's setpoint velocity steps by ``jump`` rad/s at each time in ``jumps``
      (between the steps it is constant): exactly len(jumps) discontinuities;
    * the measured state lags the setpoint by 0.01 rad on joint 1 only;
    * the end effector is ``offset`` m off the target during the first ``off_fraction``
      of the samples and 0.5 mm off afterwards;
    * τ_i = amp_i sin(2π t / 0.1 s) (10 full periods: RMS = amp/√2), joint i saturated
      during ``saturated_steps[i]`` steps;
    * resolver: w = 0.05 + 0.01 t, cond = 2 + t, solve time i·1e-6 s.
    """
    from redlink.config import load_scenario
    from redlink import scenario as sc

    t = np.arange(N) * DT
    qd = np.zeros((N, 2))
    for tj in jumps:
        qd[t >= tj - 1e-12, 0] += jump
    q = np.cumsum(qd, axis=0) * DT + 0.3
    data = RunData(source="synthetic", kind="runner", name="synthetic", n=2)
    data.t = t
    data.q_des, data.qd_des, data.qdd_des = q, qd, np.zeros((N, 2))
    data.q = q - np.array([0.0, 0.01])
    data.qd = qd.copy()
    data.tau = np.column_stack([a * np.sin(2 * np.pi * t / 0.1) for a in amp])
    sat = np.zeros((N, 2), dtype=bool)
    for i, k in enumerate(saturated_steps):
        sat[:k, i] = True
    data.saturated = sat
    data.t_sp, data.q_sp, data.qd_sp = t, q, qd
    x_des = np.column_stack([0.2 + 0.0 * t, -0.2 + 0.4 * t])
    k_off = int(round(off_fraction * N))
    e = np.where(np.arange(N) < k_off, offset, 0.0005)
    data.t_x, data.x_des, data.x = t, x_des, x_des + np.column_stack([e, np.zeros(N)])
    data.t_res = t
    data.w = 0.05 + 0.01 * t
    data.w_p = np.full(N, np.nan)
    data.tau_index = np.full(N, np.nan)
    data.objective_value = data.w.copy()
    data.objective_name = "manipulability"
    data.condition_number = 2.0 + t
    data.solve_time = np.arange(N) * 1e-6
    data.iterations = np.full(N, 7.0)
    data.status = np.zeros(N, dtype=int)
    data.sim_values = dict(sim_values or {})
    data.sim_status = "finished"
    if cfg:
        data.cfg = load_scenario("lecture_4r_B", {"mechanism.preset": "2R", "scenario.name": "synthetic",
                                                  "resolver.objective": "manipulability"})
        data.mechanism = sc.build_mechanism(data.cfg)
    return data


@pytest.fixture(scope="module")
def bagdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bags")


@pytest.fixture(scope="module")
def synthetic_bag(bagdir) -> Path:
    return write_run_bag(synthetic_run(), bagdir / "synthetic")


def _values(source) -> dict:
    data = load_bag(source) if isinstance(source, Path) else source
    return compute_metrics(data).to_json()["metrics"]


# ----------------------------------------------------------------- known answers

def test_two_velocity_jumps_count_two(synthetic_bag):
    for v in (_values(synthetic_run()), _values(synthetic_bag)):
        assert v["velocity_discontinuity_count"] == 2
        assert v["velocity_discontinuity_times_s"] == pytest.approx([0.3, 0.6], abs=1e-9)
        assert v["velocity_discontinuity_max_jump_rad_s"] == pytest.approx(1.0)
        assert v["velocity_discontinuity_joint"] == 0


def test_discontinuity_definition_threshold_and_spikes():
    t = np.arange(11) * 0.01
    # 0.5 rad/s per sample = 50 rad/s²: a discontinuity for a_max = 10, not for a_max = 100
    ramp = np.column_stack([np.arange(11) * 0.5])
    assert velocity_discontinuities(t, ramp, 10.0).count == 10 - 9   # one run of consecutive jumps
    assert velocity_discontinuities(t, ramp, 100.0).count == 0
    # a one-sample spike (up and straight back down) is one discontinuity, two spikes two
    spike = np.zeros((11, 1))
    spike[3] = spike[7] = 5.0
    d = velocity_discontinuities(t, spike, 10.0)
    assert d.count == 2 and d.times.tolist() == pytest.approx([0.03, 0.07])
    # per-joint bounds
    two = np.zeros((11, 2))
    two[5:, 1] = 0.2                      # 20 rad/s² on joint 1
    assert velocity_discontinuities(t, two, [100.0, 10.0]).count == 1
    assert velocity_discontinuities(t, two, [10.0, 100.0]).count == 0


def test_constant_offset_gives_rms_equal_offset(bagdir):
    data = synthetic_run(offset=0.003, off_fraction=1.0)
    for v in (_values(data), _values(write_run_bag(data, bagdir / "offset"))):
        assert v["tracking_error_rms_m"] == pytest.approx(0.003, rel=1e-9)
        assert v["tracking_error_max_m"] == pytest.approx(0.003, rel=1e-9)
        assert v["time_ratio_on_path"] == 0.0


def test_time_ratio_known_fraction(synthetic_bag):
    # 25 % of the samples 2 mm off, the rest 0.5 mm: 75 % within 1 mm
    for v in (_values(synthetic_run()), _values(synthetic_bag)):
        assert v["time_ratio_on_path"] == pytest.approx(0.75)
        assert v["time_ratio_tolerance_m"] == 1e-3
    assert time_ratio_on_path(np.array([0.0, 2e-3, np.nan, 1e-3]), 1e-3) == 0.5
    m = compute_metrics(synthetic_run(), tolerance=3e-3).values
    assert m["time_ratio_on_path"] == 1.0


def test_joint_error_torques_resolver_known_values(synthetic_bag):
    for v in (_values(synthetic_run()), _values(synthetic_bag)):
        assert v["joint_error_max_per_joint_rad"] == pytest.approx([0.0, 0.01], abs=1e-12)
        assert v["joint_error_rms_rad"] == pytest.approx(0.01 / math.sqrt(2), rel=1e-9)
        assert v["torque_peak_Nm"] == pytest.approx([2.0, 1.0], rel=1e-6)
        assert v["torque_rms_Nm"] == pytest.approx([2.0 / math.sqrt(2), 1.0 / math.sqrt(2)], rel=1e-6)
        assert v["time_at_torque_limit_s"] == pytest.approx([0.05, 0.0])
        assert v["time_at_torque_limit_ratio"] == pytest.approx([0.05, 0.0])
        assert v["w_min"] == pytest.approx(0.05) and v["w_max"] == pytest.approx(0.05 + 0.01 * 0.999)
        assert v["w_p_min"] is None                     # undefined: NaN throughout -> null
        assert v["condition_number_max"] == pytest.approx(2.999)
        assert v["inverse_condition_min"] == pytest.approx(1 / 2.999)
        assert v["solve_time_max_s"] == pytest.approx(999e-6)
        assert v["solve_time_median_s"] == pytest.approx(499.5e-6)
        assert v["resolver_status_counts"] == {"OK": N}
        assert v["duration_s"] == pytest.approx(0.999)
        assert v["control_period_s"] == pytest.approx(DT)


def test_positioning_error_after_discontinuity():
    data = synthetic_run(offset=0.002, off_fraction=0.25, jumps=(0.2, 0.6))
    v = compute_metrics(data, jump_window=0.1).values
    # after 0.2 s the error is 2 mm until 0.25 s; after 0.6 s it is 0.5 mm
    assert v["positioning_error_after_discontinuity_max_m"] == pytest.approx(0.002)
    v = compute_metrics(synthetic_run(offset=0.002, off_fraction=0.25, jumps=(0.6,))).values
    assert v["positioning_error_after_discontinuity_max_m"] == pytest.approx(0.0005)
    m = compute_metrics(synthetic_run(jumps=()))
    assert m.values["velocity_discontinuity_count"] == 0
    assert m.values["positioning_error_after_discontinuity_max_m"] is None
    assert any("no discontinuity" in s for s in m.skipped)


def test_missed_periods_from_diagnostics(bagdir):
    data = synthetic_run(sim_values={"commands_in_time": 990, "missed_periods": 10})
    bag = write_run_bag(data, bagdir / "realtime")
    for v in (_values(data), _values(bag)):
        assert v["commands_in_time"] == 990 and v["missed_periods"] == 10
        assert v["missed_period_ratio"] == pytest.approx(0.01)


# ----------------------------------------------------------------- schema

def test_json_schema_is_stable(synthetic_bag):
    assert list(METRIC_KEYS) == FROZEN_KEYS
    for source in (synthetic_run(), synthetic_bag):
        doc = compute_metrics(load_bag(source) if isinstance(source, Path) else source).to_json()
        assert doc["schema"] == SCHEMA_VERSION
        assert list(doc["metrics"]) == FROZEN_KEYS
        assert set(doc) == {"schema", "source", "kind", "name", "complete", "metrics", "units", "skipped",
                            "problems", "notes"}
        json.loads(json.dumps(doc, allow_nan=False))      # valid JSON: no NaN or inf


def test_runner_result_and_its_bag_give_the_same_numbers(bagdir):
    from redlink.config import load_scenario
    from redlink.runner import run

    result = run(load_scenario("lecture_4r_B_posture", {"trajectory.duration": 0.3, "trajectory.hold": 0.0}))
    data = from_run_result(result)
    a = compute_metrics(data).to_json()["metrics"]
    b = compute_metrics(load_bag(write_run_bag(data, bagdir / "runner"))).to_json()["metrics"]
    for k in FROZEN_KEYS:
        if k == "sim_mode":          # "runner" vs the scenario's "lockstep"
            continue
        assert a[k] == b[k], k
    assert a["control_steps"] == 300 and a["tracking_samples"] == 300


# ----------------------------------------------------------------- bad input

def _truncate(bag: Path, dest: Path, fraction: float) -> Path:
    shutil.copytree(bag, dest)
    (dest / "metadata.yaml").unlink()
    mcap = next(dest.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * fraction)])
    return dest


def test_truncated_bag_is_analysed_up_to_the_cut(bagdir):
    from redlink.analysis.bag import BagTruncatedWarning
    from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: F401  (rosbags present)

    full = synthetic_run()
    # small chunks so that a cut leaves complete chunks behind (the recorder flushes every second)
    bag = write_run_bag(full, bagdir / "to_cut")
    cut = _truncate(bag, bagdir / "cut", 0.6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagTruncatedWarning)
        data = load_bag(cut)
    assert data.truncated and any("truncated" in p for p in data.problems)
    m = compute_metrics(data)
    assert not m.complete
    k = m.values["control_steps"]
    assert 0 < k < N
    # the numbers are those of the run up to the cut
    assert m.values["torque_peak_Nm"][0] == pytest.approx(np.abs(full.tau[:k, 0]).max())
    assert data.t[-1] == pytest.approx(full.t[k - 1])


def test_missing_topic_is_reported_and_the_rest_analysed(bagdir):
    bag = write_run_bag(synthetic_run(), bagdir / "no_resolver",
                        topics=["/controller_state", "/joint_setpoint", "/cp_target", "/ee_pose", "/diagnostics"])
    data = load_bag(bag)
    assert "/resolver_state" in data.missing
    assert any("/resolver_state" in p and str(bag) in p for p in data.problems)
    m = compute_metrics(data)
    assert m.values["w_min"] is None and any(s.startswith("w, w_p") for s in m.skipped)
    assert m.values["velocity_discontinuity_count"] == 2      # the rest is still analysed
    assert m.values["tracking_error_max_m"] == pytest.approx(0.002)


def test_unusable_inputs_raise_a_clear_message(tmp_path, synthetic_bag):
    with pytest.raises(LoadError, match="no such file"):
        load_bag(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LoadError, match="empty"):
        load_bag(tmp_path / "empty")
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "garbage_0.mcap").write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(LoadError, match="garbage"):
        load_bag(garbage)
    # a complete file whose records are overwritten in the middle
    bad = tmp_path / "corrupt"
    shutil.copytree(synthetic_bag, bad)
    mcap = next(bad.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[200:len(data) // 2] = b"\xff" * (len(data) // 2 - 200)
    mcap.write_bytes(bytes(data))
    with pytest.raises(LoadError, match=str(bad)):
        load_bag(bad)
    # a bag of unrelated topics only
    only_clock = write_run_bag(synthetic_run(), tmp_path / "clock_only", topics=["/clock"])
    with pytest.raises(LoadError, match="none of the topics"):
        load_bag(only_clock)


# ----------------------------------------------------------------- figures

def test_figures_are_non_empty_pngs(tmp_path, synthetic_bag):
    from redlink.analysis.plots import run_figures
    from redlink.analysis.report import write_html

    data = load_bag(synthetic_bag)
    m = compute_metrics(data)
    figs = run_figures(data, m, tmp_path / "figs")
    names = {f.name for f in figs}
    assert names == {"joint_angles.png", "joint_velocities.png", "torques.png", "manipulability.png",
                     "tracking_error.png", "stick_figures.png"}
    for f in figs:
        blob = f.read_bytes()
        assert blob[:8] == b"\x89PNG\r\n\x1a\n" and len(blob) > 5000, f
    page = write_html(m, figs, tmp_path / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(figs)
    assert "velocity_discontinuity_count" in page
