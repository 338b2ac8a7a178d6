"""``redlink analyze`` / ``compare`` / ``play`` as a user runs them, on the committed
fixture bag (a real multi-process run, bags/fixtures/fixture_4r_B: the lecture's 4R arm
on trajectory B, 0.6 s + 0.1 s hold at 100 Hz) and on bags written with rosbags."""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "bags" / "fixtures" / "fixture_4r_B"


def redlink(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "redlink_nodes.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=120)


def _csv_values(text: str) -> dict:
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0][:2] == ["metric", "unit"]
    return {r[0]: r[2] for r in rows[1:]}


def _flatten(metrics: dict) -> dict:
    out = {}
    for k, v in metrics.items():
        if isinstance(v, list):
            out.update({f"{k}[{i}]": x for i, x in enumerate(v)} if v else {k: None})
        elif isinstance(v, dict):
            out.update({f"{k}.{n}": x for n, x in v.items()} if v else {k: None})
        else:
            out[k] = v
    return out


def test_analyze_fixture_json_csv_table_agree(tmp_path):
    from redlink.analysis.metrics import METRIC_KEYS

    j = redlink("analyze", FIXTURE, "--json")
    assert j.returncode == 0, j.stderr
    doc = json.loads(j.stdout)
    assert list(doc["metrics"]) == list(METRIC_KEYS) and doc["complete"] and doc["problems"] == []
    m = doc["metrics"]
    assert m["control_steps"] == 70 and m["n_joints"] == 4 and m["sim_mode"] == "lockstep"
    assert m["resolver_status_counts"]["OK"] == 70
    c = redlink("analyze", FIXTURE, "--csv")
    assert c.returncode == 0, c.stderr
    flat, values = _flatten(m), _csv_values(c.stdout)
    assert set(flat) == set(values)
    for key, v in flat.items():           # the same numbers, to the last digit
        if v is None:
            assert values[key] == ""
        elif isinstance(v, bool) or isinstance(v, str):
            assert values[key] == str(v)
        else:
            assert float(values[key]) == v, key
    t = redlink("analyze", FIXTURE)
    assert t.returncode == 0 and "velocity_discontinuity_count" in t.stdout and "fixture_4r_B" in t.stdout


def test_analyze_writes_plots_and_a_self_contained_report(tmp_path):
    r = redlink("analyze", FIXTURE, "--plots", tmp_path / "figs", "--report", tmp_path / "r.html",
                "--json", tmp_path / "m.json", "--csv", tmp_path / "m.csv")
    assert r.returncode == 0, r.stderr
    pngs = sorted((tmp_path / "figs").glob("*.png"))
    assert {p.name for p in pngs} >= {"joint_angles.png", "torques.png", "manipulability.png",
                                      "tracking_error.png", "stick_figures.png", "joint_velocities.png"}
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    page = (tmp_path / "r.html").read_text()
    assert page.count("data:image/png;base64,") == len(pngs) and "<img" in page and 'src="http' not in page
    assert json.loads((tmp_path / "m.json").read_text())["metrics"]["control_steps"] == 70
    assert (tmp_path / "m.csv").read_text().startswith("metric,unit,")


def test_ros_stack_and_runner_give_the_same_table():
    """The fixture was recorded through the multi-process stack; the runner on its
    scenario.yaml must give the same metrics (lockstep is deterministic): every compared
    metric within |ros − runner| <= atol + 1e-3·|runner| (here they are identical)."""
    from redlink.analysis.experiments import ros_vs_runner_rows
    from redlink.analysis.loaders import _cfg_from_yaml

    rows = ros_vs_runner_rows(_cfg_from_yaml(FIXTURE / "scenario.yaml"), FIXTURE)
    assert len(rows) >= 6
    bad = [r for r in rows if not r["within_tolerance"]]
    assert bad == []


def test_exit_codes_and_messages(tmp_path):
    r = redlink("analyze", tmp_path / "missing_bag")
    assert r.returncode == 2 and "missing_bag" in r.stderr and "no such file" in r.stderr
    notbag = tmp_path / "notabag"
    notbag.mkdir()
    (notbag / "x.mcap").write_bytes(b"hello")
    r = redlink("analyze", notbag)
    assert r.returncode == 2 and "x.mcap" in r.stderr and r.stderr.count("\n") <= 3
    # a bag without /resolver_state and /cp_target: analysed, the skipped part named, exit 1
    from redlink.analysis.loaders import load_bag, write_run_bag
    data = load_bag(FIXTURE)
    part = write_run_bag(data, tmp_path / "partial", topics=["/controller_state", "/joint_setpoint", "/ee_pose"],
                         joint_space=False)
    r = redlink("analyze", part, "--json")
    assert r.returncode == 1
    assert "/resolver_state" in r.stderr and "/cp_target" in r.stderr and str(part) in r.stderr
    doc = json.loads(r.stdout)
    assert doc["metrics"]["velocity_discontinuity_count"] is not None and doc["metrics"]["w_min"] is None
    # a bag cut by a crash: numbers up to the cut, exit 1
    cut = tmp_path / "cut"
    shutil.copytree(FIXTURE, cut)
    (cut / "metadata.yaml").unlink()
    mcap = next(cut.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size * 2 // 3])
    r = redlink("analyze", cut, "--json")
    assert r.returncode == 1 and "truncated" in r.stderr
    steps = json.loads(r.stdout)["metrics"]["control_steps"]
    assert 0 < steps < 70


def test_compare_side_by_side(tmp_path):
    other = tmp_path / "other"
    shutil.copytree(FIXTURE, other)
    r = redlink("compare", FIXTURE, other, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["schema"] == "redlink.analysis.compare/1" and len(doc["runs"]) == 2
    assert doc["runs"][0]["metrics"] == doc["runs"][1]["metrics"]
    t = redlink("compare", FIXTURE, other, "--scenario", "lecture_4r_B_posture", "--set", "trajectory.duration=0.2",
                "--set", "trajectory.hold=0.0")
    assert t.returncode == 0, t.stderr
    header = t.stdout.splitlines()[0]
    assert "fixture_4r_B" in header and "fixture_4r_B#2" in header and "lecture_4r_B_posture" in header
    r = redlink("compare", FIXTURE, tmp_path / "nope")
    assert r.returncode == 1 and "nope" in r.stderr
    assert redlink("compare", FIXTURE).returncode == 2


PLAY_SUBSCRIBER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import PoseStamped
    from redlink_msgs.msg import CartesianTarget

    out, expected, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = Node("play_listener")
    # Transient-local, like the redlink nodes: the player starts once its writers see this
    # reader, but this reader may see a writer a moment later, and a volatile reader would
    # then miss the first messages (seen once in a full run of the tests).
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got = {"/cp_target": [], "/ee_pose": []}
    node.create_subscription(CartesianTarget, "/cp_target",
                             lambda m: got["/cp_target"].append([m.header.stamp.sec, m.header.stamp.nanosec,
                                                                 m.x, m.y, m.index]), qos)
    node.create_subscription(PoseStamped, "/ee_pose",
                             lambda m: got["/ee_pose"].append([m.header.stamp.sec, m.header.stamp.nanosec,
                                                               m.pose.position.x, m.pose.position.y]), qos)
    print("listening", flush=True)
    deadline = time.monotonic() + timeout
    while min(len(v) for v in got.values()) < expected and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    json.dump(got, open(out, "w"))
    node.destroy_node()
    rclpy.try_shutdown()
''')


def test_play_replays_the_recorded_messages(procs, run_dir, wait_until):
    from redlink.analysis.bag import read_bag

    recorded = read_bag(FIXTURE, ["/cp_target", "/ee_pose"])
    n = len(recorded["/cp_target"])
    out = run_dir / "received.json"
    listener = procs.start_python(["-c", PLAY_SUBSCRIBER, out, n, 30.0], name="listener")
    wait_until(lambda: "listening" in listener.stdout(), timeout=20, message="the listener to start")
    player = procs.start_python(["-m", "redlink_nodes.player", FIXTURE, "--topics", "/cp_target", "/ee_pose",
                                 "--rate", "2", "--wait-for-subscribers", "1", "--wait-timeout", "20"], name="player")
    assert player.wait(60) == 0, player.output()
    assert listener.wait(60) == 0, listener.output()
    got = json.loads(out.read_text())
    assert "/cp_target 70" in player.stdout() and "/clock" not in player.stdout().split("done:")[1]
    sent = [[m.header.stamp.sec, m.header.stamp.nanosec, m.x, m.y, m.index] for _, m in recorded["/cp_target"]]
    assert got["/cp_target"] == sent
    assert len(got["/ee_pose"]) == len(recorded["/ee_pose"])
