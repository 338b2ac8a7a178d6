"""Single nodes against a probe: the test process itself is an rclpy node.

The node under test runs as its own process (``python -m redlink_nodes.<node>
--ros-args --params-file <shipped scenario>``); the test publishes its inputs with the
pipeline QoS (reliable, transient-local, like ``redlink_nodes.base.PIPELINE_QOS``),
watches its outputs, and calls its parameter services the way ``ros2 param set/get``
does (rcl_interfaces/srv/SetParameters, GetParameters).

The probe's context is initialised with the test's leased ``ROS_DOMAIN_ID`` (set in
``os.environ`` before ``rclpy.init``, which reads it), LOCALHOST discovery and its log
directory in the test's folder. Every wait is on a condition, with a timeout.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import SCENARIO_DIR, load_scenario

SCENARIO = "lecture_4r_B"
PARAMS = SCENARIO_DIR / f"{SCENARIO}.yaml"
TIMEOUT = 20.0    # s: discovery (~0.1 s, sometimes ~3 s) plus a node's start-up (~1 s) on a busy machine


class Probe:
    """The test's node, spun by hand on its own context."""

    def __init__(self, node, executor):
        self.node = node
        self.executor = executor
        self.received: dict[str, list] = {}

    def listen(self, msg_type, topic: str, qos):
        box = self.received.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, box.append, qos)
        return box

    def spin_until(self, condition, timeout: float = TIMEOUT, message: str = ""):
        deadline = time.monotonic() + timeout
        while True:
            value = condition()
            if value:
                return value
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout} s waiting for {message or condition}")
            self.executor.spin_once(timeout_sec=0.05)

    def call(self, client, request, what: str):
        future = client.call_async(request)
        self.spin_until(future.done, message=f"the answer of {what}")
        return future.result()

    def set_parameter(self, node_name: str, name: str, value):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        client = self._client(SetParameters, f"/{node_name}/set_parameters")
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        [result] = self.call(client, req, f"set {node_name} {name}").results
        return result

    def get_parameter(self, node_name: str, name: str):
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        client = self._client(GetParameters, f"/{node_name}/get_parameters")
        [value] = self.call(client, GetParameters.Request(names=[name]), f"get {node_name} {name}").values
        return parameter_value_to_python(value)

    def _client(self, srv_type, name):
        cache = self.__dict__.setdefault("_clients", {})
        if name not in cache:
            client = self.node.create_client(srv_type, name)
            self.spin_until(lambda: client.service_is_ready(), message=f"service {name}")
            cache[name] = client
        return cache[name]


@pytest.fixture
def probe(monkeypatch, run_dir, domain_id):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_LOG_DIR", str(run_dir / "probe_log"))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    # No rclpy signal handlers in the pytest process (Ctrl-C stays pytest's).
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield Probe(node, executor)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def start_node(procs, module: str):
    return procs.start_python(["-m", module, "--ros-args", "--params-file", str(PARAMS)])


def wait_matched(probe, pub, proc, what: str):
    def matched():
        if not proc.alive():
            pytest.fail(f"{proc.name} exited with code {proc.popen.returncode}\n{proc.output()}")
        return pub.get_subscription_count() >= 1
    probe.spin_until(matched, message=what)


@pytest.fixture
def cfg():
    return load_scenario(SCENARIO)


# ---------------------------------------------------------------- resolver
def test_resolver_reports_invalid_and_refuses_jumping_targets(procs, probe, cfg):
    """A NaN target in sequence is reported as invalid (its setpoint held at rest); a target
    5 m away, beyond what the path can do in a period, is refused before it touches the
    resolver (issue 12): no state, no setpoint, counted in /diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray
    from redlink_msgs.msg import CartesianTarget, ResolverState
    from trajectory_msgs.msg import JointTrajectory

    from redlink_nodes import conversions as cv
    from redlink_nodes.base import DIAGNOSTICS_QOS, PIPELINE_QOS

    resolver = start_node(procs, "redlink_nodes.redundancy_resolver")
    diagnostics = probe.listen(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
    states = probe.listen(ResolverState, "/resolver_state", PIPELINE_QOS)
    setpoints = probe.listen(JointTrajectory, "/joint_setpoint", PIPELINE_QOS)
    pub = probe.node.create_publisher(CartesianTarget, "/cp_target", PIPELINE_QOS)
    wait_matched(probe, pub, resolver, "the resolver's /cp_target subscription")

    traj = sc.build_trajectory(cfg)
    dt = cfg["sim.dt"]

    def target(k):
        return cv.target_to_msg(traj.sample(sc.stamp_ns(k, dt) / 1e9, index=k), sc.stamp_ns(k, dt))

    msgs = [target(k) for k in range(5)]
    nan = target(5)
    nan.x = math.nan                      # non-finite: INVALID_TARGET
    far = target(6)
    far.x, far.y = 5.0, 0.0               # 5 m away: refused, never resolved
    far.x_dot = far.y_dot = far.x_ddot = far.y_ddot = 0.0
    msgs += [nan, far, target(7), target(8)]
    for m in msgs:
        pub.publish(m)
    resolved = [0, 1, 2, 3, 4, 5, 7, 8]
    probe.spin_until(lambda: len(states) >= len(resolved) and len(setpoints) >= len(resolved),
                     message=f"{len(resolved)} resolver states and setpoints")

    by_index = {s.index: s for s in states}
    assert sorted(by_index) == resolved
    status = {k: by_index[k].status for k in by_index}
    assert status[5] == ResolverState.STATUS_INVALID_TARGET == 4, by_index[5]
    for k in (0, 1, 2, 3, 4, 7, 8):
        assert status[k] == ResolverState.STATUS_OK, by_index[k]
    assert by_index[5].status_text

    def refused():
        return [st for m in diagnostics for st in m.status if "target 6: position" in st.message
                and "refused" in st.message]
    [status6] = probe.spin_until(refused, message="the refusal of target 6")
    assert dict((kv.key, kv.value) for kv in status6.values)["dropped_targets_jump"] == "1"

    # NaN never leaves the node; a rejected target keeps the last feasible setpoint, at rest.
    sp = {int(m.header.frame_id.split(":")[1]): m.points[0] for m in setpoints}
    assert sorted(sp) == resolved
    for k, p in sp.items():
        assert all(math.isfinite(v) for v in (*p.positions, *p.velocities, *p.accelerations)), (k, p)
    assert list(sp[5].positions) == list(sp[4].positions)
    assert not any(sp[5].velocities) and not any(sp[5].accelerations)
    assert list(sp[7].positions) != list(sp[4].positions)   # tracking resumes
    assert resolver.stop(timeout=30) == 0, resolver.output()   # SIGINT: a clean exit


# ------------------------------------------------------------ parameters
def test_parameters_through_services(procs, probe, cfg):
    from redlink_msgs.msg import CartesianTarget, ControllerState, ResolverState
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from redlink_nodes import conversions as cv
    from redlink_nodes.base import PIPELINE_QOS

    resolver = start_node(procs, "redlink_nodes.redundancy_resolver")
    controller = start_node(procs, "redlink_nodes.computed_torque_controller")
    states = probe.listen(ResolverState, "/resolver_state", PIPELINE_QOS)
    ctl_states = probe.listen(ControllerState, "/controller_state", PIPELINE_QOS)
    target_pub = probe.node.create_publisher(CartesianTarget, "/cp_target", PIPELINE_QOS)
    sp_pub = probe.node.create_publisher(JointTrajectory, "/joint_setpoint", PIPELINE_QOS)
    js_pub = probe.node.create_publisher(JointState, "/joint_states", PIPELINE_QOS)
    wait_matched(probe, target_pub, resolver, "the resolver's /cp_target subscription")
    wait_matched(probe, js_pub, controller, "the controller's /joint_states subscription")
    # Our /joint_setpoint also reaches the controller; the resolver's setpoints are stamped
    # like the targets (k*dt), ours use other stamps, so they never meet.

    # --- resolver.objective: dynamic, takes effect at the next target
    traj = sc.build_trajectory(cfg)
    dt = cfg["sim.dt"]
    target_pub.publish(cv.target_to_msg(traj.sample(0.0, index=0), 0))
    probe.spin_until(lambda: len(states) >= 1, message="the first resolver state")
    assert states[0].objective == "posture_manipulability"
    assert probe.get_parameter("redundancy_resolver", "resolver.objective") == "posture_manipulability"
    res = probe.set_parameter("redundancy_resolver", "resolver.objective", "manipulability")
    assert res.successful, res.reason
    assert probe.get_parameter("redundancy_resolver", "resolver.objective") == "manipulability"
    target_pub.publish(cv.target_to_msg(traj.sample(dt, index=1), sc.stamp_ns(1, dt)))
    probe.spin_until(lambda: len(states) >= 2, message="the second resolver state")
    assert states[1].objective == "manipulability" and states[1].status == ResolverState.STATUS_OK

    # an objective that is not registered: rejected, the value kept
    res = probe.set_parameter("redundancy_resolver", "resolver.objective", "no_such_objective")
    assert not res.successful and "resolver.objective" in res.reason and "no_such_objective" in res.reason, res
    assert probe.get_parameter("redundancy_resolver", "resolver.objective") == "manipulability"

    # --- mechanism.preset: not dynamic, rejected with a reason
    res = probe.set_parameter("redundancy_resolver", "mechanism.preset", "5R")
    assert not res.successful
    assert "mechanism.preset" in res.reason and "restart" in res.reason, res.reason
    assert probe.get_parameter("redundancy_resolver", "mechanism.preset") == "4R"

    # --- controller.omega_n: dynamic; the next torque uses the new gains
    mech = sc.build_mechanism(cfg)
    names = cv.joint_names(mech.n)
    q, qd = np.array([0.3, 0.5, -0.2, 0.1]), np.array([0.1, -0.2, 0.0, 0.3])
    q_des, qd_des, qdd_des = q + 0.01, qd - 0.05, np.array([1.0, -1.0, 0.5, 0.0])

    def control(k: int):
        stamp = 10**9 + sc.stamp_ns(k, dt)     # after the resolver's stamps: ours alone
        index = int(round(stamp / (dt * 1e9)))
        sp_pub.publish(cv.setpoint_to_msg(q_des, qd_des, qdd_des, stamp, names, index))
        js_pub.publish(cv.joint_state_to_msg(stamp, names, q, qd, np.zeros(mech.n)))
        probe.spin_until(lambda: any(m.index == index for m in ctl_states), message=f"controller answer {index}")
        return np.array(next(m for m in ctl_states if m.index == index).output)

    def expected(omega_n):
        ctl = sc.build_controller(dict(cfg, **{"controller.omega_n": omega_n}), mech)
        return ctl.compute(q, qd, q_des, qd_des, qdd_des).tau

    before = control(1)
    np.testing.assert_allclose(before, expected(30.0), rtol=1e-12, atol=1e-12)
    assert probe.get_parameter("computed_torque_controller", "controller.omega_n") == 30.0
    # Gain changes blend over controller.blend_time (0.2 s by default); at 0 they take
    # effect at the next torque, which is what this test checks.
    assert probe.set_parameter("computed_torque_controller", "controller.blend_time", 0.0).successful
    res = probe.set_parameter("computed_torque_controller", "controller.omega_n", 50.0)
    assert res.successful, res.reason
    assert probe.get_parameter("computed_torque_controller", "controller.omega_n") == 50.0
    after = control(2)
    np.testing.assert_allclose(after, expected(50.0), rtol=1e-12, atol=1e-12)
    assert np.abs(after - before).max() > 1e-3

    # --- an invalid value: rejected, naming the parameter; the gains stay
    res = probe.set_parameter("computed_torque_controller", "controller.omega_n", -1.0)
    assert not res.successful
    assert "controller.omega_n" in res.reason and "-1" in res.reason, res.reason
    assert probe.get_parameter("computed_torque_controller", "controller.omega_n") == 50.0
    np.testing.assert_allclose(control(3), expected(50.0), rtol=1e-12, atol=1e-12)
    assert resolver.stop(timeout=30) == 0, resolver.output()
    assert controller.stop(signal.SIGTERM, timeout=30) == 0, controller.output()


# ------------------------------------------------------------- controller
def test_controller_drops_non_finite_joint_state(procs, probe, cfg):
    from redlink_msgs.msg import ControllerState
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from redlink_nodes import conversions as cv
    from redlink_nodes.base import PIPELINE_QOS

    controller = start_node(procs, "redlink_nodes.computed_torque_controller")
    efforts = probe.listen(Float64MultiArray, "/effort_command", PIPELINE_QOS)
    ctl_states = probe.listen(ControllerState, "/controller_state", PIPELINE_QOS)
    sp_pub = probe.node.create_publisher(JointTrajectory, "/joint_setpoint", PIPELINE_QOS)
    js_pub = probe.node.create_publisher(JointState, "/joint_states", PIPELINE_QOS)
    wait_matched(probe, js_pub, controller, "the controller's /joint_states subscription")
    wait_matched(probe, sp_pub, controller, "the controller's /joint_setpoint subscription")

    n, dt = 4, cfg["sim.dt"]
    names = cv.joint_names(n)
    q, qd = np.array([0.3, 0.5, -0.2, 0.1]), np.zeros(n)
    for k in (1, 2, 3):   # a setpoint for every step, so that only the state can be refused
        sp_pub.publish(cv.setpoint_to_msg(q + 0.01, qd, qd, sc.stamp_ns(k, dt), names, k))

    def state(k, position):
        return cv.joint_state_to_msg(sc.stamp_ns(k, dt), names, position, qd, np.zeros(n))

    js_pub.publish(state(1, q))
    probe.spin_until(lambda: any(m.index == 1 for m in ctl_states), message="the answer to step 1")
    bad = q.copy()
    bad[2] = math.nan
    js_pub.publish(state(2, bad))         # dropped: no torque answers it
    js_pub.publish(state(3, q))           # same publisher, so it arrives after step 2
    probe.spin_until(lambda: any(m.index == 3 for m in ctl_states), message="the answer to step 3")
    probe.spin_until(lambda: len(efforts) >= 2, message="two torque commands")
    assert [m.index for m in ctl_states] == [1, 3]
    assert len(efforts) == 2, [list(m.data) for m in efforts]
    assert all(math.isfinite(v) for m in efforts for v in m.data)
    assert controller.stop(timeout=30) == 0, controller.output()


# ---------------------------------------------------------------- simulator
@pytest.mark.serial      # real time: alone on the machine (scripts/test.sh)
def test_realtime_simulator_stops_when_no_first_command_comes(procs, probe, cfg):
    """Real time starts its clock at the answer to state 0: with a controller that never
    answers it stops after sim.command_timeout with an error, instead of waiting forever."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from redlink_nodes.base import DIAGNOSTICS_QOS, PIPELINE_QOS

    sim = procs.start_python(["-m", "redlink_sim.manipulator_sim", "--ros-args", "--params-file", str(PARAMS),
                              "-p", "sim.mode:=realtime", "-p", "sim.command_timeout:=1.0"])
    states = probe.listen(JointState, "/joint_states", PIPELINE_QOS)
    diagnostics = probe.listen(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
    probe.node.create_publisher(Float64MultiArray, "/effort_command", PIPELINE_QOS)   # silent "controller"
    probe.spin_until(lambda: states, message="state 0")

    def stalled():
        return [s for m in diagnostics for s in m.status if "no command for step 0" in s.message]
    [status] = probe.spin_until(stalled, message="the stall status")
    assert status.level == DiagnosticStatus.ERROR and "sim.command_timeout = 1.0" in status.message, status
    assert len(states) == 1                 # the clock never started: no state after state 0
    assert sim.wait(timeout=30) == 4, sim.output()   # stalled (3 is diverged)


def test_the_controllers_setpoints_are_found_by_stamp_in_any_arrival_order():
    """SetpointBuffer (the controller's store): the newest setpoint not after a state's
    stamp, whatever order the setpoints came in, and pruning keeps the one in use."""
    from redlink_nodes.computed_torque_controller import SetpointBuffer
    buf = SetpointBuffer()
    for stamp in (30, 10, 20, 50, 40):                 # one late, one out of order
        buf.add((stamp, "q", "qd", "qdd"))
    assert buf.stamps == [10, 20, 30, 40, 50] and len(buf) == 5 and 40 in buf
    assert buf.newest_until(5) is None
    assert [buf.newest_until(s)[0] for s in (10, 11, 29, 30, 49, 50, 1000)] == [10, 10, 20, 30, 40, 50, 50]
    buf.drop_before(30)
    assert buf.stamps == [30, 40, 50] and buf.get(20) is None and buf.newest_until(35)[0] == 30
    buf.drop_before(1000)
    assert len(buf) == 0 and buf.newest_until(1000) is None
