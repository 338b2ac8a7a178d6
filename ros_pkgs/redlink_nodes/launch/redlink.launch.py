"""Standard ROS 2 launch file for a full ROS install (``launch`` / ``launch_ros``): a run,
what ``redlink run`` starts.

    ros2 launch redlink redlink.launch.py scenario:=<shipped name or scenario YAML> [bag:=<dir>] [namespace:=arm1]

The description is built by :func:`redlink_nodes.launch_plan.launch_description` from the
launcher's own plan (its docstring says what starts, in which order, and how the managed
nodes are driven).
"""

from redlink_nodes.launch_plan import launch_description


def generate_launch_description():
    return launch_description(standing=False)
