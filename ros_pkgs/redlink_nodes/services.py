"""A node's services on a thread of their own, so that they are answered while the node is busy.

Why: a node's EventsExecutor runs its events one after another in arrival order. A node
that falls behind its messages (the resolver under load in real time) has thousands of
them queued, and a parameter request waits behind all of them: on a loaded machine
``ros2 param get /redundancy_resolver ...`` took 68 s to answer and ``set`` 396 s (issue 12).
The fix is the one the issue names, a separate executor for services: every
:class:`~redlink_nodes.base.RedlinkNode` creates its parameter services (and the
simulator its ``~/fail_joint``) on a hidden helper node, ``_<node>_services`` in the same
namespace and context, spun by a :class:`~rclpy.executors.SingleThreadedExecutor` in a
daemon thread. The services keep their usual names (``/<node>/get_parameters``, ...), so
``ros2 param`` and every client find them as before; only ``ros2 node info`` lists them
under the helper.

Thread safety: a request now runs beside the node's own callbacks. ``RedlinkNode`` holds
``callback_lock`` (a :class:`CallbackLock`) around each of its subscription and timer
callbacks and around a parameter change (``_on_set_parameters``), so a change is applied
between two messages, never in the middle of a step, and before the node's next
message; reading parameters needs no lock. The lock costs 0.1–0.3 µs
per message. Python's GIL still serialises the two threads, but the interpreter hands
it over every 5 ms at the latest (``sys.getswitchinterval``) and whenever the node's
thread waits, so a request waits for at most one callback, not for the whole queue
(bench/bench_services.py measures it, docs/performance.md has the figures).
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import threading
from typing import Any, Callable

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter_service import ParameterService


class CallbackLock:
    """The lock between a node's callbacks and its service thread, with the service first.

    A node working through a queue releases the lock after one callback and takes it
    again for the next at once, still holding the GIL; Python's locks are not fair, so a
    waiting parameter change lost that race for hundreds of milliseconds
    (bench/bench_services.py). Here a waiting request is let in first: the node's
    thread, before its next callback, waits until the request is done (at most
    :attr:`YIELD_TIMEOUT` s, so that a stuck request cannot stall the node). ``with
    lock:`` is the node's side (reentrant), ``with lock.request():`` the service's.
    """

    #: Longest the node's thread waits for a service request before its next callback (s).
    YIELD_TIMEOUT = 0.5

    def __init__(self):
        self.rlock = threading.RLock()
        self.requests = 0            # service requests waiting or running (one service thread)
        self._clear = threading.Event()
        self._clear.set()

    def let_requests_in(self) -> None:
        """The node's thread, before a callback, while ``requests``: wait for them (unless
        this thread holds the lock already, in a nested callback)."""
        if not self.rlock._is_owned():
            self._clear.wait(self.YIELD_TIMEOUT)

    def __enter__(self):
        if self.requests:
            self.let_requests_in()
        return self.rlock.__enter__()

    def __exit__(self, *exc) -> None:
        self.rlock.__exit__(*exc)

    @contextlib.contextmanager
    def request(self):
        """A service request's turn: taken before the node's next callback."""
        self.requests += 1
        self._clear.clear()
        try:
            with self.rlock:
                yield self
        finally:
            self.requests -= 1
            if not self.requests:
                self._clear.set()


def locked(lock: CallbackLock, callback: Callable) -> Callable:
    """``callback`` run under ``lock`` (:class:`CallbackLock`), with the same arity (rclpy
    passes the message info to a subscription callback that takes two arguments). Inlined
    for speed: this wraps every message of the 1 kHz path (~0.2 µs)."""
    rlock = lock.rlock
    try:
        inspect.signature(callback).bind(object(), object())
        two = True
    except TypeError:
        two = False
    if two:
        def with_info(msg, info):
            if lock.requests:
                lock.let_requests_in()
            with rlock:
                return callback(msg, info)
        return functools.wraps(callback)(with_info)
    try:
        inspect.signature(callback).bind()
        none = True
    except TypeError:
        none = False
    if none:   # a timer callback
        def without_args():
            if lock.requests:
                lock.let_requests_in()
            with rlock:
                return callback()
        return functools.wraps(callback)(without_args)

    def with_msg(msg):
        if lock.requests:
            lock.let_requests_in()
        with rlock:
            return callback(msg)
    return functools.wraps(callback)(with_msg)


class _ServiceHost:
    """``node`` for rclpy's :class:`ParameterService`, except that its services are created
    on the helper node (names relative to the same namespace resolve to the same names)."""

    def __init__(self, node, helper):
        self._node, self._helper = node, helper

    def create_service(self, *args: Any, **kwargs: Any):
        return self._helper.create_service(*args, **kwargs)

    def __getattr__(self, name: str):
        return getattr(self._node, name)


#: Nice value of the service thread: a request wakes it ahead of the normal threads of a
#: loaded machine (CFS weight ~10x that of nice 0). Needs CAP_SYS_NICE; without it the
#: thread stays at the process's value. A thread under SCHED_FIFO (the real-time
#: processes put all their threads there) is not affected by nice.
SERVICE_NICE = -10


def _raise_priority() -> None:
    import os
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), SERVICE_NICE)
    except (OSError, AttributeError):
        pass


class ServiceThread:
    """The helper node and the thread that answers its services (see the module docstring).

    :meth:`create_service` puts another service of ``node`` there (the name is expanded
    against ``node``: ``~/fail_joint`` is ``/<node>/fail_joint``); :meth:`stop` ends the
    thread and destroys the helper (``RedlinkNode.destroy_node`` calls it).
    """

    def __init__(self, node):
        import rclpy

        self.node = node
        self.helper = rclpy.create_node(f"_{node.get_name()}_services", namespace=node.get_namespace(),
                                        context=node.context, use_global_arguments=False, enable_rosout=False,
                                        start_parameter_services=False)
        self._host = _ServiceHost(node, self.helper)   # kept: ParameterService holds only a weak reference
        self.parameter_service = ParameterService(self._host)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(self.helper)
        self.thread = threading.Thread(target=self._spin, name=f"{node.get_name()} services", daemon=True)
        self.thread.start()

    def create_service(self, srv_type, name: str, callback, **kwargs):
        full = self.node.resolve_service_name(name)
        return self.helper.create_service(srv_type, full, callback, **kwargs)

    def _spin(self) -> None:
        _raise_priority()
        try:
            self.executor.spin()    # blocks in rcl's wait; shutdown() wakes it
        except (ExternalShutdownException, RuntimeError):
            pass                    # the context went down first
        except Exception as err:    # noqa: BLE001 - a dying service thread must say why, not kill the node
            try:
                self.node.get_logger().error(f"service thread stopped: {err}")
            except Exception:
                pass

    def stop(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:
            pass
        self.thread.join(timeout=2.0)
        try:
            self.helper.destroy_node()
        except Exception:
            pass
