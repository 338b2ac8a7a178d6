"""Standard ROS 2 launch file for a full ROS install (``launch`` / ``launch_ros``).

    ros2 launch <path>/redlink.launch.py scenario:=<shipped name or scenario YAML> [bag:=<dir>]

It starts what ``redlink run`` starts, from the same plan
(:func:`redlink_nodes.launcher.processes_for`): the recorder on every redlink topic, then
the node processes with the scenario as their parameters. A joint-space scenario has no
redundancy resolver, and in real time with ``sim.realtime_loop: composed`` (the default)
the simulator and the controller are one process, ``realtime_control_loop``. The run is
over when the process that owns time exits. The PyPI wheels used here do not ship
``launch``; ``redlink run`` is the equivalent that works everywhere.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from redlink.config import load_scenario, scenario_path
from redlink_nodes.launcher import TOPICS, processes_for, recorder_parameters, wiring


def _run(context):
    scenario = LaunchConfiguration("scenario").perform(context)
    cfg = load_scenario(scenario)       # a bad scenario stops here, naming the parameter
    params_file = str(scenario_path(scenario))
    recorder = Node(package="redlink", executable="recorder", output="screen",
                    parameters=[recorder_parameters(LaunchConfiguration("bag").perform(context), TOPICS, cfg)])
    # No `name=`: it would rename every node of a process, and realtime_control_loop has two.
    nodes = [Node(package="redlink", executable=exe, output="screen",
                  parameters=[params_file, wiring(record_joint_states=True)])
             for exe in processes_for(cfg)]
    # The last one owns time. Shutdown sends SIGINT to every node, and each flushes its last
    # messages (up to 5 s) before exiting. `redlink run` is stricter: it stops the recorder
    # only after the other nodes have exited.
    return [recorder, *nodes,
            RegisterEventHandler(OnProcessExit(target_action=nodes[-1], on_exit=[EmitEvent(event=Shutdown())]))]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", description="shipped scenario name or scenario YAML in ros__parameters form"),
        DeclareLaunchArgument("bag", default_value="redlink_bag", description="bag directory to create"),
        OpaqueFunction(function=_run),
    ])
