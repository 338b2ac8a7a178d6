"""The gradient-projection resolver's step-size limit (issue 16: the 1000-link arm at gain 5).

The self-motion ``k dt (I − J⁺J) ∇Φ`` is a gradient step: linearised, the setpoint map
multiplies a deviation along the task manifold's most curved direction by ``1 − k·dt·μ``,
stable while that stays above −1 (redundancy/gradient_projection.py). The measurement
(power iteration) is checked against the dense eigenvalues; the check refuses exactly the
gains whose reference chatters, with the largest stable gain in the message.
"""

from __future__ import annotations

import numpy as np
import pytest

from redlink import runner
from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.control.stability import central_jacobian
from redlink.redundancy.gradient_projection import self_motion_multiplier
from redlink.validation import ParameterError


def uniform(n: int, gain: float, **more) -> dict:
    return load_scenario("lecture_4r_B", {
        "mechanism.preset": "uniform", "mechanism.n": n, "mechanism.reach": 0.5, "resolver.method": "gradient_projection",
        "resolver.objective": "manipulability", "resolver.gain": gain, "trajectory.kind": "lecture",
        "trajectory.name": "B", "trajectory.duration": 1.0, "trajectory.hold": 0.0, **more})


def start(cfg):
    mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
    return mech, traj, sc.initial_state(cfg, mech, traj)[0], traj.sample(0.0, index=0)


@pytest.mark.parametrize("gain", [1000.0, 7000.0])
def test_the_power_iteration_finds_the_dense_dominant_eigenvalue(gain):
    cfg = uniform(20, gain)
    mech, _, q0, target = start(cfg)
    resolver = sc.build_resolver(cfg, mech)
    lam = self_motion_multiplier(resolver, q0, target, cfg["sim.dt"])

    def step(q):
        resolver.reset(q)
        return resolver.step(target, cfg["sim.dt"]).q

    eig = np.linalg.eigvals(central_jacobian(step, q0, 1e-7))
    dominant = eig[np.argmax(np.abs(eig))]
    if gain == 7000.0:      # one eigenvalue below -1 stands out: found to 1e-4
        assert abs(dominant.imag) < 1e-9 and dominant.real < -1.0 and abs(lam - dominant.real) < 1e-4 * abs(dominant)
    else:                   # stable: the eigenvalues crowd below 1 and 60 iterations give one of them
        assert np.abs(eig).max() < 1.0 and min(eig.real) > -1.0 and -1.0 < lam <= abs(dominant) + 1e-6, (lam, eig)


def test_an_unstable_gain_is_refused_naming_the_largest_stable_one():
    with pytest.raises(ParameterError) as err:
        runner.run(uniform(20, 7000.0))
    text = str(err.value)
    assert err.value.name == "resolver.gain" and "below 6.38e+03" in text and "k·dt·μ" in text, text
    mech, _, q0, target = start(uniform(20, 6000.0))
    assert -1.0 < sc.check_self_motion_gain(uniform(20, 6000.0), mech, q0, target) < 1.0


def test_what_the_check_refuses_chatters_and_what_it_takes_does_not(monkeypatch):
    """Past the check (switched off here) the 20-link arm at gain 7000 chatters: its
    reference velocity jumps 15 rad/s between periods; at 5500 it moves smoothly."""
    monkeypatch.setattr(sc, "check_self_motion_gain", lambda *args: None)
    jumps = {}
    for gain in (5500.0, 7000.0):
        result = runner.run(uniform(20, gain, **{"sim.duration": 0.3}))
        jumps[gain] = float(np.abs(np.diff(result.qd_des, axis=0)).max())
    assert jumps[7000.0] > 10.0 and jumps[5500.0] < 0.5, jumps


def test_the_1000_link_arm_takes_2_5_and_refuses_5():
    """The issue's trial: gain 5 on the 1000-link arm; the reference diverged in 15 periods."""
    with pytest.raises(ParameterError) as err:
        runner.run(uniform(1000, 5.0))
    assert err.value.name == "resolver.gain" and "below 2.87" in str(err.value), str(err.value)
    cfg = uniform(1000, 2.5)
    mech, _, q0, target = start(cfg)
    assert abs(sc.check_self_motion_gain(cfg, mech, q0, target)) <= 1.0 + sc.SELF_MOTION_MARGIN


def test_nothing_to_check_for_other_methods_or_no_gain():
    cfg = load_scenario("lecture_4r_B")                  # the optimum method
    mech, _, q0, target = start(cfg)
    assert sc.check_self_motion_gain(cfg, mech, q0, target) is None
    cfg = uniform(20, 0.0)
    mech, _, q0, target = start(cfg)
    assert sc.check_self_motion_gain(cfg, mech, q0, target) is None


def test_a_gain_whose_step_the_resolver_refuses_is_refused_too():
    """Far past the limit the self-motion alone leaves the task and the resolver holds its
    setpoint, which would look like a stable map (λ = 1): the check says so instead."""
    cfg = uniform(20, 50.0, **{"trajectory.duration": 3.0, "sim.duration": 1.0})
    result = runner.run(cfg)
    mech = sc.build_mechanism(cfg)
    q = result.q_des[-1]
    x, y, phi = sc.end_effector_pose(mech, q)
    from redlink.goals import hold_sample
    with pytest.raises(ParameterError) as err:
        sc.check_self_motion_gain(dict(cfg, **{"resolver.gain": 1e5}), mech, q, hold_sample([x, y], phi, False))
    assert "one step of it alone leaves the task" in str(err.value), str(err.value)
