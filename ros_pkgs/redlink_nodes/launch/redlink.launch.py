"""Standard ROS 2 launch file for a full ROS install (``launch`` / ``launch_ros``).

    ros2 launch <path>/redlink.launch.py scenario:=<shipped name or scenario YAML> [bag:=<dir>] [namespace:=arm1]

It starts what ``redlink run`` starts, from the same plan
(:func:`redlink_nodes.launcher.processes_for`): the recorder on every redlink topic, then
the node processes with the scenario as their parameters. A joint-space scenario has no
redundancy resolver, and in real time with ``sim.realtime_loop: composed`` (the default)
the simulator and the controller are one process, ``realtime_control_loop``. The run is
over when the process that owns time exits. ``namespace:=arm1`` starts the whole arm
under ``/arm1``, with its own ``/arm1/clock`` and ``/arm1/diagnostics``
(:data:`redlink_nodes.names.ARM_REMAPS`), as ``redlink run --namespace arm1`` does; one
launch per arm runs several arms in one domain. The PyPI wheels used here do not ship
``launch``; ``redlink run`` is the equivalent that works everywhere.

The controller and the simulator are managed (lifecycle) nodes (docs/interfaces.md,
"Lifecycle"). They start with ``lifecycle.autostart: false`` as ``launch_ros``
``LifecycleNode`` actions, and this file drives them as ``redlink run`` does, one
transition after the other: configure the controller; once it is inactive, configure the
simulator; once that is inactive, activate the controller; once it is active, activate the
simulator, so that the simulator's first state finds an active controller. A configure
that fails shuts the node down (it exits 2 with its one line) and so ends the launch.
``realtime_control_loop`` holds both nodes in one process, which a ``LifecycleNode``
action cannot name: it keeps ``lifecycle.autostart: true`` (both configure and activate
themselves, the controller first).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown, matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from redlink.config import load_scenario, scenario_path
from redlink_nodes.launcher import MANAGED, MANAGED_PARAMETERS, TOPICS, processes_for, recorder_parameters, wiring
from redlink_nodes.names import ARM_REMAPS, normalize_namespace


def _transition(node, transition_id):
    return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition_id))


def _on(node, goal_state, then):
    return RegisterEventHandler(OnStateTransition(target_lifecycle_node=node, goal_state=goal_state, entities=[then]))


def _lifecycle_chain(controller, sim, failed_shutdown=True):
    """configure controller -> configure sim -> activate controller -> activate sim; a
    configure that fails (the node back in unconfigured) is followed by its shutdown."""
    c, a, s = Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN
    actions = [_transition(controller, c),
               _on(controller, "inactive", _transition(sim, c)),
               _on(sim, "inactive", _transition(controller, a)),
               _on(controller, "active", _transition(sim, a))]
    if failed_shutdown:
        for node in (controller, sim):
            actions.append(RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=node, start_state="configuring", goal_state="unconfigured",
                entities=[_transition(node, s)])))
    return actions


def _run(context):
    scenario = LaunchConfiguration("scenario").perform(context)
    cfg = load_scenario(scenario)       # a bad scenario stops here, naming the parameter
    params_file = str(scenario_path(scenario))
    namespace = normalize_namespace(LaunchConfiguration("namespace").perform(context))
    # The arm's namespace and its own clock and diagnostics (none of it for the root).
    arm = {} if namespace == "/" else {"namespace": namespace, "remappings": list(ARM_REMAPS)}
    recorder = Node(package="redlink", executable="recorder", output="screen",
                    parameters=[recorder_parameters(LaunchConfiguration("bag").perform(context), TOPICS, cfg)], **arm)
    # No `name=` on plain nodes: it would rename every node of a process, and
    # realtime_control_loop has two. A LifecycleNode must be named: its own name.
    nodes, managed = [], {}
    for exe in processes_for(cfg):
        if exe in MANAGED:
            node = LifecycleNode(package="redlink", executable=exe, name=exe, output="screen",
                                 parameters=[params_file, wiring(record_joint_states=True), MANAGED_PARAMETERS],
                                 **{"namespace": "", **arm})
            managed[exe] = node
        else:
            node = Node(package="redlink", executable=exe, output="screen",
                        parameters=[params_file, wiring(record_joint_states=True)], **arm)
        nodes.append(node)
    chain = _lifecycle_chain(managed[MANAGED[0]], managed[MANAGED[1]]) if len(managed) == 2 else []
    # The last one owns time. Shutdown sends SIGINT to every node, and each flushes its last
    # messages (up to 5 s) before exiting. `redlink run` is stricter: it stops the recorder
    # only after the other nodes have exited.
    return [recorder, *nodes, *chain,
            RegisterEventHandler(OnProcessExit(target_action=nodes[-1], on_exit=[EmitEvent(event=Shutdown())]))]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", description="shipped scenario name or scenario YAML in ros__parameters form"),
        DeclareLaunchArgument("bag", default_value="redlink_bag", description="bag directory to create"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="ROS namespace of the whole arm (e.g. arm1); empty: the root"),
        OpaqueFunction(function=_run),
    ])
