"""One run, whatever it came from: a recorded bag or a :class:`redlink.runner.RunResult`.

:class:`RunData` holds the time series every metric and plot works on, so
:mod:`redlink.analysis.metrics` never needs to know whether the numbers came from the
ROS stack (a bag) or from the one-process runner.

* :func:`load_bag` reads a rosbag2 + MCAP directory (or a bare ``.mcap`` file) with
  :func:`redlink.analysis.bag.read_bag` (``recover=True``: a bag cut by a crash gives its
  data up to the cut) and the ``scenario.yaml`` the launcher writes beside the bag
  (mechanism, torque limits, simulator mode). A complete bag directory is decoded
  column-wise from the raw CDR bytes (:mod:`redlink.analysis.fastcdr`, :data:`COLUMN_SPEC`:
  the fields below of the known message types straight into numpy arrays, ~10x faster);
  the result is the same :class:`RunData`, bit for bit, as decoding every message with
  rosbags (``load_bag(path, fast=False)``), which is what truncated bags, bare ``.mcap``
  files, other message types and whatever else the column path cannot vouch for get.
  Topics and what each gives:

  ============================  ==========================================================
  ``/controller_state``         control-step series: t (header stamp), q, q̇ (feedback),
                                q_d, q̇_d, q̈_d (reference*), τ (output), saturated flags
  ``/joint_states``             fallback for q, q̇, τ (effort) when there is no controller
                                state
  ``/joint_setpoint``           the setpoint stream as the resolver (or the demand
                                generator) published it: t, q_d, q̇_d
  ``/cp_target`` + ``/ee_pose`` Cartesian target and actual end effector, matched at equal
                                header stamps
  ``/resolver_state``           w, w_p, τ (transmission index), objective value, condition
                                number, solve time, iterations, status
  ``/diagnostics``              the simulator's last status: values such as
                                ``commands_in_time`` and ``missed_periods`` (real-time runs)
  ============================  ==========================================================

  ``metadata.yaml`` gives what the recorder lost (``custom_data``, key
  :data:`RECORDER_LOSSES_KEY`, written by ``redlink_nodes.recorder``): per topic the
  messages received and lost and how they were counted; a note names every topic
  with a loss, since the metrics only see what was kept.

* :func:`from_run_result` converts a runner result.
* :func:`load` accepts either.
* :func:`write_run_bag` writes a :class:`RunData` as a bag with the topics and message
  types of a real run (rosbags' own serializer, no rclpy): test bags with known
  answers, benchmark bags, fixtures.

Nothing here imports rclpy or a ROS message package.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .. import messages
from .bag import BagError, BagTruncatedWarning, message_definition, read_bag, read_bag_mcap

__all__ = ["RunData", "LoadError", "load", "load_bag", "from_run_result", "write_run_bag",
           "ANALYSIS_TOPICS", "SIM_STATUS"]

NS = 1_000_000_000
SIM_STATUS = "redlink/manipulator_sim"
#: ``custom_data`` key of metadata.yaml where the recorder writes its losses (a JSON object
#: topic -> {received, lost, counted_by, ...}; see redlink_nodes.recorder, "Losses").
RECORDER_LOSSES_KEY = "redlink.recorder.losses"
#: ``custom_data`` key of metadata.yaml with the recorder's ROS namespace (``/arm1``):
#: an arm started under a namespace records its topics as ``/arm1/joint_states``, ...
RECORDER_NAMESPACE_KEY = "redlink.recorder.namespace"

#: Topics :func:`load_bag` reads (``/joint_states`` only as a fallback).
ANALYSIS_TOPICS = ("/controller_state", "/joint_setpoint", "/cp_target", "/ee_pose",
                   "/resolver_state", "/diagnostics")

#: rosbag2 type of every topic :func:`write_run_bag` writes (those of a real run).
RUN_TOPIC_TYPES = {
    "/cp_target": "redlink_msgs/msg/CartesianTarget",
    "/joint_setpoint": "trajectory_msgs/msg/JointTrajectory",
    "/resolver_state": "redlink_msgs/msg/ResolverState",
    "/effort_command": "std_msgs/msg/Float64MultiArray",
    "/controller_state": "redlink_msgs/msg/ControllerState",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/ee_pose": "geometry_msgs/msg/PoseStamped",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


#: ResolverState's series in RunData.resolver: every scalar numeric field of the .msg.
RESOLVER_TYPE = "redlink_msgs/msg/ResolverState"


@lru_cache(maxsize=None)
def _resolver_kinds() -> dict:
    """{field: kind} of RESOLVER_SERIES (parsed on first use: importing this module, e.g.
    from the recorder, parses no .msg)."""
    series = tuple(f for f in messages.numeric_fields(RESOLVER_TYPE) if f != "index")
    return messages.columns(RESOLVER_TYPE, series)


def __getattr__(name: str):
    if name == "RESOLVER_SERIES":
        return tuple(_resolver_kinds())
    if name == "COLUMN_SPEC":
        return column_spec()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _series_dtype(name: str):
    """int for the uint8 codes (status), float64 for every other number."""
    return int if _resolver_kinds()[name] == "uint8" else float


def _resolver_series(name: str):
    """(getter, setter) of a RunData attribute kept in ``RunData.resolver[name]``."""
    def get(self):
        return self.resolver.get(name)

    def set_(self, value):
        if value is None:
            self.resolver.pop(name, None)
        else:
            self.resolver[name] = value
    return get, set_


class LoadError(Exception):
    """Nothing could be analysed; the message names the source and what is wrong."""


@dataclass
class RunData:
    """The time series of one run (SI units; arrays have one row per sample).

    Control-step series (one row per control period, ``t`` in s from the run start):
    ``q, qd`` the measured joint state (rad, rad/s), ``q_des, qd_des, qdd_des`` the
    reference the controller tracked, ``tau`` (N·m) the commanded torque after
    saturation, ``saturated`` (bool) where it was clipped.

    Setpoint stream (``t_sp, q_sp, qd_sp``): the joint setpoints as produced (the
    ``/joint_setpoint`` topic; for the runner the same as ``q_des``/``qd_des``).

    Cartesian (``t_x, x, x_des``, (M, 2) m): actual and desired end-effector positions at
    matched instants.

    Resolver (``t_res`` and one value per resolver step): ``resolver``, every numeric
    field of ``redlink_msgs/ResolverState`` by its name in the .msg (a field added there
    appears here), float64 except the uint8 codes (``status``, int); the attributes
    ``w``, ``w_p`` (m²), ``tau_index`` (the message's ``tau``, the transmission index,
    dimensionless), ``objective_value`` (Φ), ``condition_number``, ``solve_time`` (s),
    ``iterations``, ``status`` (ResolverStatus codes) read and write it. NaN where a
    quantity is not defined for the mechanism.

    ``sim_values`` are the simulator's final ``/diagnostics`` values (strings as sent).
    ``notes`` say what was recovered or assumed; ``problems`` what is wrong with the
    input (they make ``redlink analyze`` exit non-zero); ``missing`` the topics a
    complete analysis would need but the bag lacks.
    """

    source: str
    kind: str                     # "bag" or "runner"
    name: str = ""
    n: int = 0
    cfg: dict | None = None
    mechanism: Any = None
    t: np.ndarray | None = None
    q: np.ndarray | None = None
    qd: np.ndarray | None = None
    q_des: np.ndarray | None = None
    qd_des: np.ndarray | None = None
    qdd_des: np.ndarray | None = None
    tau: np.ndarray | None = None
    saturated: np.ndarray | None = None
    t_sp: np.ndarray | None = None
    q_sp: np.ndarray | None = None
    qd_sp: np.ndarray | None = None
    t_x: np.ndarray | None = None
    x: np.ndarray | None = None
    x_des: np.ndarray | None = None
    t_res: np.ndarray | None = None
    #: ResolverState series by field name (see above).
    resolver: dict = field(default_factory=dict)
    objective_name: str = ""
    sim_status: str = ""
    sim_values: dict = field(default_factory=dict)
    sim_mode: str = ""
    tau_max: np.ndarray | None = None
    truncated: bool = False
    #: What the recorder lost, per topic (metadata.yaml); None: the bag does not say.
    recorder_losses: dict | None = None
    notes: list = field(default_factory=list)
    problems: list = field(default_factory=list)
    missing: list = field(default_factory=list)

    w = property(*_resolver_series("w"))
    w_p = property(*_resolver_series("w_p"))
    tau_index = property(*_resolver_series("tau"))
    objective_value = property(*_resolver_series("objective_value"))
    condition_number = property(*_resolver_series("condition_number"))
    solve_time = property(*_resolver_series("solve_time"))
    iterations = property(*_resolver_series("iterations"))
    status = property(*_resolver_series("status"))

    @property
    def has_control(self) -> bool:
        return self.t is not None and self.t.size > 0

    @property
    def has_cartesian(self) -> bool:
        return self.t_x is not None and self.t_x.size > 0

    @property
    def has_setpoints(self) -> bool:
        return self.t_sp is not None and self.t_sp.size > 1

    @property
    def has_resolver(self) -> bool:
        return self.t_res is not None and self.t_res.size > 0


# ----------------------------------------------------------------------------- helpers

def _cfg_from_yaml(path: Path) -> dict | None:
    from ..config import parse_ros_parameters_yaml, validate

    try:
        values = parse_ros_parameters_yaml(path.read_text(encoding="utf-8"))
        return validate(values, strict=False)
    except Exception:
        return None


def _mechanism_of(cfg: dict | None):
    if cfg is None:
        return None
    from .. import scenario as sc
    try:
        return sc.build_mechanism(cfg)
    except Exception:
        return None


def _forward_xy(mech, q: np.ndarray) -> np.ndarray:
    out = np.full((q.shape[0], 2), np.nan)
    for k, qk in enumerate(q):
        if np.all(np.isfinite(qk)):
            try:
                out[k] = mech.forward_kinematics(qk)[:2]
            except Exception:
                pass
    return out


# ----------------------------------------------------------------------------- bags

def bag_namespace(path: str | os.PathLike[str]) -> str:
    """The ROS namespace of the arm a bag recorded (``/`` for the root), so that a bag of
    ``redlink run --namespace arm1`` (topics ``/arm1/joint_states``, ...) reads like any other.

    From the recorder's word in metadata.yaml (:data:`RECORDER_NAMESPACE_KEY`) when it is
    there; else from the topics (a bag of ``ros2 bag record``, or one cut before its
    metadata was written): the root when it holds a run topic under its own name, else
    the one prefix under which run topics appear. Raises :class:`LoadError` for a bag
    with the topics of several arms and none at the root (analyse one arm per bag)."""
    import yaml
    path = Path(path)
    meta = path / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            said = (info.get("custom_data") or {}).get(RECORDER_NAMESPACE_KEY)
            if said:
                return str(said)
            names = [t["topic_metadata"]["name"] for t in info.get("topics_with_message_count") or []]
        except (OSError, KeyError, TypeError, yaml.YAMLError):
            names = []
    else:
        from .bag import bag_summary
        try:
            names = list(bag_summary(path)["topics"])
        except Exception:   # unreadable: the readers say why
            return "/"
    leaves = {t.rsplit("/", 1)[-1] for t in RUN_TOPIC_TYPES} - {"clock", "diagnostics"}
    prefixes = {n.rsplit("/", 1)[0] or "/" for n in names if n.rsplit("/", 1)[-1] in leaves}
    if "/" in prefixes or not prefixes:
        return "/"
    if len(prefixes) > 1:
        raise LoadError(f"bag {path} holds the topics of several arms ({', '.join(sorted(prefixes))}); "
                        f"expected the topics of one arm (record each arm's namespace into its own bag)")
    return prefixes.pop()


def _bag_topic_names(path: Path, topics) -> dict[str, str]:
    """{name in the bag: run topic} for ``topics`` (root-namespace names) of a namespaced
    bag (see :func:`bag_namespace`); empty for a bag of the root namespace."""
    namespace = bag_namespace(path)
    if namespace == "/":
        return {}
    return {namespace + t: t for t in topics}


def _read(path: Path, topics) -> tuple[dict, list[str], bool]:
    """Messages (keyed by the run topics' root-namespace names, whatever the arm's
    namespace), notes (recovery warnings) and whether the bag was truncated."""
    names = _bag_topic_names(path, topics)
    if names:
        inverse = {t: n for n, t in names.items()}
        data, notes, truncated = _read_as_recorded(path, [inverse[t] for t in topics])
        return {names.get(k, k): v for k, v in data.items()}, notes, truncated
    return _read_as_recorded(path, topics)


def _read_as_recorded(path: Path, topics) -> tuple[dict, list[str], bool]:
    notes: list[str] = []
    truncated = False
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", BagTruncatedWarning)
        try:
            if path.is_file():
                data = read_bag_mcap(path, topics, recover=True)
            else:
                data = read_bag(path, topics, recover=True)
        except BagError as exc:
            raise LoadError(str(exc)) from None
        except Exception as exc:  # corrupted data inside an otherwise complete file
            try:
                data = read_bag_mcap(path, topics, recover=True)
                notes.append(f"the rosbags reader failed ({type(exc).__name__}: {exc}); "
                             f"read with the mcap reader instead")
            except Exception as exc2:
                raise LoadError(f"bag {path}: corrupted, cannot be read "
                                f"({type(exc).__name__}: {exc}; mcap reader: "
                                f"{type(exc2).__name__}: {exc2})") from None
    for w in caught:
        if issubclass(w.category, BagTruncatedWarning):
            truncated = True
            notes.append(str(w.message))
    return data, notes, truncated



def _finish_setpoints(run: "RunData") -> None:
    """Shared by both loading paths once q_sp/qd_sp are read: joint count, velocity fallback."""
    if not run.n:
        run.n = run.q_sp.shape[1]
    if np.isnan(run.qd_sp).all():   # no velocities published: differences of positions
        run.qd_sp = np.gradient(run.q_sp, run.t_sp, axis=0) if run.t_sp.size > 1 else run.qd_sp
        run.notes.append("/joint_setpoint carries no velocities: setpoint velocity from "
                         "differences of the positions")


def _setpoints_from_reference(run: "RunData") -> None:
    """No /joint_setpoint in the bag: use the controller's reference for the discontinuities."""
    run.missing.append("/joint_setpoint")
    if run.q_des is not None:
        run.t_sp, run.q_sp, run.qd_sp = run.t, run.q_des, run.qd_des
        run.notes.append("no /joint_setpoint: velocity discontinuities from the controller's reference")


def load_bag(path: str | os.PathLike[str], *, fast: bool = True) -> RunData:
    """Read a recorded run (see the module docstring for what each topic gives).

    ``fast`` (default): decode the topics column-wise from the raw CDR bytes
    (:mod:`redlink.analysis.fastcdr`), which gives the same :class:`RunData` as the
    message path, bit for bit, in a fraction of the time; bags it cannot vouch for
    (truncated, a bare ``.mcap`` file, unknown message types, anything unusual) are
    read message by message as with ``fast=False``.

    Raises
    ------
    LoadError
        The bag does not exist, is not a bag, is unreadable, or holds none of the
        topics of a redlink run. A truncated bag is *not* an error: its data up to the
        cut are returned with ``truncated`` set and a note saying what was skipped.
    """
    path = Path(path)
    if not path.exists():
        raise LoadError(f"bag {path}: no such file or directory")
    if fast:
        run = _load_bag_columns(path)
        if run is not None:
            return run
    return _load_bag_messages(path)


def _new_run(path: Path, notes: list[str], truncated: bool) -> tuple[RunData, bool]:
    """RunData with what the bag's ``scenario.yaml`` tells; and whether the run is joint-space."""
    run = RunData(source=str(path), kind="bag", name=path.name, truncated=truncated, notes=list(notes))
    if truncated:
        run.problems.append(f"bag {path} is truncated (the recording did not close cleanly); "
                            f"analysed up to the cut")
    scen = (path if path.is_dir() else path.parent) / "scenario.yaml"
    run.cfg = _cfg_from_yaml(scen) if scen.is_file() else None
    if run.cfg is None:
        run.notes.append(f"no readable {scen.name} beside the bag: mechanism, torque limits and "
                         f"simulator mode unknown (no stick figures, no time at the torque limit "
                         f"from limits)")
    else:
        run.name = run.cfg.get("scenario.name") or run.name
        run.mechanism = _mechanism_of(run.cfg)
        run.sim_mode = run.cfg.get("sim.mode", "")
        if run.mechanism is not None:
            tm = np.asarray(getattr(run.mechanism, "tau_max", []), dtype=float)
            run.tau_max = tm if tm.size else None
    run.recorder_losses = recorder_losses(path)
    lost = {t: e for t, e in (run.recorder_losses or {}).items() if e.get("lost")}
    if lost:
        run.notes.append("the recorder lost " + ", ".join(
            f"{e['lost']} of {e['lost'] + e.get('received', 0)} messages on {t} ({e.get('counted_by', '?')})"
            for t, e in sorted(lost.items())) + "; the metrics use what it kept")
    joint_space = bool(run.cfg and run.cfg.get("trajectory.kind") == "demand_filter")
    return run, joint_space


def recorder_losses(path: str | os.PathLike[str]) -> dict | None:
    """What the recorder of the bag at ``path`` lost, per topic (:data:`RECORDER_LOSSES_KEY`
    in its metadata.yaml), or None when the bag does not say (no metadata, an older bag)."""
    import json

    import yaml
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        return None
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        text = (info.get("custom_data") or {}).get(RECORDER_LOSSES_KEY)
        return None if text is None else dict(json.loads(text))
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return None


def _sim_final(run: RunData, diagnostics: list) -> None:
    """The simulator's final word: the last status of SIM_STATUS on /diagnostics."""
    final = None
    for _, m in diagnostics:
        for st in m.status:
            if st.name == SIM_STATUS:
                final = st
    if final is not None:
        run.sim_status = str(final.message)
        run.sim_values = {str(kv.key): str(kv.value) for kv in final.values}
        if not run.sim_mode and ("commands_in_time" in run.sim_values or "missed_periods" in run.sim_values):
            run.sim_mode = "realtime"
    else:
        run.notes.append("no final simulator status on /diagnostics")


def _missing_problem(run: RunData, path: Path) -> None:
    if run.missing:
        run.problems.append(f"bag {path} lacks {', '.join(run.missing)}: the metrics that need "
                            f"{'it' if len(run.missing) == 1 else 'them'} are skipped")


def _load_bag_messages(path: Path) -> RunData:
    """:func:`load_bag` through decoded messages (rosbags' AnyReader, or mcap when
    recovering): the messages become the columns the column path decodes from the bytes
    (:func:`.fastcdr.columns_from_messages`), and one computation makes the run."""
    from .fastcdr import Topic, columns_from_messages

    data, notes, truncated = _read(path, ANALYSIS_TOPICS)
    topics = {}
    for topic, (msgtype, wanted) in column_spec().items():
        msgs = data.get(topic, [])
        log_times = np.array([t for t, _ in msgs], dtype=np.int64)
        if wanted is None:
            topics[topic] = Topic(msgtype, log_times, messages=list(msgs))
        else:
            topics[topic] = Topic(msgtype, log_times, columns=columns_from_messages([m for _, m in msgs], wanted))
    return _run_from_topics(path, topics, notes, truncated, present=sorted(t for t, v in data.items() if v))


# ----------------------------------------------------------------------------- bags, column-wise

_F8S = "float64[]"
_STAMP = {"header.stamp.sec": "int32", "header.stamp.nanosec": "uint32"}

#: What the column path decodes of each topic: (message type, {field: kind}); None: the
#: messages themselves (rosbags objects, few of them). ``COLUMN_SPEC`` (:func:`column_spec`)
#: adds /resolver_state, whose fields come from the .msg.
_STATIC_SPEC = {
    "/controller_state": ("redlink_msgs/msg/ControllerState", {
        **_STAMP, "reference": _F8S, "reference_velocity": _F8S, "reference_acceleration": _F8S,
        "feedback": _F8S, "feedback_velocity": _F8S, "output": _F8S, "saturated": "bool[]"}),
    "/joint_setpoint": ("trajectory_msgs/msg/JointTrajectory", {
        **_STAMP, "points": "[]", "points.0.positions": _F8S, "points.0.velocities": _F8S}),
    "/cp_target": ("redlink_msgs/msg/CartesianTarget", {**_STAMP, "x": "float64", "y": "float64"}),
    "/ee_pose": ("geometry_msgs/msg/PoseStamped", {
        **_STAMP, "pose.position.x": "float64", "pose.position.y": "float64"}),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", None),
}


@lru_cache(maxsize=None)
def column_spec() -> dict:
    """:data:`_STATIC_SPEC` and /resolver_state: its header stamp, objective and every
    numeric field of the .msg, optional ("?"): a bag recorded before a field was added to
    the .msg lacks it (NaN in RunData)."""
    return {**_STATIC_SPEC, "/resolver_state": (RESOLVER_TYPE, {
        **_STAMP, "objective": "string", **{f: k + "?" for f, k in _resolver_kinds().items()}})}


def _stamps(topic) -> np.ndarray:
    c = topic.columns
    return (c["header.stamp.sec"].values.astype(np.int64) * NS
            + c["header.stamp.nanosec"].values.astype(np.int64))


def _last_per_stamp(stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted distinct stamps and, for each, the index of the last message received with
    it (of several messages with one stamp the last received counts)."""
    order = np.argsort(stamps, kind="stable")
    s = stamps[order]
    last = np.ones(s.size, dtype=bool)
    last[:-1] = s[1:] != s[:-1]
    return s[last], order[last]


def _row_of(col, n_messages: int) -> np.ndarray:
    """For each message, its row in ``col`` (-1: the message does not have the field)."""
    if col.rows is None:
        return np.arange(n_messages)
    out = np.full(n_messages, -1, dtype=np.int64)
    out[col.rows] = np.arange(col.rows.size)
    return out


def _fixed_rows(col, rows: np.ndarray, n: int) -> np.ndarray:
    """The sequences of messages ``rows`` as an (len(rows), n) array: NaN rows where the
    length is not n."""
    out = np.full((rows.size, n), np.nan)
    ok = col.counts[rows] == n
    if ok.any():
        out[ok] = col.values[rows[ok], :n]
    return out


def _pairs(stamps: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """{stamp: (x, y)} as sorted stamps and their (x, y), the last received winning."""
    st, idx = _last_per_stamp(stamps)
    return st, xy[idx]


def _pairs_of_dict(d: dict) -> tuple[np.ndarray, np.ndarray]:
    keys = sorted(d)
    return (np.array(keys, dtype=np.int64),
            np.array([d[k] for k in keys], dtype=float).reshape(len(keys), 2))


#: /joint_states, read only for a bag without /controller_state (its fallback).
_JOINT_STATES_SPEC = {**_STAMP, "position": _F8S, "velocity": _F8S, "effort": _F8S}


def _load_bag_columns(path: Path) -> RunData | None:
    """:func:`load_bag` from the topics decoded column-wise from the raw bytes
    (:func:`.fastcdr.read_columns`); None when the bag cannot be read that way (the message
    path then reads it)."""
    from .fastcdr import read_columns

    spec = column_spec()
    names = _bag_topic_names(path, spec)
    inverse = {t: n for n, t in names.items()}
    topics = read_columns(path, {inverse.get(t, t): s for t, s in spec.items()})
    if topics is None:
        return None
    topics = {names.get(k, k): v for k, v in topics.items()}
    return _run_from_topics(path, topics, [], False, present=sorted(t for t, v in topics.items() if v.size))


def _run_from_topics(path: Path, topics: dict, notes: list[str], truncated: bool, present: list[str]) -> RunData:
    """The run from its topics as columns (:class:`.fastcdr.Topic`, whichever reader made
    them): the one computation of :func:`load_bag`."""
    from .fastcdr import columns_from_messages

    def get(name):
        t = topics.get(name)
        return t if t is not None and t.size else None

    run, joint_space = _new_run(path, notes, truncated)
    # --- controller state (the control-step series)
    ctl = get("/controller_state")
    if ctl is not None:
        c = ctl.columns
        stamps, idx = _last_per_stamp(_stamps(ctl))
        first = idx[0]
        n = int(c["reference"].counts[first]) or int(c["feedback"].counts[first])
        run.n = n
        run.t = stamps / NS
        run.q_des = _fixed_rows(c["reference"], idx, n)
        run.qd_des = _fixed_rows(c["reference_velocity"], idx, n)
        run.qdd_des = _fixed_rows(c["reference_acceleration"], idx, n)
        run.q = _fixed_rows(c["feedback"], idx, n)
        run.qd = _fixed_rows(c["feedback_velocity"], idx, n)
        run.tau = _fixed_rows(c["output"], idx, n)
        sat = c["saturated"]
        if bool((sat.counts[idx] == n).all()):
            run.saturated = np.ascontiguousarray(sat.values[idx, :n])
    else:
        run.missing.append("/controller_state")
        js = [m for _, m in read_bag_quiet(path, "/joint_states")]
        if js:
            from .fastcdr import Topic
            c = columns_from_messages(js, _JOINT_STATES_SPEC)
            stamps, idx = _last_per_stamp(_stamps(Topic("sensor_msgs/msg/JointState", np.zeros(len(js)), columns=c)))
            n = int(c["position"].counts[idx[0]])
            run.n = n
            run.t = stamps / NS
            run.q = _fixed_rows(c["position"], idx, n)
            run.qd = _fixed_rows(c["velocity"], idx, n)
            if bool((c["effort"].counts[idx] == n).all()):
                run.tau = _fixed_rows(c["effort"], idx, n)
            run.notes.append("no /controller_state: joint state and applied torque from /joint_states; "
                             "no joint tracking error")

    # --- setpoint stream
    sp = get("/joint_setpoint")
    if sp is not None:
        c = sp.columns
        pos, vel = c["points.0.positions"], c["points.0.velocities"]
        prow, vrow = _row_of(pos, sp.size), _row_of(vel, sp.size)
        nq = np.where(prow >= 0, pos.counts[np.maximum(prow, 0)] if pos.counts.size else 0, 0)
        valid = np.flatnonzero((c["points"].counts == 1) & (nq > 0))
    else:
        valid = np.zeros(0, dtype=np.int64)
    if valid.size:
        st, keep = _last_per_stamp(_stamps(sp)[valid])
        msg = valid[keep]
        widths = nq[msg]
        w = int(widths[0])
        if widths.min() != widths.max():
            # Setpoints of several lengths (not of one arm): those as long as the first.
            same = widths == w
            run.notes.append(f"/joint_setpoint holds setpoints of {len(set(widths.tolist()))} lengths: the "
                             f"{int(same.sum())} of {w} joints (the first one's) are used")
            st, msg = st[same], msg[same]
        run.t_sp = st / NS
        run.q_sp = np.ascontiguousarray(pos.values[prow[msg], :w])
        run.qd_sp = np.full((msg.size, w), np.nan)
        has_v = vrow[msg] >= 0
        ok = np.zeros(msg.size, dtype=bool)
        ok[has_v] = vel.counts[vrow[msg][has_v]] == w
        if ok.any():
            run.qd_sp[ok] = vel.values[vrow[msg][ok], :w]
        _finish_setpoints(run)
    else:
        _setpoints_from_reference(run)

    # --- Cartesian: target and actual end effector at equal stamps
    ee, cp = get("/ee_pose"), get("/cp_target")
    poses = targets = None
    if ee is not None:
        poses = _pairs(_stamps(ee), np.column_stack([ee.columns["pose.position.x"].values,
                                                     ee.columns["pose.position.y"].values]))
    if cp is not None:
        targets = _pairs(_stamps(cp), np.column_stack([cp.columns["x"].values, cp.columns["y"].values]))
    if poses is None:
        run.missing.append("/ee_pose")
    if targets is None and not joint_space:
        run.missing.append("/cp_target")
    if poses is None and run.mechanism is not None and run.q is not None:
        poses = _pairs_of_dict({int(round(t * NS)): tuple(xy)
                                for t, xy in zip(run.t, _forward_xy(run.mechanism, run.q))})
        run.notes.append("no /ee_pose: actual end effector from the forward kinematics of the joint state")
    if targets is None and run.mechanism is not None and run.q_sp is not None:
        targets = _pairs_of_dict({int(round(t * NS)): tuple(xy)
                                  for t, xy in zip(run.t_sp, _forward_xy(run.mechanism, run.q_sp))})
        if joint_space:
            run.notes.append("joint-space run: desired end effector from the forward kinematics of the "
                             "joint setpoints")
        else:
            run.notes.append("no /cp_target: desired end effector from the forward kinematics of the "
                             "joint setpoints")
    if poses is not None and targets is not None and poses[0].size and targets[0].size:
        common, ip, it = np.intersect1d(poses[0], targets[0], assume_unique=True, return_indices=True)
        if common.size:
            run.t_x = common.astype(float) / NS
            run.x = np.ascontiguousarray(poses[1][ip])
            run.x_des = np.ascontiguousarray(targets[1][it])
        else:
            run.problems.append("/ee_pose and /cp_target share no header stamp: no Cartesian tracking error")

    # --- resolver
    res = get("/resolver_state")
    if res is not None:
        c = res.columns
        st, idx = _last_per_stamp(_stamps(res))
        run.t_res = st / NS
        run.resolver = {f: c[f].values[idx].astype(_series_dtype(f)) if f in c
                        else np.full(idx.size, np.nan, dtype=_series_dtype(f)) for f in _resolver_kinds()}
        run.objective_name = c["objective"].text(int(idx[-1]))
    elif not joint_space:
        run.missing.append("/resolver_state")

    diag = topics.get("/diagnostics")
    _sim_final(run, diag.messages if diag is not None and diag.messages is not None else [])

    if run.t is None and run.t_sp is None and run.t_x is None and run.t_res is None:
        raise LoadError(f"bag {path}: none of the topics of a redlink run "
                        f"({', '.join(ANALYSIS_TOPICS)}, /joint_states) has messages"
                        + (f"; it holds {', '.join(present)}" if present else "; it holds no messages"))
    _missing_problem(run, path)
    return run

def read_bag_quiet(path: Path, topic: str) -> list:
    """One topic of a bag (by its root-namespace name), [] when absent or unreadable
    (warnings already reported)."""
    try:
        topic = next(iter(_bag_topic_names(path, [topic])), topic)
    except LoadError:
        return []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagTruncatedWarning)
        try:
            if path.is_file():
                return read_bag_mcap(path, [topic], recover=True).get(topic, [])
            return read_bag(path, [topic], recover=True).get(topic, [])
        except Exception:
            return []


# ----------------------------------------------------------------------------- runner

def from_run_result(result, source: str | None = None) -> RunData:
    """A :class:`redlink.runner.RunResult` as :class:`RunData` (the same fields a bag gives)."""
    cfg = dict(result.cfg)
    mech = result.mechanism
    name = cfg.get("scenario.name", "")
    run = RunData(source=source or f"runner:{name}", kind="runner", name=name, n=int(mech.n), cfg=cfg,
                  mechanism=mech)
    # times on the nanosecond grid, as a bag's stamps (k·dt in float64 is not)
    run.t = np.round(np.asarray(result.t, dtype=float) * NS) / NS
    run.q, run.qd = np.asarray(result.q), np.asarray(result.qd)
    run.q_des, run.qd_des, run.qdd_des = (np.asarray(result.q_des), np.asarray(result.qd_des),
                                          np.asarray(result.qdd_des))
    run.tau = np.asarray(result.tau)
    tm = np.asarray(getattr(mech, "tau_max", []), dtype=float)
    run.tau_max = tm if tm.size else None
    if run.tau_max is not None and run.tau_max.size == run.n:
        run.saturated = np.abs(run.tau) >= run.tau_max * (1.0 - 1e-12)
    run.t_sp, run.q_sp, run.qd_sp = run.t, run.q_des, run.qd_des
    run.t_x, run.x, run.x_des = run.t, np.asarray(result.x), np.asarray(result.x_des)
    joint_space = cfg.get("trajectory.kind") == "demand_filter"
    if not joint_space:
        run.t_res = run.t
        run.w, run.w_p, run.tau_index = (np.asarray(result.w), np.asarray(result.w_p),
                                         np.asarray(result.tau_index))
        run.objective_value = np.asarray(result.objective_value)
        run.objective_name = cfg.get("resolver.objective", "")
        run.condition_number = np.asarray(result.condition_number)
        run.solve_time = np.asarray(result.solve_time)
        run.iterations = np.asarray(result.iterations, dtype=float)
        run.status = np.asarray(result.status, dtype=int)
    run.sim_mode = "runner"
    run.sim_status = "finished" if result.ok else f"diverged: {result.reason}"
    if not result.ok:
        run.problems.append(f"the run stopped early: {result.reason}")
    return run


def load(source) -> RunData:
    """A bag path or a RunResult (or a RunData, returned as is) → :class:`RunData`."""
    if isinstance(source, RunData):
        return source
    if hasattr(source, "cfg") and hasattr(source, "q_des"):
        return from_run_result(source)
    return load_bag(source)


# ----------------------------------------------------------------------------- writer

def write_run_bag(data: RunData, path: str | os.PathLike[str], *,
                  topics: Iterable[str] | None = None, cfg: dict | None = None,
                  sim_values: dict | None = None, sim_message: str = "finished",
                  joint_space: bool | None = None) -> Path:
    """Write ``data`` as a rosbag2 + MCAP bag with the topics and types of a real run.

    Messages are built and serialized by rosbags (``installed_typestore``), never by
    rclpy; definitions come from the installed ``.msg`` files (as the recorder does). The
    log time of every message is its header stamp. ``topics`` limits what is written
    (default: every topic the data allow); ``cfg`` (default ``data.cfg``) is written
    beside the bag as ``scenario.yaml``; ``sim_values`` go into the simulator's final
    ``/diagnostics`` status (e.g. ``{"commands_in_time": 990, "missed_periods": 10}``).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    from .bag import installed_typestore

    path = Path(path)
    store = installed_typestore()
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    Duration = T["builtin_interfaces/msg/Duration"]
    Header = T["std_msgs/msg/Header"]
    cfg = data.cfg if cfg is None else cfg
    if joint_space is None:
        joint_space = bool(cfg and cfg.get("trajectory.kind") == "demand_filter") or not data.has_resolver
    wanted = set(RUN_TOPIC_TYPES if topics is None else topics)
    n = data.n
    names = [f"joint_{i}" for i in range(n)]

    def header(stamp_ns: int, frame: str = "base"):
        return Header(stamp=Time(sec=int(stamp_ns // NS), nanosec=int(stamp_ns % NS)), frame_id=frame)

    def ns(t: float) -> int:
        return int(round(float(t) * NS))

    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {}

    def conn(topic):
        if topic not in conns:
            msgtype = RUN_TOPIC_TYPES[topic]
            d = message_definition(msgtype, fallback_typestore=store)
            conns[topic] = writer.add_connection(topic, msgtype, msgdef=d.text, rihs01=d.rihs01)
        return conns[topic]

    out: list[tuple[int, str, Any]] = []
    empty = np.zeros(0)
    if data.has_control:
        zeros = np.zeros(n)
        for k, t in enumerate(data.t):
            s = ns(t)
            q = data.q[k] if data.q is not None else zeros
            qd = data.qd[k] if data.qd is not None else zeros
            q_des = data.q_des[k] if data.q_des is not None else q
            qd_des = data.qd_des[k] if data.qd_des is not None else zeros
            qdd_des = data.qdd_des[k] if data.qdd_des is not None else zeros
            tau = data.tau[k] if data.tau is not None else zeros
            sat = data.saturated[k] if data.saturated is not None else np.zeros(n, dtype=bool)
            if "/joint_states" in wanted:
                out.append((s, "/joint_states", T["sensor_msgs/msg/JointState"](
                    header=header(s, ""), name=names, position=np.asarray(q, float),
                    velocity=np.asarray(qd, float), effort=np.asarray(tau, float))))
            if "/clock" in wanted:
                out.append((s, "/clock", T["rosgraph_msgs/msg/Clock"](clock=Time(sec=s // NS, nanosec=s % NS))))
            if "/controller_state" in wanted:
                out.append((s + 3, "/controller_state", T["redlink_msgs/msg/ControllerState"](
                    header=header(s, ""), joint_names=names, reference=np.asarray(q_des, float),
                    reference_velocity=np.asarray(qd_des, float), reference_acceleration=np.asarray(qdd_des, float),
                    feedback=np.asarray(q, float), feedback_velocity=np.asarray(qd, float),
                    error=np.asarray(q_des - q, float), error_velocity=np.asarray(qd_des - qd, float),
                    output=np.asarray(tau, float), saturated=np.asarray(sat, dtype=bool), index=k)))
            if "/effort_command" in wanted:
                layout = T["std_msgs/msg/MultiArrayLayout"](
                    dim=[T["std_msgs/msg/MultiArrayDimension"](label="joint", size=n, stride=n)], data_offset=0)
                out.append((s + 3, "/effort_command", T["std_msgs/msg/Float64MultiArray"](
                    layout=layout, data=np.asarray(tau, float))))
    if data.has_setpoints and "/joint_setpoint" in wanted:
        for k, t in enumerate(data.t_sp):
            s = ns(t)
            qd = data.qd_sp[k] if data.qd_sp is not None else empty
            point = T["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=np.asarray(data.q_sp[k], float), velocities=np.asarray(qd, float),
                accelerations=(np.asarray(data.qdd_des[k], float) if data.qdd_des is not None
                               and data.t is data.t_sp else empty),
                effort=empty, time_from_start=Duration(sec=0, nanosec=0))
            out.append((s + 2, "/joint_setpoint", T["trajectory_msgs/msg/JointTrajectory"](
                header=header(s, f"step:{k}"), joint_names=names, points=[point])))
    if data.has_cartesian:
        for k, t in enumerate(data.t_x):
            s = ns(t)
            if "/ee_pose" in wanted and np.all(np.isfinite(data.x[k])):
                P = T["geometry_msgs/msg/Point"](x=float(data.x[k, 0]), y=float(data.x[k, 1]), z=0.0)
                Q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
                out.append((s, "/ee_pose", T["geometry_msgs/msg/PoseStamped"](
                    header=header(s), pose=T["geometry_msgs/msg/Pose"](position=P, orientation=Q))))
            if "/cp_target" in wanted and not joint_space:
                out.append((s + 1, "/cp_target", T["redlink_msgs/msg/CartesianTarget"](
                    header=header(s), x=float(data.x_des[k, 0]), y=float(data.x_des[k, 1]), phi=0.0,
                    x_dot=0.0, y_dot=0.0, phi_dot=0.0, x_ddot=0.0, y_ddot=0.0, phi_ddot=0.0,
                    phi_specified=False, index=k, final=k == len(data.t_x) - 1)))
    if data.has_resolver and "/resolver_state" in wanted:
        S = T[RESOLVER_TYPE]

        def value(f, k):
            """Series ``f`` at step k; a series the data lack: NaN (0 for counts, codes and solve_time)."""
            a, floating = data.resolver.get(f), _resolver_kinds()[f].startswith("float")
            if a is None:
                return float("nan") if floating and f != "solve_time" else 0
            return float(a[k]) if floating else int(a[k])

        for k, t in enumerate(data.t_res):
            s = ns(t)
            out.append((s + 2, "/resolver_state", S(
                header=header(s), objective=data.objective_name or "", redundant_parameters=empty,
                status_text="", index=k, **{f: value(f, k) for f in _resolver_kinds()})))
    if "/diagnostics" in wanted:
        end = ns(data.t[-1]) if data.has_control else 0
        values = dict(data.sim_values)
        values.update(sim_values or {})
        St = T["diagnostic_msgs/msg/DiagnosticStatus"]
        KV = T["diagnostic_msgs/msg/KeyValue"]
        status = St(level=0, name=SIM_STATUS, message=sim_message, hardware_id="redlink",
                    values=[KV(key=str(k), value=str(v)) for k, v in values.items()])
        out.append((end + 5, "/diagnostics", T["diagnostic_msgs/msg/DiagnosticArray"](
            header=header(end, ""), status=[status])))
    out.sort(key=lambda item: item[0])
    try:
        for log_ns, topic, msg in out:
            writer.write(conn(topic), log_ns, store.serialize_cdr(msg, RUN_TOPIC_TYPES[topic]))
    finally:
        writer.close()
    if cfg:
        from ..config import to_ros_parameters_yaml
        (path / "scenario.yaml").write_text(to_ros_parameters_yaml(cfg))
    return path
