"""The parameter schema, the shipped scenarios and the one-process runner."""

import math

import numpy as np
import pytest
import yaml

from redlink import scenario as sc
from redlink.config import (SCHEMA, SPECS, load_scenario, parse_ros_parameters_yaml, shipped_scenarios,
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
        traj = sc.build_trajectory(cfg)
        if not sc.is_joint_space(cfg):
            sc.build_resolver(cfg, mech)
        sc.build_controller(cfg, mech)


def test_schema_is_complete_and_every_default_is_valid():
    assert validate({}) == {s.name: s.default for s in SCHEMA}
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
])
def test_bad_values_name_the_parameter(values, name):
    with pytest.raises(ParameterError) as info:
        cfg = validate(values)
        sc.build_mechanism(cfg)
    assert name in str(info.value)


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
