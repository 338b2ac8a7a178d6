"""Computed-torque control and the first-order demand filter."""

from __future__ import annotations

import numpy as np
import pytest

from redlink.control import DEFAULT_OMEGA_N, ComputedTorqueController, FirstOrderDemandFilter
from redlink.dynamics import DynamicsModel, Plant, report_chain
from redlink.mechanisms import make_mechanism
from redlink.validation import ParameterError


def closed_loop(plant_chain, model_chain, dt, T, omega_n, demand=None, q_des=None):
    """Run plant + controller; return times, errors and the ideal critically damped errors."""
    n = plant_chain.n
    plant = Plant(plant_chain, dt=dt)
    ctl = ComputedTorqueController(model_chain, omega_n=omega_n)
    q0, qd0 = np.linspace(0.3, 0.8, n), np.linspace(0.5, -0.4, n)
    s = plant.reset(q0, qd0)
    ts, errs = [], []
    zero = np.zeros(n)
    for _ in range(round(T / dt)):
        if demand is None:
            out = ctl.compute(s.q, s.qd, q_des, zero, zero)
        else:
            out = ctl.compute(s.q, s.qd, *demand.sample(s.t))
        ts.append(s.t)
        errs.append(out.error)
        s = plant.step(out.tau)
        assert not s.diverged
    ts, errs = np.array(ts)[:, None], np.array(errs)
    e0 = errs[0]
    ed0 = (zero if demand is None else demand.sample(0.0)[1]) - qd0
    ideal = (e0 + (ed0 + omega_n * e0) * ts) * np.exp(-omega_n * ts)
    return ts[:, 0], errs, ideal, s


def _demand(n):
    q0 = np.linspace(0.3, 0.8, n)
    return FirstOrderDemandFilter(q0 + np.linspace(0.5, -0.4, n), tau=0.3, theta_start=q0 + np.linspace(0.2, -0.1, n))


def test_exact_model_gives_critically_damped_error():
    """Constant demand, gravity on: e(t) = (e0 + (ed0 + wn e0) t) exp(-wn t) to 5e-4 rad
    (measured 5e-5 at dt = 1 ms; the rest is the zero-order hold of the torque)."""
    chain = report_chain(0.5, gravity=9.81)
    n = chain.n
    q_des = np.linspace(0.3, 0.8, n) + np.array([0.2, -0.1])
    _, errs, ideal, _ = closed_loop(chain, chain, 1e-3, 2.0, 5.0, q_des=q_des)
    assert np.max(np.abs(errs - ideal)) < 5e-4
    assert np.max(np.abs(errs[-1])) < 1e-3


@pytest.mark.parametrize("preset", ["two_link_report", "4R"])
def test_exact_model_tracks_demand_filter(preset):
    """Moving demand (feed-forward qdd_des): the same error law; the deviation is the torque's
    zero-order hold, so it halves when dt halves."""
    chain = (report_chain(0.5, gravity=9.81) if preset == "two_link_report"
             else make_mechanism("4R", tip_mass=0.2, gravity=9.81))
    dev = []
    for dt in (1e-3, 5e-4):
        _, errs, ideal, _ = closed_loop(chain, chain, dt, 1.5, 5.0, demand=_demand(chain.n))
        dev.append(np.max(np.abs(errs - ideal)))
    assert dev[0] < 1e-2
    assert 1.8 < dev[0] / dev[1] < 2.2


def test_wrong_tip_mass_error_nonzero_and_bounded():
    """Report setting (g = 0), controller model without the tip mass: the error departs from
    the ideal law but stays bounded and settles once the demand does."""
    plant_chain = report_chain(0.5, gravity=0.0)
    model_chain = plant_chain.replace(tip_mass=0.0)
    demand = FirstOrderDemandFilter([1.0, -0.5], tau=0.3, theta_start=[0.5, 0.7])
    _, errs, ideal, _ = closed_loop(plant_chain, model_chain, 1e-3, 3.0, 10.0, demand=demand)
    assert np.max(np.abs(errs - ideal)) > 1e-2     # measured 3.2e-2
    assert np.max(np.abs(errs)) < 0.5               # measured 0.23 (the initial error is 0.2)
    assert np.max(np.abs(errs[-1])) < 5e-3          # measured 1.4e-3


def test_wrong_tip_mass_steady_state_under_gravity():
    """At rest, M_hat kp e + g_hat = g, so e_ss = M_hat^{-1} (g - g_hat) / wn^2."""
    wn = 10.0
    plant_chain = report_chain(0.5, gravity=9.81)
    model_chain = plant_chain.replace(tip_mass=0.0)
    q_des = np.array([0.5, 0.7])
    _, errs, _, s = closed_loop(plant_chain, model_chain, 1e-3, 4.0, wn, q_des=q_des)
    true, model = DynamicsModel(plant_chain), DynamicsModel(model_chain)
    e_ss = np.linalg.solve(model.mass_matrix(s.q), true.gravity_forces(s.q) - model.gravity_forces(s.q)) / wn ** 2
    np.testing.assert_allclose(q_des - s.q, e_ss, atol=1e-5)
    assert np.max(np.abs(e_ss)) > 0.01


def test_control_law_and_gain_rules():
    chain = make_mechanism("3R", tip_mass=0.1, gravity=9.81)
    ctl = ComputedTorqueController(chain, kp=[4.0, 9.0, 16.0])
    np.testing.assert_allclose(ctl.kd, [4.0, 6.0, 8.0])  # critically damped default
    q, qd = np.array([0.1, 0.2, -0.3]), np.array([0.4, -0.1, 0.2])
    q_des, qd_des, qdd_des = np.array([0.2, 0.1, 0.0]), np.array([0.0, 0.3, 0.0]), np.array([1.0, 0.0, -1.0])
    out = ctl.compute(q, qd, q_des, qd_des, qdd_des)
    v = qdd_des + ctl.kd * (qd_des - qd) + ctl.kp * (q_des - q)
    model = DynamicsModel(chain)
    np.testing.assert_allclose(out.v, v, rtol=1e-14)
    np.testing.assert_allclose(out.tau, model.mass_matrix(q) @ v + model.bias_forces(q, qd), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out.error, q_des - q)
    np.testing.assert_allclose(out.error_rate, qd_des - qd)
    assert not out.saturated.any() and out.saturated_joints == []

    default = ComputedTorqueController(chain)
    np.testing.assert_allclose(default.kp, DEFAULT_OMEGA_N ** 2)
    np.testing.assert_allclose(default.kd, 2 * DEFAULT_OMEGA_N)
    default.set_gains(omega_n=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(default.kp, [1.0, 4.0, 9.0])
    np.testing.assert_allclose(default.kd, [2.0, 4.0, 6.0])
    default.set_gains(kd=4.0)
    np.testing.assert_allclose(default.kp, 4.0)
    default.set_gains(kp=1.0, kd=0.5)
    out2 = default.compute(q, qd, q_des)
    np.testing.assert_allclose(out2.v, 0.5 * (0.0 - qd) + 1.0 * (q_des - q))
    # kp / kd override what omega_n implies (the scenario config's rule)
    default.set_gains(omega_n=5.0, kp=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(default.kp, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(default.kd, 10.0)
    default.set_gains(omega_n=5.0, kd=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(default.kp, 25.0)


def test_saturation_clips_and_flags():
    chain = report_chain(0.5).replace(tau_max=[2.0, 1.0])
    ctl = ComputedTorqueController(chain, omega_n=20.0)
    out = ctl.compute([0.0, 0.0], [0.0, 0.0], [1.0, -0.01])
    assert abs(out.tau_unsaturated[0]) > 2.0 and abs(out.tau_unsaturated[1]) > 1.0
    np.testing.assert_array_equal(out.saturated, [True, True])
    np.testing.assert_allclose(out.tau, np.sign(out.tau_unsaturated) * [2.0, 1.0])
    assert out.saturated_joints == [0, 1]
    small = ctl.compute([0.0, 0.0], [0.0, 0.0], [1e-4, 0.0])
    assert not small.saturated.any()
    np.testing.assert_array_equal(small.tau, small.tau_unsaturated)
    # the plant applies (and reports) the clipped torque
    s = Plant(chain).step(out.tau_unsaturated)
    np.testing.assert_allclose(s.tau_applied, out.tau)


def test_controller_bad_inputs_name_the_parameter():
    chain = report_chain(0.5)
    with pytest.raises(ParameterError, match="kp"):
        ComputedTorqueController(chain, kp=-1.0)
    with pytest.raises(ParameterError, match="kd"):
        ComputedTorqueController(chain, kp=1.0, kd=[1.0, -2.0])
    with pytest.raises(ParameterError, match="omega_n"):
        ComputedTorqueController(chain, omega_n=float("nan"))
    with pytest.raises(ParameterError, match="omega_n"):
        ComputedTorqueController(chain, omega_n=-2.0, kp=4.0)
    with pytest.raises(ParameterError, match="kp"):
        ComputedTorqueController(chain, kp=[1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="chain"):
        ComputedTorqueController("two_link")
    ctl = ComputedTorqueController(chain, omega_n=3.0)
    with pytest.raises(ParameterError, match="kp"):
        ctl.set_gains(kp="fast")
    with pytest.raises(ParameterError, match="q"):
        ctl.compute([np.nan, 0.0], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ParameterError, match="qd_des"):
        ctl.compute([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], qd_des=[0.0])
    with pytest.raises(ParameterError, match="qdd_des"):
        ctl.compute([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], qdd_des=[0.0, np.inf])
    np.testing.assert_allclose(ctl.kp, 9.0)  # failed calls left the gains alone


# ------------------------------------------------------------ demand filter
def test_demand_filter_formula_and_derivatives():
    f = FirstOrderDemandFilter([1.0, -0.5, 2.0], tau=0.25, theta_start=[0.1, 0.0, -1.0], t0=0.5)
    h = 1e-6
    for t in (0.5 + 1e-3, 0.6, 0.9, 1.7):
        q, qd, qdd = f.sample(t)
        qp, qdp, _ = f.sample(t + h)
        qm, qdm, _ = f.sample(t - h)
        np.testing.assert_allclose(qd, (qp - qm) / (2 * h), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(qdd, (qdp - qdm) / (2 * h), rtol=1e-6, atol=1e-7)
        s = t - 0.5
        np.testing.assert_allclose(q, f.theta_start + (f.theta_d0 - f.theta_start) * (1 - np.exp(-s / 0.25)))
        # the report's ODE form: tau qd + q = theta_d0
        np.testing.assert_allclose(0.25 * qd + q, f.theta_d0, rtol=1e-14)
    q, qd, qdd = f.sample(0.2)  # before the step: at rest at theta_start
    np.testing.assert_array_equal(q, [0.1, 0.0, -1.0])
    assert not qd.any() and not qdd.any()
    q, qd, qdd = f.sample(0.5)  # at t0: right-hand limits
    np.testing.assert_allclose(qd, (f.theta_d0 - f.theta_start) / 0.25)
    np.testing.assert_allclose(qdd, -(f.theta_d0 - f.theta_start) / 0.25 ** 2)


def test_demand_filter_report_form_and_inputs():
    f = FirstOrderDemandFilter(0.8, tau=0.5)
    q, qd, qdd = f(1.0)
    assert q.shape == (1,)
    assert q[0] == pytest.approx(0.8 * (1 - np.exp(-2.0)))
    assert qd[0] == pytest.approx(0.8 / 0.5 * np.exp(-2.0))
    assert qdd[0] == pytest.approx(-0.8 / 0.25 * np.exp(-2.0))
    assert FirstOrderDemandFilter([1.0, 2.0], tau=1.0, theta_start=0.5).theta_start.tolist() == [0.5, 0.5]
    with pytest.raises(ParameterError, match="tau"):
        FirstOrderDemandFilter(1.0, tau=0.0)
    with pytest.raises(ParameterError, match="theta_d0"):
        FirstOrderDemandFilter([1.0, np.nan], tau=1.0)
    with pytest.raises(ParameterError, match="theta_start"):
        FirstOrderDemandFilter([1.0, 2.0], tau=1.0, theta_start=[0.0, 0.0, 0.0])
    with pytest.raises(ParameterError, match="t"):
        f.sample(float("nan"))
