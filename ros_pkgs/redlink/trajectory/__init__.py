"""Continuous-path targets: straight lines (the lecture's A–E), arcs, polylines; time
scalings with continuous velocity and acceleration; an optional posture profile."""

from .cp import CartesianSample, CPTrajectory, PostureProfile, TRAJECTORY_KINDS, trajectory_from_config
from .paths import LECTURE_TRAJECTORIES, CirclePath, LinePath, Path, PolylinePath, lecture_path
from .time_scaling import TIME_SCALINGS, Quintic, StopScaling, TimeScaling, Trapezoidal, make_time_scaling, stop_time

__all__ = ["CartesianSample", "CPTrajectory", "PostureProfile", "TRAJECTORY_KINDS", "trajectory_from_config",
           "LECTURE_TRAJECTORIES", "CirclePath", "LinePath", "Path", "PolylinePath", "lecture_path",
           "TIME_SCALINGS", "Quintic", "StopScaling", "TimeScaling", "Trapezoidal", "make_time_scaling",
           "stop_time"]
