"""The core's input checks of issue 12: the CP target gate (a target must continue the
last accepted one) and the real-time setpoint hold (stale setpoints held at rest, fresh
ones approached, not jumped to)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.control.setpoint_hold import SetpointHold
from redlink.trajectory.continuity import TargetGate, path_limits


@pytest.fixture(scope="module")
def path():
    cfg = load_scenario("lecture_4r_B")
    traj = sc.build_trajectory(cfg)
    steps = sc.step_count(cfg, traj)
    return traj, cfg["sim.dt"], steps


def gate_for(path, max_gap=50):
    traj, dt, steps = path
    return TargetGate(path_limits(traj, dt, steps), dt, steps, traj.sample(0.0, index=0), max_gap=max_gap)


def sample(path, k):
    traj, dt, _ = path
    return traj.sample(k * dt, index=k)


def test_the_paths_own_targets_pass(path):
    traj, dt, steps = path
    gate = gate_for(path)
    step_ns = sc.stamp_ns(1, dt)
    for k in range(steps):
        assert gate.refuse(k, k * step_ns, step_ns, sample(path, k)) is None, k


def test_a_far_target_is_refused_and_changes_nothing(path):
    _, dt, _ = path
    step_ns = sc.stamp_ns(1, dt)
    gate = gate_for(path)
    for k in range(3000):
        assert gate.refuse(k, k * step_ns, step_ns, sample(path, k)) is None
    # The stray target: reachable, x = -0.3, y = 0.1, at rest.
    stray = dataclasses.replace(sample(path, 3000), x=np.array([-0.3, 0.1]), xd=np.zeros(2), xdd=np.zeros(2))
    why = gate.refuse(3000, 3000 * step_ns, step_ns, stray)
    assert why and why.startswith("position") and "beyond what the path allows" in why, why
    # ... and the genuine target 3000 is still the next one.
    assert gate.refuse(3000, 3000 * step_ns, step_ns, sample(path, 3000)) is None


@pytest.mark.parametrize("index, stamp_k, words", [
    (2999, 2999, "does not follow"),            # a replay
    (3001 + 50, 3051, "ahead of the last accepted"),
    (2**32 - 1, 6000, "ahead of the last accepted"),
    (3001, 3002, "is not index × dt"),
])
def test_out_of_sequence_is_refused(path, index, stamp_k, words):
    _, dt, _ = path
    step_ns = sc.stamp_ns(1, dt)
    gate = gate_for(path)
    for k in range(3001):
        gate.refuse(k, k * step_ns, step_ns, sample(path, k))
    why = gate.refuse(index, stamp_k * step_ns, step_ns, sample(path, min(index, 4000)))
    assert why and words in why, why


def test_a_non_finite_target_in_sequence_passes_but_is_no_reference(path):
    _, dt, _ = path
    step_ns = sc.stamp_ns(1, dt)
    gate = gate_for(path)
    for k in range(10):
        gate.refuse(k, k * step_ns, step_ns, sample(path, k))
    assert gate.refuse(10, 10 * step_ns, step_ns, None) is None         # the resolver reports it invalid
    assert gate.refuse(11, 11 * step_ns, step_ns, sample(path, 11)) is None   # judged against 9, two steps
    assert gate.last_index == 11 and gate.ref_index == 11


def test_a_small_gap_is_allowed_within_the_scaled_limits(path):
    _, dt, _ = path
    step_ns = sc.stamp_ns(1, dt)
    gate = gate_for(path, max_gap=50)
    for k in range(2000):
        gate.refuse(k, k * step_ns, step_ns, sample(path, k))
    assert gate.refuse(2040, 2040 * step_ns, step_ns, sample(path, 2040)) is None


def test_hold_and_approach():
    dt = 0.001
    hold = SetpointHold(dt, hold_after=5, blend=0.05)   # shorter than the default, for a short test
    q0, v = np.array([0.1, 0.2]), np.array([1.0, -1.0])
    # Live: setpoint k for state k.
    for k in range(10):
        q, qd, qdd, mode = hold.reference(k, k, q0 + v * k * dt, v, np.zeros(2))
        assert mode == "live" and np.array_equal(qd, v)
    last = q
    # The setpoints stop at 9: held from six periods on, at rest, where the reference was.
    modes = [hold.reference(k, 9, q0 + v * 9 * dt, v, np.zeros(2)) for k in range(10, 30)]
    assert [m[3] for m in modes[:5]] == ["live"] * 5 and all(m[3] == "held" for m in modes[5:])
    for q, qd, qdd, _ in modes[5:]:
        assert np.array_equal(q, last) and not qd.any() and not qdd.any()
    # Fresh again, 20 periods of motion ahead: approached over 50 periods, continuous in position.
    prev = last
    steps = []
    for k in range(30, 100):
        q_sp = q0 + v * k * dt
        q, qd, qdd, mode = hold.reference(k, k, q_sp, v, np.zeros(2))
        steps.append(np.abs(q - prev).max())
        prev = q
        if k == 30:
            assert mode == "approach" and np.allclose(q, last)
        if k >= 80:
            assert mode == "live" and np.array_equal(q, q_sp)
    # No step of the reference larger than what the setpoint itself moves plus the blend's share.
    jump = np.abs(q0 + v * 30 * dt - last).max()
    assert max(steps) < np.abs(v).max() * dt + 1.875 * jump * dt / 0.05 + 1e-12, (max(steps), jump)
    assert math.isfinite(max(steps))


def test_a_jump_during_an_approach_is_approached_from_the_reference():
    """A resolver catching up skips targets while the reference still approaches: each jump
    of the setpoints restarts the approach from where the reference is, so the reference
    never steps by more than JUMP in one period (the issue-12 trial stepped 0.19 rad)."""
    from redlink.control.setpoint_hold import JUMP
    dt = 0.001
    hold = SetpointHold(dt, hold_after=50)
    zero = np.zeros(2)
    refs = [hold.reference(k, k, zero, zero, zero)[0] for k in range(5)]
    # Setpoints jump 0.5 rad (approach starts), then twice more by 0.3 rad mid-approach.
    for k in range(5, 1500):
        q_sp = zero + 0.5 + (0.3 if k >= 20 else 0.0) + (0.3 if k >= 60 else 0.0)
        q, _, _, mode = hold.reference(k, k, q_sp, zero, zero)
        refs.append(q)
        if k in (5, 20, 60):
            assert mode == "approach", k
    steps = np.abs(np.diff(np.array(refs), axis=0)).max(axis=1)
    assert steps.max() <= JUMP, steps.max()
    assert mode == "live" and np.array_equal(refs[-1], zero + 1.1)


def test_a_live_jump_is_approached():
    hold = SetpointHold(0.001, hold_after=50)
    q0, zero = np.zeros(2), np.zeros(2)
    for k in range(5):
        assert hold.reference(k, k, q0, zero, zero)[3] == "live"
    q, _, _, mode = hold.reference(5, 5, q0 + 0.5, zero, zero)     # 0.5 rad in one period
    assert mode == "approach" and np.allclose(q, q0)
