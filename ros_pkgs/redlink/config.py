"""One source of truth for every scenario parameter.

:data:`SCHEMA` lists each parameter once, with its type, default, unit, bounds and a
description. The ROS nodes declare their parameters from it (with descriptions and
ranges), the runner and the CLI validate against it, and a test loads every shipped
scenario YAML through it, so defaults, YAML files and docs cannot drift apart.

Scenario files use the usual ROS 2 ``ros__parameters`` form; everything shared sits
under the ``/**`` wildcard so one file configures every node::

    /**:
      ros__parameters:
        mechanism:
          preset: 4R
        trajectory:
          kind: lecture
          name: B

Nested mappings are flattened to dotted names (``mechanism.preset``), as ROS does.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import yaml

from .validation import ParameterError, UnknownNameError

SCENARIO_DIR = pathlib.Path(__file__).resolve().parent / "scenarios"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: dotted name, type, default, unit, bounds, allowed names, description.

    ``kind`` is one of "float", "int", "bool", "str", "float[]", "str[]". ``dynamic``
    parameters may be changed on a running node (``ros2 param set``).
    """

    name: str
    kind: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    dynamic: bool = False

    @property
    def section(self) -> str:
        return self.name.split(".", 1)[0]

    def allowed(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        text = {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string",
                "float[]": "a list of numbers", "str[]": "a list of strings"}[self.kind]
        if self.low is not None and self.high is not None:
            text += f" in [{self.low:g}, {self.high:g}]"
        elif self.low is not None:
            text += f" >= {self.low:g}"
        elif self.high is not None:
            text += f" <= {self.high:g}"
        return text + (f" ({self.unit})" if self.unit else "")

    def check(self, value: Any) -> Any:
        """Coerce and validate one value; raises :class:`ParameterError` naming this parameter."""
        k = self.kind
        try:
            if k == "float":
                if isinstance(value, bool):
                    raise TypeError
                v = float(value)
                if not math.isfinite(v):
                    raise ValueError
            elif k == "int":
                if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                    raise TypeError
                v = int(value)
            elif k == "bool":
                if not isinstance(value, bool):
                    raise TypeError
                v = value
            elif k == "str":
                if not isinstance(value, str):
                    raise TypeError
                v = value
            elif k == "float[]":
                if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
                    raise TypeError
                v = [float(x) for x in value]
                if any(isinstance(x, bool) for x in value) or not all(math.isfinite(x) or
                                                                       (self.name.endswith(("_max", "_min")) and math.isinf(x))
                                                                       for x in v):
                    raise ValueError
            elif k == "str[]":
                if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
                    raise TypeError
                v = [str(x) for x in value]
            else:  # pragma: no cover - schema error
                raise AssertionError(k)
        except (TypeError, ValueError):
            raise ParameterError(self.name, value, self.allowed()) from None
        if self.choices and v not in self.choices:
            raise UnknownNameError(self.name, v, self.choices)
        if k in ("float", "int"):
            if (self.low is not None and v < self.low) or (self.high is not None and v > self.high):
                raise ParameterError(self.name, value, self.allowed())
        if k == "float[]" and (self.low is not None or self.high is not None):
            for i, x in enumerate(v):
                if (self.low is not None and x < self.low) or (self.high is not None and x > self.high):
                    raise ParameterError(f"{self.name}[{i}]", x, self.allowed())
        return v


def _p(*args, **kwargs) -> ParamSpec:
    return ParamSpec(*args, **kwargs)


METHODS = ("optimum", "gradient_projection", "segmented")
TRAJECTORY_KINDS = ("lecture", "line", "circle", "polyline", "demand_filter")

SCHEMA: tuple[ParamSpec, ...] = (
    _p("scenario.name", "str", "default", "Scenario label, used in bag names and reports."),
    # --- mechanism (the true arm; the controller may use a different model)
    _p("mechanism.preset", "str", "4R", "Mechanism preset: 2R, 3R, 4R, 5R (the lecture's arms), two_link_report, "
       "uniform (n equal links), five_bar, closed_6dof, four_bar."),
    _p("mechanism.first_length", "float", 0.25, "First link length of the lecture's arms; the others follow the "
       "lecture's ratios.", "m", low=1e-6),
    _p("mechanism.mu", "float", 0.5, "Tip-mass ratio M/m of the report's two-link arm.", low=0.0),
    _p("mechanism.n", "int", 10, "Number of links of the uniform preset.", low=2, high=1000),
    _p("mechanism.reach", "float", 0.5, "Total length of the uniform preset.", "m", low=1e-6),
    _p("mechanism.lengths", "float[]", [], "Link lengths overriding the preset's (empty: the preset's).", "m"),
    _p("mechanism.masses", "float[]", [], "Link masses (empty: the preset's).", "kg"),
    _p("mechanism.com", "float[]", [], "Joint-to-centre-of-mass distances (empty: the preset's).", "m"),
    _p("mechanism.gyration", "float[]", [], "Radii of gyration about the centres of mass (empty: the preset's).", "m"),
    _p("mechanism.tip_mass", "float", -1.0, "Point mass at the end effector; negative keeps the preset's value.", "kg"),
    _p("mechanism.armature", "float[]", [], "Serial arms: rotor inertia reflected to each joint (a motor's rotor "
       "inertia times its gear ratio squared); one value for every joint, or one per joint (empty: none).",
       "kg·m^2"),
    _p("mechanism.q_min", "float[]", [], "Lower joint limits (empty: -pi).", "rad"),
    _p("mechanism.q_max", "float[]", [], "Upper joint limits (empty: +pi).", "rad"),
    _p("mechanism.qd_max", "float[]", [], "Joint speed limits (empty: none).", "rad/s"),
    _p("mechanism.tau_max", "float[]", [], "Joint torque limits (empty: none).", "N·m"),
    _p("mechanism.base", "float[]", [0.0, 0.0], "Base position (serial arms).", "m"),
    _p("mechanism.gravity", "float", 0.0, "Gravity along -y; 0 for a horizontal arm.", "m/s^2", low=0.0),
    _p("mechanism.tau_normalisation", "str", "analytic", "Closed chains: what the transmission index tau = "
       "abs(det U) / max abs(det U) divides by: analytic, la*lb (the lecture's: tau = abs(sin(gamma1 - gamma2))), "
       "or reachable, the largest abs(det U) within the joint limits.", choices=("analytic", "reachable")),
    # --- trajectory
    _p("trajectory.kind", "str", "lecture", "CP path kind, or demand_filter for the report's joint-space demand.",
       choices=TRAJECTORY_KINDS),
    _p("trajectory.name", "str", "B", "The lecture's trajectory A-E (kind lecture).", choices=("A", "B", "C", "D", "E")),
    _p("trajectory.start", "float[]", [0.144, -0.407], "Line start (kind line).", "m"),
    _p("trajectory.end", "float[]", [0.144, 0.407], "Line end (kind line).", "m"),
    _p("trajectory.center", "float[]", [0.25, 0.0], "Circle centre (kind circle).", "m"),
    _p("trajectory.radius", "float", 0.1, "Circle radius (kind circle).", "m", low=1e-9),
    _p("trajectory.start_angle", "float", 0.0, "Arc start angle (kind circle).", "rad"),
    _p("trajectory.end_angle", "float", 2 * math.pi, "Arc end angle (kind circle).", "rad"),
    _p("trajectory.waypoints", "float[]", [0.2, -0.2, 0.3, 0.0, 0.2, 0.2], "Polyline waypoints x0, y0, x1, y1, ...", "m"),
    _p("trajectory.duration", "float", 4.0, "Time to travel the path.", "s", low=1e-3),
    _p("trajectory.scaling", "str", "quintic", "Time scaling.", choices=("quintic", "trapezoidal")),
    _p("trajectory.blend", "float", 0.25, "Ramp fraction of the trapezoidal scaling.", low=1e-3, high=0.5),
    _p("trajectory.posture", "str", "free", "End-effector posture: free (the resolver chooses), constant, or "
       "linear from phi_start to phi_end (the lecture's §4.5).", choices=("free", "constant", "linear")),
    _p("trajectory.phi_start", "float", 0.0, "Posture at the start of the path.", "rad"),
    _p("trajectory.phi_end", "float", 0.0, "Posture at the end of the path.", "rad"),
    _p("trajectory.hold", "float", 0.5, "Time the final target is held after the path ends.", "s", low=0.0),
    _p("trajectory.theta_final", "float[]", [1.0, 0.5], "Demand filter: final joint angles theta_d0.", "rad"),
    _p("trajectory.theta_start", "float[]", [], "Demand filter: start angles (empty: zeros).", "rad"),
    _p("trajectory.time_constant", "float", 0.1, "Demand filter time constant tau.", "s", low=1e-6),
    _p("trajectory.lookahead", "int", 50, "Lockstep: how many targets the generator may publish ahead of the "
       "simulated clock.", low=1, high=100000),
    # --- resolver
    _p("resolver.method", "str", "optimum", "Redundancy resolution method.", choices=METHODS),
    _p("resolver.objective", "str", "posture_manipulability", "Objective to maximise (a registered name).",
       dynamic=True),
    _p("resolver.objective_exponent", "float", 2.0, "Exponent n of tau in the objective tau^n w.", low=0.0,
       dynamic=True),
    _p("resolver.objective_terms", "str[]", [], "Terms of a weighted_sum objective.", dynamic=True),
    _p("resolver.objective_weights", "float[]", [], "Weights of the weighted_sum terms.", dynamic=True),
    _p("resolver.blend_time", "float", 0.5, "Run-time changes of the objective (resolver.objective*) or of "
       "resolver.gain: the setpoint moves from the old solution to the new one over this time along a quintic "
       "(position, velocity and acceleration stay continuous); 0: at once.", "s", low=0.0, high=60.0, dynamic=True),
    _p("resolver.mode", "str", "continuation", "Optimum configuration: continuation (warm start) or global "
       "(multi-start at every point).", choices=("continuation", "global")),
    _p("resolver.elbow", "int", 1, "2R branch of the first two joints: 1 (lecture) or -1.", low=-1, high=1),
    _p("resolver.gain", "float", 1.0, "Gradient projection: null-space gain k; one whose self-motion step is "
       "unstable for the arm (k*dt*mu >= 2, measured at the start and at a change) is refused with the limit.",
       low=0.0, dynamic=True),
    _p("resolver.damping", "float", 0.01, "Gradient projection: largest damping factor lambda.", "m", low=0.0),
    _p("resolver.singular_epsilon", "float", 0.01, "Gradient projection: smallest singular value below which "
       "damping starts.", "m", low=0.0),
    _p("resolver.segments", "int", 2, "Segmented method: K segments of contiguous joints, each resolving its own "
       "joints from its two neighbours' messages (1 <= K <= the arm's joints).", low=1, high=1000),
    _p("resolver.segment_delay", "int", 0, "Segmented method: periods each message between neighbouring segments "
       "takes per hop (0: ideal exchange within the period).", "periods", low=0, high=1000),
    _p("resolver.segment_nodes", "bool", False, "Segmented method in the ROS stack: each segment is its own "
       "segment_resolver node process and the neighbours' messages go over DDS topics (segment_<k>/...); "
       "lockstep only. false: the segments run inside the resolver node."),
    _p("resolver.segment_timeout", "float", 2.0, "Segment nodes: wall time the resolver waits for a segment's "
       "answer before it restarts the exchange once, and then takes the segment as dead (its joints locked, "
       "the resolver runs its messages).", "s", low=0.05, high=600.0),
    _p("segment.index", "int", 0, "A segment_resolver node: the segment it runs (0 at the base, up to "
       "resolver.segments - 1); the launcher sets it.", low=0, high=999),
    _p("resolver.condition_limit", "float", 1000.0, "Condition number above which a step is near-singular.", low=1.0),
    _p("resolver.tau_threshold", "float", 0.0, "Closed chains: lowest transmission index accepted.", low=0.0,
       high=1.0, dynamic=True),
    _p("resolver.xatol", "float", 1e-9, "Nelder-Mead tolerance on the redundant parameters.", "rad", low=1e-15),
    _p("resolver.seed", "int", 0, "Scrambling seed of the global mode's Sobol starts (more than 3 free "
       "parameters).", low=0),
    # --- controller
    _p("controller.omega_n", "float", 30.0, "Natural frequency of the critically damped error dynamics "
       "(Kp = wn^2, Kd = 2 wn); at most 0.5/sim.dt, the sampled loop's stability bound with a gain margin of 2 "
       "(redlink.control.stability).", "rad/s", low=0.0, dynamic=True),
    _p("controller.kp", "float[]", [], "Per-joint position gains overriding omega_n (empty: wn^2).", "1/s^2",
       low=0.0, dynamic=True),
    _p("controller.kd", "float[]", [], "Per-joint velocity gains overriding omega_n (empty: 2 wn); each with kd*dt <= 1 and kp*dt <= kd "
       "(the stability bound, as for omega_n).", "1/s",
       low=0.0, dynamic=True),
    _p("controller.blend_time", "float", 0.2, "Run-time gain changes move from the old gains to the new ones "
       "over this time along a quintic, so the torque stays continuous; 0: at once.", "s", low=0.0, high=60.0,
       dynamic=True),
    _p("controller.model_tip_mass", "float", -1.0, "Tip mass the controller's model assumes; negative: the "
       "true one (a different value studies model error).", "kg"),
    _p("controller.hold_point", "str", "midpoint", "Where the model is evaluated over the period the torque is "
       "held: midpoint, the state predicted for t + dt/2 (stable while sqrt(a)*dt < 2.4 for every real mode a > 0 "
       "of d(qdd)/dq at the held torque and omega*dt < pi for every a = -omega^2); sample, the measured state "
       "(needs a*dt < 2 kd: long chains of light links diverge) (redlink.control.stability).",
       choices=("midpoint", "sample")),
    # --- simulator
    _p("sim.dt", "float", 0.001, "Control and simulation period.", "s", low=1e-6, high=1.0),
    _p("sim.clock_every", "int", 0, "Publish /clock every N control periods (and at the first and the last); "
       "0: 10 in lockstep, 1 in real time. Nodes answer messages by their stamps, so a coarser clock only "
       "coarsens their now() (logs, diagnostics) and saves every node a /clock message per period; the "
       "trajectory generator paces itself on /clock, so trajectory.lookahead must be at least N, and it "
       "releases N targets at each tick: in real time those bursts reach the controller's thread and cost "
       "missed periods, hence 1 there.", low=0, high=100000),
    _p("sim.substeps", "int", 1, "Integrator steps per control period.", low=1, high=1000),
    _p("sim.integrator", "str", "rk4", "Fixed-step integrator.", choices=("rk4", "semi_implicit_euler")),
    _p("sim.mode", "str", "lockstep", "lockstep: advance when the command for the step has arrived "
       "(deterministic); realtime: paced by the wall clock, zero-order hold.", choices=("lockstep", "realtime")),
    _p("sim.q0", "float[]", [], "Initial joint angles (empty: the optimum configuration at the path start: the "
       "optimum resolver's global search, refined by SLSQP when it uses Sobol starts, or damped least squares "
       "and SLSQP when it finds no feasible start, as for many short links; redlink.redundancy.start).", "rad"),
    _p("sim.qd0", "float[]", [], "Initial joint velocities (empty: zeros).", "rad/s"),
    _p("sim.damping", "float", 0.0, "Viscous joint damping.", "N·m·s/rad", low=0.0),
    _p("sim.backend", "str", "auto", "Dynamics backend.", choices=("auto", "compiled", "numpy", "pinocchio", "two_link")),
    _p("sim.duration", "float", 0.0, "Simulated time; 0: the trajectory's duration.", "s", low=0.0),
    _p("sim.realtime_priority", "int", 50, "Realtime mode: SCHED_FIFO priority of the simulator's and the "
       "controller's threads while the loop runs (the simulator's clock thread one above), as ros2_control does; "
       "the generator's and the resolver's 5 below (they are on the control path too). 0: normal scheduling. Needs CAP_SYS_NICE (root, or an rtprio limit): without it both keep normal "
       "scheduling and /diagnostics says why (realtime_scheduling).", low=0, high=98),
    _p("sim.realtime_loop", "str", "composed", "Realtime mode, under `redlink run`: composed runs the simulator "
       "and the controller in one process whose one real-time thread runs each period (state, answer, "
       "arrival; redlink_sim.control_loop, like ros2_control's controller manager); separate runs them as "
       "their own processes, the simulator's clock thread waiting for the controller's answer over DDS. "
       "Lockstep runs: sim.lockstep_loop.", choices=("composed", "separate")),
    _p("sim.lockstep_loop", "str", "separate", "Lockstep mode, under `redlink run`: separate runs the simulator "
       "and the controller as their own processes (the default); composed runs them in one process "
       "(redlink_sim.control_loop; the state and the torque pass between them inside the process), the same "
       "bags bit for bit; it may be faster where the messages are large (the 1000-link arm's control loop "
       "real-time factor 0.56-0.80 composed against 0.55-0.60 separate here; at 500 links no faster: "
       "docs/performance.md).", choices=("separate", "composed")),
    _p("sim.wait_for_subscribers", "int", -1, "Subscribers of /joint_states to wait for before the first step; "
       "-1 (auto): the controller and every other subscriber the graph shows (a recorder started before the "
       "simulator), once none has appeared for 1 s. redlink run sets the count of its plan (the controller and "
       "the recorder).", low=-1, high=100),
    _p("sim.command_timeout", "float", 10.0, "Wall time to wait for a command before reporting the pipeline "
       "stalled (lockstep: every command; real time: the first one, which starts the clock).", "s", low=0.01),
    _p("sim.command_hold", "float", 0.02, "Real time: how long the simulator applies the last command again "
       "when no command answers the current period (a zero-order hold); past that it brakes the arm to rest "
       "(sim.brake_time) until commands answer again, so that a stalled or starved controller cannot drive "
       "the arm with a stale torque. /diagnostics counts braked_periods.", "s", low=0.0, high=10.0),
    _p("sim.brake_time", "float", 0.05, "Real time: time constant of that controlled stop (IEC 60204-1 stop "
       "category 1 without the final torque-off, so the arm holds its pose): the plant's own inverse dynamics "
       "for qdd = -qd/T, every joint's speed decaying as exp(-t/T), gravity held; clipped to mechanism.tau_max. "
       "Below 2 sim.dt, 2 sim.dt is used (the decay must be resolved by the integrator).", "s", low=1e-4,
       high=10.0),
    _p("sim.tracking_error_max", "float", 0.05, "Tracking impossible: an end-effector error from the path "
       "above this while some joint torque is at its limit (mechanism.tau_max) for sim.saturation_time stops "
       "the run with an error status and exit code 6 (CP paths; 0: never).", "m", low=0.0),
    _p("sim.saturation_time", "float", 0.2, "How long the torque must stay saturated with the error above "
       "sim.tracking_error_max before the run stops as tracking impossible.", "s", low=0.0, high=3600.0),
    _p("sim.failures", "str[]", [], "Scheduled actuator failures, entries 'JOINT:MODE@TIME' (e.g. '2:locked@2.0': "
       "joint 2 locks at t = 2.0 s; MODE locked, limp or healthy), from the first step at or after TIME; every "
       "node reads the same schedule (empty: none)."),
    _p("sim.standing", "bool", False, "Run without end (redlink up): the simulator steps until it is stopped, no "
       "tracking check against the scenario's path (the path server reports tracking per goal), and the resolver's "
       "target gate uses the goals.*_max caps instead of one path's limits. False: the scenario's one path, then "
       "finished (redlink run)."),
    # --- goals (the standing stack's path server, redlink_nodes.path_server; redlink.goals)
    _p("goals.start_policy", "str", "approach", "A goal whose path starts away from the current target: approach "
       "(prepend a straight approach in task space, rest to rest) or reject.", choices=("approach", "reject")),
    _p("goals.start_tolerance", "float", 0.001, "goals.start_policy reject: how far the path's start may be from the "
       "current target (position; the same number in rad for a specified posture).", "m", low=0.0),
    _p("goals.approach_speed", "float", 0.2, "Peak end-effector speed of an approach segment.", "m/s", low=1e-6),
    _p("goals.duration_min", "float", 0.05, "Shortest goal duration accepted.", "s", low=1e-3),
    _p("goals.duration_max", "float", 600.0, "Longest goal duration accepted.", "s", low=1e-3),
    _p("goals.speed_max", "float", 2.0, "Largest end-effector speed a goal may ask for; the resolver's target gate "
       "allows twice this in a standing stack (sim.standing).", "m/s", low=1e-6),
    _p("goals.acceleration_max", "float", 20.0, "Largest end-effector acceleration a goal may ask for (the gate: "
       "twice this).", "m/s^2", low=1e-6),
    _p("goals.posture_rate_max", "float", 6.0, "Largest posture rate a goal may ask for (the gate: twice this).",
       "rad/s", low=1e-6),
    _p("goals.posture_acceleration_max", "float", 60.0, "Largest posture acceleration a goal may ask for (the gate: "
       "twice this).", "rad/s^2", low=1e-6),
    _p("goals.check_samples", "int", 100, "Points of a goal sampled through a copy of the resolver before it is "
       "accepted (the first unreachable one is named).", low=2, high=100000),
    _p("goals.feedback_rate", "float", 20.0, "Action feedback rate while a goal runs.", "Hz", low=10.0, high=1000.0),
    _p("goals.stream_topic", "str", "cp_command", "Topic on which a user's node may stream CartesianTargets while no "
       "goal runs (relative: in the arm's namespace); the path server follows them (redlink.goals.StreamFollower)."),
    _p("goals.stream_timeout", "float", 0.1, "Watchdog: a streamed command older than this is no longer followed; "
       "the arm decelerates to rest and holds (a stale-command event).", "s", low=1e-3, high=60.0),
    _p("goals.stream_bandwidth", "float", 10.0, "Bandwidth omega of the critically damped filter between the "
       "streamed commands and the per-period targets.", "rad/s", low=0.1, high=1000.0),
    _p("goals.stream_speed_max", "float", 0.5, "Largest end-effector speed of a stream's targets (at most "
       "goals.speed_max).", "m/s", low=1e-6),
    _p("goals.stream_acceleration_max", "float", 5.0, "Largest end-effector acceleration of a stream's targets (at "
       "most goals.acceleration_max).", "m/s^2", low=1e-6),
    _p("goals.stream_posture_rate_max", "float", 1.0, "Largest posture rate of a stream's targets (at most "
       "goals.posture_rate_max).", "rad/s", low=1e-6),
    _p("goals.stream_posture_acceleration_max", "float", 10.0, "Largest posture acceleration of a stream's targets "
       "(at most goals.posture_acceleration_max).", "rad/s^2", low=1e-6),
    # --- provenance (who may write the control path's inputs; redlink_nodes.provenance)
    _p("provenance.key_file", "str", "", "File holding the run key (hex) that authenticates every per-period "
       "message (an HMAC in its frame_id or label); empty: the key in $REDLINK_RUN_KEY, which redlink run sets, "
       "or none (samples are then not authenticated)."),
    _p("provenance.writers", "str[]", [], "Expected publisher of each input, entries 'topic=node' (e.g. "
       "'effort_command=computed_torque_controller'; relative names are in the node's namespace, so another "
       "arm's node is not expected); any other publisher is reported once in /diagnostics "
       "(intruder_<topic>); empty: redlink run's plan."),
    # --- lifecycle (the managed nodes: controller and simulator; redlink_nodes.lifecycle)
    _p("lifecycle.autostart", "bool", True, "A managed node (computed_torque_controller, manipulator_sim) "
       "configures and activates itself at start; false: it waits unconfigured for the lifecycle services "
       "(redlink run and the launch file set false and drive the transitions)."),
)

SPECS: dict[str, ParamSpec] = {s.name: s for s in SCHEMA}

#: ``sim.clock_every`` = 0 in lockstep: a tenth of the /clock messages (CPU sets the
#: lockstep rate; docs/performance.md).
CLOCK_EVERY_LOCKSTEP = 10

#: The parameters each node declares: its role. ``section.*`` takes a whole section. A
#: node declares only these (``ros2 param list`` shows them, ``ros2 param set`` of any other
#: is refused), the launcher gives each process only its nodes' parameters, and
#: docs/interfaces.md's table says which nodes take each. A node reads only what it
#: declares (:class:`NodeConfig`). Why some entries cross sections: the simulator owns the
#: run, so it knows the path (its length, the tracking check) and chooses the start
#: configuration (the resolver's objective, branch and seed, unless ``sim.q0`` is given);
#: the resolver builds the path and knows the run's length and failures; the controller
#: knows only the arm, its gains and the period. ``scenario.name`` is the run's label,
#: read by ``redlink run`` and the analysis, by no node.
NODE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "trajectory_generator": ("trajectory.*", "sim.dt", "sim.duration", "sim.mode", "sim.realtime_priority",
                             "provenance.*"),
    "redundancy_resolver": ("mechanism.*", "trajectory.*", "resolver.*", "sim.dt", "sim.duration", "sim.mode",
                            "sim.realtime_priority", "sim.q0", "sim.qd0", "sim.failures", "sim.standing",
                            "goals.speed_max", "goals.acceleration_max", "goals.posture_rate_max",
                            "goals.posture_acceleration_max", "provenance.*"),
    "computed_torque_controller": ("mechanism.*", "controller.*", "sim.dt", "sim.mode", "sim.backend",
                                   "sim.realtime_priority", "sim.failures", "provenance.*", "lifecycle.*"),
    "manipulator_sim": ("mechanism.*", "trajectory.*", "sim.*", "resolver.objective", "resolver.objective_exponent",
                        "resolver.objective_terms", "resolver.objective_weights", "resolver.elbow", "resolver.seed",
                        "provenance.*", "lifecycle.*"),
    # One segment of the segmented method (resolver.segment_nodes): its own links from the
    # mechanism, its index, and how the segments exchange; the rest comes with each request.
    "segment_resolver": ("mechanism.*", "resolver.segments", "resolver.segment_delay", "segment.index",
                         "sim.dt", "sim.mode", "provenance.*"),
    # A standing stack's source of targets (instead of the generator): it learns paths from goals,
    # builds the resolver's copy that checks them, and paces itself on /clock as the generator.
    # trajectory.posture: the start configuration is the optimum in the scenario's posture mode,
    # and the first hold keeps that mode (else the resolver would move the arm to another optimum).
    "path_server": ("mechanism.*", "resolver.*", "goals.*", "sim.dt", "sim.mode", "sim.realtime_priority",
                    "trajectory.lookahead", "trajectory.posture", "provenance.*"),
}


def _takes(patterns: Iterable[str], name: str) -> bool:
    return any(name == p or (p.endswith(".*") and name.startswith(p[:-1])) for p in patterns)


def node_parameters(node: str) -> list[ParamSpec]:
    """The specs ``node`` declares (:data:`NODE_PARAMETERS`), in schema order."""
    patterns = NODE_PARAMETERS[node]
    return [s for s in SCHEMA if _takes(patterns, s.name)]


def nodes_taking(name: str) -> list[str]:
    """The nodes whose role includes parameter ``name``."""
    return [node for node, patterns in NODE_PARAMETERS.items() if _takes(patterns, name)]


class ForeignParameterError(ParameterError):
    """A scenario parameter given to a node whose role does not include it."""

    def __init__(self, name: str, value: Any, node: str):
        owners = nodes_taking(name)
        where = (" and ".join(owners) if len(owners) <= 2 else ", ".join(owners[:-1]) + " and " + owners[-1]) \
            if owners else "no node: it labels the run for redlink run and the analysis"
        super().__init__(name, value, f"a parameter of {node}")
        self.node = node
        self.args = (f"{name} = {value!r} is not a parameter of {node} (it belongs to {where}); give it to "
                     f"that node, or put it under '/**' in a params file, which configures every node",)


class NodeConfig(dict):
    """A node's validated parameters: reading one its role does not declare is a bug of the
    role table (:data:`NODE_PARAMETERS`), so it raises instead of handing out a default
    that the user may have set elsewhere."""

    def __init__(self, values: Mapping[str, Any], node: str):
        super().__init__(values)
        self.node = node

    def __missing__(self, key):
        raise KeyError(f"{self.node} reads {key}, which its role (redlink.config.NODE_PARAMETERS) does not "
                       f"declare")

    def get(self, key, default=None):
        if key in self or key not in SPECS:
            return super().get(key, default)
        return self.__missing__(key)

    def changed(self, changes: Mapping[str, Any]) -> "NodeConfig":
        return NodeConfig(dict(self, **changes), self.node)


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def defaults() -> dict[str, Any]:
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default) for s in SCHEMA}


def validate(values: Mapping[str, Any], *, strict: bool = True,
             names: Iterable[str] | None = None) -> dict[str, Any]:
    """Complete ``values`` with the defaults and check every entry against :data:`SCHEMA`.

    Unknown names raise (``strict``) with the list of the section's known names.
    ``names``: the parameters the caller was given (a node: the ones it declares); the
    checks across parameters skip those it does not have (their values are defaults here).
    """
    out = defaults()
    for name, value in values.items():
        spec = SPECS.get(name)
        if spec is None:
            if strict:
                section = name.split(".", 1)[0]
                known = [s.name for s in SCHEMA if s.section == section]
                if known:
                    raise UnknownNameError("parameter", name, known)
                # A misspelt section: the sections, and the nearest parameter of any of them.
                raise UnknownNameError("parameter", name, sorted({s.section for s in SCHEMA}), list(SPECS))
            continue
        out[name] = spec.check(value)
    if out["sim.clock_every"] == 0:
        out["sim.clock_every"] = CLOCK_EVERY_LOCKSTEP if out["sim.mode"] == "lockstep" else 1
    check_combined(out, names)
    return out


def check_combined(out: Mapping[str, Any], names: Iterable[str] | None = None) -> None:
    """The checks that involve several parameters (at start and, from the nodes'
    parameter callback, for every run-time change); raises :class:`ParameterError`.
    ``names`` as for :func:`validate` (None: all); a check runs where all its inputs are."""
    have = (lambda *keys: True) if names is None else (lambda *keys, _n=set(names): _n.issuperset(keys))
    if have("trajectory.lookahead", "sim.clock_every") and out["trajectory.lookahead"] < out["sim.clock_every"]:
        # The generator publishes up to lookahead targets past the newest /clock it saw: with
        # fewer than one clock period of targets the simulator would wait for one forever.
        raise ParameterError("trajectory.lookahead", out["trajectory.lookahead"],
                             f"an integer >= sim.clock_every = {out['sim.clock_every']} (the generator learns "
                             f"the simulated time only every sim.clock_every periods)")
    if have("goals.duration_min", "goals.duration_max") and out["goals.duration_max"] < out["goals.duration_min"]:
        raise ParameterError("goals.duration_max", out["goals.duration_max"],
                             f"a duration >= goals.duration_min = {out['goals.duration_min']:g} s")
    for stream, cap in (("speed_max", "speed_max"), ("acceleration_max", "acceleration_max"),
                        ("posture_rate_max", "posture_rate_max"),
                        ("posture_acceleration_max", "posture_acceleration_max")):
        # A stream's targets pass the resolver's target gate, whose limits are the caps.
        s_key, c_key = f"goals.stream_{stream}", f"goals.{cap}"
        if have(s_key, c_key) and out[s_key] > out[c_key]:
            raise ParameterError(s_key, out[s_key], f"a value <= {c_key} = {out[c_key]:g} (the resolver's target "
                                 f"gate takes the goals' caps)")
    if have("resolver.segment_nodes", "resolver.method") and out["resolver.segment_nodes"] \
            and out["resolver.method"] != "segmented":
        raise ParameterError("resolver.segment_nodes", True, f"false with resolver.method = "
                             f"{out['resolver.method']!r} (segment nodes run the segmented method)")
    if have("resolver.segment_nodes", "sim.mode") and out["resolver.segment_nodes"] and out["sim.mode"] != "lockstep":
        raise ParameterError("resolver.segment_nodes", True, f"false with sim.mode = {out['sim.mode']!r}: segment "
                             "nodes run in lockstep only (in real time the segments run inside the resolver node)")
    if have("segment.index", "resolver.segments") and out["segment.index"] >= out["resolver.segments"]:
        raise ParameterError("segment.index", out["segment.index"],
                             f"an integer in [0, {out['resolver.segments'] - 1}] (resolver.segments = "
                             f"{out['resolver.segments']})")
    if have("sim.dt", "controller.omega_n", "controller.kp", "controller.kd"):
        check_loop_gains(out)


def check_loop_gains(cfg: Mapping[str, Any]) -> None:
    """Refuse controller gains the sampled loop cannot keep stable at ``sim.dt`` with a gain
    margin of 2 (:mod:`redlink.control.stability`: omega_n*dt <= 0.5, or per joint
    kd*dt <= 1 and kp*dt <= kd), naming the parameter that sets the failing gain."""
    from .control.stability import gain_problem, omega_n_max
    dt, wn = cfg["sim.dt"], cfg["controller.omega_n"]
    kp_list, kd_list = list(cfg["controller.kp"]), list(cfg["controller.kd"])
    if kp_list and kd_list and len(kp_list) != len(kd_list):
        return  # scenario.build_controller refuses lengths that differ from the joint count
    m = max(len(kp_list), len(kd_list), 1)
    kp = kp_list or [wn * wn] * m
    kd = kd_list or [2.0 * wn] * m
    problem = gain_problem(kp, kd, dt)
    if problem is None:
        return
    j, reason = problem
    if not kp_list and not kd_list:
        raise ParameterError("controller.omega_n", wn,
                             f"a number in [0, {omega_n_max(dt):g}] (rad/s) at sim.dt = {dt:g} s: the sampled "
                             f"critically damped loop is unstable from omega_n*dt = 1, and redlink keeps a gain "
                             f"margin of 2 (omega_n*dt <= 0.5)")
    if reason.startswith("kd") and not kd_list:
        raise ParameterError("controller.omega_n", wn, f"a value with 2*omega_n = kd satisfying {reason}")
    name, values = ("controller.kd", kd_list) if reason.startswith("kd") or not kp_list else ("controller.kp", kp_list)
    raise ParameterError(f"{name}[{j}]", values[j], reason)


def parse_ros_parameters_yaml(text: str, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters from a ``ros__parameters`` YAML (``/**`` first, then the node's own section)."""
    try:
        doc = yaml.safe_load(text) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "somewhere"
        raise ParameterError("scenario file", where,
                             f"valid YAML ({getattr(err, 'problem', None) or 'a syntax error'} there)") from None
    if not isinstance(doc, Mapping):
        raise ParameterError("scenario file", type(doc).__name__, "a mapping of node names to ros__parameters")
    merged: dict[str, Any] = {}
    keys = ["/**"] + ([node_name, "/" + node_name] if node_name else [])
    for key in keys:
        section = doc.get(key)
        if section is None:
            continue
        if not isinstance(section, Mapping) or "ros__parameters" not in section:
            raise ParameterError(f"scenario file [{key}]", section, "a mapping with a ros__parameters key")
        merged.update(flatten(section["ros__parameters"] or {}))
    if not merged and doc:
        raise ParameterError("scenario file", list(doc), "a '/**:' section with ros__parameters")
    return merged


def scenario_path(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """A shipped scenario by name (``lecture_4r_B``) or a path to a YAML file."""
    p = pathlib.Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise ParameterError("scenario", str(p), "an existing YAML file or a shipped scenario name")
        return p
    candidate = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not candidate.exists():
        raise UnknownNameError("scenario", str(name_or_path), shipped_scenarios())
    return candidate


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str | pathlib.Path, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Validated flat parameters of a scenario (shipped name or YAML path) plus overrides."""
    path = scenario_path(name_or_path)
    try:
        values = parse_ros_parameters_yaml(path.read_text())
    except ParameterError as err:
        if not err.name.startswith("scenario file"):
            raise
        raise ParameterError(err.name.replace("scenario file", f"scenario file {path}", 1), err.value,
                             err.allowed) from None
    if overrides:
        values.update(overrides)
    cfg = validate(values)
    if cfg["scenario.name"] == "default" and path.parent == SCENARIO_DIR:
        cfg["scenario.name"] = path.stem
    return cfg


def to_ros_parameters_yaml(cfg: Mapping[str, Any]) -> str:
    """The inverse of :func:`parse_ros_parameters_yaml`: every parameter under ``/**``."""
    tree: dict[str, Any] = {}
    for name, value in cfg.items():
        node = tree
        parts = name.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return yaml.safe_dump({"/**": {"ros__parameters": tree}}, sort_keys=False)


def parameters_markdown() -> str:
    """The parameter table of docs/interfaces.md (a test keeps the two identical)."""
    short = {"trajectory_generator": "generator", "redundancy_resolver": "resolver",
             "computed_torque_controller": "controller", "manipulator_sim": "sim", "path_server": "path server",
             "segment_resolver": "segment"}
    lines = ["| parameter | type | default | unit | allowed | run-time change | nodes | description |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in SCHEMA:
        default = s.default if not isinstance(s.default, float) else f"{s.default:g}"
        allowed = s.allowed().replace("|", "/")
        nodes = ", ".join(short[n] for n in nodes_taking(s.name)) or "none (`redlink run`)"
        lines.append(f"| `{s.name}` | {s.kind} | `{default}` | {s.unit} | {allowed} | "
                     f"{'yes' if s.dynamic else 'no'} | {nodes} | {s.description} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # python -m redlink.config > table.md
    print(parameters_markdown(), end="")
