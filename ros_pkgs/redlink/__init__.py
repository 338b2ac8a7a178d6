"""redlink: optimum motion control of redundant planar link mechanisms.

The pure core (numpy + scipy, no ROS): mechanisms, objectives, redundancy resolvers,
CP trajectories, dynamics, computed-torque control and a one-process runner.
"""

__version__ = "0.1.0"
