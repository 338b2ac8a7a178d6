"""The deliberate hold of a deactivated controller (redlink.control.setpoint_hold): the stop
and the resume are continuous in position, velocity and acceleration, and their bounds
are the ones the module states."""

import numpy as np

from redlink.control.setpoint_hold import ACCELERATION, RESUME_BLEND, SetpointHold

DT = 0.001


def path(k):
    """A moving setpoint: q = 0.3 sin(t), 0.2 t (rad)."""
    t = k * DT
    return (np.array([0.3 * np.sin(t), 0.2 * t]), np.array([0.3 * np.cos(t), 0.2]),
            np.array([-0.3 * np.sin(t), 0.0]))


def test_stop_hold_and_resume_are_continuous():
    hold = SetpointHold(DT)
    k_hold, k_resume, k_end = 400, 1400, 3400
    refs = []
    for k in range(k_end):
        if k == k_hold + 1:   # deactivated after answering k_hold with the live setpoint
            q0, qd0, _ = path(k_hold)
            hold.hold(q0, qd0, k_hold)
        if k == k_resume:
            hold.release()
        q, qd, qdd = path(k)
        if hold.engaged:
            q, qd, qdd, _mode = hold.reference(k, k, q, qd, qdd)
        refs.append((q, qd, qdd))
    q = np.array([r[0] for r in refs])
    qd = np.array([r[1] for r in refs])
    qdd = np.array([r[2] for r in refs])
    q0, qd0, _ = path(k_hold)
    t_stop = max(RESUME_BLEND, 1.875 * np.abs(qd0).max() / ACCELERATION)
    k_rest = k_hold + int(np.ceil(t_stop / DT))
    q_h = q0 + 0.5 * t_stop * qd0
    # Held at rest in q_h after the stop, until the resume.
    assert np.allclose(q[k_rest + 1:k_resume], q_h, atol=1e-12) and not qd[k_rest + 1:k_resume].any()
    # Continuous: per step, the velocity changes by at most ACCELERATION dt (plus the path's own),
    # the position by at most the velocity's dt.
    dqd = np.abs(np.diff(qd, axis=0)).max(axis=1)
    assert dqd.max() <= (ACCELERATION + 0.3 + 1.0) * DT
    dq = np.abs(np.diff(q, axis=0)).max(axis=1)
    assert dq.max() <= np.abs(qd).max() * DT * 1.01 + 1e-12
    # The acceleration at both ends starts from where it was: at most the path's own
    # acceleration feed-forward (0.3 sin t) is dropped at the stop.
    assert np.abs(qdd[k_hold + 1] - qdd[k_hold]).max() <= 0.3 * abs(np.sin(k_hold * DT)) + 1e-6
    assert np.abs(qdd[k_resume]).max() < 1e-3
    # Back on the live setpoint after the approach.
    for k in range(k_end - 100, k_end):
        assert np.array_equal(q[k], path(k)[0]) and np.array_equal(qd[k], path(k)[1])


def test_a_hold_without_velocity_holds_where_it_is():
    hold = SetpointHold(DT)
    hold.hold([0.1, 0.2])
    q, qd, qdd, mode = hold.reference(5, 5, *path(5))
    assert np.array_equal(q, [0.1, 0.2]) and not qd.any() and not qdd.any() and mode == "held"
    hold.release()
    q, qd, qdd, mode = hold.reference(6, 6, *path(6))
    assert np.array_equal(q, [0.1, 0.2]) and not qd.any() and not qdd.any() and mode == "approach"
