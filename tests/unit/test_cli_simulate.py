"""``redlink simulate`` (redlink.runner, no ROS): ``--json`` prints the summary alone, as
one JSON object a pipe can read; a value only the built mechanism can check is one line
on stderr naming the parameter, exit 2, as every other bad input of the CLI."""

from __future__ import annotations

import json
import subprocess
import sys


def simulate(*args):
    return subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "simulate", "lecture_4r_B", *args],
                          capture_output=True, text=True, timeout=120)


def test_json_is_the_summary_alone():
    out = simulate("--json", "--set", "sim.duration=0.05")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["ok"] is True and summary["steps"] == 50, summary


def test_a_bad_mechanism_value_is_one_line_and_exit_2():
    out = simulate("--set", "mechanism.armature=[-1]")
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode == 2 and len(lines) == 1, out.stderr
    assert "mechanism.armature" in lines[0] and ">= 0" in lines[0], lines
    assert out.stdout == ""


def test_long_lists_are_printed_short_and_json_keeps_them():
    """A 30-link arm's 30 torque peaks: the first four, the last two and the count on
    screen; all 30 in --json."""
    sets = ["--set", "mechanism.preset=uniform", "--set", "mechanism.n=30", "--set",
            "resolver.method=gradient_projection", "--set", "sim.duration=0.05"]
    out = simulate(*sets)
    line = next(ln for ln in out.stdout.splitlines() if "torque_peak_Nm" in ln)
    assert out.returncode == 0 and line.endswith("(30 values)") and line.count(",") == 6, line
    assert len(json.loads(simulate("--json", *sets).stdout)["torque_peak_Nm"]) == 30
