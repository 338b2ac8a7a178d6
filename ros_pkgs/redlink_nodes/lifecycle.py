"""Managed (lifecycle) nodes: the controller and the simulator, as ros2_control's controllers are.

A managed node (rclpy's :class:`rclpy.lifecycle.LifecycleNode`, the ROS 2 node lifecycle)
moves between the primary states *unconfigured*, *inactive*, *active* and *finalized* only
through transitions that someone requests with the standard services
``/<node>/change_state`` (``lifecycle_msgs/srv/ChangeState``), and reads with
``/<node>/get_state``, ``/<node>/get_available_states``, ``/<node>/get_available_transitions``
and ``/<node>/get_transition_graph``. What each transition does here:

* **configure** (unconfigured → inactive): check the parameters together (the schema's
  combined checks, :func:`redlink.config.validate`) and build the core objects, the
  publishers, subscriptions and timers (``configure_node``). A bad value: FAILURE, the
  one-line reason in the log, and the node stays unconfigured (set a better value and
  configure again). Parameters that are fixed while the node runs may be set while it is
  unconfigured: they are checked at configure.
* **activate** (inactive → active): the node starts answering / stepping (``activate_node``).
* **deactivate** (active → inactive): the node holds (``deactivate_node``): the controller
  sends the holding torque, the simulator stops time.
* **cleanup** (inactive → unconfigured): everything configure built is destroyed and the
  model dropped; a new configure starts over (the simulator from step 0).
* **shutdown** (any → finalized): the node ends; the process exits (code 2 if the last
  configure failed, see below).

``lifecycle.autostart`` (default true) says who drives: true, the node configures and
activates itself as soon as it is built, so ``ros2 run`` / ``python -m`` by hand behaves as
an unmanaged node always did (a configure that fails is the usual start-up failure: one
line on stderr, exit code 2). ``redlink run`` and the launch file start the managed nodes
with ``lifecycle.autostart:=false`` and drive configure then activate themselves
(:func:`drive`), controller before simulator, so that the simulator's first state always
finds an active controller (lockstep stays deterministic); a configure that fails there is
followed by a shutdown request, and the node exits 2 with the same line.

Transitions run on the node's own executor thread, between two messages (and under
``callback_lock``, so never inside a parameter change); the lifecycle services are the
node's own, not on the service thread of :mod:`redlink_nodes.services`: a transition
must not run in the middle of a step.

Publishers are plain publishers, not lifecycle publishers: the controller keeps
publishing while it is inactive (the holding torque), and a plain publisher costs
nothing extra on the 1 kHz path (docs/performance.md).
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from typing import Callable, Iterable

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from redlink.config import NodeConfig, validate
from redlink.validation import ParameterError

from .base import RedlinkNode, ShutdownMixin

SUCCESS, FAILURE, ERROR = (TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE,
                           TransitionCallbackReturn.ERROR)

#: s: a node that is shut down through its service ends this much later, so that the
#: service's reply still reaches the caller (a reply has no wait-for-acknowledgement).
SHUTDOWN_GRACE = 0.3


class ManagedNode(ShutdownMixin, RedlinkNode, LifecycleNode):
    """A :class:`~redlink_nodes.base.RedlinkNode` that is a lifecycle node.

    Subclasses build in ``configure_node()`` (everything they create there with
    ``create_publisher`` / ``create_subscription`` / ``create_timer``, or hand to
    :meth:`own`, is destroyed at cleanup), drop their core objects in ``drop_model()``,
    and act in ``activate_node()`` / ``deactivate_node()``; ``__init__`` ends with
    :meth:`start_lifecycle`. :attr:`active` is True while active.
    """

    def __init__(self, node_name: str, **kwargs):
        # Before Node.__init__, which already creates publishers through create_publisher.
        self._entities: list[tuple[Callable, object]] = []
        self._recording = False
        self._autostarting = False
        #: The ParameterError (or text) of the last configure that failed; None after a success.
        self.configure_error = None
        self.active = False
        super().__init__(node_name, **kwargs)

    # ------------------------------------------------------------ hooks
    def configure_node(self) -> None:
        """Build from ``self.cfg``; raise ParameterError for a bad value."""

    def drop_model(self) -> None:
        """Forget the core objects (cleanup, or a configure that failed half way)."""

    def activate_node(self) -> None:
        pass

    def deactivate_node(self) -> None:
        pass

    def on_process_end(self) -> None:
        """The process ends (a signal, or the run is over): the last status (spin_nodes)."""

    # ----------------------------------------------------------- helpers
    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active', 'finalized' (or a transition's label)."""
        return self._state_machine.current_state[1]

    def configured(self) -> bool:
        return self.lifecycle_state not in ("unconfigured", "configuring", "finalized")

    def build(self, what: str, factory):
        """A managed node's builds fail the configure transition, not the process."""
        return factory()

    def own(self, destroy: Callable, entity):
        """Destroy ``entity`` with ``destroy(entity)`` at cleanup (if made during configure)."""
        if self._recording:
            self._entities.append((destroy, entity))
        return entity

    # What configure makes is destroyed at cleanup while the EventsExecutor spins: such an
    # entity gets no QoS event handlers (not even rclpy's default incompatible-QoS warning).
    # An event (a peer with incompatible QoS, a match) that reaches the handler of a
    # destroyed entity raises InvalidHandle in the executor or crashes it with SIGSEGV
    # (rclpy#1644): on CI a simulator vanished right after its cleanup. The peer with the
    # incompatible QoS still gets the warning in its own log.
    def create_publisher(self, *args, **kwargs):
        if self._recording and kwargs.get("event_callbacks") is None:
            from rclpy.event_handler import PublisherEventCallbacks
            kwargs["event_callbacks"] = PublisherEventCallbacks(use_default_callbacks=False)
        return self.own(self.destroy_publisher, super().create_publisher(*args, **kwargs))

    def create_subscription(self, *args, **kwargs):
        if self._recording and kwargs.get("event_callbacks") is None:
            from rclpy.event_handler import SubscriptionEventCallbacks
            kwargs["event_callbacks"] = SubscriptionEventCallbacks(use_default_callbacks=False)
        return self.own(self.destroy_subscription, super().create_subscription(*args, **kwargs))

    def create_timer(self, *args, **kwargs):
        return self.own(self.destroy_timer, super().create_timer(*args, **kwargs))

    def _destroy_entities(self) -> None:
        while self._entities:
            destroy, entity = self._entities.pop()
            try:
                destroy(entity)
            except Exception as err:  # noqa: BLE001 - cleanup goes on; say what stayed
                self.get_logger().warning(f"cleanup: could not destroy {entity}: {err}")

    def start_lifecycle(self) -> None:
        """End of ``__init__``: configure and activate now (``lifecycle.autostart``), or
        wait unconfigured for whoever manages the node."""
        if not self.cfg["lifecycle.autostart"]:
            self.get_logger().info(f"unconfigured; waiting for configure and activate on "
                                   f"{self.resolve_service_name('~/change_state')} (lifecycle.autostart is false)")
            return
        self._autostarting = True    # a failure is the start-up's one line on stderr, not a log line too
        try:
            if self.trigger_configure() != SUCCESS:
                self._fail_start(self.configure_error or RuntimeError("configure failed"))
            self.trigger_activate()
        finally:
            self._autostarting = False

    # ------------------------------------------------------- transitions
    def _transition(self, name: str, body: Callable[[], None]) -> TransitionCallbackReturn:
        try:
            with self.callback_lock:
                body()
        except ParameterError as err:
            self.configure_error = err
            self._destroy_entities()
            self.drop_model()
            if not self._autostarting:
                self.get_logger().error(f"{name} failed: invalid parameter: {err}")
            return FAILURE
        except Exception as err:  # noqa: BLE001 - rclpy would turn it into ERROR without a word
            self.configure_error = err
            self.get_logger().error(f"{name} failed: {err}\n{traceback.format_exc()}")
            return ERROR
        return SUCCESS

    def on_configure(self, state) -> TransitionCallbackReturn:
        def body():
            self.configure_error = None
            # The combined checks again, over this node's own parameters (base.RedlinkNode).
            self.cfg = NodeConfig(validate(dict(self.cfg), names=[spec.name for spec in self._specs]), self.role)
            self._recording = True
            try:
                self.configure_node()
            finally:
                self._recording = False
        result = self._transition("configure", body)
        if result == SUCCESS:
            self.get_logger().info("configured (inactive)")
        return result

    def on_activate(self, state) -> TransitionCallbackReturn:
        def body():
            self.active = True
            self.activate_node()
        result = self._transition("activate", body)
        if result == SUCCESS:
            self.get_logger().info("active")
        return result

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        def body():
            self.active = False
            self.deactivate_node()
        result = self._transition("deactivate", body)
        if result == SUCCESS:
            self.get_logger().info("inactive")
        return result

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        def body():
            self._destroy_entities()
            self.drop_model()
        result = self._transition("cleanup", body)
        if result == SUCCESS:
            self.get_logger().info("cleaned up (unconfigured)")
        return result

    def on_error(self, state) -> TransitionCallbackReturn:
        """A transition raised: drop everything and go back to unconfigured."""
        self.active = False
        self._destroy_entities()
        self.drop_model()
        return SUCCESS

    def on_shutdown(self, state=None):
        """Two hooks in one name: rclpy's lifecycle calls ``on_shutdown(state)`` for the
        shutdown transition; ``spin_nodes`` calls ``on_shutdown()`` as the process ends."""
        if state is None:
            return self.on_process_end()

        def body():
            if self.active:
                self.active = False
                self.deactivate_node()
            self.shutdown_node()
        result = self._transition("shutdown", body)
        if self.configure_error is not None and isinstance(self.configure_error, ParameterError):
            # Driven by a manager after a failed configure: end as an unmanaged node would have.
            print(f"{self.get_name()}: invalid parameter: {self.configure_error}", file=sys.stderr, flush=True)
            self.exit_code = 2
        self.get_logger().info("finalized: the process ends")
        # A moment later, so that the reply to change_state goes out first (the spinning
        # loops wait on done_future with a timeout, so a completion from this thread is seen).
        import threading
        threading.Timer(SHUTDOWN_GRACE, setattr, (self, "done", True)).start()
        return result

    def shutdown_node(self) -> None:
        """What the shutdown transition does before the process ends (default: nothing)."""

    def destroy_node(self) -> None:
        """Also the lifecycle state machine: it holds the rcl node (and its services), which
        otherwise outlive ``destroy_node`` in a process that goes on (a ``--single-process``
        run left its controller and simulator in the graph, answering nothing)."""
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()


# ----------------------------------------------------- driving (a manager)
def change_state(node, executor, target: str, transition: str, *, timeout: float = 120.0,
                 alive: Callable[[], bool] = lambda: True) -> bool | None:
    """Request ``transition`` (a label: configure, activate, deactivate, cleanup, shutdown)
    of the managed node ``target`` (a node name, resolved against ``node``'s namespace),
    as ``ros2 lifecycle set`` does, spinning ``executor``; returns the reply's success, or
    None when the service did not appear / answer within ``timeout`` s or ``alive()`` turned
    False meanwhile."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    client = _client(node, ChangeState, target, "change_state")
    if not _wait(executor, client.service_is_ready, timeout, alive):
        return None
    request = ChangeState.Request()
    # By label: the shutdown transition has one label and three ids (one per primary state).
    request.transition = Transition(label=transition)
    future = client.call_async(request)
    if not _wait(executor, future.done, timeout, alive):
        return None
    return bool(future.result().success)


def get_state(node, executor, target: str, *, timeout: float = 20.0) -> str | None:
    """The primary state's label of ``target`` (``ros2 lifecycle get``), None if no answer."""
    from lifecycle_msgs.srv import GetState
    client = _client(node, GetState, target, "get_state")
    if not _wait(executor, client.service_is_ready, timeout, lambda: True):
        return None
    future = _ask(executor, client, GetState.Request(), timeout)
    return None if future is None else future.result().current_state.label


#: s: a read-only query (get_state, get_available_transitions) unanswered this long is sent
#: again: rmw_fastrtps drops a response to a client it has not matched yet ("failed to send
#: response (timeout)"), and a test's probe then waited its whole timeout for nothing.
ASK_AGAIN = 2.0


def _ask(executor, client, request, timeout: float):
    """The first answered future of ``request``, sent again every :data:`ASK_AGAIN` s
    until ``timeout`` (only for requests that change nothing); None without an answer."""
    deadline = time.monotonic() + timeout
    futures = []
    while time.monotonic() < deadline:
        futures.append(client.call_async(request))
        if _wait(executor, lambda: any(f.done() for f in futures), min(ASK_AGAIN, deadline - time.monotonic()),
                 lambda: True):
            return next(f for f in futures if f.done())
    return None


def available_transitions(node, executor, target: str, *, timeout: float = 20.0) -> list[str] | None:
    """Labels of the transitions ``target`` offers now (``ros2 lifecycle list``)."""
    from lifecycle_msgs.srv import GetAvailableTransitions
    client = _client(node, GetAvailableTransitions, target, "get_available_transitions")
    if not _wait(executor, client.service_is_ready, timeout, lambda: True):
        return None
    future = _ask(executor, client, GetAvailableTransitions.Request(), timeout)
    return None if future is None else [t.transition.label for t in future.result().available_transitions]


def _client(node, srv_type, target: str, service: str):
    cache = node.__dict__.setdefault("_lifecycle_clients", {})
    key = (target, service)
    if key not in cache:
        cache[key] = node.create_client(srv_type, f"{target.rstrip('/')}/{service}")
    return cache[key]


def _wait(executor, condition: Callable[[], bool], timeout: float, alive: Callable[[], bool]) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline or not alive():
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


def drive(names: list[str], env: dict, *, alive: Callable[[], bool] = lambda: True,
          timeout: float = 120.0, namespace: str = "/") -> tuple[str, str, bool | None] | None:
    """What ``redlink run`` does for its managed nodes: configure each of ``names`` in order,
    then activate each in order, from a short-lived node of its own in the run's domain
    (``env``: the run's ROS environment, :func:`redlink_nodes.ros_env.ros_environment`),
    in the arm's ``namespace``.

    Returns None when every transition succeeded, else (node, transition, reply) of the
    first that did not (reply False: refused, e.g. a configure that failed, the node then
    gets a shutdown request so that it exits with code 2 and its one line; None: no
    answer in ``timeout`` s or ``alive()`` turned False).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from .ros_env import environment

    keys = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR", "FASTRTPS_DEFAULT_PROFILES_FILE",
            "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")
    failed = None
    with environment(env, keys):   # rcl and Fast DDS read these when the participant is created
        context = rclpy.Context()
        try:
            rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
            # In the arm's namespace: the managed nodes' relative names resolve into it.
            node = rclpy.create_node("_redlink_lifecycle_manager", namespace=namespace, context=context,
                                     enable_rosout=False, start_parameter_services=False)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            try:
                for transition in ("configure", "activate"):
                    for name in names:
                        reply = change_state(node, executor, name, transition, timeout=timeout, alive=alive)
                        if not reply:
                            failed = (name, transition, reply)
                            if reply is False and transition == "configure":
                                change_state(node, executor, name, "shutdown", timeout=10.0, alive=alive)
                            return failed
            finally:
                executor.remove_node(node)
                node.destroy_node()
                executor.shutdown()
        finally:
            rclpy.try_shutdown(context=context)
    return failed


USAGE = """usage: python -m redlink_nodes.lifecycle drive NODE [NODE ...]   configure, then activate, each in order
       python -m redlink_nodes.lifecycle set NODE TRANSITION      configure | activate | deactivate | cleanup | shutdown
       python -m redlink_nodes.lifecycle get NODE                 print the node's state
(ros2 lifecycle set/get where there is no ros2 CLI; the ROS environment is this process's)"""


def main(argv=None) -> int:
    """The lifecycle manager as a process (:func:`drive`, which ``redlink run`` calls in its
    own process), and a stand-in for ``ros2 lifecycle`` by hand. Exit codes: 0 done; 2 a configure was refused
    (that node was then shut down: it exits 2 with its line) or bad arguments; 4 no answer
    within 120 s; 1 a transition other than configure was refused."""
    import os
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) < 2 or argv[0] not in ("drive", "set", "get") or (argv[0] == "set" and len(argv) != 3) \
            or (argv[0] == "get" and len(argv) != 2):
        print(USAGE, file=sys.stderr)
        return 2
    verb, names = argv[0], argv[1:]
    if verb == "drive":
        failed = drive(names, dict(os.environ))
        if failed is None:
            return 0
        node, transition, reply = failed
        print(f"lifecycle: {node} {'refused' if reply is False else 'did not answer'} {transition}",
              file=sys.stderr, flush=True)
        return 2 if reply is False and transition == "configure" else (4 if reply is None else 1)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init()
    node = rclpy.create_node("_redlink_lifecycle_cli", enable_rosout=False, start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        if verb == "get":
            label = get_state(node, executor, names[0])
            print(label or f"{names[0]}: no answer")
            return 0 if label else 4
        if names[1] not in ("configure", "activate", "deactivate", "cleanup", "shutdown"):
            print(f"lifecycle: transition = {names[1]!r} is not allowed: one of configure, activate, deactivate, "
                  f"cleanup, shutdown", file=sys.stderr)
            return 2
        reply = change_state(node, executor, names[0], names[1])
        print({True: "Transitioning successful", False: "Transitioning failed", None: "no answer"}[reply])
        return 0 if reply else (1 if reply is False else 4)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
