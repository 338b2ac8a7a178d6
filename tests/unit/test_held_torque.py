"""What a held torque leaves uncancelled (issue 16): the mode map of
redlink.control.stability, and the uniform 200-link arm that diverged on trajectory B over
1 s with the model evaluated at the sample and finishes with it at the middle of the hold.

The mechanism, measured (bench/hyper_stability.py): along the path the light links buckle
under the chain's acceleration, a real eigenvalue a of ∂q̈/∂q at the held torque with
a·dt > 2 kd; the mode map's period radius then exceeds 1 and agrees with the radius of
the whole linearised loop (controller + RK4 plant) by finite differences.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.control import ComputedTorqueController
from redlink.control.stability import (closed_loop_matrix, held_torque_mode_map, held_torque_modes,
                                       held_torque_radius, spectral_radius)
from redlink.dynamics.backends import make_dynamics
from redlink.mechanisms import make_mechanism
from redlink.runner import run, summary
from redlink.validation import ParameterError

DT = 1e-3
WN = 30.0
KP, KD = WN * WN, 2.0 * WN


# ------------------------------------------------------------------ the mode map
@pytest.mark.parametrize("hold_point", ["sample", "midpoint"])
def test_without_curvature_the_map_is_the_double_integrators(hold_point):
    assert np.allclose(held_torque_mode_map(0.0, KP, KD, DT, hold_point), closed_loop_matrix(KP, KD, DT),
                       rtol=0, atol=1e-15)


def _integrate_mode(a: float, y0: float, yd0: float, hold_point: str, substeps: int = 2000):
    """One period of ÿ = a (y − y_e) + u_k by RK4 with fine steps (the map's reference)."""
    u = -KP * y0 - KD * yd0
    y_e = y0 + (0.5 * DT * yd0 + DT * DT / 8.0 * u if hold_point == "midpoint" else 0.0)
    h = DT / substeps
    y, yd = y0, yd0

    def f(y, yd):
        return yd, a * (y - y_e) + u

    for _ in range(substeps):
        k1 = f(y, yd)
        k2 = f(y + 0.5 * h * k1[0], yd + 0.5 * h * k1[1])
        k3 = f(y + 0.5 * h * k2[0], yd + 0.5 * h * k2[1])
        k4 = f(y + h * k3[0], yd + h * k3[1])
        y += h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        yd += h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return y, yd


@pytest.mark.parametrize("hold_point", ["sample", "midpoint"])
@pytest.mark.parametrize("a", [3.3e5, -2.2e6, 1.0])
def test_the_map_is_the_exact_period_of_the_mode(a, hold_point):
    P = held_torque_mode_map(a, KP, KD, DT, hold_point)
    for y0, yd0 in ((1e-3, 0.0), (0.0, 0.1), (2e-3, -0.05)):
        y1, yd1 = _integrate_mode(a, y0, yd0, hold_point)
        predicted = P @ np.array([y0, yd0])
        assert predicted[0] == pytest.approx(y1, rel=1e-9, abs=1e-15)
        assert predicted[1] == pytest.approx(yd1, rel=1e-9, abs=1e-12)


def test_the_stated_bounds():
    """docs: at the sample a buckling mode needs a·dt < 2 kd (z = √a·dt < √(2 kd dt) = 0.35
    at ω_n = 30 rad/s, dt = 1 ms); at the middle of the hold √a·dt < 2.4; tension waves
    ω·dt < π at the middle of the hold."""
    z_sample = math.sqrt(2.0 * KD * DT)
    assert held_torque_radius([(0.95 * z_sample / DT) ** 2], KP, KD, DT, "sample")[0] < 1.0
    assert held_torque_radius([(1.05 * z_sample / DT) ** 2], KP, KD, DT, "sample")[0] > 1.0
    assert held_torque_radius([(2.35 / DT) ** 2], KP, KD, DT, "midpoint")[0] < 1.0
    assert held_torque_radius([(2.45 / DT) ** 2], KP, KD, DT, "midpoint")[0] > 1.0
    assert held_torque_radius([-(3.1 / DT) ** 2], KP, KD, DT, "midpoint")[0] < 1.0
    assert held_torque_radius([-(3.2 / DT) ** 2], KP, KD, DT, "midpoint")[0] > 1.0
    # A mode so fast its map overflows is unstable, not an error.
    assert held_torque_radius([1e12 / DT ** 2], KP, KD, DT, "midpoint")[0] == math.inf


def test_hold_point_is_checked_and_needs_a_period_to_matter():
    arm = make_mechanism("3R")
    with pytest.raises(ParameterError, match="controller.hold_point"):
        ComputedTorqueController(arm, omega_n=WN, dt=DT, hold_point="end")
    q, qd, v = np.array([0.3, 0.5, -0.4]), np.array([1.0, -2.0, 0.5]), np.array([3.0, 1.0, -2.0])
    no_period = ComputedTorqueController(arm, omega_n=WN).compute(q, qd, q, qd, v)
    at_sample = ComputedTorqueController(arm, omega_n=WN, dt=DT, hold_point="sample").compute(q, qd, q, qd, v)
    midpoint = ComputedTorqueController(arm, omega_n=WN, dt=DT).compute(q, qd, q, qd, v)
    model = make_dynamics(arm, "numpy")
    assert np.allclose(no_period.tau, at_sample.tau, rtol=1e-12, atol=1e-14)
    h = DT / 2
    expected = model.inverse_dynamics(q + h * qd + 0.5 * h * h * v, qd + h * v, v)
    assert np.allclose(midpoint.tau, expected, rtol=1e-10, atol=1e-14)
    assert not np.allclose(midpoint.tau, at_sample.tau, rtol=1e-6, atol=0)
    # The scenario's controller: the hold given alone (the gains are the config's to check).
    held = ComputedTorqueController(arm, omega_n=WN, hold_time=DT).compute(q, qd, q, qd, v)
    assert np.array_equal(held.tau, midpoint.tau)


# ---------------------------------------------------------- the 200-link arm
N = 200


def _scenario(hold_point: str, q0=None) -> dict:
    over = {"mechanism.preset": "uniform", "mechanism.n": N, "mechanism.reach": 0.5,
            "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 1.0,
            "trajectory.hold": 0.0, "resolver.method": "gradient_projection",
            "resolver.objective": "manipulability", "resolver.gain": 5.0, "controller.omega_n": WN,
            "controller.hold_point": hold_point}
    if q0 is not None:
        over["sim.q0"] = [float(v) for v in q0]
    return load_scenario("lecture_4r_B", over)


@pytest.fixture(scope="module")
def runs():
    cfg = _scenario("midpoint")
    q0, _ = sc.initial_state(cfg, sc.build_mechanism(cfg), sc.build_trajectory(cfg))
    return {hp: (_scenario(hp, q0), run(_scenario(hp, q0))) for hp in ("sample", "midpoint")}


def test_uniform200_finishes_trajectory_b_over_1s(runs):
    """The issue's case through redlink.runner (redlink simulate): every period, within
    0.5 mm of the path (measured 0.14 mm) and joint speeds within 1.2× the reference's."""
    _, result = runs["midpoint"]
    s = summary(result)
    assert result.ok, result.reason
    assert s["steps"] == 1000
    assert s["tracking_error_max_m"] < 5e-4, s
    assert np.abs(result.qd).max() < 1.2 * np.abs(result.qd_des).max()


def test_uniform200_at_the_sample_diverges(runs):
    """The law before issue 16 (the model at the sample) on the same run: the plant
    diverges mid-path while the reference's joint speeds stay below 0.8 rad/s."""
    cfg, result = runs["sample"]
    assert not result.ok
    assert "NaN" in result.reason or "infinite" in result.reason or "speed" in result.reason, result.reason
    assert 0.3 < result.steps * cfg["sim.dt"] < 0.7
    assert np.abs(result.qd_des).max() < 0.8


def _period_radius(cfg, mechanism, q, qd, setpoint, eps=1e-8) -> float:
    controller = sc.build_controller(cfg, mechanism)
    model = make_dynamics(mechanism, "compiled")
    n = mechanism.n

    def period(x):
        tau = controller.compute(x[:n], x[n:], *setpoint).tau
        return np.concatenate(model.rk4_step(x[:n], x[n:], tau, cfg["sim.dt"]))

    return spectral_radius(period, np.concatenate((q, qd)), eps)


def test_the_mechanism_is_a_buckling_mode_the_sampled_law_cannot_hold(runs):
    """At t = 0.35 s of the run at the sample: a real mode of ∂q̈/∂q with a·dt > 2 kd;
    the mode map predicts the loop's period radius (> 1 at the sample, < 1 at the middle of
    the hold) and the whole linearised loop measures the same."""
    cfg, result = runs["sample"]
    mech = sc.build_mechanism(cfg)
    k = 350
    q, qd, tau = result.q[k], result.qd[k], result.tau[k]
    modes = held_torque_modes(make_dynamics(mech, "compiled"), q, qd, tau)
    buckling = modes[np.argmax(modes.real)]
    assert abs(buckling.imag) < 1e-6 * abs(buckling.real)
    assert buckling.real * DT > 2.0 * KD                  # the sampled law's condition broken
    assert math.sqrt(buckling.real) * DT < 2.4            # the midpoint's holds
    setpoint = (result.q_des[k], result.qd_des[k], result.qdd_des[k])
    predicted = held_torque_radius(modes, KP, KD, DT, "sample")[0]
    measured = _period_radius(cfg, mech, q, qd, setpoint)
    assert predicted > 1.1 and measured == pytest.approx(predicted, rel=0.01)
    midpoint_cfg, _ = runs["midpoint"]
    assert held_torque_radius(modes, KP, KD, DT, "midpoint")[0] < 1.0
    assert _period_radius(midpoint_cfg, mech, q, qd, setpoint) < 1.0
