"""Standard ROS 2 launch file for a full ROS install (``launch`` / ``launch_ros``): a
standing stack, what ``redlink up`` starts (real time, holding, commanded by goals).

    ros2 launch redlink bringup.launch.py scenario:=<shipped name or scenario YAML> [record:=true] [bag:=<dir>] [namespace:=arm1]

The description is built by :func:`redlink_nodes.launch_plan.launch_description` from the
launcher's own plan (its docstring says what starts, in which order, and what a standing
stack sets beyond the scenario).
"""

from redlink_nodes.launch_plan import launch_description


def generate_launch_description():
    return launch_description(standing=True)
