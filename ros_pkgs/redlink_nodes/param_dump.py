"""``redlink param dump NODE``: a running node's parameters as a params file, the way
``ros2 param dump`` writes it.

There is no ``ros2`` command line in the wheels, so this does what ros2param's ``dump``
verb does (ros2cli, ``ros2param/verb/dump.py``): the node's ``list_parameters`` service
for the names, ``get_parameters`` for the values, each value by its type (an unset one
as ``null``), nested at the dots and written as ``/<node>: ros__parameters: {...}``
(``yaml.dump``, block style, sorted). The file reloads with ``--params-file``: every
redlink parameter has a typed value, so an empty list is dumped as ``[]``
(:class:`redlink_nodes.base.RedlinkNode` declares it as an empty double or string array).

The test of the round trip (tests/ros/test_param_dump.py) and the command use this one
function.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import yaml


#: s before a request without an answer is sent again.
RETRY = 2.0


def parameter_value(value) -> Any:
    """The Python value of an ``rcl_interfaces/ParameterValue``, by its type (as ros2param's
    ``get_value``: None when unset)."""
    from rcl_interfaces.msg import ParameterType as T
    field = {T.PARAMETER_BOOL: "bool_value", T.PARAMETER_INTEGER: "integer_value",
             T.PARAMETER_DOUBLE: "double_value", T.PARAMETER_STRING: "string_value",
             T.PARAMETER_BYTE_ARRAY: "byte_array_value", T.PARAMETER_BOOL_ARRAY: "bool_array_value",
             T.PARAMETER_INTEGER_ARRAY: "integer_array_value", T.PARAMETER_DOUBLE_ARRAY: "double_array_value",
             T.PARAMETER_STRING_ARRAY: "string_array_value"}.get(value.type)
    if field is None:
        return None
    out = getattr(value, field)
    return out if field.endswith(("bool_value", "integer_value", "double_value", "string_value")) else list(out)


def _nest(tree: dict, name: str, value: Any) -> None:
    head, dot, rest = name.partition(".")
    if dot:
        _nest(tree.setdefault(head, {}), rest, value)
    else:
        tree[name] = value


def dump(node, executor, target: str, timeout: float = 10.0) -> dict:
    """``{full name: {"ros__parameters": {...}}}`` of the node named ``target`` (``/name``
    or ``name``), asked from ``node`` (spun by ``executor``); raises RuntimeError naming
    the service that did not answer within ``timeout`` s."""
    from rcl_interfaces.srv import GetParameters, ListParameters

    full = target if target.startswith("/") else "/" + target

    def call(srv, name, request):
        client = node.create_client(srv, f"{full}/{name}")
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"no service {full}/{name} within {timeout:g} s: is {full} running "
                               f"(on this ROS_DOMAIN_ID)?")
        # A fresh client's response reader may match the server after the request went
        # out (the service looks ready as soon as its request reader matched): the answer
        # is then lost, so ask again.
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=min(RETRY, deadline - time.monotonic()))
            if future.done() and future.result() is not None:
                return future.result()
            client.remove_pending_request(future)
        raise RuntimeError(f"{full}/{name} did not answer within {timeout:g} s")

    names = sorted(call(ListParameters, "list_parameters", ListParameters.Request()).result.names)
    values = call(GetParameters, "get_parameters", GetParameters.Request(names=names)).values
    params: dict = {}
    for name, value in zip(names, values):
        _nest(params, name, parameter_value(value))
    return {full: {"ros__parameters": params}}


def to_yaml(tree: dict) -> str:
    """As ``ros2 param dump`` prints it."""
    return yaml.dump(tree, default_flow_style=False)


def main(argv: list[str]) -> int:
    """``redlink param dump NODE [-o FILE] [--timeout S]`` on the current ROS environment."""
    import argparse

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    parser = argparse.ArgumentParser(prog="redlink param dump",
                                     description="a running node's parameters as a --params-file YAML")
    parser.add_argument("node", help="node name, e.g. /computed_torque_controller")
    parser.add_argument("-o", "--output", help="write here instead of printing")
    parser.add_argument("--timeout", type=float, default=10.0, help="s to wait for the node's services")
    args = parser.parse_args(argv)
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("_redlink_param_dump", context=context, start_parameter_services=False,
                             enable_rosout=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        text = to_yaml(dump(node, executor, args.node, args.timeout))
    except RuntimeError as err:
        print(f"redlink param dump: {err}", file=sys.stderr)
        return 1
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if args.output:
        with open(args.output, "w", encoding="utf-8") as fh:
            fh.write(text)
    else:
        print(text, end="")
    return 0
