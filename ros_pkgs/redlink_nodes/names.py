"""Names of an arm's topics under a namespace (issue 13), for the launcher and the launch file.

Every node writes its topic and service names *relative* (``joint_states``,
``~/fail_joint``), so ``-r __ns:=/arm1`` moves all of them (``/arm1/joint_states``,
``/arm1/manipulator_sim/fail_joint``) and any ``-r joint_states:=...`` remap moves one.
Two names stay absolute by ROS convention: ``/clock`` (rclpy's time source subscribes to
``/clock`` in every node with ``use_sim_time``, and ROS tools expect it there) and
``/diagnostics`` (diagnostic_updater and aggregators use it). One arm alone keeps them
global, as ROS users expect. Several arms in one domain each have their own simulator,
so their own time: an arm started under a namespace (``redlink run --namespace arm1``,
the launch file's ``namespace:=arm1``) remaps both into its namespace for every one of
its nodes (:data:`ARM_REMAPS`: ``/clock:=clock``, whose relative replacement rcl expands
in the node's namespace, i.e. ``/arm1/clock``). The arm is then self-contained: its
bag holds its own clock and statuses, and the status names stay those of a single arm.
"""

from __future__ import annotations

import re

from redlink.validation import ParameterError

#: (match, replacement) remaps that take the two global topics into an arm's namespace.
ARM_REMAPS = (("/clock", "clock"), ("/diagnostics", "diagnostics"))

_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def normalize_namespace(namespace: str | None) -> str:
    """``arm1``, ``/arm1``, ``/cell/arm1/`` -> ``/arm1``, ``/cell/arm1``; empty or None -> ``/``.

    Raises :class:`~redlink.validation.ParameterError` (``--namespace``) for a name ROS
    would refuse (rcl's rules: tokens of letters, digits and ``_``, not starting with a
    digit, no ``__``)."""
    text = (namespace or "").strip()
    if text in ("", "/"):
        return "/"
    tokens = text.strip("/").split("/")
    if any(not _TOKEN.match(t) or "__" in t for t in tokens) or "//" in text:
        raise ParameterError("--namespace", namespace, "a ROS namespace: names of letters, digits and _ (not "
                             "starting with a digit, no __) separated by /, e.g. arm1 or /cell2/arm1")
    return "/" + "/".join(tokens)


def arm_arguments(namespace: str) -> list[str]:
    """The ``--ros-args`` remaps that put every node of a process into ``namespace`` (none for ``/``)."""
    if namespace == "/":
        return []
    args = ["-r", f"__ns:={namespace}"]
    for match, replacement in ARM_REMAPS:
        args += ["-r", f"{match}:={replacement}"]
    return args


def written(topic: str) -> str:
    """The name a node writes for a run topic given by its root-namespace name:
    ``/joint_states`` -> ``joint_states``; the global ``/clock`` and ``/diagnostics`` stay."""
    return topic if topic in {m for m, _ in ARM_REMAPS} else topic.lstrip("/")


def in_namespace(topic: str, namespace: str) -> str:
    """Where ``topic`` (its root-namespace name) lives for an arm under ``namespace`` started by
    the launcher: ``/joint_states``, ``/arm1`` -> ``/arm1/joint_states`` (``/clock`` too)."""
    return topic if namespace == "/" else namespace + topic
