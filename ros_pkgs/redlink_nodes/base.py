"""What every redlink node shares: parameters declared from the schema, QoS, diagnostics,
and the ``main()`` shape of ros2/demos.

A node does five things: declare parameters, build core objects from a validated
config, convert incoming messages, call the core, convert and publish. No math here.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
from typing import Any, Callable, Iterable

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from redlink.config import (SPECS, ForeignParameterError, NodeConfig, ParamSpec, check_combined, node_parameters,
                            validate)
from redlink.validation import ParameterError

from . import conversions as cv
from .ros_env import die_with_parent, ignore_stop_signals

#: Pipeline topics: reliable, with a deep history and transient-local durability, so a
#: subscriber that matches late (a slow start) still gets every message of a lockstep run.
PIPELINE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Real time: how far under ``sim.realtime_priority`` the generator's and the resolver's
#: threads run (SCHED_FIFO): on the control path, but after the simulator and controller.
PIPELINE_PRIORITY_BELOW = 5

_TYPES = {"float": ParameterType.PARAMETER_DOUBLE, "int": ParameterType.PARAMETER_INTEGER,
          "bool": ParameterType.PARAMETER_BOOL, "str": ParameterType.PARAMETER_STRING,
          "float[]": ParameterType.PARAMETER_DOUBLE_ARRAY, "str[]": ParameterType.PARAMETER_STRING_ARRAY}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind],
                            description=spec.description + (f" [{spec.unit}]" if spec.unit else ""),
                            additional_constraints="allowed: " + spec.allowed(),
                            read_only=False, dynamic_typing=True)
    # Ranges are shown by `ros2 param describe`; validation itself is the schema's, which
    # also accepts an integer where a float is expected (YAML `omega_n: 30`). Values given
    # at start are checked against the schema before they are declared (RedlinkNode), so
    # rclpy's own range check never turns a bad value into a traceback.
    if spec.kind == "float" and spec.low is not None and spec.high is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    if spec.kind == "int" and spec.low is not None and spec.high is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=0)]
    return d


class ConfigError(SystemExit):
    """Raised at start when a parameter is invalid; the process exits with code 2."""


#: Parameters rclpy itself (or ROS tools) may hand to any node.
ROS_PARAMETERS = ("use_sim_time", "start_type_description_service")


def unknown_parameter(node: Node, known: Iterable[str], role: str | None = None) -> ParameterError | None:
    """The error (one line) for the first parameter given to ``node`` (a params file, ``-p``,
    ``parameter_overrides``) that is neither in ``known`` nor a redlink or ROS parameter,
    naming the nearest valid name; None when every given name is known.

    rclpy ignores overrides that are never declared, so without this a misspelt
    ``controller.omega`` would silently run with the default gain. With ``role`` (the node's
    name in :data:`redlink.config.NODE_PARAMETERS`, or any name for a node outside the
    table, such as the recorder), a scenario parameter addressed to this node alone (``-p``
    on its own command line, or its own section of a params file) that ``known`` lacks is
    refused too, naming the nodes it belongs to (:func:`addressed_parameters`); the same
    name under ``/**`` is for the other nodes of the scenario and is left to them.
    """
    from redlink.validation import nearest_name
    known = set(known)
    valid = sorted(known | set(SPECS) | set(ROS_PARAMETERS))
    for name, param in getattr(node, "_parameter_overrides", {}).items():
        if name in valid or name.startswith("qos_overrides."):
            continue
        nearest = nearest_name(name, sorted(known)) or nearest_name(name, valid)
        hint = f"did you mean {nearest}?" if nearest else "no parameter has a similar name"
        return ParameterError(name, param.value, f"a parameter this node knows ({hint} every parameter is listed "
                                                 f"in docs/interfaces.md)")
    if role is not None:
        for name, value in addressed_parameters(node).items():
            if name in SPECS and name not in known:
                return ForeignParameterError(name, value, role)
    return None


#: The ROS arguments of this process (``rclpy.init``'s), kept by :func:`init_ros`; None
#: when the context was initialised elsewhere (a launcher composing nodes in-process).
_ROS_ARGS: list[str] | None = None
#: More than one node in this process (:func:`spin_nodes`): ``-p`` then addresses them all.
_COMPOSED = False


def _ros_arguments(argv) -> list[tuple[str, str]]:
    """(flag, value) pairs of the ``--ros-args`` part of ``argv`` (``-p``, ``--params-file``, ...)."""
    out, inside, argv = [], False, list(argv)
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif inside and arg.startswith("-") and i + 1 < len(argv) and arg not in ("--enable-rosout-logs",
                                                                                   "--disable-rosout-logs"):
            out.append((arg, argv[i + 1]))
            i += 1
        i += 1
    return out


def _node_pattern_matches(pattern: str, node: Node) -> bool:
    """Does a params-file key (``/ns/name``, ``name``, ``/**/name``) name ``node`` itself,
    by its own name (not a wildcard in the last place)?"""
    import re
    tokens = [t for t in ("/" + pattern.lstrip("/")).split("/") if t]
    if not tokens or "*" in tokens[-1] or tokens[-1] != node.get_name():
        return False
    rx = "".join("(?:/[^/]+)*" if t == "**" else "/" + re.escape(t).replace(r"\*", "[^/]*") for t in tokens)
    return re.fullmatch(rx, node.get_fully_qualified_name()) is not None


def _sections(doc, prefix: str = ""):
    """(node pattern, ros__parameters mapping) of a params-file document, nested namespaces too."""
    if not isinstance(doc, dict):
        return
    for key, value in doc.items():
        if not isinstance(value, dict):
            continue
        pattern = f"{prefix}/{str(key).strip('/')}" if prefix else str(key)
        if "ros__parameters" in value:
            yield pattern, value["ros__parameters"] or {}
        else:
            yield from _sections(value, pattern)


def addressed_parameters(node: Node) -> dict[str, Any]:
    """The parameters given to ``node`` by name: its own sections of the ``--params-file``
    files, and ``-p NAME:=VALUE`` when it is the only node of its process. Sections under a
    wildcard (``/**``) configure every node and are not counted: one scenario file serves
    all the nodes, each taking its own parameters."""
    import yaml

    from redlink.config import flatten
    if _ROS_ARGS is None:
        return {}
    out: dict[str, Any] = {}
    for flag, value in _ros_arguments(_ROS_ARGS):
        if flag == "--params-file":
            try:
                with open(value, encoding="utf-8") as fh:
                    doc = yaml.safe_load(fh)
            except (OSError, yaml.YAMLError):
                continue      # init_ros said so already
            for pattern, params in _sections(doc):
                if _node_pattern_matches(pattern, node) and isinstance(params, dict):
                    out.update(flatten(params))
        elif flag in ("-p", "--param") and not _COMPOSED and ":=" in value:
            name, _, text = value.partition(":=")
            try:
                out[name] = yaml.safe_load(text)
            except yaml.YAMLError:
                out[name] = text
    return out


def params_file_problem(argv) -> str | None:
    """What is wrong with the first ``--params-file`` of ``argv`` that is not a readable
    YAML mapping (one line: path, reason and where), or None."""
    import yaml
    argv = list(argv)
    for i, arg in enumerate(argv[:-1]):
        if arg != "--params-file":
            continue
        path = argv[i + 1]
        try:
            with open(path, encoding="utf-8") as fh:
                doc = yaml.safe_load(fh)
        except OSError as err:
            return f"{path}: {err.strerror} (expected a readable ros__parameters YAML file)"
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
            return (f"{path} is not valid YAML ({getattr(err, 'problem', None) or 'syntax error'}{where}); "
                    f"expected a ros__parameters YAML file")
        if not isinstance(doc, dict):
            return f"{path} holds a {type(doc).__name__}; expected a mapping of node names to ros__parameters"
    return None


def init_ros(args, program: str) -> int | None:
    """``rclpy.init`` for a node's ``main``; a malformed command line or params file (bad
    YAML, a value ROS cannot type) gives one line on stderr and 2 instead of rcl's traceback."""
    from rclpy.signals import SignalHandlerOptions
    from rclpy._rclpy_pybind11 import RCLError
    global _ROS_ARGS
    _ROS_ARGS = list(sys.argv if args is None else args)
    problem = params_file_problem(_ROS_ARGS)
    if problem is not None:   # before rcl, which would log its own error line first
        print(f"{program}: invalid params file: {problem}", file=sys.stderr, flush=True)
        return 2
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as err:
        text = " ".join(str(err).split())
        text = text.split(", at /")[0]   # the C source locations mean nothing to a user
        print(f"{program}: invalid arguments or params file: {text} (expected a ros__parameters YAML file "
              f"and -p NAME:=VALUE)", file=sys.stderr, flush=True)
        return 2
    return None


#: The /diagnostics status of the node that owns a run's time; its last word ends the run.
RUN_STATUS = "redlink/manipulator_sim"
#: How the simulator's status begins when it was stopped from outside before the end.
STOPPED_EARLY = "stopped at step"


def run_end(status, name: str = RUN_STATUS) -> str | None:
    """What a /diagnostics status says about the end of the run: ``"finished"``, the error,
    or the early stop, when it is ``name``'s final word; None for any other status."""
    from diagnostic_msgs.msg import DiagnosticStatus
    if status.name != name:
        return None
    if status.message == "finished" or status.level >= DiagnosticStatus.ERROR \
            or status.message.startswith(STOPPED_EARLY):
        return status.message
    return None


def _array_type(spec: ParamSpec) -> Parameter.Type:
    return Parameter.Type.DOUBLE_ARRAY if spec.kind == "float[]" else Parameter.Type.STRING_ARRAY


def declare_value(node: Node, name: str, value: Any, desc: ParameterDescriptor,
                  array_type: Parameter.Type | None = None) -> None:
    """Declare ``name`` with ``value`` (overrides already applied by the caller). rclpy
    types an empty list as a byte array (and an unset one dumps as ``null``): an empty
    ``value`` is declared unset, given its typed empty value (``array_type``), and only
    then made read-only if ``desc`` says so, so that ``ros2 param get/dump`` show ``[]``
    as a double or string array."""
    if array_type is None or (isinstance(value, list) and value):
        node.declare_parameter(name, value, desc, ignore_override=True)
        return
    import copy
    first = copy.deepcopy(desc)         # rclpy keeps the object it is given
    first.read_only, first.dynamic_typing = False, True
    node.declare_parameter(name, None, first, ignore_override=True)
    node.set_parameters([Parameter(name, array_type, [])])
    if desc.read_only or not desc.dynamic_typing:
        desc.type = array_type.value
        node.set_descriptor(name, desc)


def given_value(spec: ParamSpec, given: Parameter) -> Any:
    """The value of an override for ``spec`` as the schema checks it. rcl reads a YAML ``[]``
    as a parameter without a value (NOT_SET) and a YAML ``null`` as the string "null": for
    a list parameter both mean the empty list (``ros2 param dump`` of an unset parameter
    writes ``null``). Any other string for a list is checked as it is (and refused), never
    iterated into characters."""
    value = given.value
    if spec.kind.endswith("[]"):
        if given.type_ == Parameter.Type.NOT_SET or (isinstance(value, str) and value.strip() in ("null", "~")):
            return []
        if not isinstance(value, str) and value is not None:
            return list(value)
    return value


class RedlinkNode(Node):
    """A node whose parameters come from :data:`redlink.config.SCHEMA`: the ones of its role
    (:data:`redlink.config.NODE_PARAMETERS`, looked up by ``node_name`` as constructed, so a
    remapped name keeps its role).

    Subclasses call ``super().__init__(name)`` and then build from ``self.cfg`` (a
    :class:`~redlink.config.NodeConfig`: only the role's parameters). Dynamic parameters
    (gains, objective) are applied through :meth:`apply_parameters`.
    """

    def __init__(self, node_name: str, *, use_sim_time: bool = True, **kwargs):
        from .services import CallbackLock, ServiceThread
        #: Held around every subscription/timer callback and every parameter change: the
        #: services run on a thread of their own (redlink_nodes.services).
        self.callback_lock = CallbackLock()
        # The simulator owns time: every other node follows /clock. Parameter services:
        # on the service thread (below), answered even while this node's queue is long.
        super().__init__(node_name, parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)],
                         start_parameter_services=False, **kwargs)
        _BUILDING.append(self)   # until spin_nodes has it: destroyed if the build is interrupted
        self.counters: dict[str, int] = {}
        self.status_values: dict[str, str] = {}   # reported in every /diagnostics status
        self.role = node_name
        self._specs = node_parameters(node_name)
        names = [spec.name for spec in self._specs]
        problem = unknown_parameter(self, names, role=node_name)
        if problem is not None:
            self._fail_start(problem)
        overrides = self._parameter_overrides
        values: dict[str, Any] = {}
        for spec in self._specs:
            value = list(spec.default) if isinstance(spec.default, list) else spec.default
            given = overrides.get(spec.name)
            if given is not None:
                try:   # the schema's message, before rclpy's range check would raise
                    value = spec.check(given_value(spec, given))
                except ParameterError as err:
                    self._fail_start(err)
            declare_value(self, spec.name, value, descriptor(spec),
                          _array_type(spec) if spec.kind.endswith("[]") else None)
            values[spec.name] = value
        try:
            self.cfg = NodeConfig(validate(values, names=names), node_name)
        except ParameterError as err:
            self._fail_start(err)
        for name in list(self.cfg):
            if name not in values:
                del self.cfg[name]    # the other roles' defaults: reading one is a bug (NodeConfig)
        self.diagnostics_pub = self.create_publisher(cv.DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        if self.ends_with_run:
            # Started by hand, a node has no launcher to stop it: it ends with the run.
            self.create_subscription(cv.DiagnosticArray, self.diagnostics_pub.topic_name, self._on_run_status,
                                     DIAGNOSTICS_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.service_thread = ServiceThread(self)

    #: Stop (exit code 0) when the simulator's final status says the run is over
    #: (:func:`run_end`); the simulator, which says it, sets False.
    ends_with_run = True

    def _on_run_status(self, msg) -> None:
        for status in msg.status:
            why = run_end(status)
            if why is not None and not getattr(self, "done", True):
                self.get_logger().info(f"the run is over ({status.name.split('/')[-1]}: {why}); {self.get_name()} "
                                       f"stops")
                self.done = True

    def set_parameters_atomically(self, parameter_list):
        """``ros2 param set`` of another role's parameter: refused naming the nodes it belongs
        to (rclpy alone would say only that it is not declared)."""
        for p in parameter_list:
            if p.name in SPECS and not self.has_parameter(p.name):
                return SetParametersResult(successful=False,
                                           reason=str(ForeignParameterError(p.name, p.value, self.role)))
        return super().set_parameters_atomically(parameter_list)

    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        from .services import locked
        return super().create_subscription(msg_type, topic, locked(self.callback_lock, callback), *args, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        from .services import locked
        return super().create_timer(timer_period_sec, locked(self.callback_lock, callback), *args, **kwargs)

    def destroy_node(self) -> None:
        services = getattr(self, "service_thread", None)
        if services is not None:
            services.stop()
        super().destroy_node()

    def _fail_start(self, err: Exception):
        print(f"{self.get_name()}: invalid parameter: {err}", file=sys.stderr, flush=True)
        if getattr(self, "service_thread", None) is not None:
            self.service_thread.stop()   # the node is never spun nor destroyed: no thread may outlive it
            self.service_thread = None
        raise ConfigError(2)

    def build(self, what: str, factory: Callable[[], Any]):
        """Build a core object; a ParameterError becomes the one-line start-up failure."""
        try:
            return factory()
        except ParameterError as err:
            self._fail_start(err)

    # ------------------------------------------------------------- params
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        with self.callback_lock.request():   # between two messages, never inside a step
            return self._set_parameters_locked(params)

    def _set_parameters_locked(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            spec = SPECS.get(p.name)
            if spec is None or spec not in self._specs:
                continue
            if not spec.dynamic and self.configured():
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} is fixed while the node runs; restart with the new value")
            try:
                changes[p.name] = spec.check(given_value(spec, p))
            except ParameterError as err:
                return SetParametersResult(successful=False, reason=str(err))
        if not changes:
            return SetParametersResult(successful=True)
        new_cfg = self.cfg.changed(changes)
        if not self.configured():   # a managed node before configure: checked together, and built, then
            self.cfg = new_cfg
            self.get_logger().info(f"parameters changed (applied at configure): {changes}")
            return SetParametersResult(successful=True)
        try:
            check_combined(new_cfg, [spec.name for spec in self._specs])   # e.g. the gains' stability bound at sim.dt
            self.apply_parameters(new_cfg, changes)
        except ParameterError as err:
            return SetParametersResult(successful=False, reason=str(err))
        self.cfg = new_cfg
        self.get_logger().info(f"parameters changed: {changes}")
        return SetParametersResult(successful=True)

    def configured(self) -> bool:
        """True once the core objects are built (always, but for a managed node before its
        configure transition: redlink_nodes.lifecycle); until then every parameter may be set."""
        return True

    def apply_parameters(self, cfg: dict, changes: dict) -> None:
        """Apply dynamic parameter changes to the core objects (override in nodes); by
        default refused: the node reads it only at start (the simulator's resolver.objective
        chooses the start configuration), and the change belongs where it acts."""
        from redlink.config import nodes_taking
        name = next(iter(changes))
        others = [n for n in nodes_taking(name) if n != self.role]
        raise ParameterError(name, changes[name], f"a change on {' or '.join(others) or 'another node'}: "
                                                  f"{self.role} reads it only at start")

    # -------------------------------------------------------- diagnostics
    def count(self, key: str, by: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + by

    def published(self, pub) -> None:
        """After each publish on a pipeline publisher: in lockstep across hosts, every
        :attr:`AckWindow.WINDOW` messages wait for the readers to acknowledge (:class:`AckWindow`)."""
        window = self.__dict__.get("_ack_window")
        if window is None:
            window = self._ack_window = AckWindow(self)
        window.published(pub)

    def count_dropped(self, total: str, kind: str, text) -> None:
        """Count a dropped input under ``total`` and ``<total>_<kind>``; the first of each
        kind is said once in the log and /diagnostics (``text``: a string, or a callable
        that makes it, for a text that costs something to make)."""
        self.count(total)
        key = f"{total}_{kind}"
        first = key not in self.counters
        self.count(key)
        if first:
            text = text() if callable(text) else text
            self.get_logger().warning(text)
            self.publish_diagnostics(self.get_clock().now().nanoseconds, "warn", text)

    def publish_diagnostics(self, stamp_ns: int, level: str, message: str, **values) -> None:
        merged = dict(self.counters)
        merged.update(self.status_values)
        merged.update(values)
        self.diagnostics_pub.publish(cv.diagnostics_msg(stamp_ns, self.get_name(), level, message, merged))

    # -------------------------------------------------------- real time
    def enter_realtime(self, below: int = 0) -> None:
        """Real time, once: this process's threads under SCHED_FIFO ``sim.realtime_priority``
        − ``below`` (:func:`realtime_scheduling`); what was done goes into /diagnostics
        (``realtime_scheduling``) and the log. Called at a node's first input of the run,
        not at start-up: a FIFO process importing numpy would hold a core from the nodes
        still starting."""
        if "realtime_scheduling" in self.status_values:
            return
        priority = self.cfg["sim.realtime_priority"]
        priority = max(priority - below, 1) if priority > 0 else 0
        self.status_values["realtime_scheduling"] = realtime_scheduling(priority)
        self.get_logger().info(f"real time: {self.status_values['realtime_scheduling']}")


#: Signals that arrived while a node was being built (:func:`_sigterm_as_interrupt`).
_SIGNALLED: list[int] = []
#: Nodes whose constructor :func:`spin_nodes` has not got back yet. A SIGINT in the middle
#: of one (its parameter services already answering on their thread) left the half-built
#: node to the interpreter's teardown, which aborted the process ("terminate called without
#: an active exception", exit -6: 5 of 6 tries when a ``ros2 param dump`` was followed at
#: once by SIGINT); spin_nodes destroys them.
_BUILDING: list = []


def _sigterm_as_interrupt(signum, frame):
    """SIGTERM behaves like Ctrl-C, so every node shuts down through the same clean path.

    The signal is also noted: a KeyboardInterrupt raised while Python runs a ``__del__``
    (llvmlite's, numba's compiler objects collected during a node's start-up) is printed
    as "Exception ignored" and lost, and the node then ran on and never stopped (a test's
    controller did not exit within 30 s of its SIGINT). The spinning loop stops on the note."""
    _SIGNALLED.append(signum)
    raise KeyboardInterrupt


#: Wall time a stopping node waits for its last messages to be acknowledged (s).
FLUSH_TIMEOUT = 5.0

#: The topics a run records (comma-separated, as the recorder is given them), set by the
#: launcher in its nodes' environment when the run records; empty otherwise.
RECORDED_ENV = "REDLINK_RECORDED"
#: Names of the nodes whose readers are the recorder's (it takes on a helper node), and
#: the name rmw_fastrtps gives an endpoint whose node it has not heard of yet: discovered
#: (so matched), its ros_discovery_info still on the way over a lossy link.
RECORDER_READERS = ("_recorder_taker", "recorder", "_NODE_NAME_UNKNOWN_")
#: Wall time a node across hosts waits for the recorder's readers to be discovered (s).
RECORDER_DISCOVERY_TIMEOUT = 10.0


def publishers_awaiting_recorder(node: Node) -> list:
    """Across hosts (``REDLINK_DDS_INTERFACE``) in a recorded run: ``node``'s publishers on
    recorded topics whose recorder reader this process has not discovered yet.

    A writer only waits for the acknowledgements of the readers it has matched: a recorder
    on another host that this process had not discovered yet (discovery packets lost on a
    lossy network) got none of a controller's 600 messages, and the controller stopped
    without waiting (tests/ros/test_multi_host.py, about 1 run in 3). Topics compare by
    their last name, so that an arm's namespace does not matter."""
    from .ros_env import DDS_INTERFACE_ENV
    recorded = {t.rstrip("/").rsplit("/", 1)[-1] for t in os.environ.get(RECORDED_ENV, "").split(",") if t}
    if not recorded or not os.environ.get(DDS_INTERFACE_ENV):
        return []
    out = []
    for pub in list(node.publishers):
        try:
            if pub.topic_name.rsplit("/", 1)[-1] not in recorded:
                continue
            infos = node.get_subscriptions_info_by_topic(pub.topic_name)
        except Exception:  # noqa: BLE001 - the publisher or the context is already gone
            continue
        if not any(i.node_name in RECORDER_READERS for i in infos):
            out.append(pub)
    return out


def await_recorder(node: Node, timeout: float = RECORDER_DISCOVERY_TIMEOUT) -> list[str]:
    """Wait until the recorder's reader is discovered on every recorded topic ``node``
    publishes (:func:`publishers_awaiting_recorder`), at most ``timeout`` s; the topics
    still without it (logged)."""
    import time
    start = time.monotonic()
    waiting = first = publishers_awaiting_recorder(node)
    while waiting and time.monotonic() < start + timeout:
        time.sleep(0.05)
        waiting = publishers_awaiting_recorder(node)
    missing = [p.topic_name for p in waiting]
    if missing:
        node.get_logger().warning(f"the recorder's reader of {', '.join(missing)} not discovered within "
                                  f"{timeout:g} s: its messages may be missing from the bag")
    elif first:
        node.get_logger().info(f"waited {time.monotonic() - start:.2f} s for the recorder's reader of "
                               f"{', '.join(p.topic_name for p in first)} to be discovered")
    return missing


class AckWindow:
    """Lockstep across hosts: every :attr:`WINDOW` messages on a pipeline publisher, wait
    until every reader (the recorder on another host) has acknowledged them all.

    A pipeline writer keeps the last 1000 messages (:data:`PIPELINE_QOS`); a reader that
    falls further behind loses the oldest unacknowledged ones for good. On one host no
    reader does, but across a lossy network each loss stalls its topic until it is
    repaired, and a lockstep run, which goes as fast as its simulator and controller (on
    their own host), outran its recorder: 261 of 2,500 /cp_target lost at 5 % loss (bench
    bench_multi_host.py), so the bag was no longer the one-host bag. Waiting every 500
    messages keeps the unacknowledged ones under the history's depth, so a lockstep run
    goes at the pace of its slowest reader and its bag is complete. Only in lockstep and
    only when the run is open to another host (``REDLINK_DDS_INTERFACE``): on one host the
    wait would cost a heartbeat round (50 ms) for nothing, and in real time no node waits.
    A reader that does not answer within :attr:`TIMEOUT` s (gone, stuck) is not waited for
    again; what it then loses it counts itself."""

    WINDOW = 500
    TIMEOUT = 10.0

    def __init__(self, node: "RedlinkNode"):
        from .ros_env import DDS_INTERFACE_ENV
        self.enabled = node.cfg["sim.mode"] == "lockstep" and bool(os.environ.get(DDS_INTERFACE_ENV))
        self.node = node
        self.counts: dict[int, int] = {}
        self.timeouts = 0

    def published(self, pub) -> None:
        """Call after each publish on ``pub`` (a pipeline publisher)."""
        if not self.enabled:
            return
        k = self.counts.get(id(pub), 0) + 1
        self.counts[id(pub)] = k
        if k % self.WINDOW == 0:
            from rclpy.duration import Duration
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(self.TIMEOUT * 1e9))):
                self.timeouts += 1
                self.enabled = self.timeouts < 3
                self.node.get_logger().warning(
                    f"{pub.topic_name}: a reader did not acknowledge {self.WINDOW} messages within {self.TIMEOUT:g} s"
                    + ("" if self.enabled else "; not waiting for readers any more"))


def flush_publishers(node: Node, timeout: float = FLUSH_TIMEOUT) -> bool:
    """Wait until every subscriber (the recorder) acknowledged every message of ``node``'s
    publishers, at most ``timeout`` s in all; True when all were acknowledged.

    A reliable message lost on the way is only repaired after the writer's next heartbeat
    (seconds with Fast DDS defaults), so a node that exits right away can take the repair,
    and every message queued behind the lost one, with it. Across hosts it first waits for
    the recorder's readers to be discovered (:func:`await_recorder`): a reader not matched
    yet is not waited for, and its history (transient-local) reaches it only once matched.
    """
    import time

    from rclpy.duration import Duration
    ok = not await_recorder(node)
    deadline = time.monotonic() + timeout
    for pub in list(node.publishers):
        left = deadline - time.monotonic()
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(max(left, 0.0) * 1e9))) and ok
        except Exception:  # the publisher or the context is already gone
            ok = False
    return ok


def realtime_scheduling(priority: int, *, calling_thread_priority: int | None = None) -> str:
    """Enter real time: put every thread of this process under SCHED_FIFO ``priority``
    (the calling thread under ``calling_thread_priority`` if given), lock its memory
    (:func:`lock_memory`) and freeze the objects allocated so far out of the garbage
    collector; returns what was done, for /diagnostics.

    Why: on two shared cores the simulator's clock thread and the controller otherwise wait
    for a core behind the other nodes: in real-time mode a third of the periods overran
    (bench/bench_stack.py, docs/performance.md). FIFO threads run as soon as they are
    runnable; ours block on every period, and Linux's RT throttling keeps 5 % of each core
    for the rest. Threads created later inherit the policy of their creator.
    ``priority`` 0, or no permission (CAP_SYS_NICE), leaves normal scheduling.
    """
    import gc
    import os
    # Everything allocated so far (numpy, scipy, rclpy: ~10^5 objects) out of the
    # collector's reach: an old-generation collection over them stops every thread of
    # the process for milliseconds, i.e. several missed periods in a row.
    gc.freeze()
    if priority <= 0:
        return "normal (sim.realtime_priority = 0)"
    if not hasattr(os, "sched_setscheduler"):
        return "normal (no sched_setscheduler on this platform)"
    memory = lock_memory()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    done = 0
    try:
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                done += 1
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
        if calling_thread_priority is not None:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(calling_thread_priority))
    except PermissionError as err:
        normal_scheduling()  # all or nothing: a half-FIFO process would starve its own threads
        return f"normal (SCHED_FIFO not permitted: {err.strerror}; needs CAP_SYS_NICE)"
    return f"SCHED_FIFO {priority} on {done} threads" + (
        f", this thread {calling_thread_priority}" if calling_thread_priority is not None else "") + f"; {memory}"


_memory_locked = False


def lock_memory() -> str:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: every page of the process stays in RAM, and
    pages it maps later are faulted in when mapped, not when first touched in a period.

    Why: a page fault inside a period (first touch of a page, or one the kernel reclaimed)
    can stall the thread for far longer than the period; ros2_control's realtime_tools
    lock memory for the same reason. Here the effect could not be told apart from the
    machine's own noise (docs/performance.md), but it costs only the start-up time (about
    0.1 s, before the clock starts) and the resident memory. Without CAP_IPC_LOCK (or a
    large enough RLIMIT_MEMLOCK) the call fails and the process runs unlocked; the
    returned text, part of ``realtime_scheduling`` in /diagnostics, says so.
    """
    global _memory_locked
    if _memory_locked:
        return "memory locked"
    import ctypes
    import ctypes.util
    import os
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        mcl_current, mcl_future = 1, 2          # <sys/mman.h> on Linux
        if libc.mlockall(mcl_current | mcl_future) != 0:
            return f"memory not locked ({os.strerror(ctypes.get_errno())}; needs CAP_IPC_LOCK)"
    except (OSError, AttributeError) as err:
        return f"memory not locked ({err})"
    _memory_locked = True
    return "memory locked"


def normal_scheduling() -> None:
    """Every thread of this process back to SCHED_OTHER (after a real-time loop; matters
    when the nodes were composed into a longer-lived process)."""
    import os
    if not hasattr(os, "sched_setscheduler"):
        return
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def _check_process_parameters(nodes: list) -> None:
    """Composed nodes: a ``-p`` scenario parameter that none of them declares is refused
    (each node alone cannot tell: ``-p`` addresses every node of the process)."""
    import yaml
    declared = {name for n in nodes for name in n._parameters}
    for flag, value in _ros_arguments(_ROS_ARGS or []):
        name, sep, text = value.partition(":=")
        if flag in ("-p", "--param") and sep and name in SPECS and name not in declared:
            try:
                text = yaml.safe_load(text)
            except yaml.YAMLError:
                pass
            nodes[0]._fail_start(ForeignParameterError(name, text, " and ".join(n.role for n in nodes)))


def spin_node(make_node: Callable[[], Node], args=None) -> int:
    """The ros2/demos main(): init, build, spin on an EventsExecutor, clean shutdown.

    Returns the process exit code: 0, 2 for an invalid parameter, or the node's
    ``exit_code`` attribute (the simulator sets 3 when it diverged or stalled).
    """
    return spin_nodes([make_node], args)


def spin_nodes(makers: list[Callable[[], Node]], args=None, run: Callable | None = None) -> int:
    """:func:`spin_node` for several nodes composed on one executor (built in order).

    The first node leads: the process ends when it is ``done`` and exits with its code.
    ``run(executor, nodes, stopped)``, if given, replaces the spinning loop and returns
    when the run is over; ``stopped()`` turns True at SIGINT/SIGTERM.
    """
    import os
    from rclpy.experimental import EventsExecutor

    # rclpy's own handlers would shut the context down at the first signal, before the
    # node could flush its last messages. While the node is built, SIGINT and SIGTERM raise
    # KeyboardInterrupt; once it spins they only ask the loop to stop (never raising inside
    # a callback), and the node then flushes its publishers and exits.
    failed = init_ros(args, os.path.basename(sys.argv[0]).removesuffix(".py"))
    if failed is not None:
        return failed
    nodes: list[Node] = []
    code = 0
    stop: list[int] = []
    executor = None
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _sigterm_as_interrupt)
    global _COMPOSED
    _COMPOSED = len(makers) > 1
    try:
        die_with_parent(signal.SIGTERM)   # a killed launcher's SIGTERM: the same clean stop
        for make_node in makers:
            nodes.append(make_node())
            _BUILDING.clear()
        node = nodes[0]
        if _COMPOSED:
            _check_process_parameters(nodes)
        # Everything built so far (numpy, scipy, rclpy, the core objects: ~10^5 objects)
        # out of the collector's reach: a full collection over them stopped a node for tens
        # of milliseconds, and a real-time resolver stopped for that long falls behind the
        # clock (its setpoints are then held, issue 12). Later garbage is still collected.
        import gc
        gc.freeze()
        executor = EventsExecutor()
        for sig in (signal.SIGINT, signal.SIGTERM):  # after the EventsExecutor, which installs its own
            signal.signal(sig, lambda signum, frame: stop.append(signum))
        for n in nodes:
            executor.add_node(n)
            n.executor_ref = executor
        stop.extend(_SIGNALLED)          # a signal whose KeyboardInterrupt was lost while building
        if run is not None:
            run(executor, nodes, lambda: bool(stop))
        else:
            # spin_until_future_complete runs the events in C++ (one Python call per 0.1 s,
            # not per message; the timeout lets the loop see a signal).
            done = getattr(node, "done_future", None) or Future()
            while rclpy.ok() and not getattr(node, "done", False) and not stop:
                executor.spin_until_future_complete(done, timeout_sec=0.1)
        code = int(getattr(node, "exit_code", 0))
    except ConfigError as err:
        code = int(err.code)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = int(getattr(nodes[0], "exit_code", 0)) if nodes else 0
    finally:
        for n in nodes:
            try:
                n.on_shutdown()
            except Exception as err:  # a failing shutdown hook must not hide the exit code
                print(f"shutdown hook failed: {err}", file=sys.stderr)
        for n in nodes:
            flush_publishers(n)
        for n in nodes:
            n.destroy_node()
        for n in [b for b in _BUILDING if b not in nodes]:
            try:
                n.destroy_node()     # half built: stops its service thread first
            except Exception as err:  # noqa: BLE001 - what was not built yet cannot be destroyed
                print(f"destroying the half-built node {n.get_name()}: {err}", file=sys.stderr)
        _BUILDING.clear()
        if executor is not None:
            # Explicitly: an EventsExecutor left to the interpreter's teardown aborted the
            # process ("terminate called without an active exception", exit -6) after its
            # node had answered parameter requests (ros2 param dump).
            executor.shutdown()
        rclpy.try_shutdown()
        ignore_stop_signals()
    return code


class ShutdownMixin:
    """``on_shutdown`` hook (publish final diagnostics); ``done`` ends ``spin_node``.

    Setting ``done`` also completes :attr:`done_future`, which the spinning loops wait on.
    """

    _done = False
    exit_code = 0

    @property
    def done(self) -> bool:
        return self._done

    @done.setter
    def done(self, value: bool) -> None:
        self._done = value
        if value and not self.done_future.done():
            self.done_future.set_result(True)

    @functools.cached_property
    def done_future(self) -> Future:
        return Future()

    def on_shutdown(self) -> None:
        pass
