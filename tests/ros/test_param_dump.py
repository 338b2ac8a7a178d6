"""Parameters as ROS users expect them (issue 13), on real node processes.

* Each node declares only its role's parameters (:data:`redlink.config.NODE_PARAMETERS`):
  ``list_parameters`` gives exactly those (plus rclpy's own two).
* ``ros2 param dump`` of every node (``redlink_nodes.param_dump``, the ros2param recipe:
  list_parameters + get_parameters -> ``/<node>: ros__parameters:``) reloads with
  ``--params-file`` to the same values: a second dump equals the first. Empty lists dump
  as typed empty arrays (``[]``, a double or string array), never ``null``.
* ``ros2 param set`` of another role's parameter is refused naming the nodes it belongs
  to; given at start by name (``-p``, the node's own params-file section), the node exits
  2 with that line, while the same name under ``/**`` (a scenario file) is left to the
  other nodes.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
import yaml

from redlink.config import SCENARIO_DIR, node_parameters
from redlink_nodes import param_dump
from test_node_behaviour import probe  # noqa: F401  (the fixture: the test process as an rclpy node)

PARAMS = SCENARIO_DIR / "lecture_4r_B.yaml"
ROS_OWN = {"use_sim_time", "start_type_description_service"}
MODULES = {"trajectory_generator": "redlink_nodes.trajectory_generator",
           "redundancy_resolver": "redlink_nodes.redundancy_resolver",
           "computed_torque_controller": "redlink_nodes.computed_torque_controller",
           "manipulator_sim": "redlink_sim.manipulator_sim",
           "recorder": "redlink_nodes.recorder"}


def _flat(tree, prefix=""):
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _dump(probe, name, proc):
    """Wait for the node's parameter services, then dump it (as ros2 param dump)."""
    from rcl_interfaces.srv import ListParameters
    client = probe.node.create_client(ListParameters, f"/{name}/list_parameters")

    def ready():
        if not proc.alive():
            pytest.fail(f"{name} exited with code {proc.popen.returncode}\n{proc.output()}")
        return client.service_is_ready()
    probe.spin_until(ready, message=f"{name}'s parameter services")
    probe.node.destroy_client(client)
    return param_dump.dump(probe.node, probe.executor, name, timeout=20.0)


def _stop(proc):
    """SIGINT; the node stops within 30 s with exit 0: any other exit, or none, fails."""
    code = proc.stop(timeout=30)
    assert code == 0, (code, proc.output())


def test_a_node_stops_after_a_param_dump(procs, probe):
    """After a ``ros2 param dump`` from a probe that stays on the domain, SIGINT at once
    stops the node within 30 s with exit 0. The SIGINT lands while the node is still being
    built (its parameter services answer from their own thread before its constructor
    returns): that half-built node was left to the interpreter's teardown, which aborted
    ('terminate called without an active exception', -6) in 5 of 6 tries; spin_nodes now
    destroys it (redlink_nodes.base._BUILDING)."""
    ctl = _start(procs, "computed_torque_controller", PARAMS)
    _dump(probe, "computed_torque_controller", ctl)
    _stop(ctl)


def _start(procs, name, params_file, extra=()):
    return procs.start_python(["-m", MODULES[name], "--ros-args", "--params-file", str(params_file), *extra],
                              name=name)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_param_dump_reloads_to_the_same_values(name, procs, probe, run_dir):
    extra = ()
    if name == "recorder":
        bag = run_dir / "bag"
        extra = ("-p", f"output:={bag}", "-p", "topics:=[/joint_states]")
    first = _start(procs, name, PARAMS, extra)
    dumped = _dump(probe, name, first)
    assert list(dumped) == [f"/{name}"]
    values = _flat(dumped[f"/{name}"]["ros__parameters"])
    assert None not in values.values(), {k: v for k, v in values.items() if v is None}
    if name != "recorder":
        assert set(values) == {s.name for s in node_parameters(name)} | ROS_OWN
    _stop(first)
    if name == "recorder":
        assert values["exclude_topics"] == [] and values["types"] == []
        shutil.rmtree(bag)          # the output must not exist: the reload records anew
    dump_file = run_dir / f"{name}.dump.yaml"
    dump_file.write_text(param_dump.to_yaml(dumped))
    assert ": null" not in dump_file.read_text()
    second = _start(procs, name, dump_file)
    again = _dump(probe, name, second)
    assert again == dumped
    _stop(second)


def test_empty_lists_are_typed_arrays(procs, probe):
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters
    ctl = _start(procs, "computed_torque_controller", PARAMS)
    _dump(probe, "computed_torque_controller", ctl)
    client = probe._client(GetParameters, "/computed_torque_controller/get_parameters")
    names = ["mechanism.lengths", "controller.kp", "sim.failures", "provenance.writers"]
    values = probe.call(client, GetParameters.Request(names=names), "get_parameters").values
    assert [v.type for v in values] == [ParameterType.PARAMETER_DOUBLE_ARRAY] * 2 + \
        [ParameterType.PARAMETER_STRING_ARRAY] * 2
    # Another role's parameter at run time: refused, naming where it belongs.
    result = probe.set_parameter("computed_torque_controller", "resolver.objective", "manipulability")
    assert not result.successful
    assert "resolver.objective = 'manipulability' is not a parameter of computed_torque_controller" in result.reason
    assert "redundancy_resolver" in result.reason
    _stop(ctl)


def test_a_null_from_an_old_dump_is_the_empty_list(procs, probe, run_dir):
    """rcl reads a YAML null as the string "null": for a list parameter it is the empty
    list, not the characters n, u, l, l (issue 13)."""
    old = run_dir / "old_dump.yaml"
    old.write_text(yaml.safe_dump({"/computed_torque_controller": {"ros__parameters": {
        "mechanism": {"preset": "4R", "lengths": None}, "controller": {"kp": None}}}}))
    ctl = _start(procs, "computed_torque_controller", old)
    dumped = _dump(probe, "computed_torque_controller", ctl)
    params = dumped["/computed_torque_controller"]["ros__parameters"]
    assert params["mechanism"]["lengths"] == [] and params["controller"]["kp"] == []
    _stop(ctl)


@pytest.mark.parametrize("how", ["-p", "own section"])
def test_another_roles_parameter_given_by_name_is_refused_at_start(how, ros_env, run_dir):
    args = ["-p", "resolver.objective:=manipulability"]
    if how == "own section":
        own = run_dir / "own.yaml"
        own.write_text(yaml.safe_dump({"/computed_torque_controller": {"ros__parameters": {
            "resolver": {"objective": "manipulability"}}}}))
        args = ["--params-file", str(own)]
    out = subprocess.run([sys.executable, "-m", MODULES["computed_torque_controller"], "--ros-args", *args],
                         capture_output=True, text=True, env=ros_env, cwd=run_dir, timeout=120)
    err = [line for line in out.stderr.splitlines() if line.strip()]
    assert out.returncode == 2, out
    assert len(err) == 1 and ("resolver.objective = 'manipulability' is not a parameter of "
                              "computed_torque_controller (it belongs to redundancy_resolver") in err[0], err
