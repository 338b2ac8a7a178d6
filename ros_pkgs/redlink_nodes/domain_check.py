"""Is an explicitly given ``ROS_DOMAIN_ID`` free for this run? (``redlink run --domain-id``, issue 13)

Without ``--domain-id`` the launcher leases a free id (:func:`redlink_nodes.ros_env.lease_domain_id`).
An id given explicitly may already carry another run: two stacks on the same topics answer
each other's states and one diverges, the other stalls, without a word. So before anything
starts, the launcher *claims* the arm's place in the domain (:func:`claim`): a node named
:data:`CLAIM_NODE` in the run's namespace, which lives until the run ends, looks at the
graph for :data:`WAIT` s (long enough for several of Fast DDS's participant announcements,
every 250 ms with redlink's profile) and the run is refused with one line (exit code 2)
when a node of this arm's names already exists *in the same namespace*: another run's
simulator, controller, recorder, or another launcher's claim.

What counts as busy, and why: the harm comes from a second stack on the same names. Nodes
of other names (a probe, ``ros2 topic echo``, a test's listener, an intruder, whose
samples the run's key and graph checks refuse and name anyway) share the domain without
harm and are only listed. Two arms in one domain on purpose are two namespaces
(``--namespace arm1``, ``--namespace arm2``): their names do not collide and both run. Two
launches at the same moment see each other's claims and both refuse (neither could know
which should go first); a claim held for the whole run closes the window in which a later
launch could miss a run still starting.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

#: Name of the node a launcher holds in the run's namespace while the run lasts.
CLAIM_NODE = "redlink_run"
#: Seconds the claim watches the graph before the run may start (when nothing collides).
WAIT = 1.5
#: The node names of a redlink arm (every process the launcher or launch file can start).
ARM_NODES = ("recorder", "_recorder_taker", "redundancy_resolver", "computed_torque_controller",
             "trajectory_generator", "manipulator_sim", CLAIM_NODE)
#: Environment of the claim's participant (the same as the run's nodes get).
ENV_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR", "OPENBLAS_NUM_THREADS",
            "AMENT_PREFIX_PATH", "FASTRTPS_DEFAULT_PROFILES_FILE")


def part_claim_name(nodes: tuple[str, ...]) -> str:
    """The claim node of a launcher that starts only ``nodes`` (a valid node name)."""
    import zlib
    return f"{CLAIM_NODE}_part_{zlib.crc32(','.join(sorted(nodes)).encode()):08x}"


def _full(name: str, namespace: str) -> str:
    return namespace.rstrip("/") + "/" + name


@dataclass
class Claim:
    """The launcher's node in the domain; :meth:`release` when the run is over."""

    domain_id: int
    namespace: str
    #: Full names of this arm's nodes found already running (empty: the domain is free for it).
    collisions: list[str] = field(default_factory=list)
    #: Full names of every other node seen (not refused: they share the domain without harm).
    others: list[str] = field(default_factory=list)
    _context: object = None
    _node: object = None

    @property
    def busy(self) -> bool:
        return bool(self.collisions)

    def refusal(self) -> str:
        """The one line that refuses the run."""
        where = "" if self.namespace == "/" else f" under namespace {self.namespace}"
        return (f"redlink: invalid parameter: --domain-id = {self.domain_id} is not allowed: the domain is busy, "
                f"{', '.join(self.collisions)} already run there{where} (another redlink run?); expected a domain "
                f"without this arm's nodes: omit --domain-id for a free one, or start this arm under its own "
                f"--namespace")

    def release(self) -> None:
        node, context = self._node, self._context
        self._node = self._context = None
        if node is not None:
            try:
                node.destroy_node()
            finally:
                import rclpy
                rclpy.try_shutdown(context=context)


def claim(env: dict, namespace: str = "/", wait: float = WAIT, nodes: tuple[str, ...] | None = None) -> Claim:
    """Take this arm's place in the domain of ``env`` (its ``ROS_DOMAIN_ID``): a node
    :data:`CLAIM_NODE` in ``namespace``, kept until :meth:`Claim.release`; returns the
    claim with what it found within ``wait`` s (stops early at the first collision). A busy
    claim is released already.

    ``nodes``: a launcher that starts only these processes of the run (``redlink run
    --nodes``, the others started by launchers on other hosts) claims only their names,
    with a claim node of its own part's name, so that the parts of one run do not refuse
    each other and a second copy of any part is still refused."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from .ros_env import environment
    # Only the keys the run's environment has (the others stay as this process has them).
    with environment(env, [k for k in ENV_KEYS if k in env]):
        context = rclpy.Context()
        rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
        claim_name = CLAIM_NODE if nodes is None else part_claim_name(nodes)
        node = rclpy.create_node(claim_name, namespace=namespace, context=context, use_global_arguments=False,
                                 start_parameter_services=False, enable_rosout=False)
    result = Claim(int(env["ROS_DOMAIN_ID"]), namespace, _context=context, _node=node)
    names_claimed = ARM_NODES if nodes is None else (*nodes, claim_name, CLAIM_NODE) + (
        ("_recorder_taker",) if "recorder" in nodes else ())
    ours = {_full(n, namespace) for n in names_claimed}
    own = _full(claim_name, namespace)
    deadline = time.monotonic() + wait
    while True:
        names = [_full(n, ns) for n, ns in node.get_node_names_and_namespaces()]
        # Our own claim is in the list once; a second one is another launcher's.
        found = sorted({n for n in names if n in ours and (n != own or names.count(n) > 1)})
        if found or time.monotonic() >= deadline:
            break
        time.sleep(0.05)
    # The recorder's hidden helper node (recorder.py) counts as its recorder, and is named so.
    result.collisions = sorted({n.replace("/_recorder_taker", "/recorder") for n in found})
    result.others = sorted({n for n in names if n not in ours})
    if result.busy:
        result.release()
    return result
