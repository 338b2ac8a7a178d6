"""The Fast DDS profile every redlink process loads (``redlink_nodes/fastdds_profile.xml``).

Fast DDS ignores a profile it cannot parse, with an ``XMLPARSER Error`` line in its log
(on stdout here) and nothing else: the stack would still run, on Fast DDS's defaults
(late discovery, slow repair, a wake-up of the event thread after every message). So a
process that creates a node with the pipeline's QoS under the shipped profile must log
no such line; under the same profile with one tag misspelt it must (which shows that the
check can fail).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from redlink_nodes.ros_env import FASTDDS_PROFILE

NODE_WITH_A_PIPELINE_WRITER = """
import rclpy
from std_msgs.msg import Float64MultiArray
from redlink_nodes.base import PIPELINE_QOS
rclpy.init()
node = rclpy.create_node("profile_check")
node.create_publisher(Float64MultiArray, "/profile_check", PIPELINE_QOS)
node.create_subscription(Float64MultiArray, "/profile_check", lambda m: None, PIPELINE_QOS)
node.destroy_node()
rclpy.shutdown()
print("node created")
"""


def _create_node_under(profile: Path, ros_env: dict, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(ros_env, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile))
    return subprocess.run([sys.executable, "-c", NODE_WITH_A_PIPELINE_WRITER], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=120)


def test_the_shipped_profile_parses(ros_env, run_dir):
    out = _create_node_under(FASTDDS_PROFILE, ros_env, run_dir)
    assert out.returncode == 0 and "node created" in out.stdout, (out.stdout, out.stderr)
    assert "XMLPARSER" not in out.stdout + out.stderr, (out.stdout, out.stderr)


def test_a_misspelt_profile_is_reported(ros_env, run_dir):
    text = FASTDDS_PROFILE.read_text()
    assert "<nackSupressionDuration>" in text and "<heartbeatPeriod>" in text
    bad = run_dir / "misspelt_profile.xml"
    bad.write_text(text.replace("nackSupressionDuration", "nackSuppressionDuration"))
    out = _create_node_under(bad, ros_env, run_dir)
    assert out.returncode == 0, (out.stdout, out.stderr)
    log = out.stdout + out.stderr
    assert "XMLPARSER" in log and "misspelt_profile.xml" in log, log
