"""Redundancy resolvers: optimum configuration (Nelder–Mead) and gradient projection."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from redlink.mechanisms import make_mechanism
from redlink.objectives import make_objective
from redlink.redundancy import ResolverStatus, make_resolver
from redlink.trajectory import CartesianSample, trajectory_from_config
from redlink.validation import ParameterError

DT = 0.001


def target(x, y, xd=(0.0, 0.0), phi=None, index=0):
    return CartesianSample(t=index * DT, x=np.array([x, y]), xd=np.array(xd), xdd=np.zeros(2),
                           phi=0.0 if phi is None else phi, phi_specified=phi is not None, index=index)


def run(resolver, traj, stride=1):
    out = []
    for k, s in enumerate(traj.samples(DT)):
        if k % stride == 0:
            out.append((s, resolver.step(s, DT * stride)))
    return out


@pytest.mark.parametrize("arm", ["3R", "4R", "5R"])
def test_global_optimum_is_the_best_of_twenty_random_starts(arm):
    m = make_mechanism(arm)
    obj = make_objective("posture_manipulability")
    rng = np.random.default_rng(42)
    for x, y in [(0.144, -0.3), (0.3, 0.1), (0.36, 0.2)]:
        step = make_resolver("optimum", m, obj, mode="global").step(target(x, y), DT)
        assert step.status in (ResolverStatus.OK, ResolverStatus.AT_LIMIT)
        np.testing.assert_allclose(m.forward_kinematics(step.q)[:2], [x, y], atol=1e-12)

        def neg(p):
            r = m.ik_from_redundant(x, y, p)
            return 1e3 if not r.ok else -obj.value(m, r.q)
        best = -min(minimize(neg, rng.uniform(-math.pi, math.pi, m.n - 2), method="Nelder-Mead",
                             options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 20000}).fun for _ in range(20))
        assert step.objective_value >= best - 1e-6


def test_3r_maximum_is_l0_l1_at_right_elbow():
    m = make_mechanism("3R")
    step = make_resolver("optimum", m, make_objective("posture_manipulability"), mode="global").step(
        target(0.2, 0.1), DT)
    assert step.w_p == pytest.approx(0.25 * 0.125, rel=1e-9)
    assert abs(math.sin(step.q[1])) == pytest.approx(1.0, abs=1e-6)


def test_continuation_tracks_the_path_exactly_with_task_consistent_rates():
    m = make_mechanism("4R")
    traj = trajectory_from_config({"kind": "lecture", "name": "B", "duration": 2.0})
    res = make_resolver("optimum", m, make_objective("posture_manipulability"))
    for s, step in run(res, traj, stride=5):
        np.testing.assert_allclose(m.forward_kinematics(step.q)[:2], s.x, atol=1e-12)
        np.testing.assert_allclose(m.jacobian(step.q) @ step.qd, s.xd, atol=1e-10)
        np.testing.assert_allclose(m.jacobian(step.q) @ step.qdd + m.jdot_qd(step.q, step.qd), s.xdd, atol=1e-8)
        assert step.redundant_parameters.shape == (2,) and step.solve_time > 0
        assert np.all(np.isfinite(step.q))


def test_posture_specified_continuously_gives_smooth_joints():
    m = make_mechanism("4R")
    traj = trajectory_from_config({"kind": "lecture", "name": "B", "duration": 2.0,
                                   "posture": "linear", "phi_start": -1.0, "phi_end": 1.0})
    res = make_resolver("optimum", m, make_objective("posture_manipulability"))
    steps = run(res, traj)
    q = np.array([st.q for _, st in steps])
    phi = np.array([m.forward_kinematics(st.q)[2] for _, st in steps])
    np.testing.assert_allclose(phi, [s.phi for s, _ in steps], atol=1e-12)
    # Smooth: the largest per-step change is of the order of the path speed times dt.
    assert np.abs(np.diff(q, axis=0)).max() < 0.01
    assert np.abs(np.diff(q, 2, axis=0)).max() < 1e-4


def test_3r_with_posture_is_closed_form():
    m = make_mechanism("3R")
    step = make_resolver("optimum", m, make_objective("posture_manipulability")).step(
        target(0.3, 0.1, phi=0.4), DT)
    assert step.iterations == 0 and step.has_setpoint
    np.testing.assert_allclose(m.forward_kinematics(step.q), [0.3, 0.1, 0.4], atol=1e-12)
    # With this posture the wrist falls inside the 2R inner reach: a reason, no setpoint.
    fresh = make_resolver("optimum", m, make_objective("posture_manipulability"))
    step = fresh.step(target(0.2, 0.1, phi=0.4), DT)
    assert step.status == ResolverStatus.UNREACHABLE and not step.has_setpoint
    assert "inner reach" in step.status_text


def _cold_optimum(m, obj, x, y, prev, lam):
    """A cold, tight Nelder–Mead from ``prev`` on continuation's cost (proximity term included)."""
    def cost(par):
        r = m.ik_from_redundant(x, y, par)
        d = (par - prev + math.pi) % (2 * math.pi) - math.pi
        return (1e3 if not r.ok else -obj.value(m, r.q)) + lam * float(d @ d)
    res = minimize(cost, prev, method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-16, "maxiter": 20000, "maxfev": 40000})
    return cost, res.x, res.fun


def _angle_gap(a, b):
    return float(np.abs((a - b + math.pi) % (2 * math.pi) - math.pi).max())


@pytest.mark.parametrize("arm", ["3R", "4R", "5R"])
def test_warm_started_continuation_reaches_the_optimum_of_a_cold_start(arm):
    """The predictor and the small warm simplex change what a point costs, not its answer:
    along trajectory B every 100th point equals a cold, tight solve from the previous point
    to 2e-6 rad and 1e-14 in Φ (measured 5e-7 rad and 1.4e-16, as before the predictor)."""
    m = make_mechanism(arm)
    obj = make_objective("posture_manipulability")
    traj = trajectory_from_config({"kind": "lecture", "name": "B", "duration": 2.0})
    res = make_resolver("optimum", m, obj)
    prev = None
    for k, s in enumerate(traj.samples(DT)):
        step = res.step(s, DT)
        p = step.redundant_parameters
        if prev is not None and k % 100 == 0:
            cost, cold, cold_value = _cold_optimum(m, obj, s.x[0], s.x[1], prev, res.continuity_weight)
            assert _angle_gap(p, cold) < 2e-6
            assert cost(p) <= cold_value + 1e-14
        prev = p


def test_warm_start_far_from_its_prediction_still_finds_the_optimum():
    """After smooth steps the warm simplex is ~1e-6 rad; a target 5 mm off the path makes the
    prediction 0.035 rad wrong, and the simplex must grow to it rather than stop early."""
    m = make_mechanism("4R")
    obj = make_objective("posture_manipulability")
    res = make_resolver("optimum", m, obj)
    for k in range(6):
        res.step(target(0.2 + 1e-4 * k, 0.1, index=k), DT)
    prev = res.step(target(0.2006, 0.1, index=6), DT).redundant_parameters
    jump = res.step(target(0.2056, 0.1, index=7), DT)
    assert jump.status == ResolverStatus.OK
    assert _angle_gap(jump.redundant_parameters, prev) > 0.01
    cost, cold, cold_value = _cold_optimum(m, obj, 0.2056, 0.1, prev, res.continuity_weight)
    assert _angle_gap(jump.redundant_parameters, cold) < 2e-6
    assert cost(jump.redundant_parameters) <= cold_value + 1e-14
    # ... and the path goes on from there.
    assert res.step(target(0.2057, 0.1, index=8), DT).status == ResolverStatus.OK


@pytest.mark.parametrize("n", [4, 10, 50, 100])
def test_gradient_projection_is_task_exact_and_climbs_the_objective(n):
    m = make_mechanism("uniform", n=n, reach=0.5)
    obj = make_objective("manipulability")
    res = make_resolver("gradient_projection", m, obj, gain=2.0)
    q0 = np.full(n, 0.5 * math.pi / n) + 0.02
    res.reset(q0)
    x0 = m.forward_kinematics(q0)[:2]
    values = []
    for k in range(200):
        s = target(*x0, xd=(0.01, -0.02), index=k)
        step = res.step(s, DT)
        np.testing.assert_allclose(m.jacobian(step.q) @ step.qd, s.xd, atol=1e-10)
        np.testing.assert_allclose(m.forward_kinematics(step.q)[:2], x0, atol=1e-9)
        values.append(step.objective_value)
    assert values[-1] > values[0]


def test_gradient_projection_damps_near_a_singularity():
    m = make_mechanism("3R")
    res = make_resolver("gradient_projection", m, make_objective("manipulability"), gain=0.0,
                        damping=0.05, singular_epsilon=0.05)
    q0 = np.array([0.0, 1e-4, 1e-4])  # arm stretched: singular
    res.reset(q0)
    x = m.forward_kinematics(q0)[:2]
    step = res.step(target(*x, xd=(-0.01, 0.0)), DT)
    assert step.status == ResolverStatus.NEAR_SINGULAR
    assert np.all(np.isfinite(step.qd)) and np.abs(step.qd).max() < 10.0


def test_joint_speed_limits_scale_the_velocity():
    m = make_mechanism("4R", qd_max=[0.1] * 4)
    res = make_resolver("gradient_projection", m, make_objective("manipulability"), gain=0.0)
    q0 = np.array([-0.5, 1.0, 0.5, 0.3])
    res.reset(q0)
    x = m.forward_kinematics(q0)[:2]
    step = res.step(target(*x, xd=(0.5, 0.5)), DT)
    assert step.status == ResolverStatus.AT_LIMIT
    assert np.all(np.abs(step.qd) <= 0.1 + 1e-12)


@pytest.mark.parametrize("method", ["optimum", "gradient_projection"])
def test_unreachable_and_non_finite_targets_keep_the_last_setpoint(method):
    m = make_mechanism("4R")
    res = make_resolver(method, m, make_objective("posture_manipulability"))
    first = make_resolver("optimum", m, make_objective("posture_manipulability")).step(target(0.2, 0.1), DT)
    res.reset(first.q)
    ok = res.step(target(0.2, 0.1, index=1), DT)
    far = res.step(target(0.9, 0.1, index=2), DT)
    assert far.status == ResolverStatus.UNREACHABLE and far.held
    np.testing.assert_array_equal(far.q, ok.q)
    assert np.all(far.qd == 0) and "reach" in far.status_text
    bad = res.step(target(float("nan"), 0.1, index=3), DT)
    assert bad.status == ResolverStatus.INVALID_TARGET
    np.testing.assert_array_equal(bad.q, ok.q)
    for st in (far, bad):
        assert np.all(np.isfinite(st.q)) and np.all(np.isfinite(st.qd)) and np.all(np.isfinite(st.qdd))
    back = res.step(target(0.2, 0.1, index=4), DT)
    assert back.status == ResolverStatus.OK


def test_bad_resolver_parameters():
    m = make_mechanism("4R")
    with pytest.raises(ParameterError, match="resolver.method"):
        make_resolver("pseudo", m, make_objective("manipulability"))
    with pytest.raises(ParameterError, match="resolver.mode"):
        make_resolver("optimum", m, make_objective("manipulability"), mode="random")
    with pytest.raises(ParameterError, match="resolver.continuation_xatol"):
        make_resolver("optimum", m, make_objective("manipulability"), continuation_xatol=0.0)
    with pytest.raises(ParameterError, match="resolver.gain"):
        make_resolver("gradient_projection", m, make_objective("manipulability"), gain=-1)
    with pytest.raises(ParameterError, match="resolver.objective"):
        make_resolver("optimum", m, make_objective("transmission_manipulability"))


@pytest.mark.parametrize("name", ["manipulability", "posture_manipulability"])
@pytest.mark.parametrize("arm", ["2R", "3R", "4R", "5R"])
def test_fused_small_chain_cost_equals_the_general_path(name, arm):
    from redlink.redundancy.small_chain import small_serial_cost as _small_serial_cost
    m = make_mechanism(arm, q_min=[-2.5] * {"2R": 2, "3R": 3, "4R": 4, "5R": 5}[arm])
    rng = np.random.default_rng(5)
    for _ in range(200):
        x, y = rng.uniform(-0.5, 0.5, 2)
        p = rng.uniform(-math.pi, math.pi, m.n - 2)
        fused = _small_serial_cost(p, np.zeros(0), x, y, m.lengths, 1, True, m.q_min, m.q_max,
                                   name == "posture_manipulability", np.zeros(0), 0.0)
        r = m.ik_from_redundant(x, y, p, q_ref=np.zeros(m.n))
        if not r.ok:
            assert fused >= 1e3
            continue
        q = np.remainder(r.q + math.pi, 2 * math.pi) - math.pi
        if np.any(q < m.q_min) or np.any(q > m.q_max):
            assert fused >= 1e3
        else:
            assert fused == pytest.approx(-make_objective(name).value(m, q), rel=1e-9, abs=1e-12)


def test_fused_cost_proximity_term_and_skipped_limits():
    """Continuation's proximity term inside the fused cost, and limits of ±π skipped
    (``limits`` False), give the same value as the plain cost plus λ Σ wrap(p − p_prev)²."""
    from redlink.redundancy.small_chain import small_serial_cost as _small_serial_cost
    m = make_mechanism("5R")
    L, pi, none = m.lengths, math.pi, np.zeros(0)
    rng = np.random.default_rng(7)
    for _ in range(200):
        x, y = rng.uniform(-0.5, 0.5, 2)
        p = rng.uniform(-pi, pi, 3)
        prox = rng.uniform(-pi, pi, 2)  # the free parameters only, as with a fixed posture
        free, tail = p[:2], p[2:]
        for posture in (False, True):
            plain = _small_serial_cost(free, tail, x, y, L, 1, True, np.full(5, -pi), np.full(5, pi), posture,
                                       none, 0.0)
            d = [(a - b + pi) % (2 * pi) - pi for a, b in zip(p.tolist(), prox.tolist())]
            fused = _small_serial_cost(free, tail, x, y, L, 1, False, none, none, posture, prox, 0.3)
            assert fused == pytest.approx(plain + 0.3 * sum(v * v for v in d), rel=1e-12, abs=1e-15)


def test_objective_can_change_while_running():
    m = make_mechanism("4R")
    res = make_resolver("optimum", m, make_objective("posture_manipulability"))
    first = res.step(target(0.2, 0.1), DT)
    assert first.objective == "posture_manipulability" and first.objective_value == pytest.approx(first.w_p)
    res.set_objective(make_objective("manipulability"))
    second = res.step(target(0.2, 0.1001, index=1), DT)
    assert second.objective == "manipulability" and second.objective_value == pytest.approx(second.w)
    with pytest.raises(ParameterError, match="resolver.objective"):
        res.set_objective(make_objective("transmission_manipulability"))


def test_closed_chain_pushed_to_its_singular_configuration_never_raises_or_returns_nan():
    # Maximising w alone drives the 6-DOF closed chain to its singular configuration
    # (lecture §5); the resolver must hold with a status there, not raise.
    m = make_mechanism("closed_6dof")
    traj = trajectory_from_config({"kind": "line", "start": [-0.05, 0.22], "end": [0.08, 0.32], "duration": 1.0})
    res = make_resolver("optimum", m, make_objective("manipulability"))
    for s in list(traj.samples(0.1))[:4]:
        step = res.step(s, 0.1)
        assert np.all(np.isfinite(step.q)) and np.all(np.isfinite(step.qd)) and np.all(np.isfinite(step.qdd))


# ------------------------------------------------- gradient-projection step of a serial chain
# GradientProjectionResolver.step runs serial chains through one compiled kernel
# (serial_kernels.gradient_projection_step, "python": the same source interpreted);
# ``fast_path = False`` forces the general path (_solve + the base class). They must give
# the same ResolverStep.

STEP_FIELDS = ("q", "qd", "qdd", "w", "w_p", "condition_number", "objective_value")


def _pair(m, objective, implementation="compiled", **params):
    """(fused, general) resolvers; the fused one fails the test if it takes the general path."""
    from redlink.jit import python
    fused = make_resolver("gradient_projection", m, make_objective(objective), **params)
    general = make_resolver("gradient_projection", m, make_objective(objective), **params)
    general.fast_path = False
    if implementation == "python":
        fused.kernel = python(fused.kernel)

    def general_path_taken(*args):
        raise AssertionError("the fused step fell back to the general path")
    fused._solve = general_path_taken
    return fused, general


def _wavy_path(m, q0, steps, posture, amplitude=1.0):
    """Smooth CP targets around the start pose (x, ẋ, ẍ consistent; φ too with the posture)."""
    x0 = m.forward_kinematics(q0)
    for k in range(steps):
        t = k * DT
        a = amplitude
        yield CartesianSample(
            t=t, x=x0[:2] + a * np.array([-0.05 * math.sin(2 * t), 0.03 * (1 - math.cos(3 * t))]),
            xd=a * np.array([-0.1 * math.cos(2 * t), 0.09 * math.sin(3 * t)]),
            xdd=a * np.array([0.2 * math.sin(2 * t), 0.27 * math.cos(3 * t)]),
            phi=x0[2] + 0.2 * math.sin(t), phid=0.2 * math.cos(t), phidd=-0.2 * math.sin(t),
            phi_specified=posture, index=k)


def _assert_same_steps(fused, general, samples, dt=DT, rtol=1e-12, qdd_rtol=1e-11):
    """Compare every ResolverStep field along the path, relative to the field's size on it."""
    got, want = [], []
    for s in samples:
        a, b = fused.step(s, dt), general.step(s, dt)
        assert (a.status, a.status_text) == (b.status, b.status_text), s.index
        assert (a.iterations, a.index, a.t, a.objective, a.has_setpoint) == \
            (b.iterations, b.index, b.t, b.objective, b.has_setpoint)
        assert math.isnan(a.tau) and math.isnan(b.tau)
        np.testing.assert_allclose(a.redundant_parameters, b.redundant_parameters, rtol=0, atol=1e-12)
        got.append(a)
        want.append(b)
    for f in STEP_FIELDS:
        x = np.array([np.asarray(getattr(st, f), float) for st in got])
        y = np.array([np.asarray(getattr(st, f), float) for st in want])
        # q̈ = (q̇ − q̇_prev)/dt + …: the rounding of q̇ (~1e-13) comes back 1/dt times larger.
        scale = float(np.abs(y).max())
        np.testing.assert_allclose(x, y, rtol=0, atol=(qdd_rtol if f == "qdd" else rtol) * scale, err_msg=f)
    return [st.status for st in want]


@pytest.mark.parametrize("damped", [False, True], ids=["undamped", "damped"])
@pytest.mark.parametrize("posture", [False, True], ids=["position", "posture"])
@pytest.mark.parametrize("n", [3, 4, 10, 100])
def test_fused_step_equals_the_general_path(n, posture, damped):
    m = make_mechanism("uniform", n=n, reach=0.5)
    q0 = np.full(n, 0.5 * math.pi / n) + 0.02
    # singular_epsilon above every singular value of this arm: damping in every step.
    params = dict(gain=2.0, damping=0.05, singular_epsilon=1.0) if damped else dict(gain=2.0)
    for implementation in ("compiled", "python"):
        for objective in ("manipulability", "posture_manipulability"):
            fused, general = _pair(m, objective, implementation, **params)
            fused.reset(q0)
            general.reset(q0)
            statuses = _assert_same_steps(fused, general, _wavy_path(m, q0, 150, posture))
            expected = ResolverStatus.NEAR_SINGULAR if damped else ResolverStatus.OK
            assert set(statuses) == {expected}


@pytest.mark.parametrize("posture", [False, True], ids=["position", "posture"])
@pytest.mark.parametrize("failure", ["locked_first", "locked_middle", "limp_last", "two_failed"])
def test_fused_step_with_failed_joints_equals_the_general_path(failure, posture):
    """Failed joints (J W) stay on the fused float step (a real-time resolver must keep
    its speed after a failure: the general path costs ~5x more) and give the general
    path's steps; the failed joints do not move."""
    n = 6
    m = make_mechanism("uniform", n=n, reach=0.5)
    q0 = np.full(n, 0.5 * math.pi / n) + 0.02
    locked, limp = {"locked_first": ([0], None), "locked_middle": ([2], None), "limp_last": (None, [5]),
                    "two_failed": ([1], [4])}[failure]
    for objective in ("manipulability", "posture_manipulability"):
        fused, general = _pair(m, objective, gain=2.0)
        for res in (fused, general):
            res.reset(q0)
            for s in _wavy_path(m, q0, 30, posture):   # moving when the joint fails
                res.step(s, DT)
            res.set_failed_joints(locked=locked, limp=limp, q=res.q)
        q_fail = fused.q.copy()
        failed = fused.failed_joints.failed
        samples = list(_wavy_path(m, q0, 150, posture))[30:]
        statuses = _assert_same_steps(fused, general, samples)
        assert set(statuses) == {ResolverStatus.OK}
        np.testing.assert_array_equal(fused.q[failed], q_fail[failed])
        assert np.all(fused.qd[failed] == 0.0)


@pytest.mark.parametrize("n", [3, 4, 10, 100])
def test_fused_step_equals_the_general_path_out_of_a_singularity(n):
    # Nearly stretched start, pulled inwards: damped least squares first, then exact.
    m = make_mechanism("uniform", n=n, reach=0.5)
    q0 = np.full(n, 0.04 / n)
    q0[0] = 0.1
    x0 = m.forward_kinematics(q0)[:2]
    samples = [CartesianSample(t=k * DT, x=x0 - np.array([0.5 * (k * DT) ** 2, 0.0]),
                               xd=np.array([-1.0 * k * DT, 0.0]), xdd=np.array([-1.0, 0.0]), index=k)
               for k in range(250)]
    # Both paths round J Jᵀ (and ∇w, from the same sums) to ~1e-16 λ_max; det(J Jᵀ), λ_min
    # (so w, cond) and the solves magnify that by up to cond(J)² ≈ 6e4 here: the tolerances
    # are 1e-3 cond(J)² times the ones away from singularities.
    cond0 = np.linalg.cond(m.jacobian(q0))
    factor = max(1.0, 1e-3 * cond0 ** 2)
    for implementation in ("compiled", "python"):
        fused, general = _pair(m, "manipulability", implementation, gain=2.0, singular_epsilon=0.03)
        fused.reset(q0)
        general.reset(q0)
        statuses = _assert_same_steps(fused, general, samples, rtol=1e-12 * factor, qdd_rtol=1e-11 * factor)
        assert statuses[0] == ResolverStatus.NEAR_SINGULAR and statuses[-1] == ResolverStatus.OK


@pytest.mark.parametrize("implementation", ["compiled", "python"])
@pytest.mark.parametrize("case", ["limits", "speed_limits", "condition_limit", "no_gain", "one_newton_pass",
                                  "three_newton_passes", "other_objective"])
def test_fused_step_equals_the_general_path_in_every_status(case, implementation):
    n = 5
    mech = dict(limits={"q_min": [-0.5] * n, "q_max": [0.5] * n},
                speed_limits={"qd_max": [0.05, 0.5, 0.5, 0.5, 0.05]}).get(case, {})
    m = make_mechanism("uniform", n=n, reach=0.5, **mech)
    params = dict(no_gain={"gain": 0.0}, one_newton_pass={"newton_iterations": 1},
                  three_newton_passes={"newton_iterations": 3},
                  condition_limit={"condition_limit": 3.0}).get(case, {})
    params.setdefault("gain", 2.0)
    objective = "joint_limit_margin" if case == "other_objective" else "posture_manipulability"
    fused, general = _pair(m, objective, implementation, **params)
    q0 = np.full(n, 0.5 * math.pi / n) + 0.02
    q0[0] = 0.55 if case == "limits" else q0[0]  # beyond q_max: AT_LIMIT until it comes back
    for posture in (False, True):
        fused.reset(q0)
        general.reset(q0)
        statuses = _assert_same_steps(fused, general, _wavy_path(m, q0, 120, posture, amplitude=3.0))
        want = {"limits": ResolverStatus.AT_LIMIT, "speed_limits": ResolverStatus.AT_LIMIT,
                "condition_limit": ResolverStatus.NEAR_SINGULAR}.get(case, ResolverStatus.OK)
        assert want in statuses


@pytest.mark.parametrize("n", [4, 50])
def test_fused_step_leaves_holds_and_failures_to_the_general_path(n):
    m = make_mechanism("uniform", n=n, reach=0.5)
    q0 = np.full(n, 0.5 * math.pi / n) + 0.02
    fused = make_resolver("gradient_projection", m, make_objective("manipulability"), gain=2.0)
    general = make_resolver("gradient_projection", m, make_objective("manipulability"), gain=2.0)
    general.fast_path = False
    x0 = m.forward_kinematics(q0)[:2]
    for res in (fused, general):
        res.reset(q0)
    steps = [target(*x0, index=0), target(5.0, 0.0, index=1), target(float("nan"), 0.0, index=2),
             target(*x0, xd=(0.01, 0.0), index=3)]
    for s in steps:
        a, b = fused.step(s, DT), general.step(s, DT)
        assert (a.status, a.status_text, a.has_setpoint) == (b.status, b.status_text, b.has_setpoint)
        for f in STEP_FIELDS:
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-12, atol=1e-13, err_msg=f)
    assert [fused.step(s, DT).status for s in steps[1:3]] == [ResolverStatus.UNREACHABLE,
                                                             ResolverStatus.INVALID_TARGET]
    with pytest.raises(ParameterError, match="dt"):
        fused.step(steps[0], 0.0)
    # Failed joints: the general path (with masks) for both.
    for res in (fused, general):
        res.set_failed_joints(locked=[1])
    for s in _wavy_path(m, fused.q, 20, False):
        a, b = fused.step(s, DT), general.step(s, DT)
        assert a.status == b.status and a.qd[1] == 0.0
        np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-13)
        np.testing.assert_allclose(a.qd, b.qd, rtol=0, atol=1e-12)


def test_fused_step_survives_copies_and_outside_changes_of_the_setpoint():
    import copy
    import pickle
    m = make_mechanism("uniform", n=30, reach=0.5)
    q0 = np.full(30, 0.5 * math.pi / 30) + 0.02
    res = make_resolver("gradient_projection", m, make_objective("manipulability"), gain=2.0)
    res.reset(q0)
    samples = list(_wavy_path(m, q0, 40, False))
    for s in samples[:10]:
        res.step(s, DT)
    twins = [copy.deepcopy(res), pickle.loads(pickle.dumps(res)), copy.copy(res)]
    for s in samples[10:]:
        want = res.step(s, DT)
        for twin in twins:  # interleaved steps of resolvers that started as one
            np.testing.assert_array_equal(twin.step(s, DT).q, want.q)
    # The setpoint changed from outside (a step's array edited in place, reset): no stale cache.
    general = make_resolver("gradient_projection", m, make_objective("manipulability"), gain=2.0)
    general.fast_path = False
    general.reset(res.q.copy())
    general.qd = res.qd.copy()
    res.q[3] += 0.01
    general.q[3] += 0.01
    for s in samples[:3]:
        np.testing.assert_allclose(res.step(s, DT).q, general.step(s, DT).q, rtol=0, atol=1e-13)


# The optimum resolver's fused finish (indices, rates and limits of a serial chain in the
# compiled serial_kernels.finish) against the base class's numpy finish.

@pytest.mark.parametrize("case", ["plain", "speed_limits", "condition_limit", "other_objective"])
@pytest.mark.parametrize("n", [3, 4, 5])
def test_optimum_fused_finish_equals_the_base_class(n, case, monkeypatch):
    from redlink.redundancy import optimum
    calls = []
    kernel = optimum.sk.finish
    monkeypatch.setattr(optimum.sk, "finish", lambda *a: calls.append(1) or kernel(*a))
    mech = {"speed_limits": {"qd_max": [0.05] + [0.5] * (n - 1)}}.get(case, {})
    m = make_mechanism("uniform", n=n, reach=0.5, **mech)
    params = {"condition_limit": {"condition_limit": 3.0}}.get(case, {})
    objective = "joint_limit_margin" if case == "other_objective" else "posture_manipulability"
    q0 = np.full(n, 0.5 * math.pi / n) + 0.02
    for posture in (False, True):
        fused = make_resolver("optimum", m, make_objective(objective), **params)
        general = make_resolver("optimum", m, make_objective(objective), **params)
        general.fused_finish = False
        fused.reset(q0)
        general.reset(q0)
        before = len(calls)
        statuses = _assert_same_steps(fused, general, _wavy_path(m, q0, 120, posture, amplitude=2.0))
        assert len(calls) - before == statuses.count(ResolverStatus.OK) + statuses.count(ResolverStatus.AT_LIMIT) \
            + statuses.count(ResolverStatus.NEAR_SINGULAR) > 0
        want = {"speed_limits": ResolverStatus.AT_LIMIT,
                "condition_limit": ResolverStatus.NEAR_SINGULAR}.get(case, ResolverStatus.OK)
        assert want in statuses, statuses


def test_a_change_of_the_task_between_targets_is_blended_not_jumped():
    """A standing stack holds the lecture's 4R arm with its posture part of the task, then a
    goal frees the posture: the optimum of the freed task lies far along the self-motion
    (the last joint jumped 0.28 rad in one period, 277 rad/s, on a real stack). With the
    scenario's resolver.blend_time the change is blended like a run-time change: every
    period's step stays small, and the blend ends on the free task's own solution."""
    from redlink import scenario as sc
    from redlink.config import load_scenario
    from redlink.trajectory import CartesianSample

    cfg = load_scenario("lecture_4r_B_posture")
    mech = sc.build_mechanism(cfg)
    q0, _ = sc.initial_state(cfg, mech, sc.build_trajectory(cfg))
    x, y, phi = sc.end_effector_pose(mech, q0)
    dt = cfg["sim.dt"]

    def run(blend: float) -> np.ndarray:
        r = sc.build_resolver(cfg, mech)
        r.task_blend_time = blend
        r.reset(q0)
        qs = []
        for k in range(600):
            held = k < 100
            t = CartesianSample(t=k * dt, x=np.array([x, y]), xd=np.zeros(2), xdd=np.zeros(2), phi=phi if held else 0.0,
                                phi_specified=held, index=k)
            qs.append(r.resolve(t, dt).q)
        return np.array(qs)

    at_once, blended = run(0.0), run(cfg["resolver.blend_time"])
    jump = np.abs(np.diff(at_once, axis=0)).max()
    step = np.abs(np.diff(blended, axis=0)).max()
    assert jump > 0.1, jump                        # the trial: the free task's optimum is elsewhere
    assert step < 0.1 * jump, (step, jump)
    np.testing.assert_allclose(blended[-1], at_once[-1], atol=1e-6)   # then the free task's own solution


def test_a_held_target_at_rest_is_answered_without_a_solve():
    """hold_at_rest (a standing stack's resolver): the same target at rest, period after
    period, gets the setpoint at rest again without a solve, equal to what solving gives;
    a moving target, a change of target, a run-time change or a reset solve again; and
    without hold_at_rest nothing changes."""
    from redlink import scenario as sc
    from redlink.config import load_scenario
    from redlink.trajectory import CartesianSample
    cfg = load_scenario("lecture_4r_B_posture")
    mech = sc.build_mechanism(cfg)
    q0, _ = sc.initial_state(cfg, mech, sc.build_trajectory(cfg))
    x, y, phi = sc.end_effector_pose(mech, q0)

    def target(k, dx=0.0):
        return CartesianSample(t=k * 1e-3, x=np.array([x + dx, y]), xd=np.zeros(2), xdd=np.zeros(2), phi=phi,
                               phi_specified=True, index=k)

    def run(hold):
        r = sc.build_resolver(cfg, mech)
        r.reset(q0)
        r.hold_at_rest = hold
        calls = []
        inner = r._resolve
        r._resolve = lambda t, dt: calls.append(t.index) or inner(t, dt)
        out = [r.resolve(target(k, 0.0 if k < 20 else 1e-3), 1e-3) for k in range(40)]
        return r, out, calls
    r, held, calls = run(True)
    _, solved, every = run(False)
    assert every == list(range(40))
    # Solved until the setpoint is at rest, then only again at the new point (once it is at
    # rest to REST_RATE there: solving on, the simplex jitters at ~1e-5 rad/s).
    assert calls[:2] == [0, 20] and len(calls) < 10, calls
    for a, b in zip(held, solved):
        assert a.status == b.status and np.allclose(a.q, b.q, atol=1e-6), (a.index, a.q - b.q)
    assert held[10].solve_time == 0.0 and held[10].index == 10 and not held[10].qd.any()
    assert not held[-1].qd.any() and not held[-1].qdd.any() and np.abs(solved[-1].qd).max() > 0
    # A run-time change (another objective) solves again, as does a reset.
    before = len(calls)
    r.set_objective(sc.build_objective({**cfg, "resolver.objective": "manipulability"}))
    r.resolve(target(40, 1e-3), 1e-3)
    assert len(calls) == before + 1
