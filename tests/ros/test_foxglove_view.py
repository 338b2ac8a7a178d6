"""``redlink view``: a lockstep stack served on the Foxglove WebSocket protocol, read by
Foxglove's own client (``@foxglove/ws-protocol`` from npm, run with Node.js:
tests/js/foxglove_probe.mjs), and what it drew checked against the run's bag.

The probe decodes the protobuf channels from the schema the server advertises (protobufjs)
and the JSON channels with JSON.parse; nothing on the client side knows redlink. The
checks: the channels and their Foxglove schemas; the angles the view sent are the
simulator's /joint_states of that step, bit for bit; the drawn links (the scene's line
strip, the joint spheres, the end effector's arrow and posture, the frames) are the forward
kinematics of those angles to 1e-9 m, by the core and by an independent sum; the plot
channels carry the recorded /resolver_state values and the tracking error of the step;
the view decimates (its frames are steps apart, not every step).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from redlink.analysis.bag import read_bag
from redlink.config import load_scenario
from redlink.scenario import build_mechanism

ROOT = Path(__file__).resolve().parents[2]
JS = ROOT / "tests" / "js"
SCENARIO = "lecture_4r_B_posture"
# Long enough for the view to join and the probe to read; joint 2 locks early, to be drawn locked.
SETS = {"trajectory.duration": 12.0, "sim.failures": ["2:locked@0.2"]}
FRAMES = 40                              # messages the probe collects per channel (>1 s of frames)
TOL = 1e-9                               # m: drawn geometry against the forward kinematics
HEALTHY, LOCKED = (0.85, 0.85, 0.85, 1.0), (0.9, 0.15, 0.15, 1.0)   # the view's joint colours (rgba)


@pytest.fixture(scope="module")
def foxglove_client() -> Path:
    """tests/js installed from its package-lock (``npm ci``) unless already there."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.fail("Node.js and npm are needed for the Foxglove client test (Debian: apt-get install nodejs npm)")
    lock = JS / "package-lock.json"
    stamp = JS / "node_modules" / ".redlink-lock"
    if not stamp.is_file() or stamp.read_text() != lock.read_text():
        out = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=JS, capture_output=True, text=True,
                             timeout=300)
        assert out.returncode == 0, f"npm ci failed in {JS}:\n{out.stdout}\n{out.stderr}"
        stamp.write_text(lock.read_text())
    return JS / "foxglove_probe.mjs"


def set_arg(key, value) -> str:
    return f"{key}=" + (json.dumps(value) if isinstance(value, list) else str(value))


def probe(script: Path, port: int, count: int = FRAMES, timeout: float = 60.0, extra: tuple = ()) -> dict:
    out = subprocess.run(["node", str(script), f"ws://127.0.0.1:{port}", "--count", str(count),
                          "--timeout", str(timeout), *extra], capture_output=True, text=True, timeout=timeout + 30)
    assert out.returncode == 0, f"probe exit {out.returncode}\nstdout: {out.stdout[:2000]}\nstderr: {out.stderr}"
    return json.loads(out.stdout)


def served_port(view, wait_until) -> int:
    line = wait_until(lambda: next((ln for ln in view.stdout().splitlines() if ln.startswith("port ")), None)
                      or (not view.alive() and "dead"), timeout=60, message=view.output)
    assert line != "dead", view.output()
    return int(line.split()[1])


class ByStamp(dict):
    """A bag topic's messages by header stamp (ns); a missing stamp fails naming the topic."""

    def __init__(self, data, topic: str):
        super().__init__((m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m) for _, m in data[topic])
        self.topic = topic

    def __missing__(self, stamp):
        raise AssertionError(f"the bag has no {self.topic} at stamp {stamp} ns ({len(self)} recorded)")


def check_drawing(got: dict, arm, states, targets, poses) -> tuple[int, int, int]:
    """Every scene frame the probe decoded against the bag: the angles are the simulator's of
    that step, bit for bit; links, joints, end effector and frames are their forward
    kinematics to TOL. Returns (frames checked, with a target, with a path)."""
    lengths = np.asarray(arm.lengths)
    base = np.asarray(arm.base, dtype=float)
    joints = {m["logTime"]: m["data"] for m in got["messages"]["/redlink/joints"]}
    frames = {m["logTime"]: m["data"] for m in got["messages"]["/redlink/tf"]}
    checked = with_target = with_path = 0
    for message in got["messages"]["/redlink/scene"]:
        t_ns = message["logTime"]
        entities = {e["id"]: e for e in message["data"]["entities"]}
        a = entities["arm"]
        assert a["timestamp"]["seconds"] * 1_000_000_000 + a["timestamp"]["nanos"] == t_ns
        if t_ns not in joints or t_ns not in frames:   # the channels' first/last frames may differ by one
            continue
        q = joints[t_ns]["position"]
        # The angles are the simulator's of that very step, bit for bit.
        assert q == list(states[t_ns].position), (t_ns, q, states[t_ns].position)
        # Forward kinematics, two ways: the core's and a plain cumulative sum.
        fk = arm.joint_positions(np.array(q))
        phi = np.cumsum(q)
        plain = base + np.vstack(([0.0, 0.0], np.cumsum(np.c_[lengths * np.cos(phi), lengths * np.sin(phi)], axis=0)))
        assert np.max(np.abs(fk - plain)) < 1e-12
        drawn = np.array([[p["x"], p["y"]] for p in a["lines"][0]["points"]])
        assert drawn.shape == fk.shape and np.max(np.abs(drawn - fk)) < TOL, (drawn, fk)
        spheres = np.array([[s["pose"]["position"]["x"], s["pose"]["position"]["y"]] for s in a["spheres"]])
        assert np.max(np.abs(spheres - fk[:-1])) < TOL
        (arrow,) = a["arrows"]
        ee = [arrow["pose"]["position"]["x"], arrow["pose"]["position"]["y"]]
        assert np.max(np.abs(np.array(ee) - fk[-1])) < TOL
        o = arrow["pose"]["orientation"]
        assert abs(2 * math.atan2(o["z"], o["w"]) - math.remainder(phi[-1], 2 * math.pi)) < 1e-9
        # The end effector the simulator reported is where the view drew it.
        p = poses[t_ns].pose.position
        assert math.hypot(p.x - ee[0], p.y - ee[1]) < TOL
        # One frame per link: origin at the link's first joint, x along the link.
        tf = {f["child_frame_id"]: f for f in frames[t_ns]["transforms"]}
        assert sorted(tf) == sorted([f"link{i}" for i in range(len(q))] + ["end_effector"])
        for i in range(len(q)):
            f = tf[f"link{i}"]
            assert abs(f["translation"]["x"] - fk[i][0]) < TOL and abs(f["translation"]["y"] - fk[i][1]) < TOL
            assert abs(math.remainder(2 * math.atan2(f["rotation"]["z"], f["rotation"]["w"]) - phi[i],
                                      2 * math.pi)) < 1e-9
        # The target of the step (once the view has seen it: the generator runs ahead) and the path.
        if "target" in entities:
            tgt = targets[t_ns]
            (sphere,) = entities["target"]["spheres"]
            assert (sphere["pose"]["position"]["x"], sphere["pose"]["position"]["y"]) == (tgt.x, tgt.y)
            with_target += 1
        with_path += "path" in entities and len(entities["path"]["lines"][0]["points"]) >= 2
        checked += 1
    return checked, with_target, with_path



def test_live_view_of_a_lockstep_run(procs, run_dir, domain_id, wait_until, foxglove_client):
    sets = [a for k, v in SETS.items() for a in ("--set", set_arg(k, v))]
    stack = procs.start_python(["-m", "redlink_nodes.cli", "run", SCENARIO, *sets, "--bags", str(run_dir / "bags"),
                                "--domain-id", str(domain_id)], name="redlink_run")
    view = procs.start_python(["-m", "redlink_nodes.cli", "view", "--domain-id", str(domain_id), "--port", "0",
                               "--rate", "30"], name="redlink_view")
    port = served_port(view, wait_until)
    got = probe(foxglove_client, port)
    assert got["errors"] == [], got["errors"]
    assert stack.wait(timeout=300) == 0, stack.output()
    assert view.alive(), view.output()
    assert view.stop() == 0, view.output()

    # The channels, in Foxglove's own schemas where Foxglove has one.
    channels = {c["topic"]: c for c in got["channels"]}
    assert {t: (c["encoding"], c["schemaName"]) for t, c in channels.items()} == {
        "/redlink/scene": ("protobuf", "foxglove.SceneUpdate"),
        "/redlink/tf": ("protobuf", "foxglove.FrameTransforms"),
        "/redlink/joints": ("json", "redlink.Joints"),
        "/redlink/resolver": ("json", "redlink.Resolver"),
        "/redlink/tracking": ("json", "redlink.Tracking"),
        "/redlink/torques": ("json", "redlink.Torques"),
    }
    assert all(len(got["messages"][t]) == FRAMES for t in channels), {t: len(m) for t, m in got["messages"].items()}
    assert got["times"] and got["times"] == sorted(got["times"]), "the server's time (Capability.Time) runs forward"

    (folder,) = [p for p in (run_dir / "bags").iterdir() if p.is_dir() and not p.name.startswith(".")]
    bag = read_bag(folder)
    states, resolver = ByStamp(bag, "/joint_states"), ByStamp(bag, "/resolver_state")
    targets, poses = ByStamp(bag, "/cp_target"), ByStamp(bag, "/ee_pose")
    cfg = load_scenario(SCENARIO, SETS)
    arm = build_mechanism(cfg)
    dt_ns = round(cfg["sim.dt"] * 1e9)

    checked, with_target, with_path = check_drawing(got, arm, states, targets, poses)
    assert checked >= FRAMES - 2, checked
    assert with_target >= FRAMES // 2 and with_path >= FRAMES // 4, (with_target, with_path)

    # Plot channels: the recorded values of their step.
    for m in got["messages"]["/redlink/resolver"]:
        d = m["data"]
        r = resolver[d["stamp_ns"]]
        assert (d["w"], d["w_p"], d["status"], d["index"]) == (r.w, r.w_p, r.status, r.index)
        assert d["tau"] is None and math.isnan(r.tau)      # a serial arm has no transmission index: null
    for m in got["messages"]["/redlink/tracking"]:
        d = m["data"]
        p, tgt = poses[d["stamp_ns"]].pose.position, targets[d["stamp_ns"]]
        assert abs(d["position_error"] - math.hypot(p.x - tgt.x, p.y - tgt.y)) < 1e-12

    # The locked joint is drawn locked from the step of its /joint_modes on, healthy before.
    (change,) = [m for _, m in bag["/joint_modes"]]
    locked_from = change.header.stamp.sec * 1_000_000_000 + change.header.stamp.nanosec
    after = late = 0
    for message in got["messages"]["/redlink/scene"]:
        arm_entity = next(e for e in message["data"]["entities"] if e["id"] == "arm")
        colors = [tuple(round(s["color"][c], 6) for c in "rgba") for s in arm_entity["spheres"]]
        modes = next(kv["value"] for kv in arm_entity["metadata"] if kv["key"] == "modes")
        if message["logTime"] >= locked_from:
            after += 1
            if after == 1 and modes == "healthy,healthy,healthy,healthy":
                late += 1        # the reliable /joint_modes may arrive after the best-effort state
                continue
            assert modes == "healthy,healthy,locked,healthy", (message["logTime"], modes)
            assert colors[2] == LOCKED and colors[0] == colors[1] == colors[3] == HEALTHY, colors
        elif modes != "healthy,healthy,healthy,healthy":
            pytest.fail(f"joint drawn {modes} at {message['logTime']} ns, before the change at {locked_from} ns")
    assert after - late >= 1, "no frame after the joint locked"
    modes_after = [m["data"]["modes"] for m in got["messages"]["/redlink/joints"] if m["logTime"] >= locked_from]
    assert modes_after[late:] == [[0, 0, 1, 0]] * (len(modes_after) - late), modes_after

    # Decimated: a display frame every few steps, not every step (30 Hz against ~1 kHz of steps).
    stamps = sorted(m["logTime"] for m in got["messages"]["/redlink/joints"])
    gaps = np.diff(stamps) / dt_ns
    assert np.median(gaps) > 3, gaps


def test_view_refuses_bad_input():
    for args, name in ((["--rate", "0"], "--rate"), (["--port", "70000"], "--port"),
                       (["--set", "mechanism.preset=7R"], "mechanism.preset")):
        out = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "view", *args], capture_output=True,
                             text=True, timeout=60)
        lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert out.returncode == 2 and len(lines) == 1 and name in lines[0], (args, out.returncode, out.stderr)


FIXTURE = ROOT / "bags" / "fixtures" / "fixture_4r_B"     # a recorded lockstep run (dt 10 ms, 0.69 s)


def serve_bag(procs, wait_until, *extra) -> tuple[object, int]:
    view = procs.start_python(["-m", "redlink_nodes.cli", "view", str(FIXTURE), "--port", "0", "--speed", "0.2",
                               *extra], name="redlink_view_bag")
    return view, served_port(view, wait_until)


def test_view_of_a_bag(procs, wait_until, foxglove_client):
    view, port = serve_bag(procs, wait_until)
    got = probe(foxglove_client, port, count=20)
    assert view.stop() == 0, view.output()
    assert got["errors"] == [], got["errors"]
    bag = read_bag(FIXTURE)
    states, resolver = ByStamp(bag, "/joint_states"), ByStamp(bag, "/resolver_state")
    targets, poses = ByStamp(bag, "/cp_target"), ByStamp(bag, "/ee_pose")
    # The bag's time range is advertised for Foxglove's playback bar (PlaybackControl).
    info = got["serverInfo"]
    assert "playbackControl" in info["capabilities"] and "time" in info["capabilities"]
    first, last = min(states), max(states)
    assert info["dataStartTime"]["sec"] * 10**9 + info["dataStartTime"]["nsec"] == first
    assert info["dataEndTime"]["sec"] * 10**9 + info["dataEndTime"]["nsec"] >= last
    arm = build_mechanism(load_scenario(FIXTURE / "scenario.yaml"))
    checked, with_target, _ = check_drawing(got, arm, states, targets, poses)
    assert checked >= 18 and with_target >= 18, (checked, with_target)
    # Played from the start, in order, every frame a recorded step.
    stamps = [m["logTime"] for m in got["messages"]["/redlink/joints"]]
    assert stamps[0] == first and stamps == sorted(stamps) and all(t in states for t in stamps)
    # The plots carry the bag's values (this bag predates ResolverState.null_space_velocity: null).
    for m in got["messages"]["/redlink/resolver"]:
        d, r = m["data"], resolver[m["data"]["stamp_ns"]]
        assert (d["w"], d["w_p"], d["iterations"]) == (r.w, r.w_p, r.iterations)
        assert d["null_space_velocity"] is None


def test_view_of_a_bag_from_a_seek(procs, wait_until, foxglove_client):
    """--start T (a seek before the first client): frames from T on, the CP path rebuilt
    from the bag's start."""
    view, port = serve_bag(procs, wait_until, "--start", "0.4")
    got = probe(foxglove_client, port, count=5)
    assert view.stop() == 0, view.output()
    bag = read_bag(FIXTURE)
    targets = ByStamp(bag, "/cp_target")
    scenes = got["messages"]["/redlink/scene"]
    stamps = [m["logTime"] for m in scenes]
    assert 400_000_000 <= stamps[0] <= 500_000_000 and stamps == sorted(stamps), stamps
    entities = {e["id"]: e for e in scenes[0]["data"]["entities"]}
    path = entities["path"]["lines"][0]["points"]
    t0 = targets[min(targets)]
    assert (path[0]["x"], path[0]["y"]) == (t0.x, t0.y)


def test_view_of_a_bag_paused_and_seeked_by_the_client(procs, wait_until, foxglove_client):
    """Foxglove's playback controls as its app sends them (PlaybackControlRequest): pause holds
    the frame, play with a seek back restarts from there with the CP path rebuilt from the
    bag's start, and each request is answered with a PlaybackState carrying its id."""
    bag = read_bag(FIXTURE)
    first = min(ByStamp(bag, "/joint_states"))
    seek = first + 50_000_000
    view, port = serve_bag(procs, wait_until)        # --speed 0.2: 0.69 s of run in 3.45 s
    got = probe(foxglove_client, port, count=5,
                extra=("--pause-after", "30", "--pause-ms", "1000", "--seek-ns", str(seek)))
    assert view.stop() == 0, view.output()
    # The client library knows no PlaybackState (opcode 5) yet and says so; nothing else may go wrong.
    assert set(got["errors"]) <= {"Unrecognized server opcode in binary message: 5"}, got["errors"]
    answers = {p["requestId"]: p for p in got["playback"] if p["requestId"]}
    assert set(answers) == {"pause-1", "seek-1"}, got["playback"]
    paused, seeked = answers["pause-1"], answers["seek-1"]
    assert paused["status"] == "Paused" and not paused["didSeek"], paused
    assert seeked["status"] == "Playing" and seeked["didSeek"] and seeked["currentTime"] == seek, seeked
    assert paused["currentTime"] > seek, (paused, seek)          # the seek went back
    scenes = got["messages"]["/redlink/scene"]
    sent_seek = next(s["time"] for s in got["sent"] if s["requestId"] == "seek-1")
    while_paused = [m["logTime"] for m in scenes if paused["time"] < m["receiveTime"] < sent_seek]
    assert set(while_paused) <= {paused["currentTime"]}, (while_paused, paused)    # the frame held
    # Between the seek's sending and its answer only the held frame or frames from the new
    # head (the server's loop may publish one before the SDK sends the answer); after the
    # answer, by arrival order, the probe's five or more, from the seek on and in order.
    between = [m["logTime"] for m in scenes if m["receiveTime"] >= sent_seek and m["seq"] < seeked["seq"]]
    assert all(t == paused["currentTime"] or seek <= t < paused["currentTime"] for t in between), (between, paused)
    after = [m for m in scenes if m["seq"] > seeked["seq"]]
    stamps = [m["logTime"] for m in after]
    assert len(after) >= 5 and seek <= stamps[0] < paused["currentTime"] and stamps == sorted(stamps), stamps
    entities = {e["id"]: e for e in after[0]["data"]["entities"]}
    targets = ByStamp(bag, "/cp_target")
    path = entities["path"]["lines"][0]["points"]
    t0 = targets[min(targets)]
    assert (path[0]["x"], path[0]["y"]) == (t0.x, t0.y)


def test_view_of_a_bag_refuses_bad_input(tmp_path):
    cases = ((["--speed", "0"], "--speed"), (["--start", "99"], "--start"))
    for args, name in cases:
        out = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "view", str(FIXTURE), *args],
                             capture_output=True, text=True, timeout=60)
        lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert out.returncode == 2 and len(lines) == 1 and name in lines[0], (args, out.stderr)
    out = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "view", str(tmp_path / "nope")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "BAG" in out.stderr and "nope" in out.stderr, out.stderr
