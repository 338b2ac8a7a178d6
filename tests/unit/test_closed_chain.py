"""Closed-loop mechanisms (lecture §5): loop closure, U, τ, Jacobian, IK, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redlink.mechanisms import ClosedChain, IKResult, MECHANISMS, make_mechanism, wrap_angle
from redlink.mechanisms.closed_chain import ClosedChain as _CC, ClosureError
from redlink.validation import ParameterError, UnknownNameError

PRESETS = ["four_bar", "five_bar", "closed_6dof"]


def random_assembled(mech, count, rng, min_tau=0.0, elbows=None, max_tries=200_000):
    """Random configurations within the limits that close (optionally: with τ >= min_tau
    and with the construction's elbow signs)."""
    out = []
    tries = 0
    while len(out) < count:
        tries += 1
        assert tries < max_tries, "could not sample enough assemblable configurations"
        q = rng.uniform(mech.q_min, mech.q_max)
        if not mech.assemble(q).ok:
            continue
        if mech.transmission_index(q) < min_tau:
            continue
        if elbows is not None and mech.leg_elbows(q) != tuple(elbows):
            continue
        out.append(q)
    return out


@pytest.fixture(params=PRESETS)
def mech(request):
    return make_mechanism(request.param)


@pytest.fixture
def rng():
    return np.random.default_rng(4310)


# ------------------------------------------------------------------ presets & sizes
def test_presets_registered_and_sizes():
    assert set(PRESETS) <= set(MECHANISMS.names())
    fb, fv, six = (make_mechanism(p) for p in PRESETS)
    assert isinstance(fb, ClosedChain) and ClosedChain is _CC
    assert (fb.n, fb.n_redundant, fb.n_ik_params) == (1, -1, 0)
    assert (fv.n, fv.n_redundant, fv.n_ik_params) == (2, 0, 0)
    assert (six.n, six.n_redundant, six.n_ik_params) == (6, 4, 4)
    for m in (fb, fv, six):
        assert m.q_min.shape == m.q_max.shape == m.qd_max.shape == m.tau_max.shape == (m.n,)
        assert m.masses.shape == m.inertias.shape == (m.n + 2,)
        np.testing.assert_allclose(m.masses, 2.0 * m.link_lengths)
        d = m.describe()
        assert d["n"] == m.n and d["name"] == m.name and d["branch"] in (1, -1)


def test_det_u_max_attains_analytic_bound(mech):
    """The numerically found max |det U| equals la·lb for every preset."""
    assert mech.det_u_max == mech.det_u_bound == pytest.approx(mech.la * mech.lb)
    assert abs(mech.det_U(mech.det_u_argmax)) == pytest.approx(mech.det_u_bound, rel=1e-6)


def test_det_u_max_below_bound_with_tight_limits():
    """With limits that keep the distal links far from perpendicular, max|det U| < la·lb
    and matches a dense scan; with tau_normalisation "reachable" τ is 1 at the best
    configuration (the default, the lecture's la·lb, leaves it |sin(γ1 − γ2)| < 1)."""
    m = make_mechanism("five_bar", q_min=[1.5, 1.4], q_max=[1.7, 1.6],  # both cranks up: |AB| ≈ 0.2 m
                       tau_normalisation="reachable")
    assert m.det_u_max < 0.9 * m.det_u_bound
    g = np.linspace(0, 1, 201)
    Q = np.stack(np.meshgrid(1.5 + 0.2 * g, 1.4 + 0.2 * g), -1).reshape(-1, 2)
    dets = [abs(m.det_U(q)) for q in Q if m.assemble(q).ok]
    assert m.det_u_max == pytest.approx(max(dets), rel=1e-6)
    assert m.det_u_max >= max(dets) * (1 - 1e-12)
    assert m.transmission_index(m.det_u_argmax) == pytest.approx(1.0, abs=1e-9)


# --------------------------------------------------------------- assembly & residual
def test_loop_residual_after_assemble(mech, rng):
    for q in random_assembled(mech, 30, rng):
        c = mech.assemble(q)
        assert c.ok and c.reason == ""
        assert np.all(np.isfinite(c.p)) and np.all(np.isfinite(c.gammas))
        assert np.max(np.abs(mech.loop_residual(q, c.gammas))) < 1e-12
        # P is at distance la from A and lb from B, on the declared branch
        assert np.hypot(*(c.p - c.a_end)) == pytest.approx(mech.la, abs=1e-12)
        assert np.hypot(*(c.p - c.b_end)) == pytest.approx(mech.lb, abs=1e-12)
        ab, ap = c.b_end - c.a_end, c.p - c.a_end
        assert mech.branch * (ab[0] * ap[1] - ab[1] * ap[0]) >= -1e-15
        assert np.sign(mech.det_U(q)) in (-mech.branch, 0)
        np.testing.assert_allclose(mech.forward_kinematics(q), c.p, atol=0)
        pts = mech.joint_positions(q)
        assert pts.shape == (mech.n + 3, 2)
        np.testing.assert_allclose(pts[0], mech.base_a)
        np.testing.assert_allclose(pts[-1], mech.base_b)
        np.testing.assert_allclose(pts[mech.k_a + 1], c.p)


def test_unclosable_legs_report_distance():
    m = make_mechanism("five_bar")
    q = np.array([math.pi, 0.0])  # A = (-0.3, 0), B = (0.3, 0): |AB| = 0.6 > 0.5
    c = m.assemble(q)
    assert not c.ok and c.p is None and c.gammas is None
    assert "distance" in c.reason and "0.6" in c.reason and "0.5" in c.reason
    assert c.distance == pytest.approx(0.6)
    with pytest.raises(ParameterError, match="distance"):
        m.forward_kinematics(q)
    for f in (m.jacobian, m.transmission_index, m.U, m.joint_positions, m.redundant_parameters):
        with pytest.raises(ClosureError, match="cannot close"):
            f(q)
    # too close (|AB| < |la - lb|) with unequal distal links
    m2 = make_mechanism("five_bar", lb=0.2)
    c = m2.assemble([0.0, math.pi])  # A = (0.1, 0), B = (-0.1, 0): |AB| = 0.2... closes
    assert c.ok
    c = m2.assemble([math.pi / 3, 2 * math.pi / 3])  # A = B = (0, 0.173)
    assert not c.ok and "below |la - lb|" in c.reason and "distance" in c.reason
    nan = m.assemble([float("nan"), 0.0])
    assert not nan.ok and "not finite" in nan.reason and nan.p is None


# ------------------------------------------------------------- transmission index
def test_five_bar_tau_is_abs_sin_gamma_difference(rng):
    m = make_mechanism("five_bar")
    taus = []
    for q in random_assembled(m, 200, rng):
        g1, g2 = m.assemble(q).gammas
        tau = m.transmission_index(q)
        assert tau == pytest.approx(abs(math.sin(g1 - g2)), abs=1e-12)
        assert m.det_U(q) == pytest.approx(m.la * m.lb * math.sin(g1 - g2), abs=1e-15)
        taus.append(tau)
    taus = np.array(taus)
    assert np.all((taus >= 0) & (taus <= 1))
    assert taus.max() > 0.98


def test_tau_in_unit_interval(mech, rng):
    taus = np.array([mech.transmission_index(q) for q in random_assembled(mech, 200, rng)])
    assert np.all((taus >= 0.0) & (taus <= 1.0))
    assert taus.max() > 0.97


def test_four_bar_tau_is_sin_of_transmission_angle(rng):
    """Homework 4: τ = |sin μ|, μ from the triangle (crank tip A, P, rocker pivot) by the
    law of cosines: cos μ = (c² + r² − d²) / (2 c r), d = |A − base_b|."""
    m = make_mechanism("four_bar")
    g, a, c, r = 0.3, 0.1, 0.3, 0.25
    mus = []
    for theta in np.linspace(-math.pi, math.pi, 73):
        q = np.array([theta])
        A = np.array([a * math.cos(theta), a * math.sin(theta)])
        d = math.hypot(A[0] - g, A[1])
        mu = math.acos((c * c + r * r - d * d) / (2 * c * r))
        mus.append(mu)
        assert m.assemble(q).ok  # crank-rocker: the crank turns fully
        assert m.transmission_index(q) == pytest.approx(abs(math.sin(mu)), abs=1e-12)
    # Grashof crank-rocker: μ between 41.4° and 92.9°, so max sin μ = 1 = max|det U|/(c r)
    assert math.degrees(min(mus)) == pytest.approx(41.41, abs=0.01)
    assert math.degrees(max(mus)) == pytest.approx(92.87, abs=0.01)
    assert m.det_u_max == pytest.approx(c * r)


# ------------------------------------------------------------------ U and Jacobian
def test_U_matches_finite_differences_of_loop_residual(mech, rng):
    h = 1e-6
    for q in random_assembled(mech, 10, rng):
        gam = mech.assemble(q).gammas
        U = mech.U(q)
        np.testing.assert_allclose(U, mech.U(q, gammas=gam))
        fd = np.empty((2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            fd[:, j] = (mech.loop_residual(q, gam + e) - mech.loop_residual(q, gam - e)) / (2 * h)
        np.testing.assert_allclose(U, fd, atol=1e-9)
        assert np.linalg.det(U) == pytest.approx(mech.det_U(q), abs=1e-15)


def test_five_bar_U_is_the_lecture_matrix():
    m = make_mechanism("five_bar")
    q = [2.0, 1.0]
    g1, g2 = m.assemble(q).gammas
    l2 = m.la
    expected = np.array([[-l2 * math.sin(g1), l2 * math.sin(g2)], [l2 * math.cos(g1), -l2 * math.cos(g2)]])
    np.testing.assert_allclose(m.U(q), expected, atol=0)


def test_jacobian_matches_central_finite_differences(mech, rng):
    h = 1e-6
    for q in random_assembled(mech, 15, rng, min_tau=0.2):
        J = mech.jacobian(q)
        G = mech.passive_jacobian(q)
        assert J.shape == G.shape == (2, mech.n)
        fd = np.empty((2, mech.n))
        fg = np.empty((2, mech.n))
        for j in range(mech.n):
            e = np.zeros(mech.n)
            e[j] = h
            fd[:, j] = (mech.forward_kinematics(q + e) - mech.forward_kinematics(q - e)) / (2 * h)
            fg[:, j] = wrap_angle(mech.passive_angles(q + e) - mech.passive_angles(q - e)) / (2 * h)
        np.testing.assert_allclose(J, fd, atol=1e-7)
        np.testing.assert_allclose(G, fg, atol=1e-6)


# ------------------------------------------------------------------ inverse kinematics
@pytest.mark.parametrize("preset", ["five_bar", "closed_6dof"])
def test_ik_round_trip_from_configurations(preset, rng):
    """q (with the declared elbows) → P, params → IK → the same q (mod 2π)."""
    m = make_mechanism(preset)
    for q in random_assembled(m, 25, rng, min_tau=0.05, elbows=m.elbows):
        p = m.forward_kinematics(q)
        params = m.redundant_parameters(q)
        assert params.shape == (m.n_ik_params,)
        r = m.ik_from_redundant(p[0], p[1], params)
        assert isinstance(r, IKResult) and r.ok, r.reason
        np.testing.assert_allclose(wrap_angle(r.q - q), 0.0, atol=1e-8)
        np.testing.assert_allclose(m.redundant_parameters(r.q), params, atol=1e-8)


@pytest.mark.parametrize("preset", ["five_bar", "closed_6dof"])
def test_ik_random_targets_reassemble(preset, rng):
    m = make_mechanism(preset)
    solved = 0
    for _ in range(400):
        x, y = rng.uniform(-0.3, 0.3), rng.uniform(0.0, 0.45)
        params = rng.uniform(-math.pi, math.pi, m.n_ik_params)
        r = m.ik_from_redundant(x, y, params)
        if not r.ok:
            assert r.q is None and r.reason
            continue
        solved += 1
        c = m.assemble(r.q)
        assert c.ok
        np.testing.assert_allclose(c.p, [x, y], atol=1e-9)
        assert m.leg_elbows(r.q) == m.elbows
        np.testing.assert_allclose(wrap_angle(m.redundant_parameters(r.q) - params), 0.0, atol=1e-8)
        # passive angles match the redundant parameters (6-DOF: params[1], params[3] are γ1, γ2)
        if m.n_ik_params == 4:
            np.testing.assert_allclose(wrap_angle(c.gammas - params[[1, 3]]), 0.0, atol=1e-8)
        assert np.all(r.q >= -math.pi) and np.all(r.q < math.pi)
    assert solved >= 20


def test_ik_q_ref_unwraps():
    m = make_mechanism("five_bar")
    r0 = m.ik_from_redundant(0.0, 0.3, [])
    r = m.ik_from_redundant(0.0, 0.3, [], q_ref=r0.q + 2 * math.pi)
    np.testing.assert_allclose(r.q, r0.q + 2 * math.pi, atol=1e-12)


def test_ik_unreachable_target_reports_distance():
    for preset in ("five_bar", "closed_6dof"):
        m = make_mechanism(preset)
        r = m.ik_from_redundant(5.0, 5.0, np.zeros(m.n_ik_params))
        assert not r.ok and r.q is None
        assert "distance" in r.reason and "leg a" in r.reason
        assert r.distance > r.reach_max
    r = make_mechanism("five_bar").ik_from_redundant(float("inf"), 0.0, [])
    assert not r.ok and "not finite" in r.reason


def test_ik_wrong_assembly_branch_is_a_failure():
    """The same geometry declared on the other branch: the elbows-out solution at
    (0, 0.3) has P left of A→B, so it is refused with a reason naming the branch."""
    m = make_mechanism("five_bar", branch=-1)
    r = m.ik_from_redundant(0.0, 0.3, [])
    assert not r.ok and "branch" in r.reason
    # with the elbows crossed the solution is on branch -1 and reassembles
    r = m.ik_from_redundant(0.0, 0.3, [], elbow=(1, -1))
    assert r.ok, r.reason
    np.testing.assert_allclose(m.forward_kinematics(r.q), [0.0, 0.3], atol=1e-12)


def test_four_bar_ik_on_coupler_curve(rng):
    """A coupler point is reached by two crank angles (the crank–coupler dyad's two
    elbows); IK returns the one with the declared elbow, and it reassembles to P."""
    m = make_mechanism("four_bar")
    same = 0
    for theta in rng.uniform(-math.pi, math.pi, 20):
        p = m.forward_kinematics([theta])
        r = m.ik_from_redundant(p[0], p[1], [])
        if not r.ok:  # the other elbow's crank position would put P on branch -1
            assert "branch" in r.reason
            continue
        np.testing.assert_allclose(m.forward_kinematics(r.q), p, atol=1e-9)
        assert m.leg_elbows(r.q)[0] == m.elbows[0]
        if m.leg_elbows([theta])[0] == m.elbows[0]:
            same += 1
            np.testing.assert_allclose(wrap_angle(r.q - theta), 0.0, atol=1e-8)
    assert same >= 3
    r = m.ik_from_redundant(0.0, 0.0, [])
    assert not r.ok and "coupler curve" in r.reason and "distance" in r.reason


def test_ik_bad_params_size_raises():
    m = make_mechanism("closed_6dof")
    with pytest.raises(ParameterError, match="params"):
        m.ik_from_redundant(0.0, 0.3, [0.1, 0.2])
    with pytest.raises(ParameterError, match="elbow"):
        m.ik_from_redundant(0.0, 0.3, np.zeros(4), elbow=1)


def test_within_limits():
    m = make_mechanism("five_bar", q_min=[0.0, -1.0], q_max=[3.0, 2.0])
    assert m.within_limits([1.0, 0.0])
    assert not m.within_limits([-0.5, 0.0])
    with pytest.raises(ParameterError, match="q ="):
        m.within_limits([1.0, 0.0, 0.0])


# ------------------------------------------------------------------ validation
FIVE = dict(lengths_a=[0.2], la=0.25, lengths_b=[0.2], lb=0.25, base_a=[-0.1, 0.0], base_b=[0.1, 0.0])


@pytest.mark.parametrize("change, name", [
    (dict(lengths_a=[-0.2]), "lengths_a[0]"),
    (dict(lengths_b=[0.2, 0.0]), "lengths_b[1]"),
    (dict(la=-0.25), "la"),
    (dict(lb=float("nan")), "lb"),
    (dict(base_a=[0.0, 0.0, 0.0]), "base_a"),
    (dict(base_b=[0.1]), "base_b"),
    (dict(branch=0), "branch"),
    (dict(elbows=(1, 2)), "elbows"),
    (dict(q_min=[0.0]), "q_min"),
    (dict(q_max=[1.0, -4.0]), "q_max[1]"),
    (dict(masses=[1.0, 1.0, 1.0]), "masses"),
    (dict(qd_max=[1.0, 0.0]), "qd_max[1]"),
    (dict(lengths_a=[], lengths_b=[]), "lengths_a"),
    (dict(base_b=[10.0, 0.0]), "geometry"),
])
def test_bad_construction_parameters_name_the_parameter(change, name):
    with pytest.raises(ParameterError) as err:
        ClosedChain(**{**FIVE, **change})
    assert str(err.value).startswith(name + " =") or name in str(err.value)
    assert err.value.name == name


@pytest.mark.parametrize("preset, change, name", [
    ("four_bar", dict(crank=-0.1), "mechanism.crank"),
    ("four_bar", dict(ground=0.0), "mechanism.ground"),
    ("five_bar", dict(distal=-1.0), "mechanism.distal"),
    ("five_bar", dict(lengths_a=[0.2, -0.1]), "lengths_a[1]"),
    ("five_bar", dict(colour="red"), "mechanism.colour"),
    ("closed_6dof", dict(lengths=[0.1, 0.1]), "mechanism.lengths"),
    ("closed_6dof", dict(branch=2), "branch"),
    ("closed_chain", dict(la=0.2), "mechanism.lengths_a"),
])
def test_bad_preset_overrides_name_the_parameter(preset, change, name):
    with pytest.raises(ParameterError) as err:
        make_mechanism(preset, **change)
    assert err.value.name == name and name in str(err.value)


def test_unknown_preset_lists_known_names():
    with pytest.raises(UnknownNameError) as err:
        make_mechanism("six_bar")
    msg = str(err.value)
    assert "mechanism.preset" in msg and "six_bar" in msg and "five_bar" in msg


def test_preset_overrides_are_applied():
    # (``name`` cannot go through make_mechanism: Registry.create's own first argument is ``name``)
    m = MECHANISMS.get("five_bar")(crank=0.15, half_span=0.05, branch=-1, elbows=(1, -1),
                                   q_min=[-3.0, -3.0], q_max=[3.0, 3.0], name="fb")
    assert m.lengths_a.tolist() == [0.15] and m.base_b.tolist() == [0.05, 0.0]
    assert m.branch == -1 and m.elbows == (1, -1) and m.name == "fb"
    m2 = m.replace(lb=0.2)
    assert m2.lb == 0.2 and m2.det_u_bound == pytest.approx(0.25 * 0.2)
    m3 = make_mechanism("closed_chain", **FIVE)
    assert m3.n == 2
