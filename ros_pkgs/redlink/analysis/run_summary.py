"""Headline numbers of a recorded run, read back from its bag (no ROS needed).

``redlink run`` prints them when a run ends. They are decoded column-wise from the raw
CDR bytes (:mod:`.fastcdr`, as :func:`.loaders.load_bag` does): 0.24 s for the bag of a
20 s 4R run (30 MB), where decoding every message with rosbags took 2.3 s. Bags the
column path cannot vouch for (truncated, unusual) are read message by message and turned
into the same columns, so one computation makes the summary (tested on both paths).
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from .bag import bag_summary, read_bag
from .loaders import _F8S, _STAMP, _STATIC_SPEC as COLUMN_SPEC, LoadError, _bag_topic_names, _pairs, _stamps

#: What the summary reads column-wise (:func:`.fastcdr.read_columns`).
SUMMARY_SPEC = {
    "/cp_target": COLUMN_SPEC["/cp_target"],
    "/ee_pose": COLUMN_SPEC["/ee_pose"],
    "/controller_state": ("redlink_msgs/msg/ControllerState", {**_STAMP, "error": _F8S, "output": _F8S}),
    "/diagnostics": COLUMN_SPEC["/diagnostics"],
}


def bag_run_summary(path: str | pathlib.Path, *, fast: bool = True) -> dict:
    """Counts per topic, Cartesian tracking error (``/ee_pose`` against ``/cp_target`` at
    equal stamps, the last message of each stamp), joint tracking error and peak torques
    (``/controller_state``), the simulator's final status (``/diagnostics``).

    ``fast`` (default) decodes the topics column-wise where the bag allows it; False
    decodes every message with rosbags (the reference the tests compare it with). A bag of
    an arm under a namespace (``/arm1/cp_target``, ...) reads alike (:func:`.loaders.bag_namespace`).
    """
    try:
        names = _bag_topic_names(pathlib.Path(path), SUMMARY_SPEC)   # {name in the bag: run topic}
    except LoadError:
        names = {}
    if fast:
        from .fastcdr import read_columns

        inverse = {t: n for n, t in names.items()}
        topics = read_columns(path, {inverse.get(t, t): spec for t, spec in SUMMARY_SPEC.items()})
        if topics is not None:
            return _from_columns(path, {names.get(k, k): v for k, v in topics.items()})
    return _from_messages(path, names)


def _tracking(out: dict, stamps_t, xy_t, stamps_p, xy_p) -> None:
    """RMS and largest distance between target and pose at the stamps both have."""
    common, it, ip = np.intersect1d(stamps_t, stamps_p, assume_unique=True, return_indices=True)
    if common.size:
        # math.hypot, as for every pair of the message path (numpy's may differ in the last bit).
        err = np.array([math.hypot(a - c, b - d) for (a, b), (c, d) in zip(xy_p[ip].tolist(), xy_t[it].tolist())])
        out["tracking_error_rms_m"] = float(np.sqrt(np.mean(err ** 2)))
        out["tracking_error_max_m"] = float(err.max())


def _controller(out: dict, err: np.ndarray, tau: np.ndarray, tau_rows: np.ndarray) -> None:
    """Largest joint error, torque peaks per joint and non-finite values of /controller_state:
    ``err``, ``tau`` every value of every message (flat), ``tau_rows`` the outputs of the
    messages as long as the first one (a message of another length has no joint columns)."""
    if err.size:
        out["joint_error_max_rad"] = float(np.abs(err).max())
    if tau_rows.size:
        out["torque_peak_Nm"] = [float(v) for v in np.abs(tau_rows).max(axis=0)]
    out["non_finite_values"] = int((~np.isfinite(err)).sum() + (~np.isfinite(tau)).sum())


def _final_status(out: dict, diagnostics) -> None:
    final = None
    for _, m in diagnostics:
        for st in m.status:
            if st.name == "redlink/manipulator_sim":
                final = st
    if final is not None:
        out["sim_status"] = final.message
        out["sim_values"] = {kv.key: kv.value for kv in final.values}


def _from_messages(path, names: dict | None = None) -> dict:
    """The summary from decoded messages (a bag the column path cannot read: truncated,
    unusual): they become the same columns (:func:`.fastcdr.columns_from_messages`) and
    the one computation (:func:`_from_columns`) makes the summary."""
    from .fastcdr import Topic, columns_from_messages
    data = read_bag(path, recover=True)
    counts = {t: len(v) for t, v in data.items()}
    data = {(names or {}).get(k, k): v for k, v in data.items()}
    topics = {}
    for topic, (msgtype, wanted) in SUMMARY_SPEC.items():
        msgs = data.get(topic, [])
        log_times = np.array([t for t, _ in msgs], dtype=np.int64)
        topics[topic] = (Topic(msgtype, log_times, messages=list(msgs)) if wanted is None else
                         Topic(msgtype, log_times, columns=columns_from_messages([m for _, m in msgs], wanted)))
    return _from_columns(path, topics, counts)


def _from_columns(path, topics, counts: dict | None = None) -> dict:
    """The summary from the topics as columns (either reader's); ``counts`` per topic
    (default: the bag's metadata)."""
    if counts is None:
        counts = {t: v["count"] for t, v in bag_summary(path)["topics"].items()}
    out: dict = {"bag": str(path), "counts": counts}
    target, pose = topics.get("/cp_target"), topics.get("/ee_pose")
    if target is not None and target.size and pose is not None and pose.size:
        c, d = target.columns, pose.columns
        st, xy_t = _pairs(_stamps(target), np.column_stack((c["x"].values, c["y"].values)))
        sp, xy_p = _pairs(_stamps(pose), np.column_stack((d["pose.position.x"].values, d["pose.position.y"].values)))
        _tracking(out, st, xy_t, sp, xy_p)
    ctl = topics.get("/controller_state")
    if ctl is not None and ctl.size:
        err, tau = ctl.columns["error"], ctl.columns["output"]

        def flat(col):   # every value, message after message (the padding left out)
            return col.values[np.arange(col.values.shape[1]) < col.counts[:, None]]
        n = int(tau.counts[0])
        _controller(out, flat(err), flat(tau), tau.values[tau.counts == n, :n])
    diagnostics = topics.get("/diagnostics")
    _final_status(out, diagnostics.messages if diagnostics is not None else [])
    return out
