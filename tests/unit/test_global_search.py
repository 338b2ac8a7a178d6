"""The optimum resolver's global search beyond three free parameters (issue 13): at the
start (−0.05, 0.22) m of the closed_6dof path the former 20 random starts returned
Φ = τ²w = 0.077114 (seed 0) and 0.083344 (seed 1) where 0.084106 is reachable with the
same elbows, branch and joint limits."""

import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.mechanisms import make_mechanism
from redlink.redundancy.optimum import GlobalSearch, OptimumConfigurationResolver, ResolverStatus

#: A configuration found by 200 random starts (the issue's): Φ = 0.0841056.
Q_BETTER = [2.4257623410842983, -1.1414901596944946, -0.04267160840429396, 1.869983159327207, 1.5857483215235462,
            -0.4298073819919175]


@pytest.fixture
def rng():
    return np.random.default_rng(13)


@pytest.fixture(scope="module")
def closed_6dof():
    cfg = load_scenario("closed_6dof_path", {"resolver.method": "optimum", "resolver.mode": "global"})
    mech = sc.build_mechanism(cfg)
    return mech, sc.build_objective(cfg), sc.build_trajectory(cfg).sample(0.0)


def test_the_better_configuration_is_admissible(closed_6dof):
    """The issue's configuration reaches the path start on the declared elbows, branch and limits."""
    mech, obj, start = closed_6dof
    q = np.array(Q_BETTER)
    np.testing.assert_allclose(mech.forward_kinematics(q), start.x, atol=1e-9)
    assert mech.leg_elbows(q) == mech.elbows and mech.within_limits(q)
    assert mech.det_U(q) * mech.branch < 0   # det U keeps the sign −branch
    assert obj.value(mech, q) == pytest.approx(0.0841056, abs=1e-7)


@pytest.mark.parametrize("seed", [0, 1])
def test_closed_6dof_start_is_the_global_optimum_and_says_how_sure(closed_6dof, seed):
    mech, obj, start = closed_6dof
    r = OptimumConfigurationResolver(mech, obj, mode="global", seed=seed)
    step = r.step(start, 0.001)
    assert step.status == ResolverStatus.OK
    assert step.objective_value >= obj.value(mech, np.array(Q_BETTER)) - 1e-9
    report = r.last_search
    assert report.kind == "sobol" and report.starts >= 256 and report.feasible >= r.min_feasible
    assert report.confirmed and report.hits >= 2 and report.best == pytest.approx(step.objective_value, rel=1e-6)
    assert report.runner_up is not None and report.runner_up < report.best
    assert "confirmed" in step.status_text and "NOT" not in step.status_text


def test_global_search_is_deterministic(closed_6dof):
    mech, obj, start = closed_6dof
    a, b = (OptimumConfigurationResolver(mech, obj, mode="global", seed=3).step(start, 0.001) for _ in range(2))
    assert a.q.tobytes() == b.q.tobytes() and a.status_text == b.status_text


def test_closed_chain_float_ik_matches_the_full_method(rng):
    """ClosedChain.ik_small (the search's IK) gives ik_from_redundant's answer."""
    for name, target in (("closed_6dof", (-0.05, 0.22)), ("closed_6dof", (0.08, 0.32)), ("five_bar", (0.02, 0.3))):
        mech = make_mechanism(name)
        agree = 0
        for _ in range(400):
            p = rng.uniform(-math.pi, math.pi, mech.n_ik_params)
            full = mech.ik_from_redundant(*target, p)
            q, excess = mech.ik_small(*target, p.tolist())
            assert (q is not None) == full.ok
            if full.ok:
                np.testing.assert_allclose(q, full.q, atol=1e-12)
                agree += 1
            elif full.reach_max == full.reach_max and "leg" in full.reason:   # a leg's wrist out of reach
                assert excess == pytest.approx(max(full.distance - full.reach_max, full.reach_min - full.distance),
                                               abs=1e-12)
        assert agree > 0


def test_nothing_reachable_is_reported(closed_6dof):
    mech, obj, start = closed_6dof
    r = OptimumConfigurationResolver(mech, obj, mode="global", max_starts=512)
    far = type(start)(t=0.0, x=np.array([1.0, 1.0]), xd=start.xd, xdd=start.xdd, index=0)
    step = r.step(far, 0.001)
    assert step.status == ResolverStatus.UNREACHABLE
    assert r.last_search.best is None and not r.last_search.confirmed
    assert "none reached the target" in r.last_search.text()


def test_up_to_three_free_parameters_the_grid_is_unchanged():
    mech = make_mechanism("5R")
    obj = sc.build_objective(load_scenario("lecture_4r_B", {"mechanism.preset": "5R"}))
    r = OptimumConfigurationResolver(mech, obj, mode="global")
    from redlink.trajectory import CartesianSample
    step = r.step(CartesianSample(t=0.0, x=np.array([0.3, 0.0]), xd=np.zeros(2), xdd=np.zeros(2), index=0), 0.001)
    assert step.status_text == "ok" and r.last_search.kind == "grid" and r.last_search.starts == 12 ** 3


def test_stopping_rule_estimate():
    """Boender–Rinnooy Kan: W(N − 1)/(N − W − 2) optima estimated from W found in N starts."""
    one = GlobalSearch("sobol", 256, 40, 8, 8, 0.1, None, 1, 2, 1e-6)
    assert one.estimated_optima == pytest.approx(7 / 5) and one.complete and one.confirmed
    two = GlobalSearch("sobol", 256, 40, 4, 1, 0.1, 0.09, 2, 2, 1e-6)
    assert two.estimated_optima == math.inf and not two.complete and not two.confirmed
    assert "NOT confirmed" in two.text()
