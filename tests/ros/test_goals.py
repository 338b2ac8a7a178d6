"""A standing stack commanded by goals (issue 14): `redlink up` in its own process group,
goals from `redlink goal` (an rclpy ActionClient in a process of its own), real DDS.

One stack serves the whole module (`stack`): it comes up holding, takes goals in sequence,
refuses bad ones, is canceled half way and preempted, and its bag (`redlink up --record`)
is read at the end against the goals' own events on /path_events.

The stack runs at 500 Hz (``sim.dt`` = DT = 2 ms, the scenario's 1 ms otherwise): at 1 kHz
its four processes need about 1.9 of this machine's two cores while merely holding (a
slowed virtual machine, docs/performance.md, "A standing stack's CPU"), and a recorder and
the goal clients beside them were starved; what this module tests is the goals, not
whether the machine keeps up with 1 kHz.

Bounds stated here (lecture_4r_B_posture's arm, posture specified, real time on a
shared machine): every goal's end-effector tracking error at most TRACKING_MAX (its rms at
most TRACKING_RMS), its largest joint velocity jump at most JUMP_MAX; a hold (between goals,
from 0.2 s after one ends and the controller's reference stops, and around every
rejection) moves the end effector by at most HOLD_DRIFT; across a cancel and a preemption the Cartesian setpoint's
acceleration changes by at most ACCEL_STEP per period and its velocity by at most the
gate's cap times dt (no step).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

#: Alone on the machine (scripts/test.sh runs these one at a time): a real-time standing
#: stack (redlink up) serves the whole module.
pytestmark = pytest.mark.serial

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "lecture_4r_B_posture"
TRACKING_MAX = 0.02      # m
TRACKING_RMS = 0.005     # m
JUMP_MAX = 1.0           # rad/s between two setpoints
HOLD_DRIFT = 1e-4        # m
ACCEL_STEP = 0.05        # m/s² per period (a goal's own jerk here is below 0.01 per 1 ms period)
DT = 0.002
#: s: the stream's watchdog here: a teleop process at normal priority on a loaded 2-core
#: machine was starved for more than the default 0.1 s between two of its commands.
STREAM_TIMEOUT = 0.5
OVERRIDE = "manipulability"   # the second goal's objective (the stack's: posture_manipulability)


class Stack:
    """`redlink up` in a process group of its own, with its bag and domain."""

    def __init__(self, base: Path, domain_id: int):
        self.base, self.domain_id = base, domain_id
        self.env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        self.out, self.err = base / "up.stdout", base / "up.stderr"
        with self.out.open("wb") as fo, self.err.open("wb") as fe:
            self.popen = subprocess.Popen([sys.executable, "-m", "redlink_nodes.cli", "up", SCENARIO, "--record",
                                           "--domain-id", str(domain_id), "--bags", str(base / "bags"),
                                           "--set", f"goals.stream_timeout={STREAM_TIMEOUT}", "--set", f"sim.dt={DT}"],
                                          stdout=fo, stderr=fe, stdin=subprocess.DEVNULL, env=self.env,
                                          cwd=str(base), start_new_session=True)
        self.code = None

    def ready_line(self, timeout: float = 180.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.out.read_text()
            if text.strip():
                return text
            assert self.popen.poll() is None, self.explain()
            time.sleep(0.1)
        pytest.fail(f"redlink up said nothing within {timeout} s\n{self.explain()}")

    def goal(self, *args: str, timeout: float = 120.0) -> tuple[int, dict, str]:
        """`redlink goal ARGS --json`: (exit code, its JSON line, stderr)."""
        p = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "goal", *args, "--json", "--domain-id",
                            str(self.domain_id)], capture_output=True, text=True, env=self.env, timeout=timeout,
                           cwd=str(self.base))
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        return p.returncode, (json.loads(lines[-1]) if lines else {}), p.stderr

    def stop(self) -> int:
        if self.code is None:
            os.killpg(self.popen.pid, signal.SIGINT)
            try:
                self.code = self.popen.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.code = self.popen.wait()
        return self.code

    def bag(self) -> Path:
        bags = sorted(p for p in (self.base / "bags").iterdir() if not p.name.startswith("."))
        assert bags, self.explain()
        return bags[-1]

    def explain(self) -> str:
        return f"--- up stdout ---\n{self.out.read_text()}\n--- up stderr ---\n{self.err.read_text()[-3000:]}"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    from redlink_nodes.ros_env import lease_domain_id
    base = tmp_path_factory.mktemp("standing")
    with lease_domain_id() as lease:
        s = Stack(base, lease.domain_id)
        try:
            yield s
        finally:
            s.stop()


@pytest.fixture(scope="module")
def outcomes():
    """What each test sent and got, for the bag's analysis at the end (by goal id)."""
    return {}


def test_up_prints_exactly_one_ready_line(stack):
    text = stack.ready_line()
    lines = text.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ready: holding at q = ["), text
    q = json.loads(lines[0].split("q = ", 1)[1])
    assert len(q) == 4 and all(math.isfinite(v) for v in q)


def _check_success(code, out, err):
    assert code == 0, err
    assert out["status"] == "succeeded" and out["success"] and out["progress"] == 1.0, out
    assert out["max_tracking_error"] <= TRACKING_MAX and out["rms_tracking_error"] <= TRACKING_RMS, out
    assert out["max_joint_velocity_jump"] <= JUMP_MAX, out


def test_three_goals_in_sequence_succeed_within_the_tracking_bound(stack, outcomes):
    stack.ready_line()
    goals = [
        ("line", "--to", "0.25", "-0.2", "--duration", "1.5", "--posture", "linear", "--phi-end", "-0.5"),
        ("arc", "--center", "0.25", "-0.1", "--radius", "0.1", "--start-angle", str(-math.pi / 2),
         "--end-angle", str(math.pi / 2), "--duration", "2", "--posture", "constant", "--objective", OVERRIDE),
        ("polyline", "--points", "0.25", "0.0", "0.3", "0.1", "0.2", "0.15", "--duration", "2", "--posture",
         "linear", "--phi-end", "0.0"),
    ]
    ends = [(0.25, -0.2), (0.25, 0.0), (0.2, 0.15)]
    for args, end in zip(goals, ends):
        code, out, err = stack.goal(*args)
        _check_success(code, out, err)
        assert (out["stop_x"], out["stop_y"]) == pytest.approx(end, abs=1e-9)
        outcomes.setdefault("succeeded", []).append(out)
    assert outcomes["succeeded"][2]["stop_phi"] == pytest.approx(0.0, abs=1e-9)


def test_unreachable_and_non_finite_goals_are_rejected_with_the_reason(stack, outcomes):
    stack.ready_line()
    code, out, err = stack.goal("line", "--to", "0.9", "0.1", "--duration", "2", "--posture", "constant")
    assert code == 2 and out["status"] == "rejected", err
    assert "cannot be reached" in out["reason"] and "beyond the arm's reach" in out["reason"], out
    assert len(err.strip().splitlines()) == 1, err
    code, out, err = stack.goal("line", "--to", "nan", "0.1", "--duration", "2")
    assert code == 2 and out["reason"].startswith("points[0] = nan is not allowed"), (out, err)
    code, out, err = stack.goal("lecture", "B", "--duration", "0.01")
    assert code == 2 and "duration" in out["reason"] and "goals.duration_min" in out["reason"], out
    code, out, err = stack.goal("line", "--to", "0.3", "0.1", "--duration", "2", "--objective", "no_such_objective")
    assert code == 2 and out["reason"].startswith("objective = 'no_such_objective' is not allowed"), out
    outcomes["rejected"] = 4


def test_a_cancel_half_way_comes_to_rest_and_a_new_goal_preempts(stack, outcomes):
    stack.ready_line()
    # Cancel: 2 s into an 8 s line (no approach: it starts where the last goal ended). A
    # cancel stops short of the end wherever it lands (a client slow to send it on a loaded
    # machine lands it later: the stop then rests half way to the end).
    code, out, err = stack.goal("line", "--to", "0.3", "-0.15", "--duration", "8", "--posture", "constant",
                                "--cancel-after", "2")
    assert code == 1 and out["status"] == "canceled" and out["reason"] == "canceled", (out, err)
    assert 0.05 < out["progress"] < 1.0, out
    outcomes["canceled"] = out
    # Preemption: a second client's goal while the first one runs (a slow one, 60 s, so that
    # the second client, which took 24 s to start at load 10, comes in mid-way; trapezoidal
    # with 3 s ramps, because a stop takes the scaling's ramp time: a quintic's is half its
    # duration, and a 60 s quintic's stop took 30 s).
    first = subprocess.Popen([sys.executable, "-m", "redlink_nodes.cli", "goal", "line", "--to", "0.2", "0.1",
                              "--duration", "60", "--scaling", "trapezoidal", "--blend", "0.05",
                              "--posture", "constant", "--json", "--domain-id",
                              str(stack.domain_id)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=stack.env, cwd=str(stack.base))
    try:
        _wait_for_event(stack, "accepted", count=len(outcomes["succeeded"]) + 2)
        time.sleep(1.0)   # into the first goal's motion (its own time, not a bound of the test)
        code, second, err = stack.goal("line", "--to", "0.25", "0.0", "--duration", "2", "--posture", "constant")
        first_out, first_err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    _check_success(code, second, err)
    one = json.loads([ln for ln in first_out.splitlines() if ln.startswith("{")][-1])
    assert first.returncode == 1 and one["status"] == "aborted" and one["reason"].startswith("preempted by goal"), \
        (one, first_err)
    outcomes["preempted"], outcomes["preempting"] = one, second


def _wait_for_log(stack, text, timeout=60.0):
    """Wait until the path server's log has a line with ``text``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        logs = list((stack.base / "bags" / ".runs").glob("*/path_server.log"))
        if logs and text in logs[0].read_text():
            return
        time.sleep(0.05)
    pytest.fail(f"the path server's log never said {text!r} within {timeout} s")


def test_a_streamed_teleop_is_followed_and_its_watchdog_brings_the_arm_to_rest(stack, outcomes):
    """A user's teleop node (tests/ros/teleop.py, plain rclpy, best effort, 50 Hz) streams
    commands on /cp_command from where the last goal ended: the path server follows them
    (a goal sent meanwhile is rejected, naming the stream), drops a NaN and an unreachable
    command (counted), and once the commands stop, its watchdog brings the arm to rest and
    holds; a goal is then accepted again. The bag test below checks the targets' caps."""
    if "preempting" not in outcomes:
        pytest.skip("needs the goals of the tests before it (run the whole module)")
    stack.ready_line()
    start, phi = (outcomes["preempting"]["stop_x"], outcomes["preempting"]["stop_y"]), outcomes["preempting"]["stop_phi"]
    end = (start[0] + 0.03, start[1] + 0.05)
    report, stop = stack.base / "teleop.json", stack.base / "teleop.stop"
    teleop = subprocess.Popen([sys.executable, str(Path(__file__).with_name("teleop.py")), *map(str, start),
                               *map(str, end), str(phi), "2", str(stop), str(report)], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env=dict(stack.env, ROS_DOMAIN_ID=str(stack.domain_id)),
                              cwd=str(stack.base))
    try:
        _wait_for_log(stack, "following the stream on /cp_command")
        code, out, err = stack.goal("line", "--to", "0.25", "0.0", "--duration", "1", "--posture", "constant")
        assert code == 2 and "once the stream on /cp_command has stopped" in out["reason"], (out, err)
        time.sleep(2.5)          # the ramp's end held for a while (it started before the goal client)
        stop.touch()
        assert teleop.wait(timeout=120) == 0, teleop.communicate()[0]
    finally:
        if teleop.poll() is None:
            teleop.kill()
    sent = json.loads(report.read_text())
    assert sent["sent"] >= 100 and len(sent["bad"]) == 6, sent     # the 2 s ramp at 50 Hz at least
    _wait_for_log(stack, "coming to rest and holding")
    outcomes["stream"] = sent
    code, out, err = stack.goal("line", "--to", *map(str, start), "--duration", "1.5", "--posture", "constant")
    _check_success(code, out, err)
    outcomes["succeeded"].append(out)


def _wait_for_event(stack, kind, count, timeout=60.0):
    """Wait until the path server's log shows ``count`` events ``kind`` (accepted: its log line)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        logs = list((stack.base / "bags" / ".runs").glob("*/path_server.log"))
        if logs and logs[0].read_text().count(" accepted: ") >= count:
            return
        time.sleep(0.05)
    pytest.fail(f"no {count} accepted goals within {timeout} s")


def test_the_bag_holds_every_goal_and_setpoints_stay_continuous(stack, outcomes):
    """Stops the stack (exit 130 keeps the bag), then reads it: the goals' events, the holds
    around the rejections, and the Cartesian setpoints across the cancel and the preemption."""
    from redlink.analysis.bag import read_bag
    from redlink.goals import GoalLimits
    from redlink.config import load_scenario
    if "preempting" not in outcomes:
        pytest.skip("needs the goals of the tests before it (run the whole module)")
    assert stack.stop() == 130, stack.explain()
    data = read_bag(stack.bag(), ["/path_events", "/cp_target", "/ee_pose"])
    events = [json.loads(m.data) for _, m in data["/path_events"]]
    kinds = [e["event"] for e in events]
    assert kinds.count("succeeded") == 5 and kinds.count("rejected") == 5, kinds
    # One stream, unless the teleop was starved beyond the watchdog mid-way (then each
    # pause is a stream of its own: started, stale, stopped).
    streams = kinds.count("stream_started")
    assert streams >= 1 and kinds.count("stream_stale") == kinds.count("stream_stopped") == streams, kinds
    assert kinds.count("canceled") == 1 and kinds.count("preempted") == 1 and kinds[0] == "ready", kinds
    # Targets by index (the recorder may lose some on a loaded machine: only consecutive pairs count).
    targets = {m.index: m for _, m in data["/cp_target"]}
    idx = np.array(sorted(targets))
    pos = np.array([[targets[k].x, targets[k].y] for k in idx])
    vel = np.array([[targets[k].x_dot, targets[k].y_dot] for k in idx])
    acc = np.array([[targets[k].x_ddot, targets[k].y_ddot] for k in idx])
    caps = GoalLimits.from_config(load_scenario(SCENARIO))
    accepted = {e["goal"]: e for e in events if e["event"] == "accepted"}

    def steps(first, last):
        sel = (idx[:-1] >= first) & (idx[1:] <= last) & (np.diff(idx) == 1)
        d = [np.hypot(*np.diff(a, axis=0).T)[sel] for a in (pos, vel, acc)]
        # The recorder may lose messages on a loaded machine (it counts them in metadata.yaml):
        # enough consecutive pairs to see a step, not all of them.
        assert sel.sum() >= 100, f"{sel.sum()} consecutive targets recorded in [{first}, {last}]"
        return [float(x.max()) for x in d]

    for kind in ("canceled", "preempted"):
        e = next(ev for ev in events if ev["event"] == kind)
        goal = accepted[e["goal"]]
        # From the goal's start through its stop (and, preempted, the goal that took over).
        last = goal["last_index"] if kind == "canceled" else accepted[next(
            ev["by"] for ev in events if ev["event"] == "preempted")]["last_index"]
        dx, dv, da = steps(goal["first_index"] - 5, last + 5)
        assert dx <= caps.speed_max * DT and dv <= caps.acceleration_max * DT, (kind, dx, dv)
        assert da <= ACCEL_STEP, (kind, da)
    # The second goal's objective: the resolver's for the goal's time (it blends the change
    # in over resolver.blend_time from when the parameter lands, a few periods after the
    # acceptance), the stack's own again after its end.
    cfg = load_scenario(SCENARIO)
    states = read_bag(stack.bag(), ["/resolver_state"])["/resolver_state"]
    objective_at = {m.index: m.objective for _, m in states}
    in_order = [e for e in events if e["event"] == "accepted"]
    second, third = in_order[1], in_order[2]
    during = [objective_at[k] for k in range(second["first_index"] + 500, second["last_index"]) if k in objective_at]
    assert during and set(during) == {OVERRIDE}, sorted(set(during))
    between = [objective_at[k] for k in range(third["first_index"] - 100, third["first_index"]) if k in objective_at]
    assert between and set(between) == {cfg["resolver.objective"]}, sorted(set(between))
    assert [e["objective"] for e in events if e["event"] == "objective"][:2] == [OVERRIDE, cfg["resolver.objective"]]
    # The stream: its targets within the stream's caps (no velocity step), then at rest where
    # the watchdog stopped them, near the teleop's last command (it held there 3 s).
    started = next(ev for ev in events if ev["event"] == "stream_started")
    stopped = [ev for ev in events if ev["event"] == "stream_stopped"][-1]
    first = min(k for k in idx if targets[k].header.stamp.sec + targets[k].header.stamp.nanosec * 1e-9 >= started["t"])
    dx, dv, _ = steps(first, stopped["index"])
    assert dx <= cfg["goals.stream_speed_max"] * DT + 1e-12, dx
    assert dv <= cfg["goals.stream_acceleration_max"] * DT + 1e-12, dv
    after = [k for k in idx if k > stopped["index"]][:50]
    assert after and all(targets[k].x_dot == 0.0 and targets[k].y_dot == 0.0 for k in after)
    assert [targets[after[0]].x, targets[after[0]].y] == pytest.approx(stopped["at"], abs=1e-12)
    assert math.dist(stopped["at"], outcomes["stream"]["end"]) < 1e-4, (stopped, outcomes["stream"])
    diag = {}
    for _, m in read_bag(stack.bag(), ["/diagnostics"])["/diagnostics"]:
        for st in m.status:
            if st.name.endswith("path_server"):
                diag.update({kv.key: kv.value for kv in st.values})
    # The teleop sent three of each kind, best effort: each kind dropped and counted, at most
    # three times (best effort may lose some on a starved machine: a clean run here once
    # counted neither of a single try).
    dropped = (int(diag.get("dropped_stream_non_finite", 0)), int(diag.get("dropped_stream_unreachable", 0)))
    assert all(1 <= d <= 3 for d in dropped), diag
    assert (diag.get("stream_stale"), diag.get("streams")) == (str(streams), str(streams)), diag
    cancel = next(ev for ev in events if ev["event"] == "canceled")
    # Comes to rest: the targets after the canceled goal's result are at rest where it says it stopped.
    rest = [k for k in idx if targets[k].header.stamp.sec + targets[k].header.stamp.nanosec * 1e-9 > cancel["t"]][:50]
    assert rest and all(math.hypot(targets[k].x_dot, targets[k].y_dot) == 0.0 for k in rest)
    assert [targets[rest[0]].x, targets[rest[0]].y] == pytest.approx(cancel["stop"][:2], abs=1e-12)
    # The arm holds around the rejections: the measured end effector stays put.
    poses = np.array([[m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.pose.position.x, m.pose.position.y]
                      for _, m in data["/ee_pose"]])
    # Settled: 0.2 s after the controller's reference last moved. (On a busy machine the
    # resolver may fall behind and the controller approach the last setpoints after the
    # goal's end: CI saw the arm still 0.26 mm from rest 0.2 s after a success.)
    refs = read_bag(stack.bag(), ["/controller_state"])["/controller_state"]
    ref_t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in refs])
    ref_moves = ref_t[1:][np.any(np.diff(np.array([m.reference for _, m in refs]), axis=0) != 0.0, axis=1)]

    def settled(t0: float, t1: float) -> float:
        """When the arm is settled in [t0, t1): 0.2 s after the reference's last move there."""
        moved = ref_moves[(ref_moves >= t0) & (ref_moves < t1)]
        return (moved[-1] if moved.size else t0) + 0.2

    # ... and through every hold between goals (the end of one, settled, to the next acceptance).
    ends = [e for e in events if e["event"] in ("succeeded", "canceled")]
    starts = [e["t"] for e in events if e["event"] in ("accepted", "stream_started")]
    held = 0.0
    for e in ends:
        nxt = min([t for t in starts if t > e["t"]], default=poses[-1, 0])
        near = poses[(poses[:, 0] > settled(e["t"], nxt)) & (poses[:, 0] < nxt)]
        if len(near) > 100:
            held += near[-1, 0] - near[0, 0]
            drift = float(np.max(np.hypot(near[:, 1] - near[0, 1], near[:, 2] - near[0, 2])))
            assert drift <= HOLD_DRIFT, (e["goal"], drift)
    assert held > 5.0, held     # s of holding checked
    # (Not the one refused while the stream moved the arm: that one is the stream's.)
    for e in (ev for ev in events if ev["event"] == "rejected" and not started["t"] <= ev["t"] <= stopped["t"]):
        near = poses[(poses[:, 0] > max(e["t"] - 0.5, settled(e["t"] - 0.7, e["t"]))) & (poses[:, 0] < e["t"] + 0.5)]
        assert len(near) > 100
        drift = float(np.max(np.hypot(near[:, 1] - near[0, 1], near[:, 2] - near[0, 2])))
        assert drift <= HOLD_DRIFT, (e["reason"], drift)


def test_analyze_gives_the_metrics_per_goal(stack, outcomes):
    """`redlink analyze BAG` of the standing stack's bag lists every accepted goal with its
    outcome as /path_events says; `--goal N` gives the metrics of goal N's time only (the
    same code as a whole run's); a goal the bag does not hold is one line and exit 2."""
    from redlink.analysis.goals import goal_windows
    if "preempting" not in outcomes:
        pytest.skip("needs the goals of the tests before it (run the whole module)")
    assert stack.stop() == 130, stack.explain()
    bag = stack.bag()
    goals = goal_windows(bag)
    assert [g.outcome for g in goals].count("succeeded") == 5 and len(goals) == 7, [g.describe() for g in goals]

    def analyze(*args):
        return subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "analyze", str(bag), *args],
                              capture_output=True, text=True, env=stack.env, timeout=120)
    whole = analyze()
    table = whole.stdout[whole.stdout.index("goals (redlink analyze BAG --goal N"):].splitlines()[3:]
    assert [row.split()[3] for row in table] == [g.outcome for g in goals], whole.stdout
    first = next(g for g in goals if g.outcome == "succeeded")
    one = analyze("--goal", str(first.number), "--json")
    values = json.loads(one.stdout)["metrics"]
    # Its window only: every control step the bag holds in the goal's time, and no other
    # (on a busy machine the recorder may lose messages, and counts them in metadata.yaml:
    # a loaded run here kept 664 of a 1.55 s goal's 1551).
    from redlink.analysis.loaders import load_bag
    run = load_bag(bag)
    in_window = int(((run.t >= first.t_start) & (run.t <= first.t_end)).sum())
    assert in_window > 0 and values["control_steps"] == in_window, (values["control_steps"], in_window)
    span = first.t_end - first.t_start
    assert 0.5 * span <= values["duration_s"] <= span + 1e-9, (values["duration_s"], span)
    # Within the bound the goal itself was held to (the path server's own figure is computed
    # from the poses it received, against the target of each step: not the same pairs).
    assert 0.0 < values["tracking_error_max_m"] <= TRACKING_MAX, values["tracking_error_max_m"]
    # `redlink compare BAG --goals 1 2`: the two goals side by side, each on its own window.
    compare = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "compare", str(bag), "--goals", "1", "2",
                              "--json"], capture_output=True, text=True, env=stack.env, timeout=120)
    assert compare.returncode == 0, compare.stderr
    runs = json.loads(compare.stdout)["runs"]
    assert [r["name"].split(" goal ")[1].split(" ")[0] for r in runs] == ["1", "2"], [r["name"] for r in runs]
    for r, g in zip(runs, goals[:2]):
        assert 0.5 * (g.t_end - g.t_start) <= r["metrics"]["duration_s"] <= g.t_end - g.t_start + 1e-9, (r, g)
    wrong = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "compare", str(bag), "--goals", "1",
                            str(len(goals) + 1)], capture_output=True, text=True, env=stack.env, timeout=120)
    assert wrong.returncode == 2 and wrong.stderr.strip().splitlines() == [
        f"redlink compare: --goals {len(goals) + 1} is not allowed: the bag {SCENARIO} holds goals 1 to "
        f"{len(goals)}"], wrong.stderr
    bad = analyze("--goal", str(len(goals) + 1))
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        f"redlink analyze: --goal {len(goals) + 1} is not allowed: the bag holds goals 1 to {len(goals)}"], bad.stderr
