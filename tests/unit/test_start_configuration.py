"""The start configuration of long arms (redlink.redundancy.start, redlink.scenario.initial_state):
the optimum resolver's global search finds no feasible start for a uniform 100-link arm and
stops short of the optimum for a 20-link one; damped least squares then SLSQP under the pose
constraint give a start that reaches the path exactly and is at least as good."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.redundancy import OptimumConfigurationResolver
from redlink.redundancy.start import POSE_TOLERANCE, constrained_optimum, reach_pose


def uniform(n: int, **extra):
    cfg = load_scenario("lecture_4r_B", dict({"mechanism.preset": "uniform", "mechanism.n": n,
                                               "resolver.method": "gradient_projection",
                                               "resolver.objective": "manipulability"}, **extra))
    mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
    return cfg, mech, traj, sc.build_objective(cfg)


def pose_error(mech, q, target):
    p = mech.forward_kinematics(q)
    e = [target[0] - p[0], target[1] - p[1]]
    if len(target) == 3:
        e.append(math.remainder(target[2] - p[2], 2 * math.pi))
    return float(np.linalg.norm(e))


@pytest.mark.parametrize("n, posture", [(100, False), (100, True), (7, False)])
def test_reach_pose_and_constrained_optimum(n, posture):
    _, mech, traj, obj = uniform(n)
    s = traj.sample(0.0)
    target = (s.x[0], s.x[1]) + ((0.3,) if posture else ())
    q_reach = reach_pose(mech, target)
    assert pose_error(mech, q_reach, target) < 1e-12 * mech.reach
    q = constrained_optimum(mech, obj, target)
    assert pose_error(mech, q, target) < POSE_TOLERANCE * mech.reach
    assert np.all(q >= mech.q_min) and np.all(q <= mech.q_max)
    assert obj.value(mech, q) > obj.value(mech, q_reach)      # SLSQP improved on the first reach


def test_unreachable_pose_raises():
    _, mech, _, obj = uniform(100)
    with pytest.raises(ValueError, match="not reached"):
        constrained_optimum(mech, obj, (2.0 * mech.reach, 0.0))


def test_100_links_start_without_sim_q0():
    cfg, mech, traj, obj = uniform(100)
    s = traj.sample(0.0)
    seeker = OptimumConfigurationResolver(mech, obj, mode="global", seed=cfg["resolver.seed"])
    assert not seeker.step(s, cfg["sim.dt"]).has_setpoint       # what needed sim.q0 before
    q0, qd0 = sc.initial_state(cfg, mech, traj)
    assert pose_error(mech, q0, (s.x[0], s.x[1])) < POSE_TOLERANCE * mech.reach
    assert np.array_equal(qd0, np.zeros(100))


def test_random_start_global_search_is_refined():
    cfg, mech, traj, obj = uniform(20)
    s = traj.sample(0.0)
    seeker = OptimumConfigurationResolver(mech, obj, mode="global", seed=cfg["resolver.seed"])
    q_global = seeker.step(s, cfg["sim.dt"]).q
    q0, _ = sc.initial_state(cfg, mech, traj)
    assert pose_error(mech, q0, (s.x[0], s.x[1])) < POSE_TOLERANCE * mech.reach
    assert obj.value(mech, q0) >= obj.value(mech, q_global)
    print(f"20 links: w global search {obj.value(mech, q_global):.4f}, refined {obj.value(mech, q0):.4f}")


def test_grid_search_start_is_unchanged():
    """Up to three free angles the global search is a grid, and the start is its result."""
    cfg = load_scenario("lecture_4r_B")
    mech, traj, obj = sc.build_mechanism(cfg), sc.build_trajectory(cfg), sc.build_objective(cfg)
    seeker = OptimumConfigurationResolver(mech, obj, mode="global", elbow=cfg["resolver.elbow"],
                                          seed=cfg["resolver.seed"])
    q_global = seeker.step(traj.sample(0.0), cfg["sim.dt"]).q
    q0, _ = sc.initial_state(cfg, mech, traj)
    assert np.array_equal(q0, q_global)


@pytest.mark.parametrize("posture", [False, True])
def test_long_arm_start_by_lbfgs_on_the_pose_manifold_matches_slsqp(posture):
    """Beyond LONG_ARM_FREE free angles: no global search, and L-BFGS-B on the pose manifold
    reaches the optimum SLSQP (dense, O(n³) per iteration) finds, to 1e-6."""
    from redlink.redundancy.start import LONG_ARM_FREE, manifold_optimum, optimum_start
    n = LONG_ARM_FREE + 20
    cfg, mech, traj, obj = uniform(n, **({"resolver.objective": "posture_manipulability"} if posture else {}))
    s = traj.sample(0.0)
    target = (s.x[0], s.x[1]) + ((0.3,) if posture else ())
    q_manifold = manifold_optimum(mech, obj, target)
    q_slsqp = constrained_optimum(mech, obj, target)
    assert pose_error(mech, q_manifold, target) < POSE_TOLERANCE * mech.reach
    assert np.all(q_manifold >= mech.q_min) and np.all(q_manifold <= mech.q_max)
    w_m, w_s = obj.value(mech, q_manifold), obj.value(mech, q_slsqp)
    print(f"n = {n}, posture {posture}: w L-BFGS-B {w_m:.8g}, SLSQP {w_s:.8g}, reach {obj.value(mech, reach_pose(mech, target)):.8g}")
    assert w_m == pytest.approx(w_s, rel=1e-6)
    if not posture:
        q0, text = optimum_start(mech, obj, s, cfg["sim.dt"])
        assert "global search skipped" in text and np.array_equal(q0, q_manifold)
