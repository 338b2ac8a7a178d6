"""The standard launch file (``redlink_nodes/launch/redlink.launch.py``) starts what
``redlink run`` starts.

``launch`` and ``launch_ros`` are not in the PyPI wheels, so ``ros2 launch`` cannot run
here. What the file decides is redlink's own code and is checked for real: the file is
loaded with small stand-ins for the launch classes that only keep their arguments (the
one place the tests stand in for ROS, because the real thing is not installed), and
its description is evaluated for the shipped scenarios: the executables, in the order
of :func:`redlink_nodes.launcher.processes_for`, each one ``ros2 run`` finds, with the
scenario file and the run's wiring as parameters, and the recorder on every topic; the
managed nodes (controller, simulator) as ``LifecycleNode`` actions driven configure →
configure → activate → activate in ``redlink run``'s order.
``ros2 launch redlink redlink.launch.py`` finds the installed copy.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest

from redlink.config import load_scenario, scenario_path, to_ros_parameters_yaml
from redlink_nodes.ament_index import BRINGUP_LAUNCH_FILE, EXECUTABLES, LAUNCH_FILE, LAUNCH_FILES, PACKAGE
from redlink_nodes.launcher import COMPOSED, MANAGED, TOPIC_TYPES, TOPICS, processes_for
from redlink_nodes.names import ARM_REMAPS, written


class _Action:
    """Keeps what it was constructed with."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration(_Action):
    def perform(self, context):
        return context[self.args[0]]


def _stand_ins() -> dict[str, types.ModuleType]:
    names = {"launch": ["LaunchDescription"],
             "launch.actions": ["DeclareLaunchArgument", "EmitEvent", "OpaqueFunction", "RegisterEventHandler"],
             "launch.event_handlers": ["OnProcessExit"], "launch.events": ["Shutdown", "matches_action"],
             "launch.substitutions": [], "launch_ros": [], "launch_ros.actions": ["Node", "LifecycleNode"],
             "launch_ros.event_handlers": ["OnStateTransition"], "launch_ros.events": [],
             "launch_ros.events.lifecycle": ["ChangeState"]}
    modules = {}
    for module, classes in names.items():
        m = types.ModuleType(module)
        for cls in classes:
            setattr(m, cls, type(cls, (_Action,), {}))
        modules[module] = m
    modules["launch.substitutions"].LaunchConfiguration = _LaunchConfiguration
    return modules


def _describe(monkeypatch, scenario: str, bag: str = "the_bag", namespace: str = "", file: Path = LAUNCH_FILE,
              **more: str):
    """Evaluate the launch file for ``scenario``: (declared argument names, actions)."""
    for name, module in _stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("redlink_launch_file", file)
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    (entities,) = launch_file.generate_launch_description().args
    declared = [e.args[0] for e in entities if type(e).__name__ == "DeclareLaunchArgument"]
    (opaque,) = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    return declared, opaque.kwargs["function"]({"scenario": scenario, "bag": bag, "namespace": namespace, **more})


def _scenario_file(tmp_path: Path, name: str, **changes) -> str:
    """A shipped scenario with some parameters changed, written as a user's YAML."""
    path = tmp_path / f"{name}_changed.yaml"
    path.write_text(to_ros_parameters_yaml(load_scenario(name, changes)))
    return str(path)


@pytest.mark.parametrize("scenario", ["lecture_4r_B", "report_two_link"])
def test_the_launch_file_starts_what_redlink_run_starts(monkeypatch, scenario):
    declared, actions = _describe(monkeypatch, scenario)
    assert declared == ["scenario", "bag", "namespace"]
    recorder, *rest, on_exit = actions
    nodes = [a for a in rest if type(a).__name__ in ("Node", "LifecycleNode")]
    chain = rest[len(nodes):]
    cfg = load_scenario(scenario)
    executables = [n.kwargs["executable"] for n in nodes]
    assert executables == processes_for(cfg) and set(executables) <= set(EXECUTABLES)
    assert ("redundancy_resolver" in executables) == (scenario != "report_two_link")  # joint space: none
    for node in [recorder, *nodes]:   # the root namespace: no namespace, global /clock and /diagnostics
        # (launch_ros's LifecycleNode requires a namespace argument: "" is the root)
        assert node.kwargs.get("namespace", "") == "" and "remappings" not in node.kwargs
    for node in nodes:
        managed = node.kwargs["executable"] in MANAGED
        assert type(node).__name__ == ("LifecycleNode" if managed else "Node")
        assert node.kwargs["package"] == PACKAGE
        assert node.kwargs.get("name") == (node.kwargs["executable"] if managed else None)
        params_file, wiring, *autostart = node.kwargs["parameters"]
        assert Path(params_file) == scenario_path(scenario)
        assert wiring == {"sim.wait_for_subscribers": 2}          # the controller and the recorder
        assert autostart == ([{"lifecycle.autostart": False}] if managed else [])
    _check_lifecycle_chain(chain, {n.kwargs["executable"]: n for n in nodes})
    # The run ends when the process that owns time (the last) exits.
    handler = on_exit.args[0]
    assert handler.kwargs["target_action"] is nodes[-1]
    assert type(handler.kwargs["on_exit"][0].kwargs["event"]).__name__ == "Shutdown"
    assert recorder.kwargs["executable"] == "recorder"
    (params,) = recorder.kwargs["parameters"]
    # As the nodes write them: relative, so that a namespace moves them (/clock, /diagnostics stay).
    topics = [t if t in ("/clock", "/diagnostics") else t[1:] for t in TOPICS]
    assert params["output"] == "the_bag" and params["topics"] == topics == [written(t) for t in TOPICS]
    assert params["types"] == [f"{w}={TOPIC_TYPES[t]}" for w, t in zip(topics, TOPICS)] and params["use_sim_time"] is False


def test_the_launch_file_starts_one_named_segment_node_per_segment(monkeypatch, tmp_path):
    """resolver.segment_nodes: K ``segment_resolver`` nodes named segment_resolver_<k> with
    segment.index k, before the resolver, as redlink run starts them."""
    changes = {"mechanism.preset": "uniform", "mechanism.n": 12, "resolver.method": "segmented",
               "resolver.objective": "manipulability", "resolver.segments": 3, "resolver.segment_delay": 1,
               "resolver.segment_nodes": True}
    _, (recorder, *rest, _) = _describe(monkeypatch, _scenario_file(tmp_path, "lecture_4r_B", **changes))
    nodes = [a for a in rest if type(a).__name__ in ("Node", "LifecycleNode")]
    processes = processes_for(load_scenario("lecture_4r_B", changes))
    assert processes[:4] == ["segment_resolver_0", "segment_resolver_1", "segment_resolver_2", "redundancy_resolver"]
    segments = nodes[:3]
    for k, node in enumerate(segments):
        assert (node.kwargs["executable"], node.kwargs["name"]) == ("segment_resolver", f"segment_resolver_{k}")
        assert node.kwargs["parameters"][-1] == {"segment.index": k}
    assert [n.kwargs["executable"] for n in nodes[3:]] == processes[3:]
    assert "segment_resolver" in EXECUTABLES


@pytest.mark.parametrize("given", ["arm1", "/arm1", "/arm1/"])
def test_the_launch_file_starts_a_whole_arm_under_a_namespace(monkeypatch, given):
    """``namespace:=arm1``: every process, the recorder included, in /arm1, with the arm's own
    clock and diagnostics (the remaps ``redlink run --namespace`` gives its processes)."""
    _, (recorder, *rest, _) = _describe(monkeypatch, "lecture_4r_B", namespace=given)
    nodes = [a for a in rest if type(a).__name__ in ("Node", "LifecycleNode")]
    assert [n.kwargs["executable"] for n in nodes] == processes_for(load_scenario("lecture_4r_B"))
    for node in [recorder, *nodes]:
        assert node.kwargs["namespace"] == "/arm1"
        assert node.kwargs["remappings"] == [("/clock", "clock"), ("/diagnostics", "diagnostics")] == list(ARM_REMAPS)


def test_a_bad_namespace_stops_the_launch_file_naming_it(monkeypatch):
    from redlink.validation import ParameterError

    with pytest.raises(ParameterError, match="--namespace = '2arm' is not allowed"):
        _describe(monkeypatch, "lecture_4r_B", namespace="2arm")


def _check_lifecycle_chain(chain, nodes) -> None:
    """configure the controller at start; controller inactive -> configure the simulator;
    simulator inactive -> activate the controller; controller active -> activate the
    simulator; a failed configure (back to unconfigured) -> shut that node down."""
    from lifecycle_msgs.msg import Transition

    controller, sim = nodes[MANAGED[0]], nodes[MANAGED[1]]

    def emitted(action):
        event = action.kwargs["event"]
        return event.kwargs["lifecycle_node_matcher"].args[0], event.kwargs["transition_id"]

    first, *handlers = chain
    assert emitted(first) == (controller, Transition.TRANSITION_CONFIGURE)
    steps = []
    for h in handlers:
        on = h.args[0].kwargs
        steps.append((on["target_lifecycle_node"], on.get("start_state"), on["goal_state"], emitted(on["entities"][0])))
    assert steps == [
        (controller, None, "inactive", (sim, Transition.TRANSITION_CONFIGURE)),
        (sim, None, "inactive", (controller, Transition.TRANSITION_ACTIVATE)),
        (controller, None, "active", (sim, Transition.TRANSITION_ACTIVATE)),
        (controller, "configuring", "unconfigured", (controller, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)),
        (sim, "configuring", "unconfigured", (sim, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN))]


@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
def test_the_launch_file_composes_the_real_time_loop(monkeypatch, tmp_path):
    realtime = _scenario_file(tmp_path, "lecture_4r_B", **{"sim.mode": "realtime"})
    _, (_, *nodes, _) = _describe(monkeypatch, realtime)
    nodes = [n for n in nodes if "executable" in n.kwargs]
    executables = [n.kwargs["executable"] for n in nodes]
    assert executables[-1] == COMPOSED
    assert "manipulator_sim" not in executables and "computed_torque_controller" not in executables
    assert Path(nodes[0].kwargs["parameters"][0]) == Path(realtime)
    separate = _scenario_file(tmp_path, "lecture_4r_B", **{"sim.mode": "realtime", "sim.realtime_loop": "separate"})
    _, (_, *nodes, _) = _describe(monkeypatch, separate)
    executables = [n.kwargs["executable"] for n in nodes if "executable" in n.kwargs]
    assert executables[-1] == "manipulator_sim" and "computed_torque_controller" in executables
    assert COMPOSED not in executables


def test_a_bad_scenario_stops_the_launch_file_naming_it(monkeypatch):
    from redlink.validation import ParameterError

    with pytest.raises(ParameterError, match="scenario"):
        _describe(monkeypatch, "no_such_scenario")


def test_ros2_launch_finds_the_installed_copy():
    for source in LAUNCH_FILES:
        installed = Path(sys.prefix) / "share" / PACKAGE / "launch" / source.name
        assert installed.read_text() == source.read_text()


@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
@pytest.mark.parametrize("record", ["false", "true"])
def test_the_bringup_launch_file_starts_what_redlink_up_starts(monkeypatch, record):
    """``bringup.launch.py`` is ``redlink up``: real time, standing (the path server, no
    generator), the start configuration found once and handed to the nodes whose role takes
    it as ``sim.q0``; the recorder (on the standing topics, /path_events included) only
    with ``record:=true``."""
    from redlink_nodes.launch_plan import STANDING
    from redlink_nodes.launcher import STANDING_TOPICS, process_parameters, with_start_configuration
    declared, actions = _describe(monkeypatch, "lecture_4r_B", file=BRINGUP_LAUNCH_FILE, record=record)
    assert declared == ["scenario", "record", "bag", "namespace"]
    *rest, on_exit = actions
    nodes = [a for a in rest if type(a).__name__ in ("Node", "LifecycleNode")]
    recorders = [n for n in nodes if n.kwargs["executable"] == "recorder"]
    nodes = [n for n in nodes if n.kwargs["executable"] != "recorder"]
    cfg = with_start_configuration(load_scenario("lecture_4r_B", STANDING))
    executables = [n.kwargs["executable"] for n in nodes]
    assert executables == processes_for(cfg) and set(executables) <= set(EXECUTABLES)
    assert "path_server" in executables and "trajectory_generator" not in executables
    assert len(cfg["sim.q0"]) == 4
    for node in nodes:
        params_file, overrides, wiring, *autostart = node.kwargs["parameters"]
        assert Path(params_file) == scenario_path("lecture_4r_B")
        own = process_parameters(cfg, node.kwargs["executable"])
        # Exactly the standing settings and the start its role takes, with their values.
        assert overrides == {k: v for k, v in {**STANDING, "sim.q0": cfg["sim.q0"]}.items() if k in own}
        assert overrides["sim.mode"] == "realtime"
        assert wiring == {"sim.wait_for_subscribers": 2 if record == "true" else 1}
    by_exe = {n.kwargs["executable"]: n.kwargs["parameters"][1] for n in nodes}
    for exe in ("redundancy_resolver", "realtime_control_loop"):      # the roles that take them
        assert by_exe[exe]["sim.standing"] is True and by_exe[exe]["sim.q0"] == cfg["sim.q0"], exe
    if record == "true":
        (recorder,) = recorders
        (params,) = recorder.kwargs["parameters"]
        assert params["topics"] == [written(t) for t in STANDING_TOPICS] and params["output"] == "the_bag"
    else:
        assert recorders == []
    assert on_exit.args[0].kwargs["target_action"] is nodes[-1]
