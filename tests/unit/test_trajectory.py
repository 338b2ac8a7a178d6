"""CP trajectories: the lecture's lines A–E, arcs, polylines, time scalings, posture profiles."""

import math

import numpy as np
import pytest

from redlink.trajectory import (LECTURE_TRAJECTORIES, CPTrajectory, CirclePath, LinePath, PolylinePath,
                                PostureProfile, lecture_path, make_time_scaling, trajectory_from_config)
from redlink.validation import ParameterError


def numeric_derivatives(traj, ts, h=1e-5):
    xs = np.array([traj.sample(t).x for t in ts])
    xp = np.array([traj.sample(t + h).x for t in ts])
    xm = np.array([traj.sample(t - h).x for t in ts])
    return (xp - xm) / (2 * h), (xp - 2 * xs + xm) / h ** 2


def test_lecture_trajectories_match_the_slide():
    assert LECTURE_TRAJECTORIES["A"] == ((0.072, -0.425), (0.072, 0.425))
    assert LECTURE_TRAJECTORIES["E"] == ((0.360, -0.238), (0.360, 0.238))
    for name, (a, b) in LECTURE_TRAJECTORIES.items():
        traj = CPTrajectory(lecture_path(name), make_time_scaling("quintic", 3.0))
        np.testing.assert_allclose(traj.sample(0.0).x, a)
        np.testing.assert_allclose(traj.sample(3.0).x, b)
        # Every trajectory lies inside the 0.5 m reach of the lecture's arms.
        assert max(math.hypot(*a), math.hypot(*b)) < 0.5


@pytest.mark.parametrize("scaling, extra", [("quintic", {}), ("trapezoidal", {"blend": 0.2}),
                                             ("trapezoidal", {"blend": 0.5})])
@pytest.mark.parametrize("path", [LinePath([0.1, -0.3], [0.3, 0.2]), CirclePath([0.2, 0.0], 0.1, 0.0, 2 * math.pi),
                                  PolylinePath([0.1, 0.1, 0.3, 0.1, 0.3, 0.3])])
def test_velocity_and_acceleration_are_derivatives_and_continuous(scaling, extra, path):
    traj = CPTrajectory(path, make_time_scaling(scaling, 2.0, **extra))
    ts = np.linspace(0.013, 1.987, 97)
    vel, acc = numeric_derivatives(traj, ts)
    np.testing.assert_allclose([traj.sample(t).xd for t in ts], vel, atol=1e-6)
    np.testing.assert_allclose([traj.sample(t).xdd for t in ts], acc, atol=2e-3)
    # Continuity on a fine grid: no jump larger than what the slope allows.
    fine = np.linspace(0.0, 2.0, 20001)
    v = np.array([traj.sample(t).xd for t in fine])
    a = np.array([traj.sample(t).xdd for t in fine])
    assert np.abs(np.diff(v, axis=0)).max() < 1e-3
    assert np.abs(np.diff(a, axis=0)).max() < 5e-2
    # Rest to rest.
    for t in (0.0, 2.0):
        s = traj.sample(t)
        np.testing.assert_allclose(s.xd, 0, atol=1e-12)
        np.testing.assert_allclose(s.xdd, 0, atol=1e-12)


def test_polyline_stops_at_every_waypoint():
    pts = np.array([[0.1, 0.1], [0.3, 0.1], [0.3, 0.3], [0.1, 0.35]])
    path = PolylinePath(pts)
    for sigma in path._bounds:
        p, dp, ddp = path.evaluate(sigma)
        assert np.min(np.linalg.norm(pts - p, axis=1)) < 1e-12
        np.testing.assert_allclose(dp, 0.0, atol=1e-12)


def test_posture_profile_linear_and_hold():
    traj = CPTrajectory(lecture_path("B"), make_time_scaling("quintic", 2.0),
                        PostureProfile("linear", -0.5, 0.5), hold=0.5)
    assert traj.duration == pytest.approx(2.5)
    s = traj.sample(1.0)
    assert s.phi_specified and s.phi == pytest.approx(0.0)
    assert traj.sample(2.4).phi == pytest.approx(0.5) and traj.sample(2.4).phid == 0.0
    samples = list(traj.samples(0.01))
    assert len(samples) == 251 and samples[-1].final and not samples[-2].final
    assert [s.index for s in samples[:3]] == [0, 1, 2]


def test_from_config_and_bad_input():
    traj = trajectory_from_config({"kind": "circle", "center": [0.2, 0.0], "radius": 0.05, "duration": 1.0})
    np.testing.assert_allclose(traj.sample(0.0).x, [0.25, 0.0])
    with pytest.raises(ParameterError, match="trajectory.kind"):
        trajectory_from_config({"kind": "spiral"})
    with pytest.raises(ParameterError, match="trajectory.name"):
        trajectory_from_config({"kind": "lecture", "name": "F"})
    with pytest.raises(ParameterError, match="trajectory.duration"):
        trajectory_from_config({"kind": "lecture", "name": "A", "duration": -1})
    with pytest.raises(ParameterError, match="trajectory.scaling"):
        trajectory_from_config({"kind": "lecture", "scaling": "cubic"})
    with pytest.raises(ParameterError, match="trajectory.radius"):
        CirclePath([0, 0], 0.0)
    with pytest.raises(ParameterError, match="trajectory.waypoints"):
        PolylinePath([0.1, 0.2, 0.3])
    with pytest.raises(ParameterError, match="trajectory.posture"):
        PostureProfile("spin")
