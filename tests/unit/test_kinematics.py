"""Planar serial chain: forward kinematics, Jacobians, inverse kinematics (lecture §2)."""

import math

import numpy as np
import pytest

from redlink.mechanisms import MECHANISMS, SerialChain, make_mechanism, solve_2r
from redlink.validation import ParameterError

SIZES = [2, 3, 4, 5, 10, 20, 50, 100]


def chain(n):
    return make_mechanism("uniform", n=n, reach=0.5)


def fd_jacobian(f, q, h=1e-7):
    cols = []
    for i in range(q.size):
        e = np.zeros_like(q)
        e[i] = h
        cols.append((f(q + e) - f(q - e)) / (2 * h))
    return np.array(cols).T


@pytest.mark.parametrize("n", SIZES)
def test_jacobians_match_finite_differences(n):
    rng = np.random.default_rng(n)
    m = chain(n)
    for _ in range(3):
        q = rng.uniform(-math.pi, math.pi, n)
        Jp = fd_jacobian(m.forward_kinematics, q)
        np.testing.assert_allclose(m.jacobian_posture(q), Jp, atol=1e-8)
        np.testing.assert_allclose(m.jacobian(q), Jp[:2], atol=1e-8)


@pytest.mark.parametrize("n", SIZES)
def test_jdot_qd_matches_finite_difference_along_the_motion(n):
    rng = np.random.default_rng(100 + n)
    m = chain(n)
    q, qd = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    h = 1e-6
    numeric = (m.jacobian(q + h * qd) - m.jacobian(q - h * qd)) @ qd / (2 * h)
    np.testing.assert_allclose(m.jdot_qd(q, qd), numeric, atol=1e-7)


@pytest.mark.parametrize("n", SIZES)
def test_joint_positions_end_at_forward_kinematics(n):
    m = chain(n).replace(base=[0.1, -0.2])
    q = np.random.default_rng(7).uniform(-1, 1, n)
    pts = m.joint_positions(q)
    assert pts.shape == (n + 1, 2)
    np.testing.assert_allclose(pts[0], [0.1, -0.2])
    np.testing.assert_allclose(pts[-1], m.forward_kinematics(q)[:2], atol=1e-14)
    np.testing.assert_allclose(np.hypot(*np.diff(pts, axis=0).T), m.lengths)
    assert m.forward_kinematics(q)[2] == pytest.approx(q.sum())


def test_two_r_closed_form_both_branches_and_lecture_formula():
    l0, l1 = 0.25, 0.25
    x, y = 0.3, 0.2
    L = math.hypot(x, y)
    # The lecture's branch, written as on the slide: θ0 = α − β, θ1 = π − γ.
    alpha = math.atan2(y, x)
    beta = math.acos((L ** 2 + l0 ** 2 - l1 ** 2) / (2 * L * l0))
    gamma = math.acos((l0 ** 2 + l1 ** 2 - L ** 2) / (2 * l0 * l1))
    up = solve_2r(x, y, l0, l1, elbow=1)
    np.testing.assert_allclose(up.q, [alpha - beta, math.pi - gamma])
    down = solve_2r(x, y, l0, l1, elbow=-1)
    m = make_mechanism("2R")
    for r in (up, down):
        np.testing.assert_allclose(m.forward_kinematics(r.q)[:2], [x, y], atol=1e-15)
    assert up.q[1] > 0 > down.q[1]


@pytest.mark.parametrize("n", [3, 4, 5, 10, 20])
def test_ik_from_redundant_parameters_round_trip(n):
    m = chain(n)
    rng = np.random.default_rng(n)
    for _ in range(20):
        q = rng.uniform(-2.5, 2.5, n)
        q[1] = abs(q[1]) % math.pi  # the elbow = +1 branch has θ1 in [0, π]
        x, y, _ = m.forward_kinematics(q)
        r = m.ik_from_redundant(x, y, m.redundant_parameters(q), elbow=1)
        assert r.ok
        np.testing.assert_allclose(m.forward_kinematics(r.q)[:2], [x, y], atol=1e-12)
        np.testing.assert_allclose(np.cos(r.q - q), 1.0, atol=1e-9)


def test_3r_with_posture_in_closed_form():
    m = make_mechanism("3R")
    r = m.ik_3r_posture(0.2, 0.25, 0.7)
    assert r.ok
    np.testing.assert_allclose(m.forward_kinematics(r.q), [0.2, 0.25, 0.7], atol=1e-12)


@pytest.mark.parametrize("target", [(0.6, 0.0), (0.0, 0.51), (1e3, 1e3)])
def test_unreachable_target_gives_a_reason_not_nan(target):
    m = make_mechanism("2R")
    r = m.ik_from_redundant(*target, [])
    assert not r.ok and r.q is None
    assert "reach" in r.reason and "m" in r.reason
    assert r.distance > r.reach_max


def test_inner_reach_and_non_finite_targets():
    r = solve_2r(0.01, 0.0, 0.3, 0.1)
    assert not r.ok and "inner" in r.reason
    r = make_mechanism("4R").ik_from_redundant(float("nan"), 0.0, [0.0, 0.0])
    assert not r.ok and r.q is None


def test_lecture_presets_have_the_lecture_ratios_and_same_workspace():
    ratios = {"2R": [1, 1], "3R": [1, .5, .5], "4R": [1, .5, .25, .25], "5R": [1, .5, .25, .125, .125]}
    for name, rat in ratios.items():
        m = make_mechanism(name)
        np.testing.assert_allclose(m.lengths, 0.25 * np.array(rat))
        assert m.reach == pytest.approx(0.5)
    assert make_mechanism("4R", first_length=1.0).lengths[0] == 1.0


def test_report_preset():
    m = make_mechanism("two_link_report", mu=0.3)
    np.testing.assert_allclose(m.lengths, [1, 1])
    np.testing.assert_allclose(m.masses, [1, 1])
    np.testing.assert_allclose(m.com, [0.5, 0.5])
    np.testing.assert_allclose(m.inertias, [1 / 12, 1 / 12])
    assert m.tip_mass == pytest.approx(0.3)


@pytest.mark.parametrize("kwargs, name", [
    (dict(lengths=[0.2, -0.1]), "lengths[1]"),
    (dict(lengths=[0.2, 0.0]), "lengths[1]"),
    (dict(lengths=[0.2]), "lengths"),
    (dict(lengths=[0.2, 0.2], masses=[1.0]), "masses"),
    (dict(lengths=[0.2, 0.2], masses=[1.0, -2.0]), "masses[1]"),
    (dict(lengths=[0.2, float("nan")]), "lengths[1]"),
    (dict(lengths=[0.2, 0.2], tip_mass=float("inf")), "tip_mass"),
    (dict(lengths=[0.2, 0.2], q_min=[0, 0], q_max=[1, -1]), "q_max[1]"),
    (dict(lengths=[0.2, 0.2], base=[0.0]), "base"),
])
def test_bad_parameters_name_the_parameter(kwargs, name):
    with pytest.raises(ParameterError) as info:
        SerialChain(**kwargs)
    assert info.value.name == name
    assert name in str(info.value) and "expected" in str(info.value)


def test_unknown_preset_lists_known_ones():
    with pytest.raises(ParameterError) as info:
        make_mechanism("7R")
    text = str(info.value)
    assert "'7R'" in text and "4R" in text and "two_link_report" in text
    assert {"2R", "3R", "4R", "5R", "two_link_report", "uniform"} <= set(MECHANISMS.names())
