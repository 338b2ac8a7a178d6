"""The parameter schema, the shipped scenarios and the one-process runner."""

import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import (SCHEMA, load_scenario, parse_ros_parameters_yaml, shipped_scenarios,
                            to_ros_parameters_yaml, validate)
from redlink.runner import run, summary
from redlink.validation import ParameterError

SHORT = {"trajectory.duration": 0.3, "trajectory.hold": 0.05}


def test_every_shipped_scenario_loads_and_builds():
    names = shipped_scenarios()
    assert {"lecture_4r_B", "report_two_link"} <= set(names)
    for name in names:
        cfg = load_scenario(name)
        assert cfg["scenario.name"] == name
        mech = sc.build_mechanism(cfg)
        sc.build_trajectory(cfg)
        if not sc.is_joint_space(cfg):
            sc.build_resolver(cfg, mech)
        sc.build_controller(cfg, mech)


def test_schema_is_complete_and_every_default_is_valid():
    # every default as declared, but sim.clock_every's 0, which validate() resolves (10 in lockstep)
    assert validate({}) == dict({s.name: s.default for s in SCHEMA}, **{"sim.clock_every": 10})
    for spec in SCHEMA:
        assert spec.description and spec.kind in ("float", "int", "bool", "str", "float[]", "str[]")


def test_yaml_round_trip():
    cfg = load_scenario("lecture_4r_B")
    again = validate(parse_ros_parameters_yaml(to_ros_parameters_yaml(cfg)))
    assert again == cfg


@pytest.mark.parametrize("values, name", [
    ({"mechanism.preset": "7R"}, "mechanism.preset"),
    ({"controller.omega_n": -1.0}, "controller.omega_n"),
    ({"trajectory.name": "F"}, "trajectory.name"),
    ({"sim.dt": "fast"}, "sim.dt"),
    ({"sim.dt": float("nan")}, "sim.dt"),
    ({"resolver.method": "magic"}, "resolver.method"),
    ({"controler.omega_n": 3.0}, "parameter"),
    ({"sim.clock_every": -1}, "sim.clock_every"),
    ({"trajectory.lookahead": 5, "sim.clock_every": 10}, "trajectory.lookahead"),
])
def test_bad_values_name_the_parameter(values, name):
    with pytest.raises(ParameterError) as info:
        cfg = validate(values)
        sc.build_mechanism(cfg)
    assert name in str(info.value)


@pytest.mark.parametrize("values, every", [({}, 10), ({"sim.mode": "realtime"}, 1),
                                           ({"sim.mode": "realtime", "sim.clock_every": 5}, 5),
                                           ({"sim.clock_every": 3}, 3)])
def test_clock_every_zero_means_10_in_lockstep_and_1_in_real_time(values, every):
    assert validate(values)["sim.clock_every"] == every
    # what the launcher writes for the nodes keeps the resolved value
    assert validate(parse_ros_parameters_yaml(to_ros_parameters_yaml(validate(values))))["sim.clock_every"] == every


@pytest.mark.parametrize("values, name", [
    ({"mechanism.lengths": [0.2, -0.1, 0.1, 0.1]}, "mechanism.lengths[1]"),
    ({"mechanism.masses": [1.0, 1.0]}, "mechanism.masses"),
    ({"resolver.objective": "dexterity"}, "resolver.objective"),
    ({"controller.kp": [1.0, 2.0]}, "controller.kp"),
    ({"sim.q0": [0.0, 1.0]}, "sim.q0"),
])
def test_bad_values_found_when_building(values, name):
    cfg = validate({**SHORT, **values})
    with pytest.raises(ParameterError) as info:
        mech = sc.build_mechanism(cfg)
        traj = sc.build_trajectory(cfg)
        sc.build_resolver(cfg, mech)
        sc.build_controller(cfg, mech)
        sc.initial_state(cfg, mech, traj)
    assert name in str(info.value)


def test_integer_where_a_float_is_expected_is_accepted():
    assert validate({"controller.omega_n": 30})["controller.omega_n"] == 30.0


@pytest.mark.parametrize("sets, nearest", [({"resolver.gian": 3.0}, "resolver.gain"),
                                           ({"resolver.method": "gradient_projectoin"}, "gradient_projection"),
                                           ({"mechanism.preset": "uniform_"}, "uniform"),
                                           # a misspelt section: the nearest parameter of any, and
                                           # where sections share the last part, the section decides
                                           ({"controler.blend_time": 0.1}, "controller.blend_time"),
                                           ({"resolvr.damping": 0.1}, "resolver.damping"),
                                           ({"trajectori.duration": 1.0}, "trajectory.duration")])
def test_a_misspelt_name_is_refused_with_the_nearest_valid_one(sets, nearest):
    with pytest.raises(ParameterError) as info:
        sc.build_resolver(cfg := load_scenario("lecture_4r_B", sets), sc.build_mechanism(cfg))
    assert str(info.value).endswith(f"(did you mean {nearest}?)"), str(info.value)


def test_a_name_like_no_valid_one_gets_no_guess():
    with pytest.raises(ParameterError) as info:
        load_scenario("lecture_4r_B", {"resolver.qqqqq": 1.0})
    assert "did you mean" not in str(info.value) and "resolver.gain" in str(info.value)


def test_runner_tracks_the_lecture_path():
    cfg = load_scenario("lecture_4r_B_posture", SHORT | {"trajectory.duration": 1.0})
    result = run(cfg)
    assert result.ok and result.steps == 1050
    s = summary(result)
    assert s["tracking_error_max_m"] < 1e-3
    assert np.all(np.isfinite(result.q)) and np.all(np.isfinite(result.tau))
    # The setpoint reaches the target exactly; the arm follows it closely.
    mech = result.mechanism
    np.testing.assert_allclose([mech.forward_kinematics(q)[:2] for q in result.q_des], result.x_des, atol=1e-12)


def test_runner_report_arm_follows_the_demand_filter():
    cfg = load_scenario("report_two_link")
    result = run(cfg)
    assert result.ok
    # At the end the demand has settled at theta_d0 and the error has decayed.
    np.testing.assert_allclose(result.q[-1], cfg["trajectory.theta_final"], atol=1e-3)
    assert np.abs(result.joint_error()[-1]).max() < 1e-3


def test_runner_with_wrong_controller_model_tracks_worse():
    base = load_scenario("report_two_link")
    good = run(base)
    bad = run({**base, "controller.model_tip_mass": 0.0})
    assert np.abs(bad.joint_error()).max() > np.abs(good.joint_error()).max()


def test_runner_is_deterministic():
    cfg = load_scenario("lecture_4r_B", SHORT)
    a, b = run(cfg), run(cfg)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, b.tau)


# ------------------------------------------------- closed chains, failure schedules
@pytest.mark.parametrize("name", ["five_bar_path", "closed_6dof_path"])
def test_runner_simulates_the_closed_chain_scenarios(name):
    """The closed chains in their actuated coordinates: the pin follows the path (measured
    7e-8 m over the full 4 s), the loop closes to rounding, φ is NaN (no posture), τ stays
    above the scenario's threshold."""
    cfg = load_scenario(name, SHORT)
    result = run(cfg)
    assert result.ok and result.steps == 350
    assert summary(result)["tracking_error_max_m"] < 1e-4
    assert result.extras["loop_residual_max_m"] < 1e-12
    assert np.all(np.isnan(result.phi)) and np.all(np.isfinite(result.x))
    assert np.nanmin(result.tau_index) >= cfg["resolver.tau_threshold"] > 0
    assert set(result.status.tolist()) == {0}


def test_closed_chain_start_where_the_legs_cannot_close_is_refused():
    cfg = load_scenario("five_bar_path", {"sim.q0": [math.pi, 0.0]})
    mech = sc.build_mechanism(cfg)
    with pytest.raises(ParameterError) as info:
        sc.initial_state(cfg, mech, sc.build_trajectory(cfg))
    text = str(info.value)
    assert text.startswith("sim.q0 = [3.14") and "legs of five_bar close" in text, text


@pytest.mark.parametrize("entry, words", [
    ("2:locked", ["'JOINT:MODE@TIME'", "'2:locked@2.0'"]),
    ("4:locked@1.0", ["joint index in 0 … 3", "got 4"]),
    ("1:broken@1.0", ["locked, limp or healthy", "'broken'"]),
    ("1:locked@9", ["a time in [0, 0.35) s"]),
    ("1:healthy@0.1", ["joint 1 is already healthy"]),
])
def test_bad_failure_entries_name_the_entry(entry, words):
    cfg = load_scenario("lecture_4r_B", SHORT | {"sim.failures": ["3:limp@0.1", entry]})
    mech = sc.build_mechanism(cfg)
    with pytest.raises(ParameterError) as info:
        sc.build_failure_schedule(cfg, mech, sc.step_count(cfg, sc.build_trajectory(cfg)))
    text = str(info.value)
    assert text.startswith(f"sim.failures[1] = {entry!r} is not allowed"), text
    for w in words:
        assert w in text, text


def test_failure_schedule_steps_and_the_runner_applies_it():
    """Entries become the first step with k·dt >= t, sorted by step; the runner locks the
    joint there (its angle then constant, zero torque) and reports it."""
    cfg = load_scenario("lecture_4r_B", SHORT | {"resolver.method": "gradient_projection",
                                                 "resolver.objective": "manipulability",
                                                 "sim.failures": ["3:locked@0.2", "2:limp@0.0105"]})
    mech = sc.build_mechanism(cfg)
    schedule = sc.build_failure_schedule(cfg, mech, 350)
    assert [(f.step, f.joint, f.mode) for f in schedule] == [(11, 2, "limp"), (200, 3, "locked")]
    result = run(cfg)
    assert result.ok
    assert result.extras["failures"] == [{"step": 11, "t": 0.011, "joint": 2, "mode": "limp"},
                                         {"step": 200, "t": 0.2, "joint": 3, "mode": "locked"}]
    assert result.extras["joint_modes"] == ["healthy", "healthy", "limp", "locked"]
    assert np.all(result.q[200:, 3] == result.q[200, 3])
    assert np.all(result.tau[11:, 2] == 0.0) and np.all(result.tau[200:, 3] == 0.0)
