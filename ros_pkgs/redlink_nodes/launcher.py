"""Launch a scenario through the whole stack and record it (``redlink run``).

Multi-process (default): the recorder, the redundancy resolver, the computed-torque
controller, the trajectory generator and the simulator each run as their own process
(own process group), over real DDS on loopback with a leased ``ROS_DOMAIN_ID``; in real
time (``sim.realtime_loop: composed``, the default) the simulator and the controller
share one process, ``realtime_control_loop`` (:mod:`redlink_sim.control_loop`), and in
lockstep when ``sim.lockstep_loop: composed``.
``single_process=True`` composes the same node classes on one EventsExecutor (in real
time the calling thread then also runs the simulator's periods, and while they run the
calling process is under SCHED_FIFO with its memory locked, see ``sim.realtime_priority``).

Every run writes ``bags/<UTC time>_<scenario>/``: the rosbag2 + MCAP directory, and
beside the bag files ``scenario.yaml`` (every parameter, ``ros__parameters`` form, so
``--params-file`` reruns it), ``version.json`` (code version) and ``logs/``.

The run ends when the simulator finishes (or fails); then the other nodes get SIGINT and
each waits until its last messages are acknowledged (by the recorder too), and only then
the recorder gets SIGINT, drains and closes the bag. A node that dies stops the run: the
launcher says which one and why (its exit code and the last lines of its log) and keeps
the bag. SIGINT/SIGTERM to the launcher
stop everything cleanly and also keep the bag. A launcher killed outright (SIGKILL) takes
its children with it: each has the kernel send it SIGTERM when the launcher dies
(:func:`redlink_nodes.ros_env.die_with_parent`), its ordinary clean stop, so the recorder
still closes the bag with its ``metadata.yaml``.

How a run ended is :attr:`LaunchResult.code`, the exit code of ``redlink run``
(:data:`EXIT_CODES`, docs/interfaces.md). The bags directory is checked before anything
starts (not writable: one line naming it, code 2), and the scenario name becomes one path
component of the run folder's name (:func:`safe_name`).

``namespace`` (``redlink run --namespace arm1``) starts the whole arm under a namespace:
every node process, and the recorder, gets ``-r __ns:=/arm1`` and the remaps of
:data:`redlink_nodes.names.ARM_REMAPS` (its own ``/arm1/clock`` and ``/arm1/diagnostics``),
so several arms run in one domain and each bag holds its arm's topics under their names
(``/arm1/joint_states``). An explicit ``domain_id`` is claimed first
(:mod:`redlink_nodes.domain_check`): a domain where this arm's nodes already run refuses
the run with one line and code 2.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Callable


from redlink import __version__
from redlink import scenario as sc
from redlink.config import to_ros_parameters_yaml
from redlink.validation import ParameterError

from redlink.analysis.loaders import RUN_TOPIC_TYPES

from . import provenance
from .names import arm_arguments, normalize_namespace, written
from .ros_env import PARENT_PID_ENV, environment, ros_environment

#: Topics of a redlink run (all recorded): the pipeline topics the analysis knows, plus
#: the simulator's joint-mode announcements.
TOPIC_TYPES = {**RUN_TOPIC_TYPES, "/joint_modes": "redlink_msgs/msg/JointModes"}
TOPICS = list(TOPIC_TYPES)
#: A standing stack's (``redlink up``) topics: the run's and every goal's events (path_server).
STANDING_TOPICS = TOPICS + ["/path_events"]
TOPIC_TYPES["/path_events"] = "std_msgs/msg/String"

#: node name -> module with main(); the order is the start order.
SEGMENT = "segment_resolver"
NODE_MODULES = {
    "redundancy_resolver": "redlink_nodes.redundancy_resolver",
    "computed_torque_controller": "redlink_nodes.computed_torque_controller",
    "trajectory_generator": "redlink_nodes.trajectory_generator",
    "manipulator_sim": "redlink_sim.manipulator_sim",
    # A standing stack (sim.standing, redlink up): goals instead of the scenario's path.
    "path_server": "redlink_nodes.path_server",
    # Real time, composed: the simulator and the controller in one process (sim.realtime_loop).
    "realtime_control_loop": "redlink_sim.control_loop",
    # The segmented method with resolver.segment_nodes: K of these, segment_resolver_<k>.
    SEGMENT: "redlink_nodes.segment_resolver",
}
SIM_STATUS = "redlink/manipulator_sim"
COMPOSED = "realtime_control_loop"
#: The managed (lifecycle) nodes, in the order the launcher configures and then activates
#: them: the controller is active before the simulator publishes its first state.
MANAGED = ("computed_torque_controller", "manipulator_sim")
#: What a managed node's process is started with: the launcher drives its transitions.
MANAGED_PARAMETERS = {"lifecycle.autostart": False}

#: Exit codes of the nodes and of ``redlink run`` (the project's shared decision).
EXIT_OK, EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_STALLED, EXIT_NODE_DIED, EXIT_TRACKING = 0, 2, 3, 4, 5, 6
EXIT_INTERRUPTED = 130
EXIT_CODES = {EXIT_OK: "finished", EXIT_BAD_INPUT: "bad input (one line on stderr names it)",
              EXIT_DIVERGED: "the simulation diverged", EXIT_STALLED: "the pipeline stalled (no command within "
              "sim.command_timeout)", EXIT_NODE_DIED: "a node died (or the recorder stopped: disk full)",
              EXIT_TRACKING: "tracking impossible (e.g. a torque limit)", EXIT_INTERRUPTED: "interrupted (SIGINT/SIGTERM)"}
#: Codes a node's own exit code passes through to ``redlink run``; any other failure of a
#: node (a signal, a traceback's 1) is "a node died".
_NODE_CODES = (EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_STALLED, EXIT_TRACKING, EXIT_INTERRUPTED)
#: The recorder's exit code when it stopped because the disk (nearly) filled (recorder.py).
RECORDER_DISK_FULL = 5


def run_code(node_code: int | None) -> int:
    """``redlink run``'s exit code for a node that ended with ``node_code``."""
    if node_code == 0:
        return EXIT_OK
    return node_code if node_code in _NODE_CODES else EXIT_NODE_DIED


@dataclass
class LaunchResult:
    bag: pathlib.Path
    ok: bool
    message: str
    exit_codes: dict = field(default_factory=dict)
    #: exit code of ``redlink run`` (EXIT_CODES)
    code: int = EXIT_OK
    wall_time: float = 0.0
    simulated_time: float = 0.0
    #: CPU time (user + system, s) of each node process, read from /proc while it ran.
    cpu_seconds: dict = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.simulated_time / self.wall_time if self.wall_time > 0 else float("nan")


def code_version() -> dict:
    root = pathlib.Path(__file__).resolve().parents[2]
    info = {"redlink": __version__, "python": sys.version.split()[0]}
    try:
        info["git_commit"] = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                            text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        info["git_dirty"] = bool(dirty)
    except (OSError, subprocess.SubprocessError):
        info["git_commit"] = "unknown"
    return info


def safe_name(name: str) -> str:
    """``name`` as one path component: every run of characters other than letters, digits,
    ``.``, ``_`` and ``-`` (a ``/`` above all) becomes ``_``, leading dots are dropped and
    the length is capped, so that ``scenario.name = ../../etc/x`` names a run folder inside
    the bags directory (``_.._etc_x``) instead of a path outside it."""
    clean = re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).lstrip(".")[:100]
    return clean or "run"


def run_name(cfg: dict, namespace: str = "/") -> str:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")[:-4] + "Z"
    arm = "" if namespace == "/" else "_" + safe_name(namespace.strip("/").replace("/", "_"))
    return f"{stamp}_{safe_name(cfg['scenario.name'])}{arm}"


def prepare_bags_dir(bags_dir: str | os.PathLike, name: str) -> tuple[pathlib.Path, pathlib.Path]:
    """Create the bags directory and the run's work folder in it; returns (bags_dir, work).

    A directory that cannot be written (read-only file system, no permission, no space
    left) stops the run before any process starts: one line on stderr naming the path, the
    reason and what to do, then ``SystemExit(2)``.
    """
    bags_dir = pathlib.Path(bags_dir).resolve()
    try:
        bags_dir.mkdir(parents=True, exist_ok=True)
        work = bags_dir / ".runs" / name  # logs and the params file while the run lasts
        work.mkdir(parents=True, exist_ok=True)
        probe = work / ".write_check"
        probe.write_bytes(b"\0" * 4096)   # a directory entry alone fits on a full disk
        probe.unlink()
    except OSError as err:
        print(f"redlink: cannot write the bags directory {bags_dir}: {err.strerror or err}; make it writable, "
              f"free space on it, or choose another with --bags DIR", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_BAD_INPUT) from None
    return bags_dir, work


def _nodes_for(cfg: dict) -> list[str]:
    """The nodes of a run, in start order; the last one (the simulator) owns time."""
    names = [n for n in NODE_MODULES if n not in (COMPOSED, SEGMENT)]
    # The source of targets: the scenario's path (generator), or goals in a standing stack.
    names.remove("trajectory_generator" if cfg.get("sim.standing") else "path_server")
    if sc.is_joint_space(cfg):
        names.remove("redundancy_resolver")
    elif cfg.get("resolver.segment_nodes"):
        # The segments before the resolver, which waits for them to say they are ready.
        names[:0] = [segment_process(k) for k in range(cfg["resolver.segments"])]
    return names


def segment_process(k: int) -> str:
    """The process (and node) name of segment k: ``segment_resolver_<k>``."""
    return f"{SEGMENT}_{k}"


def role_of(process: str) -> str:
    """The node role (:data:`redlink.config.NODE_PARAMETERS`, the executable) of a process."""
    return SEGMENT if process.startswith(SEGMENT + "_") else process


def segment_index(process: str) -> int | None:
    """k of ``segment_resolver_<k>``, None for any other process."""
    return int(process[len(SEGMENT) + 1:]) if role_of(process) == SEGMENT else None


def processes_for(cfg: dict) -> list[str]:
    """The node processes of a multi-process run, in start order; the last one owns time.
    ``redlink run`` and the launch file (``launch/redlink.launch.py``) both start these."""
    names = _nodes_for(cfg)
    if composed_loop(cfg):
        names = [n for n in names if n not in ("computed_torque_controller", "manipulator_sim")] + [COMPOSED]
    return names


def composed_loop(cfg: dict) -> bool:
    """Whether the simulator and the controller run in one process (``realtime_control_loop``):
    ``sim.realtime_loop`` in real time, ``sim.lockstep_loop`` in lockstep."""
    key = "sim.realtime_loop" if cfg["sim.mode"] == "realtime" else "sim.lockstep_loop"
    return cfg[key] == "composed"


def wiring(record_joint_states: bool) -> dict:
    """The parameters a run sets beyond its scenario's, for every node process."""
    # /joint_states listeners: the controller (and the recorder). The generator paces itself
    # on /clock, which is transient-local: it gets the ticks it missed whenever it matches.
    return {"sim.wait_for_subscribers": 1 + (1 if record_joint_states else 0)}


#: What the path server logs once the stack holds (redlink_nodes.path_server).
READY = "ready: holding at q = "

#: Real time: how far under ``sim.realtime_priority`` the recorder's threads run.
RECORDER_PRIORITY_BELOW = 10


def recorder_parameters(bag: str | os.PathLike, topics: list[str] = TOPICS, cfg: dict | None = None) -> dict:
    """The recorder's parameters for a run: the bag to create and the topics (given by their
    root-namespace names, :data:`TOPICS`) with their types (so it subscribes at once instead
    of waiting to discover each type); the wall clock stamps what it receives. The names
    are passed as the nodes write them (:func:`redlink_nodes.names.written`), so that the
    recorder, started in the arm's namespace with the arm's remaps, resolves them to the
    names the nodes publish on. In a real-time run (``cfg``) it runs under SCHED_FIFO below
    the control path: once the generator and the resolver are FIFO too, a recorder at normal
    priority on a busy machine lost 60 % of a run's messages (counted, but lost).
    ``finish_on`` empty: the launcher stops it last, after the nodes' last messages are
    acknowledged."""
    params = {"output": str(bag), "topics": [written(t) for t in topics],
              "types": [f"{written(t)}={TOPIC_TYPES[t]}" for t in topics], "use_sim_time": False,
              "finish_on": ""}
    if cfg is not None and cfg["sim.mode"] == "realtime" and cfg["sim.realtime_priority"] > 0:
        params["realtime_priority"] = max(cfg["sim.realtime_priority"] - RECORDER_PRIORITY_BELOW, 1)
    return params


def process_parameters(cfg: dict, process: str) -> dict:
    """The parameters of one node process: only its nodes' roles
    (:data:`redlink.config.NODE_PARAMETERS`; the composed real-time loop holds two)."""
    from redlink.config import nodes_taking
    roles = {"computed_torque_controller", "manipulator_sim"} if process == COMPOSED else {role_of(process)}
    own = {name: value for name, value in cfg.items() if roles & set(nodes_taking(name))}
    if segment_index(process) is not None:
        own["segment.index"] = segment_index(process)
    return own


def _parameter_arguments(parameters: dict) -> list[str]:
    """``-p name:=value`` for each parameter (lists as ``[a,b]``, booleans as true/false)."""
    def text(value):
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, list):
            return "[" + ",".join(text(v) for v in value) + "]"
        return str(value) if value != "" else "''"    # rcl refuses an empty `-p name:=`
    return [arg for name, value in parameters.items() for arg in ("-p", f"{name}:={text(value)}")]


def _cpu_seconds(pid: int) -> float | None:
    """utime + stime of a live process (s) from /proc/<pid>/stat, None once it is gone."""
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _tail(path: pathlib.Path, lines: int = 6) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join(text[-lines:])


class _Stop(Exception):
    pass


class _Done(Exception):
    """A part of a run without the simulator is over (:func:`_wait_part` said how)."""


#: A recorder in a part without the simulator: how long it waits, after the simulator's
#: final status, for nothing more to arrive before it closes the bag (s).
PART_QUIET_PERIOD = 2.0


def _node_failure(n: str, node_code: int, logs: dict) -> tuple[str, int]:
    """What the run says, and its exit code, when node process ``n`` ended with ``node_code``
    (not 0) before the simulator."""
    code = EXIT_BAD_INPUT if node_code == EXIT_BAD_INPUT else EXIT_NODE_DIED
    if n == "recorder" and node_code == RECORDER_DISK_FULL:
        said = [line for line in _tail(logs[n], 40).splitlines() if line.startswith("recorder: the disk")]
        return "the disk filled, the run stopped early: " + (said[-1] if said else _tail(logs[n], 3)), code
    return f"{n} died (exit code {node_code}):\n{_tail(logs[n])}", code


def _wait_for_segments(procs: dict, logs: dict, segments: list[str], timeout: float = 120.0) -> None:
    """Until every segment node here has logged that it is ready (resolver.segment_nodes),
    before the simulator's clock starts; RuntimeError naming the ones that did not."""
    from .segments import SEGMENT_READY
    waiting = [n for n in segments if n in procs]
    deadline = time.monotonic() + timeout
    while waiting:
        for n in list(waiting):
            if procs[n].poll() is not None:
                raise RuntimeError(f"{n} exited with code {procs[n].returncode} before it was ready:\n"
                                   + _tail(logs[n]))
            try:
                if SEGMENT_READY in logs[n].read_text(errors="replace"):
                    waiting.remove(n)
            except OSError:
                pass
        if waiting and time.monotonic() > deadline:
            raise RuntimeError(f"{', '.join(waiting)} not ready within {timeout:g} s (their neighbours or the "
                               f"resolver did not match their topics):\n" + _tail(logs[waiting[0]]))
        time.sleep(0.05)


def _wait_part(procs: dict, logs: dict, part: "Part") -> tuple[bool, str, int]:
    """Wait until every process of a part without the simulator has ended (they end by
    themselves at the run's end); the first that fails ends the part with its code."""
    while True:
        failed = [(n, p.returncode) for n, p in procs.items() if p.poll() is not None and p.returncode != 0]
        if failed:
            message, code = _node_failure(*failed[0], logs)
            return False, message, code
        if all(p.poll() is not None for p in procs.values()):
            return True, f"this host's part ({', '.join(part.nodes)}) ended with the run", EXIT_OK
        time.sleep(0.05)


def check_scenario(cfg: dict) -> None:
    """Build the core objects the nodes build from ``cfg`` (all but the start configuration's
    global search), so that an invalid name, size or value (``mechanism.preset: 7R``, a
    ``sim.failures`` entry, a ``sim.q0`` where a closed chain's legs cannot close) is
    reported before any process starts; raises :class:`redlink.validation.ParameterError`."""
    mechanism = sc.build_mechanism(cfg)
    trajectory = sc.build_trajectory(cfg)
    sc.build_controller(cfg, mechanism)
    plant = sc.build_plant(cfg, mechanism)
    if not sc.is_joint_space(cfg):
        sc.build_resolver(cfg, mechanism)
    sc.build_failure_schedule(cfg, mechanism, sc.step_count(cfg, trajectory))
    if cfg["sim.q0"] or sc.is_joint_space(cfg):   # no search, only the checks (length, loop closure)
        q0, qd0 = sc.initial_state(cfg, mechanism, trajectory)
        try:
            plant.reset(q0, qd0)
        except ParameterError as err:
            raise ParameterError("sim.q0", list(cfg["sim.q0"]), err.allowed) from None


def with_start_configuration(cfg: dict) -> dict:
    """``cfg`` with ``sim.q0`` set to the run's start configuration, found here once
    (:func:`redlink.scenario.initial_state`: the global search of the optimum at the path's
    start) and handed to the nodes, instead of searched again by the simulator and the
    resolver each (which also spares them importing scipy's optimizers: 0.4-0.7 s of each
    node's start-up). The same function on the same values gives the same floats, which
    the parameters file carries exactly (YAML writes a float's shortest round-trip form), so
    a run stays equal to :mod:`redlink.runner` with ``sim.q0`` empty. A gradient-projection
    gain whose self-motion is unstable there is refused here, before any process starts
    (:func:`redlink.scenario.check_self_motion_gain`)."""
    if sc.is_joint_space(cfg):
        return cfg
    mechanism = sc.build_mechanism(cfg)
    trajectory = sc.build_trajectory(cfg)
    q0, _ = sc.initial_state(cfg, mechanism, trajectory)      # a given sim.q0: only checked
    sc.check_self_motion_gain(cfg, mechanism, q0, trajectory.sample(0.0, index=0))
    return cfg if cfg["sim.q0"] else dict(cfg, **{"sim.q0": [float(v) for v in q0]})


def launch(cfg: dict, *, bags_dir: str | os.PathLike = "bags", single_process: bool = False,
           domain_id: int | None = None, record: bool = True, log: Callable[[str], None] = print,
           name: str | None = None, topics: list[str] | None = None,
           dds_interface: str | None = None, namespace: str | None = None,
           ready: Callable[[str], None] | None = None, nodes: list[str] | None = None) -> LaunchResult:
    """Run a validated scenario through the stack; returns where the bag is and how it went.

    ``topics``: what the recorder records (default: every topic of the run, :data:`TOPICS`);
    e.g. ``["/diagnostics"]`` measures the stack without a recorder on its hot topics.
    ``dds_interface``: open the run to this interface besides loopback (multi-host;
    :func:`redlink_nodes.ros_env.ros_environment`); default ``$REDLINK_DDS_INTERFACE``.
    ``namespace``: the arm's ROS namespace (module docstring); default the root.
    ``ready``: called once with the path server's ``ready: holding at q = [...]`` line
    (a standing stack, ``sim.standing``; multi-process only).
    ``domain_id`` given: claimed first; busy (this arm's nodes already there) stops the
    run with one line and ``SystemExit(2)`` (:mod:`redlink_nodes.domain_check`).
    ``nodes``: start only these processes of the plan (:func:`part_of_run`), for a run
    whose other processes another launcher starts on another host.

    A parameter the core objects reject stops the run before anything starts, like a node's
    start-up failure: one line on stderr naming the parameter, then ``SystemExit(2)``.
    """
    from redlink.validation import ParameterError
    try:
        namespace = normalize_namespace(namespace)
        check_scenario(cfg)
        part = part_of_run(cfg, nodes, single_process)
        cfg = with_start_configuration(cfg)
    except ParameterError as err:
        print(f"redlink: invalid parameter: {err}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    name = safe_name(name) if name else run_name(cfg, namespace)
    bags_dir, work = prepare_bags_dir(bags_dir, name)
    bag = bags_dir / name
    topics = list(TOPICS if topics is None else topics)
    unknown = [t for t in topics if t not in TOPIC_TYPES]
    if unknown:
        raise ParameterError("topics", unknown, "topics of a redlink run: " + ", ".join(TOPICS))
    cfg = dict(cfg, **wiring(record and "/joint_states" in topics))
    if single_process and cfg.get("resolver.segment_nodes"):
        log("--single-process: the segments run inside the resolver node (resolver.segment_nodes: a process each "
            "needs separate processes)")
        cfg["resolver.segment_nodes"] = False
    if not cfg.get("provenance.writers"):   # who publishes each input: this plan's nodes
        cfg["provenance.writers"] = provenance.plan_writers(cfg)
    params_file = work / "scenario.yaml"
    params_file.write_text(to_ros_parameters_yaml(cfg))
    try:
        env = ros_environment(work, domain_id, dds_interface=dds_interface)
    except ValueError as err:   # a domain id or an interface that is not allowed
        print(f"redlink: invalid parameter: {err}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_BAD_INPUT) from None
    claim = None
    if domain_id is not None:   # an id of the caller's choosing: is this arm's place in it free?
        from .domain_check import claim as claim_domain
        claim = claim_domain(env, namespace, nodes=None if part is None else part.nodes)
        if claim.busy:
            shutil.rmtree(work, ignore_errors=True)
            print(claim.refusal(), file=sys.stderr, flush=True)
            raise SystemExit(EXIT_BAD_INPUT)
        if claim.others:
            log(f"domain {domain_id} also has {', '.join(claim.others[:8])}"
                + (f" and {len(claim.others) - 8} more" if len(claim.others) > 8 else "")
                + " (not of this arm: left alone)")
    # The run key reaches the nodes through their environment only (the params file goes into
    # the bag); a key in the caller's environment is used as it is (two runs with one key give
    # identical bags).
    env[provenance.KEY_ENV] = os.environ.get(provenance.KEY_ENV) or provenance.new_key()
    trajectory = sc.build_trajectory(cfg)
    simulated = sc.step_count(cfg, trajectory) * cfg["sim.dt"]
    start = time.monotonic()
    arm = arm_arguments(namespace)
    try:
        if single_process:
            result = _launch_single(cfg, bag, params_file, env, record, log, topics, arm)
        else:
            result = _launch_multi(cfg, bag, work, params_file, env, record, log, topics, arm, namespace, ready,
                                   part)
    finally:
        if claim is not None:
            claim.release()
    result.wall_time = time.monotonic() - start
    # A part without the simulator does not know how far the run went (its bag's summary does).
    owned = part is None or part.owns_time
    result.simulated_time = simulated if result.ok and owned else result.simulated_time
    if bag.exists():
        try:
            shutil.copy(params_file, bag / "scenario.yaml")
            (bag / "version.json").write_text(json.dumps(code_version(), indent=2) + "\n")
            target = bag / "logs"
            if target.exists():
                shutil.rmtree(target)
            shutil.copytree(work, target, ignore=shutil.ignore_patterns("scenario.yaml", "*.params.yaml"))
            shutil.rmtree(work, ignore_errors=True)
        except OSError as err:   # a full disk: the bag itself is closed; its companions stay in work/
            result.message += (f"\nredlink: could not add scenario.yaml and logs/ to the bag ({err.strerror or err}); "
                               f"they are in {work}")
    return result


# ---------------------------------------------------------------- multi
class _Refused(RuntimeError):
    """A managed node refused its transition: the run stops with ``code``."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Part:
    """The processes of a run one launcher starts when the others run elsewhere (``redlink
    run --nodes``, one launcher per host, docs/interfaces.md "Multi-host").

    The part that holds the simulator (the process that owns time) drives the managed
    nodes' lifecycle, wherever they run, and ends as a whole run does, when the simulator
    exits. A part without it ends once its own processes have ended: the other nodes
    stop by themselves at the simulator's last word, and its recorder (if it holds it)
    closes the bag after the simulator's final status (``finish_on``) once nothing more
    arrives."""

    nodes: tuple[str, ...]

    @property
    def owns_time(self) -> bool:
        return any(n in self.nodes for n in ("manipulator_sim", COMPOSED))

    @property
    def records(self) -> bool:
        return "recorder" in self.nodes


def part_of_run(cfg: dict, nodes: list[str] | None, single_process: bool = False) -> Part | None:
    """The :class:`Part` named by ``nodes`` (None: the whole run); ParameterError naming
    the value and the processes of this run otherwise."""
    if nodes is None:
        return None
    allowed = ["recorder", *processes_for(cfg)]
    names = [n.strip() for n in nodes if n.strip()]
    unknown = [n for n in names if n not in allowed]
    if not names or unknown or len(set(names)) != len(names):
        raise ParameterError("--nodes", ",".join(nodes), "a comma-separated subset, each once, of this run's "
                             "processes: " + ", ".join(allowed))
    if single_process:
        raise ParameterError("--nodes", ",".join(nodes), "separate processes only (not with --single-process)")
    return Part(tuple(n for n in allowed if n in names))


def _launch_multi(cfg, bag, work, params_file, env, record, log, topics, arm=(), namespace="/",
                  ready=None, part: Part | None = None) -> LaunchResult:
    # Each child arms its parent-death signal against this pid (ros_env.die_with_parent);
    # across hosts its writers wait for the recorder's readers (base.await_recorder).
    from .base import RECORDED_ENV
    env = dict(env, **{PARENT_PID_ENV: str(os.getpid()), RECORDED_ENV: ",".join(topics) if record else ""})
    procs: dict[str, subprocess.Popen] = {}
    cpu_seconds: dict[str, float] = {}
    logs: dict[str, pathlib.Path] = {}
    interrupted = []

    def start(node: str, argv: list[str]) -> None:
        logs[node] = work / f"{node}.log"
        fh = open(logs[node], "w")
        procs[node] = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                       stdin=subprocess.DEVNULL)
        fh.close()

    def signal_group(p: subprocess.Popen, sig) -> None:
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass

    stopping = []

    def on_signal(signum, frame):
        interrupted.append(signum)
        if not stopping:  # a second signal must not abort the clean stop below
            raise _Stop

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    ok, message, code = False, "", EXIT_NODE_DIED
    lost_segments: list[str] = []
    local = (lambda n: True) if part is None else (lambda n: n in part.nodes)
    owns_time = part is None or part.owns_time
    try:
        if record and local("recorder"):
            wanted = recorder_parameters(bag, topics, cfg)
            if not owns_time:   # no launcher here sees the simulator end: the recorder itself does
                from .base import RUN_STATUS
                # Quiet for 2 s, not 0.3: the nodes' last words cross a network to get here.
                wanted.update(finish_on=RUN_STATUS, quiet_period=PART_QUIET_PERIOD)
            start("recorder", [sys.executable, "-m", "redlink_nodes.recorder", "--ros-args", *arm,
                               *_parameter_arguments(wanted)])
            deadline = time.monotonic() + 30.0
            while not bag.exists():
                if procs["recorder"].poll() is not None:
                    code = run_code(procs["recorder"].returncode)
                    raise RuntimeError(f"recorder exited with code {procs['recorder'].returncode} before recording:\n"
                                       + _tail(logs["recorder"]))
                if time.monotonic() > deadline:
                    raise RuntimeError("recorder did not create the bag within 30 s")
                time.sleep(0.02)
        processes = processes_for(cfg)
        for node in filter(local, processes):
            # Each process gets its own nodes' parameters only; the whole scenario goes into the bag.
            managed = node in MANAGED or node == COMPOSED
            own = work / f"{node}.params.yaml"
            own.write_text(to_ros_parameters_yaml(process_parameters(cfg, node)))
            start(node, [sys.executable, "-m", NODE_MODULES[role_of(node)], "--ros-args", *arm,
                         *(["-r", f"__node:={node}"] if role_of(node) != node else []), "--params-file", str(own),
                         *(_parameter_arguments(MANAGED_PARAMETERS) if managed else [])])
        log(f"started {', '.join(procs)} (ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']})"
            + ("" if part is None else f"; the run's other processes start elsewhere"))
        if not owns_time:
            ok, message, code = _wait_part(procs, logs, part)
            raise _Done
        sim_name = processes[-1]
        sim = procs[sim_name]
        _wait_for_segments(procs, logs, [n for n in processes if role_of(n) == SEGMENT])
        # configure, then activate, the controller and the simulator (redlink_nodes.lifecycle);
        # a node that fails its configure is shut down, exits 2, and the loop below reports it.
        from .lifecycle import drive
        failed = drive(list(MANAGED), env, alive=lambda: all(p.poll() is None for p in procs.values()),
                       namespace=namespace)
        if failed is not None and failed[2] is None and all(p.poll() is None for p in procs.values()):
            raise RuntimeError(f"{failed[0]} did not answer its lifecycle transition {failed[1]} "
                               f"(/{failed[0]}/change_state) within 120 s")
        if failed is not None and failed[2] is False:
            # Refused (a configure that failed): the node was told to shut down. Whatever its
            # exit code, the run cannot go on (the simulator would wait for ever unconfigured).
            owner = procs.get(failed[0]) or procs.get(COMPOSED)
            try:
                node_code = owner.wait(timeout=10.0) if owner is not None else None
            except subprocess.TimeoutExpired:
                node_code = None
            code = EXIT_BAD_INPUT if node_code == EXIT_BAD_INPUT else EXIT_NODE_DIED
            where = failed[0] if failed[0] in logs else COMPOSED
            said = _tail(logs[where], 3) if where in logs else "(it runs on another host: see its log there)"
            raise _Refused(code, f"{failed[0]} refused its lifecycle transition {failed[1]}: {said}")
        said_ready = ready is None
        while True:
            if not said_ready and "path_server" in logs:   # the path server's log says when it holds
                line = next((ln for ln in _tail(logs["path_server"], 40).splitlines() if READY in ln), None)
                if line is not None:
                    said_ready = True
                    ready(line[line.index(READY):])
            for n, p in procs.items():
                cpu = _cpu_seconds(p.pid)
                if cpu is not None:
                    cpu_seconds[n] = cpu
            if sim.poll() is not None:
                code = run_code(sim.returncode)
                ok = code == EXIT_OK
                message = ("finished" if ok else
                           f"{sim_name} exited with code {sim.returncode}: {_tail(logs[sim_name], 3)}")
                break
            # A node stops by itself (code 0) at the simulator's last word, while the
            # simulator may still wait for its last messages to be acknowledged.
            dead = [(n, p.returncode) for n, p in procs.items() if n != sim_name and p.poll() is not None
                    and p.returncode != 0]
            for n, node_code in [d for d in dead if role_of(d[0]) == SEGMENT and d[1] < 0]:
                # A segment killed: the resolver takes its joints as locked and runs its messages.
                if n not in lost_segments:
                    lost_segments.append(n)
                    log(f"{n} died (signal {-node_code}); the resolver locks its joints and goes on")
            dead = [d for d in dead if d[0] not in lost_segments]
            if dead:
                message, code = _node_failure(*dead[0], logs)
                break
            time.sleep(0.02)
    except _Done:
        pass
    except _Stop:
        message = f"interrupted by signal {interrupted[0]}; the bag is kept"
        code = EXIT_INTERRUPTED
    except _Refused as err:
        code, message = err.code, str(err)
    except RuntimeError as err:
        message = str(err)
    finally:
        stopping.append(True)
        # The nodes first: each exits once its last messages are acknowledged (a reliable
        # message lost on the way is only repaired at the writer's next heartbeat, and the
        # ones behind it wait for it). The recorder last: it drains and closes the bag.
        nodes = [n for n in procs if n != "recorder"]
        for group in (nodes, ["recorder"] if "recorder" in procs else []):
            for n in group:
                if procs[n].poll() is None:
                    signal_group(procs[n], signal.SIGINT)
            for n in group:
                try:
                    procs[n].wait(timeout=15.0)
                except subprocess.TimeoutExpired:
                    signal_group(procs[n], signal.SIGKILL)
                    procs[n].wait()
        for s, h in old.items():
            signal.signal(s, h)
    codes = {n: p.returncode for n, p in procs.items()}
    return LaunchResult(bag=bag, ok=ok, message=message, exit_codes=codes, code=code, cpu_seconds=cpu_seconds)


# --------------------------------------------------------------- single
def _launch_single(cfg, bag, params_file, env, record, log, topics, arm=()) -> LaunchResult:
    """Every node in this process, in the run's ROS environment (rcl and Fast DDS read it
    when the context and the participants are made)."""
    keys = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR", "OPENBLAS_NUM_THREADS", "AMENT_PREFIX_PATH",
            "FASTRTPS_DEFAULT_PROFILES_FILE", provenance.KEY_ENV)
    with environment(env, keys):
        return _run_single(cfg, bag, params_file, record, log, topics, arm)


def _run_single(cfg, bag, params_file, record, log, topics, arm) -> LaunchResult:
    import importlib

    import rclpy
    from rclpy.experimental import EventsExecutor

    from .base import ConfigError
    from .recorder import Recorder

    context = rclpy.Context()
    rclpy.init(args=["--ros-args", *arm, "--params-file", str(params_file)], context=context)
    nodes, recorder = [], None
    ok, message = False, ""
    classes = {"redundancy_resolver": ("redlink_nodes.redundancy_resolver", "RedundancyResolverNode"),
               "computed_torque_controller": ("redlink_nodes.computed_torque_controller",
                                              "ComputedTorqueControllerNode"),
               "trajectory_generator": ("redlink_nodes.trajectory_generator", "TrajectoryGenerator"),
               "manipulator_sim": ("redlink_sim.manipulator_sim", "ManipulatorSim")}
    executor = EventsExecutor(context=context)
    code = EXIT_NODE_DIED

    signalled: list[int] = []

    def sigterm_as_interrupt(signum, frame):   # SIGTERM stops like Ctrl-C: code 130, bag kept
        signalled.append(signum)
        raise KeyboardInterrupt
    try:
        old_sigterm = signal.signal(signal.SIGTERM, sigterm_as_interrupt)
    except ValueError:          # not the main thread: signals stay as they are
        old_sigterm = None
    try:
        if record:
            from rclpy.parameter import Parameter
            wanted = recorder_parameters(bag, topics)
            recorder = Recorder(output=str(bag), topics=wanted["topics"], context=context, parameter_overrides=[
                Parameter("types", Parameter.Type.STRING_ARRAY, wanted["types"]),
                Parameter("finish_on", Parameter.Type.STRING, "")])
            executor.add_node(recorder)
        realtime = cfg["sim.mode"] == "realtime"
        for name in _nodes_for(cfg):
            module, cls = classes[name]
            # Real time: this thread, which spins every node, also runs the simulator's
            # periods (as in realtime_control_loop), rather than a clock thread that would
            # wait for the GIL behind the other nodes' callbacks.
            extra = {"loop_in_thread": False} if name == "manipulator_sim" and realtime else {}
            node = getattr(importlib.import_module(module), cls)(context=context, **extra)
            nodes.append(node)
            executor.add_node(node)
        sim = nodes[-1]
        log(f"started {', '.join(n.get_name() for n in nodes)} in one process")

        def disk_full() -> bool:   # the recorder stopped and closed the bag: stop the run too
            return recorder is not None and recorder.disk_full is not None
        if realtime:
            from redlink_sim.control_loop import run as run_control_loop
            controller = next(n for n in nodes if n.get_name() == "computed_torque_controller")
            run_control_loop(executor, [sim, controller], lambda: not context.ok() or disk_full())
        # Events run in C++ until the simulator is done or the recorder stopped for lack of
        # space (the timeout does not bring control back while events keep coming).
        from rclpy.task import Future
        ending = Future()
        for future in [sim.done_future] + ([recorder.finish_future] if recorder is not None else []):
            future.add_done_callback(lambda _f: ending.done() or ending.set_result(True))
        while context.ok() and not sim.done and not disk_full():
            executor.spin_until_future_complete(ending, timeout_sec=0.1)
        code = run_code(sim.exit_code)
        ok = code == EXIT_OK
        message = "finished" if ok else f"manipulator_sim failed with code {sim.exit_code} (see /diagnostics)"
        if disk_full() and not sim.done:
            code, ok = EXIT_NODE_DIED, False
            message = "the disk filled, the run stopped early: " + recorder.disk_full
        # Drain: let the last messages reach the recorder.
        drain_until = time.monotonic() + 0.3
        while time.monotonic() < drain_until:
            executor.spin_once(timeout_sec=0.02)
    except ConfigError as err:
        message = f"invalid parameter (exit code {err.code})"
        code = EXIT_BAD_INPUT
    except KeyboardInterrupt:
        message = "interrupted; the bag is kept"
        code = EXIT_INTERRUPTED
    except RuntimeError:
        # The KeyboardInterrupt of a SIGTERM raised while the C++ executor was calling a
        # Python callback reaches here as pybind11's RuntimeError ("Unable to convert call
        # argument '0' to Python object"): the run was interrupted all the same (exit 130,
        # not a traceback and 1; test_faults saw it once in a clean clone's suite).
        if not signalled:
            raise
        message = "interrupted; the bag is kept"
        code = EXIT_INTERRUPTED
    finally:
        if old_sigterm is not None:
            signal.signal(signal.SIGTERM, old_sigterm)
        if recorder is not None:
            recorder.close()
        for node in nodes + ([recorder] if recorder is not None else []):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    return LaunchResult(bag=bag, ok=ok, message=message, exit_codes={}, code=code)
