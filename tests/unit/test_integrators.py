"""Fixed-step integrators: observed order against an adaptive reference, registry, inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redlink.dynamics import (INTEGRATORS, TwoLinkDynamics, integrate_fixed, integrate_reference,
                              mechanical_ode, report_chain, rk4_step, semi_implicit_euler_step)
from redlink.validation import ParameterError, UnknownNameError

T_END = 1.0


@pytest.fixture(scope="module")
def two_link():
    """The report's arm (mu = 0.5, g = 0 as in the report) under a constant torque.

    (A gravity swing over 1 s reaches the asymptotic RK4 regime only below dt ~ 2 ms;
    without gravity the observed orders are 4.36, 4.25, 4.15, 4.08 from dt = 40 ms down.)
    """
    model = TwoLinkDynamics(report_chain(0.5, gravity=0.0))
    tau = np.array([1.0, -0.5])
    q0, qd0 = np.array([0.3, 0.8]), np.array([0.5, -0.4])
    accel = lambda q, qd: model.forward_dynamics(q, qd, tau)  # noqa: E731
    ref = integrate_reference(mechanical_ode(accel), (0.0, T_END), np.concatenate((q0, qd0)),
                              rtol=1e-13, atol=1e-13, t_eval=[T_END])
    return accel, q0, qd0, ref.y[:, -1]


def _errors(method, two_link, dts):
    accel, q0, qd0, x_ref = two_link
    out = []
    for dt in dts:
        steps = round(T_END / dt)
        qs, qds = integrate_fixed(method, accel, q0, qd0, dt, steps)
        out.append(float(np.max(np.abs(np.concatenate((qs[-1], qds[-1])) - x_ref))))
    return out


def test_rk4_is_fourth_order(two_link):
    e = _errors("rk4", two_link, [0.01, 0.005, 0.0025])
    orders = [math.log2(e[0] / e[1]), math.log2(e[1] / e[2])]
    assert all(3.7 <= p <= 4.3 for p in orders), (e, orders)
    assert e[2] > 1e-11  # well above the reference's own error


def test_semi_implicit_euler_is_first_order(two_link):
    e = _errors("semi_implicit_euler", two_link, [0.004, 0.002, 0.001])
    orders = [math.log2(e[0] / e[1]), math.log2(e[1] / e[2])]
    assert all(0.8 <= p <= 1.2 for p in orders), (e, orders)


def test_semi_implicit_euler_energy_bounded_on_oscillator():
    """Symplectic: on q'' = -q its energy error stays O(dt) for 1000 periods (no drift)."""
    accel = lambda q, qd: -q  # noqa: E731
    qs, qds = integrate_fixed(semi_implicit_euler_step, accel, [1.0], [0.0], 0.1, 63000)
    energy = 0.5 * (qs[:, 0] ** 2 + qds[:, 0] ** 2)
    assert np.max(np.abs(energy - 0.5)) < 0.06
    # RK4 on the same problem, one step: the textbook exact-series value.
    q1, qd1 = rk4_step(accel, np.array([1.0]), np.array([0.0]), 0.1)
    h = 0.1
    assert q1[0] == pytest.approx(1 - h ** 2 / 2 + h ** 4 / 24, abs=1e-15)
    assert qd1[0] == pytest.approx(-h + h ** 3 / 6, abs=1e-15)


def test_registry_and_orders():
    assert INTEGRATORS.names() == ["rk4", "semi_implicit_euler"]
    assert INTEGRATORS.get("rk4") is rk4_step and rk4_step.order == 4
    assert INTEGRATORS.get("semi_implicit_euler").order == 1
    with pytest.raises(UnknownNameError, match="integrator"):
        INTEGRATORS.get("leapfrog")


def test_integrate_fixed_shapes_and_bad_inputs():
    qs, qds = integrate_fixed("rk4", lambda q, qd: -q, [1.0, 0.0], [0.0, 1.0], 0.01, 5)
    assert qs.shape == qds.shape == (6, 2)
    np.testing.assert_array_equal(qs[0], [1.0, 0.0])
    with pytest.raises(ParameterError, match="dt"):
        integrate_fixed("rk4", lambda q, qd: -q, [1.0], [0.0], -0.1, 5)
    with pytest.raises(ParameterError, match="n_steps"):
        integrate_fixed("rk4", lambda q, qd: -q, [1.0], [0.0], 0.1, -1)
    f = mechanical_ode(lambda q, qd: -q)
    with pytest.raises(ParameterError, match="rtol"):
        integrate_reference(f, (0.0, 1.0), [1.0, 0.0], rtol=0.0)
    with pytest.raises(ParameterError, match="atol"):
        integrate_reference(f, (0.0, 1.0), [1.0, 0.0], atol=float("nan"))
    with pytest.raises(ParameterError, match="t_span"):
        integrate_reference(f, (0.0, float("inf")), [1.0, 0.0])


def test_reference_matches_exact_oscillator():
    f = mechanical_ode(lambda q, qd: -4.0 * q)
    sol = integrate_reference(f, (0.0, 2.0), [1.0, 0.0], rtol=1e-12, atol=1e-12, t_eval=[0.5, 2.0])
    np.testing.assert_allclose(sol.y[0], np.cos(2 * sol.t), atol=1e-10)
    np.testing.assert_allclose(sol.y[1], -2 * np.sin(2 * sol.t), atol=1e-10)
