"""What the standard ROS 2 launch files start (``launch/redlink.launch.py`` for a run,
``launch/bringup.launch.py`` for a standing stack), built from the launcher's own plan.

    ros2 launch redlink redlink.launch.py scenario:=<name or YAML> [bag:=<dir>] [namespace:=arm1]
    ros2 launch redlink bringup.launch.py scenario:=<name or YAML> [record:=true] [bag:=<dir>] [namespace:=arm1]

Both start what the launcher (:mod:`redlink_nodes.launcher`) starts, from the same plan
(:func:`~redlink_nodes.launcher.processes_for`): the recorder on every redlink topic, then
the node processes with the scenario as their parameters. A joint-space scenario has no
redundancy resolver, and in real time with ``sim.realtime_loop: composed`` (the default;
in lockstep ``sim.lockstep_loop: composed``) the simulator and the controller are one
process, ``realtime_control_loop``. The run is
over when the process that owns time exits. ``namespace:=arm1`` starts the whole arm
under ``/arm1``, with its own ``/arm1/clock`` and ``/arm1/diagnostics``
(:data:`redlink_nodes.names.ARM_REMAPS`), as ``redlink run --namespace arm1`` does; one
launch per arm runs several arms in one domain. The PyPI wheels used here do not ship
``launch``; ``redlink run`` and ``redlink up`` are the equivalents that work everywhere.

``bringup.launch.py`` is ``redlink up``: the scenario's arm and start, real time, standing
(``sim.mode: realtime``, ``sim.standing: true``: the path server instead of the
trajectory generator, holding until goals come), the start configuration found once here
and handed to the nodes as ``sim.q0`` (:func:`~redlink_nodes.launcher.with_start_configuration`),
and a recorder (on :data:`~redlink_nodes.launcher.STANDING_TOPICS`) only with ``record:=true``.

The controller and the simulator are managed (lifecycle) nodes (docs/interfaces.md,
"Lifecycle"). They start with ``lifecycle.autostart: false`` as ``launch_ros``
``LifecycleNode`` actions, and the description drives them as ``redlink run`` does, one
transition after the other: configure the controller; once it is inactive, configure the
simulator; once that is inactive, activate the controller; once it is active, activate the
simulator, so that the simulator's first state finds an active controller. A configure
that fails shuts the node down (it exits 2 with its one line) and so ends the launch.
``realtime_control_loop`` holds both nodes in one process, which a ``LifecycleNode``
action cannot name: it keeps ``lifecycle.autostart: true`` (both configure and activate
themselves, the controller first).

The ``launch`` classes are imported when a description is built, not at import: the
launch files are thin (one call here), and the tests evaluate them with stand-ins for
``launch`` (not installed from the wheels).
"""

from __future__ import annotations

from redlink.config import load_scenario, scenario_path

from .launcher import (MANAGED, MANAGED_PARAMETERS, STANDING_TOPICS, TOPICS, process_parameters, processes_for,
                       recorder_parameters, role_of, wiring, with_start_configuration)
from .names import ARM_REMAPS, normalize_namespace

#: What bringup.launch.py sets beyond the scenario (as ``redlink up`` does).
STANDING = {"sim.mode": "realtime", "sim.standing": True}


def _transition(node, transition_id):
    from launch.actions import EmitEvent
    from launch.events import matches_action
    from launch_ros.events.lifecycle import ChangeState
    return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition_id))


def _on(node, goal_state, then):
    from launch.actions import RegisterEventHandler
    from launch_ros.event_handlers import OnStateTransition
    return RegisterEventHandler(OnStateTransition(target_lifecycle_node=node, goal_state=goal_state, entities=[then]))


def _lifecycle_chain(controller, sim, failed_shutdown=True):
    """configure controller -> configure sim -> activate controller -> activate sim; a
    configure that fails (the node back in unconfigured) is followed by its shutdown."""
    from launch.actions import RegisterEventHandler
    from launch_ros.event_handlers import OnStateTransition
    from lifecycle_msgs.msg import Transition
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


def _actions(context, standing: bool):
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import LifecycleNode, Node

    def arg(name):
        return LaunchConfiguration(name).perform(context)
    scenario = arg("scenario")
    params_file = str(scenario_path(scenario))
    namespace = normalize_namespace(arg("namespace"))   # a bad one stops here, naming it
    record = not standing or arg("record").strip().lower() in ("true", "1", "yes")
    if standing:
        # A bad scenario stops here, naming the parameter; the start searched once, here.
        cfg = with_start_configuration(load_scenario(scenario, STANDING))
        overrides = {**STANDING, "sim.q0": cfg["sim.q0"]}
    else:
        cfg, overrides = load_scenario(scenario), {}
    # The arm's namespace and its own clock and diagnostics (none of it for the root).
    arm = {} if namespace == "/" else {"namespace": namespace, "remappings": list(ARM_REMAPS)}
    recorder = []
    if record:
        recorder = [Node(package="redlink", executable="recorder", output="screen",
                         parameters=[recorder_parameters(arg("bag"), STANDING_TOPICS if standing else TOPICS, cfg)],
                         **arm)]
    # No `name=` on plain nodes: it would rename every node of a process, and
    # realtime_control_loop has two. A LifecycleNode must be named: its own name.
    nodes, managed = [], {}
    for exe in processes_for(cfg):
        own = process_parameters(cfg, exe)
        parameters = [params_file, *([{k: v for k, v in overrides.items() if k in own}] if overrides else []),
                      wiring(record_joint_states=record)]
        if exe in MANAGED:
            node = LifecycleNode(package="redlink", executable=exe, name=exe, output="screen",
                                 parameters=[*parameters, MANAGED_PARAMETERS], **{"namespace": "", **arm})
            managed[exe] = node
        elif role_of(exe) != exe:
            # A segment node (resolver.segment_nodes): named and indexed as the launcher does.
            node = Node(package="redlink", executable=role_of(exe), name=exe, output="screen",
                        parameters=[*parameters, {"segment.index": own["segment.index"]}], **arm)
        else:
            node = Node(package="redlink", executable=exe, output="screen", parameters=parameters, **arm)
        nodes.append(node)
    chain = _lifecycle_chain(managed[MANAGED[0]], managed[MANAGED[1]]) if len(managed) == 2 else []
    # The last one owns time. Shutdown sends SIGINT to every node, and each flushes its last
    # messages (up to 5 s) before exiting. `redlink run` is stricter: it stops the recorder
    # only after the other nodes have exited.
    return [*recorder, *nodes, *chain,
            RegisterEventHandler(OnProcessExit(target_action=nodes[-1], on_exit=[EmitEvent(event=Shutdown())]))]


def launch_description(standing: bool = False):
    """The LaunchDescription of a run (``standing=False``) or of a standing stack."""
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    declared = [DeclareLaunchArgument("scenario", description="shipped scenario name or scenario YAML in "
                                      "ros__parameters form")]
    if standing:
        declared.append(DeclareLaunchArgument("record", default_value="false",
                                              description="true: record a bag for the whole time the stack is up"))
    declared += [
        DeclareLaunchArgument("bag", default_value="redlink_standing_bag" if standing else "redlink_bag",
                              description="bag directory to create"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="ROS namespace of the whole arm (e.g. arm1); empty: the root"),
    ]
    return LaunchDescription([*declared, OpaqueFunction(function=lambda context: _actions(context, standing))])
