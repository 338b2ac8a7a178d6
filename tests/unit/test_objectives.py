"""Objectives: closed forms of the lecture, analytic vs finite-difference gradients, registry."""

import math

import numpy as np
import pytest

from redlink.mechanisms import make_mechanism
from redlink.objectives import (OBJECTIVES, finite_difference_gradient, kinematic_indices, make_objective,
                                objective_from_config)
from redlink.validation import ParameterError

SIZES = [2, 3, 4, 5, 10, 20, 50, 100]


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("name", ["manipulability", "posture_manipulability", "joint_limit_margin"])
def test_analytic_gradient_matches_finite_differences(n, name):
    m = make_mechanism("uniform", n=n)
    obj = make_objective(name)
    rng = np.random.default_rng(n)
    for _ in range(3):
        q = rng.uniform(-2, 2, n)
        if name == "posture_manipulability" and n == 2:
            assert obj.value(m, q) == pytest.approx(0.0, abs=1e-7)
            continue
        fd = finite_difference_gradient(lambda x: obj.value(m, x), q)
        scale = max(1.0, np.abs(fd).max())
        np.testing.assert_allclose(obj.gradient(m, q), fd, atol=1e-7 * scale)


def test_fast_small_n_paths_equal_the_matrix_formulas():
    from redlink.objectives import manipulability_from_jacobian
    rng = np.random.default_rng(3)
    for n in range(3, 9):
        m = make_mechanism("uniform", n=n)
        q = rng.uniform(-2, 2, n)
        assert make_objective("manipulability").value(m, q) == pytest.approx(
            manipulability_from_jacobian(m.jacobian(q)), rel=1e-12)
        assert make_objective("posture_manipulability").value(m, q) == pytest.approx(
            math.sqrt(abs(np.linalg.det(m.jacobian_posture(q) @ m.jacobian_posture(q).T))), rel=1e-9)


def test_lecture_closed_forms():
    # 2R: w_p = 0 everywhere (the lecture's "zero dexterity"); w = L0 L1 |sin θ1|.
    m2 = make_mechanism("2R")
    for q in np.random.default_rng(0).uniform(-3, 3, (10, 2)):
        assert make_objective("posture_manipulability").value(m2, q) == pytest.approx(0.0, abs=1e-9)
        assert make_objective("manipulability").value(m2, q) == pytest.approx(
            0.25 * 0.25 * abs(math.sin(q[1])), rel=1e-9)
    # 3R: w_p = |det J_p| = L0 L1 |sin θ1|, maximum L0 L1 at θ1 = π/2.
    m3 = make_mechanism("3R")
    for q in np.random.default_rng(1).uniform(-3, 3, (10, 3)):
        assert make_objective("posture_manipulability").value(m3, q) == pytest.approx(
            abs(np.linalg.det(m3.jacobian_posture(q))), rel=1e-9)
        assert make_objective("posture_manipulability").value(m3, q) == pytest.approx(
            0.25 * 0.125 * abs(math.sin(q[1])), rel=1e-9)


def test_inverse_condition_and_indices():
    m = make_mechanism("2R")
    ic = make_objective("inverse_condition")
    assert ic.value(m, np.array([0.3, 0.0])) == pytest.approx(0.0, abs=1e-6)
    J = m.jacobian(np.array([0.0, math.pi / 2]))
    s = np.linalg.svd(J, compute_uv=False)
    assert ic.value(m, np.array([0.0, math.pi / 2])) == pytest.approx(s[1] / s[0])
    q = np.array([0.2, 1.0])
    idx = kinematic_indices(m, q)
    s = np.linalg.svd(m.jacobian(q), compute_uv=False)
    assert math.isnan(idx.tau)
    assert idx.condition_number == pytest.approx(s[0] / s[1], rel=1e-9)
    assert idx.w == pytest.approx(s[0] * s[1], rel=1e-9)


def test_joint_limit_margin_is_one_at_mid_range_and_zero_at_the_limits():
    m = make_mechanism("4R", q_min=[-1] * 4, q_max=[1] * 4)
    jl = make_objective("joint_limit_margin")
    assert jl.value(m, np.zeros(4)) == pytest.approx(1.0)
    assert jl.value(m, np.ones(4)) == pytest.approx(0.0)


def test_weighted_sum_value_and_gradient():
    m = make_mechanism("5R")
    q = np.array([0.1, 0.9, -0.4, 0.6, 0.3])
    ws = objective_from_config({"name": "weighted_sum", "terms": [
        {"name": "posture_manipulability", "weight": 2.0}, {"name": "joint_limit_margin", "weight": 0.01}]})
    expect = 2 * make_objective("posture_manipulability").value(m, q) + 0.01 * make_objective(
        "joint_limit_margin").value(m, q)
    assert ws.value(m, q) == pytest.approx(expect)
    fd = finite_difference_gradient(lambda x: ws.value(m, x), q)
    np.testing.assert_allclose(ws.gradient(m, q), fd, atol=1e-8)


def test_unknown_objective_lists_the_known_ones():
    with pytest.raises(ParameterError) as info:
        make_objective("dexterity")
    for name in OBJECTIVES.names():
        assert name in str(info.value)


def test_transmission_objective_refuses_a_serial_arm():
    obj = make_objective("transmission_manipulability", exponent=2)
    assert not obj.supports(make_mechanism("4R"))
    with pytest.raises(ParameterError):
        make_objective("transmission_manipulability", exponent=-1)


@pytest.mark.parametrize("posture", [False, True])
@pytest.mark.parametrize("n", [2, 3, 4, 10, 100])
def test_serial_gradient_agrees_with_finite_differences(n, posture):
    # The analytic O(n) gradient (one compiled kernel, also run as Python) against finite
    # differences of the objective's value.
    from redlink.jit import python
    from redlink.objectives.manipulability import serial_gradient, serial_gradient_arms
    m = make_mechanism("uniform", n=n)
    obj = make_objective("posture_manipulability" if posture else "manipulability")
    rng = np.random.default_rng(7 + n)
    for scale in (1.0, 1.0, 1e-3):  # 1e-3: nearly stretched, close to singular
        q = rng.uniform(-2, 2, n) * scale
        J = m.jacobian(q)
        g = serial_gradient(J, posture)
        np.testing.assert_array_equal(g, obj.gradient(m, q))
        interpreted = np.empty(n)
        python(serial_gradient_arms)(J[1].copy(), -J[0], posture, interpreted)
        np.testing.assert_allclose(interpreted, g, rtol=0, atol=1e-12 * max(1.0, np.abs(g).max()))
        if posture and n < 3:
            assert not g.any()  # w_p = 0 for a 2R arm
        elif scale == 1.0:
            fd = finite_difference_gradient(lambda x: obj.value(m, x), q)
            np.testing.assert_allclose(g, fd, atol=1e-7 * max(1.0, np.abs(fd).max()))
