"""redlink.goals: a goal request becomes a checked plan, or a reason a person can act on."""

import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.goals import (GoalLimits, GoalRequest, MotionPlan, check_reachable, first_unreachable, hold_sample,
                           plan_goal)
from redlink.trajectory import StopScaling
from redlink.validation import ParameterError

DT = 0.001


@pytest.fixture(scope="module")
def arm():
    cfg = load_scenario("lecture_4r_B")
    mech = sc.build_mechanism(cfg)
    q0, _ = sc.initial_state(cfg, mech, sc.build_trajectory(cfg))
    x, y, phi = sc.end_effector_pose(mech, q0)
    return cfg, mech, q0, hold_sample([x, y], phi, False)


def limits(cfg, **changes):
    return GoalLimits(**{**GoalLimits.from_config(cfg).__dict__, **changes})


def samples(plan: MotionPlan):
    n = int(math.ceil(plan.duration / DT - 1e-9)) + 1   # as the path server: the last one at rest
    return [plan.sample(k * DT, index=k) for k in range(n)]


def largest_steps(targets):
    """Largest change between consecutive targets of x, ẋ, ẍ (m, m/s, m/s²)."""
    x = np.array([t.x for t in targets])
    v = np.array([t.xd for t in targets])
    a = np.array([t.xdd for t in targets])
    return tuple(float(np.max(np.hypot(*np.diff(s, axis=0).T))) for s in (x, v, a))


def test_a_line_from_the_current_end_effector_goes_rest_to_rest(arm):
    cfg, _, _, start = arm
    plan = plan_goal(GoalRequest(kind="line", points=[0.3, 0.1], duration=2.0), start, limits(cfg))
    assert [s.role for s in plan.segments] == ["path"]
    first, last = plan.sample(0.0), plan.end()
    assert np.allclose(first.x, start.x) and np.allclose(last.x, [0.3, 0.1])
    assert np.allclose(first.xd, 0) and np.allclose(last.xd, 0) and last.final
    assert plan.progress(1.0) == pytest.approx(0.5)


@pytest.mark.parametrize("request_, field", [
    (dict(kind="line", points=[math.nan, 0.1], duration=2.0), "points[0]"),
    (dict(kind="line", points=[0.3, math.inf], duration=2.0), "points[1]"),
    (dict(kind="polyline", points=[], duration=2.0), "points"),
    (dict(kind="polyline", points=[0.2, 0.1, 0.2, 0.1], duration=2.0), "points[1]"),
    (dict(kind="line", points=[0.3, 0.1], duration=math.nan), "duration"),
    (dict(kind="line", points=[0.3, 0.1], duration=1e4), "duration"),
    (dict(kind="line", points=[0.3, 0.1]), "duration"),
    (dict(kind="lecture", lecture="F", duration=4.0), "lecture"),
    (dict(kind="spiral", duration=4.0), "kind"),
    (dict(kind="line", points=[0.3, 0.1], duration=2.0, scaling="cubic"), "scaling"),
    (dict(kind="line", points=[0.3, 0.1], duration=2.0, posture="tilted"), "posture"),
    (dict(kind="arc", center=[0.25, 0.0], radius=0.0, end_angle=1.0, duration=2.0), "radius"),
])
def test_bad_input_gets_one_line_naming_the_field(arm, request_, field):
    cfg, _, _, start = arm
    with pytest.raises(ParameterError) as err:
        plan_goal(GoalRequest(**request_), start, limits(cfg))
    assert err.value.name == field
    assert "\n" not in str(err.value) and "expected" in str(err.value)


def test_too_fast_a_goal_is_told_the_shortest_duration_that_passes(arm):
    cfg, _, _, start = arm
    lim = limits(cfg, speed_max=0.5)
    with pytest.raises(ParameterError) as err:
        plan_goal(GoalRequest(kind="lecture", lecture="B", duration=1.0), start, lim)
    assert err.value.name == "duration" and "goals.speed_max" in str(err.value)
    shortest = float(str(err.value).split("at least ")[1].split(" s")[0])
    plan_goal(GoalRequest(kind="lecture", lecture="B", duration=shortest * 1.001), start, lim)


def test_peak_speed_sets_the_duration(arm):
    cfg, _, _, start = arm
    plan = plan_goal(GoalRequest(kind="lecture", lecture="B", peak_speed=0.2), start, limits(cfg))
    v = max(float(np.hypot(*s.xd)) for s in samples(plan))
    assert v == pytest.approx(0.2, rel=1e-3)


def test_a_far_start_gets_a_continuous_approach_or_is_rejected(arm):
    cfg, _, _, start = arm
    req = GoalRequest(kind="line", points=[0.3, -0.1, 0.3, 0.1], duration=1.0)
    plan = plan_goal(req, start, limits(cfg))
    assert [s.role for s in plan.segments] == ["approach", "path"]
    targets = samples(plan)
    assert np.allclose(targets[0].x, start.x) and np.allclose(targets[-1].x, [0.3, 0.1])
    dx, dv, da = largest_steps(targets)
    lim = limits(cfg)
    assert dx <= lim.speed_max * DT and dv <= lim.acceleration_max * DT
    assert max(float(np.hypot(*t.xd)) for t in targets[: int(plan.segments[0].t1 / DT)]) <= lim.approach_speed + 1e-9
    with pytest.raises(ParameterError) as err:
        plan_goal(req, start, limits(cfg, start_policy="reject"))
    assert err.value.name == "start" and "goals.start_tolerance" in str(err.value)


def test_the_first_unreachable_point_is_named(arm):
    cfg, mech, q0, start = arm
    resolver = sc.build_resolver(cfg, mech)
    plan = plan_goal(GoalRequest(kind="line", points=[0.6, 0.1], duration=2.0), start, limits(cfg))
    found = first_unreachable(plan, resolver, q0, 100)
    assert found is not None
    i, target, why = found
    assert 0 < i < 100 and float(np.hypot(*target.x)) > mech.reach - 0.01
    with pytest.raises(ParameterError) as err:
        check_reachable(plan, resolver, q0, 100)
    assert "cannot be reached" in str(err.value) and f"sample {i}" in str(err.value)
    # The stack's resolver is untouched by the check; a reachable plan passes.
    assert resolver.q is None
    check_reachable(plan_goal(GoalRequest(kind="lecture", lecture="B", duration=4.0), start, limits(cfg)),
                    resolver, q0, 100)


def test_stop_scaling_meets_its_ends():
    s = StopScaling(0.4, 0.5, -0.2, 1.0)
    assert s(0.0) == (0.4, 0.5, -0.2)
    assert s(1.0) == (pytest.approx(0.4 + 0.25 - 0.2 / 12), 0.0, 0.0)
    eps = 1e-7
    for t in (eps, 1 - eps):
        np.testing.assert_allclose(s(t), s(0.0) if t < 0.5 else s(1.0), atol=1e-5)
    sd = [s(t)[1] for t in np.linspace(0, 1, 201)]
    assert min(sd) >= -1e-12          # comes to rest without going back


@pytest.mark.parametrize("at", [0.2, 0.5, 0.6, 0.8])
def test_cancel_comes_to_rest_along_the_path_without_a_step(arm, at):
    cfg, _, _, start = arm
    plan = plan_goal(GoalRequest(kind="lecture", lecture="B", duration=4.0), start, limits(cfg))
    t = at * plan.duration
    stop = plan.stop(t, limits(cfg).acceleration_max)
    if at < 0.8:   # before the end's own deceleration: it stops short of the end
        assert stop.end().x[1] < 0.407 - 1e-3
    before, after = plan.sample(t), stop.sample(0.0)
    for a, b in ((before.x, after.x), (before.xd, after.xd), (before.xdd, after.xdd)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    targets = samples(stop)
    assert np.allclose(targets[-1].xd, 0) and np.allclose(targets[-1].xdd, 0)
    assert np.allclose([tt.x[0] for tt in targets], 0.144)       # on the lecture's line B
    ys = [tt.x[1] for tt in targets]
    assert all(b >= a - 1e-12 for a, b in zip(ys, ys[1:]))       # no turning back
    dx, dv, da = largest_steps([plan.sample(t - DT)] + targets)
    assert da <= 0.05        # m/s² per period: the acceleration is continuous


def test_a_preempting_goal_starts_after_the_old_goal_stops(arm):
    cfg, _, _, start = arm
    old = plan_goal(GoalRequest(kind="lecture", lecture="B", duration=4.0), start, limits(cfg))
    stop = old.stop(1.5)
    rest = stop.end()
    new = plan_goal(GoalRequest(kind="line", points=[0.3, 0.1], duration=2.0),
                    hold_sample(rest.x, rest.phi, rest.phi_specified), limits(cfg), before=stop)
    assert [s.role for s in new.segments] == ["stop", "path"]
    targets = [old.sample(1.5 - DT)] + samples(new)
    dx, dv, da = largest_steps(targets)
    assert dx <= 2.0 * DT and dv <= 20.0 * DT and da <= 0.05
    assert new.progress(stop.duration / 2) == 0.0 and np.allclose(new.end().x, [0.3, 0.1])


def test_a_goals_objective_is_checked_and_the_reachability_check_uses_it(arm):
    """A goal's ``objective`` names a registered objective defined for the arm (else the
    field, the value and the names allowed); the reachability check's resolver copy then
    optimises it (its setpoints differ from the stack's objective's), and the stack's
    resolver is untouched."""
    from redlink.goals import first_unreachable, goal_objective
    cfg, mech, q0, start = arm
    with pytest.raises(ParameterError) as err:
        goal_objective("no_such_objective", cfg, mech)
    assert err.value.name == "objective" and "manipulability" in str(err.value), str(err.value)
    objective = goal_objective("manipulability", cfg, mech)
    assert objective.name == "manipulability" != cfg["resolver.objective"]
    resolver = sc.build_resolver(cfg, mech)
    plan = plan_goal(GoalRequest(kind="line", points=[0.3, 0.1], duration=2.0, objective="manipulability"), start,
                     limits(cfg))
    assert first_unreachable(plan, resolver, q0, 20, objective) is None
    assert resolver.objective.name == cfg["resolver.objective"]
    import copy

    def end_q(obj):
        probe = copy.deepcopy(resolver)
        if obj is not None:
            probe.set_objective(obj)
        probe.reset(q0)
        for i in range(50):
            step = probe.step(plan.sample(i * 0.04, index=i), 0.04)
        return step.q
    assert not np.allclose(end_q(objective), end_q(None), atol=1e-6)


# ------------------------------------------------------------------ streaming
def _follow(commands, steps, dt=0.001, timeout=0.1, **caps):
    """Run a StreamFollower from a hold at (0.3, 0) with commands {step: (x, y, phi, specified)}."""
    from redlink.goals import StreamFollower, hold_sample
    limits = dict(speed_max=0.5, acceleration_max=5.0, posture_rate_max=1.0, posture_acceleration_max=10.0)
    limits.update(caps)
    f = StreamFollower(dt, timeout, 10.0, **limits)
    hold = hold_sample([0.3, 0.0], 0.2, True)
    out = []
    for k in range(steps):
        if k in commands:
            x, y, phi, spec = commands[k]
            f.command([x, y], phi, spec, k * dt, hold, 0.7)
        s, fired = f.sample((k + 1) * dt, k + 1)
        out.append((s, fired, f.active))
    return f, out


def test_a_stream_is_followed_within_its_caps_without_overshoot():
    """Far commands saturate the speed and the acceleration (never beyond them, and the
    velocity changes by at most a_max·dt a period: no step); a near one, unsaturated,
    is approached by the critically damped filter without overshoot."""
    f, out = _follow({k: (0.6, 0.3, 0.2, True) for k in range(0, 2000, 20)}, 2000)
    v = np.array([s.xd for s, _, _ in out])
    a = np.array([s.xdd for s, _, _ in out])
    assert np.hypot(*v.T).max() == pytest.approx(0.5, rel=1e-9)       # reached the cap, never above it
    assert np.hypot(*a.T).max() <= 5.0 + 1e-9
    assert np.hypot(*np.diff(np.vstack([np.zeros(2), v]), axis=0).T).max() <= 5.0 * 0.001 + 1e-12
    _, near = _follow({k: (0.301, 0.0, 0.2, True) for k in range(0, 3000, 20)}, 3000)
    x = np.array([s.x[0] for s, _, _ in near])
    assert x.max() <= 0.301 + 1e-12 and x[-1] == pytest.approx(0.301, abs=1e-9)
    assert np.all(np.diff(x) >= -1e-15)                                 # monotone: no overshoot


def test_the_watchdog_brings_a_stale_stream_to_rest_once():
    """Commands stop at step 480: from timeout after the last one the reference decelerates
    to rest within the acceleration cap (the watchdog fires once), then the follower is
    inactive and its last target is at rest."""
    f, out = _follow({k: (0.6, 0.3, 0.2, True) for k in range(0, 500, 20)}, 1500)
    fired = [k + 1 for k, (_, hit, _) in enumerate(out) if hit]
    assert fired == [481 + 100]                        # last command at 480 ms, timeout 100 ms: stale after
    stop = next(k for k, (_, _, active) in enumerate(out) if not active)
    assert stop >= fired[0] - 1
    s = out[stop][0]
    assert np.all(s.xd == 0.0) and not f.active
    a = np.array([s.xdd for s, _, _ in out])
    assert np.hypot(*a.T).max() <= 5.0 + 1e-9


def test_a_posture_joining_the_stream_starts_from_the_arms_posture():
    """A stream that starts free and then specifies its posture: φ starts from the arm's
    measured posture (0.7 here), not from the hold's, and moves within its rate cap."""
    commands = {0: (0.3, 0.0, 0.0, False), 100: (0.3, 0.0, 1.5, True)}
    commands.update({k: (0.3, 0.0, 1.5, True) for k in range(120, 2000, 20)})
    _, out = _follow(commands, 2000)
    assert not out[50][0].phi_specified and out[150][0].phi_specified
    assert out[100][0].phi == pytest.approx(0.7, abs=1e-3)
    w = np.array([s.phid for s, _, _ in out])
    assert np.abs(w).max() <= 1.0 + 1e-12 and out[-1][0].phi == pytest.approx(1.5, abs=1e-3)
