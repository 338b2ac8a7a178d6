"""Standard ROS 2 launch file for a full ROS install (``launch`` / ``launch_ros``).

    ros2 launch <path>/redlink.launch.py scenario:=<path to scenario YAML>

It starts the same executables as ``redlink run`` with the scenario as ``--params-file``
and records every redlink topic with redlink's recorder; the simulator and the controller
as separate processes (``redlink run`` composes them into ``realtime_control_loop`` for
real time, see ``sim.realtime_loop``). The PyPI wheels used here do
not ship ``launch``; ``redlink run`` is the equivalent that works everywhere.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

TOPICS = ["/cp_target", "/joint_setpoint", "/resolver_state", "/effort_command", "/controller_state",
          "/joint_states", "/ee_pose", "/clock", "/diagnostics", "/joint_modes"]


def generate_launch_description():
    scenario = LaunchConfiguration("scenario")
    bag = LaunchConfiguration("bag")
    nodes = [Node(package="redlink", executable=exe, name=exe, parameters=[scenario], output="screen")
             for exe in ("redundancy_resolver", "computed_torque_controller", "trajectory_generator")]
    sim = Node(package="redlink", executable="manipulator_sim", name="manipulator_sim",
               parameters=[scenario, {"sim.wait_for_subscribers": 2}], output="screen")
    recorder = Node(package="redlink", executable="recorder", name="recorder", output="screen",
                    parameters=[{"output": bag, "topics": TOPICS}])
    return LaunchDescription([
        DeclareLaunchArgument("scenario", description="scenario YAML in ros__parameters form"),
        DeclareLaunchArgument("bag", default_value="redlink_bag", description="bag directory to create"),
        recorder, *nodes, sim,
        # The run is over when the simulator finishes; Shutdown sends SIGINT to every node, and
        # each flushes its last messages (up to 5 s) before exiting. `redlink run` is stricter:
        # it stops the recorder only after the other nodes have exited.
        RegisterEventHandler(OnProcessExit(target_action=sim, on_exit=[EmitEvent(event=Shutdown())])),
    ])
