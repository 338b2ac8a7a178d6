"""Goals of a standing stack's bag, one by one (redlink.analysis.goals), on plain data."""

from __future__ import annotations

import json

import numpy as np

from redlink.analysis.goals import parse_events, window
from redlink.analysis.loaders import RunData


def test_events_give_one_window_per_accepted_goal_in_order():
    events = [{"event": "ready", "t": 0.0},
              {"event": "rejected", "t": 0.5, "reason": "duration = 0.01 is not allowed"},
              {"event": "accepted", "t": 1.0, "goal": "a", "request": {"kind": "line"}},
              {"event": "accepted", "t": 2.0, "goal": "b", "request": {"kind": "lecture", "lecture": "B"}},
              {"event": "preempted", "t": 2.0, "goal": "a", "by": "b"},
              {"event": "aborted", "t": 2.1, "goal": "a", "reason": "preempted by goal b"},
              {"event": "succeeded", "t": 6.0, "goal": "b", "max_tracking_error": 0.002},
              {"event": "accepted", "t": 7.0, "goal": "c", "request": {"kind": "arc"}},
              "not json"]
    goals = parse_events(json.dumps(e) if isinstance(e, dict) else e for e in events)
    assert [(g.number, g.goal, g.outcome, g.t_start, g.t_end) for g in goals] == [
        (1, "a", "aborted", 1.0, 2.1), (2, "b", "succeeded", 2.0, 6.0), (3, "c", "running", 7.0, None)]
    assert goals[1].result["max_tracking_error"] == 0.002
    assert goals[1].describe() == "goal 2 (b, lecture B, ? s): succeeded"


def test_a_window_cuts_every_time_base_and_keeps_the_rest():
    t = np.arange(0.0, 1.0, 0.1)
    data = RunData(source="x", kind="bag", name="run", n=1, t=t, q=t[:, None], qd=t[:, None], q_des=t[:, None],
                   qd_des=t[:, None], qdd_des=t[:, None], tau=t[:, None], saturated=np.zeros((10, 1), bool),
                   t_sp=t + 0.05, q_sp=t[:, None], qd_sp=t[:, None], t_x=t, x=np.c_[t, t], x_des=np.c_[t, t],
                   t_res=t, resolver={"w": t.copy(), "status": np.zeros(10, int)}, sim_status="finished")
    w = window(data, 0.25, 0.55, name="goal 1")
    np.testing.assert_allclose(w.t, [0.3, 0.4, 0.5])
    np.testing.assert_allclose(w.q[:, 0], [0.3, 0.4, 0.5])
    np.testing.assert_allclose(w.t_sp, [0.25, 0.35, 0.45, 0.55])
    np.testing.assert_allclose(w.x[:, 0], [0.3, 0.4, 0.5])
    np.testing.assert_allclose(w.resolver["w"], [0.3, 0.4, 0.5])
    assert (w.name, w.sim_status, data.t.size) == ("goal 1", "finished", 10)     # the original untouched
    assert window(data, 0.85, None).t.tolist() == [0.9]


def test_a_goal_with_an_objective_override_is_analysed_with_its_objective():
    events = [{"event": "accepted", "t": 1.0, "goal": "a", "request": {"kind": "line"}},
              {"event": "succeeded", "t": 2.0, "goal": "a"},
              {"event": "accepted", "t": 3.0, "goal": "b", "request": {"kind": "line", "objective": "joint_limit_margin"}},
              {"event": "succeeded", "t": 4.0, "goal": "b"}]
    a, b = parse_events(json.dumps(e) for e in events)
    assert (a.objective("manipulability"), b.objective("manipulability")) == ("manipulability", "joint_limit_margin")
    t = np.arange(0.0, 5.0, 0.5)
    data = RunData(source="x", kind="bag", name="run", n=1, t=t, t_res=t, resolver={"w": t.copy()},
                   objective_name="joint_limit_margin")     # the bag's last /resolver_state: goal b's
    assert window(data, a.t_start, a.t_end, objective=a.objective("manipulability")).objective_name == "manipulability"
    assert window(data, b.t_start, b.t_end, objective=b.objective("manipulability")).objective_name == "joint_limit_margin"
    assert window(data, 0.0, 1.0).objective_name == "joint_limit_margin"

