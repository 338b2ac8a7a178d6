"""The goals of a standing stack's bag (``redlink up --record``), one by one.

The path server says every goal's life on ``/path_events`` (std_msgs/String, one JSON
object per event: ``accepted`` with the goal's id, request and time, then one of
``succeeded``, ``aborted`` or ``canceled`` with its result; ``rejected`` for a goal that
never ran; docs/interfaces.md, "Goals"). :func:`goal_windows` turns those into one
:class:`GoalWindow` per accepted goal, numbered from 1 in order of acceptance, and
:func:`window` cuts a run's :class:`~redlink.analysis.loaders.RunData` to one goal's time,
so that every metric of :mod:`redlink.analysis.metrics` is computed per goal by the same
code as for a whole run (``redlink analyze BAG --goal N``).

Times are the stack's simulated time (s), as the stamps of every other topic.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field

import numpy as np

from .loaders import RunData

#: Events that end a goal (the path server's result statuses).
ENDINGS = ("succeeded", "aborted", "canceled")


@dataclass(frozen=True)
class GoalWindow:
    """One accepted goal: ``number`` (1-based), the server's ``goal`` id, its ``request``
    (as the path server described it), ``outcome`` (an ending of :data:`ENDINGS`, or
    ``running`` when the bag ends first), ``t_start``/``t_end`` (s; ``t_end`` None while
    running) and the ``result`` the server reported (its fields as in /path_events)."""

    number: int
    goal: str
    request: dict
    outcome: str
    t_start: float
    t_end: float | None
    result: dict = field(default_factory=dict)

    def objective(self, default: str) -> str:
        """The objective the resolver maximised during this goal: the goal's override
        (``objective`` in its request), else ``default`` (the stack's own)."""
        return self.request.get("objective") or default

    def describe(self) -> str:
        r = self.request
        what = r.get("kind", "?") + (f" {r['lecture']}" if r.get("lecture") else "")
        return f"goal {self.number} ({self.goal}, {what}, {r.get('duration', '?')} s): {self.outcome}"


def parse_events(texts) -> list[GoalWindow]:
    """The goals of a sequence of /path_events payloads (JSON texts), in order of acceptance."""
    goals: dict[str, dict] = {}
    for text in texts:
        try:
            event = json.loads(text)
        except (TypeError, ValueError):
            continue
        kind, goal = event.get("event"), event.get("goal")
        if kind == "accepted" and goal:
            goals[goal] = {"request": event.get("request", {}), "t_start": float(event["t"]), "outcome": "running",
                           "t_end": None, "result": {}}
        elif kind in ENDINGS and goal in goals and goals[goal]["t_end"] is None:
            result = {k: v for k, v in event.items() if k not in ("event", "t", "goal")}
            goals[goal].update(outcome=kind, t_end=float(event["t"]), result=result)
    ordered = sorted(goals.items(), key=lambda item: item[1]["t_start"])
    return [GoalWindow(i + 1, gid, g["request"], g["outcome"], g["t_start"], g["t_end"], g["result"])
            for i, (gid, g) in enumerate(ordered)]


def goal_windows(path: str | os.PathLike[str]) -> list[GoalWindow]:
    """The goals recorded in the bag at ``path`` (empty: no /path_events, a batch run)."""
    from .bag import read_bag
    try:
        events = read_bag(path, ["/path_events"]).get("/path_events", [])
    except Exception:   # noqa: BLE001 (the bag's own problems are load_bag's to report)
        return []
    return parse_events(m.data for _, m in events)


def window(data: RunData, t0: float, t1: float | None, name: str | None = None,
           objective: str | None = None) -> RunData:
    """``data`` cut to ``t0 <= t <= t1`` (s; ``t1`` None: to the end) on each of its time
    bases (control steps, setpoints, end-effector poses, resolver states); the rest (the
    scenario, the mechanism, the simulator's final word) as it is, but for the name of the
    objective the resolver maximised in that time when ``objective`` is given (a goal's
    override: the bag's last /resolver_state names the objective of the last goal)."""
    end = np.inf if t1 is None else t1

    def cut(t, *series):
        if t is None:
            return (None,) * (1 + len(series))
        keep = (t >= t0) & (t <= end)
        return (t[keep], *(None if s is None else s[keep] for s in series))

    out = dataclasses.replace(data, name=name or data.name, notes=list(data.notes), problems=list(data.problems),
                              objective_name=objective or data.objective_name)
    out.t, out.q, out.qd, out.q_des, out.qd_des, out.qdd_des, out.tau, out.saturated = cut(
        data.t, data.q, data.qd, data.q_des, data.qd_des, data.qdd_des, data.tau, data.saturated)
    out.t_sp, out.q_sp, out.qd_sp = cut(data.t_sp, data.q_sp, data.qd_sp)
    out.t_x, out.x, out.x_des = cut(data.t_x, data.x, data.x_des)
    if data.t_res is not None:
        keep = (data.t_res >= t0) & (data.t_res <= end)
        out.t_res = data.t_res[keep]
        out.resolver = {k: (np.asarray(v)[keep] if np.size(v) == data.t_res.size else v)
                        for k, v in data.resolver.items()}
    return out
