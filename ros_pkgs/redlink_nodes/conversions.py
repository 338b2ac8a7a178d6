"""ROS message objects <-> redlink core types.

Every function here is a plain translation; no math beyond packing. Times travel as
integer nanoseconds (``stamp_ns``) so that every node computes identical stamps.

The pipeline nodes put the per-period messages on the wire with
:mod:`redlink_nodes.wire` (the same bytes, without rclpy's message classes, which cost
~20 µs a message); these functions build and read the message objects for scripts,
tests and the less frequent messages (diagnostics, joint modes), and are the reference
the wire codec is tested against.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from redlink_msgs.msg import CartesianTarget, ControllerState, JointModes, ResolverState
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from redlink import messages
from redlink.dynamics import JOINT_MODES
from redlink.redundancy import ResolverStep
from redlink.trajectory import CartesianSample

from .wire import finite

NS = 1_000_000_000


def joint_names(n: int) -> list[str]:
    return [f"joint_{i}" for i in range(n)]


# ------------------------------------------------------------------ time
def to_time(stamp_ns: int) -> Time:
    return Time(sec=int(stamp_ns // NS), nanosec=int(stamp_ns % NS))


def from_time(t: Time) -> int:
    return int(t.sec) * NS + int(t.nanosec)


# ------------------------------------------------------------ CP target
def target_to_msg(sample: CartesianSample, stamp_ns: int, frame_id: str = "base") -> CartesianTarget:
    m = CartesianTarget()
    m.header.stamp = to_time(stamp_ns)
    m.header.frame_id = frame_id
    m.x, m.y = float(sample.x[0]), float(sample.x[1])
    m.x_dot, m.y_dot = float(sample.xd[0]), float(sample.xd[1])
    m.x_ddot, m.y_ddot = float(sample.xdd[0]), float(sample.xdd[1])
    m.phi, m.phi_dot, m.phi_ddot = float(sample.phi), float(sample.phid), float(sample.phidd)
    m.phi_specified = bool(sample.phi_specified)
    m.index = int(sample.index)
    m.final = bool(sample.final)
    return m


def msg_to_target(m: CartesianTarget) -> CartesianSample | None:
    """The core sample, or None when any number in the message is not finite."""
    vals = (m.x, m.y, m.x_dot, m.y_dot, m.x_ddot, m.y_ddot, m.phi, m.phi_dot, m.phi_ddot)
    if not all(math.isfinite(v) for v in vals):
        return None
    return CartesianSample(t=from_time(m.header.stamp) / NS, x=np.array([m.x, m.y]),
                           xd=np.array([m.x_dot, m.y_dot]), xdd=np.array([m.x_ddot, m.y_ddot]),
                           phi=m.phi, phid=m.phi_dot, phidd=m.phi_ddot, phi_specified=m.phi_specified,
                           index=m.index, final=m.final)


# ------------------------------------------------------- joint setpoint
def setpoint_to_msg(q, qd, qdd, stamp_ns: int, names: Sequence[str], index: int = 0) -> JointTrajectory:
    """One-point JointTrajectory; the point's time_from_start is 0 and the header stamp
    is the time the setpoint is for. ``index`` travels in the frame_id ("step:<k>")."""
    m = JointTrajectory()
    m.header.stamp = to_time(stamp_ns)
    m.header.frame_id = f"step:{int(index)}"
    m.joint_names = list(names)
    p = JointTrajectoryPoint()
    p.positions = [float(v) for v in q]
    p.velocities = [float(v) for v in qd]
    p.accelerations = [float(v) for v in qdd]
    p.time_from_start = Duration(sec=0, nanosec=0)
    m.points = [p]
    return m


def msg_to_setpoint(m: JointTrajectory, n: int):
    """(stamp_ns, q, qd, qdd) or None when malformed or not finite."""
    if len(m.points) != 1:
        return None
    p = m.points[0]
    if len(p.positions) != n or len(p.velocities) not in (0, n) or len(p.accelerations) not in (0, n):
        return None
    q = np.array(p.positions, dtype=float)
    qd = np.array(p.velocities, dtype=float) if len(p.velocities) else np.zeros(n)
    qdd = np.array(p.accelerations, dtype=float) if len(p.accelerations) else np.zeros(n)
    if not finite(q, qd, qdd):
        return None
    return from_time(m.header.stamp), q, qd, qdd


# ------------------------------------------------------- resolver state
def resolver_state_to_msg(step: ResolverStep, stamp_ns: int) -> ResolverState:
    """Every field of the .msg from the ResolverStep attribute of the same name."""
    m = ResolverState()
    m.header.stamp = to_time(stamp_ns)
    for f in messages.fields("redlink_msgs/msg/ResolverState")[1:]:
        v = getattr(step, f.name)
        if f.seq:
            v = [float(x) for x in v]
        elif f.type == "string":
            v = str(v)
        else:
            v = float(v) if f.type.startswith("float") else int(v)
        setattr(m, f.name, v)
    return m


# --------------------------------------------------- controller / plant
def controller_state_to_msg(stamp_ns: int, names, q_des, qd_des, qdd_des, q, qd, out, index: int) -> ControllerState:
    m = ControllerState()
    m.header.stamp = to_time(stamp_ns)
    m.joint_names = list(names)
    m.reference = [float(v) for v in q_des]
    m.reference_velocity = [float(v) for v in qd_des]
    m.reference_acceleration = [float(v) for v in qdd_des]
    m.feedback = [float(v) for v in q]
    m.feedback_velocity = [float(v) for v in qd]
    m.error = [float(v) for v in out.error]
    m.error_velocity = [float(v) for v in out.error_rate]
    m.output = [float(v) for v in out.tau]
    m.saturated = [bool(v) for v in out.saturated]
    m.index = int(index)
    return m


def effort_to_msg(tau) -> Float64MultiArray:
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label="joint", size=len(tau), stride=len(tau))]
    m.layout.data_offset = 0
    m.data = [float(v) for v in tau]
    return m


def msg_to_effort(m: Float64MultiArray, n: int):
    if len(m.data) != n:
        return None
    tau = np.array(m.data, dtype=float)
    return tau if np.all(np.isfinite(tau)) else None


def joint_state_to_msg(stamp_ns: int, names, q, qd, effort) -> JointState:
    m = JointState()
    m.header.stamp = to_time(stamp_ns)
    m.name = list(names)
    m.position = [float(v) for v in q]
    m.velocity = [float(v) for v in qd]
    m.effort = [float(v) for v in effort]
    return m


def msg_to_joint_state(m: JointState, n: int):
    """(stamp_ns, q, qd) or None when malformed or not finite."""
    if len(m.position) != n or len(m.velocity) != n:
        return None
    q = np.array(m.position, dtype=float)
    qd = np.array(m.velocity, dtype=float)
    if not finite(q, qd):
        return None
    return from_time(m.header.stamp), q, qd


def pose_to_msg(stamp_ns: int, x: float, y: float, phi: float, frame_id: str = "base") -> PoseStamped:
    """End-effector pose; the posture φ is a rotation about z. Where φ is undefined (NaN:
    a closed chain, whose end effector is a pin) the orientation is the identity, i.e.
    φ = 0, so that no consumer of the quaternion sees NaN."""
    m = PoseStamped()
    m.header.stamp = to_time(stamp_ns)
    m.header.frame_id = frame_id
    m.pose.position.x, m.pose.position.y = float(x), float(y)
    if not math.isfinite(phi):
        phi = 0.0
    m.pose.orientation.z = math.sin(phi / 2.0)
    m.pose.orientation.w = math.cos(phi / 2.0)
    return m


# ------------------------------------------------------------ joint modes
#: JOINT_MODES ("healthy", "locked", "limp") in the order of the JointModes constants.
MODE_CODES = {"healthy": JointModes.HEALTHY, "locked": JointModes.LOCKED, "limp": JointModes.LIMP}
assert tuple(MODE_CODES) == JOINT_MODES


def joint_modes_to_msg(stamp_ns: int, names, modes, q, index: int, reason: str) -> JointModes:
    """The modes (strings of :data:`redlink.dynamics.JOINT_MODES`) from step ``index`` on,
    with the joint angles at that step (rad)."""
    m = JointModes()
    m.header.stamp = to_time(stamp_ns)
    m.joint_names = list(names)
    m.modes = [int(MODE_CODES[s]) for s in modes]
    m.position = [float(v) for v in q]
    m.index = int(index)
    m.reason = reason
    return m


def msg_to_joint_modes(m: JointModes, n: int):
    """(stamp_ns, locked mask, limp mask, q) or None when malformed or not finite."""
    modes = list(m.modes)
    if len(modes) != n or len(m.position) != n or any(c not in MODE_CODES.values() for c in modes):
        return None
    q = np.array(m.position, dtype=float)
    if not finite(q):
        return None
    codes = np.array(modes)
    return from_time(m.header.stamp), codes == JointModes.LOCKED, codes == JointModes.LIMP, q


# ------------------------------------------------------------ diagnostics
LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR,
          "stale": DiagnosticStatus.STALE}


def diagnostics_msg(stamp_ns: int, node_name: str, level: str, message: str, values: dict) -> DiagnosticArray:
    status = DiagnosticStatus()
    status.level = LEVELS[level]
    status.name = f"redlink/{node_name}"
    status.message = message
    status.hardware_id = "redlink"
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = to_time(stamp_ns)
    arr.status = [status]
    return arr


def pose_phi(orientation) -> float:
    """The posture φ (rad) of a pose's orientation quaternion (qx, qy, qz, qw), a rotation
    about z as :func:`pose_to_msg` writes it."""
    return 2.0 * math.atan2(float(orientation[2]), float(orientation[3]))
