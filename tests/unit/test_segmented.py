"""Segmented resolution (redlink.redundancy.segmented): K segments that know only their own
joints and their neighbours' messages give the central gradient projection's solution."""

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario, validate
from redlink.mechanisms import make_mechanism
from redlink.objectives import make_objective
from redlink.objectives.manipulability import serial_gradient
from redlink.redundancy import GradientProjectionResolver, SegmentedResolver, pseudo_inverse
from redlink.redundancy.segmented import (BaseMessage, LocalExchange, PartialSum, Segment, TipMessage,
                                         kinematics_round, message_from_values, message_values,
                                         segment_blocks)
from redlink.runner import run
from redlink.trajectory import CartesianSample
from redlink.validation import ParameterError

DT = 0.001

#: Trajectory B on a uniform 20-link arm (as bench/bench_hyper.py configures its arms).
UNIFORM20_B = {"mechanism.preset": "uniform", "mechanism.n": 20, "mechanism.reach": 0.5,
               "trajectory.kind": "lecture", "trajectory.name": "B", "trajectory.duration": 4.0,
               "trajectory.hold": 0.0, "resolver.method": "gradient_projection",
               "resolver.objective": "manipulability", "resolver.gain": 5.0, "controller.omega_n": 30.0}


@pytest.fixture(scope="module")
def uniform20():
    """The arm, trajectory B and the start configuration (searched once)."""
    cfg = load_scenario("lecture_4r_B", UNIFORM20_B)
    mech = sc.build_mechanism(cfg)
    traj = sc.build_trajectory(cfg)
    q0, _ = sc.initial_state(cfg, mech, traj)
    return mech, traj, q0


def views_at(resolver, q):
    """The segments' views of one ideal kinematics round with the chain at q."""
    resolver.reset(q)
    segments, last = resolver.exchange.segments, resolver.segment_count - 1
    for seg, b in zip(segments, resolver.blocks):
        seg.q, seg.weights = q[b.start:b.stop].copy(), np.ones(seg.n)
    return [view for view, _ in resolver.exchange.run(0, lambda k, seg, send: kinematics_round(
        seg, k, last, "probe", 0, False, send))]


@pytest.mark.parametrize("posture", [False, True])
@pytest.mark.parametrize("segments", [1, 2, 5, 20])
def test_each_segment_forms_its_block_of_j_and_the_global_gradient_from_messages(uniform20, posture, segments):
    mech = uniform20[0]
    q = np.random.default_rng(segments).normal(0.0, 0.5, mech.n)
    obj = make_objective("posture_manipulability" if posture else "manipulability")
    res = SegmentedResolver(mech, obj, segments=segments)
    views = views_at(res, q)
    J = np.concatenate([v.jacobian for v in views], axis=1)
    np.testing.assert_allclose(J, mech.jacobian(q), atol=1e-14)
    g = np.concatenate([s.objective_gradient(v, posture) for s, v in zip(res.exchange.segments, views)])
    np.testing.assert_allclose(g, serial_gradient(mech.jacobian(q), posture=posture), atol=1e-12)


@pytest.mark.parametrize("posture", [False, True])
@pytest.mark.parametrize("segments", [1, 2, 5])
def test_ideal_exchange_gives_the_central_pseudo_inverse_rates(uniform20, segments, posture):
    """Null-space gain 0, delay 0: q̇ = J⁺ ẋ_d at the segments' own setpoint, to 1e-10."""
    mech, traj, q0 = uniform20
    res = SegmentedResolver(mech, make_objective("manipulability"), segments=segments, gain=0.0)
    res.reset(q0)
    for k in range(0, 2000, 7):
        target = traj.sample(k * DT, index=k)
        if posture:
            target = target.__class__(t=target.t, x=target.x, xd=target.xd, xdd=target.xdd, phi=float(q0.sum()),
                                      phi_specified=True, index=k)
        out = res.step(target, DT)
        J = mech.jacobian_posture(out.q) if posture else mech.jacobian(out.q)
        xd = np.append(target.xd, 0.0) if posture else target.xd
        np.testing.assert_allclose(out.qd, pseudo_inverse(J) @ xd, rtol=0.0, atol=1e-10)
        np.testing.assert_allclose(mech.forward_kinematics(out.q)[:2], target.x, atol=1e-7)   # every 7th target


@pytest.mark.parametrize("objective", ["manipulability", "posture_manipulability"])
@pytest.mark.parametrize("segments", [2, 5])
def test_ideal_exchange_equals_central_gradient_projection_along_the_path(uniform20, segments, objective):
    mech, traj, q0 = uniform20
    obj = make_objective(objective)
    central = GradientProjectionResolver(mech, obj, gain=5.0)
    central.fast_path = False            # the general path (the compiled one is tested equal to it)
    seg = SegmentedResolver(mech, obj, segments=segments, gain=5.0)
    central.reset(q0)
    seg.reset(q0)
    for k in range(400):
        target = traj.sample(k * DT, index=k)
        a, b = central.step(target, DT), seg.step(target, DT)
        np.testing.assert_allclose(b.q, a.q, rtol=0.0, atol=1e-10)
        np.testing.assert_allclose(b.qd, a.qd, rtol=0.0, atol=1e-10)
        np.testing.assert_allclose(b.qdd, a.qdd, rtol=0.0, atol=1e-6)   # differences of q̇ over dt
        assert (b.w, b.w_p, b.status) == (pytest.approx(a.w, abs=1e-12), pytest.approx(a.w_p, abs=1e-12), a.status)
        assert b.null_space_velocity == pytest.approx(a.null_space_velocity, abs=1e-9)


def test_a_locked_joint_is_held_and_the_result_equals_central_gradient_projection(uniform20):
    mech, traj, q0 = uniform20
    obj = make_objective("manipulability")
    central = GradientProjectionResolver(mech, obj, gain=5.0)
    central.fast_path = False
    seg = SegmentedResolver(mech, obj, segments=5, gain=5.0)
    for r in (central, seg):
        r.reset(q0)
        r.set_failed_joints(locked=[3, 11])
    for k in range(300):
        target = traj.sample(k * DT, index=k)
        a, b = central.step(target, DT), seg.step(target, DT)
        np.testing.assert_allclose(b.q, a.q, rtol=0.0, atol=1e-10)
        np.testing.assert_allclose(b.qd, a.qd, rtol=0.0, atol=1e-10)
    assert b.q[[3, 11]] == pytest.approx(q0[[3, 11]], abs=0.0)
    assert b.qd[[3, 11]] == pytest.approx([0.0, 0.0], abs=0.0)


def run_uniform20(q0, **overrides):
    return run(load_scenario("lecture_4r_B", {**UNIFORM20_B, "sim.q0": [float(v) for v in q0], **overrides}))


def test_segmented_run_tracks_trajectory_b_within_the_central_bound(uniform20):
    mech, _, q0 = uniform20
    central = run_uniform20(q0)
    seg = run_uniform20(q0, **{"resolver.method": "segmented", "resolver.segments": 2})
    assert central.ok and seg.ok
    bound = central.tracking_error().max()
    assert seg.tracking_error().max() <= bound * (1.0 + 1e-6)
    np.testing.assert_allclose(seg.w, central.w, atol=1e-9)   # the same optimisation, not just tracking


def test_late_messages_still_track_and_keep_the_objective(uniform20):
    """One period per hop with 5 segments (news from the far end 4 periods old, the
    consistent gradient sum 8): the run finishes, the setpoint stays on the path within
    0.3 mm, the arm within 0.5 mm, and the mean w within 15 % of the central run's
    (measured: 0.12 mm, 0.18 mm, 0.89). A naive late exchange lost the path (0.75 m)."""
    mech, _, q0 = uniform20
    central = run_uniform20(q0)
    late = run_uniform20(q0, **{"resolver.method": "segmented", "resolver.segments": 5, "resolver.segment_delay": 1})
    assert late.ok
    path_error = np.hypot(*(np.array([mech.forward_kinematics(q)[:2] for q in late.q_des]) - late.x_des).T)
    assert path_error.max() < 3e-4
    assert late.tracking_error().max() < 5e-4
    assert np.mean(late.w) / np.mean(central.w) > 0.85


def test_with_late_messages_a_held_setpoint_is_followed_by_a_true_reach_test(uniform20):
    """A segment's joints locked where the plant holds them, 2 mrad each from their
    setpoint (``set_failed_joints`` with the measured angles, as the resolver node does when
    a segment node dies): the chain is 3 mm off the path, more than the late reach test
    allows, and the resolver holds. With views one period per hop old, a held setpoint
    kept the view, its target and the error seen unchanged: the chain held for good, and
    at the path's end it was 0.27 m off. The hold restarts the exchange, whose first period
    is the ideal exchange's (Newton to the target): a few held periods, then on the path."""
    mech, traj, q0 = uniform20
    cfg = load_scenario("lecture_4r_B", {**UNIFORM20_B, "resolver.method": "segmented", "resolver.segments": 3,
                                         "resolver.segment_delay": 1})
    resolver = sc.build_resolver(cfg, mech)
    resolver.reset(q0)
    block = segment_blocks(mech.n, 3)[1]
    statuses, errors = [], []
    for k in range(1000):
        if k == 600:
            measured = resolver.q.copy()
            measured[block.start:block.stop] += 0.002
            resolver.set_failed_joints(locked=list(block), q=measured)
        target = traj.sample(k * DT, index=k)
        statuses.append(int(resolver.resolve(target, DT).status))
        errors.append(float(np.hypot(*(mech.forward_kinematics(resolver.q)[:2] - target.x))))
    held = [k for k, status in enumerate(statuses) if status == 1]
    assert held and held[0] >= 600 and len(held) <= 5, held
    assert max(errors[620:]) < 1e-4, max(errors[620:])
    assert np.all(resolver.q[block.start:block.stop] == measured[block.start:block.stop])


def test_with_late_messages_each_segment_uses_one_period_for_its_view_gradient_and_sum(uniform20, monkeypatch):
    """The projection's sum J g that a segment uses is the whole chain's J ∇w at the very
    period its view describes (what keeps late ascent stable), and that period is
    d·(K − 1) + d·max(k, K − 1 − k) old once the pipeline is full."""
    mech, traj, q0 = uniform20
    K, d = 4, 1
    res = SegmentedResolver(mech, make_objective("manipulability"), segments=K, segment_delay=d, gain=5.0)
    seen = []
    original = LocalExchange.period

    def recording(self, requests):
        replies = original(self, requests)
        seen.append((requests[0].period, [r.view_period for r in replies], [r.task_gradient for r in replies],
                     [r.end_effector for r in replies]))
        return replies
    monkeypatch.setattr(LocalExchange, "period", recording)
    res.reset(q0)
    starts = [q0]                    # the setpoint at the start of each period
    for k in range(40):
        starts.append(res.step(traj.sample(k * DT, index=k), DT).q)
    for now, periods, sums, poses in seen[20:]:
        for k, (period, total, pose) in enumerate(zip(periods, sums, poses)):
            assert now - period == d * (K - 1) + d * max(k, K - 1 - k)
            q = starts[period]
            J = mech.jacobian(q)
            np.testing.assert_allclose(total, J @ serial_gradient(J), rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(pose[:2], mech.forward_kinematics(q)[:2], rtol=0.0, atol=1e-14)


@pytest.mark.parametrize("segments", [0, 21, -3])
def test_segment_count_out_of_range_names_the_parameter_and_what_is_allowed(uniform20, segments):
    mech = uniform20[0]
    with pytest.raises(ParameterError, match=r"resolver\.segments") as err:
        SegmentedResolver(mech, make_objective("manipulability"), segments=segments)
    assert "[1, 20]" in str(err.value) and str(segments) in str(err.value)


def test_segment_parameters_through_the_scenario():
    cfg = validate({**UNIFORM20_B, "resolver.method": "segmented", "resolver.segments": 21})
    with pytest.raises(ParameterError, match=r"resolver\.segments = 21 .*\[1, 20\]"):
        sc.build_resolver(cfg, sc.build_mechanism(cfg))
    with pytest.raises(ParameterError, match=r"resolver\.segments"):
        validate({"resolver.segments": 0})
    with pytest.raises(ParameterError, match=r"resolver\.segment_delay"):
        validate({"resolver.segment_delay": -1})
    cfg = validate({**UNIFORM20_B, "resolver.method": "segmented", "resolver.segments": 4,
                    "resolver.segment_delay": 3})
    res = sc.build_resolver(cfg, sc.build_mechanism(cfg))
    assert (type(res), res.segment_count, res.segment_delay) == (SegmentedResolver, 4, 3)


def test_an_objective_a_segment_cannot_differentiate_is_refused_by_name():
    mech = make_mechanism("uniform", n=6)
    with pytest.raises(ParameterError, match=r"resolver\.objective .*manipulability or posture_manipulability"):
        SegmentedResolver(mech, make_objective("joint_limit_margin"))
    res = SegmentedResolver(mech, make_objective("manipulability"))
    with pytest.raises(ParameterError, match=r"resolver\.objective"):
        res.set_objective(make_objective("joint_limit_margin"))
    assert res.objective.name == "manipulability"


def test_a_segment_holds_only_its_own_joints_and_messages_do_not_grow_with_n():
    """Structural locality: a Segment is built from its own links only and holds nothing
    of another segment (no mechanism, no other segment, no chain-sized array); what passes
    between segments is a fixed handful of numbers whatever the arm's size."""
    sizes = {}
    for n in (20, 200):
        mech = make_mechanism("uniform", n=n)
        res = SegmentedResolver(mech, make_objective("manipulability"), segments=4, gain=5.0)
        q0 = np.concatenate(([-1.2], np.full(n - 1, 2.4 / (n - 1))))
        res.reset(q0)
        x0 = mech.forward_kinematics(q0)[:2]
        out = res.step(CartesianSample(t=0.0, x=x0, xd=np.array([0.01, 0.0]), xdd=np.zeros(2)), DT)
        assert out.status.name == "OK"
        sent = res.exchange.messages()
        assert {type(m) for m in sent} == {BaseMessage, TipMessage, PartialSum}
        sizes[n] = sorted({_float_count(m) for m in sent})
        for seg, block in zip(res.exchange.segments, segment_blocks(n, 4)):
            for name, value in _contents(vars(seg)):
                assert not isinstance(value, (Segment, SegmentedResolver, type(mech))), name
                if isinstance(value, np.ndarray):
                    assert value.shape == (len(block),), name
    assert sizes[20] == sizes[200] and max(sizes[20]) <= 16


def _contents(attributes):
    """Every (name, value) in a segment's attributes, into its dicts and tuples (not messages)."""
    for name, value in attributes.items():
        if isinstance(value, dict):
            yield from _contents({f"{name}[{k}]": v for k, v in value.items()})
        elif isinstance(value, tuple):
            yield from _contents({f"{name}[{i}]": v for i, v in enumerate(value)})
        else:
            yield name, value


def _float_count(message) -> int:
    count = 0
    for value in vars(message).values():
        if isinstance(value, np.ndarray):
            count += value.size
        elif hasattr(value, "__dataclass_fields__"):
            count += _float_count(value)
        else:
            count += 1
    return count


def test_every_message_flattens_to_at_most_16_numbers_and_back_exactly(uniform20):
    """What a segment node puts on the wire (redlink_msgs/SegmentMessage) is the message itself."""
    mech, traj, q0 = uniform20
    res = SegmentedResolver(mech, make_objective("manipulability"), segments=4, segment_delay=1, gain=5.0)
    res.reset(q0)
    for k in range(3):
        res.step(traj.sample(k * DT, index=k), DT)
    sent = res.exchange.messages()
    assert {type(m) for m in sent} == {BaseMessage, TipMessage, PartialSum}
    for message in sent:
        kind, period, values = message_values(message)
        assert len(values) <= 16
        back = message_from_values(kind, period, values)
        assert type(back) is type(message) and message_values(back) == (kind, period, values)
    with pytest.raises(ValueError, match="15"):
        message_from_values(0, 0, [0.0] * 14)
    with pytest.raises(ValueError, match="at least 3"):
        message_from_values(2, 0, [1.0])


def test_segment_nodes_need_the_segmented_method_in_lockstep_and_an_index_below_k():
    ok = validate({"resolver.method": "segmented", "resolver.segment_nodes": True})
    assert ok["resolver.segment_nodes"] is True
    with pytest.raises(ParameterError, match=r"resolver\.segment_nodes .*resolver\.method = 'gradient_projection'"):
        validate({"resolver.method": "gradient_projection", "resolver.segment_nodes": True})
    with pytest.raises(ParameterError, match=r"resolver\.segment_nodes .*lockstep only"):
        validate({"resolver.method": "segmented", "resolver.segment_nodes": True, "sim.mode": "realtime"})
    with pytest.raises(ParameterError, match=r"segment\.index = 3 .*\[0, 2\]"):
        validate({"resolver.segments": 3, "segment.index": 3})
